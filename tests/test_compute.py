"""Compute accounting (bench/measure/compute.py, bench profile): Table II counts measured on real learners,
FLOPs by hand, instruments that never change learning, the per-run stats and the CLI."""

import json
import math

import pytest
import torch

from algorithms.config import apply_overrides
from algorithms.registry import parse
from algorithms.trainer import Trainer
from bench.measure.compute import ComputeInstrument, compute_columns
from bench.measure.flops import count_flops
from bench.measure.table2 import analytic_table2

ENV = "Pendulum-v1"  # obs 3, act 1
OBS, ACT, B, H = 3, 1, 16, 32
TINY = ["total_steps=160", "start_steps=60", "update_after=80", "update_every=20", "eval_every=160",
        "eval_episodes=1", "max_episode_steps=50", f"batch_size={B}", f"hidden={H},{H}", "diag_every=40"]


def config(algo_id, *extra):
    return apply_overrides(parse(algo_id).config(), TINY + list(extra))


def run(algo_id, *extra, instrument=None):
    """Metrics rows (and the trainer) of one tiny run, optionally under an attached instrument."""
    trainer = Trainer(config(algo_id, *extra), ENV, hooks=(instrument,) if instrument else ())
    if instrument is not None:
        instrument.attach(trainer)
    try:
        return trainer.train(), trainer
    finally:
        trainer.close()


_TOTALS: dict = {}


def totals_of(algo_id, flop_every=1000):
    """Totals of one instrumented tiny run (FLOPs sampled on the first call of each phase)."""
    if (algo_id, flop_every) not in _TOTALS:
        inst = ComputeInstrument(flop_every=flop_every)
        run(algo_id, instrument=inst)
        _TOTALS[(algo_id, flop_every)] = inst.totals()
    return _TOTALS[(algo_id, flop_every)]


# ---------------------------------------------------------------- tier 1: by hand


