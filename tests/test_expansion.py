"""Model-based expansion (MVE, STEVE): the model ensemble, the candidates T^h, STEVE's weights, the learner.

Tier 1: hand-computed T^h on a 2-step toy rollout; a perfect model with an exact critic gives every candidate
the true value; one member of each ensemble makes STEVE a fixed-weight mixture; the ensemble layer equals
M separate ``nn.Linear`` layers; the model learns known linear dynamics. Tier 2: a smoke run of every new
id. Tier 3: same seed, same metrics; a checkpoint resumes the model exactly.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch
from torch import nn

from algorithms.buffer import ReplayBuffer
from algorithms.config import Config, apply_overrides
from algorithms.ensemble import EnsembleMLP
from algorithms.expansion import ModelBasedActorCritic, candidates, imagine, steve_combine
from algorithms.model import EnsembleModel, RunningNorm, WorldModel, transitions
from algorithms.registry import MODEL_BASED, parse
from algorithms.trainer import Trainer

GAMMA = 0.9


# ---------------------------------------------------------------- tier 1: hand-computed values
def test_candidates_on_a_two_step_toy_rollout():
    """r_t = 1, r̂ = (2, 3), continuation p = (0.5, 1), Q' at ŝ_1..ŝ_3 = (10, 20, 30), γ = 0.9."""
    r0, alive = torch.tensor([1.0]), torch.tensor([1.0])
    rewards = torch.tensor([2.0, 3.0]).reshape(2, 1, 1, 1)
    cont = torch.tensor([0.5, 1.0]).reshape(2, 1, 1, 1)
    q = torch.tensor([10.0, 20.0, 30.0]).reshape(3, 1, 1, 1)
    t = candidates(r0, alive, rewards, cont, q, GAMMA).reshape(3)
    t0 = 1 + 0.9 * 10
    t1 = 1 + 0.9 * 2 + 0.81 * 0.5 * 20
    t2 = 1 + 0.9 * 2 + 0.81 * 0.5 * 3 + 0.729 * 0.5 * 1.0 * 30
    torch.testing.assert_close(t, torch.tensor([t0, t1, t2]))
    assert t.tolist() == pytest.approx([10.0, 10.9, 14.95])
    # a real termination at t: every candidate is r_t, whatever the model imagines
    t_term = candidates(r0, torch.tensor([0.0]), rewards, cont, q, GAMMA).reshape(3)
    assert t_term.tolist() == [1.0, 1.0, 1.0]


def test_steve_weights_hand_computed():
    cand = torch.tensor([[1.0, 3.0], [5.0, 5.0]])[:, :, None]  # T^0 samples {1, 3} (var 1), T^1 {5, 5} (var 0)
    target, w = steve_combine(cand, eps=1.0)
    torch.testing.assert_close(w[:, 0], torch.tensor([1 / 2, 1 / 1]) / 1.5)
    torch.testing.assert_close(target, torch.tensor([(2.0 * 0.5 + 5.0 * 1.0) / 1.5]))


def test_steve_weights_are_inverse_variances_not_inverse_stds():
    """T^0 samples {0, 4} (mean 2, var 4), T^1 {4, 6} (mean 5, var 1): w ∝ (1/4, 1) = (0.2, 0.8), target 4.4
    (1/std would give (1/3, 2/3) and 4.0; variances of 0 and 1 cannot tell the two apart)."""
    cand = torch.tensor([[0.0, 4.0], [4.0, 6.0]])[:, :, None]
    target, w = steve_combine(cand, eps=0.0)
    torch.testing.assert_close(w[:, 0], torch.tensor([0.2, 0.8]))
    torch.testing.assert_close(target, torch.tensor([4.4]))


class LinearModel:
    """A perfect ensemble for s' = 0.9 s, r = s, never terminating (scalar state, action ignored)."""

    def __init__(self, members: int):
        self.members = members

    def predict(self, obs, act):
        if obs.dim() == 2:
            obs = obs.expand(self.members, *obs.shape)
        return 0.9 * obs, obs[..., 0], torch.full(obs.shape[:-1], -30.0)  # logit −30: continuation ≈ 1


def exact_q(obs, act):
    """V^μ(s) = s / (1 − 0.9 γ) for the linear system above (any policy: the action does nothing)."""
    return obs[..., 0] / (1 - 0.9 * GAMMA)


