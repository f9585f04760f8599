"""The paper's claims as statistics over runs: pure functions, frames in, :class:`Finding` s out (issue 15).

Rendering lives in :mod:`bench.report.findings`. Every number here is a function of the run database's
metrics rows (the instrument columns of :mod:`bench.measure.instruments`) and run stats
(:mod:`bench.measure.compute`); no value is ever filled in where the database has none.

**Per-run scalars.** A run contributes one number per quantity: the mean of that metric over the run's
evaluations (``early``/``late``: over the first / last third of them). Runs are the unit of the bootstrap.

**Intervals.** A quantity of one algorithm is a score matrix ``[runs, tasks]`` (runs in seed order, cut to
one run count for all its tasks, tasks with fewer runs left out, by the rule of :mod:`bench.report.selection`:
:func:`matrix`; two algorithms compared per task share the tasks: :func:`paired`); its estimate is the mean
with a 95 % stratified-bootstrap CI (:func:`bench.report.stats.stratified_bootstrap_ci`). Two algorithms
are compared per task by the probability of improvement P(X > Y) with its CI
(:func:`~bench.report.stats.probability_of_improvement_ci`), which needs no common scale across tasks,
or by the difference of means with independent stratified resampling (:func:`difference_ci`).

**Verdict rule** (:func:`verdict`): a claim "statistic > value" is *confirmed* when the whole CI lies above
the value, *not confirmed* when it lies below, *inconclusive* otherwise (and always with at most
:data:`~bench.report.model.FEW_CI` = 3 runs per task, on the side with fewer for a comparison: a bootstrap of
so few runs understates the uncertainty, as the leaderboard says). "<" mirrors it. "≈" (non-inferiority, claim 3's "comparable"):
not confirmed when the CI of P(X > Y) lies below 0.5, confirmed when its lower end is at least
0.5 − :data:`MARGIN`, inconclusive otherwise. "≤" (non-superiority, claim 6's "no significant benefit") mirrors
"≈": not confirmed when the CI lies above 0.5 (a significant benefit), confirmed when its upper end is at most
0.5 + :data:`MARGIN` (any benefit is within the margin), inconclusive otherwise. Several rows of one claim combine by :func:`combine`.
"""

from __future__ import annotations

import re
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bench.report import stats
from bench.report.model import BOOT_REPS, BOOT_SEED, CONFIDENCE, FEW_CI
from bench.report.selection import Selection, matrix, paired

CONFIRMED, NOT_CONFIRMED, INCONCLUSIVE, NO_DATA = "confirmed", "not confirmed", "inconclusive", "no data at this budget"
MARGIN = 0.2
"""Margin on P(X > Y): "comparable" (claim 3) needs the CI's lower end ≥ 0.3, "no significant benefit"
(claim 6) its upper end ≤ 0.7."""
RESEEDS = 10
"""Other bootstrap seeds every verdict is re-derived with (:func:`_row`): a verdict that changes with the seed
is flagged *borderline* — its deciding CI end sits within the bootstrap's own Monte-Carlo noise of the value."""


@dataclass
class Estimate:
    """A point estimate with its CI and the runs behind it."""

    point: float
    lo: float
    hi: float
    sides: list[Selection]
    """The runs behind it, on the same tasks: one selection for a mean (:func:`matrix`), ``[X, Y]`` for a
    comparison (:func:`paired`); each with its own run count, seeds and tasks left out."""
    reseed: Callable[[int], tuple[float, float]] | None = None
    """i -> (lo, hi): the same CI from the bootstrap with its i-th other seed (i ≥ 1; the stability check)."""

    @property
    def runs(self) -> int:
        """Runs per task of the side with fewest (what the verdict rule's "too few" looks at)."""
        return min(s.runs for s in self.sides)

    @property
    def runs_label(self) -> str:
        """Runs per task: ``"5"``, or per side ``"5/3"`` (X/Y) when they differ."""
        counts = [s.runs for s in self.sides]
        return str(counts[0]) if len(set(counts)) == 1 else "/".join(map(str, counts))

    @property
    def tasks(self) -> list[str]:
        return self.sides[0].tasks

    @property
    def degenerate(self) -> bool:
        """No side has 2 runs per task: the bootstrap has nothing to resample."""
        return all(s.runs < 2 for s in self.sides)


