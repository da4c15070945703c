"""Test-session settings: one thread for torch and numpy's BLAS, as in every training run.

Multi-threaded kernels on a 2-core machine that is running anything else spin and wait: a DDPG
update test took 131 s with torch's default threads under load, a few seconds with one."""

from mapreplay.threads import limit_threads

limit_threads(1)
