"""Input checks shared by every memory: each returns a clean value or raises ``ValueError``
saying what was expected (re-exported by :mod:`mapreplay.memory.base`)."""

from __future__ import annotations

import math
import numbers
from typing import Any, TypeGuard

import numba
import numpy as np

FLOAT32_MAX = float(np.finfo(np.float32).max)  # 3.4e38: memories store float32
FLOAT16_MAX = 65504.0  # the largest float16; storage_dtype="float16" rows refuse values beyond it
STORAGE_DTYPES = ("float32", "float16")  # what the row memories store states and actions in
MAX_DIM = 2**16  # state_dim and action_dim: a memory of vectors (a first allocation stays < 1 GiB)
MAX_BATCH = 2**20  # transitions a sample() call returns (1,048,576; sample more in several calls)
MAX_CHAIN = 2**63 - 1  # chain ids are saved as int64 (chain_id)
_NUMERIC_KINDS = "biuf"  # bool, signed and unsigned integers, floats: what a vector may hold


_FAST_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))  # what an environment hands over


@numba.njit(cache=True)
def _to_float32_within(value: np.ndarray, bound: float, out: np.ndarray) -> bool:
    """``out = float32(value)``; whether every component is within +-bound (NaN fails, and so
    does inf, as bound is finite). The cast rounds as numpy's does, without its overflow warning."""
    for i in range(len(value)):
        v = np.float32(value[i])
        out[i] = v
        if not abs(v) <= bound:
            return False
    return True


@numba.njit(cache=True)
def same_vector(a: np.ndarray, b: np.ndarray) -> bool:
    """``np.array_equal`` for two float32 vectors of one shape, without its numpy calls (every
    add asks whether its state continues the chain)."""
    for i in range(len(a)):
        if a[i] != b[i]:
            return False
    return True


def check_vector(name: str, value: Any, dim: int, limit: float | None = None, why: str = "") -> np.ndarray:
    """``value`` as a new finite float32 vector of shape ``(dim,)``; with ``limit``, also no
    component beyond ``+-limit`` (``why`` says why, in the message)."""
    if type(value) is np.ndarray and value.shape == (dim,) and value.dtype in _FAST_DTYPES:
        # the hot path (every add): one compiled pass instead of several numpy reductions. A float32
        # is finite exactly when it is within +-FLOAT32_MAX, and a float64 beyond float32's range
        # becomes inf here, so this passes exactly the inputs the checks below pass; any other
        # input goes through them and gets their message
        out = np.empty(dim, np.float32)
        if _to_float32_within(value, FLOAT32_MAX if limit is None else min(limit, FLOAT32_MAX), out):
            return out
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged lists
        raise ValueError(f"{name} must be a numeric vector of shape ({dim},); got {value!r}") from exc
    if arr.dtype.kind not in _NUMERIC_KINDS:
        raise ValueError(
            f"{name} must be a numeric vector of shape ({dim},) (numbers, not {arr.dtype} values); "
            f"got {value!r}"
        )
    if arr.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},); got shape {arr.shape}")
    if arr.dtype.kind == "f" and arr.dtype.itemsize > 4 and not np.abs(arr).max() <= FLOAT32_MAX:
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite; got NaN or infinite values in {arr.tolist()}")
        raise ValueError(
            f"{name} has a value beyond +-{FLOAT32_MAX:.4g}, float32's range, which the memory stores "
            f"states and actions in; got {arr.tolist()}"
        )
    out = arr.astype(np.float32)  # a copy: the memory never keeps the caller's array
    if not np.isfinite(out).all():
        raise ValueError(f"{name} must be finite; got NaN or infinite values in {out.tolist()}")
    if limit is not None and not np.abs(out).max() <= limit:
        raise ValueError(f"{name} has a value beyond +-{limit:g}{why}; got {out.tolist()}")
    return out


