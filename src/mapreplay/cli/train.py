"""``mapreplay train`` (Algorithm 1, or ``--resume`` a run) and ``mapreplay compare`` (GWR-R and
FIFO side by side, through the sweep's local backend)."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from mapreplay.cli.args import UsageError, parse
from mapreplay.cli.tools import mb
from mapreplay.training.config import TrainConfig
from mapreplay.training.rundir import (
    METRICS_FILE,
    SUMMARY_FILE,
    TIME_KEYS,
    RunFolderError,
    read_metrics,
    read_summary,
)

EXIT_INTERRUPTED = 130
COMPARED: tuple[Literal["gwr", "fifo"], ...] = ("gwr", "fifo")


def parse_train_args(args: Sequence[str], prog: str = "mapreplay train") -> TrainConfig:
    """A validated :class:`TrainConfig` from flags; ``UsageError`` with one line otherwise.
    ``--help`` prints the help and exits 0."""
    cfg, _ = parse(TrainConfig, args, prog)
    return _validated(cfg)


def _validated(cfg: TrainConfig) -> TrainConfig:
    try:
        return cfg.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _config(cmd: TrainConfig) -> TrainConfig:
    """The :class:`TrainConfig` of a command that extends it."""
    return TrainConfig(**{f.name: getattr(cmd, f.name) for f in dataclasses.fields(TrainConfig)})


@dataclass
class Train(TrainConfig):
    """Train DDPG from GWR-R, the FIFO baseline or reservoir replay: Algorithm 1 of Hafez et al.
    2023 with the settings of its Table 1 (the defaults); or --resume a run."""

    resume: Annotated[str | None, tyro.conf.arg(metavar="RUN_DIR")] = None
    """Continue the run in this folder from its latest checkpoint, with its own settings (only
    --progress / --no-progress may be given with it)."""

    @staticmethod
    def prepare(args: Sequence[str]) -> tuple[list[str], list[str]]:
        for i, a in enumerate(args):
            if a == "--resume" and (i + 1 == len(args) or args[i + 1].startswith("--")):
                raise UsageError("--resume needs a run folder: --resume RUN_DIR")
        return list(args), []

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        from mapreplay.training.loop import TrainingInterrupted, load_config, resume, train
        from mapreplay.training.runlock import RunLockedError

        if self.resume is None:
            cfg = _validated(_config(self))
            try:
                out = train(cfg)
            except TrainingInterrupted as exc:
                return _interrupted(exc)
            except (ValueError, RunLockedError) as exc:
                raise UsageError(str(exc)) from None
            print_summary(out)
            return 0
        for field, flag in given.items():
            if field not in ("resume", "progress"):
                raise UsageError(
                    f"--resume continues a run with its own settings; {flag!r} cannot be given with it"
                )
        try:
            load_config(self.resume)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        try:  # "resuming ..." once the run folder has been checked: an error is the only line
            out = resume(
                self.resume,
                progress=self.progress if "progress" in given else None,
                log=lambda msg: print(f"mapreplay: {msg}", file=sys.stderr, flush=True),
            )
        except TrainingInterrupted as exc:
            return _interrupted(exc)
        except (ValueError, RunLockedError) as exc:  # a damaged run folder; one being trained
            raise UsageError(str(exc)) from None
        print_summary(out)
        return 0


def _interrupted(exc: Any) -> int:
    print(
        f"mapreplay: stopped at step {exc.timestep}; checkpoint saved. Continue with:\n"
        f"  mapreplay train --resume {exc.run_dir}",
        file=sys.stderr,
    )
    return EXIT_INTERRUPTED


def print_summary(run_dir: Path) -> None:
    path = Path(run_dir) / SUMMARY_FILE
    if not path.exists():
        print(f"run folder: {run_dir}")
        return
    try:
        s = read_summary(run_dir)
        unit = "nodes" if s["memory"] == "gwr" else "rows"
        split = ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in s["time_split_s"].items())
        lines = [
            f"run folder:   {run_dir}",
            f"final return: {s['final_return']:.1f}   mean over evaluations: {s['mean_return']:.1f}",
            f"memory:       {s['memory_size']} {unit} for {s['timesteps']} transitions seen "
            f"({100 * s['memory_size'] / max(s['timesteps'], 1):.0f} %), {mb(s['memory_bytes'])}",
            f"wall time:    {s['wall_s']:.0f} s ({split})",
        ]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        why = f"{type(exc).__name__}: {exc}".splitlines()[0]
        raise UsageError(
            f"{str(path)!r} is damaged ({why}); the run is finished, only its summary cannot be shown"
        ) from None
    print("\n".join(lines))


# ------------------------------------------------------------------------------------------------
# compare: GWR-R and FIFO side by side


@dataclass
class Compare(TrainConfig):
    """The same run with GWR-R and with FIFO side by side (one process and one core each), one
    line per evaluation of either, then both summaries with the GWR-R / FIFO ratios. Takes every
    train flag but --memory and --run-name."""

    memory: tyro.conf.Suppress[Literal["gwr", "fifo", "reservoir"]] = "gwr"
    run_name: tyro.conf.Suppress[str | None] = None

    @staticmethod
    def prepare(args: Sequence[str]) -> tuple[list[str], list[str]]:
        for flag, why in (
            ("--memory", "compare runs both memories; leave out --memory"),
            ("--run-name", "compare names its two run folders itself; leave out --run-name"),
        ):
            if any(a == flag or a.startswith(flag + "=") for a in args):
                raise UsageError(why)
        return list(args), []

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        from mapreplay.experiments.sweep import LocalBackend, Trial, trial_payload
        from mapreplay.experiments.sweep import Sweep as Grid
        from mapreplay.training.rundir import env_slug

        cfg = _validated(_config(self))
        stamp = int(time.time())
        names = {m: f"{env_slug(cfg.env)}__{m}__{cfg.seed}__{stamp}" for m in COMPARED}
        dirs = {m: Path(cfg.runs_dir) / n for m, n in names.items()}
        trials = [
            Trial(
                m,
                cfg.env,
                cfg.seed,
                dataclasses.replace(cfg, memory=m, run_name=names[m], progress=False).to_dict(),
                dirs[m],
            )
            for m in COMPARED
        ]
        print(
            f"mapreplay compare: {cfg.env}, {cfg.max_timesteps} steps, seed {cfg.seed}, "
            f"a_T {cfg.gwr.activation_threshold}; runs in {cfg.runs_dir}/",
            flush=True,
        )
        from mapreplay.memory.warm import compile_kernels

        # compiled here, once, not inside GWR-R's timed `add` (cached: about a second)
        print(f"mapreplay compare: the map's kernels ready ({compile_kernels():.0f} s)", flush=True)
        t0 = time.perf_counter()
        seen = dict.fromkeys(COMPARED, 0)

        def echo() -> None:
            for m in COMPARED:
                seen[m] = _echo_new_rows(m, dirs[m], seen[m], t0)

        with LocalBackend(len(trials), on_wait=echo) as backend:  # one process and core each
            out = backend.run(Grid("compare", Path(cfg.runs_dir), trials), [
                trial_payload(t, meta=None) for t in trials], phase=1)  # fmt: skip
        echo()
        if out.interrupted:
            print("mapreplay: compare stopped; each run saved a checkpoint. Continue with:", file=sys.stderr)
            for d in dirs.values():
                print(f"  mapreplay train --resume {d}", file=sys.stderr)
            return EXIT_INTERRUPTED
        if out.failed:
            print("mapreplay: error: " + "; ".join(
                f"the {tid.split('/')[0]} run failed ({why})" for tid, why in out.failed.items()),
                file=sys.stderr)  # fmt: skip
            return 1
        print_comparison(dirs["gwr"], dirs["fifo"], time.perf_counter() - t0)
        return 0


def _echo_new_rows(mem: str, run_dir: Path, seen: int, t0: float) -> int:
    """Print the rows of ``run_dir``'s ``metrics.csv`` after the first ``seen`` (a row being
    written waits for the next call); how many have been printed."""
    if not (run_dir / METRICS_FILE).exists():
        return seen
    try:
        rows = read_metrics(run_dir, partial=True)
    except RunFolderError:  # the header being written
        return seen
    unit = "nodes" if mem == "gwr" else "rows"
    for row in rows[seen:]:
        print(
            f"[{time.perf_counter() - t0:5.0f} s] {mem:4s} step {int(row['timestep']):7d}  return "
            f"{row['eval_return_mean']:7.1f}  memory {int(row['memory_size']):7d} {unit:5s} "
            f"{mb(row['memory_bytes']):>10s}",
            flush=True,
        )
    return max(seen, len(rows))


def print_comparison(
    gwr_dir: Path, fifo_dir: Path, elapsed: float | None = None, time_split: bool = False
) -> None:
    """The side-by-side summary of a GWR-R and a FIFO run with the GWR-R / FIFO ratios
    (``time_split``: each part of the wall time, not only the memory's)."""
    g, f = read_summary(Path(gwr_dir)), read_summary(Path(fifo_dir))

    def ratio(a: float, b: float) -> str:
        return f"{a / b:.2f}" if b else "n/a"

    rows = [
        (
            "final return",
            f"{g['final_return']:.1f}",
            f"{f['final_return']:.1f}",
            ratio(g["final_return"], f["final_return"]),
        ),
        (
            "mean return (all evaluations)",
            f"{g['mean_return']:.1f}",
            f"{f['mean_return']:.1f}",
            ratio(g["mean_return"], f["mean_return"]),
        ),
        (
            "memory size (nodes / rows)",
            str(g["memory_size"]),
            str(f["memory_size"]),
            ratio(g["memory_size"], f["memory_size"]),
        ),
        (
            "memory bytes",
            mb(g["memory_bytes"]),
            mb(f["memory_bytes"]),
            ratio(g["memory_bytes"], f["memory_bytes"]),
        ),
        ("wall time", f"{g['wall_s']:.0f} s", f"{f['wall_s']:.0f} s", ratio(g["wall_s"], f["wall_s"])),
    ]
    if time_split:
        gs, fs = g["time_split_s"], f["time_split_s"]
        rows += [
            (f"  of which {key[:-2]}", f"{gs[key]:.1f} s", f"{fs[key]:.1f} s", ratio(gs[key], fs[key]))
            for key in TIME_KEYS
        ]
    else:
        rows.append(
            (
                "  of which memory add+sample",
                f"{g['time_split_s']['mem_add_s'] + g['time_split_s']['mem_sample_s']:.0f} s",
                f"{f['time_split_s']['mem_add_s'] + f['time_split_s']['mem_sample_s']:.0f} s",
                "",
            )
        )
    print()
    print(f"{g['env']}, {g['timesteps']} steps, seed {g['seed']}")
    print(f"{'':32s}{'GWR-R':>12s}{'FIFO':>12s}{'GWR-R/FIFO':>12s}")
    for name, a, b, r in rows:
        print(f"{name:32s}{a:>12s}{b:>12s}{r:>12s}")
    if elapsed is not None:
        print(f"both runs side by side took {elapsed:.0f} s; run folders:")
    print(f"  {gwr_dir}\n  {fifo_dir}")


COMMANDS: dict[str, Any] = {"train": Train, "compare": Compare}
