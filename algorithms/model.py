"""The model component of model-based expansion (MVE, STEVE): an ensemble of M dynamics models.

Each member m is one MLP f_m(norm(s, a)) -> [Δŝ_norm | r̂ | ℓ̂]: the next state ŝ' = s + σ_Δ·Δŝ_norm + μ_Δ
(Δs = s' − s, standardised by running statistics), the reward r̂ and a termination logit ℓ̂
(P(terminated) = sigmoid(ℓ̂)). The M members are one :class:`~algorithms.networks.EnsembleMLP`
(stacked weights [M, in, out], one ``baddbmm`` per layer, mbrl-lib's ``EnsembleLinearLayer`` pattern).

Training (Chua et al. 2018 style bootstrap, one Adam over all members)::

    each member draws its own B_m transitions uniformly from the replay buffer (a bootstrap sample)
    L = Σ_m [ mean ‖Δŝ_norm − Δs_norm‖² + mean (r̂ − r)² + mean BCE(ℓ̂, terminated) ]

Inputs (s, a) and the Δs targets are standardised with running mean/variance over every transition the
model has trained on (:class:`RunningNorm`, Chan et al.'s parallel update: deterministic, in state_dict).

Schedule (:meth:`WorldModel.train_block`, called by the trainer once per update block of ``steps``
env steps): first the *held-out* one-step error on the ``steps`` newest transitions, which the model
has never trained on, then ``round(steps · model_updates_per_step)`` updates. ``ready`` turns true after
``model_warmup`` updates; before that the learner uses its 1-step target.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from algorithms.config import Config
from algorithms.ensemble import EnsembleMLP, _hooked
from algorithms.fastmlp import Tape
from algorithms.optim import FusedAdam


class RunningNorm(nn.Module):
    """Running mean and variance of vectors [*, D] (merged per batch); ``normalize(x) = (x − μ)/σ``."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("m2", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("std", torch.ones(dim))
        self.register_buffer("mean32", torch.zeros(dim))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        n, mean = x.shape[0], x.mean(0)
        m2 = (x - mean).square().sum(0)
        total = self.count + n
        delta = mean - self.mean
        self.m2 += m2 + delta.square() * self.count * n / total
        self.mean += delta * n / total
        self.count.copy_(total)
        self.std.copy_((self.m2 / self.count).sqrt().clamp_min(self.eps).float())
        self.mean32.copy_(self.mean.float())

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean32) / self.std

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        return torch.addcmul(self.mean32, y, self.std)


