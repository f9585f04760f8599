"""A hand-written forward and backward for the fixed MLP shape of every network here.

``mlp_forward(x, [W0, b0, W1, b1, …], out_act)`` computes::

    h_0 = x,   h_{l+1} = relu(h_l W_l + b_l)   (last layer: out_act = None | 'tanh' | 'relu')

on one network (x [B, in], W_l [in_l, out_l], b_l [out_l] or [1, out_l]) or on an ensemble of C
networks (x [C, B, in] or one [B, in] for all, W_l [C, in_l, out_l], b_l [C, 1, out_l]; one ``bmm``
per layer).

Two ways in: :func:`mlp_run` / :func:`mlp_backprop` evaluate and differentiate without autograd at all
(the learner's update: it knows which gradients it needs and asks for exactly those), and
:func:`mlp_forward` wraps the same two functions as one autograd node for every other caller.

Why by hand: at B = 100 the per-op cost of PyTorch's autograd (one graph node, saved tensors and a
dispatch per elementary op) is a large part of an update. Here the forward is one product and one
in-place bias add per layer with the activation applied in place, and the backward does exactly the
products it needs, into fresh tensors::

    g ← g · (1 − y²) (tanh) or g · [y > 0] (relu)               at the output
    ∂W_l = h_lᵀ g,  ∂b_l = Σ_B g                                 only when the weights need a gradient
    g ← (g W_lᵀ) · [h_l > 0]                                     below every layer but the first,
                                                                 and below the first only when x needs it

So a critic step skips the input gradient of the first layer, and an actor step through frozen
critics skips every weight gradient — the products autograd would do, so ``torch.utils.flop_counter``
counts the same FLOPs (the compute instrument counts :func:`mlp_backprop`'s as backward).
``tests/test_fastpath.py`` checks values and gradients against autograd.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch.autograd.function import once_differentiable

_threshold_backward = torch.ops.aten.threshold_backward


def _affine(h: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """h W + b: a product, then the bias added in place (on this CPU ``addmm``/``baddbmm`` first copy the
    broadcast bias into the output and run the product with β = 1, which measured slower than this)."""
    return (torch.mm(h, w) if h.dim() == 2 else torch.bmm(h, w)).add_(b)


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.mm(a, b) if a.dim() == 2 else torch.bmm(a, b)


@dataclass
class Tape:
    """What :func:`mlp_backprop` needs from one :func:`mlp_run`: the input and every layer's output."""

    x: torch.Tensor
    hs: list[torch.Tensor]
    out_act: str | None
    shared: bool = False
    """``x`` was one [B, in] input broadcast to every member of an ensemble (its gradient is summed)."""
    member: int | None = None
    """The ensemble member the run evaluated alone (:meth:`algorithms.networks.EnsembleMLP.run`), if any."""
    single: bool = False
    """An ensemble of one run with 2-D products (its outputs and gradients get the ensemble axis back)."""


def mlp_run(x: torch.Tensor, params: list[torch.Tensor], out_act: str | None = None) -> tuple[torch.Tensor, Tape]:
    """The MLP without autograd: (output, :class:`Tape` for :func:`mlp_backprop`).

    ``x`` [B, in] with 2-D params, [C, B, in] with stacked params, or [B, in] with stacked params (one input
    for every member; it is copied to [C, B, in], which is cheap at the input width and keeps every
    product on contiguous operands — a stride-0 batch made ``bmm`` about 1.5× slower here). Pass
    detached parameters (views): nothing here records a graph.
    """
    shared = x.dim() == 2 and params[0].dim() == 3
    if shared:
        x = x.expand(params[0].shape[0], *x.shape).contiguous()
    layers = len(params) // 2
    hs = []
    h = x
    for i in range(layers):
        h = _affine(h, params[2 * i], params[2 * i + 1])
        if i < layers - 1 or out_act == "relu":
            h.relu_()
        elif out_act == "tanh":
            h.tanh_()
        hs.append(h)
    return h, Tape(x, hs, out_act, shared)


