"""Overestimation instruments: Trainer hooks that add columns to every evaluation's metrics row.

``OverestimationInstrument(InstrumentConfig())`` is passed to ``Trainer(cfg, env_id, hooks=(inst,))``
(``bench run`` attaches one to every run). What it records, per evaluation (paper Figs. 2, 3, 5):

1. Average Q(s, a) over the training batches since the last evaluation: ``q_mean``, written by the
   trainer itself (``UpdateStats.q_mean``).
2. Diagnostic k-step backups on the trainer's diagnostic batch (one batch every ``diag_every``
   updates, its own RNG, no gradients): the trainer logs ``diag_backup_<k>`` = mean Q̂^(k) for
   k = 1..diag_n; this instrument adds, per batch and then averaged over the batches since the last
   evaluation, the mixtures of paper Eq. (mixed) over k = 1..diag_n ``diag_mix_avg``,
   ``diag_mix_min``, ``diag_mix_avg1`` (mean over 2..diag_n) and the Fig. 3 gaps
   ``diag_gap_<k>`` = mean_B(Q̂^(1) − Q̂^(k)) for k = 2..diag_n.
3. Online vs offline expansion (paper Eq. methods_to_implement_multistep_backup, Fig. 5): a
   reservoir of ``reservoir_size`` replayed transitions (s_t, a_t, r_t, s_{t+1}), drawn uniformly
   over the run by reservoir sampling with the instrument's own RNG, each with a simulator snapshot
   of the *training* env right after the step (s_{t+1}, including the time-limit counter). At an
   evaluation, for k = 1..``n`` (default max(cfg.n, cfg.diag_n)):
   ``exp_offline_<k>`` = mean Q̂^(k) from the replay buffer (the learner's own k-step backup),
   ``exp_online_<k>`` = the same backup with the n−1 transitions after (s_t, a_t) re-simulated from
   the snapshot with the current deterministic policy μ, ``exp_gap_<k>`` = online − offline, and
   ``exp_count`` (transitions used). Both use the same bootstrap V'(s) = the learner's
   ``policy.bootstrap_value`` (target networks; TD3 smoothing noise drawn from a common, forked
   torch stream so k = 1 agrees exactly).
4. True bias (TD3 paper, Fig. 1 methodology): the first episode of this evaluation, as the trainer
   kept it (:attr:`algorithms.trainer.Trainer.last_eval_episode`: its states and rewards, no second
   rollout); at ``bias_states`` states s_i of it, the discounted Monte-Carlo return G_i of μ is compared with Q_1(s_i, μ(s_i)):
   ``bias_mean``/``bias_std`` of Q − G, ``bias_rel_mean``/``bias_rel_std`` of (Q − G)/|mean G|,
   ``q_eval_mean``, ``mc_return_mean``, ``mc_tail_steps`` (mean steps each G covers),
   ``mc_truncated`` (1 if the episode ended at the time limit) and ``mc_tail_weight`` (mean γ^tail
   of truncated G: the discount weight of the part beyond the limit that G leaves out).

Time limits, the same rule on both sides of the expansion: a time limit is a *truncation*, as in
the replay buffer (DESIGN §1). A replayed window and an online rollout both stop at the first
terminated or truncated step; a termination zeroes the bootstrap, a truncation keeps it
(γ^m V'(s_trunc)). (The paper's reference code treats the limit as terminal online but runs through
it offline.) With ``cross_truncation=true`` (reproduction only) replayed windows run through limits,
so entries whose online rollout hits a limit are left out instead of being compared unequally.

Monte-Carlo tail rule: G_i = Σ_{j≥i} γ^{j−i} r_j over the rest of the episode, i.e. until
termination or the env's time limit, counted from the episode start (a snapshot at s_i keeps the
elapsed-step counter, so a rollout from it ends at the same step). At the limit G is simply cut:
no bootstrap, nothing added beyond it. To keep that cut small, in an episode that ended at the limit
only states with at least min(⌈log(bias_tail_tol)/log γ⌉, L/2) steps left are used (459 steps at
γ = 0.99, tol = 0.01: the left-out tail weighs ≤ 1%); in an episode that terminated every state is
used. Because the env and μ are deterministic, the rest of the evaluation episode *is* the rollout of
μ from a snapshot at s_i (tests/test_instruments.py checks this), so no extra rollout is needed.

Restore approach: ``suites.restore`` only restores into the env (PyBullet connection / MuJoCo model)
a snapshot was taken from, so the online rollouts run in the training env itself: snapshot its
current state, restore each reservoir snapshot, roll out, and restore the saved state. The training
trajectory is unchanged bit for bit (tested: same seed with and without the instrument gives the
same metrics rows apart from this instrument's columns and ``sps``). No RNG of the trainer, buffer,
envs or torch's learning stream is touched. An env that cannot be snapshotted gets NULL expansion
columns and one warning; the bias needs no snapshot and works everywhere. The reservoir is not part
of a checkpoint: a resumed run starts an empty one.

The pure parts live beside this hook: :mod:`bench.measure.online_expansion` (item 3) and
:mod:`bench.measure.bias` (item 4).

``instr_seconds`` is the wall time spent inside this instrument since the last evaluation.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from algorithms.buffer import Windows
from algorithms.trainer import Aggregator
from bench.measure.bias import bias_state_indices, bias_stats, discounted_returns
from bench.measure.online_expansion import Entry, Reservoir, online_windows

__all__ = [
    "InstrumentConfig",
    "OverestimationInstrument",
    "mixture_stats",
]


@dataclass
class InstrumentConfig:
    """Settings of :class:`OverestimationInstrument` (not part of a run's learning ``Config``)."""

    mixtures: bool = True
    """Add diag_mix_* and diag_gap_* from the trainer's diagnostic batches."""
    expansion: bool = True
    """Record online vs offline k-step expansion on the reservoir."""
    reservoir_size: int = 32
    """Replayed transitions (with snapshots) kept for the expansion."""
    n: int = 0
    """Largest k of the expansion; 0 = max(cfg.n, cfg.diag_n)."""
    bias: bool = True
    """Record the bias Q − G against Monte-Carlo returns."""
    bias_states: int = 10
    """States of the evaluation's first episode at which Q and G are compared."""
    bias_tail_tol: float = 0.01
    """In an episode cut by the time limit use only states whose tail covers ≥ log(tol)/log γ steps."""
    every: int = 1
    """Run expansion and bias at every `every`-th evaluation (and the last); mixtures always."""
    seed_offset: int = 9_973
    """The instrument's RNG is seeded with (cfg.seed, seed_offset); never the trainer's."""


# ---------------------------------------------------------------------------------------- pure parts


def mixture_stats(q_hat_BK: torch.Tensor) -> dict[str, float]:
    """Per-batch mixtures and gaps of k-step backups [B, K] (columns k = 1..K), averaged over B.

    diag_mix_avg = mean_B mean_{k=1..K} Q̂^(k), diag_mix_min = mean_B min_k Q̂^(k),
    diag_mix_avg1 = mean_B mean_{k=2..K} Q̂^(k) (K ≥ 2), diag_gap_<k> = mean_B (Q̂^(1) − Q̂^(k)).
    """
    q = q_hat_BK.detach().double()
    out = {"diag_mix_avg": q.mean(dim=1).mean().item(), "diag_mix_min": q.min(dim=1).values.mean().item()}
    if q.shape[1] >= 2:
        out["diag_mix_avg1"] = q[:, 1:].mean(dim=1).mean().item()
    gaps = (q[:, :1] - q).mean(dim=0).tolist()
    out.update({f"diag_gap_{k}": gaps[k - 1] for k in range(2, q.shape[1] + 1)})
    return out


# ---------------------------------------------------------------------------------------- the hook


class OverestimationInstrument:
    """Trainer hook recording the four instruments of the module docstring."""

    def __init__(self, config: InstrumentConfig | None = None):
        self.config = config or InstrumentConfig()
        self.rng: np.random.Generator | None = None
        self.reservoir: Reservoir | None = None
        self.agg = Aggregator()
        self.unsupported = False
        self.seconds = 0.0
        self.last_episode: dict | None = None
        """The evaluation episode of the last bias measurement (rewards, indices, states, q, g)."""

    # -- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict | None:
        """The reservoir and RNG, where every snapshot in it can cross a process (Python envs); else None
        (MuJoCo/PyBullet snapshots live in the simulator: a resumed run starts an empty reservoir)."""
        if self.rng is None:
            return {"fresh": True}
        if any(e is not None and e.snap.kind != "python" for e in self.reservoir.items):
            return None
        return {"rng": self.rng.bit_generator.state, "items": list(self.reservoir.items),
                "seen": self.reservoir.seen, "unsupported": self.unsupported}

    def load_state_dict(self, d: dict | None, trainer) -> None:
        if not d or d.get("fresh"):
            return
        self._bind(trainer)
        self.rng.bit_generator.state = d["rng"]
        self.reservoir.items, self.reservoir.seen = list(d["items"]), int(d["seen"])
        self.unsupported = bool(d["unsupported"])

    # -- setup ----------------------------------------------------------------------------
    def _bind(self, trainer) -> None:
        if self.rng is None:
            self.rng = np.random.default_rng([trainer.cfg.seed, self.config.seed_offset])
            self.reservoir = Reservoir(self.config.reservoir_size, self.rng)

    def expansion_n(self, trainer) -> int:
        return self.config.n or max(trainer.cfg.n, trainer.cfg.diag_n)

    def _torch_seed(self) -> int:
        return int(self.rng.integers(2**63))

    # -- hooks ----------------------------------------------------------------------------
    def on_step(self, trainer, obs, action, reward, next_obs, terminated, truncated) -> None:
        """Reservoir sampling over transitions that did not end the episode; snapshot s_{t+1}."""
        if not self.config.expansion or self.unsupported or terminated or truncated:
            return
        t0 = time.perf_counter()
        self._bind(trainer)
        slot = self.reservoir.slot()
        if slot is not None:
            from suites import snapshot

            snap = snapshot(trainer.env)
            if snap is None:
                self.unsupported = True
                self.reservoir.items.clear()
                warnings.warn(f"{trainer.env_id} cannot be snapshotted: online/offline expansion columns "
                              "are recorded as null", RuntimeWarning, stacklevel=2)
            else:
                self.reservoir.items[slot] = Entry(step=trainer.step, snap=snap)
        self.seconds += time.perf_counter() - t0

    def on_diagnose(self, trainer, batch: Windows, q_hat_BK: torch.Tensor) -> None:
        if self.config.mixtures:
            t0 = time.perf_counter()
            for name, value in mixture_stats(q_hat_BK).items():
                self.agg.add(name, value)
            self.seconds += time.perf_counter() - t0

    def on_eval(self, trainer, row: dict) -> dict:
        t0 = time.perf_counter()
        self._bind(trainer)
        out: dict[str, float | None] = self.agg.means()
        final = trainer.step >= trainer.cfg.total_steps
        if trainer.evals % max(self.config.every, 1) == 0 or final:
            if self.config.expansion:
                out.update(self.expansion(trainer))
            if self.config.bias:
                out.update(self.bias(trainer))
        self.seconds += time.perf_counter() - t0
        out["instr_seconds"] = self.seconds
        self.seconds = 0.0
        return out

    # -- online vs offline expansion ------------------------------------------------------
    def _live_entries(self, trainer, n: int) -> list[tuple[int, Entry]]:
        """(buffer index, entry) for reservoir entries still stored whose n-step window is complete."""
        first_stored = trainer.step - len(trainer.buffer)  # step number of buffer index 0
        keep, live = [], []
        for e in self.reservoir.items:
            index = e.step - first_stored
            if index < 0:
                continue  # evicted from the replay buffer: dropped
            keep.append(e)
            if index + n <= len(trainer.buffer):
                live.append((index, e))
        self.reservoir.items[:] = keep
        return live

    def expansion(self, trainer) -> dict[str, float | None]:
        """Columns exp_offline_<k>, exp_online_<k>, exp_gap_<k> (k = 1..n) and exp_count."""
        from suites import restore, snapshot

        n, gamma, learner = self.expansion_n(trainer), trainer.cfg.gamma, trainer.learner
        empty = {f"exp_{side}_{k}": None for k in range(1, n + 1) for side in ("offline", "online", "gap")}
        live = [] if self.unsupported else self._live_entries(trainer, n)
        if not live:
            return {**empty, "exp_count": 0.0}
        offline = trainer.buffer.windows(np.asarray([i for i, _ in live], dtype=np.int64), n, gamma)
        current = snapshot(trainer.env)
        try:
            online, keep, hit_limit = online_windows(trainer.env, trainer.scaler, learner.act,
                                                     [e.snap for _, e in live], offline, n, gamma)
        finally:
            restore(trainer.env, current)
        if trainer.buffer.cross_truncation:  # replayed windows run through limits: compare like with like
            keep[np.flatnonzero(keep)[hit_limit]] = False
            online = _select(online, ~hit_limit)
        offline = _select(offline, keep)
        if len(offline.obs) == 0:
            return {**empty, "exp_count": 0.0}
        ks = tuple(range(1, n + 1))
        seed = self._torch_seed()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            off = learner.backups(offline, ks).mean(dim=0).double()
            torch.manual_seed(seed)  # common random numbers: the same smoothing noise on both sides
            on = learner.backups(online, ks).mean(dim=0).double()
        out: dict[str, float | None] = {"exp_count": float(len(offline.obs))}
        for k in ks:
            out[f"exp_offline_{k}"] = off[k - 1].item()
            out[f"exp_online_{k}"] = on[k - 1].item()
            out[f"exp_gap_{k}"] = (on[k - 1] - off[k - 1]).item()
        return out

    # -- bias against Monte-Carlo returns -------------------------------------------------
    def bias(self, trainer) -> dict[str, float | None]:
        """This evaluation's first episode (kept by the trainer, not replayed): Q_1(s, μ(s)) against G at
        chosen states."""
        cfg, learner = trainer.cfg, trainer.learner
        episode = trainer.last_eval_episode
        if episode is None or episode.index != trainer.evals - 1:
            raise RuntimeError("the bias instrument reads the first episode of the last evaluation: "
                               "call trainer.evaluate() first")
        states, rewards, terminated = episode.states, episode.rewards, episode.terminated
        g = discounted_returns(np.asarray(rewards), cfg.gamma)
        idx = bias_state_indices(len(rewards), terminated, self.config.bias_states, cfg.gamma,
                                 self.config.bias_tail_tol)
        s = states[idx]
        with torch.no_grad():
            a = learner.policy.act(torch.from_numpy(s)).numpy()
        q = learner.q_values(s, a)
        tail = len(rewards) - idx
        self.last_episode = {"rewards": rewards, "terminated": terminated, "indices": idx,
                             "states": s, "q": q, "g": g[idx]}
        return {
            **bias_stats(q, g[idx]),
            "mc_tail_steps": float(tail.mean()),
            "mc_truncated": 0.0 if terminated else 1.0,
            "mc_tail_weight": 0.0 if terminated else float((cfg.gamma ** tail).mean()),
        }

    def close(self) -> None:
        if self.reservoir is not None:
            self.reservoir.items.clear()


def _select(w: Windows, mask: np.ndarray) -> Windows:
    return Windows(obs=w.obs[mask], action=w.action[mask], returns=w.returns[mask], next_obs=w.next_obs[mask],
                   discount=w.discount[mask], indices=w.indices[mask], steps=w.steps[mask])