class EnsembleModel(nn.Module):
    """M members f_m: (s [*, O], a [*, A]) -> (ŝ' [*, O], r̂ [*], termination logit [*]).

    ``forward(x [M, N, O+A] or [N, O+A])`` is the raw network on normalised inputs, [M, N, O+2]
    (the network the compute instrument hooks: one call = one pass of all M members over N rows).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], members: int):
        super().__init__()
        self.obs_dim, self.members = obs_dim, members
        self.net = EnsembleMLP([obs_dim + act_dim, *hidden, obs_dim + 2], members)
        self.in_norm = RunningNorm(obs_dim + act_dim)
        self.delta_norm = RunningNorm(obs_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)

    def run(self, x: torch.Tensor) -> tuple[torch.Tensor, Tape]:
        """:meth:`forward` without autograd (this module's hooks fire), and the tape for :meth:`backprop`."""
        y, tape = self.net.run(x)
        return _hooked(self, x, y), tape

    def backprop(self, tape: Tape, g: torch.Tensor) -> list[torch.Tensor]:
        """∂⟨g, y⟩/∂θ for a :meth:`run` (the members' weight gradients; no input gradient)."""
        return self.net.backprop(tape, g)[0]

    def predict(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every member on every row: obs [N, O] (shared) or [M, N, O] (member m on its own rows).
        Returns (next obs [M, N, O], reward [M, N], termination logit [M, N]); no autograd."""
        out = self.run(self.in_norm.normalize(torch.cat([obs, act], dim=-1)))[0]
        O = self.obs_dim
        next_obs = obs + self.delta_norm.denormalize(out[..., :O])
        return next_obs, out[..., O], out[..., O + 1]

    def loss(self, obs, act, next_obs, reward, terminated) -> torch.Tensor:
        """Σ_m of the member's mean losses on its own rows ([M, B, …] each, see the module docstring)."""
        return self.head_loss(self(self.in_norm.normalize(torch.cat([obs, act], dim=-1))), obs, next_obs,
                              reward, terminated)

    def head_loss(self, out, obs, next_obs, reward, terminated) -> torch.Tensor:
        """:meth:`loss` from the network's outputs ``out`` [M, B, O+2]."""
        O = self.obs_dim
        delta = self.delta_norm.normalize(next_obs - obs)
        dyn = (out[..., :O] - delta).square().mean(dim=(1, 2))
        rew = (out[..., O] - reward).square().mean(dim=1)
        term = F.binary_cross_entropy_with_logits(out[..., O + 1], terminated, reduction="none").mean(dim=1)
        return (dyn + rew + term).sum()


def transitions(buffer, indices: np.ndarray) -> tuple[torch.Tensor, ...]:
    """(s, a, s', r, terminated) of the stored transitions at ``indices`` (any shape [*]), as tensors [*, …].

    One-step windows with γ = 1: ``returns[:, 0]`` is r and ``discount[:, 0]`` is 0 exactly where the
    transition terminated (a truncated one keeps 1: a time limit is not a termination, DESIGN §1)."""
    w = buffer.windows(indices.reshape(-1), 1, 1.0)
    shape = indices.shape

    def t(x, *tail):
        return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).reshape(*shape, *tail)

    O, A = w.obs.shape[1], w.action.shape[1]
    return (t(w.obs, O), t(w.action, A), t(w.next_obs[:, 0], O), t(w.returns[:, 0]),
            1.0 - t(w.discount[:, 0]))


class WorldModel:
    """The ensemble with its optimiser, sampler and schedule (the part the trainer drives)."""

    def __init__(self, cfg: Config, obs_dim: int, act_dim: int):
        self.cfg = cfg
        self.net = EnsembleModel(obs_dim, act_dim, cfg.model_hidden, cfg.model_members)
        self.opt = FusedAdam(self.net.net.parameters(), lr=cfg.model_lr)
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 0x5EED_40DE1]))
        self.updates = 0

    @property
    def ready(self) -> bool:
        """Whether the model has trained for ``model_warmup`` updates (its targets are used from then on)."""
        return self.updates >= self.cfg.model_warmup and self.updates > 0

    def step(self, obs, act, next_obs, reward, terminated) -> torch.Tensor:
        """One Adam step on member-wise batches [M, B_m, …]; returns the loss (detached)."""
        self.net.in_norm.update(torch.cat([obs, act], dim=-1))
        self.net.delta_norm.update(next_obs - obs)
        # autograd on the loss head only; the members' backward is the hand-written one (EnsembleMLP.backprop)
        out, tape = self.net.run(self.net.in_norm.normalize(torch.cat([obs, act], dim=-1)))
        out = out.detach().requires_grad_(True)
        loss = self.net.head_loss(out, obs, next_obs, reward, terminated)
        (g,) = torch.autograd.grad(loss, out)
        self.opt.step(self.net.backprop(tape, g))
        self.updates += 1
        return loss.detach()

    def train_block(self, buffer, steps: int) -> dict[str, float]:
        """The model's share of one update block of ``steps`` env steps (module docstring). Returns
        ``model_loss`` (mean over the block's updates) and the held-out errors of :meth:`heldout_error`."""
        stats = self.heldout_error(buffer, steps) if self.updates else {}
        count = round(steps * self.cfg.model_updates_per_step)
        if count < 1:
            return stats
        M, B = self.cfg.model_members, self.cfg.model_batch_size
        idx = self.rng.integers(0, len(buffer), (count, M, B))
        obs, act, nxt, rew, term = transitions(buffer, idx)
        losses = torch.stack([self.step(obs[i], act[i], nxt[i], rew[i], term[i]) for i in range(count)])
        stats["model_loss"] = float(losses.mean()) / M
        return stats

    @torch.no_grad()
    def heldout_error(self, buffer, newest: int) -> dict[str, float]:
        """One-step errors of the member mean on the ``newest`` stored transitions (not yet trained on):
        ``model_err_obs`` mean squared error of ŝ' per dimension, ``model_err_obs_rel`` the same divided
        by the variance of s' − s (1 = no better than predicting the mean change), ``model_err_reward``."""
        newest = min(newest, len(buffer))
        if newest < 1:
            return {}
        obs, act, nxt, rew, _ = transitions(buffer, np.arange(len(buffer) - newest, len(buffer)))
        pred_obs, pred_rew, _ = self.net.predict(obs, act)
        err = (pred_obs.mean(0) - nxt).square().mean(0)
        var = self.net.delta_norm.std.square()
        return {"model_err_obs": float(err.mean()), "model_err_obs_rel": float((err / var).mean()),
                "model_err_reward": float((pred_rew.mean(0) - rew).square().mean())}

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "opt": self.opt.state_dict(), "rng": self.rng.bit_generator.state,
                "updates": self.updates}

    def load_state_dict(self, d: dict) -> None:
        self.net.load_state_dict(d["net"])
        self.opt.load_state_dict(d["opt"])
        self.rng.bit_generator.state = d["rng"]
        self.updates = int(d["updates"])
