"""Learners, tier 1 (hand-computed targets) and tier 2 (a short smoke run of every registry entry).

Targets are recomputed here directly from the networks and from the list of transitions put into
a real :class:`ReplayBuffer` (paper Eq. n_step_bootstrapped_backup_target and
Eq. mixed_multi_step_ddpg), never from the learner's own code path.
"""

import math

import numpy as np
import pytest
import torch

from algorithms.backups import BackupRule, kstep_backups
from algorithms.buffer import ReplayBuffer
from algorithms.config import apply_overrides
from algorithms.learner import ActorCritic, UpdateStats
from algorithms.registry import MODEL_BASED, REFERENCE_PROTOCOLS, listing, parse
from algorithms.trainer import ActionScaler, Trainer

OBS, ACT, GAMMA = 3, 2, 0.9


# ---------------------------------------------------------------- helpers


def make_learner(algo_id, seed=0, **overrides):
    """A small learner with target networks pushed away from the online ones (so using the wrong
    network shows up in the targets)."""
    cfg = apply_overrides(parse(algo_id).config(), {"hidden": "16,16", "gamma": str(GAMMA), **overrides})
    torch.manual_seed(seed)
    learner = ActorCritic(cfg, OBS, ACT)
    gen = torch.Generator().manual_seed(seed + 100)
    targets = list(learner.critics.targets.parameters())
    if hasattr(learner.policy, "actor_target"):
        targets += list(learner.policy.actor_target.parameters())
    with torch.no_grad():
        for p in targets:
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    return learner


def episodes(seed=0):
    """20 transitions: 0..6 (6 terminated), 7..12 (12 truncated), 13..19 (still running)."""
    rng = np.random.default_rng(seed)
    trans, obs = [], rng.standard_normal(OBS).astype(np.float32)
    for t in range(20):
        term, trunc = t == 6, t == 12
        nxt = rng.standard_normal(OBS).astype(np.float32)
        trans.append({"obs": obs, "act": rng.uniform(-1, 1, ACT).astype(np.float32),
                      "r": float(rng.normal()), "nxt": nxt, "term": term, "trunc": trunc})
        obs = rng.standard_normal(OBS).astype(np.float32) if (term or trunc) else nxt
    return trans


def fill_buffer(trans):
    buf = ReplayBuffer(capacity=100, obs_dim=OBS, act_dim=ACT, seed=0)
    for tr in trans:
        buf.add(tr["obs"], tr["act"], tr["r"], tr["nxt"], tr["term"], tr["trunc"])
    return buf


def hand_window(trans, t, k):
    """(k-step return, γ^m or 0 after a termination, bootstrap state) by walking the transitions."""
    ret = 0.0
    for m in range(k):
        j = t + m
        ret += GAMMA**m * trans[j]["r"]
        if trans[j]["term"] or trans[j]["trunc"] or j == len(trans) - 1:
            break
    disc = 0.0 if trans[j]["term"] else GAMMA ** (j - t + 1)
    return ret, disc, trans[j]["nxt"]


def ddpg_value(learner, s):
    """Q'(s, μ'(s)) with the target networks, [M]."""
    with torch.no_grad():
        a = learner.policy.actor_target(s)
        return learner.critics.targets[0](torch.cat([s, a], -1)).squeeze(-1)


def hand_targets(learner, trans, k, value):
    """Q̂^(k) for every stored transition, [T] (float64)."""
    out = []
    for t in range(len(trans)):
        ret, disc, s = hand_window(trans, t, k)
        out.append(ret + disc * float(value(learner, torch.from_numpy(s)[None])[0]))
    return torch.tensor(out, dtype=torch.float64)


def snapshot(module):
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def all_differ(a, b):
    """Every floating tensor changed (used on parameter snapshots)."""
    return all(not torch.equal(a[k], b[k]) for k in a if a[k].is_floating_point())


@pytest.fixture(scope="module")
def trans():
    return episodes()


@pytest.fixture(scope="module")
def buf(trans):
    return fill_buffer(trans)


# ---------------------------------------------------------------- backup rules


