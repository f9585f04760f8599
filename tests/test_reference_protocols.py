"""``redq-paper`` and ``tqc-paper``: REDQ and TQC at their authors' protocols, and the per-task values.

Each preset value is checked against the value read in the reference code (cited in the
:mod:`algorithms.registry` docstring); the per-task rules resolve from the env id for the MuJoCo and
PyBullet tasks of a family and refuse any other env (before a grid starts and when a learner is built); the
resolved target entropy reaches the temperature step. The update order of ``actor_step_first`` is held
equal to a textbook reference in ``tests/test_ensembles.py``. Smoke runs of both ids on Hopper-v5.
"""

from __future__ import annotations

import json
import math

import pytest
import torch

from algorithms.config import Config, ConfigError, apply_overrides
from algorithms.learner import ActorCritic
from algorithms.registry import SETS, expand, name_for, parse
from algorithms.tasks import MBPO_TARGET_ENTROPY, TQC_DROP_PER_NET, for_task, task_family
from algorithms.trainer import Trainer, make_learner

NEW_FIELDS = ("target_entropy_rule", "drop_quantiles_rule", "actor_step_first", "critic_hidden", "expansion_actor",
              "steve_termination", "steve_eps")


def test_redq_paper_is_the_reference_codes_protocol():
    cfg = parse("redq-paper").config()
    assert (cfg.critics, cfg.target_subset, cfg.critic_target, cfg.actor_critic_reduction) == (10, 2, "subset-min", "mean")
    assert (cfg.updates_per_step, cfg.policy_delay, cfg.sync_every, cfg.update_every) == (20.0, 20, 1, 1)
    assert (cfg.hidden, cfg.critic_hidden, cfg.batch_size, cfg.buffer_size) == ((256, 256), (), 256, 1_000_000)
    assert (cfg.start_steps, cfg.update_after) == (5_000, 5_000)
    assert (cfg.actor_lr, cfg.critic_lr, cfg.alpha_lr, cfg.gamma, cfg.tau) == (3e-4, 3e-4, 3e-4, 0.99, 0.005)
    assert (cfg.alpha, cfg.autotune_alpha, cfg.target_entropy_rule, cfg.actor_step_first) == (1.0, True, "mbpo", True)
    redq = parse("redq").config()  # the project's protocol is unchanged
    assert (redq.alpha, redq.target_entropy_rule, redq.actor_step_first, redq.hidden, redq.batch_size) == (
        0.2, "per-dim", False, (300, 300), 100)


def test_tqc_paper_is_the_authors_protocol():
    cfg = parse("tqc-paper").config()
    assert (cfg.critics, cfg.quantiles, cfg.critic_target, cfg.drop_quantiles_rule) == (5, 25, "truncated", "tqc-paper")
    assert (cfg.hidden, cfg.critic_hidden, cfg.batch_size) == ((256, 256), (512, 512, 512), 256)
    assert (cfg.start_steps, cfg.update_after, cfg.update_every, cfg.updates_per_step) == (0, 256, 1, 1.0)
    assert (cfg.actor_lr, cfg.critic_lr, cfg.alpha_lr, cfg.gamma, cfg.tau) == (3e-4, 3e-4, 3e-4, 0.99, 0.005)
    assert (cfg.alpha, cfg.target_entropy, cfg.target_entropy_rule) == (1.0, -1.0, "per-dim")  # H̄ = −dim(A)
    assert (cfg.policy_delay, cfg.sync_every, cfg.actor_critic_reduction, cfg.actor_step_first) == (1, 0, "mean", False)


def test_critic_hidden_sizes_the_critics_only():
    cfg = apply_overrides(parse("tqc").config(), ["hidden=16,16", "critic_hidden=8,8,8", "quantiles=5"])
    learner = ActorCritic(cfg, 11, 3)
    assert list(learner.critics.nets.sizes) == [14, 8, 8, 8, 5] == list(learner.critics.targets.sizes)
    assert list(learner.policy.actor.net.sizes) == [11, 16, 16, 6]
    assert list(ActorCritic(parse("tqc").config(), 11, 3).critics.nets.sizes) == [14, 300, 300, 25]  # () = hidden


def test_names_of_the_reference_presets_and_of_stored_runs():
    for algo in ("redq-paper", "tqc-paper", "redq-paper-5-avg"):
        assert name_for(parse(algo).config()) == parse(algo).id == algo
    # without the reference settings the name says what changed against the project's preset
    assert name_for(apply_overrides(parse("redq-paper").config(), ["batch_size=100"])) == \
        "redq+actor_step_first=true+alpha=1+target_entropy_rule=mbpo"
    assert name_for(apply_overrides(parse("redq-paper").config(), ["total_steps=20000", "seed=3"])) == "redq-paper"
    # a stored config (JSON: tuples come back as lists) names the same preset
    for algo in ("tqc-paper", "steve-paper", "redq-paper"):
        stored = json.loads(json.dumps(parse(algo).config().to_dict()))
        assert name_for(Config.from_dict(stored)) == algo
    # a run stored before these fields reads back as the same algorithm (the committed campaign's ids)
    for spec in expand("all"):
        old = {k: v for k, v in spec.config().to_dict().items() if k not in NEW_FIELDS}
        assert name_for(Config.from_dict(old)) == spec.id
    assert [s.id for s in expand(SETS["all"])] == list(SETS["all"])


