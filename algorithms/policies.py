"""The policy axis: deterministic (DDPG/TD3 family) and squashed Gaussian with entropy (SAC).

A policy part owns its actor (and target actor or temperature) and answers three questions the
learner asks (Tianshou-style hooks):

* ``bootstrap_value(critics, s')`` — V'(s') [M] for the backups (paper: Q'(s', μ'(s'))),
* ``improve(critics, s)`` — one actor step on the objective, returning it and its stats (by hand: the
  networks' ``run``/``backprop``, no autograd graph; ``tests/test_fastpath.py`` holds it equal to
  autograd on the textbook loss),
* ``explore_one(s, rng)`` / ``act_one(s)`` — behaviour and evaluation actions [A] in [-1, 1] for one
  observation (numpy on views of the actor's weights: :func:`algorithms.fastmlp.mlp_act`);
  ``act(s)`` is μ(s) on a batch [B, O] (torch, for instruments).

The target-action rule (plain / TD3 smoothing) is a field of the deterministic policy.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from algorithms.config import Config
from algorithms.fastmlp import mlp_act, mlp_infer, squashed_gaussian_backward, squashed_gaussian_forward
from algorithms.networks import LOG_STD_MAX, LOG_STD_MIN, CriticSet, DeterministicActor, SquashedGaussianActor
from algorithms.optim import FusedAdam
from algorithms.tasks import target_entropy_of


def smoothed(action_BA: torch.Tensor, noise: float, clip: float) -> torch.Tensor:
    """TD3 target policy smoothing: clip(a + clip(ε, -c, c), -1, 1), ε ~ N(0, noise²)."""
    eps = (torch.randn_like(action_BA) * noise).clamp(-clip, clip)
    return (action_BA + eps).clamp(-1.0, 1.0)


class DeterministicPolicy(nn.Module):
    """μ_θ(s) with target μ_θ⁻ (DDPG; TD3 with ``target_smoothing``)."""

    def __init__(self, cfg: Config, obs_dim: int, act_dim: int):
        super().__init__()
        self.cfg = cfg
        self.actor = DeterministicActor(obs_dim, act_dim, cfg.hidden)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.opt = FusedAdam(self.actor.parameters(), lr=cfg.actor_lr)

    def target_action(self, next_obs_MO: torch.Tensor) -> torch.Tensor:
        a = self.actor_target.run(next_obs_MO)[0]
        if self.cfg.target_smoothing:
            a = smoothed(a, self.cfg.target_noise, self.cfg.target_noise_clip)
        return a

    def bootstrap_value(self, critics: CriticSet, next_obs_MO: torch.Tensor) -> torch.Tensor:
        return critics.bootstrap(next_obs_MO, self.target_action(next_obs_MO))

    def improve(self, critics: CriticSet, obs_BO: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Deterministic policy gradient (paper Eq. DDPG actor): one step on L = −mean_B Q_1(s, μ(s))
        (or the critics' min / mean, ``actor_critic_reduction``).

        ∂L/∂θ_μ = ∂μ/∂θ_μ ᵀ ∂L/∂a: the critics are run and back-propagated to their action input only
        (:meth:`CriticSet.ascent`: no critic weight gradient), then the actor with weight gradients.
        """
        mu_BA, actor_tape = self.actor.run(obs_BO)
        v_B, g_BA = critics.ascent(obs_BO, mu_BA)
        self.opt.step(self.actor.backprop(actor_tape, g_BA))
        return -v_B.mean(), {}

    def target_pairs(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """(online, target) parameters the learner's target sync moves: μ_θ → μ_θ⁻."""
        return list(self.actor.parameters()), list(self.actor_target.parameters())

    def act(self, obs_BO: torch.Tensor) -> torch.Tensor:
        """μ(s) [B, A] without autograd (detached weight views, see :func:`mlp_infer`)."""
        return mlp_infer(obs_BO, self.actor.net._detached, "tanh")

    def act_one(self, obs_O: np.ndarray) -> np.ndarray:
        """μ(s) [A] for one observation (numpy, :func:`mlp_act`)."""
        return mlp_act(obs_O, self.actor.net._numpy, "tanh")

    def explore_one(self, obs_O: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """clip(μ(s) + ε, −1, 1) [A], ε ~ N(0, act_noise²) from ``rng``."""
        a = self.act_one(obs_O)
        a += (self.cfg.act_noise * rng.standard_normal(a.shape)).astype(np.float32)
        return np.clip(a, -1.0, 1.0, out=a)


class EntropyPolicy(nn.Module):
    """SAC's squashed Gaussian policy with (optionally learned) temperature α (Haarnoja et al. 2018)."""

    def __init__(self, cfg: Config, obs_dim: int, act_dim: int):
        super().__init__()
        self.cfg = cfg
        self.actor = SquashedGaussianActor(obs_dim, act_dim, cfg.hidden)
        self.opt = FusedAdam(self.actor.parameters(), lr=cfg.actor_lr)
        self.log_alpha = nn.Parameter(torch.tensor(float(np.log(cfg.alpha))), requires_grad=cfg.autotune_alpha)
        self.alpha_opt = FusedAdam([self.log_alpha], lr=cfg.alpha_lr)
        self.target_entropy = target_entropy_of(cfg, act_dim)  # H̄ (cfg.target_entropy_rule)

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def bootstrap_value(self, critics: CriticSet, next_obs_MO: torch.Tensor) -> torch.Tensor:
        """Soft value V'(s') = min_c Q'_c(s', a') − α log π(a'|s'), a' ~ π(·|s').

        With a k-step backup (``sac-<n>``, ``sac-<n>-<mix>``) the entropy bonus enters only at the
        bootstrap state s_{t+m}; the bonuses −α Σ_{0<i<m} γ^i log π(a_{t+i}|s_{t+i}) of the steps
        in between are left out (the window carries rewards, not the behaviour's log-probabilities;
        Tianshou's SAC with estimation_step > 1 does the same). So Q̂(k) of SAC carries less entropy credit as k grows,
        and SAC's backup gaps include that offset besides any overestimation.
        """
        a, logp, _ = self.sample(self.actor.run(next_obs_MO)[0])
        v = critics.bootstrap(next_obs_MO, a)  # [M], or target atoms [M, J] (TQC: each atom gets the bonus)
        return v - (self.alpha * logp if v.dim() == 1 else (self.alpha * logp)[:, None])

    def sample(self, out_B2A: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, tuple]:
        """a ~ π(·|s), log π(a|s) and the head's saved tensors from the network output (torch's RNG)."""
        eps = torch.randn(out_B2A.shape[0], self.actor.act_dim)
        return squashed_gaussian_forward(out_B2A, eps, LOG_STD_MIN, LOG_STD_MAX)

    def improve(self, critics: CriticSet, obs_BO: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """One step on L = mean_B(α log π(a|s) − V(s, a)), a ~ π(·|s) reparameterised, V = min_c Q_c (SAC)
        or mean_c Q_c (REDQ, TQC; ``actor_critic_reduction``), then (if learned) one step of the
        temperature. By hand: ∂L/∂a from the frozen critics (:meth:`CriticSet.ascent`), then through
        the sampling head (with ∂L/∂log π = α/B) and the policy network."""
        out, actor_tape = self.actor.run(obs_BO)
        a_BA, logp_B, head = self.sample(out)
        q_B, g_BA = critics.ascent(obs_BO, a_BA)
        B = len(q_B)
        alpha = self.alpha
        g_out = squashed_gaussian_backward(head, g_BA, torch.full_like(logp_B, 1.0 / B) * alpha)
        self.opt.step(self.actor.backprop(actor_tape, g_out))
        if self.cfg.autotune_alpha:
            # temperature loss −mean_B log α · (log π(a|s) + H̄); its gradient in log α, by hand:
            self.alpha_opt.step([-(logp_B + self.target_entropy).mean()])
        return (alpha * logp_B - q_B).mean(), {"entropy": -logp_B.mean()}

    def target_pairs(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """SAC has no target actor."""
        return [], []

    def act(self, obs_BO: torch.Tensor) -> torch.Tensor:
        """tanh(μ(s)) [B, A], without autograd."""
        out = mlp_infer(obs_BO, self.actor.net._detached)
        return torch.tanh(out[:, : self.actor.act_dim])

    def act_one(self, obs_O: np.ndarray) -> np.ndarray:
        """tanh(μ(s)) [A] for one observation (numpy, :func:`mlp_act`)."""
        return np.tanh(mlp_act(obs_O, self.actor.net._numpy)[: self.actor.act_dim])

    def explore_one(self, obs_O: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """a = tanh(μ + σ ε) [A], ε ~ N(0, I) from ``rng``, log σ clamped as in the update; no log π."""
        out = mlp_act(obs_O, self.actor.net._numpy)
        A = self.actor.act_dim
        std = np.exp(np.clip(out[A:], LOG_STD_MIN, LOG_STD_MAX))
        u = out[:A] + std * rng.standard_normal(A).astype(np.float32)
        return np.tanh(u, out=u)


POLICIES = {"deterministic": DeterministicPolicy, "gaussian": EntropyPolicy}
