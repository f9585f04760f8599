"""REDQ and TQC on the critic-set axis (issue 12): N critics with a target reduction.

Tier 1: hand-computed targets (REDQ's random-subset min with a known subset, TQC's sorted pooled
atoms with the top d·N dropped, per-atom k-step mixtures), the quantile Huber loss against its
direct formula, the reductions that must coincide with SAC (N = M = 2; one quantile, d = 0), and
whole updates against a plain textbook reference (as ``tests/test_fastpath.py`` does for the others).
Tier 3: REDQ's subset stream is the learner's own (diagnostics never move it) and survives a resume.
Smoke runs of every new id are in ``tests/test_learners.py`` (they are in ``listing()``).
"""

import copy
import dataclasses
import io

import numpy as np
import pytest
import torch

from algorithms.config import Config, ConfigError, apply_overrides
from algorithms.learner import ActorCritic
from algorithms.networks import CriticSet
from algorithms.quantiles import quantile_huber_loss
from algorithms.registry import name_for, parse
from algorithms.trainer import Trainer
from tests.test_fastpath import ReferenceUpdate, assert_updates_match, plain_mlp
from tests.test_learners import GAMMA, episodes, fill_buffer, hand_window

OBS, ACT, B = 3, 2, 20


def learner_for(algo_id, seed=0, **overrides):
    cfg = apply_overrides(parse(algo_id).config(), {"hidden": "16,16", "gamma": str(GAMMA), **overrides})
    torch.manual_seed(seed)
    return ActorCritic(cfg, OBS, ACT)


def set_constant_outputs(ens, values):
    """Make network c of ``ens`` output the constants ``values[c]`` ([Q] or a scalar) for every input."""
    last = len(ens.sizes) - 2
    with torch.no_grad():
        getattr(ens, f"w{last}").zero_()
        getattr(ens, f"b{last}").copy_(torch.as_tensor(values, dtype=torch.float32).reshape(ens.count, 1, -1))


# ---------------------------------------------------------------- tier 1: by hand


def test_redq_subset_min_hand_computed():
    """Target critics output the constants 5, 1, 3, 2; with the learner's generator in a known state the
    subset is known, and every target is R^(1) + γ^m · min over that subset of those constants."""
    learner = learner_for("ddpg+critics=4+critic_target=subset-min", target_subset="2")
    consts = torch.tensor([5.0, 1.0, 3.0, 2.0])
    set_constant_outputs(learner.critics.targets, consts)
    trans = episodes(seed=3)
    batch = fill_buffer(trans).windows(np.arange(len(trans)), 1, GAMMA)
    learner.rng.manual_seed(1234)
    subset = torch.randperm(4, generator=torch.Generator().manual_seed(1234))[:2].tolist()
    _, target = learner.compute_targets(batch)
    for t in range(len(trans)):
        ret, disc, _ = hand_window(trans, t, 1)
        assert float(target[t]) == pytest.approx(ret + disc * float(consts[subset].min()), abs=1e-5)
    # a fresh subset each update: over 40 updates every critic is drawn, and the draws are not all equal
    seen = set()
    for _ in range(40):
        _, target = learner.compute_targets(batch)
        seen.add(round(float(target[-1] - trans[-1]["r"]) / GAMMA, 4))  # the newest step: bootstrap kept
    assert seen == {1.0, 2.0, 3.0}  # the min over 2 of {5, 1, 3, 2} is never 5


def test_tqc_truncation_hand_computed():
    """Pooled atoms sorted, the top d·N dropped: critics [3, -1, 7] and [0, 5, 2], d = 1 -> [-1, 0, 2, 3]."""
    critics = CriticSet(OBS, ACT, (8,), 2, quantiles=3, target_rule="truncated", drop=1)
    set_constant_outputs(critics.targets, [[3.0, -1.0, 7.0], [0.0, 5.0, 2.0]])
    s, a = torch.randn(4, OBS), torch.rand(4, ACT)
    atoms = critics.bootstrap(s, a)
    assert atoms.shape == (4, 4)
    assert torch.equal(atoms, torch.tensor([[-1.0, 0.0, 2.0, 3.0]]).expand(4, 4))


