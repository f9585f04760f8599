"""The report's tables (markdown lines): who learned where, per-task returns beside the random and reference
scores, the published numbers beside overbench's, and every hyperparameter the runs used.

Every number is the database's (runs, their configs, metrics and the stored random-policy scores) or, labelled
with its source and budget, a published one (:mod:`bench.report.published`, :mod:`bench.report.references`).
"""

from __future__ import annotations

import json
import re
import zlib

import numpy as np
import pandas as pd

from bench.report import stats
from bench.report.findings import md_table
from bench.report.learned import MARGIN, Learned
from bench.report.model import BOOT_REPS, BOOT_SEED, CONFIDENCE, Group, curves, tables
from bench.report.published import LIBRARY_PYBULLET, LIBRARY_SOURCE, PUBLISHED_STEPS, TABLE_I, TABLE_I_ALGOS
from bench.report.references import published

ORDER = ("mmddpg-8-avg", "ddpg", "td3", "mddpg-5", "sac", "mve", "steve", "mddpg-3", "mmddpg-8-min",
         "mmddpg-8-avg1", "redq", "tqc")
"""The order learners are listed and picked in: the paper's headline comparison first."""


def ordered(algos) -> list[str]:
    """``algos`` in :data:`ORDER`, any others after them, sorted."""
    algos = set(algos)
    return [a for a in ORDER if a in algos] + sorted(algos - set(ORDER))


def _ci(point: float, lo: float, hi: float, fmt: str = ",.1f") -> str:
    return f"{point:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"


def short_source(source: str) -> str:
    """A reference score's source, short: 'SB3 TD3, 1e6 steps', 'TD3 paper, 1e6 steps' (else as given)."""
    from bench.report.references import SB3_PYBULLET, TD3_PAPER

    return {SB3_PYBULLET: "SB3 TD3, 1e6 steps", TD3_PAPER: "TD3 paper, 1e6 steps"}.get(source, source)


def learned_lines(cells: dict[tuple[str, str], Learned], tasks: list[str], algos: list[str]) -> list[str]:
    """Task × learner: the normalised final return and whether the learner has learned (✓) by the rule."""
    def cell(t: str, a: str) -> str:
        c = cells.get((t, a))
        if c is None:
            return "–"
        if c.learned is None:
            return "no scale"
        return f"{c.point:.2f} {'✓' if c.learned else '✗'}"

    return md_table(["task", *algos], [[t, *(cell(t, a) for a in algos)] for t in tasks])


def task_lines(group: Group, finals: pd.DataFrame, cells: dict[tuple[str, str], Learned]) -> list[str]:
    """Per task: each learner's final return (mean over runs, 95 % CI), normalised (95 % CI) and whether it has
    learned, with the random policy's and the reference's scores as rows beside them."""
    lines: list[str] = []
    sources: dict[str, str] = {}
    for t in sorted(finals["env"].unique()) if len(finals) else []:
        rows = []
        for a in ordered(finals.loc[finals["env"] == t, "algo"].unique()):
            v = finals[(finals["env"] == t) & (finals["algo"] == a)].sort_values("seed")["value"].to_numpy(float)
            rng = np.random.default_rng([BOOT_SEED, zlib.crc32(f"final:{t}:{a}".encode())])
            p, lo, hi = stats.stratified_bootstrap_ci(v[:, None], stats.mean_score, reps=BOOT_REPS,
                                                      confidence=CONFIDENCE, rng=rng)
            c = cells.get((t, a))
            norm = _ci(c.point, c.lo, c.hi, ".3f") if c is not None and c.learned is not None else "–"
            said = "–" if c is None or c.learned is None else "yes" if c.learned else "no"
            rows.append([a, str(len(v)), _ci(p, lo, hi), norm, said])
        ref = published(t)
        rnd = group.random.get(t)
        rows.append(["*uniform random policy*", "–", f"{rnd:,.1f}" if rnd is not None else "not stored", "0", "–"])
        rows.append([f"*published reference ({short_source(ref[1])})*" if ref else "*published reference*", "–",
                     f"{ref[0]:,.1f}" if ref else "none", "1", "–"])
        sources.setdefault(short_source(ref[1]) if ref else "", ref[1] if ref else "")
        lines += [f"### {t}", "", *md_table(["learner", "runs", "final return [95% CI]",
                                              "normalised [95% CI]", f"learned (≥ {MARGIN:g}, CI > 0)"], rows)]
    notes = [f"{k}: {v}" for k, v in sources.items() if k and k != v]
    return (["Published references: " + "; ".join(notes) + ". The random policy's score: the return of "
             "uniform random actions, measured by overbench and stored in the run database.", ""] if notes else []) + lines


