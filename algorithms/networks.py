"""Actor and critic networks (Spinning Up ``core.py`` style: networks separate from algorithms).

Shapes: B = batch, O = obs_dim, A = act_dim, C = number of critics. Actions live in [-1, 1];
scaling to the environment's bounds happens at the env edge (:mod:`algorithms.trainer`).
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torch.nn import functional as F


def mlp(sizes: list[int], out_act: type[nn.Module] | None = None) -> nn.Sequential:
    """ReLU MLP with layer sizes ``sizes`` (input first, output last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act())
    return nn.Sequential(*layers)


class DeterministicActor(nn.Module):
    """μ(s) = tanh(MLP(s)): [B, O] -> [B, A] in [-1, 1] (DDPG, TD3)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim], nn.Tanh)

    def forward(self, obs_BO: torch.Tensor) -> torch.Tensor:
        return self.net(obs_BO)


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class SquashedGaussianActor(nn.Module):
    """SAC's tanh-squashed Gaussian policy.

    ``forward(obs [B, O], deterministic)`` returns (action [B, A] in [-1, 1], log π(a|s) [B]).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.trunk = mlp([obs_dim, *hidden])
        self.trunk.append(nn.ReLU())
        self.mu = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)

    def forward(self, obs_BO: torch.Tensor, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(obs_BO)
        mu = self.mu(h)
        if deterministic:
            return torch.tanh(mu), torch.zeros(mu.shape[0], device=mu.device)
        log_std = self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)
        std = log_std.exp()
        u = mu + std * torch.randn_like(mu)
        # log N(u; mu, std) minus the tanh Jacobian (SAC paper, appendix C; numerically stable form).
        logp = (-0.5 * ((u - mu) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return torch.tanh(u), logp


class CriticSet(nn.Module):
    """C independent critics Q_c(s, a) with their target copies.

    ``forward(obs [B, O], act [B, A]) -> [C, B]``; ``target(...)`` the same with target weights.
    ``bootstrap(obs, act) -> [B]`` is the value the backups bootstrap from: the target critic
    for C = 1, the clipped minimum over target critics for C = 2 (TD3, Fujimoto et al. 2018).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], count: int):
        super().__init__()
        self.nets = nn.ModuleList(mlp([obs_dim + act_dim, *hidden, 1]) for _ in range(count))
        self.targets = copy.deepcopy(self.nets)
        self.targets.requires_grad_(False)

    @staticmethod
    def _run(nets: nn.ModuleList, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], dim=-1)
        return torch.stack([net(x).squeeze(-1) for net in nets])

    def forward(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        return self._run(self.nets, obs_BO, act_BA)

    def first(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        """Q_1(s, a) [B] — the critic DDPG/TD3 actors ascend."""
        return self.nets[0](torch.cat([obs_BO, act_BA], dim=-1)).squeeze(-1)

    def target(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        return self._run(self.targets, obs_BO, act_BA)

    def bootstrap(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        return self.target(obs_BO, act_BA).min(dim=0).values


@torch.no_grad()
def polyak(net: nn.Module, target: nn.Module, tau: float) -> None:
    """θ⁻ ← (1 − τ) θ⁻ + τ θ (paper Eq. target network update)."""
    for p, tp in zip(net.parameters(), target.parameters()):
        tp.mul_(1.0 - tau).add_(p, alpha=tau)