@pytest.mark.parametrize("cross", [False, True])
def test_perfect_model_and_exact_critic_give_the_true_value_everywhere(cross):
    M, H, B = 3, 4, 5
    s = torch.linspace(-2, 2, B)[:, None]
    roll = imagine(LinearModel(M), lambda x: torch.zeros(x.shape[0], 1), 0.9 * s, H, cross)
    assert roll.states.shape == (H + 1, M, B, 1) and roll.rewards.shape == (H, M if cross else 1, M, B)
    q = exact_q(roll.states, roll.actions)[:, None]                          # [H+1, C=1, M, B]
    t = candidates(s[:, 0], torch.ones(B), roll.rewards, roll.cont, q, GAMMA)
    truth = exact_q(s, None)
    torch.testing.assert_close(t, truth.expand_as(t), rtol=1e-5, atol=1e-5)
    target, w = steve_combine(t.reshape(H + 1, -1, B))
    assert torch.isfinite(w).all()
    torch.testing.assert_close(w.sum(0), torch.ones(B))
    torch.testing.assert_close(target, truth, rtol=1e-5, atol=1e-5)


def test_steve_with_one_member_each_is_a_fixed_weight_mixture():
    cand = torch.randn(4, 1, 7)  # H = 3, one dynamics × one reward × one critic
    target, w = steve_combine(cand)
    torch.testing.assert_close(w, torch.full((4, 7), 0.25))
    torch.testing.assert_close(target, cand[:, 0].mean(0))


def test_ensemble_layer_equals_separate_linear_layers():
    torch.manual_seed(0)
    ens = EnsembleMLP([5, 7, 3], count=4)
    x = torch.randn(4, 6, 5)
    for m in range(4):
        l0, l1 = nn.Linear(5, 7), nn.Linear(7, 3)
        with torch.no_grad():
            l0.weight.copy_(ens.w0[m].T), l0.bias.copy_(ens.b0[m, 0])
            l1.weight.copy_(ens.w1[m].T), l1.bias.copy_(ens.b1[m, 0])
        ref = l1(torch.relu(l0(x[m])))
        torch.testing.assert_close(ens(x)[m], ref)             # member m on its own rows
        torch.testing.assert_close(ens(x[0])[m], l1(torch.relu(l0(x[0]))))  # shared rows


def test_running_norm_matches_numpy():
    norm, data = RunningNorm(3), np.random.default_rng(0).normal(2.0, 3.0, (50, 3)).astype(np.float32)
    for chunk in np.split(data, 5):
        norm.update(torch.from_numpy(chunk))
    np.testing.assert_allclose(norm.mean32.numpy(), data.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.std.numpy(), data.std(0), rtol=1e-5)


