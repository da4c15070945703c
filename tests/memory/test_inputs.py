"""What a user feeds the memories (issue 14, items 1-2): huge but finite values are handled
exactly or refused before anything changes; values of the wrong kind are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_gwr import check_invariants, edges, place

from mapreplay import FIFOReplay, GWRReplay, MemoryFileError, ReservoirReplay
from mapreplay.memory.base import MAX_BATCH
from mapreplay.memory.map.search.distance import brute_force

F32 = np.float32
MEMORIES = [GWRReplay, FIFOReplay, ReservoirReplay]


def make(cls, **kw):
    return cls(3, 2, capacity=100, **kw) if cls is ReservoirReplay else cls(3, 2, **kw)


def walk(mem, steps=40, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=mem.state_dim) * scale
    for _ in range(steps):
        s2 = s + rng.normal(size=mem.state_dim) * scale
        mem.add(s, rng.uniform(-1, 1, mem.action_dim), s2, float(rng.normal()), False)
        s = s2
    return s


def snapshot(mem, path):
    mem.save(path)
    with np.load(path) as f:
        return {k: f[k].copy() for k in f.files}


def unchanged(mem, before, path):
    after = snapshot(mem, path)
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)


def exact_search(mem, queries):
    """The cell search gives the brute-force BMU and second BMU for every query."""
    for q in queries:
        T = np.concatenate([q[None], np.zeros((mem.K, mem.state_dim))]).astype(np.float64)
        nodes = mem._nodes()
        assert mem.cells.search(T, nodes, mem.alpha)[:3] == brute_force(T, *nodes, mem.alpha, len(mem))


# ---------------------------------------------------------------------------------------------
# item 1: huge but finite values


def test_a_huge_state_moves_nodes_exactly_in_float32():
    # h_T 0.1: a fresh BMU (h = 1) learns even an input 1.9e38 away, so x - w_b = -1.9e38 and,
    # for the neighbour at 1e38, x - w_0 = -2e38: within float32 (3.4e38), as add's +-1e38 keeps it
    mem = GWRReplay(1, 1, activation_threshold=0.5, habituation_threshold=0.1, context_depth=0, seed=0)
    place(mem, [1e38], [9e37])
    mem.add([-1e38], [0.5], [-1e38], 2.0, False)
    # input 1 (unlinked): w_1 = 9e37 + 0.1 * 1 * (-1e38 - 9e37) = 7.1e37; w_0 = 1e38 - 0.001 * 2e38
    # input 2: w_1 = 7.1e37 + 0.1 * 0.7 * (-1.71e38) = 5.903e37; w_0 = 9.98e37 - 0.001 * 0.9 * 1.998e38
    np.testing.assert_allclose(mem.positions[:, 0], [9.962018e37, 5.903e37], rtol=1e-6)
    np.testing.assert_allclose(mem._h[:2], [0.8105, 0.4945], rtol=1e-6)
    assert edges(mem) == {(1, 1): 1}
    check_invariants(mem)
    b = mem.sample(3)
    np.testing.assert_allclose(b.states[:, 0], [5.903e37] * 3, rtol=1e-6)
    assert b.rewards.tolist() == [[2.0]] * 3


@pytest.mark.parametrize("huge", [1e20, 1e30, 1e38])
def test_huge_and_tiny_values_in_a_large_map_keep_it_usable(huge, tmp_path):
    """The issue's map of >= 256 nodes broke for good at one state of 1e20 (float32 squared
    norms overflowed); a map takes any value within +-1e38, exactly, also after save and load."""
    mem = GWRReplay(3, 2, activation_threshold=0.99, habituation_threshold=1.0, seed=0)
    s = walk(mem, 260)
    assert len(mem) >= 256 and mem.cells.n_cells > 1
    big = np.array([huge, 1e-30, -huge])
    mem.add(s, [0.0, 1.0], big, 1.0, False)
    mem.add(big, [0.0, 1.0], [-huge, huge, 1e-38], -1.0, False)
    mem.add([huge, huge, huge], [1e38, -1e38], [-huge, -huge, -huge], 1e38, True)
    assert any(np.array_equal(p, F32(big)) for p in mem.positions)  # inserted at exactly x
    walk(mem, 30, seed=1)
    check_invariants(mem)
    exact_search(mem, [np.zeros(3), F32(big), np.array([huge, 0, 0]), np.array([-huge, huge, 1.0])])
    mem.sample(64)
    mem.save(tmp_path / "m.npz")
    back = GWRReplay.load(tmp_path / "m.npz")
    walk(mem, 20, seed=2)
    walk(back, 20, seed=2)
    for x, y in zip(mem.sample(32), back.sample(32)):
        assert x.tobytes() == y.tobytes()
    check_invariants(back)


def test_float16_contexts_with_values_at_their_limit(tmp_path):
    mem = GWRReplay(2, 1, activation_threshold=0.99, context_dtype="float16", seed=0)
    s = walk(mem, 50)
    mem.add(s, [0.0], [65000.0, -65000.0], 0.0, False)
    mem.add([65000.0, -65000.0], [0.0], [-65000.0, 1e-7], 0.0, False)
    walk(mem, 20, seed=1)
    assert np.isfinite(mem._ctx[: len(mem)].astype(np.float32)).all()
    check_invariants(mem)
    mem.save(tmp_path / "m.npz")
    back = GWRReplay.load(tmp_path / "m.npz")
    walk(back, 10, seed=3)
    back.sample(8)
    check_invariants(back)


@pytest.mark.parametrize(
    "field, value",
    [
        ("state", [1.5e38, 0, 0]),
        ("next_state", [0, -float(np.finfo(F32).max), 0]),  # float32's largest: x - w would be -inf
        ("action", [2e38, 0]),
        ("reward", 1.01e38),
    ],
)
def test_a_map_refuses_values_beyond_its_limit_and_changes_nothing(field, value, tmp_path):
    mem = GWRReplay(3, 2, seed=0)
    walk(mem, 20)
    before = snapshot(mem, tmp_path / "a.npz")
    good = dict(state=np.zeros(3), action=np.zeros(2), next_state=np.ones(3), reward=0.0, done=False)
    message = rf"{field} .*(beyond|within) \+-1e\+38, the largest value a map takes"
    with pytest.raises(ValueError, match=message):
        mem.add(**{**good, field: value})
    unchanged(mem, before, tmp_path / "b.npz")
    mem.add(**good)  # and it goes on


@pytest.mark.parametrize("cls", [FIFOReplay, ReservoirReplay])
def test_rows_store_all_of_float32_and_refuse_what_it_cannot_hold(cls, tmp_path):
    mem = make(cls)
    top = F32(3.4028235e38)
    mem.add([top, -top, 1e-45], [top, 0], [0, 0, 0], 3.4e38, True)
    b = mem.sample(1)
    assert b.states.tolist() == [[top, -top, F32(1e-45)]] and b.rewards.tolist() == [[F32(3.4e38)]]
    before = snapshot(mem, tmp_path / "a.npz")
    with pytest.raises(ValueError, match=r"state has a value beyond \+-3.403e\+38, float32's range"):
        mem.add([1e39, 0, 0], [0, 0], [0, 0, 0], 0.0, False)
    with pytest.raises(ValueError, match=r"reward must lie within \+-3.40282e\+38, float32's range; got 1e"):
        mem.add([0, 0, 0], [0, 0], [0, 0, 0], 1e39, False)  # before: stored as inf
    unchanged(mem, before, tmp_path / "b.npz")


def test_a_header_with_a_non_finite_value_is_refused(tmp_path):
    p = tmp_path / "m.npz"
    walk(mem := GWRReplay(3, 2, seed=0), 10)
    mem.save(p)
    with np.load(p) as f:
        arrays = {k: f[k] for k in f.files}
    text = str(arrays["meta"])
    floats = [k for k, v in json.loads(text)["params"].items() if isinstance(v, float)]
    assert len(floats) == 9  # a_T, h_T, tau_b, tau_n, phi, beta, eps_b, eps_n, kappa
    for key in [*floats, "n", "node_capacity"]:
        for bad in ("NaN", "Infinity", "-Infinity", "1e999"):
            meta = json.loads(text)
            (meta["params"] if key in floats else meta)[key] = "@"
            arrays["meta"] = np.array(json.dumps(meta).replace('"@"', bad))
            np.savez(p, **arrays)
            with pytest.raises(MemoryFileError, match="non-finite|beyond float64"):
                GWRReplay.load(p)


def test_a_format_1_header_with_max_sqn_nan_is_refused(tmp_path):
    """The issue's case: format 1's header held max_sqn (gone from format 2)."""
    from pathlib import Path

    with np.load(Path(__file__).parent / "data" / "gwr_v1.npz") as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["meta"]))
    arrays["meta"] = np.array(json.dumps(meta).replace(f'"max_sqn": {meta["max_sqn"]}', '"max_sqn": NaN'))
    np.savez(tmp_path / "v1.npz", **arrays)
    with pytest.raises(MemoryFileError, match="NaN, a non-finite number"):
        GWRReplay.load(tmp_path / "v1.npz")


# ---------------------------------------------------------------------------------------------
# item 2: values of the wrong kind


@pytest.mark.parametrize("name", ["activation_threshold", "habituation_threshold", "kappa", "eps_b"])
@pytest.mark.parametrize("value", [True, "0.5", [0.9], np.array([0.9]), 0.5 + 0j, None])
def test_parameters_of_the_wrong_kind_are_refused(name, value):
    with pytest.raises(ValueError, match=rf"{name} must be a (real|single) number"):
        GWRReplay(3, 2, **{name: value})


def test_parameters_that_are_numbers_of_any_numeric_type_are_accepted():
    mem = GWRReplay(3, 2, activation_threshold=np.float32(0.5), habituation_threshold=1, kappa=np.array(1.5))
    assert (mem.a_T, mem.h_T, mem.params["kappa"]) == (0.5, 1.0, 1.5)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(kappa=0.5), "kappa must be at least 1"),  # h would tend to -1: steps eps h < 0
        (dict(kappa=3.0, tau_b=0.6), r"tau_b \* \(kappa - 1\) must be at most 1"),  # h would reach 1.2
        (dict(kappa=2.5, tau_n=0.7), r"tau_n \* \(kappa - 1\) must be at most 1"),
        (dict(context_depth=65), "context_depth must be at most 64"),
        (dict(max_edge_age=2**31), "max_edge_age must be at most 2,147,483,646"),
    ],
)
def test_parameters_that_would_let_habituation_or_ages_run_away_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GWRReplay(3, 2, **kwargs)
    GWRReplay(3, 2, kappa=2.0, tau_b=1.0, tau_n=1.0)  # tau (kappa - 1) = 1: h stays in [0, 1]


GOOD = dict(state=np.zeros(3), action=np.zeros(2), next_state=np.ones(3), reward=0.0, done=False)


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("reward", "3.5", "reward must be a real number"),
        ("reward", b"3.5", "reward must be a real number"),
        ("reward", True, "reward must be a real number"),
        ("reward", [3.5], "reward must be a single number"),
        ("reward", 2**1100, "reward must be finite"),
        ("done", "1", "done must be a real number"),
        ("done", "True", "done must be a real number"),
        ("done", None, "done must be a real number"),
        ("state", ["0.5", "1", "2"], r"state must be a numeric vector of shape \(3,\) \(numbers, not <U3"),
        ("action", [1 + 1j, 0], "action must be a numeric vector"),
        ("next_state", [[1.0], [2.0, 3.0]], "next_state must be a numeric vector"),
    ],
)
def test_inputs_of_the_wrong_kind_are_refused_and_change_nothing(cls, field, value, message, tmp_path):
    mem = make(cls)
    walk(mem, 5)
    before = snapshot(mem, tmp_path / "a.npz")
    with pytest.raises(ValueError, match=message):
        mem.add(**{**GOOD, field: value})
    unchanged(mem, before, tmp_path / "b.npz")


@pytest.mark.parametrize("cls", MEMORIES)
def test_inputs_of_numeric_types_are_accepted(cls):
    mem = make(cls)
    mem.add(np.zeros(3, np.int64), np.array([True, False]), [1, 2, 3], np.float32(1.5), np.bool_(True))
    mem.add([1.0, 2.0, 3.0], np.zeros(2, np.float16), np.ones(3), np.array(2), 1)
    assert sorted(mem.sample(64).rewards[:, 0].tolist())[0] >= 1.5


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize("size", [2**31, 2**40, MAX_BATCH + 1])
def test_sample_beyond_the_limit_is_a_value_error_naming_it(cls, size):
    mem = make(cls)
    walk(mem, 5)
    with pytest.raises(ValueError, match=r"batch_size must be at most 1,048,576 \(2\*\*20\)"):
        mem.sample(size)


def test_sample_at_the_limit_works():
    mem = FIFOReplay(1, 1, capacity=4)
    mem.add([0.0], [1.0], [2.0], 3.0, False)
    assert mem.sample(MAX_BATCH).states.shape == (MAX_BATCH, 1)


def test_a_chain_id_the_file_cannot_hold_is_refused_and_changes_nothing(tmp_path):
    mem = GWRReplay(3, 2, seed=0)
    walk(mem, 5)
    before = snapshot(mem, tmp_path / "a.npz")
    for bad in (2**63, 2**64, -1, 1.0, True, "0"):
        with pytest.raises(ValueError, match=r"chain must be an integer from 0 to 2\*\*63 - 1"):
            mem.add(**GOOD, chain=bad)
        with pytest.raises(ValueError, match="chain must be"):
            mem.end_chain(bad)
    unchanged(mem, before, tmp_path / "b.npz")
    top = 2**63 - 1
    mem.add(**GOOD, chain=np.uint64(top))
    mem.save(tmp_path / "c.npz")  # before: every save after add(chain=2**63) failed
    assert sorted(GWRReplay.load(tmp_path / "c.npz")._chains) == [0, top]


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize("dims", [(2**16 + 1, 2), (3, 2**16 + 1)])
def test_dimensions_beyond_the_limit_are_refused(cls, dims):
    with pytest.raises(ValueError, match=r"_dim must be at most 65,536 \(2\*\*16\)"):
        cls(*dims, capacity=10) if cls is ReservoirReplay else cls(*dims)


def test_the_map_keeps_no_reference_to_the_callers_arrays():
    """A caller that reuses its observation array in place must not change the map's memory of
    the last next_state (it held the caller's float32 array: the next add looked like a new
    episode, and input its state a second time)."""
    mem = GWRReplay(1, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0, seed=0)
    buf = np.array([1.0], F32)
    mem.add(np.array([0.0], F32), [0.0], buf, 0.0, False)
    s = buf.copy()
    buf[0] = 2.0  # the next observation, written into the same array
    mem.add(s, [0.0], buf, 0.0, False)
    assert mem.positions[2:].ravel().tolist() == [0.0, 1.0, 2.0]
    assert mem._h[: len(mem)].tolist() == [1.0] * 5  # [1.0] was input once, not re-input (h 0.7)
    assert edges(mem) == {(2, 3): 1, (3, 4): 1}


# check_vector's hot path (a float32 or float64 array of the right shape) must accept and refuse
# exactly what its full checks do, with the same messages: a list takes the full checks.
_EDGE_VALUES = [0.0, -0.0, 1.5, -2.0, 1e38, -1.01e38, 3.4e38, 3.5e38, 1e300, np.inf, -np.inf, np.nan]


@given(
    st.lists(st.sampled_from(_EDGE_VALUES) | st.floats(-1e39, 1e39), min_size=3, max_size=3),
    st.sampled_from([np.float32, np.float64]),
    st.sampled_from([None, 1e38, 65000.0]),
)
@settings(max_examples=300, deadline=None)
@pytest.mark.filterwarnings("error")  # and warns of nothing (a float64 past float32 is refused quietly)
def test_check_vector_fast_path_agrees_with_the_full_checks(values, dtype, limit):
    from mapreplay.memory.checks import check_vector

    with np.errstate(over="ignore"):
        arr = np.array(values, dtype=dtype)

    def outcome(v):
        try:
            return ("ok", check_vector("state", v, 3, limit, " (why)").tobytes())
        except ValueError as exc:
            return ("error", str(exc))

    assert outcome(arr) == outcome(arr.tolist())
