"""Overestimation instruments (bench/measure/instruments.py): closed-form values on a tiny deterministic env,
the paper's Fig. 3 ordering for a constant critic, online vs offline expansion by hand, and that the
instrument leaves training bit-identical on PyBullet and MuJoCo.

Snapshot -> restore -> step reproducing observations and rewards on one PyBullet and one MuJoCo task
is tested in tests/test_suites.py::test_restore_reproduces_the_rollout (not repeated here).
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch

from algorithms.buffer import ReplayBuffer
from algorithms.config import apply_overrides
from algorithms.learner import ActorCritic
from algorithms.registry import parse
from algorithms.trainer import Trainer
from bench.measure.bias import bias_state_indices, bias_stats, discounted_returns
from bench.measure.instruments import InstrumentConfig, OverestimationInstrument, mixture_stats
from bench.measure.online_expansion import Reservoir
from bench.report.instrument_plots import plot_instruments

GAMMA = 0.9


# ---------------------------------------------------------------- a tiny env with closed-form values


class Countdown(gym.Env):
    """Observation (t, L); reward 1 (``reward="constant"``) or 1 + a/2 (``"action"``) per step;
    terminates after L steps, L drawn uniformly from [lo, hi] at reset. The dynamics ignore the action."""

    def __init__(self, lo: int = 8, hi: int = 8, reward: str = "constant"):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.lo, self.hi, self.reward = lo, hi, reward
        self.state = np.zeros(2, dtype=np.int64)

    def _obs(self):
        return self.state.astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.array([0, self.np_random.integers(self.lo, self.hi + 1)])
        return self._obs(), {}

    def step(self, action):
        t, length = self.state
        r = 1.0 if self.reward == "constant" else 1.0 + 0.5 * float(np.clip(action[0], -1.0, 1.0))
        self.state = np.array([t + 1, length])
        return self._obs(), r, bool(t + 1 >= length), False, {}


class OpaqueCountdown(Countdown):
    """The same env with its state under a name `suites.snapshot` does not know: not snapshottable."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.counter = self.__dict__.pop("state")

    def _obs(self):
        return self.counter.astype(np.float32)

    def reset(self, *, seed=None, options=None):
        gym.Env.reset(self, seed=seed)
        self.counter = np.array([0, self.np_random.integers(self.lo, self.hi + 1)])
        return self._obs(), {}

    def step(self, action):
        t, length = self.counter
        self.counter = np.array([t + 1, length])
        return self._obs(), 1.0, bool(t + 1 >= length), False, {}


def register(env_id: str, limit: int, cls=Countdown, **kwargs) -> str:
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=cls, max_episode_steps=limit, kwargs=kwargs)
    return env_id


def closed_form(steps_left):
    """Σ_{i<m} γ^i = (1 − γ^m)/(1 − γ): the value of m more rewards of 1."""
    return (1.0 - GAMMA ** np.asarray(steps_left, dtype=np.float64)) / (1.0 - GAMMA)


def small_trainer(env_id: str, algo: str = "ddpg", hooks=(), **overrides) -> Trainer:
    cfg = apply_overrides(parse(algo).config(), {
        "hidden": "8,8", "gamma": str(GAMMA), "total_steps": "300", "start_steps": "100",
        "update_after": "100", "update_every": "10", "eval_every": "150", "eval_episodes": "1",
        "batch_size": "16", "diag_every": "20", "seed": "1", **overrides})
    return Trainer(cfg, env_id, hooks=hooks)


def rollout(env_id: str, seed: int = 0):
    from suites import make_env

    env = make_env(env_id)
    env.reset(seed=seed)
    rewards, done = [], False
    while not done:
        _, r, term, trunc, _ = env.step(np.zeros(1, np.float32))
        rewards.append(r)
        done = term or trunc
    env.close()
    return np.asarray(rewards), bool(term), bool(trunc)


# ---------------------------------------------------------------- Monte-Carlo returns and bias


def test_mc_return_matches_closed_form_at_termination():
    rewards, term, trunc = rollout(register("OverbenchCountdownTerm-v0", limit=50, lo=7, hi=7))
    assert (len(rewards), term, trunc) == (7, True, False)
    np.testing.assert_allclose(discounted_returns(rewards, GAMMA), closed_form(7 - np.arange(7)), rtol=1e-12)