def _number(name: str, value: Any) -> float:
    """A real number (int, float, numpy integer or float, or a 0-d numeric array) as a float;
    refuses bools, strings, sequences and complex numbers."""
    if isinstance(value, (str, bytes, bool, np.bool_)) or isinstance(value, complex):
        raise ValueError(f"{name} must be a real number (an int or a float); got {value!r}")
    if isinstance(value, numbers.Real):
        try:
            return float(value)
        except OverflowError as exc:  # an int beyond float64
            raise ValueError(f"{name} must be finite; got {value!r}") from exc
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number (an int or a float); got {value!r}") from exc
    if arr.ndim != 0:
        raise ValueError(f"{name} must be a single number, not a sequence; got shape {arr.shape}: {value!r}")
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a real number (an int or a float); got {value!r} ({arr.dtype})")
    return float(arr)


def check_scalar(name: str, value: Any, limit: float | None = None, why: str = "") -> float:
    """``value`` as a finite Python float (bools, strings and sequences refused); with ``limit``,
    also within ``+-limit`` (``why`` says why, in the message)."""
    out = value if type(value) is float else _number(name, value)  # (a plain float: the hot path)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite; got {out}")
    if limit is not None and abs(out) > limit:
        raise ValueError(f"{name} must lie within +-{limit:g}{why}; got {out:g}")
    return out


def check_reward(value: Any, limit: float = FLOAT32_MAX, why: str = ", float32's range") -> float:
    """A reward: a finite number within ``+-limit`` (by default float32's range)."""
    return check_scalar("reward", value, limit, why)


def check_done(value: Any) -> float:
    """``value`` as 0.0 or 1.0 (a bool or the numbers 0 and 1; not a string)."""
    if isinstance(value, (bool, np.bool_)):
        return float(value)
    if isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype == bool:
        return float(value)
    out = check_scalar("done", value)
    if out not in (0.0, 1.0):
        raise ValueError(f"done must be 0/1 or a bool (terminated); got {out}")
    return out


def is_integer(value: Any) -> TypeGuard[int | np.integer]:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer))


def check_batch_size(batch_size: Any) -> int:
    if not is_integer(batch_size) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer; got {batch_size!r}")
    if batch_size > MAX_BATCH:
        raise ValueError(
            f"batch_size must be at most {MAX_BATCH:,} (2**20) transitions a call; got {int(batch_size):,} "
            "(sample in several calls)"
        )
    return int(batch_size)


def check_dim(name: str, value: Any) -> int:
    if not is_integer(value) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    if value > MAX_DIM:
        raise ValueError(f"{name} must be at most {MAX_DIM:,} (2**16); got {value!r}")
    return int(value)


def check_capacity(value: Any) -> int:
    """A row capacity: a positive integer below 2**62 (row numbers are saved as int64)."""
    if not is_integer(value) or value < 1:
        raise ValueError(f"capacity must be a positive integer; got {value!r}")
    if value >= 2**62:
        raise ValueError(f"capacity must be below 2**62; got {value!r}")
    return int(value)


def check_chain(chain: Any) -> int:
    """A chain id: an integer in [0, 2**63 - 1], what a memory file's int64 ``chain_id`` holds."""
    if not is_integer(chain) or not 0 <= chain <= MAX_CHAIN:
        raise ValueError(f"chain must be an integer from 0 to 2**63 - 1 (saved as int64); got {chain!r}")
    return int(chain)


def check_storage_dtype(value: Any) -> np.dtype:
    """``storage_dtype``: ``"float32"`` (the default) or ``"float16"`` (half the bytes of states,
    next states and actions; rewards and dones stay as they are)."""
    if not isinstance(value, str) or value not in STORAGE_DTYPES:
        raise ValueError(f"storage_dtype must be one of {', '.join(STORAGE_DTYPES)}; got {value!r}")
    return np.dtype(value)


def row_limit(dtype: np.dtype) -> tuple[float | None, str]:
    """The bound ``check_vector`` applies to a row memory's states and actions in ``dtype``, and
    why (None: float32's own range, which every finite float32 is within)."""
    if dtype == np.float16:
        return (
            FLOAT16_MAX,
            ", the largest float16 (storage_dtype='float16'); scale the values or store float32",
        )
    return None, ""
