"""The fast path against a plain, obviously-correct implementation (issue 10, target 6).

``ReferenceUpdate`` below re-does one learner update with nothing but textbook PyTorch: the weights
copied out of the learner into plain tensors, networks as ``relu(h @ W + b)`` loops, one k-step
backup at a time, autograd ``backward()``, ``torch.optim.Adam`` (the default, non-fused
implementation) and the polyak step written as ``(1 − τ) θ⁻ + τ θ``. On the same batch, the same
weights and the same torch RNG stream (TD3 smoothing and SAC sampling draw in the same order and
shapes), the learner's targets, losses and parameters after each of two updates (TD3's first
update skips the actor) must agree to float32 tolerance.

Also here: the hand-written MLP forward/backward (:mod:`algorithms.fastmlp`) against autograd, the
ensemble's member views, acting without autograd, and the fused Adam's checkpoint round trip.
"""

import math

import numpy as np
import pytest
import torch

from algorithms.config import apply_overrides
from algorithms.ensemble import EnsembleMLP
from algorithms.fastmlp import mlp_forward, mlp_infer
from algorithms.learner import ActorCritic
from algorithms.optim import FusedAdam
from algorithms.registry import parse
from tests.test_learners import GAMMA, episodes, fill_buffer

OBS, ACT, B = 3, 2, 20


def plain_mlp(x, layers, out_act=None):
    """relu(h @ W + b) per layer; ``layers`` = [(W [in, out], b [out]), …]."""
    h = x
    for i, (w, b) in enumerate(layers):
        h = h @ w + b
        if i < len(layers) - 1 or out_act == "relu":
            h = torch.relu(h)
        elif out_act == "tanh":
            h = torch.tanh(h)
    return h


def leaf(t):
    return t.detach().clone().requires_grad_(True)


