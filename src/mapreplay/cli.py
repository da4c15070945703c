"""The ``mapreplay`` command: ``train | compare | demo | bench | sweep | plot | inspect | show``.

Bad arguments end with one line on stderr, ``mapreplay: error: ...``, and exit code 2."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

USAGE = """\
usage: mapreplay COMMAND [ARGS]

commands:
  train    train DDPG from GWR-R or the FIFO baseline (Algorithm 1); --help lists every flag
           mapreplay train --env InvertedPendulum-v5 --memory gwr --activation-threshold 0.96
           mapreplay train --resume runs/InvertedPendulum-v5__gwr__0__1700000000
  compare  the same run with GWR-R and with FIFO side by side (two processes), then a summary
  demo     fill a GWR-R and a FIFO memory from a random InvertedPendulum-v5 rollout; print sizes
  bench    run a benchmark: bench memory|overhead [ARGS]
  sweep    run a grid of runs (mapreplay sweep --help)
  plot     the paper's figures and tables from run folders (mapreplay plot --help)
  inspect  what a memory file or a run folder's memory holds: kind, parameters, sizes, bytes by part
  show     draw a memory file or a run folder's memory to a PNG: the map's nodes and temporal edges,
           or a buffer's states (mapreplay show RUN_DIR --out map.png [--dims I J])
