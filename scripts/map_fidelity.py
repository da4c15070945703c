"""How far the map's transitions are from the real ones: a recorded stream goes into GWR-R at
each given (a_T, h_T), and a batch drawn from the map is set against the stream's transition whose
state is nearest each sampled state.

    PYTHONPATH=src python scripts/map_fidelity.py runs/HalfCheetah-v5__fifo__0/memory.npz \
        --inputs 5000 --thresholds 1.0,1.0 0.15,1.0 0.15,0.8

The stream is a FIFO memory file (``mapreplay train --memory fifo``); an episode ends every
``--episode`` inputs. Printed per setting: nodes, and the medians over ``--batch`` sampled
transitions of the state's distance to that nearest real state, of the next state's distance to
that transition's next state, of the largest action difference and of the reward difference, and
the correlation of the rewards. A map that keeps every state (h_T 1 at a low a_T on HalfCheetah)
gives zeros; docs/torchrl.md reads these figures for the map at h_T 0.8.
"""

from __future__ import annotations

import argparse

import numpy as np

from mapreplay import FIFOReplay, GWRReplay


def fidelity(
    path: str, inputs: int, episode: int, a_T: float, h_T: float, batch: int, seed: int = 0
) -> dict[str, float]:
    f = FIFOReplay.load(path)
    S, A, S2, R = f.states[:inputs], f.actions[:inputs], f.next_states[:inputs], f.rewards[:inputs, 0]
    m = GWRReplay(S.shape[1], A.shape[1], activation_threshold=a_T, habituation_threshold=h_T, seed=seed)
    for t in range(len(S)):
        m.add(S[t], A[t], S2[t], float(R[t]), 0.0)
        if (t + 1) % episode == 0:
            m.end_chain()
    b = m.sample(batch)
    dist = np.linalg.norm(b.states[:, None] - S[None], axis=-1)
    k = dist.argmin(1)
    return {
        "nodes": float(len(m.positions)),
        "state": float(np.median(dist.min(1))),
        "next_state": float(np.median(np.linalg.norm(b.next_states - S2[k], axis=-1))),
        "action": float(np.median(np.abs(b.actions - A[k]).max(1))),
        "reward": float(np.median(np.abs(b.rewards[:, 0] - R[k]))),
        "reward_corr": _corr(b.rewards[:, 0], R[k]),
    }


def _corr(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson's r; NaN where either side is constant (it has none)."""
    return float(np.corrcoef(x, y)[0, 1]) if x.std() > 0 and y.std() > 0 else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("memory_file")
    ap.add_argument("--inputs", type=int, default=5000)
    ap.add_argument("--episode", type=int, default=1000, help="inputs per episode")
    ap.add_argument("--batch", type=int, default=2000, help="sampled transitions")
    ap.add_argument("--thresholds", nargs="+", default=["1.0,1.0", "0.15,1.0", "0.15,0.8"], help="a_T,h_T")
    args = ap.parse_args(argv)
    print(f"{'a_T':>5} {'h_T':>5} | {'nodes':>6} | state  next state  action  reward  reward corr")
    for pair in args.thresholds:
        a_T, h_T = (float(x) for x in pair.split(","))
        r = fidelity(args.memory_file, args.inputs, args.episode, a_T, h_T, args.batch)
        print(f"{a_T:>5} {h_T:>5} | {r['nodes']:>6.0f} | {r['state']:.3f}  {r['next_state']:>10.3f}  "
              f"{r['action']:.3f}   {r['reward']:.3f}   {r['reward_corr']:.4f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
