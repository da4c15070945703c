"""``python -m mapreplay`` is the ``mapreplay`` command; the command line never reads tyro's
box-drawn output; the overhead benchmark prints compare's table."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BOX = set("│╭╮╰╯─")


def test_python_dash_m_mapreplay_is_the_command():
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    out = subprocess.run([sys.executable, "-m", "mapreplay", "train", "--help"], capture_output=True,
                         text=True, env=env, timeout=120)  # fmt: skip
    assert out.returncode == 0 and out.stdout.startswith("usage: mapreplay train ")
    assert "--resume RUN_DIR" in out.stdout and "--activation-threshold FLOAT" in out.stdout
    bad = subprocess.run([sys.executable, "-m", "mapreplay", "train", "--no-such-flag"],
                         capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and not BOX & set(bad.stderr)


def test_no_source_reads_tyros_framed_output():
    for path in (ROOT / "src" / "mapreplay").rglob("*.py"):
        assert not BOX & set(path.read_text(encoding="utf-8")), path


def test_the_overhead_benchmark_prints_compares_table():
    text = (ROOT / "benchmarks" / "bench_overhead.py").read_text()
    assert "print_comparison(" in text and "GWR-R/FIFO" not in text