"""

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """Bad arguments: reported as one line, exit code 2."""


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(USAGE, end="")
        return 0 if args else EXIT_USAGE
    cmd, rest = args[0], args[1:]
    commands = {
        "train": _train,
        "compare": _compare,
        "demo": _demo,
        "bench": _bench,
        "sweep": _sweep,
        "plot": _plot,
        "inspect": _inspect,
        "show": _show,
    }
    if cmd not in commands:
        return _error(f"unknown command {cmd!r}; choose one of {', '.join(commands)}")
    try:
        return commands[cmd](rest)
    except UsageError as exc:
        return _error(str(exc))
    except KeyboardInterrupt:  # before the loop's own handler was in place: nothing to save
        print("mapreplay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _error(msg: str) -> int:
    print(f"mapreplay: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


# ------------------------------------------------------------------------------------------------
# train


def parse_train_args(args: Sequence[str], prog: str = "mapreplay train") -> Any:
    """A validated :class:`TrainConfig` from flags; ``UsageError`` with one line otherwise.
    ``--help`` prints the help and exits 0."""
    import tyro

    from mapreplay.config import TrainConfig

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            cfg = tyro.cli(TrainConfig, args=list(args), prog=prog)
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        raise UsageError(_one_line(captured.getvalue()) + f" (see {prog} --help)") from None
    try:
        return cfg.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _one_line(boxed: str) -> str:
    """tyro's framed error message as one line: the text above the box's first rule."""
    lines: list[str] = []
    for raw in boxed.splitlines()[1:]:
        text = raw.strip().strip("│").strip()
        if not text or set(text) <= set("─╰╯╭╮"):
            if lines:
                break
            continue
        lines.append(text)
    msg = " ".join(lines)
    return re.sub(r"\s+", " ", msg) or "invalid arguments"


def _train(args: list[str]) -> int:
    from mapreplay.runlock import RunLockedError
    from mapreplay.train import TrainingInterrupted, load_config, resume, train

    if "--resume" in args or any(a.startswith("--resume=") for a in args):
        run_dir, others = _take_resume(args)
        progress = None
        for a in others:
            if a in ("--progress", "--no-progress"):
                progress = a == "--progress"
            else:
                raise UsageError(
                    f"--resume continues a run with its own settings; {a!r} cannot be given with it"
                )
        try:
            load_config(run_dir)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        try:  # "resuming ..." once the run folder has been checked: an error is the only line
            out = resume(run_dir, progress=progress,
                         log=lambda msg: print(f"mapreplay: {msg}", file=sys.stderr, flush=True))
        except TrainingInterrupted as exc:
            return _interrupted(exc)
        except (ValueError, RunLockedError) as exc:  # a damaged run folder; one being trained
            raise UsageError(str(exc)) from None
        _print_summary(out)
        return 0

    cfg = parse_train_args(args)
    try:
        out = train(cfg)
    except TrainingInterrupted as exc:
        return _interrupted(exc)
    except (ValueError, RunLockedError) as exc:
        raise UsageError(str(exc)) from None
    _print_summary(out)
    return 0


def _take_resume(args: list[str]) -> tuple[str, list[str]]:
    others, run_dir = [], None
    it = iter(args)
    for a in it:
        if a == "--resume":
            run_dir = next(it, None)
            if run_dir is None or run_dir.startswith("--"):
                raise UsageError("--resume needs a run folder: --resume RUN_DIR")
        elif a.startswith("--resume="):
            run_dir = a.split("=", 1)[1]
        else:
            others.append(a)
    assert run_dir is not None
    return run_dir, others


def _interrupted(exc: Any) -> int:
    print(
        f"mapreplay: stopped at step {exc.timestep}; checkpoint saved. Continue with:\n"
        f"  mapreplay train --resume {exc.run_dir}",
        file=sys.stderr,
    )
    return EXIT_INTERRUPTED


def _print_summary(run_dir: Path) -> None:
    path = Path(run_dir) / "summary.json"
    if not path.exists():
        print(f"run folder: {run_dir}")
        return
    try:
        s = json.loads(path.read_text())
        unit = "nodes" if s["memory"] == "gwr" else "rows"
        split = ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in s["time_split_s"].items())
        lines = [
            f"run folder:   {run_dir}",
            f"final return: {s['final_return']:.1f}   mean over evaluations: {s['mean_return']:.1f}",
            f"memory:       {s['memory_size']} {unit} for {s['timesteps']} transitions seen "
            f"({100 * s['memory_size'] / max(s['timesteps'], 1):.0f} %), {_mb(s['memory_bytes'])}",
            f"wall time:    {s['wall_s']:.0f} s ({split})",
        ]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        why = f"{type(exc).__name__}: {exc}".splitlines()[0]
        raise UsageError(
            f"{str(path)!r} is damaged ({why}); the run is finished, only its summary cannot be shown"
        ) from None
    print("\n".join(lines))


def _mb(nbytes: float) -> str:
    return f"{nbytes / 2**20:.2f} MiB"


# ------------------------------------------------------------------------------------------------
# compare: GWR-R and FIFO side by side


def _compare(args: list[str]) -> int:
    """``mapreplay compare [train flags]``: one ``mapreplay train`` per memory, in parallel
    (one core each), progress as evaluation lines, then the summary with GWR-R / FIFO ratios."""
    if any(a == "--memory" or a.startswith("--memory=") for a in args):
        raise UsageError("compare runs both memories; leave out --memory")
    if any(a == "--run-name" or a.startswith("--run-name=") for a in args):
        raise UsageError("compare names its two run folders itself; leave out --run-name")
    from mapreplay.results import env_slug

    cfg = parse_train_args(args, prog="mapreplay compare")
    stamp = int(time.time())
    names = {m: f"{env_slug(cfg.env)}__{m}__{cfg.seed}__{stamp}" for m in ("gwr", "fifo")}
    dirs = {m: Path(cfg.runs_dir) / n for m, n in names.items()}
    flags = [a for a in args if a not in ("--progress", "--no-progress")]
    procs = {}
    print(
        f"mapreplay compare: {cfg.env}, {cfg.max_timesteps} steps, seed {cfg.seed}, "
        f"a_T {cfg.activation_threshold}; runs in {cfg.runs_dir}/",
        flush=True,
    )
    t0 = time.perf_counter()
    for m in ("gwr", "fifo"):
        cmd = [sys.executable, "-m", "mapreplay.cli", "train", *flags,
               "--memory", m, "--run-name", names[m], "--no-progress"]
        procs[m] = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    seen = dict.fromkeys(procs, 0)
    try:
        while True:
            running = [m for m, p in procs.items() if p.poll() is None]
            for m in procs:
                seen[m] = _echo_new_rows(m, dirs[m], seen[m], t0)
            if not running:
                break
            time.sleep(1.0)
    except KeyboardInterrupt:
        for p in procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=120)
        print("mapreplay: compare stopped; each run saved a checkpoint. Continue with:",
              file=sys.stderr)
        for d in dirs.values():
            print(f"  mapreplay train --resume {d}", file=sys.stderr)
        return EXIT_INTERRUPTED
    failed = [m for m, p in procs.items() if p.returncode != 0]
    if failed:
        print(f"mapreplay: error: the {', '.join(failed)} run failed (exit "
              f"{', '.join(str(procs[m].returncode) for m in failed)})", file=sys.stderr)
        return 1
    print_comparison(dirs["gwr"], dirs["fifo"], time.perf_counter() - t0)
    return 0


def _echo_new_rows(mem: str, run_dir: Path, seen: int, t0: float) -> int:
    path = run_dir / "metrics.csv"
    if not path.exists():
        return seen
    lines = path.read_text().splitlines()[1:]
    for line in lines[seen:]:
        f = line.split(",")
        if len(f) < 7:
            return seen  # a row being written
        unit = "nodes" if mem == "gwr" else "rows"
        print(
            f"[{time.perf_counter() - t0:5.0f} s] {mem:4s} step {int(f[0]):7d}  return "
            f"{float(f[1]):7.1f}  memory {int(f[3]):7d} {unit:5s} {_mb(float(f[4])):>10s}",
            flush=True,
        )
        seen += 1
    return seen


def print_comparison(gwr_dir: Path, fifo_dir: Path, elapsed: float | None = None) -> None:
    """The side-by-side summary of a GWR-R and a FIFO run with the GWR-R / FIFO ratios."""
    g = json.loads((Path(gwr_dir) / "summary.json").read_text())
    f = json.loads((Path(fifo_dir) / "summary.json").read_text())

    def ratio(a: float, b: float) -> str:
        return f"{a / b:.2f}" if b else "n/a"

    rows = [
        ("final return", f"{g['final_return']:.1f}", f"{f['final_return']:.1f}",
         ratio(g["final_return"], f["final_return"])),
        ("mean return (all evaluations)", f"{g['mean_return']:.1f}", f"{f['mean_return']:.1f}",
         ratio(g["mean_return"], f["mean_return"])),
        ("memory size (nodes / rows)", str(g["memory_size"]), str(f["memory_size"]),
         ratio(g["memory_size"], f["memory_size"])),
        ("memory bytes", _mb(g["memory_bytes"]), _mb(f["memory_bytes"]),
         ratio(g["memory_bytes"], f["memory_bytes"])),
        ("wall time", f"{g['wall_s']:.0f} s", f"{f['wall_s']:.0f} s",
         ratio(g["wall_s"], f["wall_s"])),
        ("  of which memory add+sample",
         f"{g['time_split_s']['mem_add_s'] + g['time_split_s']['mem_sample_s']:.0f} s",
         f"{f['time_split_s']['mem_add_s'] + f['time_split_s']['mem_sample_s']:.0f} s", ""),
    ]
    print()
    print(f"{g['env']}, {g['timesteps']} steps, seed {g['seed']}")
    print(f"{'':32s}{'GWR-R':>12s}{'FIFO':>12s}{'GWR-R/FIFO':>12s}")
    for name, a, b, r in rows:
        print(f"{name:32s}{a:>12s}{b:>12s}{r:>12s}")
    if elapsed is not None:
        print(f"both runs side by side took {elapsed:.0f} s; run folders:")
    print(f"  {gwr_dir}\n  {fifo_dir}")


# ------------------------------------------------------------------------------------------------
# demo, bench, sweep, plot


def _inspect(args: list[str]) -> int:
    """Print what a memory file (.npz) or a run folder's memory holds."""
    import argparse

    from mapreplay.memory.base import MemoryFileError
    from mapreplay.memory.report import describe

    p = argparse.ArgumentParser(prog="mapreplay inspect", description=_inspect.__doc__)
    p.add_argument("path", help="a memory .npz, or a run folder (its memory.npz or newest checkpoint's)")
    ns = _parse(p, args)
    try:
        print(describe(ns.path))
    except (FileNotFoundError, MemoryFileError) as exc:
        raise UsageError(str(exc)) from None
    return 0


