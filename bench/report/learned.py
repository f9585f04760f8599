"""Which learners have learned, per task: the report's condition for testing a claim there.

A claim about how learners behave while they learn (their backups, their average Q, their returns) says nothing
on a task where one of them has not learned: two policies at the random policy's level are alike whatever the
paper says of them. So a claim is tested on a task only where every learner it names has **learned**, by this
rule:

    a learner has learned on a task when the mean over its runs of the normalised final return is at least
    :data:`MARGIN` (a tenth of the way from the uniform-random policy to the published reference) and the 95 %
    bootstrap CI of that mean lies above 0 (the random policy's level).

A run's final return is the mean of its last :data:`~bench.report.model.LAST_K` evaluation returns; normalised
per task, (final − random) / (reference − random), with the random-policy score measured by overbench
(:mod:`bench.measure.reference`, stored in the database) and the published reference of
:mod:`bench.report.references` (a 1e6-step result). Without both there is no scale to judge by: the learner's
state on that task is unknown and no claim is tested there.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import pandas as pd

from bench.report import stats
from bench.report.model import BOOT_REPS, BOOT_SEED, CONFIDENCE
from bench.report.references import published

MARGIN = 0.10
"""The normalised final return a learner must reach on average (0 = random policy, 1 = published reference)."""


@dataclass
class Learned:
    """One learner on one task: its normalised final return with a 95 % CI, and whether it has learned."""

    point: float
    lo: float
    hi: float
    runs: int
    learned: bool | None
    """None: no random-policy or reference score for the task (nothing to judge by)."""

    def why_not(self, algo: str) -> str:
        """Why a claim naming ``algo`` is not tested on this task ('' when it has learned)."""
        if self.learned:
            return ""
        if self.learned is None:
            return "no random-policy and reference score to judge learning by"
        return (f"{algo} has not learned (normalised final return {self.point:.2f} [{self.lo:.2f}, {self.hi:.2f}], "
                f"{self.runs} runs)")


def normalised_finals(finals: pd.DataFrame, random: dict[str, float]) -> pd.DataFrame:
    """``finals`` (``run_id, algo, env, seed, value``: final returns) with ``value`` normalised per task; tasks
    without a random-policy or reference score, or where the two are equal, are dropped."""
    keep = []
    for env, g in finals.groupby("env"):
        ref = published(env)
        if ref is None or env not in random or ref[0] == random[env]:
            continue
        keep.append(g.assign(value=(g["value"] - random[env]) / (ref[0] - random[env])))
    return pd.concat(keep, ignore_index=True) if keep else finals.iloc[0:0]


def learned(finals: pd.DataFrame, random: dict[str, float], margin: float = MARGIN,
            reps: int = BOOT_REPS) -> dict[tuple[str, str], Learned]:
    """(env, algo) -> :class:`Learned` for every cell of ``finals`` (one row per run: its final return)."""
    norm = normalised_finals(finals, random)
    out: dict[tuple[str, str], Learned] = {}
    for (env, algo), g in finals.groupby(["env", "algo"]):
        mine = norm[(norm["env"] == env) & (norm["algo"] == algo)] if len(norm) else norm
        if not len(mine):
            out[(env, algo)] = Learned(np.nan, np.nan, np.nan, len(g), None)
            continue
        scores = mine.sort_values("seed")["value"].to_numpy(dtype=float)[:, None]  # [runs, 1 task]
        rng = np.random.default_rng([BOOT_SEED, zlib.crc32(f"learned:{env}:{algo}".encode())])
        point, lo, hi = stats.stratified_bootstrap_ci(scores, stats.mean_score, reps=reps, confidence=CONFIDENCE,
                                                      rng=rng)
        out[(env, algo)] = Learned(point, lo, hi, len(scores), bool(point >= margin and lo > 0.0))
    return out


def testable(cells: dict[tuple[str, str], Learned], algos: list[str], tasks: list[str]
             ) -> tuple[list[str], dict[str, str]]:
    """The tasks of ``tasks`` where every one of ``algos`` has learned, and why each other task is not testable."""
    ok, why = [], {}
    for t in tasks:
        reasons = []
        for a in algos:
            cell = cells.get((t, a))
            reasons.append(f"no runs of {a}" if cell is None else cell.why_not(a))
        reasons = [r for r in reasons if r]
        if reasons:
            why[t] = "; ".join(dict.fromkeys(reasons))
        else:
            ok.append(t)
    return ok, why
