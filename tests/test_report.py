"""``bench findings --readme``: the report (results/README.md), its figures, PROVENANCE.md and the open data.

A synthetic database (4 PyBullet tasks × ddpg, mmddpg-8-avg, td3 × 5 seeds × 4 evaluations, every instrument
column the claims read) built so that each verdict is known: mmddpg-8-avg has learned everywhere, ddpg
everywhere but HopperBulletEnv-v0 (where it stays at the random policy's score), td3 nowhere. So claim 6
(mmddpg-8-avg comparable to TD3) is not testable here, and claims 3–5 (against DDPG) are tested on 3 tasks.
"""

from __future__ import annotations

import gzip
import re

import matplotlib.text
import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa

from algorithms import registry
from bench.cli.docs import prose
from bench.report import (
    campaign_report,
    findings,
    learned,
    opendata,
    palette,
    report_figures,
    stats,
    verdict_table,
)
from bench.report.published import LIBRARY_PYBULLET
from bench.run.schema import metrics_table, run_stats_table
from bench.run.storage import Store

TASKS = ["AntBulletEnv-v0", "HalfCheetahBulletEnv-v0", "HopperBulletEnv-v0", "Walker2DBulletEnv-v0"]
RANDOM = {"AntBulletEnv-v0": 485.0, "HalfCheetahBulletEnv-v0": -1274.0, "HopperBulletEnv-v0": 20.0,
          "Walker2DBulletEnv-v0": 19.0}
STEPS = [1000, 2000, 3000, 4000]
SEEDS = 5
LEVEL = {"mmddpg-8-avg": 0.5, "ddpg": 0.3, "td3": 0.0}
"""Normalised final return of each learner (0: the random policy); ddpg is at 0 on HopperBulletEnv-v0."""
TABLE2 = {"ddpg": (1, 1), "mmddpg-8-avg": (8, 1), "td3": (2, 2)}
CONFIG = {"total_steps": 4000, "eval_every": 1000, "eval_episodes": 5}


def build(url: str) -> Store:
    rng = np.random.default_rng(0)
    store = Store(url)
    for env in TASKS:
        store.set_reference_score(env, "random", RANDOM[env], {"episodes": 10, "seed": 0})
        ref = LIBRARY_PYBULLET[env]["td3"][0]
        for algo, level in LEVEL.items():
            level = 0.0 if (algo, env) == ("ddpg", "HopperBulletEnv-v0") else level
            for seed in range(SEEDS):
                rid = f"{algo}__{env}__s{seed}__synthetic"
                config = {**registry.parse(algo).config().to_dict(), **CONFIG, "seed": seed}  # as bench run stores
                store.upsert_run(rid, algo=algo, env=env, seed=seed, config=config, total_steps=4000)
                store.mark_running(rid, host="host-a", versions={"commit": "abc1234", "torch": "2.13.0",
                                                                 "machine": "x86_64, 2 cores, Test CPU @ 1.00GHz"})
                for i, step in enumerate(STEPS):
                    ret = RANDOM[env] + (ref - RANDOM[env]) * level * (i + 1) / len(STEPS) + rng.normal(0, 5)
                    q = {"ddpg": 100.0, "mmddpg-8-avg": 50.0, "td3": 60.0}[algo] + rng.normal(0, 3)
                    values = {"eval_return": ret, "q_mean": q, "bias_mean": q - 60.0, "diag_backup_1": q,
                              **{f"diag_gap_{k}": 0.5 * k + rng.normal(0, 0.1) for k in range(2, 6)}}
                    if algo == "mmddpg-8-avg":
                        values |= {"exp_gap_8": 4.0 - i + rng.normal(0, 0.1), "exp_offline_8": 1.0,
                                   "exp_online_8": 5.0 - i}
                    store.log_metrics(rid, step, values)
                fp, bp = TABLE2[algo]
                store.log_run_stats(rid, {"fp_per_critic_update": fp, "bp_per_critic_update": bp,
                                          "ms_per_update": {"ddpg": 10.0, "mmddpg-8-avg": 17.0, "td3": 11.0}[algo]
                                          + rng.normal(0, 0.2), "wall_s": 60.0 + seed, "flops_per_update": 1e6})
                store.mark_done(rid)
    store.log_event("ddpg__AntBulletEnv-v0__s0__synthetic",
                    "run ddpg__AntBulletEnv-v0__s0__synthetic: checkpoint from the stored path x (runs.checkpoint)")
    return store


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The synthetic database and the report written from it (README, figures, PROVENANCE.md, open data)."""
    tmp = tmp_path_factory.mktemp("report")
    url = f"sqlite:///{tmp / 'campaign' / 'overbench.db'}"
    build(url).close()
    store = Store(url, read_only=True)
    path, report = findings.write(store, tmp / "campaign", url)
    files, verdicts = campaign_report.write(report, store, tmp / "README.md", tmp / "campaign", path)
    return {"tmp": tmp, "url": url, "store": store, "report": report, "files": files, "verdicts": verdicts,
            "readme": (tmp / "README.md").read_text()}


def verdict_rows(readme: str) -> list[list[str]]:
    """The cells of the README's verdict table (the first table after the rule)."""
    block = readme.split("| # | claim (paper) |")[1].split("\n\n")[0]
    return [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines()[2:]]


