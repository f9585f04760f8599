"""True bias against Monte-Carlo returns (TD3 paper, Fig. 1 methodology), the pure parts of item 4 of
:mod:`bench.measure.instruments`: the discounted return G_i of the rest of an episode, the states at
which Q is compared with it (the Monte-Carlo tail rule described there) and the statistics of Q − G.
"""

from __future__ import annotations

import math

import numpy as np


def discounted_returns(rewards_T: np.ndarray, gamma: float) -> np.ndarray:
    """G_i = Σ_{j=i}^{T-1} γ^{j−i} r_j [T] (float64): the return of the rest of the episode, cut at its end."""
    r = np.asarray(rewards_T, dtype=np.float64)
    g = np.zeros(len(r) + 1)
    for i in range(len(r) - 1, -1, -1):
        g[i] = r[i] + gamma * g[i + 1]
    return g[:-1]


def min_tail_steps(length: int, gamma: float, tol: float) -> int:
    """Steps a truncated G must cover: min(⌈log tol / log γ⌉, length // 2) (the tail rule above)."""
    need = math.inf if gamma >= 1.0 else math.ceil(math.log(tol) / math.log(gamma))
    return int(min(need, length // 2))


def bias_state_indices(length: int, terminated: bool, count: int, gamma: float, tol: float) -> np.ndarray:
    """Up to ``count`` evenly spaced state indices of an episode of ``length`` steps.

    Every state if the episode terminated; if it was cut by the time limit, only states whose
    rest of the episode covers at least :func:`min_tail_steps` steps.
    """
    last = length - 1 if terminated else length - max(min_tail_steps(length, gamma, tol), 1)
    last = max(last, 0)
    return np.unique(np.linspace(0, last, num=min(count, last + 1)).round().astype(np.int64))


def bias_stats(q_M: np.ndarray, g_M: np.ndarray) -> dict[str, float | None]:
    """Mean and std of Q − G and of (Q − G)/|mean G| over M states; relative ones None if mean G = 0."""
    q, g = np.asarray(q_M, dtype=np.float64), np.asarray(g_M, dtype=np.float64)
    d = q - g
    scale = abs(g.mean())
    rel = d / scale if scale > 1e-12 else None
    return {
        "bias_mean": float(d.mean()),
        "bias_std": float(d.std()),
        "bias_rel_mean": None if rel is None else float(rel.mean()),
        "bias_rel_std": None if rel is None else float(rel.std()),
        "q_eval_mean": float(q.mean()),
        "mc_return_mean": float(g.mean()),
    }