def test_mc_return_is_cut_at_truncation_without_bootstrap():
    rewards, term, trunc = rollout(register("OverbenchCountdownTrunc-v0", limit=4, lo=7, hi=7))
    assert (len(rewards), term, trunc) == (4, False, True)
    np.testing.assert_allclose(discounted_returns(rewards, GAMMA), closed_form(4 - np.arange(4)), rtol=1e-12)


def test_bias_state_rule():
    # terminated: states spread over the whole episode
    assert list(bias_state_indices(100, True, 5, 0.99, 0.01)) == [0, 25, 50, 74, 99]
    # cut by the time limit: only states whose tail covers >= ceil(log 0.01 / log 0.99) = 459 steps
    idx = bias_state_indices(1000, False, 10, 0.99, 0.01)
    assert idx[0] == 0 and idx[-1] == 1000 - 459 and len(idx) == 10
    # a limit shorter than that: tails of at least half the episode
    assert bias_state_indices(200, False, 10, 0.99, 0.01)[-1] == 100
    assert list(bias_state_indices(3, True, 10, 0.99, 0.01)) == [0, 1, 2]


def test_bias_stats_by_hand():
    s = bias_stats(np.array([3.0, 5.0]), np.array([2.0, 2.0]))
    assert s["bias_mean"] == 2.0 and s["bias_std"] == 1.0
    assert s["bias_rel_mean"] == 1.0 and s["bias_rel_std"] == 0.5
    assert s["q_eval_mean"] == 4.0 and s["mc_return_mean"] == 2.0
    assert bias_stats(np.array([1.0]), np.array([0.0]))["bias_rel_mean"] is None


def exact_critic(horizon: float = math.inf):
    """Q(s, a) of the countdown env with obs (t, L): (1 − γ^{min(L, horizon) − t})/(1 − γ)."""
    return lambda obs, act: closed_form(np.minimum(obs[:, 1], horizon) - obs[:, 0])


def test_bias_reads_the_evaluation_episode_and_steps_no_env_of_its_own(monkeypatch):
    """The bias instrument takes the evaluation's first episode from the trainer: it makes no env and no step."""
    import suites

    env_id = register("OverbenchCountdownBias-v0", limit=100, lo=20, hi=30)
    inst = OverestimationInstrument(InstrumentConfig(expansion=False))
    trainer = small_trainer(env_id, hooks=(inst,))
    made = []
    monkeypatch.setattr(suites, "make_env", lambda *a, **k: made.append(a) or pytest.fail("a new env"))
    rows = trainer.train()
    ep = trainer.last_eval_episode
    assert made == [] and ep.index == trainer.evals - 1 and rows[-1]["bias_mean"] is not None
    assert ep.states.shape == (len(ep.rewards), 2) and ep.rewards.sum() == pytest.approx(rows[-1]["eval_return"])
    trainer.close()
    inst.close()


def test_exact_critic_has_zero_bias():
    env_id = register("OverbenchCountdownBias-v0", limit=100, lo=20, hi=30)
    inst = OverestimationInstrument(InstrumentConfig(expansion=False))
    trainer = small_trainer(env_id)
    trainer.evaluate()
    trainer.learner.q_values = exact_critic()
    out = inst.bias(trainer)
    assert abs(out["bias_mean"]) < 1e-5 and out["bias_std"] < 1e-5 and abs(out["bias_rel_mean"]) < 1e-6
    assert out["mc_truncated"] == 0.0 and out["mc_tail_weight"] == 0.0
    ep = inst.last_episode
    length = len(ep["rewards"])
    assert 20 <= length <= 30 and len(ep["indices"]) == 10 and ep["indices"][-1] == length - 1
    assert out["mc_tail_steps"] == pytest.approx(np.mean(length - ep["indices"]))
    # a critic that values the whole episode while G is cut at the 12-step limit: the bias is the
    # left-out tail, γ^{12−i} (1 − γ^{L−12}) / (1 − γ)
    trainer.env.close()
    trainer.eval_env.close()
    inst.close()
    cut_id = register("OverbenchCountdownBiasCut-v0", limit=12, lo=20, hi=20)
    trainer = small_trainer(cut_id)
    trainer.evaluate()
    trainer.learner.q_values = exact_critic()
    out = inst.bias(trainer)
    idx = inst.last_episode["indices"]
    assert idx[-1] == 12 - 6  # tails of at least 12 // 2 steps (59 needed at γ = 0.9)
    np.testing.assert_allclose(inst.last_episode["q"] - inst.last_episode["g"],
                               GAMMA ** (12 - idx) * closed_form(20 - 12), rtol=1e-5)
    assert out["mc_truncated"] == 1.0 and out["mc_tail_weight"] == pytest.approx(np.mean(GAMMA ** (12 - idx)))
    trainer.learner.q_values = exact_critic(horizon=12)  # exact for the cut return: no bias
    assert abs(inst.bias(trainer)["bias_mean"]) < 1e-5
    trainer.close()
    inst.close()