def mlp_backprop(tape: Tape, params: list[torch.Tensor], g: torch.Tensor, need_w: bool = True,
                 need_x: bool = False) -> tuple[list[torch.Tensor] | None, torch.Tensor | None]:
    """Gradients of ⟨g, y⟩ for the run on ``tape`` (``g`` shaped like its output): (weight and bias
    gradients in ``params``' layout or None, input gradient or None) — the equations of the module
    docstring, nothing more (no input gradient of the first layer unless ``need_x``)."""
    weights, hs, x = params[0::2], tape.hs, tape.x
    layers = len(weights)
    grads: list[torch.Tensor] | None = [None] * (2 * layers) if need_w else None  # type: ignore[list-item]
    if tape.out_act == "tanh":
        y = hs[-1]
        g = g - g * y * y
    elif tape.out_act == "relu":
        g = _threshold_backward(g, hs[-1], 0)
    for i in reversed(range(layers)):
        h_in = hs[i - 1] if i > 0 else x
        if grads is not None:
            grads[2 * i] = _mm(h_in.mT, g)
            grads[2 * i + 1] = g.sum(0) if g.dim() == 2 else g.sum(1, keepdim=True)
        if i > 0:
            g = _threshold_backward(_mm(g, weights[i].mT), h_in, 0)
        elif need_x:
            g = _mm(g, weights[0].mT)
            return grads, (g.sum(0) if tape.shared else g)
    return grads, None


class _MLPFunction(torch.autograd.Function):
    """The MLP as one autograd node: :func:`mlp_run` forward, :func:`mlp_backprop` backward."""

    @staticmethod
    def forward(ctx, out_act, x, *params):
        ctx.single = params[0].dim() == 3 and params[0].shape[0] == 1  # an ensemble of one: 2-D products
        ctx.x_dim, ctx.shapes = x.dim(), [p.shape for p in params]
        if ctx.single:
            x, params = (x[0] if x.dim() == 3 else x), [p[0] for p in params]
        y, tape = mlp_run(x, list(params), out_act)
        ctx.tape = tape
        ctx.save_for_backward(*params)
        return y[None] if ctx.single else y

    @staticmethod
    @once_differentiable
    def backward(ctx, g):
        params = list(ctx.saved_tensors)
        need_x, need_w = ctx.needs_input_grad[1], any(ctx.needs_input_grad[2:])
        grads, g_x = mlp_backprop(ctx.tape, params, g[0] if ctx.single else g, need_w, need_x)
        grads = [None] * len(ctx.shapes) if grads is None else [t.view(s) for t, s in zip(grads, ctx.shapes)]
        if g_x is not None and ctx.single and ctx.x_dim == 3:
            g_x = g_x[None]
        return None, g_x, *grads


def mlp_forward(x: torch.Tensor, params: list[torch.Tensor], out_act: str | None = None) -> torch.Tensor:
    """ReLU MLP on ``x`` with ``params = [W0, b0, W1, b1, …]`` (shapes in the module docstring)."""
    if out_act not in (None, "tanh", "relu"):
        raise ValueError(f"out_act must be None, 'tanh' or 'relu', got {out_act!r}")
    return _MLPFunction.apply(out_act, x, *params)


def mlp_infer(x: torch.Tensor, params: list[torch.Tensor], out_act: str | None = None) -> torch.Tensor:
    """The same MLP for acting, x [B, in] -> [B, out] (2-D ``params`` only).

    Pass *detached* parameters (``[p.detach() for p in params]``: views on the same storage, so they
    follow every optimiser step): then no autograd graph is built and no grad-mode switch is needed.
    One observation costs three fused multiply-adds and three in-place activations.
    """
    layers = len(params) // 2
    h = x
    for i in range(layers):
        h = torch.addmm(params[2 * i + 1], h, params[2 * i])
        if i < layers - 1 or out_act == "relu":
            h.relu_()
        elif out_act == "tanh":
            h.tanh_()
    return h