def test_backup_rule_ks():
    assert BackupRule(1).ks == (1,)
    assert BackupRule(5).ks == (5,)
    assert BackupRule(4, "avg").ks == (1, 2, 3, 4)
    assert BackupRule(4, "min").ks == (1, 2, 3, 4)
    assert BackupRule(4, "avg1").ks == (2, 3, 4)
    assert BackupRule(2, "avg1").ks == (2,)


def test_backup_rule_combine():
    q = torch.tensor([[1.0, 2.0, 6.0], [-3.0, 0.0, 3.0]])
    torch.testing.assert_close(BackupRule(3, "avg").combine(q), torch.tensor([3.0, 0.0]))
    torch.testing.assert_close(BackupRule(3, "min").combine(q), torch.tensor([1.0, -3.0]))
    # avg1: columns are ks = 2..4, so the mean of all three columns given
    torch.testing.assert_close(BackupRule(4, "avg1").combine(q), torch.tensor([3.0, 0.0]))
    torch.testing.assert_close(BackupRule(5).combine(q[:, 2:]), torch.tensor([6.0, 3.0]))


def test_backup_rule_min_on_atoms_takes_the_backup_of_smallest_mean():
    """Atoms (TQC) [B, K, J]: ``min`` takes each sample's backup whose atoms have the smallest mean, so
    the target's mean is min_k of the backups' means (MMDDPG's min); an atom-wise min would be [0, 3],
    mean 1.5, below both backups."""
    atoms = torch.tensor([[[0.0, 10.0], [2.0, 3.0]],      # means 5, 2.5: the second
                          [[-1.0, 1.0], [-4.0, 8.0]]])    # means 0, 2: the first
    torch.testing.assert_close(BackupRule(2, "min").combine(atoms), torch.tensor([[2.0, 3.0], [-1.0, 1.0]]))
    gen = torch.Generator().manual_seed(0)
    atoms = torch.randn(50, 4, 6, generator=gen).sort(dim=-1).values * torch.rand(50, 4, 1, generator=gen) * 3
    target = BackupRule(4, "min").combine(atoms)
    torch.testing.assert_close(target.mean(-1), atoms.mean(-1).min(dim=1).values)


def hand_tensors():
    returns = torch.tensor([[1.0, 1.5, 1.75], [2.0, 2.0, 2.0]])
    discount = torch.tensor([[0.5, 0.25, 0.125], [0.5, 0.0, 0.0]])
    next_obs = torch.arange(2 * 3 * 2, dtype=torch.float32).reshape(2, 3, 2)
    return returns, discount, next_obs


def test_kstep_backups_constant_value_one_call():
    returns, discount, next_obs = hand_tensors()
    calls = []

    def value_fn(s):
        calls.append(tuple(s.shape))
        return torch.full((s.shape[0],), 10.0)

    out = kstep_backups(returns, discount, next_obs, (1, 3), value_fn)
    torch.testing.assert_close(out, torch.tensor([[1.0 + 5.0, 1.75 + 1.25], [2.0 + 5.0, 2.0]]))
    assert calls == [(2 * 2, 2)]  # one network call on B·K rows
    calls.clear()
    out = kstep_backups(returns, discount, next_obs, (1, 2, 3), value_fn)
    torch.testing.assert_close(out, returns + discount * 10.0)
    assert calls == [(2 * 3, 2)]


def test_kstep_backups_pairs_states_with_their_k():
    returns, discount, next_obs = hand_tensors()
    out = kstep_backups(returns, discount, next_obs, (2, 3), lambda s: s[:, 0])
    expected = returns[:, 1:] + discount[:, 1:] * next_obs[:, 1:, 0]
    torch.testing.assert_close(out, expected)


@pytest.mark.parametrize("algo_id", ["mmddpg-8-avg", "td3-8-avg", "sac-8-avg"])
def test_learner_backups_are_one_call_per_network(algo_id, buf):
    """A mixture over 8 backups is 8 logical FPs in one call of each target network (paper Table II)."""
    learner = make_learner(algo_id)
    batch = buf.windows(np.arange(len(buf)), 8, GAMMA)
    rows = []
    nets = list(learner.critics.targets) + [getattr(learner.policy, "actor_target", learner.policy.actor)]
    handles = [n.register_forward_hook(lambda m, inp, out: rows.append(inp[0].shape[0])) for n in nets]
    try:
        learner.backups(batch, learner.backup.ks)
    finally:
        for h in handles:
            h.remove()
    assert rows == [len(buf) * 8] * len(nets)


