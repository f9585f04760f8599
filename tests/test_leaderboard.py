"""The leaderboard from a hand-made database (tests/fixtures/fixture_db.py) against an expected file.

The aggregate functions themselves are checked on tiny arrays in test_stats.py; here: the tables and
aggregates the leaderboard builds from them, by hand, and byte-for-byte regeneration.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main
from bench.report import aggregate, leaderboard, model
from tests.fixtures import fixture_db

EXPECTED = Path(__file__).parent / "fixtures" / "leaderboard_expected.md"
"""Regenerate (then read it!) with: python -m tests.test_leaderboard"""


def without_date(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.startswith("- Generated:"))


@pytest.fixture(scope="module")
def db(tmp_path_factory) -> str:
    url = f"sqlite:///{tmp_path_factory.mktemp('db') / 'overbench.db'}"
    fixture_db.build(url).close()
    return url


@pytest.fixture(scope="module")
def loaded(db):
    from bench.run.storage import Store

    store = Store(db)
    (group,) = model.load(store)
    yield group.frame, group, aggregate.aggregates(group.frame, normalise="minmax")
    store.close()


def render_fixture(db: str, out: Path) -> str:
    assert main(["leaderboard", "--db", db, "--out", str(out)]) == 0
    return (out / "leaderboard.md").read_text()


@pytest.fixture(scope="module")
def rendered(db, tmp_path_factory) -> Path:
    """`bench leaderboard` of the fixture database, run once: its --out directory."""
    out = tmp_path_factory.mktemp("res")
    render_fixture(db, out)
    return out


# ------------------------------------------------------------------------------------------------ by hand
def test_table_i_cell_by_hand(loaded):
    frame, _, _ = loaded
    t = model.tables(frame)
    # Hopper / ddpg: seed-mean curve [12, 22, 28, 26]; max 28 at eval 3 where the seeds have 30, 26
    cell = t["max"][("HopperBulletEnv-v0", "ddpg")]
    assert (cell.mean, cell.std, cell.seeds) == (28.0, 2.0, 2)
    # final = mean of the last 3 evals per seed: (20+30+25)/3 = 25, (24+26+27)/3 = 25.667
    final = t["final"][("HopperBulletEnv-v0", "ddpg")]
    assert final.mean == pytest.approx(76 / 3) and final.std == pytest.approx(1 / 3)
    # the failed td3 run reaches no table
    assert not any(algo == "td3" for _, algo in t["max"])


def test_failed_run_is_counted_not_scored(loaded):
    _, group, _ = loaded
    assert group.counts[("HopperBulletEnv-v0", "td3")] == {"done": 0, "diverged": 0, "failed": 1, "unfinished": 0}
    assert group.counts[("HopperBulletEnv-v0", "ddpg")]["done"] == 2
    assert any("failed at step" in n and "boom" in n for n in group.notes)


def test_reference_normalisation_by_hand(loaded):
    frame, group, _ = loaded
    agg = aggregate.aggregates(frame, normalise="reference", random=group.random)
    # Hopper: random 10 (fixture), reference 2429 (SB3 TD3, PyBullet 1e6 steps)
    assert (agg.low["HopperBulletEnv-v0"], agg.high["HopperBulletEnv-v0"]) == (10.0, 2429.0)
    # mmddpg-8-avg finals: 150/3 and 164/3 on Hopper, 101/3 and 107/3 on Walker (random 5, ref 2063)
    expected = [(150 / 3 - 10) / 2419, (164 / 3 - 10) / 2419, (101 / 3 - 5) / 2058, (107 / 3 - 5) / 2058]
    assert agg.mean["mmddpg-8-avg"].point == pytest.approx(sum(expected) / 4)
    # the bounds are fixed: dropping an algorithm moves no other's score
    fewer = aggregate.aggregates(frame[frame["algo"] != "ddpg"], normalise="reference", random=group.random)
    assert fewer.mean["mmddpg-8-avg"].point == agg.mean["mmddpg-8-avg"].point
    assert aggregate.aggregates(frame, normalise="reference").skipped == {
        e: "no random-policy score stored for this task" for e in ("HopperBulletEnv-v0", "Walker2DBulletEnv-v0")}


def test_normalisation_and_probability_of_improvement_by_hand(loaded):
    _, _, agg = loaded
    assert agg.tasks == ["HopperBulletEnv-v0", "Walker2DBulletEnv-v0"] and not agg.skipped
    # Hopper finals: ddpg 25.33 (worst -> 0), mmddpg-8-avg 52.33 (best -> 1)
    assert agg.low["HopperBulletEnv-v0"] == pytest.approx(76 / 3)
    assert agg.high["HopperBulletEnv-v0"] == pytest.approx(157 / 3)
    # mmddpg-8-avg is best on both tasks, so its mean normalised score is exactly 1
    assert agg.mean["mmddpg-8-avg"].point == pytest.approx(1.0)
    # mddpg-5 beats every ddpg run on Hopper and loses every pair on Walker: P = (1 + 0) / 2
    assert agg.poi["mddpg-5"].point == 0.5
    # mmddpg-8-avg wins every Hopper pair; on Walker its finals 101/3, 107/3 meet ddpg's 95/3, 101/3:
    # 3 wins and 1 tie (½) of 4 pairs -> P = (1 + 3.5/4) / 2
    assert agg.poi["mmddpg-8-avg"].point == pytest.approx((1 + 3.5 / 4) / 2)
    assert agg.baseline == "ddpg" and "ddpg" not in agg.poi
    for iv in [*agg.iqm.values(), *agg.mean.values(), *agg.poi.values()]:
        assert iv.lo <= iv.point <= iv.hi and not iv.degenerate


def _sub(group: model.Group, frame: pd.DataFrame) -> model.Group:
    return model.Group(group.label, group.setting, group.runs, frame, group.counts, group.notes, group.random)


def test_single_seed_gives_degenerate_interval_and_says_so(loaded):
    frame, group, _ = loaded
    v = leaderboard.view(_sub(group, frame[frame["seed"] == 0]))
    assert all(iv.degenerate and iv.lo == iv.point == iv.hi for iv in v.agg.iqm.values())
    assert "(no CI)" in leaderboard.render_markdown(v)


def test_cover_picks_the_most_runs_by_hand():
    full, one = "ABCD", "AB"

    def c(tasks, n=5):
        return dict.fromkeys(tasks, n)

    # 4 algorithms × 4 tasks × 5 runs (80) beat 6 × 2 × 5 (60): the algorithms of one suite are left out
    counts = {"x": c(full), "y": c(full), "z": c(full), "w": c(full), "p": c(one), "q": c(one)}
    assert aggregate.cover(counts, list(full)) == (list(full), ["w", "x", "y", "z"])
    # 2 × 4 × 5 (40) lose to 6 × 2 × 5 (60): the tasks only some ran are left out instead
    counts = {"x": c(full), "y": c(full), "z": c(one), "w": c(one), "p": c(one), "q": c(one)}
    assert aggregate.cover(counts, list(full)) == (list(one), ["p", "q", "w", "x", "y", "z"])
    # a tie in runs (2 × 4 = 4 × 2) goes to more tasks ...
    counts = {"x": c(full), "y": c(full), "z": c(one), "w": c(one)}
    assert aggregate.cover(counts, list(full)) == (list(full), ["x", "y"])
    # ... and one run of p and q on C does not pull 4 tasks in at 1 run each: counts above 3 come first
    counts = {"x": c(full), "y": c(full), "p": {**c(one), "C": 1}, "q": {**c(one), "C": 1}}
    assert aggregate.cover(counts, list(full)) == (list(full), ["x", "y"])
    counts = {"x": c(full), "y": c(full), "p": {**c(one), "C": 1}, "q": c(one), "r": c(one), "s": c(one)}
    assert aggregate.cover(counts, list(full)) == (list(one), ["p", "q", "r", "s", "x", "y"])
    # a part in progress: p has 1 run on D, so all four tasks would cut it to 1 run per task; its tasks with
    # more than 3 runs (A, B, C) keep every algorithm at 5
    counts = {"x": c(full), "y": c(full), "p": {**c("ABC"), "D": 1}}
    assert aggregate.cover(counts, list(full)) == (list("ABC"), ["p", "x", "y"])
    # equal runs: the candidate that keeps the baseline
    counts = {"ddpg": c("AB"), "y": c("CD")}
    assert aggregate.cover(counts, list(full), baseline="ddpg") == (["A", "B"], ["ddpg"])
    assert aggregate.cover(counts, list(full)) == (["A", "B"], ["ddpg"])  # else the first task names
    assert aggregate.cover({}, []) == ([], [])


def test_a_task_with_one_run_of_a_part_in_progress_is_left_out_and_says_why():
    """x, y with 5 runs on A, B, C; p with 5 on A, B and 1 on C: the aggregates compare all three on A and B
    at 5 runs each (not p at 1 run per task) and name C's reason: only 1 scored run of p."""
    rows = [(f"{a}{t}{s}", a, t, s, step, float(s + step / 1000 + (a == "y")))
            for a in "xyp" for t in "ABC" for s in range(1 if (a, t) == ("p", "C") else 5) for step in (1, 2)]
    frame = pd.DataFrame(rows, columns=["run_id", "algo", "env", "seed", "step", "eval_return"])
    agg = aggregate.aggregates(frame, baseline="x", normalise="minmax", reps=200)
    assert agg.tasks == ["A", "B"] and sorted(agg.iqm) == ["p", "x", "y"] and not agg.left_out
    assert agg.skipped["C"].startswith("only 1 of p scored run(s) (left out so that the aggregates compare 3 "
                                       "algorithms on 2 tasks")


