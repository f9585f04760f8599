"""Results a reviewer can trust (issue 9): every run accounted for, like compared with like, names that
mean what they say. Each test is one of the issue's numbered cases."""

from __future__ import annotations

import dataclasses

import pytest

from algorithms import registry
from algorithms.config import Config, ConfigError, apply_overrides
from bench import cli
from bench.cli.common import CAMPAIGN_MARKER
from bench.cli.run import plan_run
from bench.report import leaderboard, model
from bench.run import grid
from bench.run.storage import Store

STEPS = [1000, 2000, 3000, 4000]


def _run(store: Store, algo: str, env: str, seed: int, curve: list[float], config: dict | None = None,
         status: str = "done", step: int | None = None, error: str = "") -> str:
    cfg = {**registry.parse(algo).config().to_dict(), "total_steps": 4000, "eval_every": 1000, "seed": seed,
           **(config or {})}
    rid = grid.run_id_for(algo, env, seed, cfg)
    store.upsert_run(rid, algo=algo, env=env, seed=seed, config=cfg, total_steps=cfg["total_steps"])
    store.mark_running(rid, host="h", versions={})
    for s, ret in zip(STEPS, curve):
        store.log_metrics(rid, s, {"eval_return": float(ret)})
    if status == "done":
        store.mark_done(rid)
    elif status in ("diverged", "failed"):
        store.mark_failed(rid, error, status=status, step=step)
    return rid


@pytest.fixture
def store(tmp_path):
    s = Store(f"sqlite:///{tmp_path / 'overbench.db'}")
    yield s
    s.close()


# 1. diverged and failed runs are accounted for; a diverged run is scored, not dropped --------------------
def test_diverged_run_is_scored_with_the_random_score_and_shown(store):
    env = "Pendulum-v1"
    store.set_reference_score(env, "random", -1200.0)
    for seed in (0, 1):
        _run(store, "ddpg", env, seed, [-1000, -800, -600, -400])
    _run(store, "td3", env, 0, [-900, -700, -500, -300])
    _run(store, "td3", env, 1, [-950], status="diverged", step=1500,
         error="diverged at step 1500: critic loss inf")
    _run(store, "td3", env, 2, [], status="failed", step=10, error="RuntimeError: boom")
    (group,) = model.load(store)
    assert group.counts[(env, "td3")] == {"done": 1, "diverged": 1, "failed": 1, "unfinished": 0}
    v = leaderboard.view(group)
    cell = v.tables["final"][(env, "td3")]
    # seed 0: mean(-700, -500, -300) = -500; seed 1: -950 at 1000, then the random score -1200 at 2000..4000
    assert (cell.seeds, cell.diverged) == (2, 1)
    assert cell.mean == pytest.approx((-500 + -1200) / 2)
    md = leaderboard.render_markdown(v)
    assert "td3 on Pendulum-v1 (seed 1) diverged at step 1,500 (critic loss inf); last evaluation -950.0" in md
    assert "scored as the task's random-policy score -1200.0 at the 3 evaluation(s) after it" in md
    assert "failed at step 10: RuntimeError: boom (not scored)" in md
    assert "| Pendulum-v1 | 2 / 0 / 0 / 0 | 1 / 1 / 1 / 0 |" in md
    assert "(1/2 diverged)" in md


def test_diverged_run_without_random_score_keeps_its_last_evaluation(store):
    _run(store, "ddpg", "Pendulum-v1", 0, [-900, -950], status="diverged", step=2500, error="x")
    (group,) = model.load(store, ensure_random=False)
    rows = group.frame.sort_values("step")["eval_return"].tolist()
    assert rows == [-900, -950, -950, -950]
    assert "its last evaluation (no random-policy score stored)" in group.notes[0]


