"""The compiled update of the BMU and its neighbours: float32 as numpy computes it, and float16
contexts rounded as numpy rounds them."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay.memory.map.adapt import adapt, to_half

F32, F16 = np.float32, np.float16

# (float32 value, float16 bits): exact values, halfway cases (ties to even), subnormals, the ends
HALF_CASES = [
    (0.0, 0x0000),
    (-0.0, 0x8000),
    (1.0, 0x3C00),
    (-2.5, 0xC100),
    (1 + 2**-11, 0x3C00),  # halfway between 1 and 1 + 2^-10: to the even one, 1
    (1 + 3 * 2**-11, 0x3C02),  # halfway between 1 + 2^-10 and 1 + 2^-9: to the even one
    (1 + 2**-11 + 2**-20, 0x3C01),  # just above halfway: up
    (2 - 2**-12, 0x4000),  # rounds up into the next binade
    (2**-24, 0x0001),  # the smallest subnormal
    (2**-25, 0x0000),  # halfway between 0 and 2^-24: to even, 0
    (3 * 2**-25, 0x0002),  # halfway between 1 and 2 subnormal steps: to even, 2
    (2**-14 - 2**-26, 0x0400),  # rounds up to the smallest normal
    (65504.0, 0x7BFF),  # the largest float16
    (65519.0, 0x7BFF),
    (65520.0, 0x7C00),  # halfway to 2^16: rounds to inf
    (-1e6, 0xFC00),
    (np.inf, 0x7C00),
]


@pytest.mark.parametrize(("value", "bits"), HALF_CASES)
def test_to_half_by_hand(value, bits):
    with np.errstate(over="ignore"):  # numpy warns where it rounds to inf
        want = int(np.array(value, F32).astype(F16).view(np.uint16))
    assert int(to_half(F32(value))) == bits == want


def test_to_half_is_numpys_rounding_on_many_values():
    rng = np.random.default_rng(0)
    v = np.concatenate([
        rng.normal(scale=s, size=20_000).astype(F32) for s in (1e-6, 1e-3, 1.0, 1e3, 7e4)
    ] + [rng.integers(0, 2**32, 50_000, dtype=np.uint64).astype(np.uint32).view(F32)])  # fmt: skip
    v = v[~np.isnan(v)]
    with np.errstate(over="ignore"):
        want = v.astype(F16).view(np.uint16)
    got = np.array([to_half(x) for x in v], np.uint16)
    np.testing.assert_array_equal(got, want)
    assert int(to_half(F32(np.nan))) & 0x7C00 == 0x7C00 and int(to_half(F32(np.nan))) & 0x3FF


def _numpy_update(w, ctx, h, b, nbrs, target, eps_b, eps_n, tau_b, tau_n, kappa):
    """The update as the numpy code wrote it (the specification the kernel must match)."""
    x, C = target[0], target[1:]
    step_b = F32(eps_b) * h[b]
    w[b] += step_b * (x - w[b])
    ctx[b] += step_b * (C - ctx[b])
    step_n = F32(eps_n) * h[nbrs]
    w[nbrs] += step_n[:, None] * (x - w[nbrs])
    ctx[nbrs] += step_n[:, None, None] * (C - ctx[nbrs])
    h[b] += F32(tau_b * kappa) * (1 - h[b]) - F32(tau_b)
    h[nbrs] += F32(tau_n * kappa) * (1 - h[nbrs]) - F32(tau_n)


def _kernel_update(w, ctx, h, b, nbrs, target, eps_b, eps_n, tau_b, tau_n, kappa):
    if ctx.dtype == F16:
        tables = (w, np.zeros((1, 1, 1), F32), ctx.view(np.uint16), True)
    else:
        tables = (w, ctx, np.zeros((1, 1, 1), np.uint16), False)
    adapt(b, np.asarray(nbrs, np.int64), target, *tables, h, F32(eps_b), F32(eps_n),
          F32(tau_b * kappa), F32(tau_b), F32(tau_n * kappa), F32(tau_n))  # fmt: skip


def test_adapt_by_hand():
    """b = 0 at the origin, h 1, eps_B 0.1, toward x = (1, 2): w_b = (0.1, 0.2), h_b = 0.7;
    neighbour 2 at (2, 2), h 0.5, eps_N 0.01: w = (1.995, 2), h = 0.5 + 0.105 * 0.5 - 0.1;
    node 1 (no neighbour) does not move."""
    w = np.array([[0, 0], [5, 5], [2, 2]], F32)
    ctx = np.array([[[0, 0]], [[5, 5]], [[2, 2]]], F32)  # K = 1
    h = np.array([1.0, 1.0, 0.5], F32)
    target = np.array([[1, 2], [1, 2]], F32)
    _kernel_update(w, ctx, h, 0, [2], target, 0.1, 0.01, 0.3, 0.1, 1.05)
    np.testing.assert_array_equal(w, np.array([[F32(0.1), F32(0.1) * F32(2)], [5, 5], [F32(1.995), 2]], F32))
    np.testing.assert_array_equal(ctx[:, 0], w)
    assert h[0] == F32(1.0) + (F32(0.315) * F32(0.0) - F32(0.3)) == F32(0.7)
    assert h[2] == F32(0.5) + (F32(0.105) * F32(0.5) - F32(0.1))
    assert h[1] == 1.0


@pytest.mark.parametrize("dtype", [F32, F16])
def test_adapt_is_the_numpy_update_bit_for_bit(dtype):
    rng = np.random.default_rng(3)
    w = rng.normal(size=(40, 5)).astype(F32)
    ctx = rng.normal(size=(40, 4, 5)).astype(dtype)
    h = rng.uniform(0.05, 1.0, 40).astype(F32)
    tables = [(w.copy(), ctx.copy(), h.copy()) for _ in range(2)]
    for _ in range(200):
        b = int(rng.integers(40))
        nbrs = np.array(sorted(set(rng.integers(0, 40, 5).tolist()) - {b}), np.int64)
        target = rng.normal(size=(5, 5)).astype(F32)
        _numpy_update(*tables[0], b, nbrs, target, 0.1, 0.001, 0.3, 0.1, 1.05)
        _kernel_update(*tables[1], b, nbrs, target, 0.1, 0.001, 0.3, 0.1, 1.05)
    for a, k in zip(tables[0], tables[1]):
        np.testing.assert_array_equal(a.view(np.uint8), k.view(np.uint8))
