"""The TorchRL plug-in is an optional extra: ``import mapreplay`` never imports TorchRL, and
importing the plug-in without it says how to install it."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

pytest.importorskip("torchrl")


def test_import_mapreplay_does_not_import_torchrl():
    code = (
        "import sys, mapreplay, mapreplay.integrations; "
        "print('torchrl' in sys.modules, 'tensordict' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False"


def test_missing_torchrl_says_how_to_install(monkeypatch):
    for name in [m for m in sys.modules if m.startswith(("torchrl.", "mapreplay.integrations.torchrl"))]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "torchrl", None)  # its import now fails
    with pytest.raises(
        ImportError,
        match=r"^mapreplay.integrations.torchrl needs TorchRL, an optional extra: "
        r"pip install mapreplay\[torchrl\]",
    ):
        importlib.import_module("mapreplay.integrations.torchrl")