# 2. unequal budgets are never compared in one row ----------------------------------------------------------
def test_unequal_budgets_split_into_settings(store):
    _run(store, "ddpg", "Pendulum-v1", 0, [-900, -800, -700], config={"total_steps": 3000})
    _run(store, "td3", "Pendulum-v1", 0, [-900, -700, -500, -300])
    groups = model.load(store)
    assert [g.label for g in groups] == ["total_steps=3000", "total_steps=4000"] or \
        sorted(g.label for g in groups) == ["total_steps=3000", "total_steps=4000"]
    assert all(len({a for _, a in g.counts}) == 1 for g in groups)  # one algorithm per setting here
    doc = leaderboard.render_document([leaderboard.view(g, normalise="minmax") for g in groups])
    assert "This database holds runs of 2 settings" in doc
    assert "# Setting 1: total_steps=" in doc and "# Setting 2: total_steps=" in doc
    assert "| Pendulum-v1 | **" in doc and "| ddpg | td3 |" not in doc  # never one row with both


# 3. a run is named by its config ----------------------------------------------------------------------------
def test_set_renames_the_run_by_its_config(tmp_path, capsys):
    args = cli.build_parser().parse_args(["run", "--envs", "Pendulum-v1", "--algos", "ddpg,mddpg-5", "--out",
                                          str(tmp_path), "--set", "n=3", "mixture=avg"])
    specs, _ = plan_run(args)
    assert [s.algo for s in specs] == ["mmddpg-3-avg"]  # both presets became the same algorithm: one run
    assert specs[0].config["algo"] == "mmddpg-3-avg"
    assert "ddpg is mmddpg-3-avg" in capsys.readouterr().err


@pytest.mark.parametrize("algo,sets,name", [
    ("ddpg", ["critics=2", "target_smoothing=true", "policy_delay=2"], "td3"),
    ("td3", ["n=5"], "td3-5"),
    ("ddpg", ["critics=2"], "ddpg+critics=2"),
    ("sac", ["alpha=0.1", "batch_size=256"], "sac+alpha=0.1"),
    ("td3", ["batch_size=256"], "td3"),
])
def test_name_for_describes_every_remedy_axis(algo, sets, name):
    cfg = apply_overrides(registry.parse(algo).config(), sets)
    assert registry.name_for(cfg) == name
    assert registry.parse(name).config().to_dict() | {"batch_size": cfg.batch_size} == cfg.to_dict() | {
        "algo": name}


def test_legacy_run_recorded_under_a_preset_name_is_shown_by_its_config(store):
    cfg = {**registry.parse("mmddpg-3-avg").config().to_dict(), "algo": "ddpg", "total_steps": 4000,
           "eval_every": 1000}
    store.upsert_run("old", algo="ddpg", env="Pendulum-v1", seed=0, config=cfg, total_steps=4000)
    store.log_metrics("old", 1000, {"eval_return": -1.0})
    store.mark_done("old")
    (group,) = model.load(store)
    assert list(group.counts) == [("Pendulum-v1", "mmddpg-3-avg")]
    assert "recorded as ddpg but its config is mmddpg-3-avg" in group.notes[0]


# 4. profile --out creates its folder --------------------------------------------------------------------
def test_profile_out_into_a_new_nested_folder(tmp_path):
    out = tmp_path / "a" / "b" / "c"
    assert cli.main(["profile", "--algos", "ddpg", "--env", "Pendulum-v1", "--updates", "3", "--warmup", "200",
                     "--out", str(out), "--json"]) == 0
    assert (out / "profile.md").is_file()


# 5. run ids hash the full config and a schema version ----------------------------------------------------
def test_run_id_changes_with_every_field_and_the_schema(monkeypatch):
    base = Config().to_dict()
    first = grid.run_id_for("ddpg", "E", 0, base)
    assert grid.run_id_for("ddpg", "E", 0, dict(base)) == first
    changed = {"batch_size": 256, "instrument_every": 0, "gamma": 0.98, "hidden": [64, 64]}
    for key, value in changed.items():
        assert grid.run_id_for("ddpg", "E", 0, {**base, key: value}) != first, key
    monkeypatch.setattr(grid, "CONFIG_SCHEMA", grid.CONFIG_SCHEMA + 1)  # a default's meaning changed
    assert grid.run_id_for("ddpg", "E", 0, base) != first


