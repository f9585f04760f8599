"""``bench findings`` and ``bench run --estimate`` (issue 15).

Hand-made inputs for the verdict rule, the combination of rows, the difference CI, per-run scalars, the run
time model and the schedule; one tiny real database (Pendulum-v1, 4 algorithms × 2 seeds × 400 steps, made
once by ``bench run``) on which every claim section must render numbers that are recomputed here from the
database's own rows.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.report import claims, findings, selection, stats, verdicts
from bench.report import readme as results_readme
from bench.report.selection import Selection
from bench.report.verdicts import CONFIRMED, INCONCLUSIVE, NO_DATA, NOT_CONFIRMED, combine, verdict
from bench.run import estimate as est
from bench.run.storage import Store
from tests.test_cli import bench

PAPER = Path("/work/shared/paper/multistep-ddpg-overestimation.tex")
ALGOS = "ddpg,mmddpg-8-avg,td3,mve"
GRID = ["--envs", "Pendulum-v1", "--algos", ALGOS, "--steps", "400", "--eval-every", "100",
        "--set", "start_steps=100", "update_after=100", "eval_episodes=1", "batch_size=32", "hidden=32,32",
        "diag_every=25", "model_warmup=100", "model_hidden=32,32", "update_every=25"]


# ------------------------------------------------------------------------------------------ the rule
@pytest.mark.parametrize("lo, hi, value, direction, runs, expected", [
    (0.1, 0.9, 0.0, ">", 5, CONFIRMED),          # the whole CI above the value
    (-0.9, -0.1, 0.0, ">", 5, NOT_CONFIRMED),    # the whole CI below
    (-0.1, 0.9, 0.0, ">", 5, INCONCLUSIVE),      # straddles
    (0.0, 0.9, 0.0, ">", 5, INCONCLUSIVE),       # touching is not excluding
    (0.1, 0.9, 0.0, ">", 3, INCONCLUSIVE),       # 3 runs per task: too few to call
    (-0.9, -0.1, 0.0, "<", 5, CONFIRMED),
    (0.1, 0.9, 0.0, "<", 5, NOT_CONFIRMED),
    (0.30, 0.70, 0.5, "≈", 5, CONFIRMED),        # non-inferior: lower end >= 0.5 - 0.2
    (0.55, 0.90, 0.5, "≈", 5, CONFIRMED),        # better counts as comparable
    (0.20, 0.45, 0.5, "≈", 5, NOT_CONFIRMED),    # the CI below 0.5: worse
    (0.25, 0.70, 0.5, "≈", 5, INCONCLUSIVE),     # could be worse by more than the margin
    (0.30, 0.70, 0.5, "≤", 5, CONFIRMED),        # no significant benefit: upper end <= 0.5 + 0.2
    (0.05, 0.40, 0.5, "≤", 5, CONFIRMED),        # worse is no benefit either
    (0.55, 0.90, 0.5, "≤", 5, NOT_CONFIRMED),    # the CI above 0.5: a significant benefit
    (0.35, 0.80, 0.5, "≤", 5, INCONCLUSIVE),     # could be better by more than the margin
    (0.30, 0.60, 0.5, "≤", 3, INCONCLUSIVE),     # too few runs
])
def test_verdict_rule(lo, hi, value, direction, runs, expected):
    assert verdict(lo, hi, value, direction, runs) == expected


def test_verdict_rejects_an_unknown_direction():
    with pytest.raises(ValueError):
        verdict(0, 1, 0, ">=", 5)


@pytest.mark.parametrize("rows, expected", [
    ([], NO_DATA), ([NO_DATA, NO_DATA], NO_DATA), ([CONFIRMED, CONFIRMED], CONFIRMED),
    ([CONFIRMED, INCONCLUSIVE], INCONCLUSIVE), ([CONFIRMED, NOT_CONFIRMED, INCONCLUSIVE], NOT_CONFIRMED),
    ([CONFIRMED, NO_DATA], CONFIRMED),
])
def test_combine(rows, expected):
    assert combine(rows) == expected


def test_difference_ci_by_hand():
    x = np.array([[3.0, 10.0], [3.0, 10.0]])  # constant per task: every resample has the same mean
    y = np.array([[1.0, 4.0], [1.0, 4.0], [1.0, 4.0]])
    point, lo, hi = verdicts.difference_ci(x, y, rng=np.random.default_rng(0))
    assert point == lo == hi == pytest.approx(6.5 - 2.5)
    x = np.array([[0.0], [2.0]])
    point, lo, hi = verdicts.difference_ci(x, np.zeros((1, 1)), reps=4000, rng=np.random.default_rng(1))
    assert point == 1.0 and lo == 0.0 and hi == 2.0  # resamples of {0, 2}: means 0, 1, 2


def test_per_run_thirds_and_matrix_by_hand():
    frame = pd.DataFrame({"run_id": ["a"] * 6 + ["b"] * 3, "algo": "x", "env": ["E"] * 9, "seed": [0] * 6 + [1] * 3,
                          "step": [1, 2, 3, 4, 5, 6, 1, 2, 3], "m": [1, 2, 3, 4, 5, 6, 10, np.nan, 30]})
    everything = verdicts.per_run(frame, "m").set_index("run_id")["value"]
    assert everything.to_dict() == {"a": 3.5, "b": 20.0}  # the NaN row is left out
    assert verdicts.per_run(frame, "m", "early").set_index("run_id")["value"].to_dict() == {"a": 1.5, "b": 10.0}
    assert verdicts.per_run(frame, "m", "late").set_index("run_id")["value"].to_dict() == {"a": 5.5, "b": 30.0}
    sel = selection.matrix(verdicts.per_run(frame, "m"), "x")
    assert sel.values.tolist() == [[3.5], [20.0]] and sel.tasks == ["E"] and sel.seeds == {"E": [0, 1]}
    assert sel.left_out == {}
    assert verdicts.per_run(frame, "absent").empty


def _values(counts: dict[str, dict[str, int]]) -> pd.DataFrame:
    """``algo -> task -> k``: runs of seeds 0..k-1, value 100 × task index + seed (so a cut is visible)."""
    return pd.DataFrame([(a, t, s, 100.0 * i + s) for a, per in counts.items() for i, (t, k) in enumerate(per.items())
                         for s in range(k)], columns=["algo", "env", "seed", "value"])


def test_a_partial_cell_is_left_out_not_cutting_every_task():
    """5 runs on A and B, 2 on C (a cell a partial campaign has not finished): A and B at 5 runs (10 runs covered
    > 3 tasks × 2 = 6), C left out with its 2."""
    sel = selection.matrix(_values({"x": {"A": 5, "B": 5, "C": 2}}), "x")
    assert sel.tasks == ["A", "B"] and sel.values.shape == (5, 2) and sel.seeds["B"] == [0, 1, 2, 3, 4]
    assert sel.values[:, 1].tolist() == [100, 101, 102, 103, 104] and sel.left_out == {"C": 2}
    # all counts at most FEW_CI = 3: the most runs covered, 2 × 3 tasks = 6 > 3 × 1
    assert selection.matrix(_values({"x": {"A": 3, "B": 2, "C": 2}}), "x").tasks == ["A", "B", "C"]


@pytest.mark.parametrize("counts, runs, tasks, left_out", [
    # 4 tasks × 5 + 4 × 3: 24 runs at 3 > 20 at 5, but 3 runs per task is too few for any verdict: 5 on 4 tasks
    ({**{t: 5 for t in "ABCD"}, **{t: 3 for t in "EFGH"}}, 5, list("ABCD"), {t: 3 for t in "EFGH"}),
    ({"A": 4, "B": 2}, 4, ["A"], {"B": 2}),              # above FEW_CI beats 2 runs on 2 tasks (4 runs each way)
    ({"A": 8, "B": 4}, 4, ["A", "B"], {}),               # a tie in runs covered (8 = 4 × 2): the more tasks
    ({"A": 2, "B": 1}, 1, ["A", "B"], {}),               # a tie below FEW_CI too (2 = 1 × 2): the more tasks
    ({**{t: 6 for t in "ABCDEFG"}, "H": 5}, 6, list("ABCDEFG"), {"H": 5}),  # 42 runs > 40 without a plan
])
def test_run_count_rule_by_hand(counts, runs, tasks, left_out):
    sel = selection.matrix(_values({"x": counts}), "x")
    assert (sel.runs, sel.tasks, sel.left_out) == (runs, tasks, left_out)
    assert all(s == list(range(runs)) for s in sel.seeds.values())


def test_planned_runs_cap_the_count():
    """7 tasks × 6 seeds + 1 × 5 with 5 planned: every task at 5 (seeds 0–4), none pushed out by a 6th seed."""
    sel = selection.matrix(_values({"x": {**{t: 6 for t in "ABCDEFG"}, "H": 5}}), "x", max_runs=5)
    assert sel.runs == 5 and sel.tasks == list("ABCDEFGH") and sel.left_out == {}
    assert sel.seeds["A"] == [0, 1, 2, 3, 4] and sel.values[:, 0].tolist() == [0, 1, 2, 3, 4]


def test_a_seed_run_twice_counts_once():
    """Two runs of (x, A, seed 0): one counts (the larger run id), so A has 2 runs, not 3."""
    v = pd.DataFrame({"run_id": ["r0b", "r0a", "r1"], "algo": "x", "env": "A", "seed": [0, 0, 1],
                      "value": [7.0, 5.0, 1.0]})
    sel = selection.matrix(v, "x")
    assert sel.runs == 2 and sel.values[:, 0].tolist() == [7.0, 1.0] and sel.seeds == {"A": [0, 1]}


def test_paired_chooses_both_counts_and_the_tasks_together():
    # y has 1 run on B: (5, 5) on A beats (5, 1) on A, B (1 run per task is too few); C is x's alone
    v = _values({"x": {"A": 5, "B": 5, "C": 2}, "y": {"A": 5, "B": 1}})
    sx, sy = selection.paired(v, "x", "y")
    assert sx.tasks == sy.tasks == ["A"] and sx.values.shape == sy.values.shape == (5, 1)
    assert sx.left_out == {"B": 5, "C": 2} and sy.left_out == {"B": 1, "C": 0}
    # 5 and 4 runs on A and B: both tasks, each side at its own count (5/4), x not cut to y's 4
    sx, sy = selection.paired(_values({"x": {"A": 5, "B": 5}, "y": {"A": 4, "B": 4}}), "x", "y")
    assert (sx.runs, sy.runs, sx.tasks) == (5, 4, ["A", "B"])


@pytest.mark.parametrize("y_counts, tasks, runs", [
    # (6, 1) on A, C covers 2 × 7 = 14 runs, (1, 5) on B, D 12, (1, 1) on all 8: A, C whichever is named first
    ({"A": 1, "B": 5, "C": 1, "D": 5}, ["A", "C"], (6, 1)),
    # (6, 1) on A, C and (1, 6) on B, D tie in everything but the names: the alphabetically first set
    ({"A": 1, "B": 6, "C": 1, "D": 6}, ["A", "C"], (6, 1)),
])
def test_paired_does_not_depend_on_the_order(y_counts, tasks, runs):
    v = _values({"x": {"A": 6, "B": 1, "C": 6, "D": 1}, "y": y_counts})
    sx, sy = selection.paired(v, "x", "y")
    ty, tx = selection.paired(v, "y", "x")
    assert sx.tasks == sy.tasks == tx.tasks == ty.tasks == tasks
    assert (sx.runs, sy.runs) == (tx.runs, ty.runs) == runs
    assert sx.values.tolist() == tx.values.tolist() and sy.values.tolist() == ty.values.tolist()


def test_comparisons_report_the_seeds_of_each_side():
    """poi_ci: x at seeds 0–4, y at 0–2 (5/3 runs) on A, B; the row says so and why it is inconclusive;
    the task only x has is named as left out."""
    est = verdicts.poi_ci(_values({"x": {"A": 5, "B": 5, "C": 4}, "y": {"A": 3, "B": 3}}), "x", "y")
    assert [s.seeds for s in est.sides] == [{"A": [0, 1, 2, 3, 4], "B": [0, 1, 2, 3, 4]}, {"A": [0, 1, 2], "B": [0, 1, 2]}]
    assert est.runs == 3 and est.runs_label == "5/3" and est.tasks == ["A", "B"]
    assert findings._seeds(est) == "x 0–4 / y 0–2 on 2 task(s); left out: C (x 4, y 0 runs)"
    finding = verdicts.Finding(0, "c", [verdicts.check("P(x > y)", est, 0.5, ">")])
    assert "| 5/3 | x 0–4 / y 0–2 on 2 task(s); left out: C (x 4, y 0 runs) | inconclusive (3 run(s) per task: " \
           "too few) |" in "\n".join(findings.finding_lines(finding))
    mean = verdicts.mean_ci(_values({"x": {"A": 5, "B": 5, "C": 3}}), "x")
    assert findings._seeds(mean) == "seeds 0–4 on 2 task(s); left out: C (3 runs)" and mean.runs_label == "5"


def test_claim_compute_drops_missing_times_and_reports_each_sides_seeds():
    """mddpg-4 1 ms per update on seeds 0–3 (seed 4's time missing), td3 2 ms on seeds 0–4: −1 ms, CI [−1, −1],
    over 4/5 runs: confirmed (the paper: less)."""
    rs = pd.DataFrame([(f"{a}{s}", a, "E", s, 1.0, 1.0, np.nan if (a, s) == ("mddpg-4", 4) else ms)
                       for a, ms in (("mddpg-4", 1.0), ("td3", 2.0)) for s in range(5)],
                      columns=["run_id", "algo", "env", "seed", "fp_per_critic_update", "bp_per_critic_update",
                               "ms_per_update"])
    f = claims.claim_compute(rs, ["mddpg-4", "td3"], lambda a: None)
    (row,) = f.rows
    e = row.estimate
    assert (e.point, e.lo, e.hi) == (-1.0, -1.0, -1.0) and row.verdict == CONFIRMED
    assert [s.seeds for s in e.sides] == [{"E": [0, 1, 2, 3]}, {"E": [0, 1, 2, 3, 4]}] and e.runs_label == "4/5"
    assert findings._seeds(e) == "mddpg-4 0–3 / td3 0–4 on 1 task(s)"


def test_no_significant_benefit_of_the_model_expansions_by_hand():
    """Claim 6's rule "≤": mve below td3 in every pair (P = 0) shows no benefit (confirmed); steve above in every
    pair (P = 1, CI [1, 1]) is a significant benefit (not confirmed); so the claim is not confirmed."""
    finals = pd.DataFrame([(f"{a}-{t}-{s}", a, t, s, base + s) for a, base in (("mve", 0.0), ("td3", 100.0),
                                                                               ("steve", 1000.0))
                           for t in ("A", "B") for s in range(5)], columns=["run_id", "algo", "env", "seed", "value"])
    f = claims.claim_others(pd.DataFrame(), finals, pd.DataFrame(), ["mve", "steve", "td3"])
    rows = {r.what.split(" on ")[0]: r for r in f.rows}
    assert set(rows) == {"P(mve > td3)", "P(steve > td3)"}
    mve, steve = rows["P(mve > td3)"], rows["P(steve > td3)"]
    assert (mve.estimate.point, mve.estimate.hi, mve.direction, mve.verdict) == (0.0, 0.0, "≤", CONFIRMED)
    assert (steve.estimate.point, steve.estimate.lo, steve.verdict) == (1.0, 1.0, NOT_CONFIRMED)
    assert f.verdict == NOT_CONFIRMED
    # a tie in every pair (ties count 1/2): P = 0.5, CI [0.5, 0.5]: no benefit (confirmed by "≤"; the
    # "significantly worse" reading "<" would call it inconclusive)
    td3 = finals[finals["algo"] == "td3"].assign(value=100.0)  # one value in every run: every resample ties
    tie = pd.concat([td3.assign(algo="mve", run_id=td3["run_id"] + "m"), td3])
    (row,) = claims.claim_others(pd.DataFrame(), tie, pd.DataFrame(), ["mve", "td3"]).rows
    assert (row.estimate.lo, row.estimate.hi, row.verdict) == (0.5, 0.5, CONFIRMED)
    assert verdict(0.5, 0.5, 0.5, "<") == INCONCLUSIVE
    assert set(f.tables["stand"]["algo"]) == {"mve", "steve"} and set(f.tables["stand"]["against"]) == {"td3"}


def test_one_interval_per_quantity_and_its_exact_mirror():
    """P(X > Y) on one measure gets one CI wherever it is asked for: claim (6)'s row and its "stand" table print
    the same interval (they used differently keyed bootstraps, and P(mve > td3)'s lower end sat on either side
    of 0.5); and P(Y > X) is the exact mirror [1 − hi, 1 − lo]."""
    rng = np.random.default_rng(5)
    finals = pd.DataFrame([(f"{a}-{t}-{s}", a, t, s, rng.normal(0.3 * i, 1.0)) for i, a in
                           enumerate(("td3", "mve", "mmddpg-8-avg")) for t in ("A", "B", "C") for s in range(5)],
                          columns=["run_id", "algo", "env", "seed", "value"])
    xy, yx = verdicts.poi_ci(finals, "mve", "td3", "final"), verdicts.poi_ci(finals, "td3", "mve", "final")
    assert 0 < xy.lo < xy.point < xy.hi < 1
    assert (yx.point, yx.lo, yx.hi) == pytest.approx((1 - xy.point, 1 - xy.hi, 1 - xy.lo), abs=1e-12)
    assert [s.algo for s in yx.sides] == ["td3", "mve"]
    frame = finals.rename(columns={"value": "q_mean"}).assign(bias_mean=finals["value"], step=5000)
    f = claims.claim_others(frame, finals, pd.DataFrame(), ["mve", "td3", "mmddpg-8-avg"])
    stand = f.tables["stand"].set_index(["algo", "against", "measure"])
    for row in f.rows:
        y = "td3" if "> td3)" in row.what else "mmddpg-8-avg"
        t = stand.loc[("mve", y, "final return")]
        assert (row.estimate.point, row.estimate.lo, row.estimate.hi) == (t["P"], t["lo"], t["hi"])


def test_a_verdict_that_changes_with_the_bootstrap_seed_is_flagged_borderline():
    """The primary CI [0.51, 0.6] confirms "> 0.5"; the odd ones of the 10 other seeds give [0.49, 0.6]
    (inconclusive): the row says 5 of 10; a stable row says nothing; seeds that disagree both ways are each
    counted. A claim is judged seed by seed: where both of its borderline rows flip it stays inconclusive, where
    only one does it is confirmed — flipping every borderline row at once would miss that."""
    sel = Selection("x", np.zeros((5, 2)), ["A", "B"])
    odd = lambda i: (0.49, 0.6) if i % 2 else (0.51, 0.6)
    shaky = verdicts.Estimate(0.55, 0.51, 0.6, [sel, sel], odd)
    steady = verdicts.Estimate(0.7, 0.6, 0.8, [sel, sel], lambda i: (0.6 + i / 100, 0.8))
    row, ok = verdicts.check("P(x > y)", shaky, 0.5, ">"), verdicts.check("P(x > z)", steady, 0.5, ">")
    assert (row.verdict, row.reseeded.count(INCONCLUSIVE)) == (CONFIRMED, 5)
    assert row.verdict_text == "confirmed (borderline: of 10 other bootstrap seeds, 5 give inconclusive)"
    assert ok.verdict_text == CONFIRMED and set(ok.reseeded) == {CONFIRMED}
    both = verdicts.check("P", verdicts.Estimate(0.55, 0.45, 0.6, [sel, sel],
                                            lambda i: [(0.51, 0.6), (0.3, 0.45)][i % 2] if i < 6 else (0.45, 0.6)),
                       0.5, ">")
    assert both.verdict_text == ("inconclusive (borderline: of 10 other bootstrap seeds, 3 give not confirmed and "
                                 "2 confirmed)")
    f = verdicts.Finding(3, "c", [row, ok], verdict=verdicts.combine([row.verdict, ok.verdict]))
    assert f.verdict_text == "confirmed (borderline: of 10 other bootstrap seeds, 5 give inconclusive)"
    assert "borderline: of 10 other bootstrap seeds, 5 give" in "\n".join(findings.finding_lines(f))
    # A flips at odd seeds, B at seeds 1 and 2: seed 1 (both) stays inconclusive, seed 2 (B only) is confirmed
    b = verdicts.check("B", verdicts.Estimate(0.55, 0.49, 0.6, [sel, sel], lambda i: (0.51, 0.6) if i in (1, 2)
                                         else (0.49, 0.6)), 0.5, ">")
    g = verdicts.Finding(1, "c", [row, b], verdict=verdicts.combine([row.verdict, b.verdict]))
    assert g.verdict == INCONCLUSIVE and g.reseeded.count(CONFIRMED) == 1
    assert g.verdict_text == "inconclusive (borderline: of 10 other bootstrap seeds, 1 gives confirmed)"
    # too few runs: inconclusive by the rule whatever the seed, nothing to flag; an exact-count row keeps its verdict
    few = verdicts.Estimate(0.55, 0.51, 0.6, [Selection("x", np.zeros((3, 2)), ["A", "B"])] * 2, odd)
    assert verdicts.check("P(x > y)", few, 0.5, ">").reseeded == []
    exact = verdicts.Row("FP/BP", None, 0, "=", CONFIRMED)
    assert verdicts.Finding(5, "c", [exact, ok], verdict=CONFIRMED).verdict_text == CONFIRMED


def test_the_database_line_names_a_packed_copy_beside_it(tmp_path):
    """findings.md's first line names the packed copy beside the database when there is one (`bench findings`
    passes it for a SQLite file with `<file>.xz` beside it), and nothing otherwise."""
    from tests.fixtures import fixture_db

    url = f"sqlite:///{tmp_path / 'overbench.db'}"
    fixture_db.build(url).close()
    store = Store(url)
    report = findings.build(store)
    store.close()
    head = lambda text: next(x for x in text.splitlines() if x.startswith("- Database:"))
    assert head(findings.render(report, url, "overbench.db.xz")).startswith(
        f"- Database: `{url}` (a packed copy `overbench.db.xz` lies beside it: `bench db pack` writes it")
    assert head(findings.render(report, url)).startswith(f"- Database: `{url}`; budget")
    (tmp_path / "overbench.db.xz").touch()
    assert bench(tmp_path, "findings", "--db", url, "--out", str(tmp_path / "f")).returncode == 0
    assert "(a packed copy `overbench.db.xz` lies beside it" in (tmp_path / "f" / "findings.md").read_text()


def test_the_real_intervals_are_reseeded():
    """mean_ci's and poi_ci's other seeds resample afresh (another CI) and P(Y > X)'s are the mirrors of P(X > Y)'s."""
    rng = np.random.default_rng(3)
    v = pd.DataFrame([(f"{a}{t}{s}", a, t, s, rng.normal(0.2 * i, 1.0)) for i, a in enumerate("xy") for t in "AB"
                      for s in range(5)], columns=["run_id", "algo", "env", "seed", "value"])
    m = verdicts.mean_ci(v, "x", "k")
    assert m.reseed(1) != (m.lo, m.hi) and m.reseed(1) != m.reseed(2)
    xy, yx = verdicts.poi_ci(v, "x", "y", "k"), verdicts.poi_ci(v, "y", "x", "k")
    assert any(xy.reseed(i) != (xy.lo, xy.hi) for i in range(1, verdicts.RESEEDS + 1))  # P is discrete: some tie
    for i in (1, 2):
        lo, hi = xy.reseed(i)
        assert yx.reseed(i) == pytest.approx((1 - hi, 1 - lo), abs=1e-12)


def test_claims_without_their_algorithms_say_no_data():
    empty = pd.DataFrame(columns=["run_id", "algo", "env", "seed", "value"])
    assert claims.claim_returns(empty, ["ddpg"]).verdict == NO_DATA
    assert claims.claim_q_and_bias(pd.DataFrame({"algo": ["ddpg"]}), ["ddpg"]).verdict == NO_DATA
    assert claims.claim_others(pd.DataFrame(), empty, pd.DataFrame(), ["ddpg", "td3"]).verdict == NO_DATA
    text = "\n".join(findings.finding_lines(claims.claim_returns(empty, ["ddpg"])))
    assert "No data at this budget" in text and not re.search(r"\d\.\d", text)


# ------------------------------------------------------------------------------------------ the estimate
def test_run_seconds_by_hand():
    config = {"total_steps": 1000, "start_steps": 100, "eval_every": 500, "eval_episodes": 2}
    # 100 random steps, 900 training steps, 2 evaluations x 2 episodes x 200 steps at the random-step time
    assert est.run_seconds(config, 0.001, 0.01, 200) == pytest.approx(0.1 + 9.0 + 800 * 0.001)
    # resumed at step 500: 500 training steps, half the evaluations still to come
    assert est.run_seconds(config, 0.001, 0.01, 200, from_step=500) == pytest.approx(5.0 + 400 * 0.001)


def test_makespan_by_hand():
    assert est.makespan([3, 3, 2, 2, 2], 2) == 7  # longest first: [3, 3] -> [5, 5] -> [7, 5]
    assert est.makespan([3, 3, 2, 2, 2], 10) == 3
    assert est.makespan([], 2) == 0


def test_estimate_from_a_speeds_file_scaled_and_missing():
    from algorithms.registry import parse
    from bench.run.grid import make_grid

    cfg = parse("ddpg").config()
    import dataclasses

    cfg = dataclasses.replace(cfg, total_steps=1000, start_steps=100, eval_every=500, eval_episodes=1)
    specs = make_grid([("ddpg", cfg)], [est.REFERENCE_ENV, "Hopper-v5", "Pendulum-v1"], [0])
    ref = specs[0]
    speeds = {"entries": {
        est.speed_key("ddpg", est.REFERENCE_ENV, ref.config): {"algo": "ddpg", "env": est.REFERENCE_ENV,
                                                               "random_s": 0.002, "train_s": 0.01, "host": "h",
                                                               "commit": "c", "date": "d"},
        est.speed_key("td3", "Hopper-v5", ref.config): {"algo": "td3", "env": "Hopper-v5", "random_s": 0.001,
                                                        "train_s": 0.02, "host": "h", "commit": "c", "date": "d"}}}
    e = est.estimate(specs, 2, speeds=speeds, time_limits={est.REFERENCE_ENV: 1000, "Hopper-v5": 1000,
                                                            "Pendulum-v1": 200})
    assert e.basis == {"database": 0, "database, other tasks": 0, "speeds file": 1, "scaled": 1}
    assert e.missing == ["ddpg on Pendulum-v1"]
    assert e.per_run[ref.run_id] == pytest.approx(100 * 0.002 + 900 * 0.01 + 2 * 1000 * 0.002)
    scaled = 0.01 - 0.002 + 0.001  # ddpg's training step on the reference, with Hopper's env-step time (medians)
    assert e.per_run[specs[1].run_id] == pytest.approx(100 * 0.001 + 900 * scaled + 2 * 1000 * 0.001)
    assert e.cpu_s == pytest.approx(sum(e.per_run.values()))
    line = e.line()
    assert "CPU-hours" in line and "1 from bench/run/speeds.json, 1 scaled from HalfCheetahBulletEnv-v0" in line and "ddpg on Pendulum-v1" in line


def test_estimate_from_other_tasks_in_the_database_by_hand():
    """A config finished on task S only: its time there plus the S -> T difference other configs measured."""
    db = {"tqc|{}": {"S": [0.20, 0.22], "U": [0.30]},
          "ddpg|{}": {"S": [0.10], "T": [0.06]},  # T is 0.04 s per step cheaper than S
          "td3|{}": {"S": [0.12], "T": [0.10], "U": [0.15]},  # ... 0.02 cheaper; U 0.03 dearer than S
          'sac|{"eval_episodes": 10}': {"S": [0.1], "T": [0.9], "U": [0.1]}}  # another protocol: not used
    # from S: 0.21 + median(-0.04, -0.02) = 0.18; from U: 0.30 + (0.10 - 0.15) = 0.25; the median of the two
    assert est._other_tasks(db, "tqc|{}", "T") == pytest.approx((0.18 + 0.25) / 2)
    assert est._other_tasks(db, "tqc|{}", "V") is None  # no config measured on V
    assert est._other_tasks({"tqc|{}": {"S": [0.2]}}, "tqc|{}", "T") is None  # nothing to shift by
    assert est._other_tasks({"tqc|{}": {"S": [0.01]}, "a|{}": {"S": [0.5], "T": [0.1]}}, "tqc|{}", "T") is None  # < 0


class _FakeStore:
    """What :func:`estimate.estimate` reads of a run database: finished runs and their wall_s / env_steps."""

    def __init__(self, rows):  # rows: (spec, wall_s, env_steps)
        self.rows = rows

    def run_stats_frame(self):
        return pd.DataFrame([{"run_id": s.run_id, "wall_s": w, "env_steps": n} for s, w, n in self.rows])

    def runs(self, status=None):
        return [{"id": s.run_id, "algo": s.algo, "env": s.env, "config": s.config, "step": int(n)}
                for s, w, n in self.rows]


def test_estimate_prefers_the_same_task_then_other_tasks_then_the_speeds_file():
    import dataclasses

    from algorithms.registry import parse
    from bench.run.grid import make_grid

    def cfg(algo):
        return dataclasses.replace(parse(algo).config(), total_steps=1000, start_steps=100, eval_every=500,
                                   eval_episodes=1)

    a, b = make_grid([("td3", cfg("td3"))], ["S", "T"], [0, 1]), make_grid([("ddpg", cfg("ddpg"))], ["S", "T"], [0])
    by = {(s.algo, s.env, s.seed): s for s in a + b}
    done = [(by["td3", "S", 0], 200.0, 1000), (by["ddpg", "S", 0], 100.0, 1000), (by["ddpg", "T", 0], 60.0, 1000)]
    todo = [by["td3", "S", 1], by["td3", "T", 0]]
    speeds = {"entries": {est.speed_key("td3", "T", todo[1].config): {
        "algo": "td3", "env": "T", "random_s": 1.0, "train_s": 1.0, "host": "h", "commit": "c", "date": "d"}}}
    e = est.estimate(todo, 1, store=_FakeStore(done), speeds=speeds, time_limits={"S": 10, "T": 10})
    assert e.basis == {"database": 1, "database, other tasks": 1, "speeds file": 0, "scaled": 0}
    assert e.per_run[todo[0].run_id] == pytest.approx(1000 * 0.2)  # seed 0's 0.2 s per step, same task
    assert e.per_run[todo[1].run_id] == pytest.approx(1000 * (0.2 - 0.04))  # S's time, ddpg's S -> T shift
    assert "1 from the same config's finished runs on other tasks" in e.line()
    # without the other config there is no shift: the speeds file's entry for td3 on T
    e = est.estimate(todo, 1, store=_FakeStore(done[:1]), speeds=speeds, time_limits={"S": 10, "T": 10})
    assert e.basis == {"database": 1, "database, other tasks": 0, "speeds file": 1, "scaled": 0}


def test_committed_speeds_file_is_a_measurement():
    data = est.load_speeds()
    assert data["entries"], "bench/run/speeds.json holds no calibration"
    for key, e in data["entries"].items():
        assert key.startswith(f"{e['algo']}|{e['env']}|")
        assert e["train_s"] > 0 and e["random_s"] > 0 and e["host"] and e["date"] and e["steps"] > 0


def test_calibrate_needs_estimate(tmp_path):
    r = bench(tmp_path, "run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--calibrate", "--out", str(tmp_path / "r"))
    assert r.returncode == 2 and "--calibrate needs --estimate" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------------------------------ a real database
ON_ONE_WORKER = pytest.mark.xdist_group("findings-db")
"""The tests of the `campaign` fixture: under `make test`'s pytest-xdist (--dist loadgroup) they share one
worker, so the fixture's real runs (~2 CPU-minutes) are made once, not once per worker."""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A tiny real campaign database (8 runs), its `bench run` output and the `bench findings` output."""
    tmp = tmp_path_factory.mktemp("findings")
    out = tmp / "res"
    estimate = bench(tmp, "run", *GRID, "--seeds", "2", "--out", str(out), "--estimate")
    assert estimate.returncode == 0, estimate.stderr
    assert not out.exists()  # --estimate writes nothing
    run = bench(tmp, "run", *GRID, "--seeds", "2", "--out", str(out), "--workers", "2", "--no-progress",
                "--no-leaderboard", timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    found = bench(tmp, "findings", "--out", str(out), "--readme", str(tmp / "README.md"))
    assert found.returncode == 0, found.stderr
    return {"tmp": tmp, "out": out, "estimate": estimate.stdout, "run": run.stdout, "findings": found.stdout,
            "md": (out / "findings.md").read_text(), "readme": (tmp / "README.md").read_text()}


@ON_ONE_WORKER
def test_estimate_is_printed_before_a_grid_and_uses_the_database(campaign):
    assert re.search(r"estimate: 8 run\(s\) to run, 3,200 env steps", campaign["estimate"])
    assert "estimate: 8 run(s) to run" in campaign["run"]  # every bench run prints it
    again = bench(campaign["tmp"], "run", *GRID, "--seeds", "3", "--out", str(campaign["out"]), "--estimate")
    assert again.returncode == 0, again.stderr
    # seed 2 of each algorithm: the same config as the finished seeds 0 and 1, so their measured speed counts
    assert "4 run(s) to run" in again.stdout and "based on 4 from finished runs of the same config in the database" in again.stdout, again.stdout


@ON_ONE_WORKER
def test_every_claim_section_renders_with_numbers(campaign):
    md = campaign["md"]
    for number in range(1, 7):
        section = md.split(f"## ({number})")[1].split("\n## ")[0]
        assert "**Verdict:" in section
        assert "No data at this budget: the database" not in section, f"claim ({number}) has no data"
        assert re.search(r"\d\.\d", section), f"claim ({number}) shows no number"
    assert "seeds 0,1 on 1 task(s)" in md
    assert "published (paper, 1e6 steps)" in md and "2767.1 ± 1461.4" in md  # Table I, AntPB, MMDDPG(8-avg)
    assert "published (SB3 / sb3-contrib, 1e6 steps)" in md and "| HopperBulletEnv-v0 | tqc | gSDE; top_quantiles" in md


def test_the_libraries_td3_column_is_the_normalisation_reference():
    """The two transcriptions of SB3's PyBullet TD3 table agree (findings' library table, the leaderboard's 1)."""
    from bench.report.published import LIBRARY_PYBULLET
    from bench.report.references import PUBLISHED, SB3_PYBULLET

    assert {env: row["td3"][0] for env, row in LIBRARY_PYBULLET.items()} == {
        env: ref for env, (ref, source) in PUBLISHED.items() if source == SB3_PYBULLET}


@ON_ONE_WORKER
def test_numbers_trace_to_the_database(campaign):
    store = Store(f"sqlite:///{campaign['out'] / 'overbench.db'}")
    report = findings.build(store)
    metrics = store.metrics_frame()
    by = {f.number: f for f in report.findings}
    # (1) ddpg's mean gap at k = 2: per run the mean over its evaluations, then the mean over runs
    gap = metrics[metrics["algo"] == "ddpg"].groupby("run_id")["diag_gap_2"].mean().mean()
    row = next(r for r in by[1].rows if r.what.startswith("ddpg: mean Q̂⁽¹⁾ − Q̂⁽2⁾"))
    assert row.estimate.point == pytest.approx(gap)
    assert findings._num(row.estimate.point) in campaign["md"]
    # (3) P(mmddpg-8-avg > ddpg) on the mean of the last 3 evaluation returns of each run
    final = metrics.sort_values("step").groupby(["algo", "run_id"])["eval_return"].apply(lambda s: s.iloc[-3:].mean())
    x, y = final["mmddpg-8-avg"].to_numpy()[:, None], final["ddpg"].to_numpy()[:, None]
    row = next(r for r in by[3].rows if "> ddpg" in r.what)
    assert row.estimate.point == pytest.approx(stats.probability_of_improvement(x, y))
    # (5) the Table II counts are the run stats'
    rs = store.run_stats_frame()
    table = by[5].tables["compute"].set_index("algo")
    assert table.loc["mmddpg-8-avg", "fp_max"] == rs[rs["algo"] == "mmddpg-8-avg"]["fp_per_critic_update"].max() == 8
    assert table.loc["td3", "bp_min"] == 2
    # (2) average Q per cell is the runs' time-averaged q_mean
    q = by[2].tables["q_bias"].set_index(["env", "algo"]).loc[("Pendulum-v1", "ddpg"), "q_mean"]
    assert q == pytest.approx(metrics[metrics["algo"] == "ddpg"].groupby("run_id")["q_mean"].mean().mean())
    # (4) mmddpg-8-avg's early gap at its own n = 8
    assert any("k=8" in r.what and r.estimate is not None for r in by[4].rows)
    store.close()


@ON_ONE_WORKER
def test_readme_skeleton(campaign):
    """--readme writes the report: its sections, and beside the database PROVENANCE.md, the open data, figures."""
    readme, out = campaign["readme"], campaign["out"]
    assert readme.startswith("# overbench results at 400 environment steps")
    for heading in ("## The claims one by one", "## Learning curves", "## Per-task results", "## Published numbers",
                    "## Hyperparameters", "## Open data", "## Completeness"):
        assert heading in readme
    assert "CPU-hours" in readme.split("## ")[0] and "res/findings.md" in readme and "res/PROVENANCE.md" in readme
    assert (out / "PROVENANCE.md").is_file() and (out / "series.csv.gz").is_file()
    assert (out / "figures" / "curves_return.png").is_file()
    assert "claim 1: Multi-step backups are smaller" in campaign["findings"]  # the report's verdicts on the console
    assert findings.CELL_CAPTION in campaign["md"]  # the per task x algorithm cells stay in findings.md


@ON_ONE_WORKER
def test_readme_counts_the_runs_against_the_plan(campaign):
    """--plan-*: planned cells, scored counts from the DB, the missing ones named; NOTES.md is not the report's."""
    tmp, out = campaign["tmp"], campaign["out"]
    (out / "NOTES.md").write_text("A hand-written reading.\n")
    readme = tmp / "planned" / "README.md"
    r = bench(tmp, "findings", "--out", str(out), "--readme", str(readme), "--plan-suites", "classic",
              "--plan-algos", "ddpg,td3", "--plan-seeds", "3")
    (out / "NOTES.md").unlink()
    assert r.returncode == 0, r.stderr
    text = readme.read_text()
    # classic = Pendulum-v1, MountainCarContinuous-v0, InvertedPendulum-v5; 2 seeds of ddpg and td3 on Pendulum
    assert "3 tasks × 2 algorithms × 3 seeds = 18 runs; **4 of them scored**" in text
    assert "| Pendulum-v1 | **2/3** | **2/3** |" in text and "| MountainCarContinuous-v0 | **0/3** | **0/3** |" in text
    assert "the campaign is **not complete**" in text and "ddpg on 3 task(s)" in text
    assert "A hand-written reading." not in text and "8 scored runs (4 of the 18 planned)" in text
    assert "### Claim 5: MMDDPG(8-avg) beats DDPG in return" in text
    assert "| subject | tasks tested | estimate [95% CI] |" in text


def test_plan_lines_by_hand():
    group = findings.Group(label="", setting={}, runs=pd.DataFrame(), frame=pd.DataFrame(),
                           counts={("A", "x"): {"done": 2, "diverged": 1}, ("B", "x"): {"done": 1, "failed": 2}})
    lines = "\n".join(results_readme.plan_lines(results_readme.Plan(tasks=["A", "B"], algos=["x", "y"], seeds=3), group))
    assert "2 tasks × 2 algorithms × 3 seeds = 12 runs; **4 of them scored**" in lines  # failed runs not scored
    assert "| A | 3/3 | **0/3** |" in lines and "| B | **1/3** | **0/3** |" in lines
    assert "y on 2 task(s); x on B." in lines
    per = results_readme.Plan(tasks=["A", "B"], algos=["x", "y", "z"], seeds={"x": 3, "y": 1, "z": 1})
    lines = "\n".join(results_readme.plan_lines(per, group))  # seeds per algorithm (--plan-seeds x=3,y=1,z=1)
    assert "2 tasks × (1 algorithm × 3 seeds + 2 × 1) = 10 runs; **4 of them scored**" in lines
    assert "| A | 3/3 | **0/1** | **0/1** |" in lines
    done = findings.Group(label="", setting={}, runs=pd.DataFrame(), frame=pd.DataFrame(),
                          counts={("A", "x"): {"done": 5}})
    assert "the campaign is complete" in "\n".join(results_readme.plan_lines(results_readme.Plan(["A"], ["x"], 5), done))


@pytest.mark.parametrize("args, message", [
    (["--plan-seeds", "5"], "go together"),
    (["--plan-suites", "pybullet", "--plan-algos", "all", "--plan-seeds", "0"], "--plan-seeds must be a positive"),
    (["--plan-suites", "nosuch", "--plan-algos", "all", "--plan-seeds", "5"], "valid suites"),
    (["--plan-suites", "pybullet", "--plan-algos", "nosuch", "--plan-seeds", "5"], "nosuch"),
    (["--plan-suites", "pybullet", "--plan-algos", "ddpg,td3", "--plan-seeds", "ddpg=10"], "no seeds for td3"),
    (["--plan-suites", "pybullet", "--plan-algos", "ddpg", "--plan-seeds", "ddpg=10,sac=5"], "names sac, not in"),
    (["--plan-suites", "pybullet", "--plan-algos", "ddpg", "--plan-seeds", "ddpg=x"], "--plan-seeds must be a positive"),
])
def test_plan_flags_bad_input(tmp_path, args, message):
    db = tmp_path / "res"
    db.mkdir()
    Store(f"sqlite:///{db / 'overbench.db'}").close()
    r = bench(tmp_path, "findings", "--out", str(db), "--readme", str(tmp_path / "R.md"), *args)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "R.md").exists()


