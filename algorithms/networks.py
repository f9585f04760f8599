"""Actor and critic networks (Spinning Up ``core.py`` style: networks separate from algorithms).

Shapes: B = batch, O = obs_dim, A = act_dim, C = number of critics, H = hidden width. Actions live
in [-1, 1]; scaling to the environment's bounds happens at the env edge (:mod:`algorithms.trainer`).

Every MLP here is evaluated by :mod:`algorithms.fastmlp` (one hand-written forward/backward for the
whole network, checked against autograd in ``tests/test_fastpath.py``), and a set of C critics is one
:class:`EnsembleMLP` with stacked weights, evaluated by one batched matmul per layer
(mbrl-lib's ``EnsembleLinearLayer``) instead of C separate networks.
"""

from __future__ import annotations

import copy
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from torch import nn

from algorithms.fastmlp import Tape, mlp_backprop, mlp_forward, mlp_run, squashed_gaussian


def _init_layers(sizes: list[int], count: int) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """``count`` networks' weights [count, in, out] and biases [count, 1, out], drawn as ``nn.Linear``
    draws them (same distribution and, under the same seed, the same values as ``count`` separate
    ``nn.Sequential`` MLPs created one after the other)."""
    per_net = [[nn.Linear(sizes[i], sizes[i + 1]) for i in range(len(sizes) - 1)] for _ in range(count)]
    weights = [torch.stack([net[i].weight.detach().T for net in per_net]).contiguous()
               for i in range(len(sizes) - 1)]
    biases = [torch.stack([net[i].bias.detach()[None] for net in per_net]).contiguous()
              for i in range(len(sizes) - 1)]
    return weights, biases


def _hooked(module: nn.Module, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Fire ``module``'s forward hooks for a :meth:`run` as a call would (so whoever counts network
    evaluations, e.g. the compute instrument, sees every one); a hook's return value replaces ``y``."""
    for hook in module._forward_hooks.values():
        out = hook(module, (x,), y)
        y = y if out is None else out
    return y


