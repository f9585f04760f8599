"""Online vs offline k-step expansion (paper Eq. methods_to_implement_multistep_backup, Fig. 5), the
pure parts of item 3 of :mod:`bench.measure.instruments`: the reservoir of replayed transitions, each
with a snapshot of the training env after its step, and the re-simulation of their k-step windows
with the current policy (the time-limit rule described there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from algorithms.buffer import ReplayBuffer, Windows


@dataclass
class Entry:
    """A reservoir item: the transition's step number (its id in the buffer) and s_{t+1}'s snapshot."""

    step: int
    snap: Any


@dataclass
class Reservoir:
    """Uniform sample of ``size`` items from a stream (Vitter's algorithm R) with its own RNG."""

    size: int
    rng: np.random.Generator
    items: list = field(default_factory=list)
    seen: int = 0

    def slot(self) -> int | None:
        """Offer the next stream item: the slot it goes to, or None if it is not kept."""
        self.seen += 1
        if len(self.items) < self.size:
            self.items.append(None)
            return len(self.items) - 1
        j = int(self.rng.random() * self.seen)
        return j if j < self.size else None


def online_windows(env, scaler, act_fn, snaps: list, offline: Windows, n: int, gamma: float,
                   ) -> tuple[Windows, np.ndarray, np.ndarray]:
    """k-step windows (k = 1..n) with the n−1 steps after (s_t, a_t) re-simulated online.

    For each entry i, ``snaps[i]`` is a snapshot of ``env`` at s_{t+1}; the first transition
    (s_t, a_t, r_t, s_{t+1}) comes from the replayed ``offline`` windows. From s_{t+1} the
    deterministic policy ``act_fn`` (obs -> action in [-1, 1]) acts for up to n−1 steps, stopping at
    termination or truncation. The transitions go into a small :class:`ReplayBuffer`, so the
    windows follow exactly the buffer's rules (DESIGN §1): a termination zeroes the bootstrap, a
    truncation keeps it. ``env``'s state afterwards is that of the last rollout (the caller restores).

    Returns (windows [M] for the M entries kept, kept mask [len(snaps)], hit_limit [M]: the rollout
    stopped at a time limit); an entry is dropped when the restored observation differs from the
    buffer's s_{t+1} (a bookkeeping guard).
    """
    from suites import restore

    buf = ReplayBuffer(max(len(snaps) * n, 1), offline.obs.shape[1], offline.action.shape[1])
    starts, kept, hit_limit = [], [], []
    for i, snap in enumerate(snaps):
        obs = np.asarray(restore(env, snap), dtype=np.float32)
        if not np.array_equal(obs, offline.next_obs[i, 0]):
            kept.append(False)
            continue
        kept.append(True)
        starts.append(len(buf))
        r0 = float(offline.returns[i, 0])
        buf.add(offline.obs[i], offline.action[i], r0, obs, False, False)
        ended, truncated = False, False
        for _ in range(n - 1):
            action = act_fn(obs)
            nxt, r, term, trunc, _ = env.step(scaler.to_env(action))
            buf.add(obs, action, float(r), nxt, bool(term), bool(trunc))
            if term or trunc:
                ended, truncated = True, bool(trunc) and not term
                break
            obs = np.asarray(nxt, dtype=np.float32)
        if not ended:
            buf.mark_truncated()  # the window stops here, bootstrap kept (like the newest transition)
        hit_limit.append(truncated)
    windows = buf.windows(np.asarray(starts, dtype=np.int64), n, gamma)
    return windows, np.asarray(kept, dtype=bool), np.asarray(hit_limit, dtype=bool)