@pytest.mark.parametrize("mixture", ["fixed", "avg", "min"])
def test_quantile_targets_through_the_kstep_machinery(mixture):
    """Q̂^(k) atoms = R^(k) + γ^m atoms(s_{t+m}) per atom; the mixture is taken atom by atom."""
    algo = {"fixed": "mddpg-3", "avg": "mmddpg-3-avg", "min": "mmddpg-3-min"}[mixture]
    learner = learner_for(f"{algo}+critics=2+quantiles=3+critic_target=truncated", drop_quantiles="1")
    set_constant_outputs(learner.critics.targets, [[3.0, -1.0, 7.0], [0.0, 5.0, 2.0]])
    kept = np.array([-1.0, 0.0, 2.0, 3.0])
    trans = episodes(seed=4)
    batch = fill_buffer(trans).windows(np.arange(len(trans)), 3, GAMMA)
    q_hat_BK, target_BJ = learner.compute_targets(batch)
    ks = learner.backup.ks
    assert q_hat_BK.shape == (len(trans), len(ks)) and target_BJ.shape == (len(trans), 4)
    for t in range(len(trans)):
        per_k = np.array([[ret + disc * x for x in kept] for ret, disc, _ in (hand_window(trans, t, k) for k in ks)])
        # min: the atoms of the backup with the smallest mean (BackupRule.combine), not an atom-wise min
        want = per_k.mean(0) if mixture != "min" else per_k[per_k.mean(1).argmin()]
        np.testing.assert_allclose(target_BJ[t].numpy(), want, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(q_hat_BK[t].numpy(), per_k.mean(1), rtol=1e-5, atol=1e-5)


def direct_quantile_huber(z, y, kappa=1.0):
    """Σ_c 1/(BQJ) Σ_{b,q,j} |τ_q − 1{δ<0}| H_κ(δ), δ = y_bj − z_cbq, by loops over plain floats."""
    C, Bz, Q = z.shape
    J = y.shape[1]
    total = 0.0
    for c in range(C):
        s = 0.0
        for b in range(Bz):
            for q in range(Q):
                tau = (q + 0.5) / Q
                for j in range(J):
                    d = float(y[b, j] - z[c, b, q])
                    h = 0.5 * d * d if abs(d) <= kappa else kappa * (abs(d) - 0.5 * kappa)
                    s += abs(tau - (d < 0)) * h
        total += s / (Bz * Q * J)
    return total


@pytest.mark.parametrize("kappa", [1.0, 0.3])
def test_quantile_huber_loss_equals_the_direct_formula(kappa):
    gen = torch.Generator().manual_seed(0)
    z = (2 * torch.randn(3, 4, 5, generator=gen)).requires_grad_(True)
    y = 2 * torch.randn(4, 7, generator=gen)
    loss = quantile_huber_loss(z, y, kappa)
    assert loss.item() == pytest.approx(direct_quantile_huber(z.detach(), y, kappa), rel=1e-5)
    # gradient against autograd on the textbook expression
    z2 = z.detach().clone().requires_grad_(True)
    tau = (torch.arange(5) + 0.5) / 5
    delta = y[None, :, None, :] - z2[..., None]
    huber = torch.where(delta.abs() <= kappa, 0.5 * delta**2, kappa * (delta.abs() - 0.5 * kappa))
    ref = ((tau[:, None] - (delta.detach() < 0).float()).abs() * huber).mean(dim=(1, 2, 3)).sum()
    (g,) = torch.autograd.grad(loss, z)
    (g_ref,) = torch.autograd.grad(ref, z2)
    torch.testing.assert_close(g, g_ref, rtol=1e-5, atol=1e-7)


def test_quantile_huber_loss_equals_sb3_contrib():
    """sb3-contrib's TQC loss averages over critics too: ours / C (its layout is [B, C, Q])."""
    utils = pytest.importorskip("sb3_contrib.common.utils")
    gen = torch.Generator().manual_seed(1)
    z, y = torch.randn(5, 6, 25, generator=gen), torch.randn(6, 115, generator=gen)
    theirs = utils.quantile_huber_loss(z.permute(1, 0, 2), y[:, None, :], sum_over_quantiles=False)
    assert float(quantile_huber_loss(z, y)) / 5 == pytest.approx(float(theirs), rel=1e-5)


def copy_weights(src: ActorCritic, dst: ActorCritic) -> None:
    dst.critics.load_state_dict(src.critics.state_dict())
    dst.policy.load_state_dict(src.policy.state_dict())


def test_redq_with_n2_m2_is_sacs_target():
    sac = learner_for("sac")
    redq = learner_for("redq+critics=2", target_subset="2")
    copy_weights(sac, redq)
    batch = fill_buffer(episodes(seed=5)).sample(B, 1, GAMMA)
    torch.manual_seed(3)
    q_sac, t_sac = sac.compute_targets(batch)
    torch.manual_seed(3)
    q_redq, t_redq = redq.compute_targets(batch)
    torch.testing.assert_close(t_redq, t_sac, rtol=0, atol=0)
    torch.testing.assert_close(q_redq, q_sac, rtol=0, atol=0)


def test_tqc_with_one_quantile_and_no_drop_is_a_mean_critic_sac_target():
    mean_sac = learner_for("sac+critics=5+critic_target=mean")
    tqc = learner_for("tqc", quantiles="1", drop_quantiles="0")
    copy_weights(mean_sac, tqc)
    batch = fill_buffer(episodes(seed=6)).sample(B, 1, GAMMA)
    torch.manual_seed(4)
    _, t_sac = mean_sac.compute_targets(batch)
    torch.manual_seed(4)
    q_tqc, atoms = tqc.compute_targets(batch)
    assert atoms.shape == (B, 5)
    torch.testing.assert_close(atoms.mean(dim=1), t_sac, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(q_tqc[:, 0], t_sac, rtol=1e-6, atol=1e-6)


# ---------------------------------------------------------------- whole updates against a plain reference


class EnsembleReference(ReferenceUpdate):
    """:class:`ReferenceUpdate` for the SAC-based ensembles: REDQ's subset min (the subset drawn from a
    copy of the learner's generator), TQC's truncated atoms with the textbook quantile Huber loss, the
    actor on the mean of all critics and targets moved every ``sync_every`` updates."""

    def __init__(self, learner):
        super().__init__(learner)
        self.gen = torch.Generator()
        self.gen.set_state(learner.rng.get_state())

    def Z(self, nets, c, s, a):
        return plain_mlp(torch.cat([s, a], -1), nets[c])  # [B, Q]

    def value(self, s_next_BKO):
        cfg, C = self.cfg, self.C
        Bk, K = s_next_BKO.shape[:2]
        s = s_next_BKO.reshape(Bk * K, -1)
        a, logp = self.sac_sample(s)
        alpha = self.log_alpha.detach().exp()
        if cfg.critic_target == "subset-min":
            subset = torch.randperm(C, generator=self.gen)[: cfg.target_subset].tolist()
            v = torch.stack([self.Q(self.q_targ, c, s, a) for c in subset]).min(0).values
            return (v - alpha * logp).reshape(Bk, K)
        atoms = torch.cat([self.Z(self.q_targ, c, s, a) for c in range(C)], dim=1).sort(dim=1).values
        atoms = atoms[:, : atoms.shape[1] - cfg.drop_quantiles * C] - alpha * logp[:, None]
        return atoms.reshape(Bk, K, -1)

    def update(self, batch):
        cfg = self.cfg
        t = {k: torch.from_numpy(np.asarray(getattr(batch, k), dtype=np.float32))
             for k in ("obs", "action", "returns", "discount", "next_obs")}
        s, a = t["obs"], t["action"]
        cols = [k - 1 for k in self.ks]
        with torch.no_grad():
            v = self.value(t["next_obs"][:, cols])
            if v.dim() == 2:
                q_hat = torch.stack([t["returns"][:, j] + t["discount"][:, j] * v[:, i] for i, j in enumerate(cols)], 1)
            else:
                q_hat = torch.stack([t["returns"][:, j, None] + t["discount"][:, j, None] * v[:, i]
                                     for i, j in enumerate(cols)], 1)
            if cfg.mixture != "min":
                target = q_hat.mean(1)
            elif q_hat.dim() == 2:
                target = q_hat.min(1).values
            else:  # atoms: per sample, the backup whose atoms have the smallest mean
                target = torch.stack([q_hat[b, q_hat[b].mean(-1).argmin()] for b in range(len(q_hat))])
        actor_now = (self.updates + 1) % cfg.policy_delay == 0
        out = {"actor_loss": None}
        if actor_now and cfg.actor_step_first:  # REDQ's order: the actor on the critics before their step
            out["actor_loss"] = self.actor_update(s)
        if cfg.quantiles:
            tau = (torch.arange(cfg.quantiles) + 0.5) / cfg.quantiles
            critic_loss = 0.0
            for c in range(self.C):
                delta = target[:, None, :] - self.Z(self.q, c, s, a)[:, :, None]  # [B, Q, J]
                huber = torch.where(delta.abs() <= 1, 0.5 * delta**2, delta.abs() - 0.5)
                critic_loss = critic_loss + ((tau[:, None] - (delta.detach() < 0).float()).abs() * huber).mean()
        else:
            critic_loss = sum(((self.Q(self.q, c, s, a) - target) ** 2).mean() for c in range(self.C))
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        out.update({"q_hat": q_hat if q_hat.dim() == 2 else q_hat.mean(-1), "target": target,
                    "critic_loss": critic_loss.item()})
        if actor_now and not cfg.actor_step_first:
            out["actor_loss"] = self.actor_update(s)
        if self.updates % cfg.sync_every == 0 if cfg.sync_every else self.updates % cfg.policy_delay == 0:
            with torch.no_grad():
                for net, tnet in zip(self.q, self.q_targ):
                    for wb, twb in zip(net, tnet):
                        for p, tp in zip(wb, twb):
                            tp.copy_((1 - cfg.tau) * tp + cfg.tau * p)
        return out

    def actor_update(self, s):
        """One actor step on the mean of all critics' Q, then one temperature step; the actor loss."""
        act, logp = self.sac_sample(s)
        q = torch.stack([self.Z(self.q, c, s, act).mean(-1) for c in range(self.C)]).mean(0)
        actor_loss = (self.log_alpha.detach().exp() * logp - q).mean()
        self.actor_opt.zero_grad()
        actor_loss.backward()
        self.actor_opt.step()
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        return actor_loss.item()


@pytest.mark.parametrize("algo_id, overrides", [
    ("redq", {"critics": "4", "policy_delay": "2"}),                 # actor every 2nd update, targets every update
    ("redq-3-avg", {"critics": "5", "target_subset": "3", "policy_delay": "2"}),
    ("tqc", {"critics": "3", "quantiles": "5", "drop_quantiles": "2"}),
    ("tqc-3-min", {"critics": "2", "quantiles": "4", "drop_quantiles": "1"}),
    # REDQ's reference order (redq-paper): the actor steps on the critics before this update's critic step
    ("redq", {"critics": "4", "policy_delay": "2", "actor_step_first": "true", "alpha": "1.0"}),
    ("tqc", {"critics": "3", "quantiles": "5", "drop_quantiles": "2", "critic_hidden": "8,8,8"}),  # tqc-paper's
])
def test_ensemble_update_equals_reference(algo_id, overrides):
    learner = learner_for(algo_id, **overrides)
    with torch.no_grad():  # targets away from the online critics, so using the wrong ones shows
        gen = torch.Generator().manual_seed(9)
        for p in learner.critics.targets.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=gen))
    ref = EnsembleReference(learner)
    buf = fill_buffer(episodes(seed=1))
    assert_updates_match(learner, ref, buf, 3, algo_id)