class EnsembleMLP(nn.Module):
    """C MLPs of one shape as stacked weights; one call evaluates all C (one batched matmul per layer).

    ``sizes`` = [in, *hidden, out]; ReLU between layers; ``out_act`` None, 'tanh' or 'relu'.
    Parameters ``w{l}`` [C, in_l, out_l] and ``b{l}`` [C, 1, out_l].
    ``forward(x [B, in] (shared by all members) or [C, B, in]) -> [C, B, out]``.

    Indexing and iteration give the members: ``ens[c]`` is an ``nn.Module`` view of network c
    (``forward(x [B, in]) -> [B, out]``, no parameters of its own). Code that hooks one network (the
    compute instrument, tests) hooks a member: forward hooks registered on a member also fire when
    the ensemble evaluates it, with that member's output slice [B, out], and a gradient reaching that
    slice reaches the hook; without member hooks the ensemble's output is returned untouched.
    """

    def __init__(self, sizes: list[int], count: int = 1, out_act: str | None = None):
        super().__init__()
        self.sizes, self.count, self.out_act = list(sizes), count, out_act
        weights, biases = _init_layers(self.sizes, count)
        for i, (w, b) in enumerate(zip(weights, biases)):
            setattr(self, f"w{i}", nn.Parameter(w))
            setattr(self, f"b{i}", nn.Parameter(b))
        self._views()

    def _views(self) -> None:
        # members are views, not submodules: they own no parameters and stay out of state_dict()
        object.__setattr__(self, "members", tuple(EnsembleMember(self, c) for c in range(self.count)))
        detached = [p.detach() for p in self.params()]  # views on the same storage: follow every in-place step
        object.__setattr__(self, "_detached", detached)
        object.__setattr__(self, "_member_detached", [[p[c] for p in detached] for c in range(self.count)])

    def params(self) -> list[torch.Tensor]:
        """[w0, b0, w1, b1, …]: the layout :func:`algorithms.fastmlp.mlp_forward` takes."""
        return [getattr(self, f"{kind}{i}") for i in range(len(self.sizes) - 1) for kind in "wb"]

    def forward(self, x: torch.Tensor, members: list[int] | None = None) -> torch.Tensor:
        """All C networks, or only ``members`` (S of them: ``x [B, in] -> [S, B, out]``, one batched
        call on the gathered weight slices; REDQ's target subset). Member hooks fire for those evaluated."""
        params = self.params()
        if members is not None:
            index = torch.as_tensor(members, dtype=torch.long)
            params = [p.index_select(0, index) for p in params]
        y = mlp_forward(x, params, self.out_act)
        if any(m._forward_hooks for m in self.members):
            y = self._report_to_members(x if x.dim() == 2 else x[0], y,
                                        range(self.count) if members is None else members)
        return y

    def run(self, x: torch.Tensor, member: int | None = None, members: list[int] | None = None
            ) -> tuple[torch.Tensor, Tape]:
        """Without autograd: (y [C, B, out] — [S, B, out] of the S networks ``members``, or [B, out] of
        network ``member`` alone — and its :class:`Tape`). ``x`` [B, in] (shared) or [C, B, in]. The
        learner's update path (see :meth:`backprop`); member hooks fire for the networks evaluated."""
        if self.count == 1 and member is None and members is None:  # an ensemble of one: 2-D products
            y, tape = mlp_run(x if x.dim() == 2 else x[0], self._member_detached[0], self.out_act)
            y, tape.single = y[None], True
            return _hooked(self.members[0], tape.x, y[0])[None] if self.members[0]._forward_hooks else y, tape
        if members is not None:
            index = torch.as_tensor(members, dtype=torch.long)
            params = [p.index_select(0, index) for p in self._detached]
        else:
            params = self._detached if member is None else self._member_detached[member]
        y, tape = mlp_run(x, params, self.out_act)
        tape.member = member
        if member is not None:
            return _hooked(self.members[member], x, y), tape
        if any(m._forward_hooks for m in self.members):
            y = self._report_to_members(x if x.dim() == 2 else x[0], y,
                                        range(self.count) if members is None else members)
        return y, tape

    def backprop(self, tape: Tape, g: torch.Tensor, need_w: bool = True, need_x: bool = False
                 ) -> tuple[list[torch.Tensor] | None, torch.Tensor | None]:
        """Gradients of ⟨g, y⟩ for a :meth:`run` of the whole ensemble or of one member (``g`` shaped
        like its y): (gradients in :meth:`params`' layout or None, the input's gradient or None; a
        shared [B, in] input gets the sum over members)."""
        if tape.member is not None and need_w:
            raise ValueError("weight gradients of one member alone are not supported; run the ensemble")
        if tape.single:
            grads, g_x = mlp_backprop(tape, self._member_detached[0], g[0], need_w, need_x)
            grads = None if grads is None else [t.view(p.shape) for t, p in zip(grads, self._detached)]
            return grads, g_x
        params = self._detached if tape.member is None else self._member_detached[tape.member]
        return mlp_backprop(tape, params, g, need_w, need_x)

    def _report_to_members(self, x_B: torch.Tensor, y: torch.Tensor, members) -> torch.Tensor:
        parts = list(y.unbind(0))
        for slot, c in enumerate(members):
            member = self.members[c]
            for hook in member._forward_hooks.values():
                out = hook(member, (x_B,), parts[slot])
                parts[slot] = parts[slot] if out is None else out
        return torch.stack(parts)

    def __getitem__(self, c: int) -> EnsembleMember:
        return self.members[c]

    def __iter__(self):
        return iter(self.members)

    def __len__(self) -> int:
        return self.count

    def __deepcopy__(self, memo):
        new = EnsembleMLP.__new__(EnsembleMLP)
        memo[id(self)] = new
        nn.Module.__init__(new)
        new.sizes, new.count, new.out_act = list(self.sizes), self.count, self.out_act
        for name, p in self.named_parameters(recurse=False):
            setattr(new, name, nn.Parameter(p.detach().clone(), requires_grad=p.requires_grad))
        new._views()
        return new