def test_the_verdict_table_has_one_row_per_claim_with_one_of_four_words(made):
    rows = verdict_rows(made["readme"])
    assert [r[0].split("]")[0].lstrip("[") for r in rows] == [v.key for v in made["verdicts"]]
    assert [v.key for v in made["verdicts"]] == [str(i) for i in range(1, 12)]
    for r in rows:
        assert r[2].strip("*").startswith(verdict_table.WORDS), r
    words = {v.key: v.word for v in made["verdicts"]}
    assert words["1"] == words["2"] == words["3"] == words["4"] == words["5"] == "confirmed"
    assert words["7"] == words["8"] == "confirmed"
    assert words["9"] == "not testable here" and "holds by construction" in rows[8][2]  # Table II's exact counts
    assert words["11"] == "not testable here"  # no mve or steve runs


def test_a_learner_at_random_level_makes_its_claims_not_testable(made):
    v = {x.key: x for x in made["verdicts"]}
    assert v["6"].word == "not testable here"  # td3 has learned nowhere
    assert v["6"].parts[0].tasks == [] and set(v["6"].parts[0].untested) == set(TASKS)
    beats = v["5"].parts[0]  # mmddpg-8-avg vs ddpg: not on Hopper, where ddpg has not learned
    assert beats.tasks == [t for t in TASKS if t != "HopperBulletEnv-v0"]
    assert "ddpg has not learned" in beats.untested["HopperBulletEnv-v0"]
    assert beats.effect.estimate.tasks == beats.tasks  # the estimate uses the tested tasks only
    row6 = next(r for r in verdict_rows(made["readme"]) if r[0].startswith("[6]"))
    assert "not testable here" in row6[2] and "td3 have learned" in row6[4]


def test_the_learned_rule_by_hand():
    finals = pd.DataFrame({"run_id": [f"r{i}" for i in range(8)], "algo": ["a"] * 4 + ["b"] * 4,
                           "env": ["HopperBulletEnv-v0"] * 8, "seed": [0, 1, 2, 3] * 2,
                           "value": [20.0, 21.0, 19.0, 20.0, 800.0, 820.0, 780.0, 810.0]})
    cells = learned.learned(finals, {"HopperBulletEnv-v0": 20.0})
    a, b = cells[("HopperBulletEnv-v0", "a")], cells[("HopperBulletEnv-v0", "b")]
    assert a.learned is False and a.point == pytest.approx(0.0, abs=1e-3)  # at the random policy's score
    assert b.learned is True and b.point == pytest.approx((802.5 - 20) / (2429 - 20))
    assert learned.testable(cells, ["a", "b"], ["HopperBulletEnv-v0"])[0] == []
    assert learned.testable(cells, ["b"], ["HopperBulletEnv-v0"]) == (["HopperBulletEnv-v0"], {})
    no_scale = learned.learned(finals, {})  # no random-policy score: nothing to judge learning by
    assert no_scale[("HopperBulletEnv-v0", "b")].learned is None


def test_the_open_data_round_trips_to_the_database_rows(made, tmp_path):
    data = made["tmp"] / "campaign" / opendata.NAME
    table = opendata.read(data)
    assert tuple(table.columns) == opendata.COLUMNS
    with made["store"].engine.connect() as conn:
        metrics = pd.DataFrame(conn.execute(sa.select(metrics_table)).all(), columns=["run_id", "step", "metric",
                                                                                      "value"])
        totals = pd.DataFrame(conn.execute(sa.select(run_stats_table)).all(), columns=["run_id", "metric", "value"])
    series = table[table["step"].notna()]
    key = ["run_id", "step", "metric"]
    got = series[[*key, "value"]].astype({"step": int}).sort_values(key).reset_index(drop=True)
    assert got.equals(metrics.sort_values(key).reset_index(drop=True))  # every row, every float exactly
    got = table[table["step"].isna()][["run_id", "metric", "value"]].sort_values(["run_id", "metric"])
    assert got.reset_index(drop=True).equals(totals.sort_values(["run_id", "metric"]).reset_index(drop=True))
    runs = made["store"].runs_frame().set_index("id")
    assert (table["task"] == runs.loc[table["run_id"], "env"].to_numpy()).all()
    assert (table["seed"] == runs.loc[table["run_id"], "seed"].to_numpy()).all()
    again, _ = opendata.write(made["store"], tmp_path / "again.csv.gz")
    assert again.read_bytes() == data.read_bytes()  # deterministic: no name or time in the gzip header
    assert gzip.decompress(data.read_bytes()).startswith(b"run_id,algo,task,seed,step,metric,value\n")


