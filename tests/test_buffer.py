"""Hand-computed k-step windows for algorithms.buffer (DESIGN §1), plus a check against SB3.

Convention in these tests: transition t has obs = [t, -t], action = [t, 2t]; a transition that did
not end has next_obs = obs of t+1, one that ended has the final obs [100 + t, -(100 + t)], and the
next transition starts a fresh episode at [t+1, -(t+1)]. γ = 0.5 keeps the sums exact.
"""

import dataclasses

import numpy as np
import pytest

from algorithms.buffer import ReplayBuffer, Windows

G = 0.5


def ob(t):
    return np.array([t, -t], dtype=np.float32)


def final(t):
    return ob(100 + t)


def fill(buf, specs, start=0):
    """Add transitions start, start+1, … from specs = [(reward, terminated, truncated), …]."""
    out = []
    for j, (r, term, trunc) in enumerate(specs):
        t = start + j
        nxt = final(t) if (term or trunc) else ob(t + 1)
        buf.add(ob(t), np.array([t, 2 * t], dtype=np.float32), r, nxt, term, trunc)
        out.append((ob(t), r, nxt, term, trunc))
    return out


def plain(rewards):
    return [(r, False, False) for r in rewards]


def new_buf(capacity=10, **kw):
    return ReplayBuffer(capacity=capacity, obs_dim=2, act_dim=2, seed=0, **kw)


def check(w, returns, discount, next_t, steps):
    """next_t: the integer label of each next_obs (ob(label))."""
    np.testing.assert_allclose(w.returns[0], returns)
    np.testing.assert_allclose(w.discount[0], discount)
    np.testing.assert_allclose(w.next_obs[0], np.stack([ob(x) for x in next_t]))
    np.testing.assert_array_equal(w.steps[0], steps)


# ---------------------------------------------------------------- hand-computed windows


def test_no_boundary():
    buf = new_buf()
    fill(buf, plain([1, 2, 3, 4, 5, 6]))
    w = buf.windows(np.array([0]), 3, G)
    assert isinstance(w, Windows) and len(buf) == 6
    assert w.obs.shape == (1, 2) and w.next_obs.shape == (1, 3, 2) and w.returns.shape == (1, 3)
    assert all(a.dtype == np.float32 for a in (w.obs, w.action, w.returns, w.next_obs, w.discount))
    assert w.indices.dtype == np.int64 and w.steps.dtype == np.int64
    check(w, [1, 2, 2.75], [0.5, 0.25, 0.125], [1, 2, 3], [1, 2, 3])
    np.testing.assert_allclose(w.obs[0], ob(0))
    np.testing.assert_allclose(w.action[0], [0, 0])


def test_termination_inside_window_zeroes_bootstrap():
    buf = new_buf()
    fill(buf, [(1, False, False), (2, True, False), (3, False, False), (4, False, False)])
    check(buf.windows(np.array([0]), 3, G), [1, 2, 2], [0.5, 0, 0], [1, 101, 101], [1, 2, 2])
    # the next episode starts fresh at transition 2
    check(buf.windows(np.array([2]), 2, G), [3, 5], [0.5, 0.25], [3, 4], [1, 2])


def test_truncation_inside_window_keeps_bootstrap():
    buf = new_buf()
    fill(buf, [(1, False, False), (2, False, True), (3, False, False), (4, False, False)])
    check(buf.windows(np.array([0]), 3, G), [1, 2, 2], [0.5, 0.25, 0.25], [1, 101, 101], [1, 2, 2])


def test_window_stops_at_newest_transition_and_bootstraps_from_its_next_obs():
    buf = new_buf()
    fill(buf, plain([1, 2, 3]))
    # start at 1: transitions 1, 2 (newest); next obs of 2 is ob(3), pre-written in the successor row
    check(buf.windows(np.array([1]), 4, G), [2, 3.5, 3.5, 3.5], [0.5, 0.25, 0.25, 0.25],
          [2, 3, 3, 3], [1, 2, 2, 2])