class EnsembleMember(nn.Module):
    """Network c of an :class:`EnsembleMLP`: ``forward(x [B, in]) -> [B, out]`` on its weight slices."""

    def __init__(self, ensemble: EnsembleMLP, index: int):
        super().__init__()
        object.__setattr__(self, "ensemble", ensemble)  # not a submodule (no parameter cycle)
        self.index = index

    def forward(self, x_B: torch.Tensor) -> torch.Tensor:
        c = self.index
        params = [p[c] for p in self.ensemble.params()]
        return mlp_forward(x_B, params, self.ensemble.out_act)

    def __getitem__(self, layer: int) -> LayerView:
        """Layer ``layer`` of this network (``-1`` = the output layer), as ``nn.Linear`` shows it."""
        params = self.ensemble.params()
        w, b = params[0::2][layer], params[1::2][layer]
        return LayerView(weight=w[self.index].mT, bias=b[self.index, 0])


@dataclass
class LayerView:
    """One layer of an ensemble member: ``weight`` [out, in] and ``bias`` [out], views on the stacked
    parameters (writing into them changes the network, e.g. ``member[-1].bias.fill_(c)``)."""

    weight: torch.Tensor
    bias: torch.Tensor


class MLP(nn.Module):
    """One MLP ``forward(x [B, in]) -> [B, out]`` on the fast path (an :class:`EnsembleMLP` of one,
    without the ensemble axis). Parameters ``w{l}`` [in_l, out_l], ``b{l}`` [out_l]."""

    def __init__(self, sizes: list[int], out_act: str | None = None):
        super().__init__()
        self.sizes, self.out_act = list(sizes), out_act
        weights, biases = _init_layers(self.sizes, 1)
        for i, (w, b) in enumerate(zip(weights, biases)):
            setattr(self, f"w{i}", nn.Parameter(w[0]))
            setattr(self, f"b{i}", nn.Parameter(b[0, 0]))
        self._views()

    def _views(self) -> None:
        detached = [p.detach() for p in self.params()]
        object.__setattr__(self, "_detached", detached)
        # numpy views on the same storage (acting on one observation, :func:`algorithms.fastmlp.mlp_act`)
        object.__setattr__(self, "_numpy", [p.numpy() for p in detached])

    def __deepcopy__(self, memo):
        new = MLP.__new__(MLP)
        memo[id(self)] = new
        nn.Module.__init__(new)
        new.sizes, new.out_act = list(self.sizes), self.out_act
        for name, p in self.named_parameters(recurse=False):
            setattr(new, name, nn.Parameter(p.detach().clone(), requires_grad=p.requires_grad))
        new._views()
        return new

    def params(self) -> list[torch.Tensor]:
        return [getattr(self, f"{kind}{i}") for i in range(len(self.sizes) - 1) for kind in "wb"]

    def forward(self, x_B: torch.Tensor) -> torch.Tensor:
        return mlp_forward(x_B, self.params(), self.out_act)

    def run(self, x_B: torch.Tensor) -> tuple[torch.Tensor, Tape]:
        """Without autograd: (y [B, out], its :class:`Tape`); see :meth:`EnsembleMLP.run`."""
        return mlp_run(x_B, self._detached, self.out_act)

    def backprop(self, tape: Tape, g_BO: torch.Tensor, need_w: bool = True, need_x: bool = False
                 ) -> tuple[list[torch.Tensor] | None, torch.Tensor | None]:
        """Gradients of ⟨g, y⟩ for a :meth:`run`: (gradients in :meth:`params`' layout or None, dL/dx or None)."""
        return mlp_backprop(tape, self._detached, g_BO, need_w, need_x)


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
