"""What the training loop (:mod:`mapreplay.training.loop`) needs around it: the learner a config
names, a new run folder, the library versions a run records, a timer of the loop's parts, and
Ctrl-C or SIGTERM as a flag the loop reads between steps."""

from __future__ import annotations

import contextlib
import os
import platform
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mapreplay.agents import Agent
from mapreplay.training.config import TrainConfig
from mapreplay.training.rundir import TIME_KEYS, env_slug
from mapreplay.training.runlock import LOCK_FILE


def make_agent(cfg: TrainConfig, state_dim: int, action_dim: int, low: Any, high: Any) -> Agent:
    """The learner ``cfg.agent`` names: the paper's DDPG, or an SB3 learner (``sb3-*``)."""
    if cfg.agent == "ddpg":
        from mapreplay.agents import DDPG

        return DDPG(
            state_dim,
            action_dim,
            low,
            high,
            discount=cfg.discount,
            tau=cfg.tau,
            actor_lr=cfg.actor_lr,
            critic_lr=cfg.critic_lr,
            critic_weight_decay=cfg.critic_weight_decay,
            flush_denormals=cfg.flush_denormals,
        )
    if cfg.agent.startswith("sb3-"):  # SB3's learner in this loop, memory and run folder
        from mapreplay.integrations.sb3_agent import SB3Agent

        return SB3Agent(
            cfg.agent, state_dim, action_dim, low, high, seed=cfg.seed, discount=cfg.discount, tau=cfg.tau
        )
    raise ValueError(f"agent {cfg.agent!r} is not available")


def new_run_dir(cfg: TrainConfig, run_dir: str | os.PathLike[str] | None) -> Path:
    """The folder of a new run: ``run_dir``, or a new one under ``cfg.runs_dir``; ``ValueError``
    (one line, naming the setting and the folder) when it cannot be made: a ``--runs-dir`` that
    is a file or cannot be created, a ``--run-name`` naming a file."""
    if run_dir is not None:
        path = Path(run_dir)
        _mkdir(path, "the run folder", parents=True)
        return path
    name = cfg.run_name or f"{env_slug(cfg.env)}__{cfg.memory}__{cfg.seed}__{int(time.time())}"
    base = Path(cfg.runs_dir).expanduser()
    _mkdir(base, "--runs-dir", parents=True)
    for i in range(1000):  # two runs started in the same second: -1, -2, ...
        path = base / (name if i == 0 else f"{name}-{i}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            if not path.is_dir():
                raise ValueError(f"--run-name {name!r}: {str(path)!r} is a file, not a run folder; "
                                 "name another") from None  # fmt: skip
            if cfg.run_name is not None and all(p.name == LOCK_FILE for p in path.iterdir()):
                return path  # an empty folder named on purpose (or one a failed start left)
        except OSError as exc:
            raise ValueError(f"cannot create the run folder {str(path)!r} ({exc.strerror or exc})") from None
    raise ValueError(f"cannot create a run folder for {name!r} in {str(base)!r}")


def _mkdir(path: Path, what: str, parents: bool = False) -> None:
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {str(path)!r} is a file, not a folder")
    try:
        path.mkdir(parents=parents, exist_ok=True)
    except OSError as exc:  # under a file, read-only, a name too long
        raise ValueError(f"{what} {str(path)!r} cannot be created ({exc.strerror or exc})") from None


def remove_if_unused(path: Path) -> None:
    """Remove a run folder that holds nothing but its lock (a run refused as it started)."""
    with contextlib.suppress(OSError):
        if all(p.name == LOCK_FILE for p in path.iterdir()):
            (path / LOCK_FILE).unlink(missing_ok=True)
            path.rmdir()


def library_versions() -> dict[str, str]:
    from importlib import metadata

    import mapreplay

    # the code that runs, not the metadata of its last install (an editable install keeps the old one)
    out = {"python": platform.python_version(), "mapreplay": mapreplay.__version__}
    for pkg in ("numpy", "torch", "gymnasium", "mujoco", "tyro", "tqdm"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


class Timer:
    """Cumulative seconds per named part of the loop."""

    def __init__(self, totals: dict[str, float] | None = None):
        self.totals = dict.fromkeys(TIME_KEYS, 0.0) | (totals or {})

    @contextlib.contextmanager
    def __call__(self, key: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.totals[key] += time.perf_counter() - t0


class StopFlag:
    """First Ctrl-C (SIGINT) or SIGTERM (a scheduler's, a sweep's): finish the current step,
    checkpoint, stop. A second Ctrl-C stops at once; a second SIGTERM changes nothing (a sweep
    passes one on to workers that the terminal's Ctrl-C already reached)."""

    def __init__(self) -> None:
        self.set = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.set:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            return
        self.set = True
        what = "Ctrl-C" if signum == signal.SIGINT else "SIGTERM"
        print(
            f"\nmapreplay: {what}: saving a checkpoint (Ctrl-C again to stop at once)",
            file=sys.stderr,
            flush=True,
        )

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