# ---------------------------------------------------------------- k-step backups of a constant critic


@pytest.mark.parametrize("c, sign", [(30.0, 1.0), (2.0, -1.0)])
def test_constant_critic_backups_order_as_fig3(c, sign):
    """V*(s) ≤ 1/(1 − γ) = 10. A critic that overestimates (c = 30) gives Q̂(k) = Σ_{i<k} γ^i + γ^k c
    falling with k: every gap Q̂(1) − Q̂(k) > 0 and growing with k (paper Fig. 3, findings 1, 2), and
    min < avg-1 < avg; an underestimating one (c = 2 < V* away from the end) reverses the order."""
    cfg = apply_overrides(parse("ddpg").config(), {"hidden": "8,8", "gamma": str(GAMMA)})
    learner = ActorCritic(cfg, 2, 1)
    with torch.no_grad():
        last = learner.critics.targets[0][-1]
        last.weight.zero_()
        last.bias.fill_(c)
    buf = ReplayBuffer(200, 2, 1)
    for t in range(200):  # 20-step episodes of reward 1, the last one still running
        buf.add(np.array([t % 20, 20.0]), np.zeros(1), 1.0, np.array([t % 20 + 1, 20.0]), t % 20 == 19, False)
    batch = buf.windows(np.arange(200), 5, GAMMA)
    q_hat = learner.backups(batch, (1, 2, 3, 4, 5)).double()
    full = batch.steps[:, -1] == 5
    full &= batch.discount[:, -1] > 0
    k = np.arange(1, 6)
    np.testing.assert_allclose(q_hat[full].numpy(), np.broadcast_to(closed_form(k) + GAMMA ** k * c,
                                                                     (int(full.sum()), 5)), rtol=1e-5)
    # monotone in k for every sample (c = 30 exceeds every true value; c = 2 only those of the windows
    # that do not reach a termination, whose return is exact and may lie below c)
    q_hat = q_hat if sign > 0 else q_hat[full]
    assert (sign * (q_hat[:, :-1] - q_hat[:, 1:]) >= -1e-5).all()
    s = mixture_stats(q_hat)
    gaps = np.array([s[f"diag_gap_{k}"] for k in range(2, 6)])
    assert (sign * gaps > 0).all() and (sign * np.diff(gaps) > 0).all()
    mix_min, mix_avg, mix_avg1 = s["diag_mix_min"], s["diag_mix_avg"], s["diag_mix_avg1"]
    if sign > 0:  # falling backups: the min is Q̂(5), and leaving Q̂(1) out lowers the average
        assert mix_min == pytest.approx(q_hat[:, 4].mean().item()) and mix_min < mix_avg1 < mix_avg
    else:  # rising: the min is Q̂(1)
        assert mix_min == pytest.approx(q_hat[:, 0].mean().item()) and mix_min < mix_avg < mix_avg1


def test_mixture_stats_by_hand():
    s = mixture_stats(torch.tensor([[4.0, 2.0, 3.0], [1.0, 1.0, 4.0]]))
    assert s["diag_mix_avg"] == pytest.approx((3.0 + 2.0) / 2)
    assert s["diag_mix_min"] == pytest.approx((2.0 + 1.0) / 2)
    assert s["diag_mix_avg1"] == pytest.approx((2.5 + 2.5) / 2)
    assert s["diag_gap_2"] == pytest.approx((2.0 + 0.0) / 2) and s["diag_gap_3"] == pytest.approx((1.0 - 3.0) / 2)