def mlp_act(x_I: np.ndarray, params: list[np.ndarray], out_act: str | None = None) -> np.ndarray:
    """The same MLP on one observation, in numpy: x [in] -> [out] float32 (2-D ``params`` only).

    ``params`` are numpy views on the parameters' storage (``[p.detach().numpy() for p in …]``), so
    they follow every in-place optimiser step and checkpoint load without a copy. Acting runs once per
    env step on one row, where a torch call's dispatch (~5–10 µs each, about 10 of them) costs more than
    the arithmetic; numpy's vector-matrix products and in-place ufuncs cost a fraction of that.
    """
    h = np.asarray(x_I, dtype=np.float32)
    layers = len(params) // 2
    for i in range(layers):
        h = np.dot(h, params[2 * i])
        h += params[2 * i + 1]
        if i < layers - 1 or out_act == "relu":
            np.maximum(h, 0.0, out=h)
        elif out_act == "tanh":
            np.tanh(h, out=h)
    return h


LOG_2PI = math.log(2 * math.pi)


def squashed_gaussian_forward(out: torch.Tensor, eps: torch.Tensor, log_std_min: float, log_std_max: float
                              ) -> tuple[torch.Tensor, torch.Tensor, tuple]:
    """:func:`squashed_gaussian` without autograd: (a [B, A], log π [B], what the backward needs)."""
    A = eps.shape[-1]
    mu, raw = out[:, :A], out[:, A:]
    log_std = raw.clamp(log_std_min, log_std_max)
    std = log_std.exp()
    u = torch.addcmul(mu, std, eps)
    a = torch.tanh(u)
    # log N(u; mu, std) − Σ log(1 − tanh² u), the latter in the stable form 2 (log 2 − u − softplus(−2u))
    logp = (eps.square().mul_(-0.5).sub_(log_std).sum(-1) - 0.5 * LOG_2PI * A
            - (math.log(2.0) - u - torch.nn.functional.softplus(-2 * u)).sum(-1).mul_(2))
    inside = (raw >= log_std_min) & (raw <= log_std_max)
    return a, logp, (a, std, eps, inside)


def squashed_gaussian_backward(saved: tuple, g_a: torch.Tensor, g_logp: torch.Tensor) -> torch.Tensor:
    """∂L/∂out [B, 2A] from ∂L/∂a [B, A] and ∂L/∂log π [B] (``saved`` from :func:`squashed_gaussian_forward`)."""
    a, std, eps, inside = saved
    g_logp = g_logp[:, None]
    g_u = g_a * (1 - a * a) + 2 * a * g_logp                # ∂a/∂u = 1 − a², ∂logp/∂u = 2 tanh u
    g_log_std = (g_u * std * eps - g_logp) * inside          # u = mu + e^{log σ} ε, logp ∋ −log σ
    return torch.cat([g_u, g_log_std], dim=-1)


class _SquashedGaussianFunction(torch.autograd.Function):
    """SAC's sampling head as one autograd node (see :func:`squashed_gaussian`)."""

    @staticmethod
    def forward(ctx, out, eps, log_std_min, log_std_max):
        a, logp, saved = squashed_gaussian_forward(out, eps, log_std_min, log_std_max)
        ctx.save_for_backward(*saved)
        return a, logp

    @staticmethod
    @once_differentiable
    def backward(ctx, g_a, g_logp):
        return squashed_gaussian_backward(ctx.saved_tensors, g_a, g_logp), None, None, None


def squashed_gaussian(out: torch.Tensor, eps: torch.Tensor, log_std_min: float, log_std_max: float
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(μ + σ ε) [B, A] and log π(a|s) [B] from the network output ``out`` = [μ | log σ] [B, 2A]
    and the noise ε [B, A] (log σ clamped to [min, max], gradient 0 outside; Haarnoja et al. 2018,
    appendix C). Gradients flow to ``out`` only: ∂logp/∂u = 2 tanh u, ∂u/∂log σ = σ ε."""
    return _SquashedGaussianFunction.apply(out, eps, log_std_min, log_std_max)