# ---------------------------------------------------------------- DDPG family targets


def test_mddpg1_is_ddpg(trans, buf):
    ddpg, mddpg1 = make_learner("ddpg", seed=3), make_learner("mddpg-1", seed=3)
    assert ddpg.backup.ks == mddpg1.backup.ks == (1,)
    batch = buf.windows(np.arange(len(buf)), 1, GAMMA)
    q_ddpg, q_m1 = ddpg.backups(batch, ddpg.backup.ks), mddpg1.backups(batch, mddpg1.backup.ks)
    assert torch.equal(q_ddpg, q_m1)

    # hand-written 1-step target r + γ(1 − d) Q'(s', μ'(s')), straight from the transitions
    r = torch.tensor([tr["r"] for tr in trans], dtype=torch.float32)
    d = torch.tensor([float(tr["term"]) for tr in trans])
    s2 = torch.from_numpy(np.stack([tr["nxt"] for tr in trans]))
    expected = r + GAMMA * (1 - d) * ddpg_value(ddpg, s2)
    torch.testing.assert_close(q_ddpg[:, 0], expected, rtol=1e-6, atol=1e-6)

    s1, s2_ = ddpg.update(batch), mddpg1.update(batch)
    assert s1 == s2_
    assert same(snapshot(ddpg.critics), snapshot(mddpg1.critics))
    assert same(snapshot(ddpg.policy), snapshot(mddpg1.policy))


@pytest.mark.parametrize("mixture", ["fixed", "avg", "min", "avg1"])
def test_mmddpg_target_is_mixture_of_hand_targets(mixture, trans, buf):
    n = 4
    algo_id = f"mddpg-{n}" if mixture == "fixed" else f"mmddpg-{n}-{mixture}"
    learner = make_learner(algo_id, seed=1)
    batch = buf.windows(np.arange(len(buf)), n, GAMMA)
    # the batch really has windows cut by the termination (t = 6) and by the truncation (t = 12)
    assert batch.discount[4, 3] == 0 and batch.steps[4, 3] == 3
    assert batch.discount[11, 3] > 0 and batch.steps[11, 3] == 2

    per_k = torch.stack([hand_targets(learner, trans, k, ddpg_value) for k in range(1, n + 1)], 1)  # [T, n]
    if mixture == "fixed":
        expected = per_k[:, n - 1]
    elif mixture == "avg":
        expected = per_k.mean(1)
    elif mixture == "min":
        expected = per_k.min(1).values
    else:
        expected = per_k[:, 1:].mean(1)
    got = learner.backup.combine(learner.backups(batch, learner.backup.ks))
    torch.testing.assert_close(got.double(), expected, rtol=1e-5, atol=1e-5)

    # the update regresses Q(s, a) on exactly that target
    with torch.no_grad():
        s = torch.from_numpy(np.stack([tr["obs"] for tr in trans]))
        a = torch.from_numpy(np.stack([tr["act"] for tr in trans]))
        q = learner.critics.nets[0](torch.cat([s, a], -1)).squeeze(-1).double()
    stats = learner.update(batch)
    assert stats.target_mean == pytest.approx(float(expected.mean()), rel=1e-5, abs=1e-5)
    assert stats.critic_loss == pytest.approx(float(((q - expected) ** 2).mean()), rel=1e-5, abs=1e-5)
    assert stats.q_mean == pytest.approx(float(q.mean()), rel=1e-5, abs=1e-5)
    assert sorted(stats.backups) == list(learner.backup.ks)
    for k, v in stats.backups.items():
        assert v == pytest.approx(float(per_k[:, k - 1].mean()), rel=1e-5, abs=1e-5)