def test_quantile_q_values_are_critic_ones_mean():
    learner = learner_for("tqc", quantiles="3")
    set_constant_outputs(learner.critics.nets, [[1.0, 2.0, 6.0]] + [[50.0, 50.0, 50.0]] * 4)
    q = learner.q_values(np.zeros((2, OBS), np.float32), np.zeros((2, ACT), np.float32))
    np.testing.assert_allclose(q, [3.0, 3.0])


# ---------------------------------------------------------------- configs and names


def test_new_fields_keep_old_configs_and_names():
    """A stored config from before these fields (no critic_target, quantiles, …) reads back as the same
    algorithm with the same name."""
    for algo in ("ddpg", "td3", "sac", "mmddpg-8-avg", "sac-8-avg"):
        old = parse(algo).config().to_dict()
        for key in ("critic_target", "target_subset", "quantiles", "drop_quantiles", "actor_critic_reduction",
                    "sync_every"):
            old.pop(key)
        assert name_for(Config.from_dict(old)) == algo


@pytest.mark.parametrize("changes, message", [
    ({"critic_target": "subset-min", "target_subset": 3}, "target_subset"),
    ({"quantiles": 5}, "truncated"),
    ({"critic_target": "truncated"}, "truncated"),
    ({"critic_target": "truncated", "quantiles": 2, "drop_quantiles": 2}, "drop_quantiles"),
    ({"critic_target": "median"}, "critic_target must be one of"),
    ({"actor_critic_reduction": "max"}, "actor_critic_reduction"),
])
def test_inconsistent_critic_sets_are_refused(changes, message):
    with pytest.raises(ConfigError, match=message):
        dataclasses.replace(parse("sac").config(), **changes).validate()