def test_counting_flops_does_not_import_torch_dynamo():
    """The counter's dispatch mode skips torch's lazy ``torch._dynamo.disable`` wrapper (an import of
    torch._dynamo on the first counted op, seconds per run process); what it counts is as before (below)."""
    import subprocess
    import sys

    code = ("import sys, torch; from bench.measure.flops import count_flops; "
            "lin = torch.nn.Linear(7, 5); x = torch.randn(11, 7, requires_grad=True); "
            "print(count_flops(lambda: lin(x).sum().backward()), 'torch._dynamo' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["(770,", "1540)", "False"], out.stdout


def test_linear_flops_are_2_b_in_out():
    lin = torch.nn.Linear(7, 5)
    x = torch.randn(11, 7)
    fwd, bwd = count_flops(lambda: lin(x))
    assert (fwd, bwd) == (2 * 11 * 7 * 5, 0)
    fwd, bwd = count_flops(lambda: lin(x).sum().backward())  # weight gradient only
    assert (fwd, bwd) == (2 * 11 * 7 * 5, 2 * 11 * 7 * 5)
    x.requires_grad_(True)
    fwd, bwd = count_flops(lambda: lin(x).sum().backward())  # + input gradient
    assert (fwd, bwd) == (2 * 11 * 7 * 5, 2 * 2 * 11 * 7 * 5)


@pytest.mark.parametrize("algo_id, expected", [
    ("ddpg", (1, 1)), ("td3", (2, 2)), ("mddpg-5", (1, 1)), ("mmddpg-5-avg", (5, 1)),
    ("mmddpg-5-min", (5, 1)), ("mmddpg-5-avg1", None), ("sac", None), ("td3-5", None)])
def test_analytic_table2(algo_id, expected):
    assert analytic_table2(algo_id) == expected


# ---------------------------------------------------------------- measured Table II


@pytest.mark.parametrize("algo_id", ["ddpg", "td3", "mddpg-2", "mddpg-5", "mddpg-8",
                                     "mmddpg-2-avg", "mmddpg-5-avg", "mmddpg-8-avg"])
def test_measured_counts_equal_table2(algo_id):
    t = totals_of(algo_id)
    fp, bp = analytic_table2(algo_id)
    assert (t["fp_per_critic_update"], t["bp_per_critic_update"]) == (fp, bp)
    # one batched target-critic call per critic: a mixture over n backups is n FPs in one call
    critics = parse(algo_id).config().critics
    assert t["fp_calls_per_critic_update"] == critics
    assert t["bp_calls_per_critic_update"] == critics
    assert t["prop_target_computation_target_actor_fwd"] == fp / critics  # μ′ on the same K·B rows
    assert t["prop_critic_update_critic_fwd"] == critics                  # Q(s, a) of every critic
    assert t["critic_updates"] == 100 and t["actor_updates"] == 100 / parse(algo_id).config().policy_delay


def test_sac_counts_its_policy_in_the_target():
    t = totals_of("sac")
    assert (t["fp_per_critic_update"], t["bp_per_critic_update"]) == (2, 2)
    assert t["prop_target_computation_actor_fwd"] == 1 and "prop_target_computation_target_actor_fwd" not in t
    assert t["prop_actor_update_critic_fwd"] == 2 and t["prop_actor_update_critic_bwd"] == 2


def test_ddpg_flops_by_hand():
    """Per critic update: μ′ + Q′ + Q forward; backward = Q's weight grads + input grads of its upper
    layers (the critic's input needs no gradient). Per actor update: μ + Q forward; backward through
    Q to the action (all input grads) and μ's weight + upper input grads."""
    actor = OBS * H + H * H + H * ACT
    critic = (OBS + ACT) * H + H * H + H * 1
    critic_upper, actor_upper = critic - (OBS + ACT) * H, actor - OBS * H  # layers above the input layer
    t = totals_of("ddpg")
    assert t["flops_critic_fwd"] == 2 * B * (actor + 2 * critic)
    assert t["flops_critic_bwd"] == 2 * B * (critic + critic_upper)
    assert t["flops_actor_fwd"] == 2 * B * (actor + critic)
    assert t["flops_actor_bwd"] == 2 * B * (critic + actor + actor_upper)
    assert t["flops_explore"] == 2 * actor
    assert t["flops_per_update"] == t["flops_critic_fwd"] + t["flops_critic_bwd"] + t["flops_actor_fwd"] + \
        t["flops_actor_bwd"]
    assert t["flops_per_env_step"] == pytest.approx(
        (100 * t["flops_per_update"] + 100 * t["flops_explore"]) / 160)


def test_mixture_flops_scale_with_backups():
    """MMDDPG(8-avg) evaluates μ′ and Q′ on 8·B rows: 8× DDPG's target FLOPs, same critic step."""
    d, m = totals_of("ddpg"), totals_of("mmddpg-8-avg")
    actor = OBS * H + H * H + H * ACT
    critic = (OBS + ACT) * H + H * H + H * 1
    assert m["flops_critic_fwd"] - d["flops_critic_fwd"] == 7 * 2 * B * (actor + critic)
    assert m["flops_critic_bwd"] == d["flops_critic_bwd"]


# ---------------------------------------------------------------- instruments never change learning


def without_instrument_columns(row):
    drop = {"sps", "ms_per_env_step", "flops_per_env_step", "ms_per_update"}
    return {k: v for k, v in row.items() if k not in drop}


@pytest.mark.parametrize("algo_id", ["ddpg", "td3", "sac", "mmddpg-5-avg"])
def test_instrument_changes_no_learning_result(algo_id):
    """Same seed → identical metrics with the instrument on (FLOP counter on every 3rd call) and off."""
    plain, _ = run(algo_id)
    inst = ComputeInstrument(flop_every=3)
    measured, trainer = run(algo_id, instrument=inst)
    assert [without_instrument_columns(r) for r in measured] == [without_instrument_columns(r) for r in plain]
    assert all(math.isfinite(r["ms_per_env_step"]) and r["flops_per_env_step"] > 0 for r in measured)
    inst.detach()
    learner = trainer.learner
    assert not {"update", "compute_targets", "critic_step", "actor_step", "explore"} & set(vars(learner))
    assert "evaluate" not in vars(trainer) and "step" not in vars(trainer.env)
    assert not any(m._forward_hooks for m in learner.critics.modules())


def test_flop_sampling_and_timing_bookkeeping():
    t = totals_of("td3", flop_every=30)
    # calls 0, 30, 60, 90 of target computation (and its critic step) and action selection; 0, 30 of the actor
    assert t["flop_samples"] == 4 + 4 + 4 + 2
    assert t["flops_critic_fwd"] == totals_of("td3")["flops_critic_fwd"]  # shape-determined: any sample will do
    assert t["n_update"] == 100 and t["n_env_step"] == 160 and t["n_evaluation"] == 1
    for phase in ("env_step", "window_sampling", "update", "target_computation", "critic_update",
                  "actor_update", "target_sync", "evaluation"):
        assert t[f"ms_{phase}"] > 0 and t[f"total_s_{phase}"] > 0
    assert 0 < t["ms_per_env_step"] <= t["wall_ms_per_env_step"]


def test_attach_twice_is_refused():
    trainer = Trainer(config("ddpg"), ENV)
    try:
        inst = ComputeInstrument().attach(trainer)
        with pytest.raises(RuntimeError):
            ComputeInstrument().attach(trainer)
        inst.detach()
        ComputeInstrument().attach(trainer).detach()
    finally:
        trainer.close()


# ---------------------------------------------------------------- storage and leaderboard columns


def test_execute_stores_run_stats_and_compute_columns(tmp_path):
    from bench.run.grid import make_grid
    from bench.run.storage import Store
    from bench.run.worker import execute

    db = f"sqlite:///{tmp_path / 'o.db'}"
    spec = make_grid([("ddpg", config("ddpg"))], [ENV], [0])[0]
    store = Store(db)
    store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                     total_steps=spec.config["total_steps"])
    assert execute(spec, db, str(tmp_path)) == "done"
    stats = store.run_stats_frame().iloc[0]
    assert stats["fp_per_critic_update"] == 1 and stats["bp_per_critic_update"] == 1
    assert stats["flops_per_env_step"] > 0 and stats["ms_per_env_step"] > 0
    assert "ms_per_env_step" in store.metrics_frame().columns
    # a second run with known stats: compute_columns averages over runs per (env, algo)
    store.upsert_run("other", algo="ddpg", env=ENV, seed=1, config=spec.config, total_steps=1)
    store.log_run_stats("other", {"flops_per_env_step": 0.0, "ms_per_env_step": 0.0})
    cols = compute_columns(store)
    assert list(cols.columns) == ["env", "algo", "flops_per_env_step", "ms_per_env_step"]
    assert len(cols) == 1 and cols.iloc[0]["flops_per_env_step"] == pytest.approx(stats["flops_per_env_step"] / 2)
    assert compute_columns(Store("sqlite://")).empty