@dataclass
class Row:
    """One checked statement: what, the estimate, the comparison value and direction, the verdict."""

    what: str
    estimate: Estimate | None
    value: float
    direction: str  # ">", "<", "≈" or "≤" (or "=" for exact counts)
    verdict: str
    detail: str = ""
    reseeded: list[str] = field(default_factory=list)
    """The verdict from each of the :data:`RESEEDS` other bootstrap seeds (empty: nothing to resample)."""

    @property
    def verdict_text(self) -> str:
        """The verdict, with the stability check's flag when it is borderline."""
        return self.verdict + _borderline(self.verdict, self.reseeded)


def _borderline(verdict: str, reseeded: list[str]) -> str:
    """' (borderline: of 10 other bootstrap seeds, 3 give confirmed and 2 not confirmed)', or '' when stable."""
    others = Counter(v for v in reseeded if v != verdict)
    if not others:
        return ""
    (v, n), *rest = others.most_common()
    parts = [f"{n} {'gives' if n == 1 else 'give'} {v}", *(f"{m} {w}" for w, m in rest)]
    return f" (borderline: of {len(reseeded)} other bootstrap seeds, {' and '.join(parts)})"


@dataclass
class Finding:
    """One claim of the paper: its rows, an overall verdict and the tables behind it."""

    number: int
    claim: str
    rows: list[Row] = field(default_factory=list)
    verdict: str = NO_DATA
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def reseeded(self) -> list[str]:
        """The claim's verdict under each other bootstrap seed: its rows combined seed by seed (a row with
        nothing to resample keeps its verdict); empty when no row was re-derived."""
        if not any(r.reseeded for r in self.rows):
            return []
        return [combine([r.reseeded[i] if r.reseeded else r.verdict for r in self.rows]) for i in range(RESEEDS)]

    @property
    def verdict_text(self) -> str:
        return self.verdict + _borderline(self.verdict, self.reseeded)


# -- the rule ------------------------------------------------------------------------------------------
def verdict(lo: float, hi: float, value: float, direction: str, runs: int = FEW_CI + 1) -> str:
    """The verdict rule of the module docstring for a CI ``[lo, hi]`` against ``value``."""
    if runs <= FEW_CI or any(map(np.isnan, (lo, hi))):
        return INCONCLUSIVE
    if direction == ">":
        return CONFIRMED if lo > value else NOT_CONFIRMED if hi < value else INCONCLUSIVE
    if direction == "<":
        return CONFIRMED if hi < value else NOT_CONFIRMED if lo > value else INCONCLUSIVE
    if direction == "≈":
        return NOT_CONFIRMED if hi < value else CONFIRMED if lo >= value - MARGIN else INCONCLUSIVE
    if direction == "≤":
        return NOT_CONFIRMED if lo > value else CONFIRMED if hi <= value + MARGIN else INCONCLUSIVE
    raise ValueError(f"direction must be '>', '<', '≈' or '≤', got {direction!r}")


def combine(verdicts: list[str]) -> str:
    """One verdict for a claim over several rows: no rows → no data; any not confirmed → not confirmed;
    all confirmed → confirmed; else inconclusive (rows without data are left out)."""
    have = [v for v in verdicts if v != NO_DATA]
    if not have:
        return NO_DATA
    if NOT_CONFIRMED in have:
        return NOT_CONFIRMED
    return CONFIRMED if all(v == CONFIRMED for v in have) else INCONCLUSIVE