def published_lines(group: Group, steps: int) -> list[str]:
    """Paper Table I and the SB3 / rl-zoo PyBullet results (1e6 steps) beside overbench's at ``steps``."""
    ours_max = tables(group.frame)["max"] if len(group.frame) else {}
    last = {key: c[:, -1] for key, (_, c) in curves(group.frame).items()} if len(group.frame) else {}
    rows = []
    for t in sorted(group.frame["env"].unique()) if len(group.frame) else []:
        label = TABLE_I.get(t, (None, {}))[0]
        lib = LIBRARY_PYBULLET.get(t, {})
        for a in ordered({*TABLE_I_ALGOS, *lib}):
            paper = TABLE_I.get(t, (None, {}))[1].get(a)
            mine, end = ours_max.get((t, a)), last.get((t, a))
            if paper is None and a not in lib:
                continue
            rows.append([f"{t}" + (f" ({label})" if label else ""), a,
                         f"{paper[0]:,.1f} ± {paper[1]:,.1f}" if paper else "–",
                         f"{lib[a][0]:,} ± {lib[a][1]:,}" if a in lib else "–",
                         f"{mine.mean:,.1f} ± {mine.std:,.1f}" if mine else "no runs",
                         f"{end.mean():,.1f} ± {end.std() / np.sqrt(len(end)):,.1f}" if end is not None else "no runs"])
    head = ["task (paper's name)", "algorithm", "paper Table I, 1e6 steps: max average return ± std",
            "SB3 / rl-zoo, 1e6 steps: last evaluation ± s.e.", f"overbench, {steps:,} steps: max average return ± std",
            f"overbench, {steps:,} steps: last evaluation ± s.e."]
    return [(f"Published at {PUBLISHED_STEPS:,} environment steps, {PUBLISHED_STEPS // max(1, steps):,}× this "
             "budget: the paper's Table I (its PyBullet rows are PyBulletGym's ports, overbench runs pybullet's "
             "own *BulletEnv-v0; its MuJoCo rows name no version, overbench runs v5) and " + LIBRARY_SOURCE + ". Each is set beside overbench's number by the same "
             "statistic: the maximum over evaluations of the mean over seeds ± the std over seeds there (Table I), "
             "and the mean over seeds of the last evaluation ± its standard error (SB3)."), "", *md_table(head, rows)]


def _value(v) -> str:
    return ",".join(map(str, v)) if isinstance(v, list) else str(v)


def hyperparameter_lines(runs: pd.DataFrame, docs: dict[str, str]) -> list[str]:
    """Every config field of the runs: one table of the values every algorithm shares, one of those that
    differ (per algorithm; several values of one algorithm's runs joined by ' / '). ``docs``: field -> text."""
    per: dict[str, dict[str, set[str]]] = {}
    for algo, config in zip(runs["algo"], runs["config"]):
        for k, v in (config or {}).items():
            if k not in ("seed", "algo"):
                per.setdefault(k, {}).setdefault(algo, set()).add(json.dumps(v, sort_keys=True))
    algos = ordered(runs["algo"].unique()) if len(runs) else []

    def show(values: set[str]) -> str:
        return " / ".join(_value(json.loads(v)) for v in sorted(values))

    shared, differ = [], []
    for k in sorted(per):
        values = per[k]
        every = set().union(*values.values())
        doc = re.split(r"\.\s+(?=[A-Z])", docs.get(k, ""))[0].rstrip(".").replace("|", "/")  # its first sentence
        if len(every) == 1 and set(values) == set(algos):
            shared.append([f"`{k}`", show(every), doc])
        else:
            differ.append([f"`{k}`", *(show(values[a]) if a in values else "–" for a in algos), doc])
    lines = [("Every field of the runs' configs (the seed aside), as stored with each run. A field of a remedy an "
              "algorithm does not use (e.g. `alpha` without the Gaussian policy) is stored but has no effect."), "",
             "Shared by every algorithm:", "", *md_table(["field", "value", "meaning"], shared)]
    if differ:
        lines += ["Set per algorithm:", "", *md_table(["field", *algos, "meaning"], differ)]
    return lines
