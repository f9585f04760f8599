"""Estimates, intervals and verdicts, pure functions on frames, for the claims of :mod:`bench.report.claims` (issue 15).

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

**Stability check** (:func:`check`): every verdict is re-derived with :data:`RESEEDS` other bootstrap seeds; a
verdict that changes is flagged *borderline* with the counts, and a claim is re-judged seed by seed.
"""

from __future__ import annotations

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
"""Other bootstrap seeds every verdict is re-derived with (:func:`check`): a verdict that changes with the seed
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
    narrow = frame[["run_id", "algo", "env", "seed", "step", column]].dropna(subset=[column])  # not a wide copy
    for (rid, algo, env, seed), g in narrow.groupby(["run_id", "algo", "env", "seed"]):
        v = g.sort_values("step")[column].to_numpy(dtype=float)
        third = max(1, len(v) // 3)
        v = v[:third] if part == "early" else v[-third:] if part == "late" else v
        rows.append((rid, algo, env, int(seed), float(v.mean())))
    return pd.DataFrame(rows, columns=cols)


def boot_rng(*key: str, reseed: int = 0) -> np.random.Generator:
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
                                             rng=boot_rng("mean", key, algo, reseed=i))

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
                                                        rng=boot_rng("poi", key, a, b, reseed=i))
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


def check(what: str, est: Estimate | None, value: float, direction: str, detail: str = "") -> Row:
    """The checked statement, its verdict by the rule, and the stability check: the verdict re-derived from the
    CI of each of :data:`RESEEDS` other bootstrap seeds (the same runs; only the resampling differs)."""
    if est is None:
        return Row(what, None, value, direction, NO_DATA, detail)
    row = Row(what, est, value, direction, verdict(est.lo, est.hi, value, direction, est.runs), detail)
    if est.reseed is not None and est.runs > FEW_CI:  # with fewer runs the rule says inconclusive whatever the CI
        row.reseeded = [verdict(*est.reseed(i), value, direction, est.runs) for i in range(1, RESEEDS + 1)]
    return row