def test_reservoir_is_uniform():
    rng = np.random.default_rng(0)
    counts = np.zeros(50)
    for _ in range(1000):
        res = Reservoir(5, rng)
        for i in range(50):
            slot = res.slot()
            if slot is not None:
                res.items[slot] = i
        counts[res.items] += 1
    assert np.abs(counts / 1000 - 0.1).max() < 0.04


# ---------------------------------------------------------------- online vs offline expansion


def test_expansion_equals_replay_when_actions_do_not_matter():
    """Reward and dynamics ignore the action, so online and offline expansions must agree exactly for
    every k — across terminations (L ∈ [4, 14]), the 10-step time limit (bootstrap kept on both sides)
    and a replay buffer that evicts (capacity 120 < 400 steps)."""
    env_id = register("OverbenchCountdownExp-v0", limit=10, lo=4, hi=14)
    inst = OverestimationInstrument(InstrumentConfig(reservoir_size=64))
    trainer = small_trainer(env_id, "mmddpg-3-avg", hooks=(inst,), total_steps="400", buffer_size="120",
                            eval_every="200")
    rows = trainer.train()
    for row in rows:
        assert row["exp_count"] >= 3
        for k in range(1, 6):  # n = max(3, diag_n = 5)
            assert abs(row[f"exp_gap_{k}"]) < 1e-6, (k, row)
        assert "exp_offline_6" not in row
        assert {"diag_mix_avg", "diag_mix_min", "diag_mix_avg1", "diag_gap_5", "bias_mean"} <= set(row)
    first_stored = trainer.step - len(trainer.buffer)
    assert all(e.step >= first_stored for e in inst.reservoir.items)  # evicted entries dropped
    trainer.close()
    inst.close()


def test_online_expansion_by_hand():
    """Reward 1 + a/2: the online backups follow μ from s_{t+1}; recompute them by hand."""
    limit = 10
    env_id = register("OverbenchCountdownAct-v0", limit=limit, lo=4, hi=14, reward="action")
    inst = OverestimationInstrument(InstrumentConfig(n=4))
    trainer = small_trainer(env_id, hooks=(inst,))
    trainer.train()
    learner, n = trainer.learner, 4
    live = inst._live_entries(trainer, n)
    offline = trainer.buffer.windows(np.array([i for i, _ in live]), n, GAMMA)
    expected = np.zeros((len(live), n))
    for row in range(len(live)):
        r0 = float(offline.returns[row, 0])
        t, length = offline.next_obs[row, 0]  # s_{t+1}; the time limit counts from t = 0
        for k in range(1, n + 1):
            ret, obs, m, terminated = r0, np.array([t, length], np.float32), 1, t >= length
            while m < k and not (obs[0] >= length or obs[0] >= limit):
                a = learner.act(obs)
                ret += GAMMA ** m * (1.0 + 0.5 * float(a[0]))
                obs = np.array([obs[0] + 1, length], np.float32)
                m += 1
            terminated = obs[0] >= length
            v = learner.policy.bootstrap_value(learner.critics, torch.from_numpy(obs[None])).item()
            expected[row, k - 1] = ret + (0.0 if terminated else GAMMA ** m * v)
    out = inst.expansion(trainer)
    assert out["exp_count"] == len(live) > 5
    np.testing.assert_allclose([out[f"exp_online_{k}"] for k in range(1, n + 1)], expected.mean(axis=0),
                               rtol=1e-5, atol=1e-5)
    off = learner.backups(offline, tuple(range(1, n + 1))).mean(dim=0).numpy()
    np.testing.assert_allclose([out[f"exp_offline_{k}"] for k in range(1, n + 1)], off, rtol=1e-5, atol=1e-6)
    assert out["exp_gap_1"] == 0.0 and abs(out["exp_gap_4"]) > 1e-4
    trainer.close()
    inst.close()


def test_unsnapshottable_env_gets_null_expansion_and_one_warning():
    env_id = register("OverbenchOpaque-v0", limit=10, cls=OpaqueCountdown, lo=6, hi=6)
    inst = OverestimationInstrument()
    trainer = small_trainer(env_id, hooks=(inst,))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rows = trainer.train()
    assert sum("cannot be snapshotted" in str(w.message) for w in caught) == 1
    for row in rows:
        assert row["exp_count"] == 0.0 and row["exp_online_1"] is None and row["exp_gap_5"] is None
        assert row["bias_mean"] is not None  # the bias needs no snapshot
    trainer.close()
    inst.close()


