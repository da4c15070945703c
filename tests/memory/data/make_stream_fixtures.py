"""How the recorded streams and their expected hashes beside this file were made (kept for the
record; the tests read the files, they do not run this).

    # the streams: a window of each task's 100k-step FIFO run (benchmarks/README.md says how to
    # make those runs), the trained agent's states, in the arrays ../shared/data's stream has
    python tests/memory/data/make_stream_fixtures.py streams /work/streams
    # the hashes: with the code the map must stay identical to (the commit before issue 26)
    PYTHONPATH=/work/wt-base/src python tests/memory/data/make_stream_fixtures.py hashes

``stream_<task>.npz``: ``states, actions, next_states, rewards, terminated, truncated`` (a
transition is truncated where it did not terminate and the next one does not start from its next
state), ``env_id``, ``first`` (the window's first transition in the run). ``stream_hashes.json``:
for each setting of :data:`SETTINGS`, the hash of :func:`fingerprint` under the code that made it.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TASKS = {  # the stream's name: the run's task, the window's first transition and its length
    "InvertedPendulum": ("InvertedPendulum-v5", 60_000, 3000),
    "Reacher": ("Reacher-v5", 60_000, 3000),
    "HalfCheetah": ("HalfCheetah-v5", 60_000, 2000),
    "Walker2d": ("Walker2d-v5", 60_000, 2000),
}
# name: (task, chains, keywords of the map)
SETTINGS = {
    "ip96": ("InvertedPendulum", 1, {"activation_threshold": 0.96}),
    "ip92_f16": ("InvertedPendulum", 1, {"activation_threshold": 0.92, "context_dtype": "float16"}),
    "ip96_authors": ("InvertedPendulum", 1, {"activation_threshold": 0.96, "variant": "authors-code"}),
    "re55_2chains": ("Reacher", 2, {"activation_threshold": 0.55}),
    "hc55": ("HalfCheetah", 1, {"activation_threshold": 0.55}),
    "hc15_remove": (
        "HalfCheetah",
        1,
        {"activation_threshold": 0.15, "remove_isolated_nodes": True, "max_edge_age": 2, "eps_b": 0.3},
    ),  # fmt: skip
    "wa55_f16_edgecount": (
        "Walker2d",
        1,
        {"activation_threshold": 0.55, "context_dtype": "float16", "sampling": "edge-count"},
    ),  # fmt: skip
}


def load(task: str) -> dict[str, np.ndarray]:
    with np.load(HERE / f"stream_{task}.npz") as z:
        return {k: z[k] for k in z.files}


def feed(task: str, chains: int, kw: dict, tree_from: int | None = None):  # noqa: ANN201
    """A map fed the recorded stream of ``task`` (cut into ``chains`` runs fed side by side, each
    truncation ending its chain), sampled at every quarter; returns it and the batches."""
    from mapreplay import GWRReplay

    z = load(task)
    S, A, S2, R = z["states"], z["actions"], z["next_states"], z["rewards"]
    term, trunc = z["terminated"], z["truncated"]
    m = GWRReplay(S.shape[1], A.shape[1], seed=0, **kw)
    if tree_from is not None:
        m.cells.tree_from = tree_from
    part = len(S) // chains
    order = [(c * part + i, c) for i in range(part) for c in range(chains)]
    batches = []
    for k, (i, c) in enumerate(order):
        m.add(S[i], A[i], S2[i], float(R[i]), bool(term[i]), chain=c)
        if trunc[i]:
            m.end_chain(c)
        if (k + 1) % (len(order) // 4) == 0:
            batches.append(m.sample(32))
    return m, batches


def fingerprint(m, batches) -> str:  # noqa: ANN001
    """A hash of the map's nodes, both edge structures, the sampler's index and the batches."""
    from mapreplay.memory.map.gwr_file import state

    h = hashlib.sha256()
    meta, arrays = state(m)
    for key in sorted(arrays):
        h.update(key.encode())
        h.update(np.ascontiguousarray(arrays[key]).tobytes())
    h.update(json.dumps({k: v for k, v in meta.items() if k != "params"}, sort_keys=True).encode())
    for b in batches:
        for x in b:
            h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


def make_streams(root: Path) -> None:
    for task, (env, first, count) in TASKS.items():
        with np.load(root / f"{env}__fifo__0" / "memory.npz") as z:
            sl = slice(first, first + count + 1)
            S, A, S2 = z["states"][sl], z["actions"][sl], z["next_states"][sl]
            R, D = z["rewards"][sl, 0], z["dones"][sl, 0]
        term = D[:count] > 0
        trunc = ~term & np.any(S[1:] != S2[:count], axis=1)
        arrays = {
            "states": S[:count],
            "actions": A[:count],
            "next_states": S2[:count],
            "rewards": R[:count],
            "terminated": term.astype(np.uint8),
            "truncated": trunc.astype(np.uint8),
        }
        np.savez_compressed(
            HERE / f"stream_{task}.npz", **arrays, env_id=np.array(env), first=np.array(first)
        )
        ends = f"{int(term.sum())} terminated, {int(trunc.sum())} truncated"
        print(f"{task}: {count} transitions from {first}, {ends}")


def make_hashes() -> None:
    out = {}
    for name, (task, chains, kw) in SETTINGS.items():
        m, batches = feed(task, chains, kw)
        out[name] = {"nodes": len(m), "edges": m.num_edges, "hash": fingerprint(m, batches)}
        print(name, out[name])
    (HERE / "stream_hashes.json").write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    if sys.argv[1] == "streams":
        make_streams(Path(sys.argv[2]))
    else:
        make_hashes()