def test_an_algorithm_without_a_task_is_left_out_not_the_task(loaded):
    """The fixture: ddpg, mddpg-5 and mmddpg-8-avg on Hopper and Walker, 2 runs each. Without mddpg-5's Walker
    runs the aggregates keep both tasks and leave mddpg-5 out (2 × 2 × 2 runs > 3 × 1 × 2), and say so; without
    the other two's Walker runs they keep all three on Hopper and say Walker is left out, and why."""
    frame, group, _ = loaded
    walker = frame["env"] == "Walker2DBulletEnv-v0"
    v = leaderboard.view(_sub(group, frame[~(walker & (frame["algo"] == "mddpg-5"))]), normalise="minmax")
    assert v.agg.tasks == ["HopperBulletEnv-v0", "Walker2DBulletEnv-v0"] and sorted(v.agg.iqm) == ["ddpg", "mmddpg-8-avg"]
    assert v.agg.left_out == {"mddpg-5": "no scored runs on Walker2DBulletEnv-v0"}
    md = leaderboard.render_markdown(v)
    assert "- mddpg-5 is not aggregated: no scored runs on Walker2DBulletEnv-v0." in md
    assert "not in the aggregates: mddpg-5" in md
    v = leaderboard.view(_sub(group, frame[~walker | (frame["algo"] == "mddpg-5")]), normalise="minmax")
    assert v.agg.tasks == ["HopperBulletEnv-v0"] and sorted(v.agg.iqm) == ["ddpg", "mddpg-5", "mmddpg-8-avg"]
    assert v.agg.skipped["Walker2DBulletEnv-v0"].startswith("no scored runs of ddpg, mmddpg-8-avg (left out")
    assert "**Across 1 of 2 tasks**" in leaderboard.render_markdown(v)