def test_presets():
    redq, tqc = parse("redq").config(), parse("tqc").config()
    assert (redq.critics, redq.target_subset, redq.critic_target, redq.updates_per_step) == (10, 2, "subset-min", 20)
    assert (redq.policy_delay, redq.sync_every, redq.actor_critic_reduction) == (20, 1, "mean")
    assert (tqc.critics, tqc.quantiles, tqc.drop_quantiles, tqc.critic_target) == (5, 25, 2, "truncated")
    assert tqc.hidden == redq.hidden == (300, 300)
    assert parse("redq-5-avg").config().n == 5 and parse("tqc-8-avg").config().mixture == "avg"
    # REDQ's remedy fields on SAC name REDQ (G = 20 is a setting of the preset, not an axis)
    assert parse("sac+critics=10+critic_target=subset-min+actor_critic_reduction=mean+policy_delay=20"
                 "+sync_every=1").id == "redq"
    assert parse("redq+critic_target=min").id == "redq+critic_target=min"


# ---------------------------------------------------------------- tier 3: REDQ's stream

SMALL = ["total_steps=400", "start_steps=100", "update_after=100", "update_every=50", "eval_every=200",
         "eval_episodes=1", "batch_size=16", "hidden=16,16", "diag_every=20", "critics=4",
         "updates_per_step=2", "policy_delay=2"]


