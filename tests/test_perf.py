"""bench perf (issue 10): the CLI contract, the memory case and the met rule; timings are never asserted."""

import json

import pytest

from bench.measure.perf import Case, buffer_nbytes


@pytest.mark.parametrize("argv", [["--against", "tianshou"], ["--cases", "nosuch"], ["--steps", "0"],
                                  ["--env", "NoSuchEnv-v0"]])
def test_perf_bad_input_exits_2(argv, tmp_path, capsys):
    from bench.cli import main

    assert main(["perf", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error:") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "perf.md").exists()


def test_perf_memory_case_json_and_markdown(tmp_path, capsys):
    from bench.cli import main

    assert main(["perf", "--cases", "memory", "--out", str(tmp_path), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["case"] for r in rows] == ["memory"]
    assert set(rows[0]) == {"case", "ours_steps_per_s", "baseline", "baseline_steps_per_s", "ratio", "target", "met"}
    assert 1.0 <= rows[0]["ratio"] <= 1.1 and rows[0]["met"] is True  # each obs stored once (DESIGN §1)
    md = (tmp_path / "perf.md").read_text()
    assert "bench perf --against sb3" in md and "| memory |" in md and "no matmul peak was measured" in md


def test_met_rule_and_buffer_bytes():
    assert Case("x", 2.0, "b", 1.0, 2.0, 2.0).met and not Case("x", 1.9, "b", 1.0, 1.9, 2.0).met
    assert Case("memory", None, "b", None, 1.05, 1.1, lower_is_better=True).met
    from algorithms.buffer import ReplayBuffer

    buf = ReplayBuffer(10, 3, 2)
    assert buffer_nbytes(buf) == 11 * (3 * 4 + 2 * 4 + 4 + 1 + 1 + 8) + 16 * 3 * 4


def test_model_based_cost_cases_are_ratios_against_our_ddpg(monkeypatch):
    """``--cases mve,steve``: one ddpg job shared by both, ratio = ddpg steps/s ÷ the case's (lower is better)."""
    from bench.measure import perf

    rates = {"ddpg": 30.0, "mve": 12.0, "steve": 6.0}
    jobs = []

    def fake_child(module, job):
        jobs.append(job["algo"])
        assert job["kind"] == "ours" and job["update_every"] is None
        return {"steps_per_s": rates[job["algo"]]}

    monkeypatch.setattr(perf, "run_child", fake_child)
    rows, _ = perf.run_perf(["mve", "steve"], "HopperBulletEnv-v0", steps=10, reps=2, warmup=5)
    assert sorted(jobs) == ["ddpg"] * 2 + ["mve"] * 2 + ["steve"] * 2
    assert [(r.case, r.ratio, r.target, r.met) for r in rows] == [("mve cost", 2.5, 3.0, True),
                                                                  ("steve cost", 5.0, 4.0, False)]


def test_products_alone_replays_exactly_the_products_an_update_issues():
    import torch

    from algorithms.learner import ActorCritic
    from algorithms.registry import parse
    from bench.measure.perf import matmuls_alone_s

    x, w = torch.randn(4, 3), torch.randn(3, 5)
    seconds, count = matmuls_alone_s(lambda: (torch.mm(x, w), torch.addmm(w[0], x, w), (x + 1).relu()))
    assert count == 2 and seconds > 0
    # a DDPG update: 28 products (DESIGN's 300-300 MLPs: 3 layers × (actor, target actor, critic, target
    # critic, critic in the actor step) forward = 15, backward: critic 5, actor through the critic 3, actor 5)
    learner = ActorCritic(parse("ddpg").config(), 5, 2)
    from algorithms.buffer import ReplayBuffer

    buf = ReplayBuffer(200, 5, 2)
    for i in range(150):
        buf.add([i] * 5, [0.1, 0.2], 1.0, [i + 1] * 5, False, False)
    batch = buf.sample(8, 1, 0.99)
    assert matmuls_alone_s(lambda: learner.update(batch))[1] == 28


# -- --against: peers and their cases ---------------------------------------------------------------
@pytest.mark.parametrize("argv, words", [
    (["--against", "nosuch"], ["unknown peer library", "sb3, sbx"]),
    (["--against", "sb3", "--cases", "tqc"], ["tqc: no SB3 counterpart", "valid: ddpg, td3, sac"]),
    (["--against", "sbx", "--cases", "ddpg,nosuch"], ["nosuch", "valid: ddpg, td3, sac, tqc"]),
    (["--cases", "campaign", "--steps", "900"], ["no gradient update would run"]),  # updates start at 1,000
])
def test_against_rejects_unknown_peers_and_cases_listing_the_choices(argv, words, tmp_path, capsys, monkeypatch):
    from bench.cli import main
    from bench.measure import perf_sbx

    monkeypatch.setattr(perf_sbx, "ensure_venv", lambda *a, **k: pytest.fail("no environment for bad input"))
    assert main(["perf", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error:") and len(err.strip().splitlines()) == 1
    assert all(w in err for w in words), err
    assert not (tmp_path / "perf.md").exists()


def test_sbx_environment_that_cannot_be_made_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    import subprocess

    from bench.cli import main

    def failing(cmd, **kwargs):
        return subprocess.CompletedProcess(cmd, 1, "", "ERROR: No matching distribution found for sbx-rl\n")

    monkeypatch.setattr(subprocess, "run", failing)
    venv = tmp_path / "venv"
    assert main(["perf", "--against", "sbx", "--cases", "ddpg", "--out", str(tmp_path / "out"),
                 "--peer-venv", str(venv)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "No matching distribution found for sbx-rl" in err
    assert not (tmp_path / "out" / "perf.md").exists()


def test_sbx_requirements_pin_the_shared_packages_to_this_environment():
    from bench.measure.perf_sbx import SHARED, requirements

    versions = {"torch": "2.13.0+cpu", "numpy": "2.4.6"}
    reqs = requirements(lambda name: versions.get(name, "1.0"))
    assert reqs[0] == "torch==2.13.0" and reqs[1] == "numpy==2.4.6"  # torch first, its local tag dropped
    assert len(reqs) == len(SHARED) + 2 and reqs[-2:] == ["sbx-rl", "jax[cpu]"]


def test_sbx_environment_is_reused_when_its_stamp_matches(tmp_path, monkeypatch):
    import subprocess

    from bench.measure.perf_sbx import STAMP, ensure_venv

    (tmp_path / "bin").mkdir()
    (tmp_path / "bin" / "python").write_text("")
    (tmp_path / STAMP).write_text("a==1\nb")
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: pytest.fail("nothing to install"))
    assert ensure_venv(tmp_path, reqs=["a==1", "b"]) == tmp_path / "bin" / "python"


def test_sbx_child_runs_jax_on_one_cpu_thread_and_sees_only_the_given_path():
    from bench.measure.perf_sbx import child_environ

    env = child_environ("/tmp/x")
    assert env["PYTHONPATH"] == "/tmp/x" and env["JAX_PLATFORMS"] == "cpu" and "VIRTUAL_ENV" not in env
    assert "--xla_cpu_multi_thread_eigen=false" in env["XLA_FLAGS"] and "intra_op_parallelism_threads=1" in env["XLA_FLAGS"]
    assert env["OMP_NUM_THREADS"] == "1"


@pytest.mark.parametrize("algo, ours", [("ddpg", "ddpg"), ("td3", "td3"), ("sac", "sac"), ("tqc", "tqc+critics=2")])
def test_sbx_hyperparameters_are_mapped_from_the_overbench_preset(algo, ours):
    from bench.measure.perf_sbx import preset_hparams, sbx_kwargs

    name, kw = sbx_kwargs(algo, preset_hparams(ours), act_dim=6, update_every=50, n_steps=1, warmup=1000, seed=3)
    assert name == algo.upper()
    assert (kw["train_freq"], kw["gradient_steps"], kw["learning_starts"], kw["seed"]) == (50, 50, 1000, 3)
    assert (kw["batch_size"], kw["gamma"], kw["tau"], kw["buffer_size"]) == (100, 0.99, 0.005, 1_000_000)
    assert kw["policy_kwargs"]["net_arch"] == [300, 300]
    lr = 1e-3 if algo in ("ddpg", "td3") else 3e-4
    assert kw["learning_rate"] == lr and kw["qf_learning_rate"] == lr
    if algo in ("ddpg", "td3"):
        assert kw["action_noise_std"] == 0.1 and kw["policy_kwargs"]["n_critics"] == (1 if algo == "ddpg" else 2)
    if algo == "td3":
        assert (kw["policy_delay"], kw["target_policy_noise"], kw["target_noise_clip"]) == (2, 0.2, 0.5)
    if algo in ("sac", "tqc"):
        assert "action_noise_std" not in kw and kw["ent_coef"] == "auto_0.2" and kw["target_entropy"] == -6.0
    if algo == "tqc":
        assert kw["policy_kwargs"]["n_quantiles"] == 25 and kw["top_quantiles_to_drop_per_net"] == 2


def test_sbx_mapping_refuses_what_sbx_cannot_match():
    from bench.measure.perf_sbx import preset_hparams, sbx_kwargs

    with pytest.raises(ValueError, match="2 critics"):  # SBX's TQC has exactly two
        sbx_kwargs("tqc", preset_hparams("tqc"), 6, 1, 1, 0, 0)
    with pytest.raises(ValueError, match="no SBX counterpart"):
        sbx_kwargs("redq", preset_hparams("redq"), 6, 1, 1, 0, 0)
    _, kw = sbx_kwargs("ddpg", preset_hparams("mddpg-8"), 6, update_every=1, n_steps=8, warmup=0, seed=0)
    assert (kw["n_steps"], kw["train_freq"], kw["gradient_steps"]) == (8, 1, 1)


def test_sbx_rows_pair_each_update_every_with_the_same_train_freq(monkeypatch):
    from bench.measure import perf, perf_sbx

    seen = []

    def fake_sbx(python, job):
        assert python == "py"
        seen.append((job["algo"], job["update_every"], job["hp"]["critics"]))
        return {"steps_per_s": 10.0 * job["update_every"]}

    monkeypatch.setattr(perf_sbx, "run_sbx_child", fake_sbx)
    monkeypatch.setattr(perf, "run_child", lambda module, job: {"steps_per_s": 100.0 if job["update_every"] is None else 20.0})
    rows, _ = perf.run_perf(["tqc"], "HopperBulletEnv-v0", steps=10, reps=1, warmup=5, against="sbx", sbx_python="py")
    assert sorted(seen) == [("tqc", 1, 2), ("tqc", 50, 2)]
    assert [(r.case, r.baseline, r.ratio) for r in rows] == [
        ("tqc+critics=2", "SBX TQC train_freq=50", 0.2), ("tqc+critics=2@update_every=1", "SBX TQC train_freq=1", 2.0)]


def test_sbx_end_to_end_when_its_environment_exists():
    """One tiny real SBX measurement (about a minute: JAX's import and compilation), only with OVERBENCH_SBX_TEST=1
    and an SBX environment (``bench perf --against sbx`` creates it; CI has none)."""
    import os

    from bench.measure.perf_sbx import (
        default_venv,
        preset_hparams,
        requirements,
        run_sbx_child,
        venv_python,
        venv_ready,
    )

    if os.environ.get("OVERBENCH_SBX_TEST") != "1":
        pytest.skip("set OVERBENCH_SBX_TEST=1 to run SBX itself (about a minute)")
    if not venv_ready(default_venv(), requirements()):
        pytest.skip(f"no SBX environment at {default_venv()} (bench perf --against sbx creates it)")
    out = run_sbx_child(venv_python(default_venv()), {"algo": "ddpg", "env_id": "Pendulum-v1", "steps": 50,
                                                      "warmup": 50, "update_every": 1, "hp": preset_hparams("ddpg")})
    assert out["steps_per_s"] > 0 and out["compiles_in_window"] == 0


# -- the campaign case ----------------------------------------------------------------------------------
def test_campaign_settings_are_the_makefiles():
    import re
    from pathlib import Path

    from bench.run.perf_campaign import CAMPAIGN_EVAL, CAMPAIGN_SET

    make = (Path(__file__).resolve().parents[1] / "Makefile").read_text().replace("\\\n", " ")
    value = {k: v.strip() for k, v in re.findall(r"^(CAMPAIGN_\w+)\s*\?=\s*(.*)$", make, re.MULTILINE)}

    def expand(text: str) -> str:
        return re.sub(r"\$\((\w+)\)", lambda m: expand(value[m.group(1)]), text)

    assert expand(value["CAMPAIGN_SET_a"]).split() == list(CAMPAIGN_SET)
    assert int(expand(value["CAMPAIGN_EVAL"])) == CAMPAIGN_EVAL


def test_campaign_breakdown_moves_nested_instrument_time_out_of_the_phases():
    from bench.run.perf_campaign import ITEMS, breakdown

    stats = {"total_s_loop_env_step": 4.0, "total_s_loop_updates": 10.0, "total_s_evaluation": 3.0,
             "n_update": 100.0, "total_s_update": 6.0, "ms_update": 50.0,  # sampled updates: 6 - 100 · 0.05 = 1 s
             "n_action_selection": 1000.0, "total_s_action_selection": 0.6, "ms_action_selection": 0.5}
    timed = {"instruments_in_env_steps": 0.5, "instruments_in_updates": 1.5, "instruments": 0.25,
             "checkpoints": 0.5, "db": 0.25, "progress": 0.125, "setup": 1.0}
    b = breakdown(20.0, stats, timed)
    assert (b["env_steps"], b["updates"], b["evaluation"]) == pytest.approx((4.0 - 0.5 - 0.1, 10.0 - 1.5 - 1.0, 3.0))
    assert b["instruments"] == pytest.approx(0.25 + 0.5 + 1.5 + 0.1 + 1.0)
    parts = ("instruments_in_env_steps", "instruments_in_updates", "instruments_at_evaluations",
             "instruments_flop_counter")
    assert [b[k] for k in parts] == pytest.approx([0.5, 1.5, 0.25, 1.1]) and sum(b[k] for k in parts) == pytest.approx(b["instruments"])
    assert b["updates"] + b["env_steps"] + b["evaluation"] + b["everything_else"] == pytest.approx(20.0)
    assert sum(b[i] for i in ITEMS) == pytest.approx(b["everything_else"]) and b["unattributed"] >= 0


def test_campaign_run_parts_sum_to_its_wall_time(tmp_path):
    """A real campaign-shaped run (Pendulum-v1, 1,200 steps: updates from 1,000, one evaluation at the end):
    every part and item is measured (> 0), disjoint (nothing left negative) and they add up to the wall time."""
    from bench.run.perf_campaign import ITEMS, PARTS, measure

    b = measure("Pendulum-v1", 1200)
    assert b["status"] == "done" and b["algo"] == "ddpg"
    assert sum(b[p] for p in PARTS) == pytest.approx(b["wall"])
    assert sum(b[i] for i in ITEMS) == pytest.approx(b["everything_else"])
    assert all(b[k] > 0 for k in (*PARTS, *ITEMS[:-1])), b
    assert b["unattributed"] >= -1e-3


def test_campaign_row_is_the_median_repetition_with_its_own_breakdown():
    from bench.measure.perf import campaign_row

    reps = [{"wall": 10.0, "everything_else": s, "algo": "ddpg", "steps": 100} for s in (0.3, 0.9, 0.6)]
    row = campaign_row(reps)
    assert row.ratio == pytest.approx(0.06) and row.detail is reps[2] and row.lower_is_better and not row.met
    assert row.to_json()["breakdown"] == reps[2]


def test_throughput_children_are_pinned_to_one_core():
    """Every throughput child (ours, SB3's, SBX's) runs on one core: a peer's extra threads cannot borrow a second."""
    import subprocess
    import sys

    from bench.measure.perf import pin_to_one_core

    out = subprocess.run([sys.executable, "-c", "import os; print(sorted(os.sched_getaffinity(0)))"],
                         preexec_fn=pin_to_one_core(), capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str([min(__import__("os").sched_getaffinity(0))])
