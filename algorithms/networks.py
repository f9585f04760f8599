"""Actor and critic networks (Spinning Up ``core.py`` style: networks separate from algorithms).

Shapes: B = batch, O = obs_dim, A = act_dim, C = number of critics, H = hidden width. Actions live
in [-1, 1]; scaling to the environment's bounds happens at the env edge (:mod:`algorithms.trainer`).

The networks are built from the fast-path MLP modules of :mod:`algorithms.ensemble`: an actor is one
:class:`~algorithms.ensemble.MLP`, a set of C critics is one :class:`~algorithms.ensemble.EnsembleMLP`
with stacked weights, evaluated by one batched matmul per layer instead of C separate networks.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager

import torch
from torch import nn

from algorithms.ensemble import MLP, EnsembleMLP, _hooked, _init_layers
from algorithms.fastmlp import Tape, mlp_forward, squashed_gaussian


class DeterministicActor(nn.Module):
    """μ(s) = tanh(MLP(s)): [B, O] -> [B, A] in [-1, 1] (DDPG, TD3)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = MLP([obs_dim, *hidden, act_dim], "tanh")

    def forward(self, obs_BO: torch.Tensor) -> torch.Tensor:
        return self.net(obs_BO)

    def run(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, Tape]:
        """μ(s) [B, A] without autograd, and its tape (:meth:`MLP.run`; this module's hooks fire)."""
        y, tape = self.net.run(obs_BO)
        return _hooked(self, obs_BO, y), tape

    def backprop(self, tape: Tape, g_BA: torch.Tensor) -> list[torch.Tensor]:
        """∂⟨g, μ(s)⟩/∂θ_μ for a :meth:`run` (no input gradient)."""
        return self.net.backprop(tape, g_BA)[0]


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class SquashedGaussianActor(nn.Module):
    """SAC's tanh-squashed Gaussian policy: one MLP [O, *hidden, 2A] whose output is [μ | log σ].

    ``forward(obs [B, O], deterministic)`` returns (action [B, A] in [-1, 1], log π(a|s) [B]); the
    sampling head is one autograd node (:func:`algorithms.fastmlp.squashed_gaussian`).
    ``trunk(obs) -> h [B, H]``, ``mu(h)``, ``log_std(h) -> [B, A]`` evaluate the parts (views on the
    same weights, for tests and instruments); the heads are drawn as two ``nn.Linear(H, A)``.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.act_dim = act_dim
        self.net = MLP([obs_dim, *hidden, 2 * act_dim])
        w_trunk, b_trunk = _init_layers([obs_dim, *hidden], 1)
        (w_mu,), (b_mu,) = _init_layers([hidden[-1], act_dim], 1)
        (w_ls,), (b_ls,) = _init_layers([hidden[-1], act_dim], 1)
        with torch.no_grad():
            for i, (w, b) in enumerate(zip(w_trunk, b_trunk)):
                getattr(self.net, f"w{i}").copy_(w[0])
                getattr(self.net, f"b{i}").copy_(b[0, 0])
            last = len(hidden)
            getattr(self.net, f"w{last}").copy_(torch.cat([w_mu[0], w_ls[0]], dim=1))
            getattr(self.net, f"b{last}").copy_(torch.cat([b_mu[0, 0], b_ls[0, 0]]))
        object.__setattr__(self, "trunk", _Part(self, None))
        object.__setattr__(self, "mu", _Part(self, slice(0, act_dim)))
        object.__setattr__(self, "log_std", _Part(self, slice(act_dim, 2 * act_dim)))

    def forward(self, obs_BO: torch.Tensor, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(obs_BO)
        if deterministic:
            return torch.tanh(out[:, : self.act_dim]), torch.zeros(out.shape[0], device=out.device)
        eps = torch.randn(out.shape[0], self.act_dim)
        return squashed_gaussian(out, eps, LOG_STD_MIN, LOG_STD_MAX)

    def run(self, obs_BO: torch.Tensor) -> tuple[torch.Tensor, Tape]:
        """The network output [μ | log σ] [B, 2A] without autograd, and its tape (:meth:`MLP.run`);
        the sampling head is :func:`algorithms.fastmlp.squashed_gaussian_forward` (this module's hooks fire)."""
        y, tape = self.net.run(obs_BO)
        return _hooked(self, obs_BO, y), tape

    def backprop(self, tape: Tape, g_B2A: torch.Tensor) -> list[torch.Tensor]:
        """∂⟨g, out⟩/∂θ_π for a :meth:`run` (no input gradient)."""
        return self.net.backprop(tape, g_B2A)[0]


class _Part(nn.Module):
    """A part of a :class:`SquashedGaussianActor`: its trunk (``cols`` None: x -> h) or one head (h -> cols)."""

    def __init__(self, actor: SquashedGaussianActor, cols: slice | None):
        super().__init__()
        object.__setattr__(self, "actor", actor)
        self.cols = cols

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        params = self.actor.net.params()
        if self.cols is None:
            return mlp_forward(x, params[:-2], "relu")
        return torch.addmm(params[-1][self.cols], x, params[-2][:, self.cols])


class CriticSet(nn.Module):
    """N critics Q_c(s, a) as one :class:`EnsembleMLP`, with their target copy and the reduction rules.

    Scalar critics (``quantiles`` = 0): one output each. Quantile critics (``quantiles`` = Q ≥ 1, TQC):
    Q outputs each, the quantiles z_c^q(s, a) at levels τ_q = (q + ½)/Q; their value Q_c is the mean.

    ``forward(obs [B, O], act [B, A]) -> [C, B]`` values (quantile critics: mean over quantiles);
    ``quantiles_of(obs, act) -> [C, B, Q]``; ``target(...)`` the target values [C, B].
    ``bootstrap(obs, act)`` is what the backups bootstrap from, by ``target_rule``:

        min         min_c Q'_c                  [B]   (C = 1: Q'_1; C = 2: TD3's clipped minimum)
        subset-min  min_{c ∈ S} Q'_c            [B]   S: ``subset_size`` of the C, drawn per update (REDQ)
        mean        mean_c Q'_c                 [B]
        truncated   the C·Q target atoms sorted, the ``drop``·C largest dropped  [B, C·Q − drop·C]  (TQC)

    ``actor_value(obs, act) -> [B]`` is the Q the actor ascends, by ``actor_rule``: 'first' (Q_1,
    DDPG/TD3), 'min' (SAC) or 'mean' (REDQ, TQC) over the C critics.
    ``nets[c]`` / ``targets[c]`` are the single critics (views, see :class:`EnsembleMLP`).
    :meth:`run` / :meth:`backprop` are the no-autograd path of the learner's update.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], count: int, quantiles: int = 0,
                 target_rule: str = "min", subset_size: int = 2, drop: int = 0, actor_rule: str = "first"):
        super().__init__()
        self.obs_dim = obs_dim
        self.count, self.quantiles = count, quantiles
        self.target_rule, self.subset_size, self.drop, self.actor_rule = target_rule, subset_size, drop, actor_rule
        self.nets = EnsembleMLP([obs_dim + act_dim, *hidden, max(quantiles, 1)], count)
        self.targets = copy.deepcopy(self.nets)
        self.targets.requires_grad_(False)
        self._subset: list[int] | None = None

    def _run(self, nets: EnsembleMLP, obs: torch.Tensor, act: torch.Tensor,
             members: list[int] | None = None) -> torch.Tensor:
        y = nets(torch.cat([obs, act], dim=-1), members)
        return y.squeeze(-1) if self.quantiles == 0 else y.mean(-1)

    def forward(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        return self._run(self.nets, obs_BO, act_BA)

    def quantiles_of(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        """z_c^q(s, a) [C, B, Q] of the online critics (quantile critics only)."""
        return self.nets(torch.cat([obs_BO, act_BA], dim=-1))

    def first(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        """Q_1(s, a) [B] — the critic DDPG/TD3 actors ascend (quantile critics: its mean over quantiles)."""
        y = self.nets[0](torch.cat([obs_BO, act_BA], dim=-1))
        return y.squeeze(-1) if self.quantiles == 0 else y.mean(-1)

    def target(self, obs_BO: torch.Tensor, act_BA: torch.Tensor, members: list[int] | None = None
               ) -> torch.Tensor:
        """Target values Q'_c(s, a) [C, B] (or [S, B] of ``members``), without autograd."""
        y = self.targets.run(torch.cat([obs_BO, act_BA], dim=-1), members=members)[0]
        return y.squeeze(-1) if self.quantiles == 0 else y.mean(-1)

    @contextmanager
    def subset(self, members: list[int] | None):
        """Within this block, 'subset-min' bootstraps use ``members`` (the learner's per-update draw)."""
        self._subset = members
        try:
            yield
        finally:
            self._subset = None

    def bootstrap(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        if self.target_rule == "subset-min":
            # outside an update (diagnostics, instruments) the subset comes from torch's global stream,
            # which those observers fork: they never move the learner's own stream
            members = self._subset if self._subset is not None else \
                torch.randperm(self.count)[: self.subset_size].tolist()
            return self.target(obs_BO, act_BA, members).amin(dim=0)
        if self.target_rule == "truncated":
            z = self.targets.run(torch.cat([obs_BO, act_BA], dim=-1))[0]  # [C, B, Q]
            pooled = z.permute(1, 0, 2).reshape(z.shape[1], -1).sort(dim=1).values
            return pooled[:, : pooled.shape[1] - self.drop * self.count]
        q_CB = self.target(obs_BO, act_BA)
        if self.target_rule == "mean":
            return q_CB.mean(dim=0)
        return q_CB[0] if len(q_CB) == 1 else q_CB.amin(dim=0)

    # -- the update's path: no autograd ----------------------------------------------------------
    def run(self, obs_BO: torch.Tensor, act_BA: torch.Tensor, member: int | None = None
            ) -> tuple[torch.Tensor, Tape]:
        """The critics' outputs [C, B, K] (K = 1, or the Q quantiles; [B, K] of critic ``member`` alone)
        without autograd, and the tape for :meth:`backprop`."""
        return self.nets.run(torch.cat([obs_BO, act_BA], dim=-1), member)

    def backprop(self, tape: Tape, g_y: torch.Tensor, need_w: bool = True
                 ) -> tuple[list[torch.Tensor] | None, torch.Tensor | None]:
        """For a :meth:`run` and g = ∂L/∂y (shaped like its outputs): (∂L/∂θ_Q if ``need_w``, else None;
        ∂L/∂a [B, A] if not ``need_w`` — the actor's path through frozen critics — else None)."""
        grads, g_x = self.nets.backprop(tape, g_y, need_w=need_w, need_x=not need_w)
        return grads, (None if g_x is None else g_x[..., self.obs_dim:])

    def ascent(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(v [B], ∂(−mean_B v)/∂a [B, A]) for the value the actor ascends, by ``actor_rule``: Q_1 ('first',
        DDPG/TD3: only critic 1 is run), min_c Q_c ('min', SAC: −1/B on each row's minimising critic) or
        mean_c Q_c ('mean', REDQ/TQC); a quantile critic's Q is the mean of its quantiles. No critic
        weight gradient is computed."""
        B = obs_BO.shape[0]
        if self.actor_rule == "first":
            y, tape = self.run(obs_BO, act_BA, member=0)                       # [B, K]
            v_B = y[:, 0] if y.shape[-1] == 1 else y.mean(-1)
            g = torch.full_like(y, -1.0 / (B * y.shape[-1]))
        else:
            y, tape = self.run(obs_BO, act_BA)                                 # [C, B, K]
            C, K = y.shape[0], y.shape[-1]
            q_CB = y.mean(-1)
            if self.actor_rule == "mean":
                v_B = q_CB.mean(dim=0)
                g = torch.full_like(y, -1.0 / (B * C * K))
            else:
                v_B, which_B = q_CB.min(dim=0)
                g = torch.zeros_like(q_CB).scatter_(0, which_B[None], -1.0 / (B * K)).unsqueeze(-1)
                g = g if K == 1 else g.expand(y.shape).contiguous()
        return v_B, self.backprop(tape, g, need_w=False)[1]

    def actor_value(self, obs_BO: torch.Tensor, act_BA: torch.Tensor) -> torch.Tensor:
        """The value :meth:`ascent` ascends, on the autograd path (for instruments and tests)."""
        if self.actor_rule == "first":
            return self.first(obs_BO, act_BA)
        q_CB = self(obs_BO, act_BA)
        return q_CB.mean(dim=0) if self.actor_rule == "mean" else q_CB.amin(dim=0)


@torch.no_grad()
def polyak(params: list[torch.Tensor], target_params: list[torch.Tensor], tau: float) -> None:
    """θ⁻ ← (1 − τ) θ⁻ + τ θ (paper Eq. target network update), one foreach op over all tensors."""
    torch._foreach_lerp_(target_params, params, tau)
