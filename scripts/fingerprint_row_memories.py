"""One hash of what the row memories do with a recorded stream: run it under two versions
(``PYTHONPATH=<version>/src``) and compare the lines, to show that a change leaves their batches,
rows and nodes as they were.

    PYTHONPATH=src python scripts/fingerprint_row_memories.py runs/HalfCheetah-v5__fifo__0/memory.npz

The stream's first 12,000 transitions (an episode ends every 1,000) go into three CoverageReplay
memories (float16 rows; node sampling; a byte budget), a float16 FIFO and a reservoir; hashed:
batches of 64 every 3,000 inputs (256 at the end for the FIFO and the reservoir), the coverage
memories' rows, the node of each row, their bytes, merges and activation threshold.
"""

from __future__ import annotations

import hashlib
import sys

from mapreplay import CoverageReplay, FIFOReplay, ReservoirReplay


def fingerprint(path: str) -> str:
    f = FIFOReplay.load(path)
    S, A, S2, R = f.states[:12000], f.actions[:12000], f.next_states[:12000], f.rewards[:12000, 0]
    d, a = S.shape[1], A.shape[1]
    h = hashlib.sha256()
    settings: tuple[dict, ...] = (
        {"capacity": 3000, "storage_dtype": "float16"},
        {"capacity": 2500, "sampling": "node"},
        {"capacity_bytes": 400_000},
    )
    for kw in settings:
        m = CoverageReplay(d, a, seed=3, **kw)
        for i in range(len(S)):
            m.add(S[i], A[i], S2[i], float(R[i]), i % 1000 == 999)
            if i % 3000 == 2999:
                for x in m.sample(64):
                    h.update(x.tobytes())
        h.update(m.node_of_rows().tobytes())
        h.update(m.rows.states[: len(m)].tobytes())
        h.update(str((m.nbytes, m.merges, m.activation_threshold)).encode())
    for cls, kw in (
        (FIFOReplay, {"capacity": 2000, "storage_dtype": "float16"}),
        (ReservoirReplay, {"capacity": 2000}),
    ):
        m = cls(d, a, seed=1, **kw)
        for i in range(6000):
            m.add(S[i], A[i], S2[i], float(R[i]), False)
        for x in m.sample(256):
            h.update(x.tobytes())
    return h.hexdigest()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: fingerprint_row_memories.py STREAM.npz (a --memory fifo run's memory.npz)")
    print(fingerprint(sys.argv[1]))