def test_provenance_is_generated_and_the_readme_has_no_process_words(made):
    prov = (made["tmp"] / "campaign" / "PROVENANCE.md").read_text()
    assert "`abc1234`" in prov and "host-a" in prov and "Test CPU" in prov
    assert "1 run(s) resumed from a checkpoint" in prov and "ddpg__AntBulletEnv-v0__s0__synthetic" in prov
    assert prose.process_words(made["readme"]) == [] and prose.process_words(prov) == []  # the docs' rules
    text = re.sub(r"Table I+\b", "", made["readme"])
    for pattern in (r"\bsession", r"\bsitting", r"\bhelper", r"\bissue", r"\bI\b", r"\b[Ww]e\b", r"\b[Oo]urs?\b",
                    r"\d{4}-\d{2}-\d{2}", r"\bGenerated \d"):
        assert not re.search(pattern, text), pattern
    first = made["readme"].split("| # | claim (paper) |")[0]  # the first screen: what ran, the rule
    assert "4,000 environment steps" in first and "5 seeds each" in first and "CPU-hours" in first
    assert "Test CPU @ 1.00GHz" in first and "learned" in first and "by construction" in first


def test_every_figure_is_a_grid_of_tasks_with_at_most_six_curves(made):
    figures = {p.stem for p in made["files"] if p.suffix == ".png"}
    assert {"curves_return", "curves_q", "curves_bias", "claim_backup_gaps", "claim_expansion",
            "claim_compute"} <= figures
    inp = campaign_report.inputs(made["report"])
    figs = [report_figures.curves(inp.frame, "eval_return", ["mmddpg-8-avg", "ddpg", "td3"], TASKS, "return", "t",
                                  inp.cells, zero=True),
            report_figures.backup_gaps(inp.frame, ["mmddpg-8-avg", "ddpg"], TASKS, inp.cells)]
    for fig in figs:
        axes = [ax for ax in fig.axes if ax.get_visible()]
        assert len(axes) == 4 and {ax.get_subplotspec().get_geometry()[:2] for ax in axes} == {(2, 2)}
        assert [ax.get_title() for ax in axes] == TASKS
        assert all(0 < len(report_figures.data_lines(ax)) <= report_figures.MAX_CURVES for ax in axes)
        fig.canvas.draw()  # tick labels exist once drawn
        sizes = [t.get_fontsize() for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text()]
        assert sizes and min(sizes) >= 10
    hopper = dict(zip(TASKS, figs[0].axes))["HopperBulletEnv-v0"]
    styles = {line.get_label(): line.get_linestyle() for line in hopper.get_lines() if line.get_label()[0] != "_"}
    assert styles == {"mmddpg-8-avg": "-", "ddpg": "--", "td3": "--"}  # dashed: not learned there
    with pytest.raises(ValueError, match="at most 6 curves"):
        report_figures.curves(inp.frame, "eval_return", [f"a{i}" for i in range(7)], TASKS, "r", "t")


def test_the_readme_embeds_every_figure_and_the_per_task_tables(made):
    readme, tmp = made["readme"], made["tmp"]
    for target in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", readme):
        assert (tmp / target).is_file(), target
    assert "*uniform random policy*" in readme and "*published reference (SB3 TD3, 1e6 steps)*" in readme
    assert "| `batch_size` |" in readme and "| `n` | 8 | 1 | 1 |" in readme  # every value, per algorithm
    assert "paper Table I, 1e6 steps" in readme and "2,767.1 ± 1,461.4" in readme  # AntPB, MMDDPG(8-avg)


def test_mean_ci_band_and_the_vectorised_mean_by_hand():
    curves = np.array([[0.0, 10.0], [2.0, 14.0]])
    mean, lo, hi = stats.mean_ci_band(curves, reps=4000, rng=np.random.default_rng(0))
    assert mean.tolist() == [1.0, 12.0]
    assert lo.tolist() == pytest.approx([0.0, 10.0]) and hi.tolist() == pytest.approx([2.0, 14.0])  # 2 seeds
    one = stats.mean_ci_band(curves[:1], rng=np.random.default_rng(0))
    assert [a.tolist() for a in one] == [[0.0, 10.0]] * 3
    x = np.random.default_rng(1).normal(size=(6, 3))
    fast = stats.stratified_bootstrap_ci(x, stats.mean_score, reps=300, rng=np.random.default_rng(2))
    slow = stats.stratified_bootstrap_ci(x, lambda m: float(np.mean(m)), reps=300, rng=np.random.default_rng(2))
    assert fast == pytest.approx(slow, abs=1e-12)


def test_one_fixed_colour_and_marker_per_registry_algorithm():
    named = [s.id for s in registry.expand("all")]
    assert set(named) <= set(palette.COLORS) and set(named) <= set(palette.MARKERS)
    assert len({palette.color(a) for a in named}) == len(named)
    assert len({palette.marker(a) for a in named}) == len(named)
    assert palette.color("MMDDPG-8-avg") == palette.COLORS["mmddpg-8-avg"] == "#D55E00"  # Okabe-Ito vermillion
    assert palette.color("td3-5-avg") == palette.color("td3-5-avg") in palette.FALLBACK
