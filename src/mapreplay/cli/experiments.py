"""``mapreplay sweep`` and ``mapreplay plot``: grids of runs (:mod:`mapreplay.experiments.sweep`) and the
paper's figures and tables from run folders (:mod:`mapreplay.plots.make`), imported only when run
(Ray and matplotlib are slow to import)."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro

from mapreplay.cli.args import UsageError
from mapreplay.experiments.sweep import DEFAULT_STORAGE, MAX_RAY_TEMP_LEN

Flag = tyro.conf.FlagCreatePairsOff[bool]


@dataclass
class Sweep:
    """Run a grid of `mapreplay train` runs on Ray Tune; rerun the same command to resume
    (finished trials are skipped, unfinished ones continue from their checkpoint)."""

    config: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="CONFIG")]
    """A sweep file, e.g. configs/invertedpendulum_at.toml."""
    storage: Path = Path(DEFAULT_STORAGE)
    """Folder holding the sweeps' results (default ./sweeps); on a cluster, one every node sees."""
    address: str | None = None
    """Ray cluster to run on: auto, host:port or ray://host:port (default: a new local Ray of this
    sweep's own)."""
    num_cpus: int | None = None
    """Trials at a time on this machine (default: all cores)."""
    local: Flag = False
    """No Ray: --num-cpus processes on this machine (default 1, in this one)."""
    only: Annotated[tuple[str, ...], tyro.conf.arg(metavar="SETTING")] = ()
    """Run only these settings."""
    max_failures: int = 2
    """Retries of a failed trial (it resumes from its checkpoint)."""
    dry_run: Flag = False
    """List what would run, run nothing."""
    ray_temp_dir: Annotated[
        Path | None,
        tyro.conf.arg(
            help=f"Ray's temp dir (at most {MAX_RAY_TEMP_LEN} characters; default $TMPDIR/mr-<hash>, "
            "or /tmp/mr-<hash> where that is too long)."
        ),
    ] = None
    quiet: Flag = False
    """Less of Ray Tune's progress output."""

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        rc = self._sweep()
        if self.address and not self.dry_run:
            # A driver connected to a cluster can crash in Ray's teardown as the interpreter exits
            # (SIGSEGV in its core worker's destructors, seen here once after a node was lost),
            # after the sweep has written and printed everything: end now, with its own status.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(rc)
        return rc

    def _sweep(self) -> int:
        from mapreplay.experiments import sweep as sw

        if self.num_cpus is not None and self.num_cpus < 1:  # -1 left every trial waiting, forever
            raise UsageError(f"--num-cpus must be a positive integer (trials at a time); got {self.num_cpus}")
        if self.address and self.num_cpus:
            raise UsageError("--num-cpus is for a local Ray; a cluster has the CPUs it has")
        if self.address and self.local:
            raise UsageError("--local runs without Ray; drop --address")
        try:
            sweep = sw.load_sweep(self.config, self.storage)
            backend: sw.RayBackend | sw.LocalBackend
            if self.local:
                backend = sw.LocalBackend(self.num_cpus)
            else:
                temp = (self.ray_temp_dir or sw.ray_temp_dir(sweep.results)).absolute()
                backend = sw.RayBackend(self.address, self.num_cpus, temp, self.max_failures,
                                        0 if self.quiet else 1)  # fmt: skip
            report = sw.run_sweep(sweep, backend, only=self.only, dry_run=self.dry_run)
        except sw.SweepError as exc:
            print(f"mapreplay sweep: {exc}", file=sys.stderr)
            return 2
        print(
            f"sweep {sweep.name}: {report.total} trials; {len(report.done_before)} were finished, "
            f"{len(report.ran)} ran now, {len(report.failed)} failed, {len(report.waiting)} waiting"
            + (" (dry run)" if self.dry_run else "")
        )
        for tid, why in report.failed.items():
            print(f"  failed: {tid}: {why}", file=sys.stderr)
        for tid, why in report.waiting.items():
            print(f"  waiting: {tid}: {why}", file=sys.stderr)
        if self.dry_run:
            return 0
        if report.interrupted:
            print("interrupted: run the same command again to resume", file=sys.stderr)
            return 130
        if report.ok:
            print(f"results: {sweep.results}  (mapreplay plot {sweep.results})")
        return 0 if report.ok else 1


@dataclass
class Plot:
    """Figures 2-4, Tables 2-4 and a per-environment table from run folders."""

    results_dir: Annotated[tyro.conf.Positional[Path], tyro.conf.arg(metavar="RESULTS_DIR")]
    """A sweep's results folder, or any folder of runs."""
    out: Path | None = None
    """Where to write (default RESULTS_DIR/plots)."""
    archive: Path | None = None
    """A folder with a previous plot's runs.csv and curves.csv: their runs join the run folders',
    for each environment and setting no run folder has (runs whose folders are not kept)."""

    def run(self, given: Mapping[str, str], rest: Sequence[str]) -> int:
        from mapreplay.plots.archive import PlotInputError
        from mapreplay.plots.make import make_report

        try:
            files = make_report(self.results_dir, self.out, archive=self.archive)
        except PlotInputError as exc:  # what it was given: a damaged archive, an --out it cannot use
            print(f"mapreplay plot: {exc}", file=sys.stderr)
            return 2
        except (FileNotFoundError, ValueError) as exc:  # no (readable) run folders
            print(f"mapreplay plot: {exc}", file=sys.stderr)
            return 1
        except OSError as exc:  # a file it could not write (a read-only or full --out)
            where = exc.filename if exc.filename is not None else self.out
            print(f"mapreplay plot: cannot write {str(where)!r} ({exc.strerror or exc})", file=sys.stderr)
            return 2
        print(f"wrote {len(files)} files to {files[0].parent}")
        for f in files:
            print(f"  {f.name}")
        return 0


COMMANDS: dict[str, Any] = {"sweep": Sweep, "plot": Plot}
