"""``bench findings``: the paper's claims (1)–(6) checked against a run database, as markdown (issue 15).

:func:`build` reads the database into the report model (:func:`bench.report.model.load`, the largest
setting group: the one the leaderboard's first section shows) and computes every claim with
:mod:`bench.report.claims`; :func:`render` writes ``findings.md`` (and :mod:`bench.report.readme` the
``results/README.md`` around it). Rendering only: every number comes from the database or, labelled, from
the paper.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bench.report import claims, verdicts
from bench.report.model import FEW_CI, LAST_K, Group, curves, header, load, tables
from bench.report.published import (
    LIBRARY_PYBULLET,
    LIBRARY_SOURCE,
    PUBLISHED_STEPS,
    SOURCE,
    TABLE_I,
    TABLE_I_ALGOS,
    table_i,
)
from bench.report.verdicts import Finding

RULE = ("Verdict rule: a claim \"X > v\" is **confirmed** when the whole 95% bootstrap CI lies above v, **not "
        "confirmed** when it lies below v, **inconclusive** otherwise or with 3 or fewer runs per task "
        "(a bootstrap of so few runs understates the uncertainty) "
        "(\"<\" mirrors it). \"Comparable\" (≈) is non-inferiority on P(X > Y): not confirmed when the CI lies "
        f"below 0.5, confirmed when its lower end is ≥ {0.5 - verdicts.MARGIN:.1f}; \"no significant benefit\" (≤) "
        "is non-superiority, its mirror: not confirmed when the CI lies above 0.5, confirmed when its upper end is "
        f"≤ {0.5 + verdicts.MARGIN:.1f}. Exact counts (Table II) are "
        "confirmed when every run equals the paper. A claim with several rows is not confirmed if any row is "
        "not, confirmed if all are, else inconclusive. Per-run values are means over the run's evaluations; "
        "CIs are stratified over tasks (2,000 resamples, a fixed seed per quantity: one quantity has one CI "
        "wherever it appears); P(X > Y) is the probability of improvement averaged over tasks. Every verdict is "
        f"re-derived with {verdicts.RESEEDS} other bootstrap seeds: one that changes is marked **borderline** "
        "(its CI end lies within the bootstrap's own noise of v), and so is a claim whose verdict would change "
        "with them.")


TABLE_CAPTIONS = {
    "compute": "Per algorithm: FP and BP per critic update measured over its runs (min, max), the paper's Table II "
               "values, and the mean ms and FLOPs per update:",
    "stand": "P(X > Y) per measure with its 95% CI (X the row's algorithm, Y the one it is set against), runs per "
             "task and tasks behind it:",
    "cost": "Mean ms and FLOPs per update over the runs (compute instrument):",
}
"""Captions of the tables that are not per task × algorithm cells (those read 'mean ± std over runs (runs)')."""
CELL_CAPTION = "Per task × algorithm, mean ± std over runs (runs):"
README_TABLES = ("compute", "stand", "cost")
"""The across-task tables results/README.md embeds beside each claim's rows ((5)'s Table II counts, (6)'s
P(X > Y) per measure and its cost); the per task × algorithm ones stay in findings.md."""


@dataclass
class Report:
    group: Group
    findings: list[Finding]
    groups: int
    finals: pd.DataFrame
    run_stats: pd.DataFrame
    header: dict = field(default_factory=dict)


def final_returns(frame: pd.DataFrame, last_k: int = LAST_K) -> pd.DataFrame:
    """Per run the mean of its last ``last_k`` evaluation returns (the leaderboard's 'final')."""
    rows = []
    if "eval_return" in frame and len(frame):
        for (rid, algo, env, seed), g in frame.dropna(subset=["eval_return"]).groupby(["run_id", "algo", "env", "seed"]):
            rows.append((rid, algo, env, int(seed), float(g.sort_values("step")["eval_return"].iloc[-last_k:].mean())))
    return pd.DataFrame(rows, columns=["run_id", "algo", "env", "seed", "value"])


def build(store) -> Report:
    """Every claim of the paper on the database's largest setting (reads only; stores nothing)."""
    from bench.measure.table2 import analytic_table2

    groups = load(store, ensure_random=False)
    g = groups[0]
    algos = sorted(g.frame["algo"].unique()) if len(g.frame) else []
    scored = g.runs.loc[g.runs["status"].isin(["done", "diverged"]), "id"].tolist() if len(g.runs) else []
    rs = store.run_stats_frame(run_ids=scored) if scored else pd.DataFrame()
    if len(rs):  # runs are named by their config (as in the model), not as recorded
        rs = rs.drop(columns="algo").merge(g.runs[["id", "algo"]].rename(columns={"id": "run_id"}), on="run_id")
    finals = final_returns(g.frame)

    def table2(algo):
        try:
            return analytic_table2(algo)
        except Exception:  # noqa: BLE001 - a name the registry no longer parses has no Table II entry
            return None

    found = [claims.claim_backup_gaps(g.frame, algos), claims.claim_q_and_bias(g.frame, algos),
             claims.claim_returns(finals, algos), claims.claim_expansion(g.frame, algos),
             claims.claim_compute(rs, algos, table2), claims.claim_others(g.frame, finals, rs, algos)]
    return Report(g, found, len(groups), finals, rs, header(g.runs, g.frame))


# -- rendering ------------------------------------------------------------------------------------------
def _span(s: list[int]) -> str:
    return f"{s[0]}–{s[-1]}" if len(s) > 2 and s == list(range(s[0], s[-1] + 1)) else ",".join(map(str, s))


def _seeds(e: verdicts.Estimate) -> str:
    """The seeds behind an estimate, per side where the sides differ, and the tasks left out with their run
    counts: ``seeds 0–4 on 4 task(s)``, ``ddpg 0–4 / td3 0–2 on 4 task(s); left out: Ant-v5 (ddpg 3, td3 5 runs)``."""
    def side(seeds: dict[str, list[int]]) -> tuple[str, bool]:
        distinct = {tuple(v) for v in seeds.values()}
        if len(distinct) == 1:
            return _span(list(next(iter(distinct)))), True
        return "; ".join(f"{t}: {_span(v)}" for t, v in seeds.items()), False

    parts = [side(s.seeds) for s in e.sides]
    n = f" on {len(e.tasks)} task(s)"
    if len({p for p, _ in parts}) == 1:
        text = f"seeds {parts[0][0]}{n}" if parts[0][1] else parts[0][0]
    else:
        text = " / ".join(f"{s.algo} {p}" for s, (p, _) in zip(e.sides, parts)) + (n if all(u for _, u in parts) else "")
    left = e.sides[0].left_out
    if left:
        def counts(t: str) -> str:
            return (f"{e.sides[0].left_out[t]} runs" if len(e.sides) == 1
                    else ", ".join(f"{s.algo} {s.left_out[t]}" for s in e.sides) + " runs")

        text += "; left out: " + ", ".join(f"{t} ({counts(t)})" for t in left)
    return text


def _num(x) -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "–"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:,.0f}"


