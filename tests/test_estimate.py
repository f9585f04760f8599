"""``bench run --estimate`` from finished runs at any budget (bench/run/cost_model.py, bench/run/estimate.py).

By hand: what a run does (env steps, policy actions, updates, evaluations, instrumented evaluations), the phase
model's seconds and the pooled rates. On the recorded 5,000-step campaign (results/campaign/overbench.db.xz,
unpacked to a temporary folder): the estimate of those runs' own configs against their recorded wall time, and
the 100,000-step campaign priced from them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pytest

from bench.run import archive
from bench.run import cost_model as cm
from bench.run import estimate as est

RECORDED = Path(__file__).resolve().parents[1] / "results" / "campaign" / "overbench.db.xz"
CONFIG = {"total_steps": 1000, "start_steps": 300, "update_after": 100, "update_every": 50, "updates_per_step": 1.0,
          "eval_every": 250, "eval_episodes": 2, "instrument_every": 2}


# ------------------------------------------------------------------------------------------------ by hand
def test_what_a_run_does_by_hand():
    # blocks at 100, 150, ..., 1000 (update_after 100 < start_steps 300: the random phase trains too)
    assert cm.update_count(CONFIG) == 19 * 50
    assert cm.update_count(CONFIG, from_step=500) == 10 * 50  # resumed: blocks at 550 .. 1000
    assert cm.update_count({**CONFIG, "updates_per_step": 0.5}) == 19 * 25
    assert cm.update_count({**CONFIG, "update_after": 2000}) == 0
    assert cm.evaluation_steps(CONFIG) == [250, 500, 750, 1000]
    assert cm.evaluation_steps({**CONFIG, "eval_every": 300}) == [300, 600, 900, 1000]  # and the last
    assert cm.evaluation_steps(CONFIG, from_step=500) == [750, 1000]
    assert cm.instrumented(CONFIG, [250, 500, 750, 1000]) == [False, True, False, True]
    assert cm.instrumented({**CONFIG, "instrument_every": 3}, [250, 500, 750, 1000]) == [False, False, True, True]
    assert cm.instrumented({**CONFIG, "instrument_every": 0}, [750, 1000]) == [False, False]


def test_phase_model_seconds_by_hand():
    r = cm.Rates(runs=1, env_s=0.001, act_s=0.0002, update_s=0.01, eval_s=0.002, instr_s=0.5, other_s=0.1,
                 lengths=[(250, 100.0), (500, 300.0)])
    assert r.length_at(250, 1000) == 100 and r.length_at(375, 1000) == 200  # measured, interpolated
    assert r.length_at(100, 1000) == 100 and r.length_at(750, 1000) == (300 + 1000) / 2  # past them: halfway
    evals = [(2 + 0) * 100 * 0.002 + 0.1, (2 + 1) * 300 * 0.002 + 0.5 + 0.1,  # 250; 500 instrumented
             2 * 650 * 0.002 + 0.1, 3 * 650 * 0.002 + 0.5 + 0.1]  # 750; 1000 instrumented (the last)
    expected = 1000 * 0.001 + 700 * 0.0002 + 950 * 0.01 + sum(evals)
    assert r.seconds(CONFIG, 1000) == pytest.approx(expected)
    resumed = 500 * 0.001 + 500 * 0.0002 + 500 * 0.01 + sum(evals[2:])  # from step 500 on
    assert r.seconds(CONFIG, 1000, from_step=500) == pytest.approx(resumed)
    assert cm.Rates(runs=1, env_s=0.02).seconds(CONFIG, 1000, from_step=400) == pytest.approx(600 * 0.02)


class _Store:
    """What :func:`cost_model.fit` reads of a run database: done runs, their run stats and evaluation rows."""

    def __init__(self, runs, stats, metrics):
        self._runs, self._stats, self._metrics = runs, stats, metrics

    def runs(self, status=None):
        return [r for r in self._runs if status is None or r["status"] == status]

    def run_stats_frame(self):
        return pd.DataFrame([{"run_id": k, **v} for k, v in self._stats.items()])

    def metrics_frame(self, run_ids=None):
        return pd.DataFrame([m for m in self._metrics if run_ids is None or m["run_id"] in run_ids])


def _run(run_id, config, env="E", algo="ddpg", status="done"):
    return {"id": run_id, "algo": algo, "env": env, "seed": config.get("seed", 0), "status": status, "config": config}


def test_fit_pools_the_phases_of_runs_at_different_budgets_by_hand():
    short = {**CONFIG, "instrument_every": 1}
    long = {**short, "total_steps": 2000, "start_steps": 500, "eval_every": 1000, "eval_episodes": 1, "seed": 1}
    stats = {"a": {"wall_s": 20.0, "env_steps": 1000, "total_s_loop_env_step": 3.0, "total_s_action_selection": 1.0,
                   "total_s_loop_updates": 9.5, "total_s_evaluation": 4.0, "n_action_selection": 700, "n_update": 950},
             "b": {"wall_s": 40.0, "env_steps": 2000, "total_s_loop_env_step": 5.0, "total_s_action_selection": 1.5,
                   "total_s_loop_updates": 28.5, "total_s_evaluation": 2.0, "n_action_selection": 1500,
                   "n_update": 1950}}
    metrics = [{"run_id": "a", "step": s, "eval_length": 100.0, "instr_seconds": 0.75} for s in (250, 500, 750, 1000)]
    metrics += [{"run_id": "b", "step": s, "eval_length": 500.0, "instr_seconds": 1.5} for s in (1000, 2000)]
    runs = [_run("a", short), _run("b", long), _run("c", short, status="failed"),
            _run("d", {**short, "hidden": [64, 64]})]  # another cost config: its own key
    rates = cm.fit([_Store(runs, stats, metrics)])
    assert list(rates) == [(cm.cost_key("ddpg", short), "E")]
    assert cm.cost_key("ddpg", long) == cm.cost_key("ddpg", short)
    r = rates[cm.cost_key("ddpg", short), "E"]
    assert r.runs == 2 and r.env_s == pytest.approx((2.0 + 3.5) / 3000)
    assert r.act_s == pytest.approx(2.5 / 2200) and r.update_s == pytest.approx(38.0 / 2900)
    eval_s = 6.0 / (4 * 100 * 2 + 2 * 500 * 1)  # evaluation seconds over evaluation env steps
    assert r.eval_s == pytest.approx(eval_s)
    assert r.instr_s == pytest.approx((4 * 0.75 + 2 * 1.5 - (4 * 100 + 2 * 500) * eval_s) / 6)  # beyond the replay
    rest = (20 - (3 + 9.5 + 4 + 3.0)) + (40 - (5 + 28.5 + 2 + 3.0))
    assert r.other_s == pytest.approx(rest / 6)
    assert r.lengths == [(250, 100.0), (500, 100.0), (750, 100.0), (1000, 300.0), (2000, 500.0)]
    for run_id, config in (("a", short), ("b", long)):  # the pooled rates give back the pooled wall time
        assert cm.fit([_Store([_run(run_id, config)], stats, metrics)])[cm.cost_key("ddpg", config), "E"].seconds(
            config, 1000) == pytest.approx(stats[run_id]["wall_s"])
    del stats["b"]["n_update"]  # a run without phase stats: the group is priced by wall time per env step
    assert cm.fit([_Store(runs, stats, metrics)])[cm.cost_key("ddpg", short), "E"].env_s == pytest.approx(60 / 3000)


def test_cost_key_keeps_what_changes_a_steps_cost():
    from algorithms.registry import parse

    base = parse("ddpg").config().to_dict()
    key = cm.cost_key("ddpg", base)
    for field, value in (("total_steps", 5000), ("start_steps", 1000), ("update_after", 500), ("eval_every", 1000),
                         ("eval_episodes", 3), ("seed", 4)):
        assert cm.cost_key("ddpg", {**base, field: value}) == key, field
    for field, value in (("hidden", [64, 64]), ("batch_size", 256), ("update_every", 1), ("instrument_every", 0),
                         ("max_episode_steps", 200)):
        assert cm.cost_key("ddpg", {**base, field: value}) != key, field


# ------------------------------------------------------------------------------------------------ the recorded campaign
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The 5,000-step campaign's database (480 finished runs), unpacked from its committed single file."""
    if not RECORDED.is_file():
        pytest.skip(f"{RECORDED} is not in this checkout")
    from bench.run.storage import Store

    db = tmp_path_factory.mktemp("recorded") / "overbench.db"
    archive.unpack(db, source=RECORDED)
    store = Store(f"sqlite:///{db}")
    yield store, db
    store.close()