def _show(args: list[str]) -> int:
    """Draw a memory file (.npz) or a run folder's memory: a map's nodes (sized by visits) and
    temporal edges (arrows coloured by reward), or a FIFO's or reservoir's states, in 2-D."""
    import argparse

    from mapreplay.show import HEIGHT, MAX_EDGES, WIDTH, draw

    p = argparse.ArgumentParser(prog="mapreplay show", description=_show.__doc__)
    p.add_argument("path", help="a memory .npz, or a run folder (its memory.npz or newest checkpoint's)")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--dims", nargs=2, type=int, metavar=("I", "J"), default=None,
                   help="plot state coordinates I and J (e.g. 4 5: Reacher's target) instead of PCA")
    p.add_argument("--size", nargs=2, type=int, metavar=("W", "H"), default=(WIDTH, HEIGHT),
                   help=f"image size in pixels (default {WIDTH} {HEIGHT})")
    p.add_argument("--max-edges", type=int, default=MAX_EDGES,
                   help=f"temporal edges drawn at most, the most visited (default {MAX_EDGES})")
    ns = _parse(p, args)
    try:
        out = draw(ns.path, ns.out, ns.dims, width=ns.size[0], height=ns.size[1], max_edges=ns.max_edges)
    except (FileNotFoundError, ValueError) as exc:  # MemoryFileError is a ValueError
        raise UsageError(str(exc).splitlines()[0]) from None
    print(f"wrote {out}")
    return 0


