"""Uniform integers drawn inside compiled code, bit for bit as numpy's ``Generator.integers``.

A batch of the map draws twice from the memory's generator (its sources, then one integer below
each source's edge count), and each numpy call costs more than the arithmetic around it. A numba
kernel handed the ``Generator`` itself pays about as much again to unbox it. So a kernel is handed
two addresses instead (:func:`generator_pointers`): the bit generator's C ``next_uint32`` and its
state, which it calls through :func:`next_uint32`. The generator's own state moves on exactly as
if numpy had drawn: the same 32-bit words in the same order, and its half-used 64-bit word kept.

:func:`below` is numpy's ``integers(0, n)`` (int64) for ``1 <= n <= LIMIT``: numpy draws
``integers(0, n)`` as ``bounded_lemire_uint32(rng = n - 1)`` (Lemire, "Fast random integer
generation in an interval", 2019; numpy/random/src/distributions/distributions.c), one draw for
each value, array bounds or not, and none when ``n`` is 1. Above ``LIMIT`` numpy takes another
path, so callers draw such bounds with numpy. ``tests/memory/test_draws.py`` checks the values and
the generator's state against numpy's.

Not thread-safe: numpy's lock on the generator is not taken (no memory here is shared by threads).
"""

from __future__ import annotations

import ctypes

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

LIMIT = 0xFFFFFFFF  # the largest n below() draws as numpy does; numpy's 64-bit path starts above
_U32 = np.uint64(0xFFFFFFFF)


def generator_pointers(rng: np.random.Generator) -> tuple[int, int]:
    """The addresses of ``rng``'s ``next_uint32`` and of its state, for :func:`next_uint32`.

    They hold while ``rng`` lives; a generator made anew (loaded, unpickled) has other ones."""
    c = rng.bit_generator.ctypes
    fn = ctypes.cast(c.next_uint32, ctypes.c_void_p).value
    if fn is None:
        raise ValueError("the generator's bit generator has no next_uint32")
    return int(fn), int(c.state_address)


@intrinsic
def next_uint32(typingctx, fn, state):
    """``next_uint32(state)`` of the bit generator whose addresses these are."""
    sig = types.uint32(types.intp, types.intp)

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        f = builder.inttoptr(args[0], ir.FunctionType(ir.IntType(32), [vp]).as_pointer())
        return builder.call(f, [builder.inttoptr(args[1], vp)])

    return sig, codegen


@numba.njit(cache=True, inline="always")
def below(fn, state, n):
    """A uniform integer in ``[0, n)``, ``1 <= n <= LIMIT``, as ``Generator.integers(0, n)``
    draws it: Lemire's multiply, redrawn while the low word falls below ``2^32 mod n``."""
    if n == 1:
        return np.int64(0)  # numpy: a range of one value takes no draw
    excl = np.uint64(n)
    m = np.uint64(next_uint32(fn, state)) * excl
    left = m & _U32
    if left < excl:
        threshold = (_U32 - (excl - np.uint64(1))) % excl
        while left < threshold:
            m = np.uint64(next_uint32(fn, state)) * excl
            left = m & _U32
    return np.int64(m >> np.uint64(32))
