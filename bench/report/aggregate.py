"""Aggregates across tasks (Agarwal et al., NeurIPS 2021): IQM, mean and probability of improvement
of normalised final returns, with 95% stratified-bootstrap CIs.

A run's score on a task is its final return (mean of its last ``last_k`` evaluations; a diverged
run is scored with its filled curve, :mod:`bench.report.model`), normalised per task:

* ``reference`` (default): (score − random) / (reference − random), with the random-policy score
  measured by overbench (stored in the run database) and a published reference score
  (:mod:`bench.report.references`, cited in the caption). The bounds do not depend on which
  algorithms are in the table, so adding one moves no other's score; tasks without both bounds
  are not aggregated (and said so).
* ``minmax`` (an option, labelled): the lowest and highest seed-averaged final return among the
  table's algorithms map to 0 and 1 — data-dependent bounds the bootstrap treats as fixed, so its
  CIs are optimistic, and with two algorithms the scores are 0 and 1 by construction.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from bench.report import stats
from bench.report.model import BASELINE, BOOT_REPS, BOOT_SEED, CONFIDENCE, FEW_CI, LAST_K, Interval, curves
from bench.report.references import published

NORMALISATIONS = ("reference", "minmax")


@dataclass
class Aggregates:
    """Across-task aggregates per algorithm (see :func:`aggregates`)."""

    normalise: str = "reference"
    tasks: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)  # task -> why it is not aggregated
    low: dict[str, float] = field(default_factory=dict)  # task -> normalisation 0
    high: dict[str, float] = field(default_factory=dict)  # task -> normalisation 1
    sources: dict[str, str] = field(default_factory=dict)  # task -> where ``high`` comes from (reference)
    runs: dict[str, int] = field(default_factory=dict)  # algo -> runs per task used
    cut: dict[str, str] = field(default_factory=dict)  # algo -> which runs the equal-count rule left out
    left_out: dict[str, str] = field(default_factory=dict)  # algo -> why it is not aggregated (tasks it lacks)
    iqm: dict[str, Interval] = field(default_factory=dict)
    mean: dict[str, Interval] = field(default_factory=dict)
    poi: dict[str, Interval] = field(default_factory=dict)  # algo -> P(algo > baseline); baseline absent
    baseline: str | None = None


def _rng(statistic: str, algo: str) -> np.random.Generator:
    """A fixed RNG per (statistic, algorithm): adding an algorithm does not move the others' CIs."""
    return np.random.default_rng([BOOT_SEED, zlib.crc32(f"{statistic}:{algo}".encode())])


def _interval(point_lo_hi: tuple[float, float, float], degenerate: bool, runs: int) -> Interval:
    """Rounded to 12 decimals (+ 0.0 turns -0.0 into 0.0), so float noise never prints as -0.00."""
    return Interval(*(float(np.round(v, 12)) + 0.0 for v in point_lo_hi), degenerate=degenerate, runs=runs)


def _bounds(agg: Aggregates, env: str, means: list[float], random: dict[str, float]) -> str | None:
    """Set ``agg.low/high[env]``; return why the task cannot be normalised, or None."""
    if agg.normalise == "minmax":
        if max(means) == min(means):
            return "all algorithms have the same final return (nothing to normalise by)"
        agg.low[env], agg.high[env] = min(means), max(means)
        return None
    ref = published(env)
    if ref is None:
        return "no published reference score for this task (`--normalise minmax` aggregates it)"
    if env not in random:
        return "no random-policy score stored for this task"
    if ref[0] == random[env]:
        return "the reference score equals the random-policy score"
    agg.low[env], agg.high[env], agg.sources[env] = random[env], ref[0], ref[1]
    return None


def cover(counts: dict[str, dict[str, int]], tasks: list[str], baseline: str | None = None) -> tuple[list[str],
                                                                                                    list[str]]:
    """The tasks to aggregate over and the algorithms compared on them.

    ``counts``: algorithm -> task (of ``tasks``) -> its scored runs there. Every algorithm in an aggregate
    must have runs on every task of it, so a partial campaign forces a choice between tasks and
    algorithms. Candidates are all of ``tasks``, each algorithm's own task set, and each algorithm's tasks with
    more than ``FEW_CI`` runs (so one seed of a part in progress does not cut that algorithm to one run per
    task everywhere); each is scored with
    its algorithms cut to their smallest count on it (as :func:`aggregates` cuts them), by the rule of
    :mod:`bench.report.selection`: counts above ``FEW_CI`` first (fewer can only be "not resolved"),
    then the most runs used, then more tasks, then keeping ``baseline``, then the alphabetically first
    task set. Returns ``(tasks, algorithms)``, both sorted; ``([], [])`` without tasks."""
    best = None
    own = [set(c) for c in counts.values()]
    enough = [{t for t, n in c.items() if n > FEW_CI} for c in counts.values()]
    for cand in [set(tasks), *own, *(e for e in enough if e not in own)]:
        algos = sorted(a for a, c in counts.items() if cand and cand <= set(c))
        if not algos:
            continue
        ns = [min(counts[a][t] for t in cand) for a in algos]
        key = (-(min(ns) > FEW_CI), -len(cand) * sum(ns), -len(cand), -(baseline in algos), sorted(cand))
        if best is None or key < best[0]:
            best = (key, sorted(cand), algos)
    return (best[1], best[2]) if best else ([], [])