def test_mixtures_differ_on_the_same_batch(buf):
    """avg, min and avg1 are different targets (a mixture that ignores its rule would pass above
    only by accident)."""
    batch = buf.windows(np.arange(len(buf)), 4, GAMMA)
    targets = {}
    for mix in ("avg", "min", "avg1"):
        learner = make_learner(f"mmddpg-4-{mix}", seed=1)
        targets[mix] = learner.backup.combine(learner.backups(batch, learner.backup.ks))
    assert (targets["min"] <= targets["avg"] + 1e-6).all()
    assert not torch.allclose(targets["avg"], targets["min"])
    assert not torch.allclose(targets["avg"], targets["avg1"])


def test_td3_target_min_of_twins_with_clipped_smoothing(trans, buf):
    # seed 3 (was 2): the twins are now one stacked ensemble, so the seeded perturbation of make_learner
    # lands on other weights; with seed 2 one twin happened to lie below the other on every sample
    learner = make_learner("td3", seed=3)
    reps = 10  # every transition 10 times: enough noise draws for both clips to matter
    batch = buf.windows(np.tile(np.arange(len(buf)), reps), 1, GAMMA)
    torch.manual_seed(123)
    got = learner.backups(batch, (1,))[:, 0]

    r = torch.tensor([tr["r"] for tr in trans], dtype=torch.float32).repeat(reps)
    d = torch.tensor([float(tr["term"]) for tr in trans]).repeat(reps)
    s2 = torch.from_numpy(np.stack([tr["nxt"] for tr in trans])).repeat(reps, 1)
    with torch.no_grad():
        torch.manual_seed(123)
        a = learner.policy.actor_target(s2)
        noise = torch.randn(a.shape) * 0.2
        a_smooth = (a + noise.clamp(-0.5, 0.5)).clamp(-1.0, 1.0)
        q1, q2 = (net(torch.cat([s2, a_smooth], -1)).squeeze(-1) for net in learner.critics.targets)
        plain = learner.critics.targets[0](torch.cat([s2, a], -1)).squeeze(-1)
    assert (noise.abs() > 0.5).any() and ((a + noise.clamp(-0.5, 0.5)).abs() > 1).any()
    expected = r + GAMMA * (1 - d) * torch.minimum(q1, q2)
    torch.testing.assert_close(got, expected, rtol=1e-6, atol=1e-6)
    # both twins are picked somewhere, and the noise is really applied
    assert (q1 < q2).any() and (q2 < q1).any()
    assert not torch.allclose(got, r + GAMMA * (1 - d) * plain)
    assert not torch.equal(learner.backups(batch, (1,))[:, 0], got)  # fresh noise on each call


def test_sac_bootstrap_soft_value_min_of_twins(trans, buf):
    learner = make_learner("sac", seed=3)  # seed 3 (was 4): see test_td3_target_min_of_twins_…
    with torch.no_grad():
        learner.policy.log_alpha.fill_(math.log(0.5))
    batch = buf.windows(np.arange(len(buf)), 1, GAMMA)
    torch.manual_seed(321)
    got = learner.backups(batch, (1,))[:, 0]

    r = torch.tensor([tr["r"] for tr in trans], dtype=torch.float32)
    d = torch.tensor([float(tr["term"]) for tr in trans])
    s2 = torch.from_numpy(np.stack([tr["nxt"] for tr in trans]))
    actor = learner.policy.actor
    with torch.no_grad():
        torch.manual_seed(321)
        h = actor.trunk(s2)
        mu, log_std = actor.mu(h), actor.log_std(h).clamp(-20.0, 2.0)
        u = mu + log_std.exp() * torch.randn(mu.shape)
        a = torch.tanh(u)
        logp = (torch.distributions.Normal(mu, log_std.exp()).log_prob(u)
                - torch.log(1 - torch.tanh(u) ** 2)).sum(-1)
        q1, q2 = (net(torch.cat([s2, a], -1)).squeeze(-1) for net in learner.critics.targets)
    soft = torch.minimum(q1, q2) - 0.5 * logp
    torch.testing.assert_close(got, r + GAMMA * (1 - d) * soft, rtol=1e-5, atol=1e-5)
    assert (q1 < q2).any() and (q2 < q1).any()
    assert not torch.allclose(got, r + GAMMA * (1 - d) * torch.minimum(q1, q2), atol=1e-3)


# ---------------------------------------------------------------- which step moves which weights