def md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|",
            *["| " + " | ".join(r) + " |" for r in rows], ""]


def _frame_md(df: pd.DataFrame) -> list[str]:
    """A table; ``x``, ``x_std``, ``x_n`` columns print as one ``mean ± std (n)`` column."""
    if df is None or not len(df):
        return []
    cols = [c for c in df.columns if not (c.endswith(("_std", "_n")) and c.rsplit("_", 1)[0] in df.columns)]

    def cell(r, c) -> str:
        v = r[c]
        if f"{c}_std" in df.columns and not pd.isna(v):
            return f"{_num(v)} ± {_num(r[f'{c}_std'])} ({int(r[f'{c}_n'])})"
        return _num(v) if isinstance(v, (float, np.floating)) else str(v)

    return md_table(cols, [[cell(r, c) for c in cols] for _, r in df.iterrows()])


def finding_lines(f: Finding, tables: bool | tuple[str, ...] = True) -> list[str]:
    """A claim's section: verdict, rows, and its tables (all, none, or those named)."""
    lines = [f"## ({f.number}) {f.claim}", "", f"**Verdict: {f.verdict_text}.**", ""]
    if not f.rows and not any(len(t) for t in f.tables.values()):
        return [*lines, ("No data at this budget: the database holds no runs of the algorithms this claim is "
                        "about, or they logged none of its columns."), ""]
    if f.rows:
        rows = []
        for r in f.rows:
            e = r.estimate
            if e is None:
                rows.append([r.what, r.detail or "no data at this budget", f"{r.direction} {r.value:g}"
                             if r.direction != "=" else "paper", "–", "–", r.verdict])
                continue
            ci = f"{_num(e.point)} [{_num(e.lo)}, {_num(e.hi)}]" + (" (no CI: 1 run per task)" if e.degenerate else "")
            why = f" ({e.runs} run(s) per task: too few)" if e.runs <= FEW_CI and r.verdict == verdicts.INCONCLUSIVE else ""
            rows.append([r.what, ci, f"{r.direction} {r.value:g}", e.runs_label, _seeds(e), r.verdict_text + why])
        lines += md_table(["statement", "estimate [95% CI]", "claim", "runs per task", "seeds", "verdict"], rows)
    for name, table in f.tables.items():
        if not (tables is True or (tables and name in tables)):
            continue
        if len(table):
            lines += [TABLE_CAPTIONS.get(name, CELL_CAPTION), "", *_frame_md(table)]
    lines += [f"- {n}." for n in f.notes] + ([""] if f.notes else [])
    return lines