def _demo(args: list[str]) -> int:
    """Fill both memories from one random-policy rollout and print what each holds."""
    import argparse

    p = argparse.ArgumentParser(prog="mapreplay demo", description=_demo.__doc__)
    p.add_argument("--env", default="InvertedPendulum-v5")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--activation-threshold", type=float, default=0.95)
    p.add_argument("--seed", type=int, default=0)
    ns = _parse(p, args)
    if ns.steps < 1:
        raise UsageError(f"--steps must be a positive integer; got {ns.steps}")
    import gymnasium as gym

    from mapreplay.threads import limit_threads

    limit_threads(1)  # as a training run: one BLAS thread

    from mapreplay.config import TrainConfig, env_spaces, make_memory

    cfg = TrainConfig(env=ns.env, activation_threshold=ns.activation_threshold, seed=ns.seed)
    try:
        cfg.validate(check_env=False)
        d, a = env_spaces(ns.env)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    mems = {"gwr": make_memory(cfg, d, a), "fifo": make_memory(_replace(cfg, memory="fifo"), d, a)}
    env = gym.make(ns.env)
    env.action_space.seed(ns.seed)
    s, _ = env.reset(seed=ns.seed)
    episodes = 1
    t_add = dict.fromkeys(mems, 0.0)
    for _ in range(ns.steps):
        act = env.action_space.sample()
        s2, r, term, trunc, _ = env.step(act)
        for name, mem in mems.items():
            t = time.perf_counter()
            mem.add(s, act, s2, float(r), float(term))
            t_add[name] += time.perf_counter() - t
        s = s2
        if term or trunc:
            s, _ = env.reset()
            episodes += 1
    env.close()
    g, f = mems["gwr"], mems["fifo"]
    print(f"{ns.env}: {ns.steps} random-policy steps in {episodes} episodes")
    print(f"  GWR-R (a_T {ns.activation_threshold}): {len(g):6d} nodes  {_mb(g.nbytes):>10s}"
          f"  add {1e6 * t_add['gwr'] / ns.steps:6.1f} us/step")
    print(f"  FIFO:                  {len(f):6d} rows   {_mb(f.nbytes):>10s}"
          f"  add {1e6 * t_add['fifo'] / ns.steps:6.1f} us/step")
    print(f"  GWR-R / FIFO: {len(g) / len(f):.2f} in size, {g.nbytes / f.nbytes:.2f} in bytes")
    print("Next: `mapreplay train` (the paper's InvertedPendulum run, GWR-R at a_T 0.95) "
          "or `make run` (GWR-R and FIFO side by side).")
    return 0


def _replace(cfg: Any, **changes: Any) -> Any:
    import dataclasses

    return dataclasses.replace(cfg, **changes)


def _parse(parser: Any, args: list[str]) -> Any:
    """argparse, but its errors as our one line."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return parser.parse_args(args)
    except SystemExit as exc:
        if exc.code in (0, None):
            raise
        text = captured.getvalue().strip().splitlines()
        msg = text[-1].split("error: ", 1)[-1] if text else "invalid arguments"
        raise UsageError(msg) from None


BENCHMARKS = {
    "memory": "bench_memory.py",
    "overhead": "bench_overhead.py",
    "context-dtype": "bench_context_dtype.py",
}


def _bench(args: list[str]) -> int:
    import runpy

    if not args or args[0] not in BENCHMARKS:
        raise UsageError(f"bench needs one of: {', '.join(BENCHMARKS)} (then its own flags)")
    default = Path(__file__).resolve().parents[2] / "benchmarks"
    folder = Path(os.environ.get("MAPREPLAY_BENCHMARKS", default))
    script = folder / BENCHMARKS[args[0]]
    if not script.is_file():
        raise UsageError(f"{script} not found: benchmarks run from a source checkout")
    saved = sys.argv
    sys.argv = [str(script), *args[1:]]
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = saved
    return 0


def _sweep(args: list[str]) -> int:
    return _delegate("mapreplay.sweep", args)


def _plot(args: list[str]) -> int:
    return _delegate("mapreplay.plots", args)


def _delegate(module: str, args: list[str]) -> int:
    """``module.main(argv)``, imported only now (Ray and matplotlib are slow to import)."""
    import importlib

    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        raise UsageError(f"{module} is not available in this installation") from None
    try:
        return int(mod.main(args) or 0)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)


if __name__ == "__main__":
    sys.exit(main())