class ReferenceUpdate:
    """A plain copy of a learner's networks and optimisers, updated by the textbook equations."""

    def __init__(self, learner: ActorCritic):
        cfg = self.cfg = learner.cfg
        self.C, self.ks = cfg.critics, learner.backup.ks

        def critic_layers(ens):
            return [[(leaf(ens.params()[2 * i][c]), leaf(ens.params()[2 * i + 1][c].reshape(-1)))
                     for i in range(len(ens.sizes) - 1)] for c in range(ens.count)]

        self.q = critic_layers(learner.critics.nets)
        self.q_targ = critic_layers(learner.critics.targets)
        pol = learner.policy
        if cfg.policy == "deterministic":
            def layers(mlp):
                return [(leaf(mlp.params()[2 * i]), leaf(mlp.params()[2 * i + 1])) for i in range(len(mlp.sizes) - 1)]
            self.mu, self.mu_targ = layers(pol.actor.net), layers(pol.actor_target.net)
            actor_params = [p for wb in self.mu for p in wb]
        else:
            net = pol.actor.net  # one MLP whose output is [μ | log σ]
            self.pi = [(leaf(net.params()[2 * i]), leaf(net.params()[2 * i + 1])) for i in range(len(net.sizes) - 1)]
            self.log_alpha = leaf(pol.log_alpha)
            self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr)
            self.target_entropy = cfg.target_entropy * ACT
            actor_params = [p for wb in self.pi for p in wb]
        self.critic_opt = torch.optim.Adam([p for net in self.q for wb in net for p in wb], lr=cfg.critic_lr)
        self.actor_opt = torch.optim.Adam(actor_params, lr=cfg.actor_lr)
        self.updates = 0

    # -- networks ---------------------------------------------------------------------------
    def Q(self, nets, c, s, a):
        return plain_mlp(torch.cat([s, a], -1), nets[c]).squeeze(-1)

    def sac_sample(self, s):
        """a ~ π(·|s) squashed, with log π(a|s) from torch.distributions (Haarnoja et al., appendix C)."""
        out = plain_mlp(s, self.pi)
        mu, log_std = out[:, :ACT], out[:, ACT:].clamp(-20.0, 2.0)
        u = mu + log_std.exp() * torch.randn(mu.shape)
        logp = torch.distributions.Normal(mu, log_std.exp()).log_prob(u).sum(-1)
        return torch.tanh(u), logp - torch.log(1 - torch.tanh(u) ** 2).sum(-1)

    def value(self, s_next_BKO):
        """V'(s') [B, K] for every bootstrap state, drawing noise for all B·K states at once."""
        Bk, K = s_next_BKO.shape[0], s_next_BKO.shape[1]
        s = s_next_BKO.reshape(Bk * K, -1)
        if self.cfg.policy == "deterministic":
            a = plain_mlp(s, self.mu_targ, "tanh")
            if self.cfg.target_smoothing:
                eps = (torch.randn(a.shape) * self.cfg.target_noise).clamp(-self.cfg.target_noise_clip,
                                                                           self.cfg.target_noise_clip)
                a = (a + eps).clamp(-1.0, 1.0)
            v = torch.stack([self.Q(self.q_targ, c, s, a) for c in range(self.C)]).min(0).values
        else:
            a, logp = self.sac_sample(s)
            v = torch.stack([self.Q(self.q_targ, c, s, a) for c in range(self.C)]).min(0).values
            v = v - self.log_alpha.detach().exp() * logp
        return v.reshape(Bk, K)

    # -- the update -------------------------------------------------------------------------
    def update(self, batch):
        t = {k: torch.from_numpy(np.asarray(getattr(batch, k), dtype=np.float32))
             for k in ("obs", "action", "returns", "discount", "next_obs")}
        s, a = t["obs"], t["action"]
        cols = [k - 1 for k in self.ks]
        with torch.no_grad():
            v = self.value(t["next_obs"][:, cols])
            q_hat = torch.stack([t["returns"][:, j] + t["discount"][:, j] * v[:, i] for i, j in enumerate(cols)], 1)
            target = q_hat.min(1).values if self.cfg.mixture == "min" else q_hat.mean(1)
        critic_loss = sum(((self.Q(self.q, c, s, a) - target) ** 2).mean() for c in range(self.C))
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        out = {"q_hat": q_hat, "target": target, "critic_loss": critic_loss.item(), "actor_loss": None}
        if self.updates % self.cfg.policy_delay == 0:
            if self.cfg.policy == "deterministic":
                actor_loss = -self.Q(self.q, 0, s, plain_mlp(s, self.mu, "tanh")).mean()
            else:
                act, logp = self.sac_sample(s)
                q = torch.stack([self.Q(self.q, c, s, act) for c in range(self.C)]).min(0).values
                actor_loss = (self.log_alpha.detach().exp() * logp - q).mean()
            self.actor_opt.zero_grad()
            actor_loss.backward()  # also fills critic grads; the critic optimiser zeroes them next time
            self.actor_opt.step()
            if self.cfg.policy == "gaussian":
                alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
                self.alpha_opt.zero_grad()
                alpha_loss.backward()
                self.alpha_opt.step()
            out["actor_loss"] = actor_loss.item()
            with torch.no_grad():
                pairs = [(p, tp) for net, tnet in zip(self.q, self.q_targ) for wb, twb in zip(net, tnet)
                         for p, tp in zip(wb, twb)]
                if self.cfg.policy == "deterministic":
                    pairs += [(p, tp) for wb, twb in zip(self.mu, self.mu_targ) for p, tp in zip(wb, twb)]
                for p, tp in pairs:
                    tp.copy_((1 - self.cfg.tau) * tp + self.cfg.tau * p)
        return out


def fast_params(learner):
    """The learner's parameters in the reference's layout: {name: tensor}."""
    out = {}
    for name, ens in (("q", learner.critics.nets), ("q_targ", learner.critics.targets)):
        for c in range(ens.count):
            for i in range(len(ens.sizes) - 1):
                out[f"{name}{c}.w{i}"] = ens.params()[2 * i][c]
                out[f"{name}{c}.b{i}"] = ens.params()[2 * i + 1][c].reshape(-1)
    pol = learner.policy
    if learner.cfg.policy == "deterministic":
        for name, mlp in (("mu", pol.actor.net), ("mu_targ", pol.actor_target.net)):
            for i in range(len(mlp.sizes) - 1):
                out[f"{name}.w{i}"], out[f"{name}.b{i}"] = mlp.params()[2 * i], mlp.params()[2 * i + 1]
    else:
        net = pol.actor.net
        for i in range(len(net.sizes) - 1):
            out[f"pi.w{i}"], out[f"pi.b{i}"] = net.params()[2 * i], net.params()[2 * i + 1]
        out["log_alpha"] = pol.log_alpha
    return {k: v.detach().clone() for k, v in out.items()}