# -- per-run scalars and matrices ----------------------------------------------------------------------
def per_run(frame: pd.DataFrame, column: str, part: str = "all") -> pd.DataFrame:
    """``run_id, algo, env, seed, value``: per run the mean of ``column`` over its evaluations (NaN rows
    left out), over all of them or the ``early`` / ``late`` third (at least one evaluation each)."""
    cols = ["run_id", "algo", "env", "seed", "value"]
    if column not in frame or not len(frame):
        return pd.DataFrame(columns=cols)
    rows = []
    for (rid, algo, env, seed), g in frame.dropna(subset=[column]).groupby(["run_id", "algo", "env", "seed"]):
        v = g.sort_values("step")[column].to_numpy(dtype=float)
        third = max(1, len(v) // 3)
        v = v[:third] if part == "early" else v[-third:] if part == "late" else v
        rows.append((rid, algo, env, int(seed), float(v.mean())))
    return pd.DataFrame(rows, columns=cols)


def _rng(*key: str, reseed: int = 0) -> np.random.Generator:
    """The bootstrap's fixed RNG for one quantity (``key``); ``reseed`` i ≥ 1: its i-th other seed."""
    base = [BOOT_SEED, zlib.crc32(":".join(key).encode())]
    return np.random.default_rng(base + [reseed] if reseed else base)


def mean_ci(values: pd.DataFrame, algo: str, key: str = "", reps: int = BOOT_REPS) -> Estimate | None:
    """Mean over ``algo``'s runs and tasks with a stratified-bootstrap CI; None without values."""
    sel = matrix(values, algo)
    if not sel.tasks:
        return None

    def ci(i: int = 0) -> tuple[float, float, float]:
        return stats.stratified_bootstrap_ci(sel.values, stats.mean_score, reps=reps, confidence=CONFIDENCE,
                                             rng=_rng("mean", key, algo, reseed=i))

    point, lo, hi = ci()
    return Estimate(point, lo, hi, [sel], lambda i: ci(i)[1:])


def poi_ci(values: pd.DataFrame, x: str, y: str, key: str = "", reps: int = BOOT_REPS) -> Estimate | None:
    """P(X > Y) over the tasks both have (:func:`paired`), with its CI; None when they share no task.

    One quantity, one interval: ``key`` names the measure (``values``' quantity), and the bootstrap runs on the
    pair in sorted order with an RNG keyed by (measure, pair), so every claim row and table asking for
    P(X > Y) on one measure prints the same CI, and P(Y > X) is its mirror (1 − P, [1 − hi, 1 − lo]: ties
    count ½ and percentiles interpolate linearly, so the mirror is exact)."""
    a, b = sorted((x, y))
    sa, sb = paired(values, a, b)
    if not sa.tasks:
        return None
    flip = (a, b) != (x, y)

    def ci(i: int = 0) -> tuple[float, float, float]:
        p, lo, hi = stats.probability_of_improvement_ci(sa.values, sb.values, reps=reps, confidence=CONFIDENCE,
                                                        rng=_rng("poi", key, a, b, reseed=i))
        return (1.0 - p, 1.0 - hi, 1.0 - lo) if flip else (p, lo, hi)

    point, lo, hi = ci()
    return Estimate(point, lo, hi, [sb, sa] if flip else [sa, sb], lambda i: ci(i)[1:])


def difference_ci(x: np.ndarray, y: np.ndarray, *, reps: int = BOOT_REPS, confidence: float = CONFIDENCE,
                  rng: np.random.Generator) -> tuple[float, float, float]:
    """mean(x) − mean(y) for ``x [runs_x, tasks]``, ``y [runs_y, tasks]``, with a percentile CI from
    independent stratified resampling of both (as :func:`stats.probability_of_improvement_ci` resamples)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    point = float(x.mean() - y.mean())
    xb = x[rng.integers(0, x.shape[0], size=(reps, *x.shape)), np.arange(x.shape[1])]
    yb = y[rng.integers(0, y.shape[0], size=(reps, *y.shape)), np.arange(y.shape[1])]
    reps_ = xb.mean(axis=(1, 2)) - yb.mean(axis=(1, 2))
    alpha = 1.0 - confidence
    lo, hi = np.percentile(reps_, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return point, float(lo), float(hi)


def _row(what: str, est: Estimate | None, value: float, direction: str, detail: str = "") -> Row:
    """The checked statement, its verdict by the rule, and the stability check: the verdict re-derived from the
    CI of each of :data:`RESEEDS` other bootstrap seeds (the same runs; only the resampling differs)."""
    if est is None:
        return Row(what, None, value, direction, NO_DATA, detail)
    row = Row(what, est, value, direction, verdict(est.lo, est.hi, value, direction, est.runs), detail)
    if est.reseed is not None and est.runs > FEW_CI:  # with fewer runs the rule says inconclusive whatever the CI
        row.reseeded = [verdict(*est.reseed(i), value, direction, est.runs) for i in range(1, RESEEDS + 1)]
    return row


def _cell_table(values: dict[str, pd.DataFrame], algos: list[str]) -> pd.DataFrame:
    """Per (env, algo): mean ± std over runs and n, for each named quantity (columns ``<name>``, ``<name>_std``)."""
    parts = []
    for name, v in values.items():
        v = v[v["algo"].isin(algos)]
        if not len(v):
            continue
        g = v.groupby(["env", "algo"])["value"]
        parts.append(pd.DataFrame({name: g.mean(), f"{name}_std": g.std(ddof=0), f"{name}_n": g.size()}))
    return pd.concat(parts, axis=1).reset_index() if parts else pd.DataFrame()


# -- the claims ----------------------------------------------------------------------------------------
def _is_multistep(algo: str) -> bool:
    return bool(re.fullmatch(r"m{1,2}ddpg-\d+(-\w+)?", algo)) and not re.fullmatch(r"m{1,2}ddpg-1(-\w+)?", algo)


def _ks(frame: pd.DataFrame, prefix: str) -> list[int]:
    return sorted(int(c[len(prefix):]) for c in frame.columns if re.fullmatch(re.escape(prefix) + r"\d+", c))


def claim_backup_gaps(frame: pd.DataFrame, algos: list[str]) -> Finding:
    """(1) Fig. 3: Q̂⁽¹⁾ − Q̂⁽ᵏ⁾ (``diag_gap_<k>``) > 0 for every k ≥ 2, and it grows with k (largest k − 2 > 0),
    for DDPG and the multi-step DDPG learners."""
    f = Finding(1, "Multi-step backups are smaller than the 1-step backup and decrease with k (Fig. 3)")
    ks = _ks(frame, "diag_gap_")
    scope = [a for a in algos if a == "ddpg" or _is_multistep(a)]
    if not ks or not scope:
        return f
    values = {f"gap_{k}": per_run(frame, f"diag_gap_{k}") for k in ks}
    for a in scope:
        for k in ks:
            f.rows.append(_row(f"{a}: mean Q̂⁽¹⁾ − Q̂⁽{k}⁾ over training", mean_ci(values[f"gap_{k}"], a, f"gap{k}"), 0, ">"))
        if len(ks) >= 2:
            lo_k, hi_k = ks[0], ks[-1]
            a_lo, a_hi = values[f"gap_{lo_k}"], values[f"gap_{hi_k}"]
            both = a_lo.merge(a_hi, on=["run_id", "algo", "env", "seed"], suffixes=("_a", "_b"))
            both = both.assign(value=both["value_b"] - both["value_a"])
            f.rows.append(_row(f"{a}: gap at k={hi_k} − gap at k={lo_k} (decrease with k)",
                               mean_ci(both, a, f"grow{hi_k}"), 0, ">"))
    f.verdict = combine([r.verdict for r in f.rows])
    f.tables["gaps"] = _cell_table(values, scope)
    f.notes.append(f"k = {', '.join(map(str, ks))} (diag_n of the runs); every learner logs the diagnostic backups "
                   "of its own critic on its diagnostic batch")
    return f


def claim_q_and_bias(frame: pd.DataFrame, algos: list[str]) -> Finding:
    """(2) DDPG's average Q (``q_mean``) is higher than each MDDPG/MMDDPG's, and its bias Q − G (``bias_mean``)
    against Monte-Carlo returns larger: P(DDPG > X) > 0.5 per quantity."""
    f = Finding(2, "DDPG's average Q is higher than MDDPG's and MMDDPG's, and its bias against Monte-Carlo "
                   "returns larger")
    values = {"q_mean": per_run(frame, "q_mean"), "bias_mean": per_run(frame, "bias_mean"),
              "bias_rel_mean": per_run(frame, "bias_rel_mean")}
    others = [a for a in algos if _is_multistep(a)]
    if "ddpg" not in algos or not others:
        return f
    for quantity, label in (("q_mean", "average Q(s, a) over training batches"),
                            ("bias_mean", "bias Q − G at evaluation states")):
        for a in others:
            f.rows.append(_row(f"P(ddpg > {a}) on {label}", poi_ci(values[quantity], "ddpg", a, quantity), 0.5, ">"))
    f.verdict = combine([r.verdict for r in f.rows])
    f.tables["q_bias"] = _cell_table(values, ["ddpg", *others])
    return f


def claim_returns(finals: pd.DataFrame, algos: list[str]) -> Finding:
    """(3) MMDDPG(8-avg) beats DDPG (P > 0.5) and is comparable to TD3 (non-inferior, rule "≈") on final return."""
    f = Finding(3, "MMDDPG(8-avg) beats DDPG and is comparable to TD3 in return")
    x = "mmddpg-8-avg"
    if x not in algos:
        return f
    if "ddpg" in algos:
        f.rows.append(_row(f"P({x} > ddpg) on final return", poi_ci(finals, x, "ddpg", "final"), 0.5, ">"))
    if "td3" in algos:
        f.rows.append(_row(f"P({x} > td3) on final return (comparable: CI not below 0.5, lower end ≥ "
                           f"{0.5 - MARGIN:.1f})", poi_ci(finals, x, "td3", "final"), 0.5, "≈"))
    f.verdict = combine([r.verdict for r in f.rows])
    f.tables["final"] = _cell_table({"final_return": finals}, sorted({x, "ddpg", "td3"} & set(algos)))
    return f


def claim_expansion(frame: pd.DataFrame, algos: list[str]) -> Finding:
    """(4) Fig. 5: the online − offline expansion gap (``exp_gap_<K>``, K the largest logged k) is positive
    early (offline underestimates) and shrinks: early − late > 0, for the multi-step DDPG learners."""
    f = Finding(4, "The offline expansion underestimates the online expansion early, and the gap shrinks (Fig. 5)")
    scope = [a for a in algos if _is_multistep(a)]
    if not scope:
        return f
    parts: dict[str, list[pd.DataFrame]] = {"early_gap": [], "late_gap": []}
    for a in scope:
        mine = frame[frame["algo"] == a]
        ks = [k for k in _ks(mine, "exp_gap_") if k >= 2 and mine[f"exp_gap_{k}"].notna().any()]
        if not ks:
            f.rows.append(_row(f"{a}: online − offline expansion gap", None, 0, ">"))
            continue
        k = ks[-1]  # its largest logged k: max(n, diag_n) of the run
        early, late = per_run(mine, f"exp_gap_{k}", "early"), per_run(mine, f"exp_gap_{k}", "late")
        both = early.merge(late, on=["run_id", "algo", "env", "seed"], suffixes=("_e", "_l"))
        shrink = both.assign(value=both["value_e"] - both["value_l"])
        f.rows.append(_row(f"{a}: early online − offline gap at k={k}", mean_ci(early, a, "early"), 0, ">"))
        f.rows.append(_row(f"{a}: early − late gap at k={k} (shrinks)", mean_ci(shrink, a, "shrink"), 0, ">"))
        parts["early_gap"].append(early)
        parts["late_gap"].append(late)
    f.verdict = combine([r.verdict for r in f.rows])
    if parts["early_gap"]:
        f.tables["expansion"] = _cell_table({n: pd.concat(v) for n, v in parts.items()}, scope)
    f.notes.append("early / late: the first / last third of each run's evaluations; the gap is measured on a "
                   "reservoir of replayed transitions re-simulated from simulator snapshots (README, instruments)")
    return f


def claim_compute(run_stats: pd.DataFrame, algos: list[str], table2) -> Finding:
    """(5) Table II: FP/BP per critic update equal the paper's (exact counts: the verdict is equality), and
    time per update: MDDPG(n) below TD3, MMDDPG(n ≥ 4) above TD3 (difference of means with its CI).

    ``table2``: algo id -> (FP, BP) or None (:func:`bench.measure.compute.analytic_table2`)."""
    f = Finding(5, "Compute per critic update as in Table II (FP/BP), and its cost against TD3")
    if run_stats.empty or "fp_per_critic_update" not in run_stats:
        return f
    rs = run_stats[run_stats["algo"].isin(algos)]
    rows = []
    for a, g in rs.groupby("algo"):
        paper = table2(a)
        fp, bp = g["fp_per_critic_update"].dropna(), g["bp_per_critic_update"].dropna()
        rows.append({"algo": a, "runs": len(g), "fp_min": fp.min(), "fp_max": fp.max(), "bp_min": bp.min(),
                     "bp_max": bp.max(), "paper_fp": paper[0] if paper else np.nan,
                     "paper_bp": paper[1] if paper else np.nan,
                     "ms_per_update": g["ms_per_update"].mean() if "ms_per_update" in g else np.nan,
                     "flops_per_update": g["flops_per_update"].mean() if "flops_per_update" in g else np.nan})
        if paper:
            same = bool(len(fp) and len(bp) and fp.min() == fp.max() == paper[0] and bp.min() == bp.max() == paper[1])
            f.rows.append(Row(f"{a}: FP/BP per critic update = {paper[0]}/{paper[1]} (Table II)", None, 0, "=",
                              CONFIRMED if same else NOT_CONFIRMED,
                              f"measured FP {fp.min():g}–{fp.max():g}, BP {bp.min():g}–{bp.max():g} over {len(g)} run(s)"))
    f.tables["compute"] = pd.DataFrame(rows)
    timing = rs.rename(columns={"ms_per_update": "value"})[["run_id", "algo", "env", "seed", "value"]].dropna(
        subset=["value"]) if "ms_per_update" in rs else pd.DataFrame(columns=["run_id", "algo", "env", "seed", "value"])
    if "td3" in set(timing["algo"]):
        for a in sorted(set(timing["algo"])):
            m = re.fullmatch(r"(m{1,2})ddpg-(\d+)(?:-(\w+))?", a)
            if not m or (m.group(1) == "mm" and (int(m.group(2)) < 4 or m.group(3) not in ("avg", "min"))):
                continue
            direction = "<" if m.group(1) == "m" else ">"
            sx, sy = paired(timing, a, "td3")
            if not sx.tasks:
                continue
            point, lo, hi = difference_ci(sx.values, sy.values, rng=_rng("ms", a))
            est = Estimate(point, lo, hi, [sx, sy], lambda i, sx=sx, sy=sy, a=a: difference_ci(
                sx.values, sy.values, rng=_rng("ms", a, reseed=i))[1:])
            f.rows.append(_row(f"{a} − td3: ms per update (paper: {'less' if direction == '<' else 'more'})",
                               est, 0.0, direction))
    f.verdict = combine([r.verdict for r in f.rows])
    f.notes.append("FP/BP are counted by the compute instrument (logical propagations per critic update); "
                   "times are wall-clock on the machine that ran each run, so a loaded machine moves them")
    return f


def claim_others(frame: pd.DataFrame, finals: pd.DataFrame, run_stats: pd.DataFrame, algos: list[str]) -> Finding:
    """(6) MVE, STEVE, REDQ and TQC on the same measures. The paper's one claim about them: MVE and STEVE
    provide no significant benefit over MMDDPG(8-avg) and TD3 (Sec. VI, 'Comparison of Multi-step Expansion
    Methods'; non-superiority of P(X > Y) on final return, rule "≤"); REDQ/TQC are not in it, so they only get
    the "stand" table."""
    f = Finding(6, "Where MVE/STEVE (paper: no significant benefit over MMDDPG(8-avg) and TD3), REDQ and TQC stand")
    scope = [a for a in ("mve", "steve", "redq", "tqc") if a in algos]
    if not scope:
        return f
    for a in (x for x in scope if x in ("mve", "steve")):
        for y in ("mmddpg-8-avg", "td3"):
            if y in algos:
                f.rows.append(_row(f"P({a} > {y}) on final return (no significant benefit: CI not above 0.5, "
                                   f"upper end ≤ {0.5 + MARGIN:.1f})", poi_ci(finals, a, y, "final"), 0.5, "≤"))
    f.verdict = combine([r.verdict for r in f.rows])
    stand = []
    q, bias = per_run(frame, "q_mean"), per_run(frame, "bias_mean")
    for a in scope:
        for y in ("ddpg", "mmddpg-8-avg", "td3"):
            if y in algos:
                for name, key, values in (("final return", "final", finals), ("average Q", "q_mean", q),
                                          ("bias Q − G", "bias_mean", bias)):
                    est = poi_ci(values, a, y, key)  # the keys of claims (2) and (3): one CI per quantity
                    if est is not None:
                        stand.append({"algo": a, "against": y, "measure": name, "P": est.point, "lo": est.lo,
                                      "hi": est.hi, "runs": est.runs_label, "tasks": len(est.tasks)})
    f.tables["stand"] = pd.DataFrame(stand)
    if not run_stats.empty and "ms_per_update" in run_stats:
        f.tables["cost"] = (run_stats[run_stats["algo"].isin([*scope, "ddpg", "td3", "mmddpg-8-avg"])]
                            .groupby("algo")[["ms_per_update", "flops_per_update"]].mean().reset_index())
    return f
