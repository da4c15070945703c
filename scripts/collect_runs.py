"""Copy the small files of every finished run under a sweep folder into the committed results tree.

    python scripts/collect_runs.py SWEEPS/paper docs/results/runs

For each run folder under SRC whose training finished (``summary.json`` present), its
``config.json``, ``metrics.csv``, ``summary.json`` and ``sweep.json`` go to the same relative
path under DST (weights, memories and checkpoints stay behind). ``mapreplay plot DST`` draws
from that tree. Existing copies are replaced only when the source differs; the paths copied are
printed, so a caller can ``git add`` and commit them as each run finishes.
"""

from __future__ import annotations

import filecmp
import shutil
import sys
from pathlib import Path

SMALL_FILES = ("config.json", "metrics.csv", "summary.json", "sweep.json")


def collect(src: Path, dst: Path) -> list[Path]:
    copied = []
    for summary in sorted(src.rglob("summary.json")):
        run = summary.parent
        out = dst / run.relative_to(src)
        for name in SMALL_FILES:
            f = run / name
            if not f.is_file():
                continue
            target = out / name
            if target.is_file() and filecmp.cmp(f, target, shallow=False):
                continue
            out.mkdir(parents=True, exist_ok=True)
            tmp = target.with_suffix(target.suffix + ".tmp")
            shutil.copyfile(f, tmp)
            tmp.replace(target)
            copied.append(target)
    return copied


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    src, dst = Path(argv[0]), Path(argv[1])
    if not src.is_dir():
        print(f"collect_runs: {src} is not a folder", file=sys.stderr)
        return 2
    for path in collect(src, dst):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