# ---------------------------------------------------------------- real simulators: learning unchanged


@pytest.mark.parametrize("env_id, algo", [("HopperBulletEnv-v0", "td3"), ("Hopper-v5", "mmddpg-8-avg")])
def test_training_is_bit_identical_with_the_instrument(env_id, algo):
    overrides = {"hidden": "16,16", "total_steps": "800", "start_steps": "300", "update_after": "300",
                 "eval_every": "400", "update_every": "50", "diag_every": "50", "gamma": "0.99"}
    plain = small_trainer(env_id, algo, **overrides)
    reference = plain.train()
    plain.close()
    inst = OverestimationInstrument(InstrumentConfig(reservoir_size=16))
    trainer = small_trainer(env_id, algo, hooks=(inst,), **overrides)
    rows = trainer.train()
    assert len(rows) == len(reference) == 2
    for ref, row in zip(reference, rows):
        assert {k: v for k, v in row.items() if k in ref and k != "sps"} == \
               {k: v for k, v in ref.items() if k != "sps"}
        n = max(trainer.cfg.n, trainer.cfg.diag_n)  # td3: 5, mmddpg-8-avg: 8
        assert row["exp_count"] > 0 and row["exp_gap_1"] == 0.0 and f"exp_gap_{n}" in row
        assert f"exp_gap_{n + 1}" not in row
        assert row["bias_mean"] is not None and "diag_mix_min" in row and row["instr_seconds"] > 0
    # the bias reads exactly the evaluation's first episode (eval_episodes = 1)
    assert inst.last_episode["rewards"].sum() == pytest.approx(rows[-1]["eval_return"], abs=1e-9)
    # the rest of the evaluation episode is the rollout of μ from a snapshot at s_i (tail rule)
    from suites import make_env, restore, snapshot

    def act(obs):
        return trainer.scaler.to_env(trainer.learner.act(np.asarray(obs, np.float32)))

    env, ep = make_env(trainer.env_id, max_episode_steps=trainer.cfg.max_episode_steps or None), inst.last_episode
    obs, _ = env.reset(seed=trainer.eval_seed(trainer.evals - 1))
    for _ in range(int(ep["indices"][1])):
        obs, *_ = env.step(act(obs))
    snap = snapshot(env)
    for _ in range(5):
        env.step(env.action_space.sample())  # move away, then roll out from the snapshot
    obs, rewards, done = restore(env, snap), [], False
    while not done:
        obs, r, term, trunc, _ = env.step(act(obs))
        rewards.append(r)
        done = term or trunc
    assert discounted_returns(np.asarray(rewards), 0.99)[0] == pytest.approx(ep["g"][1], rel=1e-9)
    env.close()
    trainer.close()
    inst.close()


# ---------------------------------------------------------------- plots


def test_plot_instruments_writes_the_four_figures(tmp_path):
    rows = []
    for algo in ("ddpg", "mmddpg-8-avg"):
        for seed in (0, 1):
            for step in (5000, 10000, 15000):
                row = {"run_id": f"{algo}-{seed}", "algo": algo, "env": "HopperBulletEnv-v0", "seed": seed,
                       "step": step, "eval_return": step / 100 + seed, "q_mean": 10.0 - seed,
                       "diag_backup_1": 5.0, "diag_mix_avg": 4.5, "diag_mix_min": 4.0,
                       "bias_mean": 1.0, "bias_std": 0.5, "bias_rel_mean": 0.1, "q_eval_mean": 11.0,
                       "mc_return_mean": 10.0, "exp_count": 32.0}
                for k in range(1, 9 if algo != "ddpg" else 6):
                    row.update({f"diag_gap_{k}": 0.1 * k, f"exp_offline_{k}": 3.0, f"exp_online_{k}": 3.5,
                                f"exp_gap_{k}": 0.5})
                rows.append(row)
    frame = pd.DataFrame(rows)
    paths = plot_instruments(frame, tmp_path / "plots", {"ddpg": "#1f77b4"})
    assert len(paths) == 4 and all(p.exists() and p.stat().st_size > 1000 for p in paths)
    assert plot_instruments(frame[["run_id", "algo", "env", "seed", "step", "eval_return"]],
                            tmp_path / "few", {}) == []
