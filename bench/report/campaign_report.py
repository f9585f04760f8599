"""``bench findings --readme``: results/README.md as a report, with its figures, PROVENANCE.md and the open data.

The README's first screen says what ran (budget, seeds, tasks, machine, CPU-hours), the verdict rule, and one
row per claim of the paper (:mod:`bench.report.verdict_table`): its verdict at this budget, the effect with its
95 % CI, the runs behind it and its figure. Below it: each claim's section, the learning curves of the headline
learners (return, average Q, bias Q − G), per-task tables, the published numbers, every hyperparameter, the open
data and the completeness of the plan. Beside the database (``out``) it writes ``figures/*.png``
(:mod:`bench.report.report_figures`), ``PROVENANCE.md`` (:mod:`bench.report.provenance`: commits, machines,
timings, resumptions — the README says nothing of when or by whom a run ran) and ``series.csv.gz``
(:mod:`bench.report.opendata`). Every number comes from the database or, labelled, from a publication.
"""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from bench.report import opendata, provenance, report_figures
from bench.report.claim_sections import RULE, section_lines, verdict_lines
from bench.report.claims import _is_multistep
from bench.report.findings import Report
from bench.report.learned import MARGIN, learned
from bench.report.readme import Plan, plan_lines
from bench.report.report_figures import MAX_CURVES
from bench.report.report_tables import (
    hyperparameter_lines,
    learned_lines,
    ordered,
    published_lines,
    task_lines,
)
from bench.report.verdict_table import Inputs, Verdict, build

FIGURES = "figures"


def table2(algo: str):
    from bench.measure.table2 import analytic_table2

    try:
        return analytic_table2(algo)
    except Exception:  # noqa: BLE001 - a name the registry no longer parses has no Table II entry
        return None


def inputs(report: Report) -> Inputs:
    g = report.group
    cells = learned(report.finals, g.random)
    algos = sorted(g.frame["algo"].unique()) if len(g.frame) else []
    tasks = sorted(g.frame["env"].unique()) if len(g.frame) else []
    return Inputs(g.frame, report.finals, report.run_stats, algos, cells, tasks)


def _largest_k(frame: pd.DataFrame, algo: str) -> str | None:
    mine = frame[frame["algo"] == algo]
    ks = [int(c[len("exp_gap_"):]) for c in mine.columns if c.startswith("exp_gap_") and mine[c].notna().any()]
    ks = [k for k in ks if k >= 2]
    return f"exp_gap_{max(ks)}" if ks else None


def draw(inp: Inputs, folder: Path, steps: str) -> dict[str, Path]:
    """Every figure of the report into ``folder``: file stem -> path (figures without data are not drawn)."""
    logged = inp.frame[inp.frame["filled"].isna()] if "filled" in inp.frame else inp.frame  # no scored fill-ins
    head = ordered(inp.algos)[:MAX_CURVES]
    within = ordered(a for a in inp.algos if a == "ddpg" or _is_multistep(a))[:MAX_CURVES]
    multi = [a for a in within if _is_multistep(a)]
    timed = ordered(a for a in inp.algos if a in ("ddpg", "td3") or _is_multistep(a))[:MAX_CURVES]
    models = ordered(a for a in inp.algos if a in ("mve", "steve", "mmddpg-8-avg", "td3"))
    per = f"{steps} steps per run"
    budget = f"\n{per}; line: mean over seeds, band: its 95% CI"
    curves, t, c = report_figures.curves, inp.tasks, inp.cells
    plans = {
        "curves_return": ("eval_return" in inp.frame, lambda: curves(
            inp.frame, "eval_return", head, t, "return", "Evaluation return" + budget, c)),
        "curves_q": ("q_mean" in logged, lambda: curves(
            logged, "q_mean", head, t, "average Q", "Average Q(s, a) on training batches" + budget, c)),
        "curves_bias": ("bias_mean" in logged, lambda: curves(
            logged, "bias_mean", head, t, "Q − G", "Bias Q − G against Monte-Carlo returns" + budget, c, zero=True)),
        "claim_backup_gaps": (bool(within) and any(col.startswith("diag_gap_") for col in logged.columns),
                              lambda: report_figures.backup_gaps(logged, within, t, c, per)),
        "claim_expansion": (any(_largest_k(logged, a) for a in multi), lambda: curves(
            logged, {a: _largest_k(logged, a) for a in multi}, multi, t, "online − offline",
            "Online − offline k-step expansion at each learner's largest k" + budget, c, zero=True)),
        "claim_compute": ("ms_per_update" in inp.run_stats, lambda: report_figures.compute_costs(
            inp.run_stats, timed, table2, per)),
        "claim_model_expansion": (any(a in inp.algos for a in ("mve", "steve")), lambda: curves(
            inp.frame, "eval_return", models, t, "return", "Evaluation return of the model-based expansions" + budget,
            c)),
    }
    return {stem: report_figures.save(make(), folder / f"{stem}.png")
            for stem, (wanted, make) in plans.items() if wanted and inp.tasks}


