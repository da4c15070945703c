"""Test-session settings: one thread for torch and numpy's BLAS, as in every training run.

Multi-threaded kernels on a 2-core machine that is running anything else spin and wait: a DDPG
update test took 131 s with torch's default threads under load, a few seconds with one."""

import sys
from pathlib import Path

from mapreplay.common.threads import limit_threads

# the tests' shared helpers (run_fixtures, brute) import from any folder of the suite
sys.path.insert(0, str(Path(__file__).parent))

limit_threads(1)