def test_plan_flags_need_readme(tmp_path):
    (tmp_path / "res").mkdir()
    Store(f"sqlite:///{tmp_path / 'res' / 'overbench.db'}").close()
    r = bench(tmp_path, "findings", "--out", str(tmp_path / "res"), "--plan-suites", "classic", "--plan-algos",
              "ddpg", "--plan-seeds", "5")
    assert r.returncode == 2 and "with --readme" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "res" / "findings.md").exists()


def test_figures_are_matched_to_their_task_by_exact_name(tmp_path):
    """A task id inside another's (Pendulum-v1 in InvertedPendulum-v1) and another setting's folder never
    take a task's row; every embedded link resolves from the README's folder."""
    plots = tmp_path / "out" / "plots"
    (plots / "setting-x").mkdir(parents=True)
    for name in ("learning_curves_Pendulum-v1", "learning_curves_InvertedPendulum-v1", "InvertedPendulum-v1_instr_bias",
                 "aggregate_iqm", "extra", "setting-x/learning_curves_Pendulum-v1", "setting-x/Pendulum-v1_instr_bias"):
        (plots / f"{name}.png").write_bytes(b"")
    readme = tmp_path / "r" / "README.md"
    lines = results_readme.figure_lines(plots, readme, ["Pendulum-v1", "InvertedPendulum-v1"])
    text = "\n".join(lines)
    pend = next(line for line in lines if line.startswith("| Pendulum-v1 |"))
    inv = next(line for line in lines if line.startswith("| InvertedPendulum-v1 |"))
    assert "(../out/plots/learning_curves_Pendulum-v1.png)" in pend and "Inverted" not in pend.split("|", 2)[2]
    assert pend.count("–") == 4  # Pendulum has no instrument figure in this folder (setting-x's is not its)
    assert "learning_curves_InvertedPendulum-v1.png" in inv and "InvertedPendulum-v1_instr_bias.png" in inv
    assert text.index("aggregate_iqm") < text.index("| task |") < text.index("(../out/plots/extra.png)")
    assert "setting-x" not in text
    for target in re.findall(r"\]\(([^)]+)\)", text):
        assert (readme.parent / target).resolve().is_file(), target


