"""The quantile Huber loss of distributional critics (TQC), as one autograd node.

For critics c with quantiles z_c^q(s, a) at levels τ_q = (q + ½)/Q and target atoms y_j (shared by
all critics; Dabney et al. 2018 QR-DQN Eq. 10, Kuznetsov et al. 2020 TQC Eq. 12, per critic)::

    L = Σ_c  1/(B·Q·J) Σ_{b,q,j}  |τ_q − 1{δ < 0}| · H_κ(δ),      δ = y_{bj} − z_c^q(s_b, a_b)

with H_κ the Huber function (δ²/2 for |δ| ≤ κ, κ(|δ| − κ/2) beyond). Summed over critics like the
squared TD error of scalar critics (each critic's weights see only its own term; sb3-contrib averages
over critics instead, which Adam's scale invariance makes the same update up to its ε).

Why not the pairwise tensor: δ is [C, B, Q, J] (5 × 100 × 25 × 115 = 1.4 M entries for TQC's
defaults), and even a hand-written pass over it costs ~10 passes of element-wise work, most of a TQC
update. The sum over j only needs, for each quantile z, which atoms fall in each of the four pieces
of w · H_κ. With the atoms of a sample sorted, y_(1) ≤ … ≤ y_(J), the pieces are index ranges found
by binary search, and each piece is a polynomial of degree ≤ 2 in y, so its sum is read off prefix
sums of 1, y and y² (Σ_{j∈R} (y_j − z)² = S₂ − 2 z S₁ + n z²)::

    A: y < z − κ        w H = (1 − τ) κ (z − y − κ/2)     ∂/∂z = (1 − τ) κ
    B: z − κ ≤ y < z    w H = (1 − τ) (y − z)² / 2          ∂/∂z = (1 − τ) (z − y)
    C: z ≤ y ≤ z + κ    w H = τ (y − z)² / 2                ∂/∂z = τ (z − y)
    D: y > z + κ        w H = τ κ (y − z − κ/2)             ∂/∂z = −τ κ

(H_κ is continuously differentiable, so an atom on a boundary counts the same in either piece). That is
O(C·B·Q·log J + B·J) work instead of O(C·B·Q·J). The prefix sums are taken in float64 about each
sample's mean atom, so the cancellation in S₂ − 2 z S₁ + n z² costs no float32 precision.
``tests/test_ensembles.py`` checks value and gradient against the direct formula (and sb3-contrib's
``quantile_huber_loss`` when it is installed).
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable


def _range_sums(P: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Σ over sorted atoms lo ≤ j < hi of the quantity whose prefix sums are ``P`` [B, J+1]; lo, hi [B, M]."""
    return P.gather(1, hi) - P.gather(1, lo)


def quantile_huber_terms(z_CBQ: torch.Tensor, target_BJ: torch.Tensor, kappa: float
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """(Σ_j w H_κ(δ) [C, B, Q], Σ_j ∂(w H_κ(δ))/∂z [C, B, Q]) in float64, by the sorted pieces A–D above."""
    C, B, Q = z_CBQ.shape
    J = target_BJ.shape[-1]
    y = target_BJ.double()
    ref = y.mean(dim=1, keepdim=True)                                             # [B, 1]
    y = y - ref
    if not bool((y[:, 1:] >= y[:, :-1]).all()):  # TQC's targets come sorted (pooled, sorted, truncated)
        y = torch.sort(y, dim=1).values                                           # [B, J] ascending
    zero = y.new_zeros(B, 1)
    P1 = torch.cat([zero, y.cumsum(1)], dim=1)                                    # [B, J+1]
    P2 = torch.cat([zero, (y * y).cumsum(1)], dim=1)
    z = (z_CBQ.double().permute(1, 0, 2).reshape(B, C * Q) - ref)                 # [B, M], M = C·Q
    iA = torch.searchsorted(y, z - kappa)                                         # #atoms < z − κ
    i0 = torch.searchsorted(y, z)                                                 # #atoms < z
    iD = torch.searchsorted(y, z + kappa, right=True)                             # #atoms ≤ z + κ
    full = torch.full_like(iA, J)
    nA, nB, nC, nD = iA, i0 - iA, iD - i0, J - iD
    s1A = _range_sums(P1, torch.zeros_like(iA), iA)
    s1B, s1C = _range_sums(P1, iA, i0), _range_sums(P1, i0, iD)
    s1D = _range_sums(P1, iD, full)
    sqB = _range_sums(P2, iA, i0) - 2 * z * s1B + nB * z * z                      # Σ_B (y − z)²
    sqC = _range_sums(P2, i0, iD) - 2 * z * s1C + nC * z * z
    tau = ((torch.arange(Q, dtype=torch.float64) + 0.5) / Q).repeat(C)            # [M]: τ of each column
    loss = ((1 - tau) * kappa * (nA * z - s1A - nA * (kappa / 2)) + (1 - tau) * 0.5 * sqB
            + tau * 0.5 * sqC + tau * kappa * (s1D - nD * z - nD * (kappa / 2)))
    grad = ((1 - tau) * kappa * nA + (1 - tau) * (nB * z - s1B) + tau * (nC * z - s1C) - tau * kappa * nD)
    def back(t):  # [B, M] -> [C, B, Q]
        return t.reshape(B, C, Q).permute(1, 0, 2)

    return back(loss), back(grad)


class _QuantileHuber(torch.autograd.Function):
    @staticmethod
    def forward(ctx, z_CBQ, target_BJ, kappa):
        _, B, Q = z_CBQ.shape
        scale = 1.0 / (B * Q * target_BJ.shape[-1])
        loss_CBQ, grad_CBQ = quantile_huber_terms(z_CBQ, target_BJ, kappa)
        ctx.save_for_backward(grad_CBQ.mul_(scale).to(z_CBQ.dtype))               # ∂L/∂z [C, B, Q]
        return (loss_CBQ.sum() * scale).to(z_CBQ.dtype)

    @staticmethod
    @once_differentiable
    def backward(ctx, g):
        (grad_z,) = ctx.saved_tensors
        return grad_z * g, None, None


def quantile_huber_loss(z_CBQ: torch.Tensor, target_BJ: torch.Tensor, kappa: float = 1.0) -> torch.Tensor:
    """L [] (module docstring) of quantiles ``z_CBQ`` [C, B, Q] against target atoms ``target_BJ`` [B, J]
    (no gradient to the target; the atoms need not be sorted); the gradient flows to ``z_CBQ``."""
    return _QuantileHuber.apply(z_CBQ, target_BJ.detach(), float(kappa))
