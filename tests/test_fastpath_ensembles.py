"""The no-autograd update of the ensemble critics (REDQ, TQC, mean/min actor rules) against autograd.

``tests/test_fastpath.py`` holds DDPG, MMDDPG, TD3 and SAC equal to a textbook implementation; here the
critic-set rules of issue 12 are checked the same way on their own: the gradients the learner's
``critic_step`` and ``actor_step`` apply (the networks' ``run``/``backprop``, :meth:`CriticSet.ascent`)
equal ``torch.autograd.grad`` of the same losses written on the autograd path (``critics(...)``,
``quantiles_of``, ``actor_value``), on the same batch, weights and noise.
"""

import pytest
import torch

from algorithms.config import apply_overrides
from algorithms.learner import ActorCritic
from algorithms.quantiles import quantile_huber_loss
from algorithms.registry import parse

OBS, ACT, B = 3, 2, 12


def learner_for(algo_id, *extra):
    cfg = apply_overrides(parse(algo_id).config(), ["hidden=16,16", *extra])
    torch.manual_seed(0)
    return ActorCritic(cfg, OBS, ACT)


def captured(opt):
    """Replace ``opt.step`` by one that records the gradients it is given (and moves nothing)."""
    seen = []
    opt.step = lambda grads=None: seen.append([g.clone() for g in grads])
    return seen


CASES = [("redq", "critics=4", "target_subset=2"), ("tqc", "critics=3", "quantiles=5", "drop_quantiles=1"),
         ("tqc", "critics=3", "quantiles=5", "drop_quantiles=1", "actor_critic_reduction=min"),
         ("tqc", "critics=3", "quantiles=5", "drop_quantiles=1", "actor_critic_reduction=first"),
         ("sac", "actor_critic_reduction=mean"), ("ddpg", "critics=3", "actor_critic_reduction=min"),
         ("td3", "actor_critic_reduction=mean")]


@pytest.mark.parametrize("case", CASES, ids=[c[0] + "+" + "+".join(c[1:]) for c in CASES])
def test_ensemble_steps_equal_autograd(case):
    learner = learner_for(*case)
    gen = torch.Generator().manual_seed(1)
    obs, act = torch.randn(B, OBS, generator=gen), torch.rand(B, ACT, generator=gen) * 2 - 1
    cfg = learner.cfg
    atoms = (cfg.quantiles - cfg.drop_quantiles) * cfg.critics  # TQC: the truncated pool [B, J]
    target = torch.randn(B, atoms, generator=gen) if cfg.quantiles else torch.randn(B, generator=gen)
    critic_grads = captured(learner.critic_opt)
    learner.critic_step(obs, act, target)
    params = learner.critic_opt.params
    if learner.cfg.quantiles:
        loss = quantile_huber_loss(learner.critics.quantiles_of(obs, act), target)
    else:
        loss = (learner.critics(obs, act) - target).square().mean(dim=1).sum()
    want_grads = torch.autograd.grad(loss, params)
    assert len(critic_grads[0]) == len(want_grads)
    for got, want in zip(critic_grads[0], want_grads):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)

    actor_grads = captured(learner.policy.opt)
    if hasattr(learner.policy, "alpha_opt"):
        alpha_grads = captured(learner.policy.alpha_opt)  # α stays as the actor step saw it
    torch.manual_seed(5)
    learner.policy.improve(learner.critics, obs)
    torch.manual_seed(5)
    for p in params:
        p.requires_grad_(False)
    if learner.cfg.policy == "gaussian":
        a, logp = learner.policy.actor(obs)
        loss = (learner.policy.alpha * logp - learner.critics.actor_value(obs, a)).mean()
        # the temperature step: ∂/∂log α of −mean_B log α · (log π(a|s) + H̄), H̄ = −dim(A) here
        policy = learner.policy
        assert policy.target_entropy == -ACT
        (want_alpha,) = torch.autograd.grad(-(policy.log_alpha * (logp.detach() + policy.target_entropy)).mean(),
                                            policy.log_alpha)
        assert len(alpha_grads) == 1 and len(alpha_grads[0]) == 1
        torch.testing.assert_close(alpha_grads[0][0].reshape(()), want_alpha, rtol=1e-5, atol=1e-6)
    else:
        loss = -learner.critics.actor_value(obs, learner.policy.actor(obs)).mean()
    want_grads = torch.autograd.grad(loss, learner.policy.opt.params)
    assert len(actor_grads[0]) == len(want_grads)
    for got, want in zip(actor_grads[0], want_grads):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
