"""The quantile Huber loss of distributional critics (TQC), as one autograd node.

For critics c with quantiles z_c^q(s, a) at levels τ_q = (q + ½)/Q and target atoms y_j (shared by
all critics; Dabney et al. 2018 QR-DQN Eq. 10, Kuznetsov et al. 2020 TQC Eq. 12, per critic)::

    L = Σ_c  1/(B·Q·J) Σ_{b,q,j}  |τ_q − 1{δ < 0}| · H_κ(δ),      δ = y_{bj} − z_c^q(s_b, a_b)

with H_κ the Huber function (δ²/2 for |δ| ≤ κ, κ(|δ| − κ/2) beyond). Summed over critics like the
squared TD error of scalar critics (each critic's weights see only its own term; sb3-contrib averages
over critics instead, which Adam's scale invariance makes the same update up to its ε).

Why by hand: the pairwise tensor δ is [C, B, Q, J] (5 × 100 × 25 × 115 = 1.4 M entries for TQC's
defaults), and autograd over the textbook expression makes about 25 passes over it. With
c = clamp(δ, −κ, κ), H_κ(δ) = c · (δ − c/2) and ∂H_κ/∂δ = c, so with w = |τ − 1{δ < 0}|::

    L = Σ w c (δ − c/2) / (BQJ),      ∂L/∂z_c^q = −Σ_j w c / (BQJ)

is about ten passes. ``tests/test_ensembles.py`` checks value and gradient against the direct formula
(and sb3-contrib's ``quantile_huber_loss`` when it is installed).
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable


class _QuantileHuber(torch.autograd.Function):
    @staticmethod
    def forward(ctx, z_CBQ, target_BJ, kappa):
        _, B, Q = z_CBQ.shape
        J = target_BJ.shape[-1]
        tau = ((torch.arange(Q, dtype=z_CBQ.dtype) + 0.5) / Q)[:, None]           # [Q, 1]
        delta = target_BJ[None, :, None, :] - z_CBQ[..., None]                      # [C, B, Q, J]
        c = delta.clamp(-kappa, kappa)
        # w · c = (1 − τ) c + (2τ − 1) relu(c): no mask (torch.where over broadcast τ is slow on CPU)
        wc = (c * (1.0 - tau)).add_(c.relu().mul_(2.0 * tau - 1.0))
        scale = 1.0 / (B * Q * J)
        loss = torch.vdot(wc.view(-1), delta.sub_(c, alpha=0.5).view(-1)) * scale  # Σ w c (δ − c/2)
        ctx.save_for_backward(wc.sum(dim=-1).mul_(-scale))                          # ∂L/∂z [C, B, Q]
        return loss

    @staticmethod
    @once_differentiable
    def backward(ctx, g):
        (grad_z,) = ctx.saved_tensors
        return grad_z * g, None, None


def quantile_huber_loss(z_CBQ: torch.Tensor, target_BJ: torch.Tensor, kappa: float = 1.0) -> torch.Tensor:
    """L [] (module docstring) of quantiles ``z_CBQ`` [C, B, Q] against target atoms ``target_BJ`` [B, J]
    (no gradient to the target); the gradient flows to ``z_CBQ``."""
    return _QuantileHuber.apply(z_CBQ, target_BJ.detach(), float(kappa))