def test_a_suite_with_algorithms_the_aggregates_leave_out_gets_its_own(loaded):
    """Walker renamed to a MuJoCo task, mddpg-5's runs there dropped: the across-task aggregates keep
    ddpg and mmddpg-8-avg on both tasks; the PyBullet suite's own aggregates (Hopper alone) compare all
    three, in the summary, the Aggregates section and the CSV; the MuJoCo suite adds no algorithm: none."""
    frame, group, _ = loaded
    f = frame.replace({"env": {"Walker2DBulletEnv-v0": "Walker2d-v5"}})
    f = f[~((f["env"] == "Walker2d-v5") & (f["algo"] == "mddpg-5"))]
    v = leaderboard.view(_sub(group, f), normalise="minmax")
    assert sorted(v.agg.iqm) == ["ddpg", "mmddpg-8-avg"] and list(v.agg.left_out) == ["mddpg-5"]
    assert [(name, sub.tasks, sorted(sub.iqm)) for name, sub in v.by_suite] == [
        ("pybullet", ["HopperBulletEnv-v0"], ["ddpg", "mddpg-5", "mmddpg-8-avg"])]
    md = leaderboard.render_markdown(v)
    assert "**pybullet only (1 tasks, 3 algorithms)**" in md and "### pybullet only" in md
    csv = leaderboard.render_csv([v]).splitlines()
    assert any(r.startswith("iqm,suite:pybullet,mddpg-5,") and r.endswith(",HopperBulletEnv-v0") for r in csv)
    assert not any(r.startswith("iqm,all,mddpg-5,") for r in csv)
    assert leaderboard.view(_sub(group, frame), normalise="minmax").by_suite == []  # a complete grid: none
    from bench.report import plots

    assert "not shown (they lack tasks): mddpg-5" in plots._subtitle(v.agg, v.agg.iqm)  # the figure says so too