def test_wrap_around_maps_indices_and_does_not_cross_write_position():
    buf = new_buf(capacity=5)
    fill(buf, plain([10, 11, 12, 13, 14, 15, 16, 17]))  # transitions 0..7; 3..7 stay
    assert len(buf) == 5
    w = buf.windows(np.arange(5), 1, G)
    np.testing.assert_allclose(w.obs, np.stack([ob(t) for t in range(3, 8)]))
    np.testing.assert_allclose(w.returns[:, 0], [13, 14, 15, 16, 17])
    # index 3 = transition 6: 6, 7 (newest), never wrapping into the evicted/oldest rows
    check(buf.windows(np.array([3]), 3, G), [16, 24.5, 24.5], [0.5, 0.25, 0.25], [7, 8, 8], [1, 2, 2])
    check(buf.windows(np.array([4]), 3, G), [17, 17, 17], [0.5, 0.5, 0.5], [8, 8, 8], [1, 1, 1])


def test_pool_entries_are_freed_on_eviction():
    buf = new_buf(capacity=5)
    specs = [(1.0, t % 3 == 2, t % 7 == 6) for t in range(200)]
    fill(buf, specs)
    live = np.flatnonzero(buf._final_ref >= 0)
    ended_stored = sum(1 for (_, te, tr) in specs[-5:] if te or tr)
    assert len(live) == ended_stored
    assert buf._pool_used <= 5  # never more entries than stored transitions
    w = buf.windows(np.arange(5), 1, G)  # transitions 195..199
    expect = [final(t) if (specs[t][1] or specs[t][2]) else ob(t + 1) for t in range(195, 200)]
    np.testing.assert_allclose(w.next_obs[:, 0], np.stack(expect))


def test_episode_shorter_than_n():
    buf = new_buf()
    fill(buf, [(1, False, False), (2, True, False), (3, False, False)])
    check(buf.windows(np.array([0]), 5, G), [1, 2, 2, 2, 2], [0.5, 0, 0, 0, 0],
          [1, 101, 101, 101, 101], [1, 2, 2, 2, 2])


def test_n_equals_one_is_plain_one_step():
    rng = np.random.default_rng(1)
    buf = new_buf(capacity=20)
    specs = [(float(rng.normal()), bool(rng.random() < 0.2), bool(rng.random() < 0.2)) for _ in range(30)]
    added = fill(buf, specs)[-20:]
    w = buf.windows(np.arange(20), 1, 0.99)
    np.testing.assert_allclose(w.returns[:, 0], [a[1] for a in added], rtol=1e-6)
    np.testing.assert_allclose(w.discount[:, 0], [0.99 * (1 - a[3]) for a in added], rtol=1e-6)
    np.testing.assert_allclose(w.next_obs[:, 0], np.stack([a[2] for a in added]))
    np.testing.assert_allclose(w.obs, np.stack([a[0] for a in added]))


def test_final_obs_of_terminated_episode_kept_after_next_episode_starts():
    buf = new_buf(capacity=4)
    fill(buf, [(1, False, False), (2, True, False)])
    fill(buf, plain([3, 4, 5]), start=2)  # overwrites rows, evicts transition 0
    w = buf.windows(np.array([0]), 2, G)  # transition 1 (terminated)
    check(w, [2, 2], [0, 0], [101, 101], [1, 1])


def test_mark_truncated():
    buf = new_buf()
    buf.mark_truncated()  # no-op on empty
    assert len(buf) == 0
    fill(buf, plain([1, 2, 3]))
    with pytest.raises(ValueError, match="mark_truncated"):  # fresh episode without marking
        buf.add(ob(50), np.zeros(2), 0.0, ob(51), False, False)
    buf.mark_truncated()
    buf.mark_truncated()  # already ended: no-op
    buf.add(ob(50), np.zeros(2), 7.0, ob(51), False, False)
    # start at 1: transitions 1, 2 (now truncated, next obs ob(3) moved to the pool)
    check(buf.windows(np.array([1]), 3, G), [2, 3.5, 3.5], [0.5, 0.25, 0.25], [2, 3, 3], [1, 2, 2])
    check(buf.windows(np.array([3]), 2, G), [7, 7], [0.5, 0.5], [51, 51], [1, 1])


