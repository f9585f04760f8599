"""The MLP modules on the fast path: :class:`MLP` (one network) and :class:`EnsembleMLP` (C networks of
one shape with stacked weights), out of which :mod:`algorithms.networks` builds actors and critics.

Shapes: B = batch, C = number of networks in an ensemble, in/out = a network's input/output width.

Every MLP here is evaluated by :mod:`algorithms.fastmlp` (one hand-written forward/backward for the
whole network, checked against autograd in ``tests/test_fastpath.py``), and a set of C critics is one
:class:`EnsembleMLP` with stacked weights, evaluated by one batched matmul per layer
(mbrl-lib's ``EnsembleLinearLayer``) instead of C separate networks.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from algorithms.fastmlp import Tape, mlp_backprop, mlp_forward, mlp_run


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
