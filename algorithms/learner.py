"""The off-policy actor-critic learner, composed of the remedy axes of DESIGN §2.

``ActorCritic(cfg, obs_dim, act_dim)`` = a policy part (:mod:`algorithms.policies`) + a critic set
(N critics with a target reduction: 1, 2 with the clipped minimum, REDQ's random-subset min, TQC's
truncated quantiles) + a backup rule (:mod:`algorithms.backups`). DDPG, MDDPG(n), MMDDPG(n-mix), TD3,
SAC, REDQ and TQC differ only in those parts (see :mod:`algorithms.registry`).

One update (paper Eqs. DDPG critic / n-step objective / DDPG actor)::

    Q̂   = mix_k( R^(k) + γ^{m_k} (1 − d) V'(s_{t+m_k}) )          # targets, no gradient
    L_Q = Σ_c mean_B (Q_c(s, a) − Q̂)²                              # critic step (quantile critics:
                                                                    #   the quantile Huber loss)
    every `policy_delay` updates: actor step; then (or every `sync_every`) θ⁻ ← (1−τ)θ⁻ + τθ
    (``actor_step_first``: the actor step before the critic step, on the critics before it; REDQ's code)

REDQ's random subset is drawn once per update from the learner's own generator (seeded from
``cfg.seed``, saved in :meth:`state_dict`), so a resumed run draws the same subsets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from algorithms.backups import BackupRule, kstep_backups
from algorithms.buffer import Windows
from algorithms.config import Config
from algorithms.networks import CriticSet, polyak
from algorithms.optim import FusedAdam
from algorithms.policies import POLICIES
from algorithms.quantiles import quantile_huber_loss
from algorithms.tasks import drop_quantiles_of


@dataclass
class UpdateStats:
    """What one gradient update reports; the trainer aggregates and logs (STYLE principle 5)."""

    critic_loss: float
    q_mean: float
    """Mean Q_1(s, a) over the batch (paper Fig. 2 'average Q')."""
    target_mean: float
    """Mean of the (mixed) target Q̂."""
    backups: dict[int, float] = field(default_factory=dict)
    """k -> mean Q̂^(k) for the k-step backups this update computed."""
    actor_updated: bool = False
    actor_loss: float | None = None
    alpha: float | None = None
    entropy: float | None = None
    extra: dict[str, float] = field(default_factory=dict)
    """Learner-specific scalars (model-based expansion: ``model_targets``, ``steve_w0``), logged by name."""


def to_tensor(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


class ActorCritic:
    """DDPG-family / SAC learner. ``update(batch) -> UpdateStats``; no logging inside."""

    def __init__(self, cfg: Config, obs_dim: int, act_dim: int):
        self.cfg = cfg.validate()
        actor_rule = cfg.actor_critic_reduction
        if actor_rule == "auto":
            actor_rule = "first" if cfg.policy == "deterministic" else "min"
        self.critics = CriticSet(obs_dim, act_dim, cfg.critic_hidden or cfg.hidden, cfg.critics,
                                 quantiles=cfg.quantiles, target_rule=cfg.critic_target,
                                 subset_size=cfg.target_subset, drop=drop_quantiles_of(cfg), actor_rule=actor_rule)
        # the learner's own stream for REDQ's target subsets (nothing else draws from it)
        self.rng = torch.Generator().manual_seed(int(np.random.SeedSequence([cfg.seed, 7]).generate_state(1)[0]))
        self.critic_opt = FusedAdam(self.critics.nets.parameters(), lr=cfg.critic_lr)
        self.policy = POLICIES[cfg.policy](cfg, obs_dim, act_dim)
        self.backup = BackupRule(cfg.n, cfg.mixture)
        actor, actor_target = self.policy.target_pairs()
        self._sync = (list(self.critics.nets.parameters()) + actor,
                      list(self.critics.targets.parameters()) + actor_target)  # fixed lists: one foreach op
        self.updates = 0

    # -- targets ------------------------------------------------------------------------
    @torch.no_grad()
    def backups(self, batch: Windows, ks: tuple[int, ...]) -> torch.Tensor:
        """k-step backups Q̂^(k) [B, K] for k in ``ks`` (each k ≤ the batch's n); for quantile critics
        the mean over each backup's target atoms. Outside an update, REDQ's subset comes from torch's
        global stream (see :meth:`CriticSet.bootstrap`)."""
        q_hat = self._backup_atoms(batch, ks)
        return q_hat if q_hat.dim() == 2 else q_hat.mean(dim=-1)

    @torch.no_grad()
    def _backup_atoms(self, batch: Windows, ks: tuple[int, ...]) -> torch.Tensor:
        """Q̂^(k) [B, K], or [B, K, J] target atoms for quantile critics."""
        return kstep_backups(
            to_tensor(batch.returns),
            to_tensor(batch.discount),
            to_tensor(batch.next_obs),
            ks,
            lambda s: self.policy.bootstrap_value(self.critics, s),
        )

    # -- one update: four phases, each a method an instrument can wrap (bench profile) ------
    def update(self, batch: Windows) -> UpdateStats:
        """One critic update (and, every ``policy_delay``, one actor update and target sync).

        ``batch`` must hold windows of length ≥ n (``buffer.sample(B, n, γ)``). The statistics stay
        tensors until one conversion at the end (one ``tolist`` instead of an ``item()`` each).
        """
        obs, act = to_tensor(batch.obs), to_tensor(batch.action)
        q_hat_BK, target_B = self.compute_targets(batch)
        actor_updated = (self.updates + 1) % self.cfg.policy_delay == 0
        if actor_updated and self.cfg.actor_step_first:  # REDQ's reference order: the critics before their step
            actor_first = self.actor_step(obs)
        critic_loss, q_CB = self.critic_step(obs, act, target_B)
        self.updates += 1
        scalars = [critic_loss, q_CB[0].mean(), target_B.mean()]
        if actor_updated:
            actor_loss, entropy = actor_first if self.cfg.actor_step_first else self.actor_step(obs)
            scalars += [actor_loss] if entropy is None else [actor_loss, entropy]
        if actor_updated if self.cfg.sync_every == 0 else self.updates % self.cfg.sync_every == 0:
            self.sync_targets()
        if self.cfg.policy == "gaussian":
            scalars.append(self.policy.alpha)
        values = torch.cat([torch.stack(scalars), q_hat_BK.mean(dim=0)]).tolist()
        stats = UpdateStats(critic_loss=values[0], q_mean=values[1], target_mean=values[2],
                            backups=dict(zip(self.backup.ks, values[len(scalars):])),
                            actor_updated=actor_updated)
        rest = iter(values[3:len(scalars)])
        if actor_updated:
            stats.actor_loss = next(rest)
            stats.entropy = next(rest) if self.cfg.policy == "gaussian" else None
        if self.cfg.policy == "gaussian":
            stats.alpha = next(rest)
        return stats

    def compute_targets(self, batch: Windows) -> tuple[torch.Tensor, torch.Tensor]:
        """(k-step backups Q̂^(k) [B, K] for k in the rule's ks, mixed target Q̂ [B]); no gradient.
        Quantile critics: the backups' means [B, K] and the mixed target atoms [B, J]."""
        subset = None
        if self.cfg.critic_target == "subset-min":
            subset = torch.randperm(self.cfg.critics, generator=self.rng)[: self.cfg.target_subset].tolist()
        with self.critics.subset(subset):
            q_hat = self._backup_atoms(batch, self.backup.ks)
        target = self.backup.combine(q_hat)
        return (q_hat if q_hat.dim() == 2 else q_hat.mean(dim=-1)), target

    def critic_step(self, obs_BO: torch.Tensor, act_BA: torch.Tensor, target_B: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """L_Q = Σ_c mean_B (Q_c(s, a) − Q̂)² (quantile critics: :func:`quantile_huber_loss` against the
        target atoms [B, J]); one Adam step. Returns (loss [], Q [C, B]).

        By hand for scalar critics: ∂L/∂Q_c = 2 (Q_c − Q̂) / B; for quantile critics autograd runs on the
        loss head alone (outputs → loss). Either gradient is back-propagated through the critics' weights
        (no input gradient) by :meth:`algorithms.networks.CriticSet.backprop`: no graph over the networks.
        """
        y_CBK, tape = self.critics.run(obs_BO, act_BA)
        if self.cfg.quantiles:
            z_CBQ = y_CBK.detach().requires_grad_(True)
            loss = quantile_huber_loss(z_CBQ, target_B)
            (g_CBK,) = torch.autograd.grad(loss, z_CBQ)
            loss, q_CB = loss.detach(), y_CBK.mean(dim=-1)
        else:
            q_CB = y_CBK.squeeze(-1)
            diff_CB = q_CB - target_B
            loss = diff_CB.square().mean(dim=1).sum()
            g_CBK = diff_CB.mul_(2.0 / diff_CB.shape[1]).unsqueeze(-1)
        grads, _ = self.critics.backprop(tape, g_CBK)
        self.critic_opt.step(grads)
        return loss, q_CB

    def actor_step(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One policy step with the critics frozen (:meth:`Policy.improve`: it never computes a critic
        weight gradient). Returns (actor loss [], entropy [] or None)."""
        loss, extra = self.policy.improve(self.critics, obs_BO)
        return loss, extra.get("entropy")

    def sync_targets(self) -> None:
        """θ⁻ ← (1−τ)θ⁻ + τθ for critics and (if any) the target actor, in one foreach op."""
        polyak(*self._sync, self.cfg.tau)

    # -- acting -------------------------------------------------------------------------
    def act(self, obs_O: np.ndarray) -> np.ndarray:
        """Deterministic action [A] in [-1, 1] for evaluation (numpy on the actor's weight views)."""
        return self.policy.act_one(np.ravel(obs_O))

    def explore(self, obs_O: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Behaviour action [A] in [-1, 1] (Gaussian noise, or a sample from π; noise from ``rng``)."""
        return self.policy.explore_one(np.ravel(obs_O), rng)

    @torch.no_grad()
    def q_values(self, obs_BO: np.ndarray, act_BA: np.ndarray) -> np.ndarray:
        """Q_1(s, a) [B] (for instruments; quantile critics: the mean over critic 1's quantiles)."""
        return self.critics.first(to_tensor(obs_BO), to_tensor(act_BA)).numpy()

    # -- checkpoints --------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "critics": self.critics.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "policy": self.policy.state_dict(),
            "policy_opt": self.policy.opt.state_dict(),
            "alpha_opt": getattr(self.policy, "alpha_opt", None) and self.policy.alpha_opt.state_dict(),
            "updates": self.updates,
            "critic_rng": self.rng.get_state(),
        }

    def load_state_dict(self, d: dict) -> None:
        self.critics.load_state_dict(d["critics"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        self.policy.load_state_dict(d["policy"])
        self.policy.opt.load_state_dict(d["policy_opt"])
        if d.get("alpha_opt"):
            self.policy.alpha_opt.load_state_dict(d["alpha_opt"])
        self.updates = d["updates"]
        if "critic_rng" in d:
            self.rng.set_state(d["critic_rng"])