def ref_params(ref):
    out = {}
    for name, nets in (("q", ref.q), ("q_targ", ref.q_targ)):
        for c, net in enumerate(nets):
            for i, (w, b) in enumerate(net):
                out[f"{name}{c}.w{i}"], out[f"{name}{c}.b{i}"] = w, b
    if ref.cfg.policy == "deterministic":
        for name, layers in (("mu", ref.mu), ("mu_targ", ref.mu_targ)):
            for i, (w, b) in enumerate(layers):
                out[f"{name}.w{i}"], out[f"{name}.b{i}"] = w, b
    else:
        for i, (w, b) in enumerate(ref.pi):
            out[f"pi.w{i}"], out[f"pi.b{i}"] = w, b
        out["log_alpha"] = ref.log_alpha
    return {k: v.detach().clone() for k, v in out.items()}


def assert_updates_match(learner, ref, buf, updates: int, label: str, same_keys: bool = False) -> None:
    """``updates`` updates of the learner and of its reference on the same batches and torch seeds: losses,
    targets, backups and every parameter afterwards equal to float32 tolerance."""
    for update in range(updates):
        batch = buf.sample(B, learner.cfg.n, GAMMA)
        torch.manual_seed(10 + update)
        stats = learner.update(batch)
        torch.manual_seed(10 + update)
        expected = ref.update(batch)
        assert stats.critic_loss == pytest.approx(expected["critic_loss"], rel=1e-5, abs=1e-6)
        assert stats.target_mean == pytest.approx(float(expected["target"].mean()), rel=1e-5, abs=1e-6)
        for i, k in enumerate(learner.backup.ks):
            assert stats.backups[k] == pytest.approx(float(expected["q_hat"][:, i].mean()), rel=1e-5, abs=1e-6)
        assert (stats.actor_loss is None) == (expected["actor_loss"] is None)
        if expected["actor_loss"] is not None:
            assert stats.actor_loss == pytest.approx(expected["actor_loss"], rel=1e-5, abs=1e-6)
        got, want = fast_params(learner), ref_params(ref)
        if same_keys:
            assert got.keys() == want.keys()
        for name in want:
            torch.testing.assert_close(got[name], want[name], rtol=1e-5, atol=1e-6, msg=f"{label} {name}")


@pytest.mark.parametrize("algo_id", ["ddpg", "mddpg-3", "mmddpg-4-avg", "mmddpg-4-min", "mmddpg-4-avg1",
                                     "td3", "sac", "sac-3-avg"])
def test_fast_update_equals_reference(algo_id):
    cfg = apply_overrides(parse(algo_id).config(), {"hidden": "16,16", "gamma": str(GAMMA)})
    torch.manual_seed(0)
    learner = ActorCritic(cfg, OBS, ACT)
    ref = ReferenceUpdate(learner)
    buf = fill_buffer(episodes(seed=1))  # windows cut by a termination, a truncation and the newest step
    assert_updates_match(learner, ref, buf, 2, algo_id, same_keys=True)
    assert learner.updates == 2