def _grid(algos, steps, seeds, overrides=()):
    import suites
    from algorithms import registry
    from algorithms.config import apply_overrides
    from bench.run.grid import make_grid

    specs = [(s.id, dataclasses.replace(apply_overrides(s.config(), [f"total_steps={steps}", *overrides]), algo=s.id))
             for s in registry.expand(algos)]
    return make_grid(specs, list(suites.get_suite("pybullet").env_ids), list(range(seeds)), suite="pybullet")


def test_the_estimate_of_the_recorded_runs_own_configs_is_within_25_percent(recorded):
    store, _ = recorded
    runs = {r["id"]: r for r in store.runs(status="done")}
    wall = {r["run_id"]: r["wall_s"] for r in store.run_stats_frame().to_dict("records")}
    from bench.run.grid import RunSpec

    todo = [RunSpec(r["id"], r["algo"], r["env"], r["seed"], r["config"], r.get("suite")) for r in runs.values()]
    e = est.estimate(todo, 2, calibration=[store])  # priced as if none had run yet
    assert e.basis["database"] == len(todo) == 480
    per_algo: dict[str, list[float]] = {}
    for run_id, seconds in e.per_run.items():
        got = per_algo.setdefault(runs[run_id]["algo"], [0.0, 0.0])
        got[0], got[1] = got[0] + seconds, got[1] + wall[run_id]
    assert len(per_algo) == 12
    for algo, (estimated, measured) in per_algo.items():
        assert abs(estimated / measured - 1) <= 0.25, (algo, estimated, measured)


