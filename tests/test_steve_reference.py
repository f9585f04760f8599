"""STEVE's and MVE's targets with ensemble members that differ, against a brute-force loop.

``tests/test_expansion.py`` checks the expansion with identical members (a perfect model), where the
pairing of dynamics member i, reward member j and target critic c cannot show. Here every member has its
own dynamics, reward and termination, every target critic its own scale, and the actor and target actor
differ, so a transposed pairing, a continuation from the wrong member, the wrong actor or the wrong ε
changes the target. The reference is a plain loop over (i, j, c) and k (STEVE Eq. 3 and 5, MVE Eq. 2),
written from the papers, not from :mod:`algorithms.expansion`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from algorithms.buffer import ReplayBuffer
from algorithms.config import Config, ConfigError
from algorithms.expansion import ModelBasedActorCritic, imagine
from algorithms.registry import parse

GAMMA = 0.9
KAPPA = (1.0, 2.5, -0.5, 4.0)
"""Target critic c is Q'_c(s, a) = κ_c · s."""


class DistinctModel:
    """Member m on a scalar state: s' = α_m s, r̂ = ρ_m s + 0.1 a, termination logit ℓ = β_m + s."""

    def __init__(self, members: int):
        self.members = members
        m = torch.arange(members, dtype=torch.float32)
        self.alpha, self.rho, self.beta = 0.9 - 0.2 * m, 1.0 + 0.5 * m, -1.0 + 0.7 * m

    def predict(self, obs, act):
        """obs, act [N, 1] (every member on every row) or [M, N, 1] (member m on its own rows)."""
        if obs.dim() == 2:
            obs, act = obs.expand(self.members, *obs.shape), act.expand(self.members, *act.shape)
        col = lambda v: v[:, None, None]
        return col(self.alpha) * obs, (col(self.rho) * obs + 0.1 * act)[..., 0], (col(self.beta) + obs)[..., 0]


def learner_for(expansion: str, members: int, critics: int, H: int = 2, **fields) -> ModelBasedActorCritic:
    cfg = Config(expansion=expansion, model_members=members, critics=critics, horizon=H, hidden=(2,),
                 gamma=GAMMA, model_warmup=0, **fields)
    torch.manual_seed(0)
    learner = ModelBasedActorCritic(cfg, 1, 1)
    with torch.no_grad():
        t = learner.critics.targets
        t.w0.copy_(torch.tensor([[1.0, -1.0], [0.0, 0.0]]).expand(critics, 2, 2))
        t.b0.zero_(), t.b1.zero_()
        t.w1.copy_(torch.tensor([[[k], [-k]] for k in KAPPA[:critics]]))
        gen = torch.Generator().manual_seed(3)
        for p in learner.policy.actor_target.parameters():  # μ' away from μ, so the actor rule shows
            p.add_(0.5 * torch.randn(p.shape, generator=gen))
    learner.model = DistinctModel(members)
    learner.world.updates = 1  # ready
    return learner


def batch_of(B: int = 5):
    buf = ReplayBuffer(B, 1, 1)
    s = np.linspace(-1.0, 1.5, B)
    for i in range(B):
        buf.add([s[i]], [0.0], float(s[i]), [0.8 * s[i] + 0.1], i == 1, True)  # sample 1 terminated
    return buf.windows(np.arange(B), 1, GAMMA)