def test_fast_backups_equal_reference_per_sample():
    """Per-sample targets (not only their means), for a mixture with a termination in the batch."""
    cfg = apply_overrides(parse("mmddpg-4-avg").config(), {"hidden": "16,16", "gamma": str(GAMMA)})
    torch.manual_seed(1)
    learner = ActorCritic(cfg, OBS, ACT)
    ref = ReferenceUpdate(learner)
    buf = fill_buffer(episodes(seed=2))
    batch = buf.windows(np.arange(len(buf)), 4, GAMMA)
    q_hat_BK, target_B = learner.compute_targets(batch)
    expected = ref.update(batch)
    torch.testing.assert_close(q_hat_BK, expected["q_hat"], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(target_B, expected["target"], rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------- the hand-written MLP


@pytest.mark.parametrize("count", [None, 1, 2])
@pytest.mark.parametrize("out_act", [None, "tanh", "relu"])
@pytest.mark.parametrize("grad_of", ["all", "input only"])
def test_mlp_forward_backward_equal_autograd(count, out_act, grad_of):
    gen = torch.Generator().manual_seed(0)
    sizes = [7, 5, 4, 3]
    lead = () if count is None else (count,)
    params = []
    for i in range(len(sizes) - 1):
        params += [torch.randn(*lead, sizes[i], sizes[i + 1], generator=gen),
                   torch.randn(*lead, *((1,) if count else ()), sizes[i + 1], generator=gen)]
    x = torch.randn(6, 7, generator=gen)
    x = x if count is None else x.expand(count, 6, 7)
    fast_p = [p.clone().requires_grad_(grad_of == "all") for p in params]
    ref_p = [p.clone().requires_grad_(grad_of == "all") for p in params]
    fast_x, ref_x = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    y = mlp_forward(fast_x, fast_p, out_act)
    y_ref = plain_mlp(ref_x, list(zip(ref_p[0::2], ref_p[1::2])), out_act)
    torch.testing.assert_close(y, y_ref)
    g = torch.randn(y.shape, generator=gen)
    wrt = [fast_x] + (fast_p if grad_of == "all" else [])
    wrt_ref = [ref_x] + (ref_p if grad_of == "all" else [])
    for a, b in zip(torch.autograd.grad(y, wrt, g), torch.autograd.grad(y_ref, wrt_ref, g)):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_ensemble_members_and_hooks():
    ens = EnsembleMLP([4, 8, 1], count=2)
    x = torch.randn(5, 4)
    y = ens(x)
    assert y.shape == (2, 5, 1) and len(ens) == 2 and len(list(ens)) == 2
    for c, member in enumerate(ens):
        torch.testing.assert_close(member(x), y[c])
    seen = []
    handle = ens[1].register_forward_hook(lambda m, args, out: seen.append((args[0].shape, out.shape)))
    torch.testing.assert_close(ens(x), y)  # hooks see the member's slice, the result is unchanged
    handle.remove()
    assert seen == [((5, 4), (5, 1))]
    assert set(ens.state_dict()) == {"w0", "b0", "w1", "b1"}


def test_squashed_gaussian_head_equals_autograd():
    """The SAC head's hand-written backward against autograd on the textbook formula, with some
    log σ outside the clamp (zero gradient there)."""
    from algorithms.fastmlp import squashed_gaussian

    gen = torch.Generator().manual_seed(0)
    out = torch.randn(9, 2 * ACT, generator=gen)
    eps = torch.randn(9, ACT, generator=gen)
    x1, x2 = out.clone().requires_grad_(True), out.clone().requires_grad_(True)
    a, logp = squashed_gaussian(x1, eps, -0.5, 0.5)
    mu, log_std = x2[:, :ACT], x2[:, ACT:].clamp(-0.5, 0.5)
    u = mu + log_std.exp() * eps
    a_ref = torch.tanh(u)
    logp_ref = (torch.distributions.Normal(mu, log_std.exp()).log_prob(u) - torch.log(1 - a_ref**2)).sum(-1)
    torch.testing.assert_close(a, a_ref)
    torch.testing.assert_close(logp, logp_ref, rtol=1e-4, atol=1e-4)
    assert ((x2[:, ACT:] < -0.5) | (x2[:, ACT:] > 0.5)).any()
    ga, gl = torch.randn(9, ACT, generator=gen), torch.randn(9, generator=gen)
    (g1,) = torch.autograd.grad((a * ga).sum() + (logp * gl).sum(), x1)
    (g2,) = torch.autograd.grad((a_ref * ga).sum() + (logp_ref * gl).sum(), x2)
    torch.testing.assert_close(g1, g2, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("algo_id", ["ddpg", "td3"])
def test_acting_equals_the_actor(algo_id):
    cfg = apply_overrides(parse(algo_id).config(), {"hidden": "16,16"})
    learner = ActorCritic(cfg, OBS, ACT)
    obs = np.random.default_rng(0).standard_normal(OBS).astype(np.float32)
    with torch.no_grad():
        expected = learner.policy.actor(torch.from_numpy(obs)[None])[0].numpy()
    np.testing.assert_allclose(learner.act(obs), expected, rtol=1e-6, atol=1e-6)
    params = [p.detach() for p in learner.policy.actor.net.params()]
    assert not mlp_infer(torch.from_numpy(obs)[None], params, "tanh").requires_grad
    # the numpy views follow the weights: after an optimiser step and after a checkpoint load
    state = {k: v.clone() for k, v in learner.policy.actor.state_dict().items()}
    learner.policy.opt.step([torch.ones_like(p) for p in learner.policy.actor.parameters()])
    with torch.no_grad():
        moved = learner.policy.actor(torch.from_numpy(obs)[None])[0].numpy()
    assert np.abs(moved - expected).max() > 1e-4
    np.testing.assert_allclose(learner.act(obs), moved, rtol=1e-6, atol=1e-6)
    learner.policy.actor.load_state_dict(state)
    np.testing.assert_allclose(learner.act(obs.astype(np.float64)), expected, rtol=1e-6, atol=1e-6)
    assert learner.act(obs.astype(np.float64)).dtype == np.float32
    # exploration: clip(μ(s) + σ ε, −1, 1) with ε from the rng it is given
    noisy = learner.explore(obs, np.random.default_rng(3))
    eps = np.random.default_rng(3).standard_normal(ACT).astype(np.float32)
    np.testing.assert_allclose(noisy, np.clip(expected + cfg.act_noise * eps, -1, 1), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("algo_id", ["ddpg", "sac"])
def test_acting_of_a_copied_learner_follows_the_copy(algo_id):
    import copy

    learner = ActorCritic(apply_overrides(parse(algo_id).config(), {"hidden": "8,8"}), OBS, ACT)
    twin = copy.deepcopy(learner)
    with torch.no_grad():
        for p in twin.policy.actor.parameters():
            p.add_(0.3)
    obs = np.ones(OBS, dtype=np.float32)
    batch = twin.policy.act(torch.from_numpy(obs)[None])[0].numpy()
    np.testing.assert_allclose(twin.act(obs), batch, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(twin.act(obs[None]), batch, rtol=1e-5, atol=1e-6)  # any shape of one observation
    assert np.abs(learner.act(obs) - batch).max() > 1e-3


def test_sac_acting_equals_the_policy():
    cfg = apply_overrides(parse("sac").config(), {"hidden": "16,16"})
    learner = ActorCritic(cfg, OBS, ACT)
    obs = np.random.default_rng(0).standard_normal(OBS).astype(np.float32)
    with torch.no_grad():
        out = learner.policy.actor.net(torch.from_numpy(obs)[None])[0]
        det, _ = learner.policy.actor(torch.from_numpy(obs)[None], deterministic=True)
    np.testing.assert_allclose(learner.act(obs), det[0].numpy(), rtol=1e-6, atol=1e-6)
    eps = torch.from_numpy(np.random.default_rng(5).standard_normal(ACT).astype(np.float32))
    log_std = out[ACT:].clamp(-20.0, 2.0)
    expected = torch.tanh(out[:ACT] + log_std.exp() * eps).numpy()
    np.testing.assert_allclose(learner.explore(obs, np.random.default_rng(5)), expected, rtol=1e-5, atol=1e-6)


def test_fused_adam_matches_torch_adam_and_round_trips():
    gen = torch.Generator().manual_seed(0)
    p_fast, p_ref = torch.randn(5, 3, generator=gen), None
    p_ref = p_fast.clone().requires_grad_(True)
    opt_fast, opt_ref = FusedAdam([p_fast], lr=1e-2), torch.optim.Adam([p_ref], lr=1e-2)
    grads = [torch.randn(5, 3, generator=gen) for _ in range(4)]
    for g in grads[:2]:
        opt_fast.step([g])
        p_ref.grad = g.clone()
        opt_ref.step()
    torch.testing.assert_close(p_fast, p_ref.detach())
    state = opt_fast.state_dict()
    resumed_p = p_fast.clone()
    resumed = FusedAdam([resumed_p], lr=1.0)
    resumed.load_state_dict(state)
    assert resumed.steps == 2 and resumed.lr == pytest.approx(1e-2)
    for g in grads[2:]:
        opt_fast.step([g])
        resumed.step([g])
    assert torch.equal(resumed_p, p_fast)
    assert math.isfinite(float(p_fast.sum()))


def test_exploration_is_clipped_to_the_action_bounds():
    """clip(μ(s) + σ ε, −1, 1) by hand: μ = (0.9, −0.5) (zero weights, output bias atanh μ), σ = 0.5."""
    cfg = apply_overrides(parse("ddpg").config(), {"hidden": "8,8", "act_noise": "0.5"})
    learner = ActorCritic(cfg, OBS, ACT)
    net = learner.policy.actor.net
    with torch.no_grad():
        for p in net.params():
            p.zero_()
        net.params()[-1].copy_(torch.atanh(torch.tensor([0.9, -0.5])))

    class FixedNoise:
        def __init__(self, *draws):
            self.draws = list(draws)

        def standard_normal(self, shape):
            return np.array(self.draws.pop(0), dtype=np.float64).reshape(shape)

    rng, obs = FixedNoise([1.0, -2.0], [-1.0, 0.4]), np.ones(OBS, dtype=np.float32)
    assert learner.explore(obs, rng).tolist() == [1.0, -1.0]  # 1.4 and −1.5, clipped
    np.testing.assert_allclose(learner.explore(obs, rng), [0.4, -0.3], rtol=1e-6, atol=1e-6)
