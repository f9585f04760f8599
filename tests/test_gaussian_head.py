"""SAC's squashed-Gaussian path where it is easiest to get wrong (tier 1: hand-computed references).

* log π(a|s) of :func:`algorithms.fastmlp.squashed_gaussian_forward` at extreme pre-squash values u, where
  1 − tanh² u underflows in float32 (torch's ``TransformedDistribution`` with ``TanhTransform`` gives nan
  or inf there), against the float64 change-of-variables formula (Haarnoja et al. 2018, appendix C, Eq. 21);
* the behaviour action of :meth:`EntropyPolicy.explore_one` (numpy) against the update's sample (torch) for
  the same ε, with the raw log σ above, inside and below the clamp [LOG_STD_MIN, LOG_STD_MAX];
* the temperature step: ∂/∂log α of −log α · (log π + H̄) (mean over B) and its direction (α grows while
  the entropy −log π is below the target −H̄).
"""

import math

import numpy as np
import pytest
import torch

from algorithms.config import apply_overrides
from algorithms.fastmlp import squashed_gaussian_forward
from algorithms.networks import LOG_STD_MAX, LOG_STD_MIN
from algorithms.policies import EntropyPolicy
from algorithms.registry import parse


def reference_logp(mu, log_std, eps):
    """log π [B] in float64: Σ_A log N(u; μ, σ) − log(1 − tanh² u), the log-det as 2 (log 2 − u − softplus(−2u))."""
    mu, log_std, eps = (t.double() for t in (mu, log_std, eps))
    log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
    u = mu + log_std.exp() * eps
    log_det = 2 * (math.log(2.0) - u - torch.nn.functional.softplus(-2 * u))
    return (torch.distributions.Normal(mu, log_std.exp()).log_prob(u) - log_det).sum(-1)


def test_logp_at_extreme_u_equals_float64_reference():
    # rows: moderate, |u| ≈ 10 and ≈ 26 (tanh u rounds to ±1 in float32), log σ at and beyond both clamp ends
    mu = torch.tensor([[0.0, 0.4], [3.0, -9.0], [24.0, -20.0], [0.5, 0.0], [1.0, -1.0]])
    log_std = torch.tensor([[0.0, -1.0], [-1.0, 1.0], [2.0, 1.9], [-20.0, -25.0], [2.0, 6.0]])
    eps = torch.tensor([[0.3, -1.2], [1.0, -2.0], [0.5, -0.9], [0.1, 2.0], [-1.5, 1.0]])
    a, logp, _ = squashed_gaussian_forward(torch.cat([mu, log_std], 1), eps, LOG_STD_MIN, LOG_STD_MAX)
    want = reference_logp(mu, log_std, eps)
    assert torch.isfinite(logp).all()
    torch.testing.assert_close(logp.double(), want, rtol=1e-6, atol=1e-4)
    assert (a.abs() <= 1).all()
    # torch.distributions' own tanh-transformed Gaussian agrees where it is finite (rows 0 and 3: moderate u)
    rows = [0, 3]
    m, s = mu[rows].double(), log_std[rows].clamp(LOG_STD_MIN, LOG_STD_MAX).double().exp()
    dist = torch.distributions.TransformedDistribution(torch.distributions.Normal(m, s),
                                                       [torch.distributions.TanhTransform()])
    torch.testing.assert_close(dist.log_prob(torch.tanh(m + s * eps[rows].double())).sum(-1), want[rows],
                               rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("log_std_bias", [6.0, 0.0, -30.0])
def test_explore_samples_what_the_update_samples(log_std_bias):
    cfg = apply_overrides(parse("sac").config(), {"hidden": "8,8"})
    torch.manual_seed(0)
    policy = EntropyPolicy(cfg, 3, 2)
    with torch.no_grad():
        policy.actor.net.params()[-1][2:] += log_std_bias  # the log σ head's bias: beyond, inside, below the clamp
    obs = np.array([0.3, -0.9, 1.2], np.float32)
    behaviour = policy.explore_one(obs, np.random.default_rng(4))
    eps = torch.from_numpy(np.random.default_rng(4).standard_normal(2).astype(np.float32))[None]
    out = policy.actor.run(torch.from_numpy(obs)[None])[0]
    sample, _, _ = squashed_gaussian_forward(out, eps, LOG_STD_MIN, LOG_STD_MAX)
    np.testing.assert_allclose(behaviour, sample[0].numpy(), rtol=1e-5, atol=1e-6)


def test_temperature_step_direction_and_gradient():
    cfg = apply_overrides(parse("sac").config(), {"hidden": "8,8"})
    policy = EntropyPolicy(cfg, 3, 1)
    assert policy.target_entropy == -1.0
    logp_B = torch.tensor([-2.0, 0.5, 1.0, -0.3])  # entropy −mean log π = 0.2, above the target H̄ = −1
    log_alpha = torch.tensor(math.log(cfg.alpha), requires_grad=True)
    (-(log_alpha * (logp_B + policy.target_entropy)).mean()).backward()
    assert log_alpha.grad.item() == pytest.approx(-(logp_B + policy.target_entropy).mean().item())
    torch.optim.Adam([log_alpha], lr=cfg.alpha_lr).step()
    policy.alpha_opt.step([-(logp_B + policy.target_entropy).mean()])  # the step EntropyPolicy.improve takes
    assert policy.log_alpha.item() == pytest.approx(log_alpha.item(), abs=1e-7)
    assert policy.alpha.item() < cfg.alpha  # more entropy than the target: α falls
    low = EntropyPolicy(cfg, 3, 1)
    low.alpha_opt.step([-(torch.full((4,), 3.0) + low.target_entropy).mean()])  # entropy −3, below −1
    assert low.alpha.item() > cfg.alpha  # too little entropy: α grows