@pytest.mark.parametrize("env_id, family", [("Hopper-v5", "Hopper"), ("HopperBulletEnv-v0", "Hopper"),
                                            ("HalfCheetahBulletEnv-v0", "HalfCheetah"), ("Walker2d-v5", "Walker2d"),
                                            ("Walker2DBulletEnv-v0", "Walker2d"), ("AntBulletEnv-v0", "Ant"),
                                            ("Ant-v4", "Ant"), ("Humanoid-v5", "Humanoid"), ("Pendulum-v1", None),
                                            ("InvertedPendulum-v5", None), ("HopperX-v5", None)])
def test_task_families(env_id, family):
    assert task_family(env_id) == family


@pytest.mark.parametrize("family, env_id", [("Hopper", "HopperBulletEnv-v0"), ("HalfCheetah", "HalfCheetah-v5"),
                                            ("Walker2d", "Walker2DBulletEnv-v0"), ("Ant", "Ant-v5")])
def test_per_task_values_resolve_from_the_env_id(family, env_id):
    redq = for_task(parse("redq-paper").config(), env_id)
    assert (redq.target_entropy_rule, redq.target_entropy) == ("total", MBPO_TARGET_ENTROPY[family])
    tqc = for_task(parse("tqc-paper").config(), env_id)
    assert (tqc.drop_quantiles_rule, tqc.drop_quantiles) == ("fixed", TQC_DROP_PER_NET[family])
    assert (MBPO_TARGET_ENTROPY["Hopper"], MBPO_TARGET_ENTROPY["HalfCheetah"], MBPO_TARGET_ENTROPY["Walker2d"],
            MBPO_TARGET_ENTROPY["Ant"]) == (-1.0, -3.0, -3.0, -4.0)
    assert (TQC_DROP_PER_NET["Hopper"], TQC_DROP_PER_NET["HalfCheetah"], TQC_DROP_PER_NET["Walker2d"]) == (5, 0, 2)
    sac = parse("sac").config()
    assert for_task(sac, "Pendulum-v1") is sac  # no per-task rule: any env


@pytest.mark.parametrize("algo", ["redq-paper", "tqc-paper"])
def test_an_env_of_no_listed_family_is_refused_in_one_line(algo):
    from bench.run.grid import make_grid

    cfg = parse(algo).config()
    with pytest.raises(ConfigError) as exc:
        make_grid([(algo, cfg)], ["Hopper-v5", "Pendulum-v1"], [0])  # before any run of the grid exists
    assert "Pendulum-v1" in str(exc.value) and "Walker2d" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="env id"):  # a learner built without its env
        ActorCritic(cfg, 11, 3)