def test_leaderboard_and_notes_links_are_rebased_and_its_figures_left_out(tmp_path):
    out, readme = tmp_path / "results" / "campaign", tmp_path / "results" / "README.md"
    text = results_readme.rebase_links("![a](plots/x.png) [b](https://example.org/y) [c](#runs) [d](/abs/z.md)", out,
                                 readme)
    assert text == "![a](campaign/plots/x.png) [b](https://example.org/y) [c](#runs) [d](/abs/z.md)"
    board = "# overbench leaderboard\n\n- Budget: …\n\n## Summary\n\ns\n\n## Runs\n\nr\n\n## Figures\n\n![f](plots/f.png)\n"
    body = "\n".join(results_readme._demote(board))
    assert body.startswith("### Summary") and "### Runs" in body and "Figures" not in body and "Budget" not in body
    two = "# top\n\n- Setting 1: a\n\n# Setting 1: a\n\n- b\n\n## Runs\n\none\n\n# Setting 2: b\n\n## Runs\n\ntwo\n"
    body = "\n".join(results_readme._demote(two))
    assert "one" in body and "two" not in body


def test_findings_without_a_database_is_bad_input(tmp_path):
    r = bench(tmp_path, "findings", "--out", str(tmp_path / "nothing"))
    assert r.returncode == 2 and "no database" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.skipif(not PAPER.exists(), reason="the paper's source is not on this machine")
def test_table_i_is_the_papers():
    """Every published value equals the paper's tabular, row by row (the transcription is checked)."""
    from bench.report.published import TABLE_I, TABLE_I_ALGOS

    tex = PAPER.read_text()
    body = tex.split(r"\label{table:maximum_average_return}")[1].split(r"\end{tabular}")[0]
    for env, (label, row) in TABLE_I.items():
        line = next(ln for ln in body.splitlines() if ln.strip().startswith(label + " ") or
                    ln.strip().startswith(label + "\t") or ln.strip().split("&")[0].strip() == label)
        cells = [c.strip() for c in line.split("&")[1:]]
        for algo, cell in zip(TABLE_I_ALGOS, cells):
            numbers = [float(v) for v in re.findall(r"\d+\.\d+", cell)]
            assert (tuple(numbers) if numbers else None) == row[algo], (env, algo, cell)
