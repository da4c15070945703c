"""The typed reader of metrics.csv that plot uses (issue 25, item 5): the same rows as
``read_metrics``, or the same one-line error naming the file, the line and the value; only the
columns asked for kept."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay.training.metrics import Metrics, read_metrics_table
from mapreplay.training.rundir import RunFolderError, read_metrics

HEADER = "timestep,eval_return_mean,eval_return_std,memory_size,memory_bytes,wall_s,steps_per_s"


@pytest.mark.parametrize(
    "text",
    [
        HEADER + "\n",
        HEADER + "\r\n0,1,1.0,2,200,0,0.0\r\n100,5,1.0,30,3000,2,50\r\n",
        HEADER + "\n0,1,1.0,2,200,0,0.0\n\n100,nan,inf,30,3000,2,-inf\n",  # a blank line, NaN, inf
        HEADER + ",batch_diversity\n0,1,1,2,200,0,0,nan\n1e2,5.5e0,1,30,3000,2,50,0.25\n",
    ],
)
def test_whole_files_give_read_metrics_rows(tmp_path, text):
    (tmp_path / "metrics.csv").write_text(text, newline="")
    rows = read_metrics(tmp_path)
    table = read_metrics_table(tmp_path)
    assert len(table) == len(rows)
    for got, want in zip(table, rows, strict=True):
        assert got.keys() == want.keys()
        np.testing.assert_array_equal(list(got.values()), list(want.values()))


@pytest.mark.parametrize(
    "text, message",
    [
        (
            HEADER + "\n0,1,1.0,2,200,0,0.0\n100,5,1.0,30,12",
            "ends in the middle of a row (a truncated file?)",
        ),
        (
            HEADER + "\n0,1,1.0,2,200,0,0.0\n100,5,1.0\n",
            "line 3 has 3 values for the 7 columns of the header",
        ),
        (HEADER + "\n0,1,1.0,2,200,0,0.0,9\n", "line 2 has 8 values for the 7 columns of the header"),
        (HEADER + "\n0,1,1.0,2,200,0,abc\n", "line 2: steps_per_s = 'abc' is not a number"),
        (HEADER + "\n0,1,,2,200,0,1\n", "line 2: eval_return_std = '' is not a number"),
        (
            "0,1,1.0,2,200,0,0.0\n",
            "the header lacks the column(s) timestep, eval_return_mean, eval_return_std, "
            "memory_size, memory_bytes, wall_s, steps_per_s",
        ),
    ],
)
def test_damaged_files_give_read_metrics_error(tmp_path, text, message):
    """A value in a column that is not kept is checked too (the file is damaged all the same)."""
    (tmp_path / "metrics.csv").write_text(text, newline="")
    for read in (read_metrics, lambda d: read_metrics_table(d, ("timestep", "memory_size"))):
        with pytest.raises(RunFolderError) as err:
            read(tmp_path)
        assert str(err.value) == f"{tmp_path / 'metrics.csv'}: {message}"


def test_only_the_columns_asked_for_are_kept(tmp_path):
    (tmp_path / "metrics.csv").write_text(HEADER + "\n0,1,1.0,2,200,0,0.0\n100,5,1.0,30,3000,2,50\n")
    table = read_metrics_table(tmp_path, ("memory_size", "timestep", "not_there"))
    assert isinstance(table, Metrics) and list(table.columns) == ["timestep", "memory_size"]
    assert table.columns["memory_size"].tolist() == [2.0, 30.0] and table[-1] == {
        "timestep": 100.0,
        "memory_size": 30.0,
    }
    assert table.has("timestep") and not table.has("batch_diversity")
    with pytest.raises(IndexError):
        table[2]
