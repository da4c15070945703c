"""storage_dtype="float16": states, next states and actions in half precision, rewards float32,
batches float32, values beyond float16's range refused before anything changes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mapreplay import CoverageReplay, FIFOReplay, MemoryFileError, ReservoirReplay

MAKERS = [
    lambda: FIFOReplay(3, 2, capacity=8, storage_dtype="float16"),
    lambda: FIFOReplay(3, 2, capacity=8, storage_dtype="float16", compact=True),
    lambda: ReservoirReplay(3, 2, capacity=8, storage_dtype="float16"),
    lambda: CoverageReplay(3, 2, capacity=32, storage_dtype="float16"),
]


@pytest.mark.parametrize("make", MAKERS)
def test_a_value_comes_back_as_float16_rounds_it(make):
    mem = make()
    s, a, s2 = [0.1, 1 / 3, 65504.0], [-2.0009765625, 1e-5], [1e-8, -70.07, 3.0]
    mem.add(s, a, s2, 0.1, False)
    b = mem.sample(5)
    assert all(x.dtype == np.float32 for x in b)
    f16 = np.float16
    assert b.states.tolist() == [[float(f16(v)) for v in s]] * 5
    assert b.states[0].tolist() == [0.0999755859375, 0.333251953125, 65504.0]
    assert b.actions[0].tolist() == [-2.0, 1.0013580322265625e-05]  # -2.0009765625 is a tie: to even
    assert b.next_states[0].tolist() == [0.0, -70.0625, 3.0]  # 1e-8 underflows to 0
    assert b.rewards[0, 0] == np.float32(0.1)  # rewards stay float32
    assert mem.rows.states.dtype == np.float16 and mem.rows.rewards.dtype == np.float32


@pytest.mark.parametrize("make", MAKERS)
@pytest.mark.parametrize(("field", "value"), [("state", 65520.0), ("next_state", -65520.0), ("action", 1e5)])
def test_beyond_float16_is_refused_and_changes_nothing(make, field, value):
    mem = make()
    mem.add([65504.0, -65504.0, 0.0], [1.0, 2.0], [1.0, 2.0, 3.0], 1.0, False)  # the extremes pass
    before = (len(mem), mem.nbytes, json.dumps(mem.rng.bit_generator.state), mem.rows.states.tobytes())
    args = {"state": [0.0, 0.0, 0.0], "action": [0.0, 0.0], "next_state": [0.0, 0.0, 0.0]}
    args[field] = [value] * (2 if field == "action" else 3)
    with pytest.raises(ValueError, match=rf"^{field} has a value beyond \+-65504, the largest float16 "
                                         r"\(storage_dtype='float16'\)") as err:  # fmt: skip
        mem.add(args["state"], args["action"], args["next_state"], 0.0, False)
    assert "\n" not in str(err.value)
    assert before == (
        len(mem),
        mem.nbytes,
        json.dumps(mem.rng.bit_generator.state),
        mem.rows.states.tobytes(),
    )


def test_the_compact_fifo_samples_the_plain_ones_batches_in_float16():
    rng = np.random.default_rng(3)
    plain = FIFOReplay(4, 2, capacity=300, seed=5, storage_dtype="float16")
    compact = FIFOReplay(4, 2, capacity=300, seed=5, storage_dtype="float16", compact=True)
    s = rng.normal(size=4)
    for t in range(2000):
        # next states a hair apart from the next state: equal once rounded to float16, so the
        # chain continues in both layouts exactly when the stored values are equal
        s2 = rng.normal(size=4) * 100
        ended = rng.random() < 0.05
        a = rng.normal(size=2)
        plain.add(s, a, s2, float(t), ended)
        compact.add(s, a, s2, float(t), ended)
        s = rng.normal(size=4) if ended or t % 7 == 0 else s2 * (1 + 1e-9)
        if t % 50 == 0:
            assert all(np.array_equal(x, y) for x, y in zip(plain.sample(64), compact.sample(64)))
    assert compact.nbytes < plain.nbytes


def test_storage_dtype_is_saved_and_old_files_load_as_float32(tmp_path):
    mem = FIFOReplay(3, 2, capacity=4, storage_dtype="float16")
    mem.add([0.1, 0.2, 0.3], [1, 2], [1, 2, 3], 1.0, False)
    mem.save(tmp_path / "f.npz")
    with np.load(tmp_path / "f.npz") as f:
        meta = json.loads(str(f["meta"]))
        assert (meta["version"], meta["storage_dtype"], f["states"].dtype) == (3, "float16", np.float16)
    back = FIFOReplay.load(tmp_path / "f.npz")
    assert back.storage_dtype == "float16" and back.sample(1).states.tolist() == mem.sample(1).states.tolist()
    # a file of the format before (version 2, no storage_dtype) is float32
    arrays = {k: v for k, v in np.load(tmp_path / "f.npz").items() if k != "meta"}
    arrays = {k: v.astype(np.float32) if v.dtype == np.float16 else v for k, v in arrays.items()}
    del meta["storage_dtype"], meta["capacity_bytes"]
    meta["version"] = 2
    np.savez(tmp_path / "v2.npz", meta=np.array(json.dumps(meta)), **arrays)
    old = FIFOReplay.load(tmp_path / "v2.npz")
    assert old.storage_dtype == "float32" and old.rows.states.dtype == np.float32
    # a float16 file whose header says float32 is refused, naming the array
    meta["version"], meta["storage_dtype"] = 3, "float32"
    arrays["states"] = arrays["states"].astype(np.float16)
    np.savez(tmp_path / "bad.npz", meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(MemoryFileError, match="array 'states' has dtype float16, expected float32"):
        FIFOReplay.load(tmp_path / "bad.npz")


def test_an_unknown_storage_dtype_is_refused():
    with pytest.raises(ValueError, match="storage_dtype must be one of float32, float16; got 'bfloat16'"):
        ReservoirReplay(3, 2, capacity=4, storage_dtype="bfloat16")
