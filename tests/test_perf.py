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
