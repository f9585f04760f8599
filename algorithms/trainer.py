"""The off-policy training loop the harness drives (written once, as in SB3's OffPolicyAlgorithm).

``Trainer(cfg, env_id).train(on_eval=..., on_progress=...)`` runs ``cfg.total_steps`` environment
steps: uniformly random actions for ``start_steps``, then the learner's exploration; gradient
updates in blocks of ``update_every`` (Spinning Up); an evaluation of ``eval_episodes``
deterministic episodes on a separate env every ``eval_every`` steps and at the end.

Actions are kept in [-1, 1] everywhere inside and scaled per dimension to the env's
``[low, high]`` only when stepping the env. Termination and truncation stay separate flags
from ``env.step`` to the buffer. The learner returns :class:`UpdateStats`; the trainer
aggregates them into one metrics row per evaluation. Hooks (instruments, later issues) see
every transition and update and may add columns to the row:
``hook.on_step(trainer, obs, action, reward, next_obs, terminated, truncated)``,
``hook.on_update(trainer, stats)``, ``hook.on_eval(trainer, row) -> dict | None``, and
``hook.on_diagnose(trainer, batch, q_hat_BK)`` with the diagnostic batch and its per-sample
backups [B, diag_n]. Missing hook methods are skipped.

A model-based learner (``cfg.expansion``, :func:`make_learner`) has a ``train_model(buffer, steps)``;
each update block calls it once before the critic updates and logs what it returns.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import defaultdict
from collections.abc import Callable

import numpy as np
import torch

from algorithms.buffer import ReplayBuffer, Windows
from algorithms.config import Config
from algorithms.learner import ActorCritic, UpdateStats
from algorithms.tasks import for_task


class Diverged(RuntimeError):
    """A loss became NaN/inf; the run is marked ``diverged`` at ``step``."""

    def __init__(self, step: int, message: str):
        super().__init__(f"diverged at step {step}: {message}")
        self.step = step


def seed_everything(seed: int) -> None:
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def flush_denormals() -> None:
    """Treat subnormal floats (|x| < 1.2e-38) as 0 on this thread's CPU. Adam's second moments of
    rarely-moving weights decay into that range, where x86 arithmetic is ~100× slower: the fused
    Adam step measured 4× slower late in a run. Nothing a learner computes depends on such values
    (√v ≪ Adam's ε = 1e-8 long before v gets there)."""
    torch.set_flush_denormal(True)


class ActionScaler:
    """Maps actions between [-1, 1] and the env's Box bounds, per dimension."""

    def __init__(self, low: np.ndarray, high: np.ndarray):
        low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError("action space has non-finite bounds; cannot scale actions from [-1, 1]")
        self.shape = low.shape  # the env's action shape; the learner works on the flat [A] vector
        self.low, self.high = low.ravel(), high.ravel()

    def to_env(self, a: np.ndarray) -> np.ndarray:
        """[A] action in [-1, 1] → the env's bounds and shape."""
        return (self.low + (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * (self.high - self.low)).reshape(self.shape)


def block_rows(w: Windows, start: int, stop: int) -> Windows:
    """Rows ``start:stop`` of every field of ``w`` (numpy views, no copy)."""
    return Windows(**{f.name: getattr(w, f.name)[start:stop] for f in dataclasses.fields(Windows)})


@dataclasses.dataclass
class EvalEpisode:
    """The first episode of evaluation ``index``: what the Monte-Carlo bias instrument compares Q with."""

    index: int
    states: np.ndarray
    """[T, O] float32: s_0 … s_{T−1}, the state before each step."""
    rewards: np.ndarray
    """[T] float64: r_0 … r_{T−1}."""
    terminated: bool
    """The episode ended by termination (G needs no tail), not by the time limit."""


class Aggregator:
    """Means of update stats between two evaluations."""

    def __init__(self):
        self.sums: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)

    def add(self, name: str, value: float | None) -> None:
        if value is not None:
            self.sums[name] += value
            self.counts[name] += 1

    def add_stats(self, s: UpdateStats) -> None:
        for name in ("critic_loss", "q_mean", "target_mean", "actor_loss", "alpha", "entropy"):
            self.add(name, getattr(s, name))
        for k, v in s.backups.items():
            self.add(f"backup_{k}", v)
        for name, v in s.extra.items():
            self.add(name, v)

    def means(self) -> dict[str, float]:
        out = {k: self.sums[k] / self.counts[k] for k in self.sums}
        self.sums.clear()
        self.counts.clear()
        return out


def make_learner(cfg: Config, obs_dim: int, act_dim: int) -> ActorCritic:
    """The learner of ``cfg``: :class:`ActorCritic`, with a model and the expansion target when
    ``cfg.expansion`` is 'mve' or 'steve' (:class:`algorithms.expansion.ModelBasedActorCritic`)."""
    if cfg.expansion != "none":
        from algorithms.expansion import ModelBasedActorCritic

        return ModelBasedActorCritic(cfg, obs_dim, act_dim)
    return ActorCritic(cfg, obs_dim, act_dim)


class Trainer:
    """One run: a learner, its buffer, a training env and an evaluation env."""

    def __init__(self, cfg: Config, env_id: str, hooks: tuple = ()):
        from suites import make_env  # local import: suites imports gymnasium/pybullet lazily

        self.cfg = cfg.validate()
        self.env_id = env_id
        seed_everything(cfg.seed)
        flush_denormals()
        limit = cfg.max_episode_steps or None
        self.env = make_env(env_id, seed=cfg.seed, max_episode_steps=limit)
        self.eval_env = make_env(env_id, seed=cfg.seed + 1, max_episode_steps=limit)
        space = self.env.action_space
        self.scaler = ActionScaler(space.low, space.high)
        obs_dim = int(np.prod(self.env.observation_space.shape))
        act_dim = int(np.prod(space.shape))
        self.learner = make_learner(for_task(cfg, env_id), obs_dim, act_dim)  # per-task values (tasks.py)
        # Independent streams for sampling, acting and diagnostics (diagnostics never perturb learning).
        buffer_seed, act_seed, diag_seed = np.random.SeedSequence(cfg.seed).spawn(3)
        self.buffer = ReplayBuffer(min(cfg.buffer_size, cfg.total_steps), obs_dim, act_dim, seed=buffer_seed,
                                   cross_truncation=cfg.cross_truncation)
        self.rng = np.random.default_rng(act_seed)
        self.diag_rng = np.random.default_rng(diag_seed)
        self.hooks = list(hooks)
        self._step_hooks = [h for h in self.hooks if hasattr(h, "on_step")]
        self._update_hooks = [h for h in self.hooks if hasattr(h, "on_update")]
        self._diag_hooks = [h for h in self.hooks if hasattr(h, "on_diagnose")]
        self.step = 0
        self.episodes = 0
        self.evals = 0
        self.agg = Aggregator()
        self.train_returns: list[float] = []
        self.last_eval_episode: EvalEpisode | None = None
        self.obs, _ = self.env.reset(seed=cfg.seed)
        self.ep_return, self.ep_len = 0.0, 0

    # -- the loop -----------------------------------------------------------------------
    def train(
        self,
        on_eval: Callable[[int, dict], None] | None = None,
        on_progress: Callable[[int, float | None], None] | None = None,
        progress_every: int = 500,
        stop: Callable[[int, dict], bool] | None = None,
    ) -> list[dict]:
        """Run until ``total_steps``; call ``on_eval(step, row)`` after every evaluation.

        ``stop(step, row)``, if given, is asked after every evaluation whether to end early.

        Returns the metrics rows of this call. Raises :class:`Diverged` on a NaN/inf loss.
        """
        cfg = self.cfg
        rows: list[dict] = []
        last_return: float | None = None
        t0, s0 = time.perf_counter(), self.step
        while self.step < cfg.total_steps:
            self.env_step()
            if self.step >= cfg.update_after and self.step % cfg.update_every == 0:
                self.update_block(round(cfg.update_every * cfg.updates_per_step))
            if self.step % cfg.eval_every == 0 or self.step == cfg.total_steps:
                row = self.evaluate_row(sps=(self.step - s0) / max(time.perf_counter() - t0, 1e-9))
                last_return = row["eval_return"]
                rows.append(row)
                if on_eval is not None:
                    on_eval(self.step, row)
                if stop is not None and stop(self.step, row):
                    break
            if on_progress is not None and (self.step % progress_every == 0 or self.step == cfg.total_steps):
                on_progress(self.step, last_return)
        return rows

    def env_step(self) -> None:
        cfg = self.cfg
        if self.step < cfg.start_steps:
            action = self.rng.uniform(-1.0, 1.0, self.scaler.low.shape).astype(np.float32)
        else:
            action = self.learner.explore(self.obs, self.rng)
        next_obs, reward, terminated, truncated, _ = self.env.step(self.scaler.to_env(action))
        self.buffer.add(self.obs, action, float(reward), next_obs, bool(terminated), bool(truncated))
        for hook in self._step_hooks:
            hook.on_step(self, self.obs, action, float(reward), next_obs, bool(terminated), bool(truncated))
        self.step += 1
        self.ep_return += float(reward)
        self.ep_len += 1
        if terminated or truncated:
            self.train_returns.append(self.ep_return)
            self.episodes += 1
            self.obs, _ = self.env.reset()
            self.ep_return, self.ep_len = 0.0, 0
        else:
            self.obs = np.array(next_obs, copy=True)  # an env may reuse its array in place

    def update_block(self, count: int) -> None:
        """``count`` updates on fresh mini-batches. The buffer does not change during a block, so all
        ``count`` batches are drawn in one ``sample`` call (``count · B`` windows, then split into
        row slices): the same uniform draws, one vectorised window computation instead of ``count``."""
        cfg = self.cfg
        B = cfg.batch_size
        if hasattr(self.learner, "train_model"):  # model-based expansion: the model's share of the block first
            for name, v in self.learner.train_model(self.buffer, cfg.update_every).items():
                self.agg.add(name, v)
        block = self.buffer.sample(count * B, cfg.n, cfg.gamma)
        for i in range(count):
            stats = self.learner.update(block_rows(block, i * B, (i + 1) * B))
            if not math.isfinite(stats.critic_loss) or (stats.actor_loss is not None
                                                        and not math.isfinite(stats.actor_loss)):
                raise Diverged(self.step, f"critic loss {stats.critic_loss}, actor loss {stats.actor_loss}")
            self.agg.add_stats(stats)
            if cfg.diag_every and self.learner.updates % cfg.diag_every == 0:
                self.diagnose()
            for hook in self._update_hooks:
                hook.on_update(self, stats)

    def diagnose(self) -> None:
        """Diagnostic k-step backups Q̂^(1..diag_n) on one batch drawn with a separate RNG."""
        cfg = self.cfg
        idx = self.diag_rng.integers(0, len(self.buffer), cfg.batch_size)
        batch = self.buffer.windows(idx, cfg.diag_n, cfg.gamma)
        # TD3 smoothing and SAC sampling draw from torch's global RNG: give the diagnostic its own
        # stream (seeded from diag_rng) and restore the learning stream afterwards.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.diag_rng.integers(2**63)))
            q_hat_BK = self.learner.backups(batch, tuple(range(1, cfg.diag_n + 1)))
        for k, v in enumerate(q_hat_BK.mean(dim=0).tolist(), start=1):
            self.agg.add(f"diag_backup_{k}", v)
        for hook in self._diag_hooks:
            hook.on_diagnose(self, batch, q_hat_BK)

    # -- evaluation ---------------------------------------------------------------------
    def evaluate(self) -> tuple[np.ndarray, np.ndarray]:
        """``eval_episodes`` deterministic episodes; returns (returns [E], lengths [E]).

        The first episode's states [T, O], rewards [T] and termination flag are kept in
        :attr:`last_eval_episode` (the Monte-Carlo bias instrument reads them instead of replaying it)."""
        cfg = self.cfg
        returns, lengths = [], []
        # Reseeded from (seed, evaluation index) so a resumed run evaluates on the same starts.
        seed = self.eval_seed(self.evals)
        for ep in range(cfg.eval_episodes):
            obs, _ = self.eval_env.reset(seed=seed if ep == 0 else None)
            done, total, length, term = False, 0.0, 0, False
            states, rewards = [], []
            while not done:
                if ep == 0:
                    states.append(np.array(obs, dtype=np.float32).reshape(-1))
                obs, r, term, trunc, _ = self.eval_env.step(self.scaler.to_env(self.learner.act(obs)))
                total += float(r)
                length += 1
                done = term or trunc
                if ep == 0:
                    rewards.append(float(r))
            if ep == 0:
                self.last_eval_episode = EvalEpisode(self.evals, np.stack(states), np.asarray(rewards), bool(term))
            returns.append(total)
            lengths.append(length)
        self.evals += 1
        return np.asarray(returns), np.asarray(lengths)

    def eval_seed(self, index: int) -> int:
        """Reset seed of the first episode of evaluation ``index`` (0-based; instruments replay it)."""
        return (self.cfg.seed * 7919 + 1_000_003 * (index + 1)) % 2**31

    def evaluate_row(self, sps: float) -> dict:
        returns, lengths = self.evaluate()
        row = {
            "eval_return": float(returns.mean()),
            "eval_return_std": float(returns.std()),
            "eval_length": float(lengths.mean()),
            "train_return": float(np.mean(self.train_returns)) if self.train_returns else None,
            "episodes": float(self.episodes),
            "updates": float(self.learner.updates),
            "sps": float(sps),
        }
        row.update(self.agg.means())
        self.train_returns.clear()
        for hook in self.hooks:
            if hasattr(hook, "on_eval"):
                row.update(hook.on_eval(self, row) or {})
        return row

    # -- checkpoints --------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything needed to continue: networks, optimisers, buffer, RNG states, counters."""
        return {
            "cfg": self.cfg.to_dict(),
            "learner": self.learner.state_dict(),
            "buffer": self.buffer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "diag_rng": self.diag_rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "counters": {"step": self.step, "episodes": self.episodes, "evals": self.evals},
            "episode": self._episode_state(),
        }

    def _episode_state(self) -> dict | None:
        """The episode in progress, where the simulator state can cross a process (Python envs such as
        Pendulum: their state is plain data); None for MuJoCo/PyBullet, whose states live in the simulator."""
        from suites import snapshot

        snap = snapshot(self.env)
        if snap is None or snap.kind != "python":
            return None
        return {"snapshot": snap, "obs": np.array(self.obs, copy=True), "ep_return": self.ep_return,
                "ep_len": self.ep_len}

    def load_state_dict(self, d: dict) -> None:
        """Continue from a checkpoint. Where the checkpoint holds the episode in progress (a Python env's
        state, :meth:`_episode_state`), the run continues exactly as if never stopped; otherwise the
        training env starts a fresh episode and the stored one is cut by a truncation (its bootstrap is
        kept, DESIGN §1)."""
        self.learner.load_state_dict(d["learner"])
        self.buffer.load_state_dict(d["buffer"])
        self.rng.bit_generator.state = d["rng"]
        self.diag_rng.bit_generator.state = d["diag_rng"]
        torch.set_rng_state(d["torch_rng"])
        c = d["counters"]
        self.step, self.episodes, self.evals = c["step"], c["episodes"], c["evals"]
        self.agg = Aggregator()
        self.train_returns = []
        episode = d.get("episode")
        if episode is not None:
            from suites import restore

            try:
                restore(self.env, episode["snapshot"])
            except ValueError:
                episode = None
        if episode is not None:
            self.obs = np.array(episode["obs"], copy=True)
            self.ep_return, self.ep_len = float(episode["ep_return"]), int(episode["ep_len"])
            return
        self.buffer.mark_truncated()
        self.obs, _ = self.env.reset(seed=(self.cfg.seed + 31 * self.step) % 2**31)
        self.ep_return, self.ep_len = 0.0, 0

    def close(self) -> None:
        self.env.close()
        self.eval_env.close()