def published_lines(group: Group) -> list[str]:
    """Table I next to overbench's maximum average return on the same tasks, with the budget difference."""
    ours = tables(group.frame)["max"] if len(group.frame) else {}
    h = header(group.runs, group.frame)
    steps = ", ".join(f"{s:,}" for s in h["steps"]) or "–"
    lines = ["## Published numbers (paper Table I) next to ours", "",
             (f"Published (paper, 1e6 steps): {SOURCE}. Ours: this database, {steps} steps per run "
             f"({PUBLISHED_STEPS / max(h['steps'] or [1]):,.0f}× fewer than the paper), maximum over evaluations of "
             "the seed-mean return ± std over seeds (the same statistic, `bench leaderboard`'s Table I). The "
             "paper's PyBullet rows are PyBulletGym's ports and its MuJoCo rows name no version; ours are "
             "pybullet's *BulletEnv-v0 and MuJoCo v5. Hopper-v5 has no published row."), ""]
    rows = []
    for env, (label, _) in TABLE_I.items():
        for algo in TABLE_I_ALGOS:
            pub = table_i(env, algo)
            cell = ours.get((env, algo))
            if pub is None and cell is None:
                continue
            rows.append([f"{env} ({label})", algo, f"{pub[0]:.1f} ± {pub[1]:.1f}" if pub else "– (not in the paper)",
                         f"{cell.mean:.1f} ± {cell.std:.1f} ({cell.seeds} seeds)" if cell else "no data at this budget"])
    lines += md_table(["task (paper's row)", "algorithm", "published (paper, 1e6 steps)", f"ours ({steps} steps)"], rows)
    from bench.report.references import PUBLISHED, TD3_PAPER

    td3 = [[env, f"{PUBLISHED[env][0]:.2f}", f"{ours[(env, 'td3')].mean:.1f} ± {ours[(env, 'td3')].std:.1f} "
                  f"({ours[(env, 'td3')].seeds} seeds)" if (env, "td3") in ours else "no data at this budget"]
           for env in ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5") if PUBLISHED.get(env, ("", ""))[1] == TD3_PAPER]
    if td3:
        lines += [(f"TD3 on MuJoCo, published in the TD3 paper ({TD3_PAPER}; MuJoCo v1, where ours is v5; as held in "
                  "bench/report/references.py, the leaderboard's normalisation references):"), "",
                  *md_table(["task", ("td3 published (TD3 paper, 1e6 steps: max average return, the mean over its 10 "
                                 "trials; its ± is not transcribed)"),
                        (f"td3 ours ({steps} steps: max over evaluations of the seed mean ± std there, Table I's "
                         "statistic)")], td3)]
    last = {key: c[:, -1] for key, (_, c) in curves(group.frame).items()} if len(group.frame) else {}

    def mean_se(v: np.ndarray | None) -> str:
        return f"{v.mean():.1f} ± {v.std() / np.sqrt(len(v)):.1f} ({len(v)} seeds)" if v is not None else \
            "no data at this budget"

    lib = [[env, algo, setting, f"{mean:,.0f} ± {se:,.0f}", mean_se(last.get((env, algo)))]
           for env, row in LIBRARY_PYBULLET.items() for algo, (mean, se, setting) in row.items()]
    lines += [(f"TD3, SAC and TQC on the same PyBullet tasks, published by the libraries ({LIBRARY_SOURCE}; their "
               "hyperparameters, not overbench's shared ones). Ours is the same statistic: the mean over seeds of "
               "the last evaluation ± its standard error (std / √seeds):"), "",
              *md_table(["task", "algorithm", "library setting", "published (SB3 / sb3-contrib, 1e6 steps)",
                    f"ours ({steps} steps)"], lib)]
    return lines


def render(report: Report, db_label: str, packed: str | None = None) -> str:
    """findings.md; ``packed``: the name of the packed copy beside a SQLite ``db_label`` (a committed campaign)."""
    h = report.header
    steps = ", ".join(f"{s:,}" for s in h["steps"]) or "–"
    lines = ["# Findings: the paper's claims at this budget", "",
             (f"- Database: `{db_label}`"
              + (f" (a packed copy `{packed}` lies beside it: `bench db pack` writes it, `bench db unpack` restores "
                 "it; a committed campaign keeps only the packed copy in git)" if packed else "")
              + f"; budget: {steps} environment steps per run, "
             f"{', '.join(map(str, h['seeds'])) or 0} scored seed(s) per task × algorithm, {h['runs']} run(s); "
             f"tasks: {', '.join(h['tasks']) or '–'}; algorithms: {', '.join(h['algos']) or '–'}"),
             f"- Setting: {report.group.label or 'the only one in the database'}"
             + (f" (the largest of {report.groups}; the others are not used here)" if report.groups > 1 else ""),
             f"- Machine: {', '.join(h['hosts']) or 'unknown'} ({h['versions'].get('machine', 'not recorded')})",
             f"- Generated: {h['date']} by `bench findings` from the run database", "", RULE, "",
             "## Summary", ""]
    lines += md_table(["claim", "verdict"], [[f"({f.number}) {f.claim}", f.verdict_text] for f in report.findings])
    for f in report.findings:
        lines += finding_lines(f)
    lines += published_lines(report.group)
    return "\n".join(lines).rstrip("\n") + "\n"


def write(store, out: str | Path, db_label: str, packed: str | None = None) -> tuple[Path, Report]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = build(store)
    path = out / "findings.md"
    path.write_text(render(report, db_label, packed))
    return path, report