def linear_buffer(steps: int, seed: int = 0) -> ReplayBuffer:
    """s' = A s + B a, r = c·s + a·d on a 3-D state, episodes of 50 steps (the last truncated)."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [-0.1, 0.0, 0.95]])
    Bm, c, d = np.array([[0.5, 0.0], [0.0, 0.3], [0.2, 0.2]]), np.array([1.0, -0.5, 0.2]), np.array([0.3, -0.1])
    buf = ReplayBuffer(steps, 3, 2, seed=seed)
    s = rng.normal(size=3)
    for t in range(steps):
        a = rng.uniform(-1, 1, 2)
        s2 = A @ s + Bm @ a
        buf.add(s, a, float(c @ s + d @ a), s2, False, (t + 1) % 50 == 0)
        s = rng.normal(size=3) if (t + 1) % 50 == 0 else s2
    return buf


def test_model_learns_known_linear_dynamics():
    cfg = Config(expansion="mve", model_members=2, model_hidden=(64, 64), model_batch_size=64, model_lr=3e-3,
                 model_updates_per_step=1.0, seed=0)
    buf = linear_buffer(2000)
    world = WorldModel(cfg, 3, 2)
    world.train_block(buf, 20)
    before = world.heldout_error(buf, 200)
    for _ in range(25):
        world.train_block(buf, 20)
    after = world.heldout_error(buf, 200)
    assert world.updates == 520
    assert after["model_err_obs_rel"] < 0.02 < before["model_err_obs_rel"], (before, after)
    assert after["model_err_reward"] < 0.01


def test_model_predicts_termination():
    net = EnsembleModel(2, 1, (8,), 2)
    out_keys = net.predict(torch.zeros(4, 2), torch.zeros(4, 1))
    assert [t.shape for t in out_keys] == [(2, 4, 2), (2, 4), (2, 4)]


# ---------------------------------------------------------------- the learner's target, end to end
def exact_learner(expansion: str, members: int, critics: int, H: int = 3) -> ModelBasedActorCritic:
    """A learner on the scalar linear system with the perfect model and exact target critics
    (Q'(s, a) = s / (1 − 0.9γ) as a ReLU MLP: hidden (s⁺, s⁻), output c·(s⁺ − s⁻))."""
    cfg = Config(expansion=expansion, model_members=members, critics=critics, horizon=H, hidden=(2,),
                 gamma=GAMMA, model_warmup=0)
    learner = ModelBasedActorCritic(cfg, 1, 1)
    c = 1 / (1 - 0.9 * GAMMA)
    with torch.no_grad():
        t = learner.critics.targets
        t.w0.copy_(torch.tensor([[1.0, -1.0], [0.0, 0.0]]).expand(critics, 2, 2))
        t.b0.zero_(), t.b1.zero_()
        t.w1.copy_(torch.tensor([[c], [-c]]).expand(critics, 2, 1))
    learner.model = LinearModel(members)
    learner.world.updates = 1  # ready
    return learner


def toy_batch(B: int = 6, terminated_first: bool = False):
    buf = ReplayBuffer(B, 1, 1)
    s = np.linspace(-1, 1, B)
    for i in range(B):
        buf.add([s[i]], [0.0], float(s[i]), [0.9 * s[i]], terminated_first and i == 0, True)
    return buf.windows(np.arange(B), 1, GAMMA), s


@pytest.mark.parametrize("expansion,members,critics", [("mve", 2, 1), ("steve", 2, 2), ("steve", 3, 4)])
def test_learner_target_with_perfect_model_is_the_true_value(expansion, members, critics):
    learner = exact_learner(expansion, members, critics)
    batch, s = toy_batch()
    learner._rollout = learner.imagine(torch.from_numpy(batch.next_obs[:, 0]))
    means, target = learner.compute_targets(batch)
    truth = torch.from_numpy(s / (1 - 0.9 * GAMMA)).float()
    assert means.shape == (6, 4)
    torch.testing.assert_close(means, truth[:, None].expand(6, 4), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(target, truth, rtol=1e-4, atol=1e-4)
    if expansion == "steve":
        assert 0.0 < float(learner._w0) <= 1.0


def test_learner_respects_real_termination():
    learner = exact_learner("steve", 2, 2)
    batch, s = toy_batch(terminated_first=True)
    learner._rollout = learner.imagine(torch.from_numpy(batch.next_obs[:, 0]))
    means, target = learner.compute_targets(batch)
    torch.testing.assert_close(means[0], torch.full((4,), float(s[0])))
    assert float(target[0]) == pytest.approx(s[0])


def test_mve_target_last_is_the_h_step_candidate():
    learner = exact_learner("mve", 2, 1)
    learner.cfg = dataclasses.replace(learner.cfg, mve_target="last")
    batch, _ = toy_batch()
    learner._rollout = learner.imagine(torch.from_numpy(batch.next_obs[:, 0]))
    means, target = learner.compute_targets(batch)
    torch.testing.assert_close(target, means[:, -1])


def test_before_warmup_the_target_is_the_one_step_backup():
    learner = exact_learner("steve", 2, 2)
    learner.world.updates, learner.cfg = 0, dataclasses.replace(learner.cfg, model_warmup=5)
    batch, _ = toy_batch()
    stats = learner.update(batch)
    assert stats.extra == {"model_targets": 0.0} and list(stats.backups) == [1]


# ---------------------------------------------------------------- tier 2: smoke of every new id
SMOKE = ["total_steps=300", "start_steps=100", "update_after=100", "update_every=50", "eval_every=300",
         "eval_episodes=1", "batch_size=32", "hidden=32,32", "diag_every=50", "model_hidden=32,32",
         "model_batch_size=32", "model_warmup=100", "updates_per_step=1", "model_updates_per_step=1"]


@pytest.mark.parametrize("algo_id", MODEL_BASED)
def test_smoke_every_model_based_id(algo_id):
    cfg = apply_overrides(parse(algo_id).config(), SMOKE)
    trainer = Trainer(cfg, "Pendulum-v1")
    try:
        rows = trainer.train()
    finally:
        trainer.close()
    row = rows[0]
    assert row["updates"] == 250
    assert 0.0 < row["model_targets"] < 1.0  # 1-step targets during the warm-up, model targets after
    for key in ["critic_loss", "q_mean", "actor_loss", "model_loss", "model_err_obs", "diag_backup_5",
                *(f"backup_{k}" for k in range(1, cfg.horizon + 2))]:
        assert math.isfinite(row[key]), key
    if cfg.expansion == "steve":
        assert 0.0 < row["steve_w0"] <= 1.0
    assert trainer.learner.critics.nets.count == cfg.critics


# ---------------------------------------------------------------- tier 3: determinism and resume
TINY = [*SMOKE[:-1], "total_steps=300", "eval_every=150", "model_updates_per_step=0.5"]


def run_rows(algo: str, split: bool) -> list[dict]:
    cfg = apply_overrides(parse(algo).config(), TINY)
    a = Trainer(cfg, "Pendulum-v1")
    try:
        first = a.train(stop=lambda step, row: step >= 150)
        if not split:
            return first + a.train()
        state = copy.deepcopy(a.state_dict())
    finally:
        a.close()
    b = Trainer(cfg, "Pendulum-v1")
    try:
        b.load_state_dict(state)
        assert b.learner.world.updates == a.learner.world.updates
        return first + b.train()
    finally:
        b.close()


@pytest.mark.parametrize("algo", ["mve", "steve"])
def test_same_seed_same_metrics_and_resume_is_exact(algo):
    keys = ["critic_loss", "q_mean", "actor_loss", "model_loss", "model_err_obs", "eval_return", "target_mean"]
    whole, again, resumed = run_rows(algo, False), run_rows(algo, False), run_rows(algo, True)
    assert len(whole) == 2
    for rows in (again, resumed):
        assert [[r[k] for k in keys] for r in rows] == [[r[k] for k in keys] for r in whole]


def test_runs_stored_before_the_expansion_fields_are_found_by_config():
    """A run stored without the expansion fields (an older overbench) is the same run as today's default
    config: ``same_runs_by_config`` fills the new fields with their defaults, which leave ddpg unchanged."""
    from bench.run.grid import make_grid, same_runs_by_config

    new = {"expansion", "horizon", "model_members", "mve_target", "model_hidden", "model_lr", "model_batch_size",
           "model_updates_per_step", "model_warmup"}
    cfg = apply_overrides(parse("ddpg").config(), ["total_steps=5000"])
    (spec,) = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [0])
    old = {k: v for k, v in spec.config.items() if k not in new}
    row = {"id": "ddpg__Pendulum-v1__s0__oldhash", "algo": "ddpg", "env": "Pendulum-v1", "seed": 0, "config": old,
           "status": "done"}
    assert same_runs_by_config([spec], [row])[0].run_id == row["id"]
    (other,) = make_grid([("mve", apply_overrides(parse("mve").config(), ["total_steps=5000"]))], ["Pendulum-v1"], [0])
    assert same_runs_by_config([other], [{**row, "algo": "mve"}])[0].run_id == other.run_id


@pytest.mark.parametrize("rule,factor", [("last", 2.997541), ("mean", 2.06841025)])
def test_mve_target_rules_with_a_zero_critic_hand_computed(rule, factor):
    """Perfect model (s' = 0.9 s, r = s), Q' = 0, γ = 0.9, H = 3: T^h = s Σ_{k≤h} 0.81^k = s·(1, 1.81, 2.4661,
    2.997541); 'last' is T^3, 'mean' the mean 2.06841025 s (with an exact critic every T^h is the same value,
    so a wrong h cannot show)."""
    learner = exact_learner("mve", 2, 1)
    learner.cfg = dataclasses.replace(learner.cfg, mve_target=rule)
    with torch.no_grad():
        learner.critics.targets.w1.zero_()
    batch, s = toy_batch()
    learner._rollout = learner.imagine(torch.from_numpy(batch.next_obs[:, 0]))
    means, target = learner.compute_targets(batch)
    s_ = torch.from_numpy(s).float()
    torch.testing.assert_close(means, s_[:, None] * torch.tensor([1.0, 1.81, 2.4661, 2.997541]))
    torch.testing.assert_close(target, factor * s_)


def test_model_training_pairs_carry_the_termination_label():
    """transitions(): s, r, s' and terminated = 1 only where the env terminated (a truncation is 0, DESIGN §1)."""
    buf = ReplayBuffer(5, 1, 1)
    buf.add([0.0], [0.5], 1.0, [1.0], False, False)
    buf.add([1.0], [0.5], 2.0, [2.0], False, True)
    buf.add([10.0], [0.5], 3.0, [11.0], True, False)
    obs, act, nxt, rew, term = transitions(buf, np.array([[2, 0, 1]]))
    assert obs.shape == (1, 3, 1) and act.shape == (1, 3, 1) and term.shape == (1, 3)
    assert obs[0, :, 0].tolist() == [10.0, 0.0, 1.0] and nxt[0, :, 0].tolist() == [11.0, 1.0, 2.0]
    assert rew[0].tolist() == [3.0, 1.0, 2.0] and term[0].tolist() == [1.0, 0.0, 0.0]