def redq_trainer(*extra):
    return Trainer(apply_overrides(parse("redq").config(), SMALL + list(extra)), "Pendulum-v1")


def without_sps(rows, drop_diag=False):
    return [{k: v for k, v in r.items() if k != "sps" and not (drop_diag and k.startswith("diag_"))} for r in rows]


def test_redq_diagnostics_do_not_move_the_subset_stream():
    learner = learner_for("redq", critics="4")
    state = learner.rng.get_state()
    learner.backups(fill_buffer(episodes()).sample(B, 1, GAMMA), (1,))
    assert torch.equal(learner.rng.get_state(), state)
    rows = []
    for extra in ((), ("diag_every=0",)):  # one after the other: a Trainer seeds torch's global stream
        trainer = redq_trainer(*extra)
        rows.append(trainer.train())
        trainer.close()
    assert any(k.startswith("diag_") for k in rows[0][0])
    assert without_sps(rows[0], drop_diag=True) == without_sps(rows[1], drop_diag=True)


def test_redq_resume_is_exact_and_needs_the_saved_stream():
    straight = redq_trainer()
    straight_rows = straight.train()
    straight.close()
    first = redq_trainer()
    first_rows = first.train(stop=lambda step, row: step >= 200)
    buf = io.BytesIO()
    torch.save(first.state_dict(), buf)
    first.close()

    def resume(state):
        trainer = redq_trainer()
        trainer.load_state_dict(copy.deepcopy(state))
        rows = trainer.train()
        trainer.close()
        return rows

    buf.seek(0)
    state = torch.load(buf, weights_only=False)
    assert without_sps(first_rows + resume(state)) == without_sps(straight_rows)
    state["learner"].pop("critic_rng")  # without the saved stream the subsets after the resume differ
    assert without_sps(first_rows + resume(state)) != without_sps(straight_rows)



@pytest.mark.parametrize("offset", [0.0, 500.0])
def test_quantile_huber_loss_at_large_values_ties_and_unsorted_atoms(offset):
    """The sorted-pieces loss against the textbook pairwise expression in float64: atoms unsorted, far from 0
    (Q values of a trained critic), and exactly on the piece boundaries z − κ, z, z + κ."""
    gen = torch.Generator().manual_seed(3)
    z = offset + torch.randn(2, 6, 5, generator=gen)
    y = offset + torch.randn(6, 9, generator=gen)
    y[0, :3] = torch.stack([z[0, 0, 1] - 1.0, z[0, 0, 1], z[1, 0, 2] + 1.0])  # ties with the boundaries
    z = z.requires_grad_(True)
    loss = quantile_huber_loss(z, y)
    z2 = z.detach().double().requires_grad_(True)
    tau = (torch.arange(5, dtype=torch.float64) + 0.5) / 5
    delta = y.double()[None, :, None, :] - z2[..., None]
    huber = torch.where(delta.abs() <= 1.0, 0.5 * delta**2, delta.abs() - 0.5)
    ref = ((tau[:, None] - (delta.detach() < 0).double()).abs() * huber).mean(dim=(1, 2, 3)).sum()
    assert loss.item() == pytest.approx(ref.item(), rel=1e-6)
    (g,) = torch.autograd.grad(loss, z)
    (g_ref,) = torch.autograd.grad(ref, z2)
    torch.testing.assert_close(g.double(), g_ref, rtol=1e-5, atol=1e-8)