def aggregates(frame: pd.DataFrame, last_k: int = LAST_K, baseline: str = BASELINE, reps: int = BOOT_REPS,
               normalise: str = "reference", random: dict[str, float] | None = None) -> Aggregates:
    """IQM, mean and probability of improvement of normalised final returns, with 95% CIs.

    * Tasks and algorithms: among the tasks whose bounds exist (others are in ``skipped`` with the
      reason), :func:`cover` picks the tasks and the algorithms with scored runs on all of them;
      tasks it leaves out are in ``skipped``, algorithms in ``left_out``, each with why.
    * Per algorithm a score matrix ``[runs, tasks]`` of its runs in seed order. A stratified
      bootstrap needs the same run count on every task, so it is cut to the algorithm's smallest
      count; what that leaves out is recorded in ``cut`` (and printed), never silently.
    * CIs: :func:`bench.report.stats.stratified_bootstrap_ci` /
      :func:`~bench.report.stats.probability_of_improvement_ci` with ``reps`` replicates and a fixed RNG
      per statistic and algorithm; each :class:`Interval` carries its runs per task (≤ 3 is labelled).
    """
    if normalise not in NORMALISATIONS:
        raise ValueError(f"normalise must be one of {NORMALISATIONS}, got {normalise!r}")
    finals = {key: stats.final_mean(c, min(last_k, c.shape[1])) for key, (_, c) in curves(frame).items()}
    agg = Aggregates(normalise=normalise)
    every = sorted({a for _, a in finals})
    usable = []
    for env in sorted({e for e, _ in finals}):  # reference bounds do not depend on the algorithms
        why = _bounds(agg, env, [], random or {}) if normalise == "reference" else None
        if why:
            agg.skipped[env] = why
        else:
            usable.append(env)
    tasks, algos = cover({a: {e: len(finals[(e, a)]) for e in usable if (e, a) in finals} for a in every}, usable,
                         baseline)
    for env in usable:
        if env not in tasks:
            missing = ", ".join(a for a in algos if (env, a) not in finals)
            few = ", ".join(f"{len(finals[(env, a)])} of {a}" for a in algos  # fewer than it has on the tasks used
                            if (env, a) in finals and len(finals[(env, a)]) < min(len(finals[(t, a)]) for t in tasks))
            why = "; ".join(([f"no scored runs of {missing}"] if missing else [])
                            + ([f"only {few} scored run(s)"] if few else []))
            agg.skipped[env] = (f"{why} (left out so that the aggregates compare "
                                f"{len(algos)} algorithms on {len(tasks)} tasks: the most runs, `cover`)")
    for a in every:
        if a not in algos:
            agg.left_out[a] = "no scored runs on " + ", ".join(t for t in tasks if (t, a) not in finals)
    for env in tasks:
        why = _bounds(agg, env, [float(finals[(env, a)].mean()) for a in algos], random or {}) \
            if normalise == "minmax" else None
        if why:
            agg.skipped[env] = why
        else:
            agg.tasks.append(env)
    if not agg.tasks:
        return agg
    low = np.array([agg.low[t] for t in agg.tasks])
    high = np.array([agg.high[t] for t in agg.tasks])
    scores = {}
    for a in algos:
        counts = {t: len(finals[(t, a)]) for t in agg.tasks}
        n = min(counts.values())
        if max(counts.values()) > n:
            agg.cut[a] = ", ".join(f"{t}: {c - n} of {c}" for t, c in counts.items() if c > n)
        raw = np.stack([finals[(t, a)][:n] for t in agg.tasks], axis=1)  # [runs, tasks]
        scores[a] = stats.normalise(raw, low, high)
        agg.runs[a] = n
        for name, fn, target in (("iqm", stats.iqm, agg.iqm), ("mean", stats.mean_score, agg.mean)):
            ci = stats.stratified_bootstrap_ci(scores[a], fn, reps=reps, confidence=CONFIDENCE,
                                               rng=_rng(name, a))
            target[a] = _interval(ci, degenerate=n == 1, runs=n)
    if baseline in scores:
        agg.baseline = baseline
        for a in algos:
            if a != baseline:
                ci = stats.probability_of_improvement_ci(scores[a], scores[baseline], reps=reps,
                                                         confidence=CONFIDENCE, rng=_rng("poi", a))
                agg.poi[a] = _interval(ci, degenerate=agg.runs[a] == 1 and agg.runs[baseline] == 1,
                                       runs=min(agg.runs[a], agg.runs[baseline]))
    return agg