@pytest.mark.parametrize("algo_id", ["ddpg", "mmddpg-3-avg", "td3", "sac"])
def test_actor_and_critic_steps_touch_only_their_weights(algo_id, buf):
    learner = make_learner(algo_id, seed=5)
    checks = []
    policy_step, critic_step = learner.policy.opt.step, learner.critic_opt.step

    def grads():
        return [None if p.grad is None else p.grad.clone() for p in learner.critics.parameters()]

    def wrapped_policy_step(*args, **kwargs):
        critics, actor, critic_grads = snapshot(learner.critics), snapshot(learner.policy.actor), grads()
        policy_step(*args, **kwargs)
        checks.append(("actor step keeps critics", same(critics, snapshot(learner.critics))))
        checks.append(("actor backward leaves critic grads", all(
            (g0 is None and g1 is None) or (g0 is not None and g1 is not None and torch.equal(g0, g1))
            for g0, g1 in zip(critic_grads, grads()))))
        checks.append(("actor step moves actor", all_differ(actor, snapshot(learner.policy.actor))))

    def wrapped_critic_step(*args, **kwargs):
        policy, targets = snapshot(learner.policy), snapshot(learner.critics.targets)
        nets = snapshot(learner.critics.nets)
        critic_step(*args, **kwargs)
        checks.append(("critic step keeps policy", same(policy, snapshot(learner.policy))))
        checks.append(("critic step keeps targets", same(targets, snapshot(learner.critics.targets))))
        checks.append(("critic step moves critics", all_differ(nets, snapshot(learner.critics.nets))))

    learner.policy.opt.step = wrapped_policy_step
    learner.critic_opt.step = wrapped_critic_step
    for _ in range(4):
        learner.update(buf.sample(8, learner.cfg.n, GAMMA))
    names = [name for name, _ in checks]
    assert names.count("critic step moves critics") == 4
    assert names.count("actor step moves actor") == 4 // learner.cfg.policy_delay
    assert all(ok for _, ok in checks), [name for name, ok in checks if not ok]


@pytest.mark.parametrize("algo_id, pattern", [("td3", [False, True] * 3), ("td3-3-avg", [False, True] * 3),
                                              ("ddpg", [True] * 6), ("sac", [True] * 6)])
def test_policy_delay_and_target_sync(algo_id, pattern, buf):
    learner = make_learner(algo_id, seed=6)
    target_actor = getattr(learner.policy, "actor_target", None)
    seen = []
    for _ in pattern:
        actor, critic_targets = snapshot(learner.policy.actor), snapshot(learner.critics.targets)
        actor_t = snapshot(target_actor) if target_actor is not None else None
        stats = learner.update(buf.sample(8, learner.cfg.n, GAMMA))
        seen.append(stats.actor_updated)
        moved = stats.actor_updated
        assert (stats.actor_loss is not None) == moved
        assert all_differ(actor, snapshot(learner.policy.actor)) == moved
        assert same(actor, snapshot(learner.policy.actor)) == (not moved)
        assert all_differ(critic_targets, snapshot(learner.critics.targets)) == moved
        assert same(critic_targets, snapshot(learner.critics.targets)) == (not moved)
        if actor_t is not None:
            assert same(actor_t, snapshot(target_actor)) == (not moved)
    assert seen == pattern
    assert learner.updates == len(pattern)


def test_polyak_step_size(buf):
    learner = make_learner("ddpg", seed=7, tau="0.25")
    before_t = snapshot(learner.critics.targets)
    learner.update(buf.sample(8, 1, GAMMA))
    nets, after_t = snapshot(learner.critics.nets), snapshot(learner.critics.targets)
    for k in before_t:
        torch.testing.assert_close(after_t[k], 0.75 * before_t[k] + 0.25 * nets[k])


# ---------------------------------------------------------------- action scaling


def test_action_scaler_asymmetric_bounds():
    scaler = ActionScaler(np.array([0.0, -2.0]), np.array([1.0, 4.0]))
    np.testing.assert_allclose(scaler.to_env(np.array([-1.0, -1.0])), [0.0, -2.0])
    np.testing.assert_allclose(scaler.to_env(np.array([1.0, 1.0])), [1.0, 4.0])
    np.testing.assert_allclose(scaler.to_env(np.array([0.0, 0.0])), [0.5, 1.0])
    np.testing.assert_allclose(scaler.to_env(np.array([-1.0, 1.0])), [0.0, 4.0])
    np.testing.assert_allclose(scaler.to_env(np.array([5.0, -5.0])), [1.0, -2.0])  # clipped


