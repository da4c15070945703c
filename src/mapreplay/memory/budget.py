"""Byte budgets: ``capacity_bytes=`` on the row memories (FIFO, reservoir, coverage).

A budget is a number of bytes, or a string with a unit: ``B``, ``kB``, ``MB``, ``GB`` (powers of
1000) or ``KiB``, ``MiB``, ``GiB`` (powers of 1024), as ``"3.5MB"`` or ``"512 KiB"``. A memory
given one takes the largest capacity whose memory, full, holds at most that many bytes, every
array counted (rows, side tables, indexes, the map), and never grows past it: ``nbytes`` stays
within the budget at every moment."""

from __future__ import annotations

import re
from collections.abc import Callable
from decimal import Decimal, InvalidOperation
from typing import Any

from mapreplay.memory.checks import is_integer

UNITS = {"B": 1, "kB": 1000, "MB": 1000**2, "GB": 1000**3, "KiB": 1024, "MiB": 1024**2, "GiB": 1024**3}
MAX_BUDGET = 2**62  # bytes; row numbers are saved as int64
_PATTERN = re.compile(r"\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*([A-Za-z]*)\s*")


def parse_bytes(value: Any, name: str = "capacity_bytes") -> int:
    """A byte count from an integer or a string with a unit (``"3.5MB"``, ``"2 GiB"``, ``"1000"``);
    ``ValueError`` in one line for anything else: an unknown unit, a fraction of a byte, a
    negative or zero budget."""
    if is_integer(value):
        n = int(value)
    elif isinstance(value, str):
        m = _PATTERN.fullmatch(value)
        if m is None:
            raise ValueError(f"{name} must be a number of bytes with an optional unit "
                             f"({', '.join(UNITS)}), as '3.5MB'; got {value!r}")  # fmt: skip
        number, unit = m.group(1), m.group(2) or "B"
        if unit not in UNITS:
            raise ValueError(f"{name} has the unknown unit {unit!r} in {value!r}; the units are "
                             f"{', '.join(UNITS)} (kB, MB, GB: powers of 1000; KiB, MiB, GiB: "
                             "of 1024)")  # fmt: skip
        try:
            exact = Decimal(number) * UNITS[unit]
        except InvalidOperation as exc:  # (the pattern admits only decimal numbers)
            raise ValueError(f"{name} must be a number of bytes; got {value!r}") from exc
        if exact != exact.to_integral_value():
            raise ValueError(f"{name} must be a whole number of bytes; {value!r} is {exact} bytes")
        n = int(exact)
    else:
        raise ValueError(f"{name} must be an integer number of bytes or a string such as '3.5MB'; "
                         f"got {value!r}")  # fmt: skip
    if not 1 <= n < MAX_BUDGET:
        raise ValueError(f"{name} must be from 1 byte to below 2**62 bytes; got {value!r}")
    return n


def largest_capacity(full_nbytes: Callable[[int], int], budget: int, what: str) -> int:
    """The largest capacity ``C`` with ``full_nbytes(C) <= budget`` (``full_nbytes`` grows with
    ``C``, and ``full_nbytes(C) >= C``); ``ValueError`` naming ``what`` when not even one row
    fits."""
    one = full_nbytes(1)
    if one > budget:
        raise ValueError(f"capacity_bytes {budget:,} holds no row: {what} of one row takes {one:,} bytes")
    lo, hi = 1, budget + 1  # full_nbytes(lo) fits; full_nbytes(hi) >= hi > budget does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if full_nbytes(mid) <= budget:
            lo = mid
        else:
            hi = mid
    return lo


def resolve_capacity(
    capacity: Any, capacity_bytes: Any, default: int | None, full_nbytes: Callable[[int], int], what: str
) -> tuple[int, int | None]:
    """``(capacity, budget)`` from a memory's ``capacity`` and ``capacity_bytes`` keywords: one
    of them, not both (``ValueError`` naming both); neither gives ``default`` (``None``: one is
    required). The budget is ``None`` when the capacity was given in rows."""
    from mapreplay.memory.checks import check_capacity

    if capacity is not None and capacity_bytes is not None:
        raise ValueError(f"give capacity or capacity_bytes, not both; got capacity={capacity!r} and "
                         f"capacity_bytes={capacity_bytes!r}")  # fmt: skip
    if capacity_bytes is not None:
        budget = parse_bytes(capacity_bytes)
        return largest_capacity(full_nbytes, budget, what), budget
    if capacity is None:
        if default is None:
            raise ValueError("give capacity (rows) or capacity_bytes (a byte budget, as '3.5MB')")
        capacity = default
    return check_capacity(capacity), None


def format_bytes(n: int) -> str:
    """``3,520,000 B (3.36 MiB)``."""
    return f"{n:,} B ({n / 2**20:.2f} MiB)"
