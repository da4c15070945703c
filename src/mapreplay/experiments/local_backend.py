"""The sweep's local backend (``mapreplay sweep --local``, ``mapreplay compare``): trials in this
process, or in worker processes that the backend starts, watches and stops itself."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mapreplay.experiments.grid import Sweep

# in a worker: whether its trial runs (the parent-watch waits for it to checkpoint and stop)
_IN_TRIAL = {"now": False}


@dataclass
class Outcome:
    """What a backend's ``run`` did: the trials that finished, those that failed (and why), and
    whether it was stopped."""

    ran: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    interrupted: bool = False


class LocalBackend:
    """No Ray. ``num_cpus`` 1: the trials one after another, in this process. More: each trial in
    a worker process of its own (spawned), at most ``num_cpus`` at a time. The backend holds its
    workers: a Ctrl-C or SIGTERM to this process is passed on to each as SIGTERM, so every running
    trial checkpoints and stops, and each worker watches this process, so none trains on when it
    is killed. ``on_wait`` is called about every ``wait_s`` seconds while workers run (``mapreplay
    compare`` prints the runs' new rows)."""

    def __init__(self, num_cpus: int | None, on_wait: Callable[[], None] | None = None, wait_s: float = 1.0):
        self.num_cpus = num_cpus or 1
        self.on_wait, self.wait_s = on_wait, wait_s

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc: Any) -> None:
        pass

    def run(self, sweep: Sweep, payloads: list[dict[str, Any]], phase: int) -> Outcome:
        from mapreplay.experiments.trial import execute_trial

        out = Outcome()
        if self.num_cpus == 1:
            for p in payloads:
                try:
                    execute_trial(p)
                    out.ran.append(p["id"])
                except KeyboardInterrupt:
                    out.interrupted = True
                    break
                except Exception as exc:  # noqa: BLE001 - reported with the others
                    out.failed[p["id"]] = f"{type(exc).__name__}: {exc}".splitlines()[0]
            return out
        workers, todo = _Workers(), list(payloads)

        def record(done: list[tuple[str, str, str]]) -> None:
            for tid, status, why in done:
                if status == "ran":
                    out.ran.append(tid)
                elif not out.interrupted:  # those stopped with the sweep are simply unfinished
                    out.failed[tid] = why

        with _sigterm_as_interrupt():
            try:
                while todo or workers.running:
                    while todo and len(workers.running) < self.num_cpus:
                        workers.start(todo.pop(0))
                    record(workers.wait(self.wait_s))
                    if self.on_wait is not None:
                        self.on_wait()
            except KeyboardInterrupt:
                # a Ctrl-C at a terminal reached the workers too; a signal sent to this process
                # alone did not: pass it on, so that every running trial checkpoints and stops
                out.interrupted = True
                record(workers.stop())
        order = [p["id"] for p in payloads]
        out.ran.sort(key=order.index)
        out.failed = dict(sorted(out.failed.items(), key=lambda kv: order.index(kv[0])))
        return out


class _Workers:
    """A :class:`LocalBackend`'s worker processes: one per running trial, each spawned with a
    pipe on which it sends how its trial ended."""

    def __init__(self) -> None:
        import multiprocessing as mp

        self.ctx = mp.get_context("spawn")
        self.running: dict[str, tuple[Any, Any]] = {}  # trial id: (process, its pipe's read end)

    def start(self, payload: dict[str, Any]) -> None:
        recv, send = self.ctx.Pipe(duplex=False)
        proc = self.ctx.Process(
            target=_worker, args=(payload, send, os.getpid()), name=f"mapreplay-trial {payload['id']}"
        )
        proc.start()
        send.close()  # the worker holds the write end: its exit is the pipe's end
        self.running[payload["id"]] = (proc, recv)

    def wait(self, timeout: float) -> list[tuple[str, str, str]]:
        """``(trial id, "ran" | "failed" | "interrupted", why)`` of the workers that ended within
        ``timeout`` seconds."""
        from multiprocessing.connection import wait

        ids = {proc.sentinel: tid for tid, (proc, _) in self.running.items()}
        return [self._reap(ids[s]) for s in wait(list(ids), timeout)]

    def stop(self) -> list[tuple[str, str, str]]:
        """SIGTERM to every worker (its trial checkpoints and stops), then wait for them all."""
        for proc, _ in self.running.values():
            if proc.is_alive():
                proc.terminate()
        return [self._reap(tid) for tid in list(self.running)]

    def _reap(self, tid: str) -> tuple[str, str, str]:
        proc, recv = self.running.pop(tid)
        proc.join()
        try:
            status, why = recv.recv()
        except (EOFError, OSError):  # it died before it could say
            status, why = "failed", f"its worker process ended with exit code {proc.exitcode}"
        recv.close()
        return tid, status, why


def _worker(payload: dict[str, Any], conn: Any, parent: int) -> None:
    """A :class:`LocalBackend` worker: one trial, then how it ended on ``conn``."""
    _watch_parent(parent)
    _IN_TRIAL["now"] = True
    try:
        from mapreplay.experiments.trial import execute_trial

        execute_trial(payload)
        result = ("ran", "")
    except KeyboardInterrupt as exc:  # SIGTERM or Ctrl-C: the trial saved a checkpoint
        result = ("interrupted", f"{type(exc).__name__}: {exc}".splitlines()[0])
    except Exception as exc:  # noqa: BLE001 - sent to the sweep, which reports it
        result = ("failed", f"{type(exc).__name__}: {exc}".splitlines()[0])
    finally:
        _IN_TRIAL["now"] = False
    with contextlib.suppress(OSError):  # the sweep may be gone
        conn.send(result)
    conn.close()


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM to the sweep is a Ctrl-C: its trials checkpoint and stop, none goes on alone."""

    def handle(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _watch_parent(parent: int, every_s: float = 1.0) -> None:
    """In a local worker: when the sweep process is gone (killed with SIGKILL, say), SIGTERM this
    worker, so that its trial checkpoints and stops instead of training on unwatched."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os.kill(os.getpid(), signal.SIGTERM)  # ends a worker still starting; a trial checkpoints first
        while _IN_TRIAL["now"]:
            time.sleep(0.1)
        os._exit(1)  # nothing left to report to: leave

    threading.Thread(target=watch, name="mapreplay-watch-parent", daemon=True).start()