# 6. schedules that would not learn are rejected ---------------------------------------------------------
@pytest.mark.parametrize("changes,words", [
    ({"update_every": 1, "updates_per_step": 0.5}, "0.5 updates per block"),
    ({"update_every": 3, "updates_per_step": 0.5}, "1.5 updates per block"),
    ({"total_steps": 900, "update_after": 1000}, "no gradient update would run"),
    ({"total_steps": 1040, "update_after": 1001, "update_every": 50}, "no gradient update would run"),
    ({"total_steps": 1050, "update_after": 1000, "update_every": 50, "policy_delay": 101},
     "the actor would never be updated"),
])
def test_schedules_without_learning_are_config_errors(changes, words):
    with pytest.raises(ConfigError, match=words):
        dataclasses.replace(Config(), **changes).validate()
    ok = dataclasses.replace(Config(), update_every=2, updates_per_step=0.5).validate()
    assert ok.update_every * ok.updates_per_step == 1


# 8. the smaller ones --------------------------------------------------------------------------------------
def test_final_caption_says_how_many_evaluations_it_averages(store):
    _run(store, "ddpg", "Pendulum-v1", 0, [-900, -800], config={"total_steps": 2000})
    (group,) = model.load(store)
    md = leaderboard.render_markdown(leaderboard.view(group))
    assert "mean evaluation return of the last 2 evaluations" in md and "last 3" not in md


def test_db_help_names_the_real_default(capsys):
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["run", "--help"])
    assert "sqlite:///<out>/overbench.db" in " ".join(capsys.readouterr().out.split())


def test_the_committed_campaign_folder_refuses_ad_hoc_runs(tmp_path, capsys):
    campaign = tmp_path / "campaign"
    campaign.mkdir()
    (campaign / CAMPAIGN_MARKER).write_text("make campaign\n")
    code = cli.main(["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--out", str(campaign)])
    assert code == 2 and "committed campaign" in capsys.readouterr().err
    assert sorted(p.name for p in campaign.iterdir()) == [CAMPAIGN_MARKER]


def test_the_same_run_under_two_ids_is_counted_once(store):
    rid = _run(store, "ddpg", "Pendulum-v1", 0, [-900, -800, -700, -600])
    row = store.get_run(rid)
    store.upsert_run("ddpg__Pendulum-v1__s0__oldhash", algo="ddpg", env="Pendulum-v1", seed=0,
                     config=row["config"], total_steps=4000)
    store.log_metrics("ddpg__Pendulum-v1__s0__oldhash", 1000, {"eval_return": -5.0})
    store.mark_done("ddpg__Pendulum-v1__s0__oldhash")
    (group,) = model.load(store)
    assert group.counts[("Pendulum-v1", "ddpg")]["done"] == 1
    assert any("same config and seed" in n and "counted once" in n for n in group.notes)


def test_a_missing_evaluation_is_flagged_not_dropped_for_the_whole_cell(store):
    """One seed's NaN evaluation used to drop that step for every seed of the cell (issue 17, promise 9)."""
    store.set_reference_score("Pendulum-v1", "random", -1200.0)
    _run(store, "ddpg", "Pendulum-v1", 0, [-900, -800, -700, -600])
    _run(store, "ddpg", "Pendulum-v1", 1, [-900, -800, -700, float("nan")])
    (group,) = model.load(store)
    steps, curves = model.curves(group.frame)[("Pendulum-v1", "ddpg")]
    assert steps.tolist() == STEPS  # the last evaluation stays for both seeds
    assert curves[1].tolist() == [-900, -800, -700, -1200]
    assert any("evaluation at step 4,000 is missing (NaN); scored as the task's random-policy score -1200.0" in n
               for n in group.notes)