def test_state_dict_round_trip_gives_identical_samples():
    rng = np.random.default_rng(2)
    buf = new_buf(capacity=16)
    specs = [(float(rng.normal()), bool(rng.random() < 0.1), bool(rng.random() < 0.1)) for _ in range(40)]
    fill(buf, specs)
    buf.sample(8, 3, 0.9)  # advance the RNG
    sd = buf.state_dict()
    assert not np.shares_memory(sd["obs"], buf.obs)
    restored = new_buf(capacity=16)
    restored.load_state_dict(sd)
    assert len(restored) == len(buf)
    for _ in range(3):
        a, b = buf.sample(32, 4, 0.9), restored.sample(32, 4, 0.9)
        for field in ("obs", "action", "returns", "next_obs", "discount", "indices", "steps"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    # both keep working identically after further adds (continuing the same episode)
    more = [(1.0, False, False), (2.0, True, False), (3.0, False, False)]
    fill(buf, more, start=40)
    fill(restored, more, start=40)
    wa, wb = buf.windows(np.arange(16), 5, 0.9), restored.windows(np.arange(16), 5, 0.9)
    np.testing.assert_array_equal(wa.next_obs, wb.next_obs)
    np.testing.assert_array_equal(wa.returns, wb.returns)
    with pytest.raises(ValueError):
        new_buf(capacity=8).load_state_dict(sd)


def test_sample_uses_own_seeded_rng():
    a, b = new_buf(), new_buf()
    fill(a, plain(range(7)))
    fill(b, plain(range(7)))
    sa, sb = a.sample(50, 2, G), b.sample(50, 2, G)
    np.testing.assert_array_equal(sa.indices, sb.indices)
    np.testing.assert_array_equal(sa.indices, np.random.default_rng(0).integers(0, 7, size=50))
    np.testing.assert_array_equal(sa.returns, a.windows(sa.indices, 2, G).returns)


def test_cross_truncation_runs_into_next_episode_but_not_through_termination():
    specs = [(1, False, False), (2, False, True), (3, False, False), (4, True, False), (5, False, False)]
    buf = new_buf(cross_truncation=True)
    fill(buf, specs)
    # 0 -> 1 (truncated: bootstraps from its final obs for k=2) -> 2 -> 3 (terminated) stop
    check(buf.windows(np.array([0]), 5, G), [1, 2, 2.75, 3.25, 3.25], [0.5, 0.25, 0.125, 0, 0],
          [1, 101, 3, 103, 103], [1, 2, 3, 4, 4])
    # still stops at the newest transition
    check(buf.windows(np.array([4]), 2, G), [5, 5], [0.5, 0.5], [5, 5], [1, 1])
    default = new_buf()
    fill(default, specs)
    check(default.windows(np.array([0]), 5, G), [1, 2, 2, 2, 2], [0.5, 0.25, 0.25, 0.25, 0.25],
          [1, 101, 101, 101, 101], [1, 2, 2, 2, 2])


def test_bad_input_raises():
    buf = new_buf()
    with pytest.raises(ValueError):
        buf.sample(4, 3, G)  # empty
    with pytest.raises(ValueError):
        buf.windows(np.array([0]), 1, G)  # empty: no valid index
    fill(buf, plain([1, 2, 3]))
    for bad_n in (0, -1, 1.5, True, "3"):
        with pytest.raises(ValueError):
            buf.windows(np.array([0]), bad_n, G)
    for bad_idx in ([-1], [3], [0.0], [[0]]):
        with pytest.raises(ValueError):
            buf.windows(np.array(bad_idx), 2, G)
    for bad_gamma in (-0.1, 1.5):
        with pytest.raises(ValueError):
            buf.windows(np.array([0]), 2, bad_gamma)
    with pytest.raises(ValueError):
        buf.sample(0, 2, G)
    with pytest.raises(ValueError):
        buf.add(np.zeros(3), np.zeros(2), 0.0, np.zeros(3), False, False)  # wrong obs_dim
    with pytest.raises(ValueError):
        buf.add(ob(3), np.zeros(5), 0.0, ob(4), False, False)  # wrong act_dim
    with pytest.raises(ValueError):
        ReplayBuffer(capacity=0, obs_dim=2, act_dim=2)


# ---------------------------------------------------------------- reference implementations


def naive_window(added, capacity, i, n, gamma, cross=False):
    """Slow per-sample reference: (returns [n], discount [n], next_obs [n, obs_dim])."""
    stored = added[-capacity:]
    rets, discs, nxts = [], [], []
    for k in range(1, n + 1):
        ret, m = 0.0, 0
        while m < k and i + m < len(stored):
            _, r, nxt, term, trunc = stored[i + m]
            ret += gamma**m * r
            m += 1
            if term or (trunc and not cross):
                break
        _, _, nxt, term, _ = stored[i + m - 1]
        rets.append(ret)
        discs.append(0.0 if term else gamma**m)
        nxts.append(nxt)
    return np.array(rets), np.array(discs), np.stack(nxts)


@pytest.mark.parametrize("cross", [False, True])
@pytest.mark.parametrize("n", [1, 6])
def test_random_stream_matches_naive_reference(cross, n):
    rng = np.random.default_rng(3)
    buf = new_buf(capacity=23, cross_truncation=cross)
    specs = [(float(rng.normal()), bool(rng.random() < 0.1), bool(rng.random() < 0.15)) for _ in range(120)]
    added = []
    for chunk in (specs[:10], specs[10:60], specs[60:]):
        added += fill(buf, chunk, start=len(added))
        w = buf.windows(np.arange(len(buf)), n, 0.9)
        if n == 1:  # the one-step path equals the general one, field by field and bit for bit
            general = buf._windows(np.arange(len(buf)), 1, 0.9)
            for field in dataclasses.fields(w):
                a, b = getattr(w, field.name), getattr(general, field.name)
                assert a.dtype == b.dtype and a.shape == b.shape, field.name
                np.testing.assert_array_equal(a, b)
        for i in range(len(buf)):
            ret, disc, nxt = naive_window(added, 23, i, n, 0.9, cross)
            np.testing.assert_allclose(w.returns[i], ret, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(w.discount[i], disc, rtol=1e-6)
            np.testing.assert_array_equal(w.next_obs[i], nxt)


def test_matches_stable_baselines3_nstep_buffer():
    gym = pytest.importorskip("gymnasium")
    from stable_baselines3.common.buffers import NStepReplayBuffer

    capacity, obs_dim, act_dim = 64, 3, 2
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    rng = np.random.default_rng(4)
    ours = ReplayBuffer(capacity, obs_dim, act_dim, seed=0)
    theirs = {n: NStepReplayBuffer(capacity, obs_space, act_space, device="cpu", n_envs=1,
                                   handle_timeout_termination=True, n_steps=n, gamma=0.9)
              for n in (1, 3, 5)}
    obs = rng.normal(size=obs_dim).astype(np.float32)
    checkpoints, total = {40, 64, 65, 150, 300}, 0
    for _ in range(300):
        action = rng.uniform(-1, 1, act_dim).astype(np.float32)
        reward = float(rng.normal())
        nxt = rng.normal(size=obs_dim).astype(np.float32)
        term, trunc = bool(rng.random() < 0.08), bool(rng.random() < 0.08)
        ours.add(obs, action, reward, nxt, term, trunc)
        for sb3 in theirs.values():
            # SB3 convention (its VecEnv wrappers): TimeLimit.truncated = truncated and not terminated
            sb3.add(obs[None], nxt[None], action[None], np.array([reward]), np.array([term or trunc]),
                    [{"TimeLimit.truncated": trunc and not term}])
        obs = rng.normal(size=obs_dim).astype(np.float32) if (term or trunc) else nxt
        total += 1
        if total not in checkpoints:
            continue
        size = len(ours)
        # SB3 stores transition j at physical row j % capacity, in the same FIFO order as ours, and
        # treats its newest row (pos-1) as truncated, as our windows stop at the newest transition.
        # So every stored start index is comparable; none needs to be skipped.
        physical = (total - size + np.arange(size)) % capacity
        for n, sb3 in theirs.items():
            w = ours.windows(np.arange(size), n, 0.9)
            s = sb3._get_samples(physical)
            np.testing.assert_allclose(w.obs, s.observations.numpy())
            np.testing.assert_allclose(w.action, s.actions.numpy())
            np.testing.assert_allclose(w.returns[:, n - 1], s.rewards.numpy()[:, 0], rtol=1e-5, atol=1e-6)
            sb3_discount = (s.discounts.numpy() * (1 - s.dones.numpy()))[:, 0]
            np.testing.assert_allclose(w.discount[:, n - 1], sb3_discount, rtol=1e-6)
            np.testing.assert_allclose(w.next_obs[:, n - 1], s.next_observations.numpy())
