"""Replay buffer that serves k-step windows for every k = 1..n at once (DESIGN §1).

A window starting at stored transition t *stops* after the first transition (inclusive) that is
terminated, truncated, or the newest one stored. With m_k = min(k, steps until it stops)::

    returns[:, k-1]  = Σ_{i<m_k} γ^i r_{t+i}                       (Eq. n_step_return)
    next_obs[:, k-1] = next_obs of transition t+m_k-1
    discount[:, k-1] = γ^{m_k}, or 0 if transition t+m_k-1 is terminated

so the k-step backup of the paper's Eq. (n_step_bootstrapped_backup_target) is
``returns[:, k-1] + discount[:, k-1] * V'(next_obs[:, k-1])`` for every learner. Truncation (time
limit) stops the sum but keeps the bootstrap; only termination zeroes it.

Memory layout: every observation is stored once. ``R = capacity + 1`` physical rows hold
``obs [R, obs_dim]``, ``action [R, act_dim]``, ``reward [R]``, ``terminated [R]``, ``truncated [R]``.
Transition i (insertion order, 0 = oldest) lives at row ``(pos - size + i) % R``. The successor
observation of a row r that did not end is ``obs[(r + 1) % R]`` (pre-written on add, also for the
newest transition: at most ``capacity`` of the ``R`` rows are live). The next observation of a row
that ended (terminated or truncated) goes to a small side pool of final observations.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from numbers import Integral

import numpy as np


@dataclass
class Windows:
    """k-step windows for k = 1..n at B start transitions (float32 unless noted).

    obs [B, obs_dim], action [B, act_dim]: s_t, a_t.
    returns [B, n]: ``returns[:, k-1] = Σ_{i<m_k} γ^i r_{t+i}``.
    next_obs [B, n, obs_dim]: the state to bootstrap the k-step backup from.
    discount [B, n]: γ^{m_k}, or 0 where the window ended in a termination.
    indices (int64) [B]: start indices in insertion order (0 = oldest stored).
    steps (int64) [B, n]: m_k, the number of rewards summed into ``returns[:, k-1]``.
    """

    obs: np.ndarray
    action: np.ndarray
    returns: np.ndarray
    next_obs: np.ndarray
    discount: np.ndarray
    indices: np.ndarray
    steps: np.ndarray


def _positive_int(x, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, Integral) or x < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {x!r}")
    return int(x)


def _check_gamma(gamma) -> float:
    g = float(gamma)
    if not 0.0 <= g <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma!r}")
    return g


class ReplayBuffer:
    """FIFO replay of single transitions, sampled as k-step windows (DESIGN §1).

    Args:
        capacity: maximum number of stored transitions; the oldest is evicted beyond it.
        obs_dim, act_dim: flat observation / action sizes.
        seed: seed of the buffer's own ``np.random.Generator`` used by :meth:`sample`.
        cross_truncation: REPRODUCTION ONLY, off by default. When True, windows run through
            truncated (time-limit) transitions into the next episode, as the paper's reference code
            does; they still stop at terminations and at the newest transition. This mixes two
            episodes in one return and is not a correct n-step target; use it only to reproduce the
            paper's numbers.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int | np.random.SeedSequence = 0,
                 cross_truncation: bool = False):
        self.capacity = _positive_int(capacity, "capacity")
        self.obs_dim = _positive_int(obs_dim, "obs_dim")
        self.act_dim = _positive_int(act_dim, "act_dim")
        self.cross_truncation = bool(cross_truncation)
        self._R = self.capacity + 1
        self._allocate()
        self.rng = np.random.default_rng(seed)

    def _allocate(self) -> None:
        R = self._R
        self.obs = np.zeros((R, self.obs_dim), dtype=np.float32)
        self.action = np.zeros((R, self.act_dim), dtype=np.float32)
        self.reward = np.zeros(R, dtype=np.float32)
        self.terminated = np.zeros(R, dtype=bool)
        self.truncated = np.zeros(R, dtype=bool)
        self.pos = 0  # next row to write
        self.size = 0  # stored transitions
        # side pool of final observations of rows that ended: _final_ref[row] indexes _final_obs
        self._final_obs = np.zeros((16, self.obs_dim), dtype=np.float32)
        self._final_ref = np.full(R, -1, dtype=np.int64)
        self._free: list[int] = []
        self._pool_used = 0  # pool entries ever handed out (the rest of _final_obs is unused)

    def __len__(self) -> int:
        return self.size

    # ------------------------------------------------------------------ pool of final observations

    def _pool_put(self, row: int, final_obs: np.ndarray) -> None:
        if self._free:
            ref = self._free.pop()
        else:
            if self._pool_used == len(self._final_obs):
                grown = np.zeros((2 * len(self._final_obs), self.obs_dim), dtype=np.float32)
                grown[: self._pool_used] = self._final_obs
                self._final_obs = grown
            ref = self._pool_used
            self._pool_used += 1
        self._final_obs[ref] = final_obs
        self._final_ref[row] = ref

    def _pool_free(self, row: int) -> None:
        ref = int(self._final_ref[row])
        if ref >= 0:
            self._free.append(ref)
            self._final_ref[row] = -1

    def _newest_row(self) -> int:
        return (self.pos - 1) % self._R

    def _ended(self, row: int) -> bool:
        return bool(self.terminated[row] or self.truncated[row])

    # ------------------------------------------------------------------ writing

    def add(self, obs, action, reward, next_obs, terminated, truncated) -> None:
        """Store one transition: obs [obs_dim], action [act_dim], scalar reward, next_obs [obs_dim].

        For a transition that did not end, the next ``add`` must start from its ``next_obs``
        (otherwise ValueError: call :meth:`mark_truncated` first, e.g. after resuming a run).
        """
        obs = np.asarray(obs, dtype=np.float32).reshape(-1)
        next_obs = np.asarray(next_obs, dtype=np.float32).reshape(-1)
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if obs.shape != (self.obs_dim,) or next_obs.shape != (self.obs_dim,):
            raise ValueError(f"obs and next_obs must have {self.obs_dim} entries, got "
                             f"{obs.shape} and {next_obs.shape}")
        if action.shape != (self.act_dim,):
            raise ValueError(f"action must have {self.act_dim} entries, got {action.shape}")
        reward = np.asarray(reward, dtype=np.float32).reshape(())
        terminated, truncated = bool(terminated), bool(truncated)
        r = self.pos
        continues = self.size > 0 and not self._ended(self._newest_row())
        if continues and not np.array_equal(self.obs[r], obs, equal_nan=True):
            raise ValueError("obs differs from the previous transition's next_obs, but that "
                             "transition did not end; call mark_truncated() first")
        if self.size == self.capacity:  # evict the oldest, whose row (r+1) % R is reused below
            self._pool_free((r + 1) % self._R)
            self.size -= 1
        self._pool_free(r)  # defensive: row r is never live here
        self.obs[r] = obs
        self.action[r] = action
        self.reward[r] = reward
        self.terminated[r] = terminated
        self.truncated[r] = truncated
        if terminated or truncated:
            self._pool_put(r, next_obs)
        else:
            self.obs[(r + 1) % self._R] = next_obs
        self.pos = (r + 1) % self._R
        self.size += 1

    def mark_truncated(self) -> None:
        """Mark the newest transition truncated (a resumed run starts a fresh episode).

        Its pre-written next observation moves into the pool, so its bootstrap is kept. No-op on an
        empty buffer or if the newest transition already ended.
        """
        if self.size == 0:
            return
        row = self._newest_row()
        if self._ended(row):
            return
        self.truncated[row] = True
        self._pool_put(row, self.obs[self.pos].copy())

    # ------------------------------------------------------------------ reading

    def windows(self, indices, n: int, gamma: float) -> Windows:
        """k-step windows for k = 1..n starting at ``indices`` [B] (0 = oldest stored transition)."""
        n = _positive_int(n, "n")
        gamma = _check_gamma(gamma)
        t = np.asarray(indices)
        if t.ndim != 1 or not (np.issubdtype(t.dtype, np.integer) or t.size == 0):
            raise ValueError(f"indices must be a 1-D integer array, got dtype {t.dtype} shape {t.shape}")
        t = t.astype(np.int64)
        if t.size and (t.min() < 0 or t.max() >= self.size):
            raise ValueError(f"indices must lie in [0, {self.size}), got range [{t.min()}, {t.max()}]")
        if n == 1:
            return self._one_step(t, gamma)
        return self._windows(t, n, gamma)

    def _one_step(self, t: np.ndarray, gamma: float) -> Windows:
        """:meth:`windows` for n = 1 with a third of the array operations (the general path's stop and
        cumulative-sum machinery is the identity for one step; ``tests/test_buffer.py`` holds them equal)."""
        rows = (self.pos - self.size + t) % self._R
        term = self.terminated[rows]
        next_obs = self.obs[(rows + 1) % self._R]
        ended = term | self.truncated[rows]
        if ended.any():
            next_obs[ended] = self._final_obs[self._final_ref[rows[ended]]]
        return Windows(obs=self.obs[rows], action=self.action[rows], returns=self.reward[rows][:, None],
                       next_obs=next_obs[:, None], discount=np.where(term, 0.0, gamma).astype(np.float32)[:, None],
                       indices=t, steps=np.ones((len(t), 1), dtype=np.int64))

    def _windows(self, t: np.ndarray, n: int, gamma: float) -> Windows:
        R, size, base = self._R, self.size, self.pos - self.size
        j = np.arange(n)
        rows = (base + np.minimum(t[:, None] + j, size - 1)) % R  # [B, n] (clamped at the newest transition)
        stop = self.terminated[rows]  # [B, n]: the window ends after this step (a fresh array)
        if not self.cross_truncation:
            stop |= self.truncated[rows]
        # m = steps until the window stops: through its first stop, or to the newest transition, or n
        length = np.minimum(np.where(stop.any(axis=1), stop.argmax(axis=1) + 1, n), size - t)  # [B], >= 1
        steps = np.minimum(j + 1, length[:, None])  # m_k [B, n]
        alive = j < length[:, None]  # step j is inside the window
        gpow = gamma ** np.arange(n + 1, dtype=np.float64)
        returns = np.cumsum(np.where(alive, self.reward[rows] * gpow[:n], 0.0), axis=1)
        last = (base + t[:, None] + steps - 1) % R  # row of transition t+m_k-1 (t+m_k-1 ≤ size-1: no clamp)
        term_last = self.terminated[last]
        discount = np.where(term_last, 0.0, gpow[steps])
        next_obs = self.obs[(last + 1) % R]  # [B, n, obs_dim]
        ended_last = term_last | self.truncated[last]
        if ended_last.any():
            next_obs[ended_last] = self._final_obs[self._final_ref[last[ended_last]]]
        start = rows[:, 0]
        return Windows(obs=self.obs[start], action=self.action[start],
                       returns=returns.astype(np.float32), next_obs=next_obs,
                       discount=discount.astype(np.float32), indices=t, steps=steps)

    def sample(self, batch_size: int, n: int, gamma: float) -> Windows:
        """Windows at ``batch_size`` start indices drawn uniformly with the buffer's own RNG."""
        batch_size = _positive_int(batch_size, "batch_size")
        _positive_int(n, "n")
        _check_gamma(gamma)
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.windows(self.rng.integers(0, self.size, size=batch_size), n, gamma)

    # ------------------------------------------------------------------ checkpointing

    def state_dict(self) -> dict:
        """Plain numpy arrays and ints, stored transitions in insertion order (copies).

        ``obs`` has ``size + 1`` rows: row i is transition i's obs, row ``size`` the newest
        transition's pre-written next obs (meaningless if it ended). ``final_obs`` holds the next
        obs of the ended transitions, in insertion order.
        """
        order = (self.pos - self.size + np.arange(self.size)) % self._R
        ended = self.terminated[order] | self.truncated[order]
        return {
            "capacity": self.capacity, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
            "size": self.size,
            "obs": self.obs[np.append(order, self.pos)],
            "action": self.action[order], "reward": self.reward[order],
            "terminated": self.terminated[order], "truncated": self.truncated[order],
            "final_obs": self._final_obs[self._final_ref[order[ended]]],
            "rng_state": copy.deepcopy(self.rng.bit_generator.state),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore from :meth:`state_dict`; later ``sample`` calls draw the same indices."""
        for key in ("capacity", "obs_dim", "act_dim"):
            if int(d[key]) != getattr(self, key):
                raise ValueError(f"state_dict {key}={d[key]} does not match this buffer's "
                                 f"{getattr(self, key)}")
        size = int(d["size"])
        if not 0 <= size <= self.capacity:
            raise ValueError(f"state_dict size {size} outside [0, {self.capacity}]")
        self._allocate()
        self.obs[: size + 1] = d["obs"]
        self.action[:size] = d["action"]
        self.reward[:size] = d["reward"]
        self.terminated[:size] = d["terminated"]
        self.truncated[:size] = d["truncated"]
        ended_rows = np.flatnonzero(self.terminated[:size] | self.truncated[:size])
        final_obs = np.asarray(d["final_obs"], dtype=np.float32).reshape(-1, self.obs_dim)
        if len(final_obs) != len(ended_rows):
            raise ValueError(f"state_dict has {len(final_obs)} final obs for {len(ended_rows)} "
                             "ended transitions")
        for row, fo in zip(ended_rows, final_obs):
            self._pool_put(int(row), fo)
        self.size, self.pos = size, size % self._R
        self.rng.bit_generator.state = copy.deepcopy(d["rng_state"])