def test_a_lead_at_the_first_evaluation_says_so(loaded):
    """The summary's leader on maximum return names the step when its maximum is the first evaluation (a
    return reached before most updates, not learning: SAC's 990 on Ant-v5 at step 1,000 in the campaign)."""
    frame, group, _ = loaded
    t = model.tables(frame)
    hop = t["max"][("HopperBulletEnv-v0", "ddpg")]  # max 28 at eval 3 of 4
    steps = sorted(frame.loc[(frame["env"] == "HopperBulletEnv-v0") & (frame["algo"] == "ddpg"), "step"].unique())
    assert (hop.at_step, hop.first_step) == (steps[2], steps[0])
    line = next(x for x in leaderboard._summary(leaderboard.view(group, normalise="minmax"), ["HopperBulletEnv-v0"])
                if "HopperBulletEnv-v0" in x)
    assert "first evaluation" not in line
    first = (frame["env"] == "HopperBulletEnv-v0") & (frame["step"] == steps[0])
    v = leaderboard.view(_sub(group, frame.assign(eval_return=frame["eval_return"].where(~first, 1000.0))),
                         normalise="minmax")
    line = next(x for x in leaderboard._summary(v, ["HopperBulletEnv-v0"]) if "HopperBulletEnv-v0" in x)
    assert f"; at its first evaluation, step {steps[0]:,})" in line


def test_single_algorithm_has_nothing_to_aggregate(loaded):
    frame, group, _ = loaded
    md = leaderboard.render_markdown(leaderboard.view(_sub(group, frame[frame["algo"] == "ddpg"]), normalise="minmax"))
    assert "nothing to aggregate" in md and "all algorithms have the same final return" in md


def test_compute_columns_are_rendered_when_given(loaded):
    _, group, _ = loaded
    compute = pd.DataFrame({"env": ["HopperBulletEnv-v0"], "algo": ["ddpg"],
                            "flops_per_env_step": [12_345_678.0], "ms_per_env_step": [1.5]})
    md = leaderboard.render_markdown(leaderboard.view(group, compute=compute))
    assert "| HopperBulletEnv-v0 | ddpg | 12.35 | 1.500 |" in md
    assert "## Compute cost" not in leaderboard.render_markdown(leaderboard.view(group))
    csv = leaderboard.render_csv([leaderboard.view(group, compute=compute)])
    assert "flops_per_env_step,HopperBulletEnv-v0,ddpg,1.23457e+07," in csv


# ------------------------------------------------------------------------------------------------ files
def test_markdown_equals_expected_file(rendered):
    md = (rendered / "leaderboard.md").read_text()
    assert without_date(md) == without_date(EXPECTED.read_text())
    assert "| HopperBulletEnv-v0 | 28.0 ± 2.0 | 43.0 ± 3.0 | **62.0 ± 2.0** |" in md
    assert sum(line.startswith("- Generated:") for line in md.splitlines()) == 1


def test_regeneration_is_byte_for_byte_except_the_date(db, rendered, tmp_path):
    first, csv = (rendered / "leaderboard.md").read_text(), (rendered / "leaderboard.csv").read_text()
    second = render_fixture(db, tmp_path)  # a fresh directory: nothing to start from but the database
    assert without_date(first) == without_date(second)
    assert (tmp_path / "leaderboard.csv").read_text() == csv
    assert csv.splitlines()[0] == "table,env,algo,mean,std,seeds,setting,tasks"
    assert "n_failed,HopperBulletEnv-v0,td3,1,,,," in csv.splitlines()
    assert any(r.startswith("iqm,all,ddpg,") and r.endswith(",HopperBulletEnv-v0;Walker2DBulletEnv-v0") for r in csv.splitlines())


def test_missing_database_is_bad_input(tmp_path, capsys):
    assert main(["leaderboard", "--db", f"sqlite:///{tmp_path}/none.db", "--out", str(tmp_path)]) == 2
    assert "no database" in capsys.readouterr().err


if __name__ == "__main__":  # regenerate the expected file
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        fixture_db.build(f"sqlite:///{d}/overbench.db").close()
        EXPECTED.write_text(render_fixture(f"sqlite:///{d}/overbench.db", Path(d) / "res"))
    print(f"wrote {EXPECTED}; read it before committing")