def test_the_cli_refuses_an_unknown_task_with_exit_code_2(tmp_path, capsys):
    from bench.cli import main

    code = main(["run", "--algos", "redq-paper", "--envs", "Pendulum-v1", "--steps", "6000",
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "Pendulum-v1" in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_the_resolved_target_entropy_reaches_the_temperature_step():
    """Hopper has 3 action dimensions: MBPO's H̄ = −1 (total), where the per-dimension rule would give −3.
    The temperature gradient is −mean_B(log π + H̄) = entropy − H̄."""
    cfg = apply_overrides(parse("redq-paper").config(), ["hidden=16,16", "critics=3"])
    learner = make_learner(for_task(cfg, "Hopper-v5"), 11, 3)
    assert learner.policy.target_entropy == -1.0
    seen = []
    learner.policy.alpha_opt.step = lambda grads: seen.append(grads[0].clone())
    torch.manual_seed(0)
    _, extra = learner.policy.improve(learner.critics, torch.randn(8, 11))
    assert float(seen[0]) == pytest.approx(float(extra["entropy"]) + 1.0, rel=1e-5)
    assert learner.policy.alpha == pytest.approx(1.0)


SMOKE = ["total_steps=200", "start_steps=100", "update_after=150", "eval_every=200", "eval_episodes=1",
         "batch_size=32", "hidden=32,32", "critic_hidden=32,32", "diag_every=50"]


@pytest.mark.parametrize("algo_id", ["redq-paper", "tqc-paper"])
def test_smoke_hopper(algo_id):
    cfg = apply_overrides(parse(algo_id).config(), SMOKE)
    trainer = Trainer(cfg, "Hopper-v5")
    try:
        rows = trainer.train()
    finally:
        trainer.close()
    row = rows[0]
    assert row["updates"] == 51 * cfg.updates_per_step  # update_every=1: after steps 150, 151, …, 200
    for key in ["critic_loss", "q_mean", "eval_return", "target_mean", "actor_loss", "alpha"]:
        assert math.isfinite(row[key]), key
    if algo_id == "redq-paper":
        assert trainer.learner.policy.target_entropy == -1.0
    else:
        assert trainer.learner.critics.drop == 5 and trainer.learner.policy.target_entropy == -3.0
    assert trainer.cfg.target_entropy_rule == parse(algo_id).config().target_entropy_rule  # the saved rule


def test_the_summed_quantile_loss_is_the_averaged_update_up_to_adams_eps():
    """A kept departure: the quantile loss is summed over the C critics, the TQC reference code (authors' and
    sb3-contrib) averages. Adam divides each gradient by its own running scale, so the two updates differ only
    through ε: with ε → 0 they agree to float precision, at Adam's ε = 1e-8 nearly so."""
    from tests.test_learners import episodes, fill_buffer

    def run(scale: float, eps: float) -> list[torch.Tensor]:
        cfg = apply_overrides(parse("tqc").config(), ["hidden=16,16", "critics=3", "quantiles=5", "drop_quantiles=1"])
        torch.manual_seed(0)
        learner = ActorCritic(cfg, 3, 2)
        opt = learner.critic_opt
        opt.eps, step = eps, opt.step
        opt.step = lambda grads: step([g * scale for g in grads])  # scale 1/C: the averaged loss's gradient
        buf = fill_buffer(episodes(seed=1))
        for update in range(20):
            batch = buf.sample(20, 1, 0.9)
            torch.manual_seed(10 + update)
            learner.update(batch)
        return [p.detach().clone() for p in learner.critics.nets.parameters()]

    for eps, tol in ((1e-30, 1e-5), (1e-8, 1e-3)):
        summed, averaged = run(1.0, eps), run(1.0 / 3, eps)
        gap = max(float((a - b).abs().max()) for a, b in zip(summed, averaged))
        assert gap < tol, (eps, gap)


def test_weights_are_drawn_as_torch_linear_draws_them():
    """A kept departure (REDQ's code draws Xavier-uniform weights): every network is initialised as
    ``torch.nn.Linear`` initialises, critic sets included (the same values as separate layers under one seed)."""
    from torch import nn

    from algorithms.ensemble import EnsembleMLP

    torch.manual_seed(0)
    ens = EnsembleMLP([5, 7, 3], count=2)
    torch.manual_seed(0)
    layers = [[nn.Linear(5, 7), nn.Linear(7, 3)] for _ in range(2)]
    for c, (l0, l1) in enumerate(layers):
        torch.testing.assert_close(ens.w0[c], l0.weight.detach().T)
        torch.testing.assert_close(ens.b1[c, 0], l1.bias.detach())


def test_evaluation_never_changes_what_is_learned():
    """The evaluation protocol (how often, how many episodes) differs from the reference code's; it acts on its
    own env with the deterministic policy and draws from no learning stream, so the learned weights are equal."""
    def weights(*extra):
        cfg = apply_overrides(parse("sac").config(), ["total_steps=300", "start_steps=100", "update_after=100",
                                                      "update_every=50", "hidden=16,16", "batch_size=16", *extra])
        trainer = Trainer(cfg, "Pendulum-v1")
        try:
            trainer.train()
            return [p.detach().clone() for p in trainer.learner.critics.nets.parameters()]
        finally:
            trainer.close()

    for a, b in zip(weights("eval_every=300", "eval_episodes=1"), weights("eval_every=100", "eval_episodes=3")):
        assert torch.equal(a, b)


def test_the_departures_page_names_a_test_for_every_row():
    """docs/explanation/departures.md: every table row names its test as ``tests/<file>.py::<test>``, and that
    test exists."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    page = (root / "docs/explanation/departures.md").read_text()
    rows = [line for line in page.splitlines() if line.startswith("| ") and not line.startswith("| overbench |")]
    assert len(rows) >= 15
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert len(cells) == 4, row
        m = re.fullmatch(r"`(tests/\w+\.py)::(\w+)`", cells[3])
        assert m, f"no test named in: {row[:80]}"
        source = (root / m.group(1)).read_text()
        assert re.search(rf"^def {m.group(2)}\(", source, re.MULTILINE), f"{m.group(1)} has no {m.group(2)}"
    for algo in ("steve-paper", "redq-paper", "tqc-paper", "steve_termination", "expansion_actor", "steve_eps",
                 "actor_step_first", "tqc-<n>-min"):
        assert algo in page


@pytest.mark.parametrize("override, needle", [("target_entropy_rule=auto", "per-dim, total, mbpo"),
                                              ("drop_quantiles_rule=paper", "fixed, tqc-paper"),
                                              ("expansion_actor=behaviour", "target, online"),
                                              ("steve_termination=both", "reward, dynamics"),
                                              ("steve_eps=-1", "steve_eps must be > 0")])
def test_a_bad_rule_value_is_refused_before_any_run(override, needle):
    from bench.run.grid import make_grid

    cfg = apply_overrides(parse("steve").config(), [override])
    with pytest.raises(ConfigError, match=needle):
        make_grid([("steve", cfg)], ["Pendulum-v1"], [0])
