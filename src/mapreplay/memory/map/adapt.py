"""The update of the BMU and its neighbours (Algorithm 2, lines 12 and 15), compiled with numba.

    w_b += eps_B h_b (x - w_b),   c_{b,k} += eps_B h_b (C_k - c_{b,k})
    w_n += eps_N h_n (x - w_n),   c_{n,k} += eps_N h_n (C_k - c_{n,k})   (every neighbour n of b)
    h   += tau kappa (1 - h) - tau                                      (tau_B for b, tau_N for n)

Every step is float32 arithmetic in the order numpy's ``w[b] += step * (x - w[b])`` takes it (a
product, then a sum; no fused multiply-add), so the map is bit for bit what the numpy code made.
A float16 context is computed in float32 and rounded once, when stored, to the nearest float16
(ties to even), as numpy's assignment rounds it (:func:`to_half`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.search.distance import half_value


@numba.njit(cache=True)
def to_half(v):
    """The bits of the float16 nearest the float32 ``v`` (ties to even; beyond 65504 rounds to
    inf as IEEE does, and NaN stays NaN), as numpy's ``np.float16(v)``."""
    f = np.float64(v)  # exact: every float32 is a float64
    if f != f:
        return np.uint16(0x7E00)
    sign = 0x8000 if f < 0.0 or (f == 0.0 and math.copysign(1.0, f) < 0.0) else 0
    a = abs(f)
    if a >= 65520.0:  # halfway between 65504 (the largest float16) and 2^16: rounds to inf
        return np.uint16(sign | 0x7C00)
    if a < 2.0**-14:  # subnormal: a multiple of 2^-24 (1024 of them reach the smallest normal)
        q, e = a * 2.0**24, -15
    else:
        _, exp = math.frexp(a)  # a = m 2^exp, 0.5 <= m < 1
        e = exp - 1  # 2^e <= a < 2^(e + 1)
        q = a * 2.0 ** (10 - e)  # in [1024, 2048), exactly (a power-of-two scaling)
    r = math.floor(q)
    rest = q - r
    if rest > 0.5 or (rest == 0.5 and r % 2 == 1):
        r += 1
    m = int(r)
    if e == -15:  # m in [0, 1024]; 1024 is the smallest normal, whose bits are 1024 as well
        return np.uint16(sign | m)
    if m == 2048:  # rounded up to the next power of two
        m, e = 1024, e + 1
        if e > 15:
            return np.uint16(sign | 0x7C00)
    return np.uint16(sign | ((e + 15) << 10) | (m - 1024))


@numba.njit(cache=True, inline="always")
def _move(j, target, step, w, ctx32, ctx16, half):
    """Node j's position and contexts moved by ``step`` toward the input (float32)."""
    K1, d = target.shape
    for i in range(d):
        w[j, i] = w[j, i] + step * (np.float32(target[0, i]) - w[j, i])
    for k in range(1, K1):
        for i in range(d):
            t = np.float32(target[k, i])
            if half:
                c = np.float32(half_value(ctx16[j, k - 1, i]))
                ctx16[j, k - 1, i] = to_half(c + step * (t - c))
            else:
                c = ctx32[j, k - 1, i]
                ctx32[j, k - 1, i] = c + step * (t - c)


@numba.njit(cache=True)
def adapt(b, nbrs, target, w, ctx32, ctx16, half, h, eps_b, eps_n, hab_b, tau_b, hab_n, tau_n):
    """Move b and its neighbours ``nbrs`` toward ``target`` = (x, C_1..C_K) (float32), then
    habituate them; ``hab`` = fl32(tau kappa), every constant float32."""
    _move(b, target, eps_b * h[b], w, ctx32, ctx16, half)
    for n in nbrs:
        _move(n, target, eps_n * h[n], w, ctx32, ctx16, half)
    one = np.float32(1.0)
    h[b] = h[b] + (hab_b * (one - h[b]) - tau_b)
    for n in nbrs:
        h[n] = h[n] + (hab_n * (one - h[n]) - tau_n)