def brute_force(learner, batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(candidate means [B, H+1], target [B]) by loops over members, critics and steps, in float64."""
    cfg, model = learner.cfg, learner.model
    actor = learner.policy.act if cfg.expansion_actor == "online" else learner.policy.target_action
    act = lambda s: actor(s.float()).double()
    steve = cfg.expansion == "steve"
    M, C, H = cfg.model_members, cfg.critics, cfg.horizon
    s1 = torch.from_numpy(batch.next_obs[:, 0]).double()                  # [B, 1]
    r0 = torch.from_numpy(batch.returns[:, 0]).double()
    alive1 = torch.from_numpy(batch.discount[:, 0]).double() / GAMMA
    rho, alpha, beta = model.rho.double(), model.alpha.double(), model.beta.double()
    samples = []                                                          # one [H+1, B] per (i, j, c)
    for i in range(M):
        for j in range(M) if steve else (i,):
            for c in range(C) if steve else (None,):
                s, alive, ret, T = s1, alive1, r0.clone(), []
                for k in range(1, H + 2):                                 # s is ŝ_k
                    a = act(s)
                    if c is None:  # MVE bootstraps from the learner's Q' (the min over its critics)
                        q = torch.stack([kap * s[:, 0] for kap in KAPPA[:C]]).min(0).values
                    else:
                        q = KAPPA[c] * s[:, 0]
                    T.append(ret + GAMMA**k * alive * q)                  # T^{k-1}
                    if k == H + 1:
                        break
                    ret = ret + GAMMA**k * alive * (rho[j] * s[:, 0] + 0.1 * a[:, 0])
                    who = i if (cfg.steve_termination == "dynamics" or not steve) else j
                    alive = alive * torch.sigmoid(-(beta[who] + s[:, 0]))
                    s = alpha[i] * s
                samples.append(torch.stack(T))
    cand = torch.stack(samples, 1)                                        # [H+1, S, B]
    means = cand.mean(1)
    if not steve:
        return means.T, means.mean(0)
    w = 1.0 / (cand.var(1, correction=0) + cfg.steve_eps)
    return means.T, (w / w.sum(0) * means).sum(0)


CASES = [
    ("steve", 2, 2, {}),
    ("steve", 3, 4, {}),
    ("steve", 3, 2, {"steve_termination": "dynamics"}),
    ("steve", 2, 3, {"expansion_actor": "online"}),
    ("steve", 2, 2, {"steve_eps": 0.5}),
    ("steve", 3, 4, {"steve_termination": "dynamics", "expansion_actor": "online", "steve_eps": 1e-8}),
    ("mve", 3, 1, {}),
    ("mve", 2, 2, {"expansion_actor": "online"}),
]


@pytest.mark.parametrize("expansion, members, critics, fields", CASES,
                         ids=[f"{e}-{m}x{c}-" + "-".join(f"{k}={v}" for k, v in f.items()) for e, m, c, f in CASES])
def test_target_with_distinct_members_equals_brute_force(expansion, members, critics, fields):
    learner = learner_for(expansion, members, critics, **fields)
    batch = batch_of()
    learner._rollout = learner.imagine(torch.from_numpy(batch.next_obs[:, 0]))
    means, target = learner.compute_targets(batch)
    want_means, want = brute_force(learner, batch)
    torch.testing.assert_close(means.double(), want_means, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(target.double(), want, rtol=1e-4, atol=1e-4)
    assert float(target[1]) == pytest.approx(float(batch.returns[1, 0]))  # a real termination: r_t alone


@pytest.mark.parametrize("termination", ["reward", "dynamics"])
def test_rollout_pairs_reward_member_j_with_trajectory_i(termination):
    """rewards[k, j, i] = r̂_j(ŝ_k^i), cont[k, j, i] = 1 − σ(ℓ_j(ŝ_k^i)) ('reward') or 1 − σ(ℓ_i(ŝ_k^i))."""
    M, H, B = 3, 3, 4
    model = DistinctModel(M)
    s1 = torch.linspace(-1.0, 1.0, B)[:, None]
    roll = imagine(model, lambda s: 0.5 * s, s1, H, cross=True, termination=termination)
    assert roll.rewards.shape == roll.cont.shape == (H, M, M, B)
    for i in range(M):
        s = s1[:, 0]
        for k in range(H):
            torch.testing.assert_close(roll.states[k, i, :, 0], s)
            for j in range(M):
                torch.testing.assert_close(roll.rewards[k, j, i], model.rho[j] * s + 0.05 * s)
                who = j if termination == "reward" else i
                torch.testing.assert_close(roll.cont[k, j, i], torch.sigmoid(-(model.beta[who] + s)))
            s = model.alpha[i] * s


@pytest.mark.parametrize("rule", ["target", "online"])
def test_rollout_actions_come_from_the_chosen_actor(rule):
    learner = learner_for("steve", 2, 2, expansion_actor=rule)
    s1 = torch.linspace(-1.0, 1.0, 4)[:, None]
    roll = learner.imagine(s1)
    want = learner.policy.act(s1) if rule == "online" else learner.policy.target_action(s1)
    other = learner.policy.target_action(s1) if rule == "online" else learner.policy.act(s1)
    torch.testing.assert_close(roll.actions[0, 0], want)
    assert not torch.allclose(roll.actions[0, 0], other)


def test_steve_paper_takes_the_reference_rules_and_steve_keeps_its_own():
    paper, steve, mve_paper = parse("steve-paper").config(), parse("steve").config(), parse("mve-paper").config()
    assert (paper.expansion_actor, paper.steve_termination, paper.steve_eps) == ("online", "dynamics", 1e-8)
    assert mve_paper.expansion_actor == "online"
    assert (steve.expansion_actor, steve.steve_termination, steve.steve_eps) == ("target", "reward", 1e-6)
    assert parse("steve+steve_termination=dynamics").id == "steve+steve_termination=dynamics"


@pytest.mark.parametrize("fields, needle", [({"expansion_actor": "behaviour"}, "expansion_actor"),
                                            ({"steve_termination": "both"}, "steve_termination"),
                                            ({"steve_eps": -1.0}, "steve_eps")])
def test_bad_expansion_rules_are_refused(fields, needle):
    with pytest.raises(ConfigError, match=needle):
        learner_for("steve", 2, 2, **fields)
