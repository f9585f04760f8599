"""Backup rules: k-step bootstrapped targets and their mixtures (the remedy of MDDPG / MMDDPG).

The data layer (:class:`algorithms.buffer.ReplayBuffer`) returns, per sample and k = 1..n, the
k-step return R^(k), the discount γ^{m_k} (0 after a termination) and the state to bootstrap from.
Every learner forms its targets with the same line (paper Eq. n-step bootstrapped target)::

    Q̂^(k) = returns[:, k-1] + discount[:, k-1] * V'(next_obs[:, k-1])

and a :class:`BackupRule` picks which k it needs and how to combine them (paper Eq. mixed):

    fixed  Q̂ = Q̂^(n)                        (MDDPG(n); n = 1 is DDPG)
    avg    Q̂ = 1/n Σ_{k=1..n} Q̂^(k)          (MMDDPG(n-avg))
    min    Q̂ = min_{k=1..n} Q̂^(k)            (MMDDPG(n-min))
    avg1   Q̂ = 1/(n-1) Σ_{k=2..n} Q̂^(k)      (MMDDPG(n-avg-1))

Distributional bootstraps (TQC) give V'(s) as J sorted atoms [M, J] instead of a value [M]; then every
Q̂^(k) is J atoms (the same line, per atom: a non-negative discount keeps them sorted). ``avg`` and
``avg1`` average atom by atom, i.e. over quantile functions (the quantile average, the 1-D Wasserstein
barycenter; its mean is the mean of the Q̂^(k) means, as for scalar backups). ``min`` takes, per sample,
the atoms of the one backup whose mean is smallest, k* = argmin_k mean_j Q̂^(k)_j, so the target's mean
is min_k of the backups' means, as MMDDPG's min of scalar backups. (An atom-by-atom minimum would be a
distribution below every backup, its mean below that min whenever the backups' quantile functions cross.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

ValueFn = Callable[[torch.Tensor], torch.Tensor]
"""V'(s): next_obs [M, O] -> [M] (or [M, J] target atoms). One call is one batched network evaluation."""


@dataclass(frozen=True)
class BackupRule:
    """Which k-step backups a target uses and how they are mixed."""

    n: int
    mixture: str = "fixed"

    @property
    def ks(self) -> tuple[int, ...]:
        """The step sizes k whose backups the target needs, ascending."""
        if self.mixture == "fixed":
            return (self.n,)
        if self.mixture == "avg1":
            return tuple(range(2, self.n + 1))
        return tuple(range(1, self.n + 1))

    def combine(self, q_hat_BK: torch.Tensor) -> torch.Tensor:
        """Mix backups [B, K] (columns ordered as :attr:`ks`) into the target [B]; atoms [B, K, J] -> [B, J]
        (``min`` on atoms: the atoms of each sample's backup of smallest mean, module docstring)."""
        if self.mixture == "min":
            if q_hat_BK.dim() == 3:
                k_B = q_hat_BK.mean(dim=2).argmin(dim=1)
                return q_hat_BK[torch.arange(len(k_B)), k_B]
            return q_hat_BK.min(dim=1).values
        if q_hat_BK.shape[1] == 1:  # fixed: the one backup itself (a view, no reduction)
            return q_hat_BK[:, 0]
        return q_hat_BK.mean(dim=1)  # avg, avg1


def kstep_backups(
    returns_BN: torch.Tensor,
    discount_BN: torch.Tensor,
    next_obs_BNO: torch.Tensor,
    ks: tuple[int, ...],
    value_fn: ValueFn,
) -> torch.Tensor:
    """k-step backups Q̂^(k) for each k in ``ks``: [B, K] (or [B, K, J] when ``value_fn`` gives atoms).

    ``value_fn`` is called once on the K·B bootstrap states stacked ([B·K, O]), so a mixture over
    K backups is K logical forward propagations in one network call (paper Table II).
    """
    B, K = returns_BN.shape[0], len(ks)
    if ks == tuple(range(ks[0], ks[0] + K)):  # always so for the rules above: slices, no gather
        first = ks[0] - 1
        obs = next_obs_BNO[:, first:first + K].reshape(B * K, -1)
        returns_BK, discount_BK = returns_BN[:, first:first + K], discount_BN[:, first:first + K]
    else:
        cols = torch.as_tensor([k - 1 for k in ks], device=returns_BN.device)
        obs = next_obs_BNO.index_select(1, cols).reshape(B * K, -1)
        returns_BK, discount_BK = returns_BN.index_select(1, cols), discount_BN.index_select(1, cols)
    v = value_fn(obs)
    if v.dim() == 2:  # target atoms [B·K, J]
        return torch.addcmul(returns_BK[..., None], discount_BK[..., None], v.reshape(B, K, -1))
    return torch.addcmul(returns_BK, discount_BK, v.reshape(B, K))
