"""``mapreplay demo | bench | inspect | show``: a quick look at both memories, the benchmarks, and
what a memory file holds, in words or drawn."""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from mapreplay.cli.args import HELP, UsageError
from mapreplay.plots.show import HEIGHT, MAX_EDGES, WIDTH

MemoryPath = Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="PATH")]


def mb(nbytes: float) -> str:
    return f"{nbytes / 2**20:.2f} MiB"


@dataclass
class Demo:
    """Fill a GWR-R and a FIFO memory from one random-policy rollout and print what each holds."""

    env: str = "InvertedPendulum-v5"
    """Gymnasium environment id (Box observations and actions)."""
    steps: int = 5000
    """Random-policy steps."""
    activation_threshold: float = 0.95
    """a_T of the map."""
    seed: int = 0
    """Seeds the environment, its action space and the memories."""

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        if self.steps < 1:
            raise UsageError(f"--steps must be a positive integer; got {self.steps}")
        import gymnasium as gym

        from mapreplay.common.threads import limit_threads

        limit_threads(1)  # as a training run: one BLAS thread

        from mapreplay.memory.map.params import GWRParams
        from mapreplay.training.config import TrainConfig, env_spaces, make_memory

        cfg = TrainConfig(
            env=self.env, gwr=GWRParams(activation_threshold=self.activation_threshold), seed=self.seed
        )
        try:
            cfg.validate(check_env=False)
            d, a = env_spaces(self.env)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        mems = {
            "gwr": make_memory(cfg, d, a),
            "fifo": make_memory(dataclasses.replace(cfg, memory="fifo"), d, a),
        }
        env = gym.make(self.env)
        env.action_space.seed(self.seed)
        s, _ = env.reset(seed=self.seed)
        episodes = 1
        t_add = dict.fromkeys(mems, 0.0)
        for _ in range(self.steps):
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
        print(f"{self.env}: {self.steps} random-policy steps in {episodes} episodes")
        print(
            f"  GWR-R (a_T {self.activation_threshold}): {len(g):6d} nodes  {mb(g.nbytes):>10s}"
            f"  add {1e6 * t_add['gwr'] / self.steps:6.1f} us/step"
        )
        print(
            f"  FIFO:                  {len(f):6d} rows   {mb(f.nbytes):>10s}"
            f"  add {1e6 * t_add['fifo'] / self.steps:6.1f} us/step"
        )
        print(f"  GWR-R / FIFO: {len(g) / len(f):.2f} in size, {g.nbytes / f.nbytes:.2f} in bytes")
        print(
            "Next: `mapreplay train` (the paper's InvertedPendulum run, GWR-R at a_T 0.95) "
            "or `make run` (GWR-R and FIFO side by side)."
        )
        return 0


BENCHMARKS = {
    "memory": "bench_memory.py",
    "overhead": "bench_overhead.py",
    "context-dtype": "bench_context_dtype.py",
    "stream": "bench_stream.py",
}


@dataclass
class Bench:
    """Run a benchmark of benchmarks/ (from a source checkout): memory (the memories' speed and
    size), overhead (a whole DDPG run with FIFO and with GWR-R), context-dtype or stream (a
    recorded stream of your states fed into GWR-R). Every argument
    after its name is the benchmark's own (mapreplay bench memory --help)."""

    benchmark: Annotated[
        tyro.conf.Positional[Literal["memory", "overhead", "context-dtype", "stream"]],
        tyro.conf.arg(metavar="BENCHMARK"),
    ]
    """Which benchmark: memory, overhead, context-dtype or stream; its own flags follow."""

    @staticmethod
    def prepare(args: Sequence[str]) -> tuple[list[str], list[str]]:
        """The benchmark's name to parse here; the rest is the benchmark's own."""
        if args and args[0] in HELP:
            return list(args[:1]), []
        if not args or args[0] not in BENCHMARKS:
            raise UsageError(f"bench needs one of: {', '.join(BENCHMARKS)} (then its own flags)")
        return list(args[:1]), list(args[1:])

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        import runpy

        default = Path(__file__).resolve().parents[3] / "benchmarks"
        folder = Path(os.environ.get("MAPREPLAY_BENCHMARKS", default))
        script = folder / BENCHMARKS[self.benchmark]
        if not script.is_file():
            raise UsageError(f"{script} not found: benchmarks run from a source checkout")
        saved = sys.argv
        sys.argv = [str(script), *rest]
        try:
            runpy.run_path(str(script), run_name="__main__")
        except SystemExit as exc:
            return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            sys.argv = saved
        return 0


@dataclass
class Inspect:
    """Print what a memory file (.npz) or a run folder's memory holds: kind, parameters, sizes,
    bytes by part."""

    path: MemoryPath
    """A memory .npz, or a run folder (its memory.npz or newest checkpoint's)."""

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        from mapreplay.memory.base import MemoryFileError
        from mapreplay.memory.report import describe, memory_file
        from mapreplay.training.metrics import held_memory_bytes

        try:
            file = memory_file(self.path)
            held = held_memory_bytes(file) if file != self.path.expanduser() else None
            print(describe(file, held))
        except (OSError, MemoryFileError) as exc:
            raise UsageError(path_error(self.path, exc)) from None
        return 0


def path_error(path: Path, exc: BaseException) -> str:
    """One line for an error reading or writing ``path``: an ``OSError`` the system raised
    (no message of ours) as the path and its reason, any other as its message."""
    if isinstance(exc, OSError) and exc.strerror:
        where = exc.filename if exc.filename is not None else path
        return f"{str(where)!r}: {exc.strerror}"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


@dataclass
class Show:
    """Draw a memory file (.npz) or a run folder's memory to a PNG: a map's nodes (sized by visits)
    and temporal edges (arrows coloured by reward), or a FIFO's or reservoir's states, in 2-D."""

    path: MemoryPath
    """A memory .npz, or a run folder (its memory.npz or newest checkpoint's)."""
    out: Annotated[Path, tyro.conf.arg(metavar="OUT")]
    """The PNG to write."""
    dims: Annotated[tuple[int, int] | None, tyro.conf.arg(metavar="I J")] = None
    """Plot state coordinates I and J (e.g. 4 5: Reacher's target) instead of PCA."""
    size: Annotated[tuple[int, int], tyro.conf.arg(metavar="W H")] = (WIDTH, HEIGHT)
    """Image size in pixels."""
    max_edges: int = MAX_EDGES
    """Temporal edges drawn at most, the most visited."""

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        from mapreplay.plots.show import draw

        try:
            out = draw(
                self.path,
                self.out,
                self.dims,
                width=self.size[0],
                height=self.size[1],
                max_edges=self.max_edges,
            )
        except (OSError, ValueError) as exc:  # MemoryFileError is a ValueError
            raise UsageError(path_error(self.out, exc)) from None
        print(f"wrote {out}")
        return 0


COMMANDS: dict[str, Any] = {"demo": Demo, "bench": Bench, "inspect": Inspect, "show": Show}
