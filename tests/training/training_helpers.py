"""What the training tests share: a small run's settings and its results without the wall clock
(the crash after a checkpoint is the fixture ``crash_at``, in conftest.py)."""

from __future__ import annotations

from mapreplay.training.loop import CSV_COLUMNS, WALL_CLOCK_COLUMNS, read_metrics

SMALL = dict(max_timesteps=300, start_timesteps=150, eval_freq=120, eval_episodes=2, progress=False)
RESULT_COLUMNS = [c for c in CSV_COLUMNS if c not in WALL_CLOCK_COLUMNS]


def results(run_dir, columns=RESULT_COLUMNS):
    """A run's metrics.csv rows in ``columns``; "nan" for NaN (batch_diversity before the memory
    holds a transition), which then equals itself."""
    return [["nan" if row[c] != row[c] else row[c] for c in columns] for row in read_metrics(run_dir)]
