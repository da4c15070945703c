"""Bit-identity of two versions of the map: the same streams fed to each; maps, batches and files hashed.

Each version runs in its own process (``PYTHONPATH`` set to its ``src``); for every setting below
it feeds a recorded stream (a FIFO ``memory.npz`` of a ``mapreplay train --memory fifo`` run, see
benchmarks/README.md) into a map, and hashes, as it goes: three ``sample(64)`` batches at every
quarter, the file's members and header at the half (the map is then saved, loaded, and the loaded
one goes on: files continue exactly), and at the end the node table, the file again, the counts and
the memory report but for the parts that hold the search's derived index (its bytes may differ).

    python benchmarks/check_identity.py --before /work/wt-base/src --after src \\
        [--streams /work/streams] [--scale 1.0] [--only ip96 hc55]

Prints one line per setting (its hash under each version) and exits 1 if any differ.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TASKS = {"ip": "InvertedPendulum-v5", "re": "Reacher-v5", "hc": "HalfCheetah-v5", "wa": "Walker2d-v5"}
# name: (task, transitions, chains, keywords); h_T is the map's default (0.8) unless given
SETTINGS: dict[str, tuple[str, int, int, dict]] = {
    "ip96": ("ip", 30_000, 1, {"activation_threshold": 0.96}),
    "ip92_f16": ("ip", 30_000, 1, {"activation_threshold": 0.92, "context_dtype": "float16"}),
    "ip96_authors": ("ip", 20_000, 1, {"activation_threshold": 0.96, "variant": "authors-code"}),
    "ip92_remove": (
        "ip",
        20_000,
        1,
        {"activation_threshold": 0.92, "remove_isolated_nodes": True, "max_edge_age": 2, "eps_b": 0.3},
    ),  # fmt: skip
    "re55": ("re", 20_000, 1, {"activation_threshold": 0.55}),
    "re55_f16_3chains": ("re", 20_000, 3, {"activation_threshold": 0.55, "context_dtype": "float16"}),
    "hc55": ("hc", 20_000, 1, {"activation_threshold": 0.55}),
    "hc15": ("hc", 20_000, 1, {"activation_threshold": 0.15}),
    "hc55_f16": ("hc", 15_000, 1, {"activation_threshold": 0.55, "context_dtype": "float16"}),
    "hc55_remove": (
        "hc",
        15_000,
        1,
        {"activation_threshold": 0.55, "remove_isolated_nodes": True, "eps_b": 0.3},
    ),  # fmt: skip
    "hc55_authors_2chains": ("hc", 15_000, 2, {"activation_threshold": 0.55, "variant": "authors-code"}),
    "wa55": ("wa", 20_000, 1, {"activation_threshold": 0.55}),
    "wa55_edgecount_4chains": ("wa", 15_000, 4, {"activation_threshold": 0.55, "sampling": "edge-count"}),
    "wa55_h65": ("wa", 15_000, 1, {"activation_threshold": 0.55, "habituation_threshold": 0.65}),
}
INDEX_PARTS = ("search and sampling indexes", "unused capacity")  # hold the derived index's bytes


def load_stream(path: Path) -> tuple[np.ndarray, ...]:
    with np.load(path, allow_pickle=False) as z:
        arrays = [z[k] for k in ("states", "actions", "next_states", "rewards")]
        arrays.append(z["dones"] if "dones" in z.files else z["terminated"])
    s, a, s2, r, d = (np.asarray(x, np.float32) for x in arrays)
    return s.reshape(len(s), -1), a.reshape(len(a), -1), s2.reshape(len(s2), -1), r.reshape(-1), d.reshape(-1)


def interleaved(n: int, chains: int) -> list[tuple[int, int]]:
    """(transition, chain): the first ``n`` transitions cut into ``chains`` runs fed side by side."""
    part = n // chains
    return [(c * part + i, c) for i in range(part) for c in range(chains)]


def _hash_file(h: Any, path: Path) -> None:
    with np.load(path, allow_pickle=False) as z:
        for key in sorted(z.files):
            a = z[key]
            h.update(f"{key}:{a.dtype.str}:{a.shape}".encode())
            h.update(np.ascontiguousarray(a).tobytes())


def worker(streams: Path, names: list[str], scale: float) -> dict[str, str]:
    from mapreplay import GWRReplay

    out = {}
    for name in names:
        task, steps, chains, kw = SETTINGS[name]
        S, A, S2, R, D = load_stream(streams / f"{TASKS[task]}__fifo__0" / "memory.npz")
        order = interleaved(max(chains, int(steps * scale)), chains)
        m = GWRReplay(S.shape[1], A.shape[1], seed=0, **kw)
        h = hashlib.sha256()
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "map.npz"
            for k, (i, c) in enumerate(order):
                m.add(S[i], A[i], S2[i], float(R[i]), float(D[i]), chain=c)
                if (k + 1) % (len(order) // 4) == 0:
                    for _ in range(3):
                        for x in m.sample(64):
                            h.update(x.tobytes())
                    h.update(repr((len(m), m.num_edges, m.num_transitions, m.last_bmus)).encode())
                if k + 1 == len(order) // 2:  # a file, and the loaded map goes on in its place
                    m.save(f)
                    _hash_file(h, f)
                    m = GWRReplay.load(f)
            n = len(m)
            for a in (m.nodes.w[:n], m.nodes.ctx[:n], m.nodes.h[:n], m.nodes.done[:n]):
                h.update(np.ascontiguousarray(a).tobytes())
            m.save(f)
            _hash_file(h, f)
        report = {k: v for k, v in m.memory_report().items() if k not in INDEX_PARTS}
        h.update(json.dumps(report, sort_keys=True).encode())
        out[name] = f"{h.hexdigest()[:16]} n={n} t={time.perf_counter() - t0:.0f}s"
        print(f"  {name}: {out[name]}", file=sys.stderr, flush=True)
    return out


def run(src: str, args: argparse.Namespace) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(Path(src).resolve())}
    cmd = [sys.executable, __file__, "--worker", "--streams", str(args.streams), "--scale", str(args.scale),
           "--only", *args.only]  # fmt: skip
    print(f"{src}:", file=sys.stderr, flush=True)
    res = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, check=True, text=True)
    return json.loads(res.stdout)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--before",
        help="the src folder of the version to compare against, or a JSON file "
        "of its hashes (written by --save)",
    )
    p.add_argument("--after", default=str(Path(__file__).resolve().parents[1] / "src"))
    p.add_argument("--streams", type=Path, default=Path("/work/streams"), help="folder of the four FIFO runs")
    p.add_argument("--scale", type=float, default=1.0, help="fraction of each setting's transitions")
    p.add_argument("--only", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--save", type=Path, help="also write the hashes (JSON) here")
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.streams, args.only, args.scale)))
        return 0
    after = run(args.after, args)
    if args.save:
        args.save.write_text(json.dumps(after, indent=1))
    if not args.before:
        for k, v in after.items():
            print(f"{k:<24} {v}")
        return 0
    if args.before.endswith(".json"):
        before = json.loads(Path(args.before).read_text())
    else:
        before = run(args.before, args)
    bad = 0
    for k in args.only:
        same = before[k].split()[0] == after[k].split()[0]
        bad += not same
        print(f"{k:<24} before {before[k]:<32} after {after[k]:<32} {'same' if same else 'DIFFERENT'}")
    print("all identical" if not bad else f"{bad} settings differ")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
