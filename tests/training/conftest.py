"""The training tests' fixture: a crash right after a chosen checkpoint."""

from __future__ import annotations

import pytest

from mapreplay.training.loop import _Run


@pytest.fixture
def crash_at(monkeypatch):
    """``crash_at(step)``: ``train`` raises "simulated crash" right after the checkpoint it saves
    at ``step`` (the checkpoint written, the run not finished); undone with the test's monkeypatch."""

    def arm(step: int) -> None:
        original = _Run._checkpoint

        def checkpoint_then_crash(self, status="running"):
            original(self, status)
            if self.t == step:
                raise RuntimeError("simulated crash")

        monkeypatch.setattr(_Run, "_checkpoint", checkpoint_then_crash)

    return arm
