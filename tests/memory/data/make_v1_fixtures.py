"""How the version-1 fixtures beside this file were made (run once, with the code of commit
da46280, the last to write format 1; kept for the record, not run by the tests).

gwr_v1.npz / fifo_v1.npz: a memory after the first 300 steps of `stream(0)`; *_v1_after.npz: what
that same code gave after feeding it steps 300-400 of the stream and sampling 32 transitions, so a
migrated file can be checked to continue exactly as the old code would have."""

import numpy as np

from mapreplay import FIFOReplay, GWRReplay


def stream(seed: int, steps: int = 400, d: int = 3, a: int = 2):
    """Episodes of a random walk (a reset every 40 steps, a few terminations)."""
    rng = np.random.default_rng(seed)
    out, s = [], rng.random(d).astype(np.float32)
    for t in range(steps):
        a_t = rng.uniform(-1, 1, a).astype(np.float32)
        s2 = (s + 0.15 * rng.standard_normal(d)).astype(np.float32)
        done = float(t % 97 == 96)
        out.append((s, a_t, s2, float(rng.standard_normal()), done))
        s = rng.random(d).astype(np.float32) if done or t % 40 == 39 else s2
    return out


if __name__ == "__main__":
    data = stream(0)
    gwr = GWRReplay(
        3,
        2,
        activation_threshold=0.9,
        habituation_threshold=0.7,
        context_depth=2,
        remove_isolated_nodes=True,
        seed=3,
    )
    fifo = FIFOReplay(3, 2, capacity=250, seed=3)
    for mem, name in ((gwr, "gwr"), (fifo, "fifo")):
        for tr in data[:300]:
            mem.add(*tr)
        mem.save(f"{name}_v1.npz")
        for tr in data[300:]:
            mem.add(*tr)
        b = mem.sample(32)
        extra = {}
        if name == "gwr":
            extra = dict(
                positions=mem.positions,
                edges=np.array(mem.num_edges),
                transitions=np.array(mem.num_transitions),
            )
        np.savez(
            f"{name}_v1_after.npz",
            n=np.array(len(mem)),
            states=b.states,
            actions=b.actions,
            next_states=b.next_states,
            rewards=b.rewards,
            dones=b.dones,
            **extra,
        )
        print(name, mem)