def test_action_scaler_keeps_the_env_shape_and_rejects_unbounded_spaces():
    scaler = ActionScaler(np.zeros((2, 2)), np.full((2, 2), 2.0))
    out = scaler.to_env(np.array([-1.0, 0.0, 1.0, 0.5]))  # the learner's flat [A] action
    assert out.shape == (2, 2)
    np.testing.assert_allclose(out, [[0.0, 1.0], [2.0, 1.5]])
    with pytest.raises(ValueError, match="non-finite"):
        ActionScaler(np.array([-np.inf]), np.array([1.0]))


# ---------------------------------------------------------------- tier 2: smoke run of every entry

SMOKE = ["total_steps=300", "start_steps=100", "update_after=100", "update_every=50", "eval_every=300",
         "eval_episodes=1", "batch_size=32", "hidden=64,64", "diag_every=50"]
SMOKE_IDS = list(dict.fromkeys([r["id"] for r in listing()  # those: test_expansion.py, test_reference_protocols.py
                                if r["id"] not in MODEL_BASED + REFERENCE_PROTOCOLS]
                               + ["mddpg-3", "td3-5", "sac-8-avg"]))


@pytest.mark.parametrize("algo_id", SMOKE_IDS)
def test_smoke_pendulum(algo_id):
    cfg = apply_overrides(parse(algo_id).config(), SMOKE)
    trainer = Trainer(cfg, "Pendulum-v1")
    try:
        rows = trainer.train()
    finally:
        trainer.close()
    assert len(rows) == 1 and trainer.step == 300
    row = rows[0]
    assert row["updates"] == 250 * cfg.updates_per_step  # blocks of 50 at steps 100, 150, …, 300 (REDQ: ×20)
    for key in ["critic_loss", "q_mean", "eval_return", "target_mean", "actor_loss"]:
        assert math.isfinite(row[key]), key
    for k in range(1, 6):
        assert math.isfinite(row[f"diag_backup_{k}"]), k
    for k in BackupRule(cfg.n, cfg.mixture).ks:
        assert math.isfinite(row[f"backup_{k}"])


def test_trainer_stores_truncation_and_termination_as_the_env_reports_them():
    """Pendulum-v1 cut at 5 steps: of 12 transitions, 4 and 9 are truncated and none terminated (DESIGN §1)."""
    cfg = apply_overrides(parse("ddpg").config(), SMOKE + ["max_episode_steps=5"])
    trainer = Trainer(cfg, "Pendulum-v1")
    try:
        for _ in range(12):
            trainer.env_step()
    finally:
        trainer.close()
    buf = trainer.buffer
    assert len(buf) == 12 and buf.pos == 12  # no wrap: row i holds transition i
    assert buf.truncated[:12].tolist() == [i in (4, 9) for i in range(12)]
    assert not buf.terminated[:12].any()


def test_update_block_hands_each_update_its_own_rows_of_one_draw():
    """update_block(3) draws 3·B windows in one sample call; update i gets rows i·B..(i+1)·B of that draw."""
    cfg = apply_overrides(parse("ddpg").config(), SMOKE + ["diag_every=0"])
    trainer = Trainer(cfg, "Pendulum-v1")
    try:
        for _ in range(40):
            trainer.env_step()
    finally:
        trainer.close()
    seen = []

    class Recorder:
        updates = 0

        def update(self, batch):
            seen.append(batch.indices.copy())
            return UpdateStats(critic_loss=0.0, q_mean=0.0, target_mean=0.0)

    trainer.learner = Recorder()
    draw = np.random.default_rng()
    draw.bit_generator.state = trainer.buffer.rng.bit_generator.state
    expected = draw.integers(0, 40, size=3 * cfg.batch_size)
    trainer.update_block(3)
    assert [len(i) for i in seen] == [cfg.batch_size] * 3
    np.testing.assert_array_equal(np.concatenate(seen), expected)
