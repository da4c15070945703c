"""A project memory file as one entry of a TorchRL ``state_dict``: the bytes of its ``.npz`` (no
pickle) as a uint8 tensor, and back through the same checked loader that reads the file, so a
``state_dict`` round-trips exactly and a damaged one is refused as a damaged file is."""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch

T = TypeVar("T")

__all__ = ["file_tensor", "from_file_tensor"]


def file_tensor(save: Callable[[Path], None]) -> torch.Tensor:
    """The bytes ``save(path)`` writes to an ``.npz``, as a uint8 tensor."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "state.npz"
        save(path)
        return torch.frombuffer(bytearray(path.read_bytes()), dtype=torch.uint8)


def from_file_tensor(load: Callable[[Path], T], data: Any) -> T:
    """What ``load(path)`` reads from the ``.npz`` whose bytes are ``data`` (:func:`file_tensor`)."""
    if not isinstance(data, torch.Tensor) or data.dtype != torch.uint8 or data.ndim != 1:
        raise ValueError(
            f"expected the bytes of a memory file as a 1-d uint8 tensor; got {type(data).__name__}"
        )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "state.npz"
        path.write_bytes(data.cpu().numpy().tobytes())
        return load(path)