def _machines(runs: pd.DataFrame) -> str:
    """'2-core x86_64 machines (Intel Xeon @ 2.00GHz, AMD EPYC)' from the runs' recorded machine strings."""
    kinds, cpus = set(), []
    for v in runs["versions"].dropna():
        parts = [p.strip() for p in str(v.get("machine", "")).split(",")] if isinstance(v, dict) else []
        if len(parts) >= 2:
            kinds.add(f"{parts[1].replace(' cores', '-core').replace(' core', '-core')} {parts[0]}")
        if len(parts) >= 3:
            cpu = parts[2].replace("(R)", "").replace("(TM)", "").replace(" Processor", "").replace("  ", " ")
            if cpu not in cpus:
                cpus.append(cpu)
    if not kinds:
        return "machines not recorded"
    return f"{' and '.join(sorted(kinds))} machine{'s' if len(cpus) > 1 or len(kinds) > 1 else ''}" + (
        f" ({', '.join(sorted(cpus))})" if cpus else "")


def _list(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def what_ran(report: Report, plan: Plan | None) -> str:
    g, h = report.group, report.header
    steps = h["steps"]
    seeds = g.frame.groupby(["algo", "env"])["seed"].nunique().groupby("algo").max() if len(g.frame) else {}
    by_count: dict[int, list[str]] = {}
    for a in ordered(seeds.index if len(g.frame) else []):
        by_count.setdefault(int(seeds[a]), []).append(a)
    learners = "; ".join(f"{_list(a)} with {n} seed{'s' if n != 1 else ''} each" if len(a) > 1 else
                         f"{a[0]} with {n} seed{'s' if n != 1 else ''}" for n, a in sorted(by_count.items(), reverse=True))
    scored = int(g.runs["status"].isin(["done", "diverged"]).sum()) if len(g.runs) else 0
    planned = ""
    if plan is not None:  # counted as plan_lines counts them: per planned cell, at most the planned seeds
        total = len(plan.tasks) * sum(plan.seeds_of(a) for a in plan.algos)
        done = sum(min(plan.seeds_of(a), sum(int(g.counts.get((t, a), {}).get(s, 0)) for s in ("done", "diverged")))
                   for t in plan.tasks for a in plan.algos)
        planned = f" ({'all' if done >= total else f'{done:,} of the'} {total:,} planned)"
    cpu = report.run_stats["wall_s"].sum() / 3600 if len(report.run_stats) and "wall_s" in report.run_stats else 0.0
    budget = ", ".join(f"{s:,}" for s in steps) or "–"
    fewer = f" ({1_000_000 // max(steps):,}× fewer than the paper's 1,000,000)" if steps and max(steps) < 1_000_000 else ""
    every = ", ".join(f"{e:,}" for e in h["eval_every"] if e) or "–"
    episodes = ", ".join(str(e) for e in h["episodes"] if e) or "–"
    return (f"Each run trained for {budget} environment steps{fewer}, evaluated every {every} steps over {episodes} "
            f"deterministic episodes: {learners or 'no learner'}, on {len(h['tasks'])} task"
            f"{'s' if len(h['tasks']) != 1 else ''} ({', '.join(h['tasks']) or '–'}). That is {scored:,} scored runs"
            f"{planned}, {cpu:,.1f} CPU-hours on {_machines(g.runs)}, one core per run."
            + (f" The database holds runs of {report.groups} settings; this report is of the largest "
               f"({g.label}), the other settings' runs are not in it." if report.groups > 1 else "")
            + " Every number below comes from the run database through `bench findings`, except the published "
            "ones, which are labelled.")


def render(report: Report, verdicts: list[Verdict], inp: Inputs, figures: dict[str, Path], readme: Path,
           out: Path, findings_path: Path, plan: Plan | None = None) -> str:
    h = report.header
    steps = ", ".join(f"{s:,}" for s in h["steps"]) or "–"

    def rel(p: Path) -> str:
        return Path(os.path.relpath(p, readme.parent)).as_posix()

    head = ordered(inp.algos)[:MAX_CURVES]
    lines = [f"# overbench results at {steps} environment steps", "", what_ran(report, plan), "", RULE, "",
             *verdict_lines(verdicts, figures, readme, steps, len(inp.tasks)),
             f"Who has learned where (normalised final return; ✓: learned, at least {MARGIN:g} with its CI above 0):",
             "", *learned_lines(inp.cells, inp.tasks, ordered(inp.algos)),
             ("Contents: [the claims one by one](#the-claims-one-by-one) · [learning curves](#learning-curves) · "
              "[per-task results](#per-task-results) · [published numbers](#published-numbers) · "
              "[hyperparameters](#hyperparameters) · [open data](#open-data) · [completeness](#completeness) · "
              f"[provenance]({rel(out / 'PROVENANCE.md')})"), "", "## The claims one by one", ""]
    for v in verdicts:
        lines += section_lines(v, inp, figures, readme, table2)
    lines += ["## Learning curves", "",
              (f"The headline learners ({', '.join(head)}) on every task: evaluation return, the average Q(s, a) of "
               "the critic on its training batches, and its bias Q − G against the discounted Monte-Carlo return G "
               "of the same states (the TD3 paper's measure). Line: mean over seeds; band: 95% bootstrap CI of that "
               "mean; dashed: the learner has not learned on that task."), ""]
    lines += [f"![{stem}]({rel(figures[stem])})" + "\n" for stem in ("curves_return", "curves_q", "curves_bias")
              if stem in figures]
    lines += ["## Per-task results", "",
              ("Final return: per run the mean of its last 3 evaluation returns; mean over runs with a 95% bootstrap "
               "CI. Normalised: (final − random) / (reference − random), per run, then the same mean and CI."), "",
              *task_lines(report.group, report.finals, inp.cells)]
    lines += ["## Published numbers", "", *published_lines(report.group, max(h["steps"] or [1]))]
    from algorithms.config import field_docs

    lines += ["## Hyperparameters", "", *hyperparameter_lines(report.group.runs, field_docs())]
    data = out / opendata.NAME
    lines += ["## Open data", "",
              (f"[{rel(data)}]({rel(data)}): every scored run's series as one long table (gzip'd CSV), columns "
               f"`{', '.join(opendata.COLUMNS)}`. `step` is the environment step of an evaluation; an empty `step` "
               "marks a run-level statistic (the compute instrument's totals, e.g. `fp_per_critic_update`, "
               "`ms_per_update`, `wall_s`). The random-policy and reference scores are in the per-task tables; "
               "each run's full config is in the hyperparameter tables."), ""]
    lines += ["## Completeness", ""]
    scored = int(report.group.runs["status"].isin(["done", "diverged"]).sum()) if len(report.group.runs) else 0
    lines += plan_lines(plan, report.group) if plan is not None else [
        f"{scored} scored runs; no plan given (`bench findings --plan-*`).", ""]
    lines += [(f"More: every statement with its per task × algorithm tables in [{rel(findings_path)}]"
               f"({rel(findings_path)}); the leaderboard in [{rel(out / 'leaderboard.md')}]({rel(out / 'leaderboard.md')}); "
               f"commits, machines, timings and resumptions in [{rel(out / 'PROVENANCE.md')}]"
               f"({rel(out / 'PROVENANCE.md')})."), ""]
    return "\n".join(lines).rstrip("\n") + "\n"


def write(report: Report, store, readme: Path, out: Path, findings_path: Path, plan: Plan | None = None
          ) -> tuple[list[Path], list[Verdict]]:
    """The README at ``readme``; figures, PROVENANCE.md and the open data in ``out``. Returns the files written
    (README, PROVENANCE.md, the open data, then the figures) and the verdicts."""
    out, readme = Path(out), Path(readme)
    inp = inputs(report)
    verdicts = build(inp, table2)
    steps = ", ".join(f"{s:,}" for s in report.header["steps"]) or "–"
    figures = draw(inp, out / FIGURES, steps)
    g = report.group
    prov = provenance.write(out / "PROVENANCE.md", g.runs, report.run_stats, store.events())
    names = dict(zip(g.runs["id"], g.runs["algo"])) if len(g.runs) else {}
    data, _ = opendata.write(store, out / opendata.NAME, names)
    readme.parent.mkdir(parents=True, exist_ok=True)
    readme.write_text(render(report, verdicts, inp, figures, readme, out, findings_path, plan))
    return [readme, prov, data, *figures.values()], verdicts
