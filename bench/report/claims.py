"""The paper's claims as statistics over runs: pure functions, frames in, :class:`Finding` s out (issue 15).

Rendering lives in :mod:`bench.report.findings`. Every number here is a function of the run database's
metrics rows (the instrument columns of :mod:`bench.measure.instruments`) and run stats
(:mod:`bench.measure.compute`); no value is ever filled in where the database has none.

The estimators, the verdict rule and the stability check they rest on: :mod:`bench.report.verdicts`.
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from bench.report.selection import paired
from bench.report.verdicts import (
    CONFIRMED,
    MARGIN,
    NOT_CONFIRMED,
    Estimate,
    Finding,
    Row,
    boot_rng,
    check,
    combine,
    difference_ci,
    mean_ci,
    per_run,
    poi_ci,
)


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
            f.rows.append(check(f"{a}: mean Q̂⁽¹⁾ − Q̂⁽{k}⁾ over training", mean_ci(values[f"gap_{k}"], a, f"gap{k}"), 0, ">"))
        if len(ks) >= 2:
            lo_k, hi_k = ks[0], ks[-1]
            a_lo, a_hi = values[f"gap_{lo_k}"], values[f"gap_{hi_k}"]
            both = a_lo.merge(a_hi, on=["run_id", "algo", "env", "seed"], suffixes=("_a", "_b"))
            both = both.assign(value=both["value_b"] - both["value_a"])
            f.rows.append(check(f"{a}: gap at k={hi_k} − gap at k={lo_k} (decrease with k)",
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
            f.rows.append(check(f"P(ddpg > {a}) on {label}", poi_ci(values[quantity], "ddpg", a, quantity), 0.5, ">"))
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
        f.rows.append(check(f"P({x} > ddpg) on final return", poi_ci(finals, x, "ddpg", "final"), 0.5, ">"))
    if "td3" in algos:
        f.rows.append(check(f"P({x} > td3) on final return (comparable: CI not below 0.5, lower end ≥ "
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
            f.rows.append(check(f"{a}: online − offline expansion gap", None, 0, ">"))
            continue
        k = ks[-1]  # its largest logged k: max(n, diag_n) of the run
        early, late = per_run(mine, f"exp_gap_{k}", "early"), per_run(mine, f"exp_gap_{k}", "late")
        both = early.merge(late, on=["run_id", "algo", "env", "seed"], suffixes=("_e", "_l"))
        shrink = both.assign(value=both["value_e"] - both["value_l"])
        f.rows.append(check(f"{a}: early online − offline gap at k={k}", mean_ci(early, a, "early"), 0, ">"))
        f.rows.append(check(f"{a}: early − late gap at k={k} (shrinks)", mean_ci(shrink, a, "shrink"), 0, ">"))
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
            point, lo, hi = difference_ci(sx.values, sy.values, rng=boot_rng("ms", a))
            est = Estimate(point, lo, hi, [sx, sy], lambda i, sx=sx, sy=sy, a=a: difference_ci(
                sx.values, sy.values, rng=boot_rng("ms", a, reseed=i))[1:])
            f.rows.append(check(f"{a} − td3: ms per update (paper: {'less' if direction == '<' else 'more'})",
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
                f.rows.append(check(f"P({a} > {y}) on final return (no significant benefit: CI not above 0.5, "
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