def test_the_recorded_5k_runs_price_the_100k_campaign(recorded):
    store, _ = recorded
    protocol = ["start_steps=10000", "eval_every=5000", "eval_episodes=10"]
    grid = _grid("ddpg,mmddpg-8-avg,td3", 100_000, 2, protocol)
    e = est.estimate(grid, 2, calibration=[store])
    assert e.basis == {"database": len(grid), "database, other tasks": 0, "speeds file": 0, "scaled": 0}
    seconds = {(s.algo, s.env): e.per_run[s.run_id] for s in grid if s.seed == 0}
    for env in {env for _, env in seconds}:
        assert seconds["ddpg", env] < seconds["mmddpg-8-avg", env], env  # 1 backup against 8
    assert e.by_algo["ddpg"][0] < e.by_algo["mmddpg-8-avg"][0]
    from bench.run.grid import RunSpec

    own = [RunSpec(r["id"], r["algo"], r["env"], r["seed"], r["config"], r.get("suite"))
           for r in store.runs(status="done")
           if r["seed"] == 0 and r["algo"] in ("ddpg", "mmddpg-8-avg", "td3") and r["suite"] == "pybullet"]
    e5 = est.estimate(own, 1, calibration=[store])
    short = {(s.algo, s.env): e5.per_run[s.run_id] for s in own}
    for pair, long_s in seconds.items():  # 20x the steps, 10,000 random ones, 10-episode evaluations
        assert 8 * short[pair] < long_s < 40 * short[pair], pair


def test_cli_estimate_calibrates_from_another_database(recorded, tmp_path):
    from tests.test_cli import bench

    _, db = recorded
    grid = ["run", "--envs", "HopperBulletEnv-v0", "--algos", "ddpg,td3", "--seeds", "2", "--steps", "100000",
            "--out", str(tmp_path / "new"), "--estimate"]
    alone = bench(tmp_path, *grid)
    assert alone.returncode == 0 and "from finished runs" not in alone.stdout  # no run in its own database
    assert "2 from bench/run/speeds.json, 2 scaled from HalfCheetahBulletEnv-v0" in alone.stdout, alone.stdout
    r = bench(tmp_path, *grid, "--calibration-db", f"sqlite:///{db}")
    assert r.returncode == 0, r.stderr
    assert "based on 4 from finished runs of the same config in the database (any budget" in r.stdout, r.stdout
    bad = bench(tmp_path, *grid, "--calibration-db", f"sqlite:///{tmp_path / 'none.db'}")
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "no database" in bad.stderr
    assert "Traceback" not in bad.stderr and not (tmp_path / "new").exists() and not (tmp_path / "none.db").exists()


def test_the_model_counts_what_a_real_run_does(tmp_path):
    """A short real run whose updates start inside its random phase, evaluates off the interval at its end and runs
    the instruments at every second evaluation: the phase counts are the trainer's, and its own rates give back
    its wall time."""
    from bench.run.storage import Store
    from tests.test_cli import bench

    out = tmp_path / "r"
    r = bench(tmp_path, "run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--steps", "500", "--eval-every", "150",
              "--out", str(out), "--workers", "1", "--no-progress", "--no-leaderboard", "--set", "start_steps=200",
              "update_after=50", "update_every=25", "eval_episodes=2", "batch_size=32", "hidden=32,32",
              "instrument_every=2", "diag_every=0")
    assert r.returncode == 0, r.stdout + r.stderr
    with Store(f"sqlite:///{out / 'overbench.db'}") as store:
        (run,) = store.runs(status="done")
        stats = store.run_stats_frame().iloc[0]
        steps = sorted(store.metrics_frame()["step"])
        rates = cm.fit([store])[cm.cost_key("ddpg", run["config"]), "Pendulum-v1"]
    config = run["config"]
    assert cm.update_count(config) == stats["n_update"] == 19 * 25  # blocks at 50, 75, ..., 500
    assert 500 - config["start_steps"] == stats["n_action_selection"]
    assert cm.evaluation_steps(config) == steps == [150, 300, 450, 500] and stats["n_evaluation"] == 4
    assert rates.lengths == [(s, 200.0) for s in steps]  # Pendulum's episodes run to its limit
    assert rates.seconds(config, 200) == pytest.approx(stats["wall_s"], rel=0.02)