# ---------------------------------------------------------------- bench profile


def test_profile_cli_json_and_markdown(tmp_path, capsys):
    from bench.cli import main

    rc = main(["profile", "--algos", "ddpg,mmddpg-3-avg,mve", "--env", ENV, "--updates", "30", "--warmup", "60",
               "--out", str(tmp_path), "--json"])
    out, err = capsys.readouterr()
    assert rc == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["algo"] for r in rows] == ["ddpg", "mmddpg-3-avg", "mve"]
    for r in rows:
        assert {"algo", "fp", "bp", "network_calls", "flops_per_update", "ms_per_update", "phases",
                "peak_fraction"} <= set(r)
        assert set(r["phases"]) >= {"env_step", "action_selection", "window_sampling", "target_computation",
                                    "critic_update", "actor_update", "target_sync", "evaluation"}
        assert 0 < r["peak_fraction"] < 1
    assert (rows[1]["fp"], rows[1]["bp"], rows[1]["network_calls"]["fp"]) == (3, 1, 1)
    # mve: Q′ on ŝ_1 (B rows) and on the imagined state of each of H = 3 steps (one model): 4 logical FPs, one call
    assert (rows[2]["fp"], rows[2]["bp"], rows[2]["network_calls"]["fp"]) == (4, 1, 1)
    assert {"model_training", "imagined_rollout"} <= set(rows[2]["phases"])
    assert "not implemented" not in err
    md = (tmp_path / "profile.md").read_text()
    assert "| mmddpg-3-avg | 3 | 1 | 4 | 3 | 1 | 4 | 1 | 1 |" in md and "| mve | 4 | 1 |" in md


@pytest.mark.parametrize("argv", [["--algos", "nosuch"], ["--env", "NoSuchEnv-v0"], ["--updates", "0"]])
def test_profile_bad_input_exits_2(argv, tmp_path, capsys):
    from bench.cli import main

    assert main(["profile", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error:") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "profile.md").exists()


def test_crossover_sentences_by_hand():
    """MMDDPG(n) = DDPG + (n−1)·x: with DDPG 100, x = 40, TD3 180 it passes TD3 from n = 4 (n = 3 ties)."""
    from bench.measure.profile_result import ProfileResult
    from bench.measure.profile_tables import crossover_sentences

    def result(algo, critic, total, ms):
        return ProfileResult(algo, None, {"flops_critic_fwd": critic, "flops_critic_bwd": 0.0,
                                          "flops_per_update": total, "ms_per_update": ms}, 1.0)

    text = crossover_sentences([result("ddpg", 100e6, 200e6, 1.0), result("td3", 180e6, 230e6, 1.0),
                                result("mmddpg-5-avg", 260e6, 360e6, 2.0)])
    assert "from n = 4 on" in text[0] and "from n = 2 on" in text[1] and "2.00×" in text[2]
    assert crossover_sentences([result("ddpg", 1.0, 1.0, 1.0)]) == []
