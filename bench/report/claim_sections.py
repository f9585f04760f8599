"""The report's verdict table and its section per claim (markdown lines), from :mod:`bench.report.verdict_table`."""

from __future__ import annotations

import os
from pathlib import Path

from bench.report import claims
from bench.report.findings import _num, _seeds, md_table
from bench.report.learned import MARGIN
from bench.report.model import FEW_CI
from bench.report.verdict_table import NOT_TESTABLE, Inputs, Part, Verdict, word
from bench.report.verdicts import MARGIN as P_MARGIN

RULE = ("**Verdict rule.** A claim is tested on a task only where every learner it names has *learned* there: "
        "the mean over its runs of the normalised final return (0 = the uniform-random policy, 1 = the published "
        f"reference; a run's final return is the mean of its last 3 evaluations) is at least {MARGIN:g}, and the "
        "95% bootstrap CI of that mean lies above 0. On the tasks where it is tested, a claim is **confirmed** when "
        "the 95% stratified-bootstrap CI of its statistic lies wholly on the paper's side of the claim's value, "
        "**contradicted** when it lies wholly on the other side, **inconclusive** otherwise (and always with "
        f"{FEW_CI} or fewer runs per task); it is **not testable here** where no task qualifies. P(X > Y) is the "
        "probability that a run of X beats a run of Y on the same task, averaged over the tasks (0.5: no "
        f"difference); *comparable* means its CI does not lie below 0.5 and its lower end is at least "
        f"{0.5 - P_MARGIN:.1f}; *no significant benefit* mirrors it (upper end at most {0.5 + P_MARGIN:.1f}). A "
        "claim about several learners is contradicted if any is, confirmed if all tested ones are. The forward "
        "and backward passes of Table II are counts of what the code does: they hold by construction and are "
        "checked, not tested; the compute claims (9, 10) do not need learning. A verdict that another bootstrap "
        "seed would change is marked *borderline*.")


def _est(part: Part) -> str:
    e = part.effect.estimate if part.effect else None
    if e is None:
        return part.effect.detail if part.effect and part.effect.detail else "–"
    return f"{_num(e.point)} [{_num(e.lo)}, {_num(e.hi)}]" + (" (no CI: 1 run per task)" if e.degenerate else "")


def _verdict_cell(v: Verdict) -> str:
    text = f"**{v.word}**" + (f": {v.note}" if v.note else "") + (" (borderline)" if v.borderline else "")
    return text


def _label(row) -> str:
    """What a statement estimates, for the table: 'P(ddpg > mmddpg-8-avg)', 'mddpg-5', 'mddpg-5 − td3'."""
    return row.what.split(" on ")[0] if row.what.startswith("P(") else row.what.split(":")[0]


def _effect_cell(v: Verdict) -> str:
    tested = [p for p in v.parts if p.primary and p.word != NOT_TESTABLE]
    if not tested:
        return "–"
    if v.by_construction:
        counts = ", ".join(f"{_label(r)} {r.what.split('= ')[-1].split(' ')[0]}" for r in tested[0].rows)
        return f"FP/BP {counts}" + (" (= Table II in every run)" if v.word == NOT_TESTABLE else "")
    return "; ".join(f"{_label(p.effect)} = {_est(p)}" if p.effect.what.startswith("P(")
                     else f"{_label(p.effect)}: {_est(p)}" for p in tested)


def _tasks(tasks: list[str], of: int) -> str:
    return ", ".join(tasks) if len(tasks) <= 2 else f"{len(tasks)} of {of} tasks"


def _runs_cell(v: Verdict, n_tasks: int) -> str:
    """The runs behind the verdict: seeds, the tasks they are on, and the learners not tested anywhere."""
    prim = [p for p in v.parts if p.primary]
    if not prim:
        return "no runs of the learners it names"
    tested = [p for p in prim if p.word != NOT_TESTABLE]
    if v.by_construction:
        return f"every run of {len(tested[0].rows)} algorithms" if tested else "no run stats"
    groups: dict[tuple[str, str], list[str]] = {}
    for p in tested:
        e = p.effect.estimate
        runs = e.runs_label if e else "–"
        seeds = _seeds(e).split(" on ")[0] if e else "–"
        groups.setdefault((f"{runs} runs per task ({seeds})", _tasks(p.tasks, n_tasks)), []).append(p.subject)
    out = [f"{what} on {where}" + (f" ({', '.join(who)})" if len(groups) > 1 else "")
           for (what, where), who in groups.items()]
    none = [p.subject for p in prim if p.word == NOT_TESTABLE]
    if not tested:
        return ("no task where " + " and ".join(_algos_of(prim[0])) + " have learned" if len(prim) == 1 else
                "no task where any of them has learned") if v.learning else "no runs to compare"
    if none:
        out.append("not testable: " + ", ".join(none))
    return "; ".join(out)


def _link(path: Path | None, readme: Path, text: str) -> str:
    return f"[{text}]({Path(os.path.relpath(path, readme.parent)).as_posix()})" if path else "–"


def verdict_lines(verdicts: list[Verdict], figures: dict[str, Path], readme: Path, steps: str,
                  n_tasks: int) -> list[str]:
    rows = [[f"[{v.key}](#claim-{v.key})", f"{v.claim} ({v.source})", _verdict_cell(v), _effect_cell(v),
             _runs_cell(v, n_tasks), _link(figures.get(v.figure), readme, "figure")] for v in verdicts]
    return md_table(["#", "claim (paper)", f"verdict at {steps} steps", "effect [95% CI]", "runs behind it",
                     "figure"], rows)


def _short_reason(inp: Inputs, task: str, algos: list[str]) -> str:
    cells = [(a, inp.cells.get((task, a))) for a in algos]
    missing = [a for a, c in cells if c is None]
    if missing:
        return "no runs of " + ", ".join(missing)
    if any(c.learned is None for _, c in cells):
        return "no scale to judge learning by"
    return ", ".join(a for a, c in cells if not c.learned) + " not learned"


def _algos_of(part: Part) -> list[str]:
    return [s.strip() for s in part.subject.replace(" vs ", ",").split(",")]


def section_lines(v: Verdict, inp: Inputs, figures: dict[str, Path], readme: Path, table2) -> list[str]:
    lines = [f'<a id="claim-{v.key}"></a>', "", f"### Claim {v.key}: {v.claim}", "",
             f"Paper: {v.source}. Statistic: {v.measure}. Verdict: {_verdict_cell(v)}.", ""]
    if not v.parts:
        return [*lines, "No runs of the learners this claim names.", ""]
    rows = []
    for p in v.parts:
        e = p.effect.estimate if p.effect else None
        rows.append([p.subject + ("" if p.primary else " (beside the headline; not judged)"),
                     ("all" if len(p.tasks) == len(inp.tasks) > 2 else _tasks(p.tasks, len(inp.tasks))) if p.tasks
                     else "none", _est(p) if p.tasks else "–",
                     e.runs_label if e else "–", _seeds(e) if e else "–",
                     p.word if p.tasks else NOT_TESTABLE])
    lines += ["Pooled over the tasks where it is tested:", "",
              *md_table(["subject", "tasks tested", "estimate [95% CI]", "runs per task", "seeds", "verdict"], rows)]
    if v.learning and not any(p.per_task for p in v.parts):
        named = list(dict.fromkeys(a for p in v.parts if p.primary for a in _algos_of(p)))
        lines += ["Not testable on any task: " + "; ".join(f"{t}: {_short_reason(inp, t, named)}" for t in inp.tasks)
                  + ".", ""]
    elif v.learning:
        heads = [p for p in v.parts]
        per = []
        for t in inp.tasks:
            cells = []
            for p in heads:
                r = p.per_task.get(t)
                if r is not None and r.estimate is not None:
                    e = r.estimate
                    cells.append(f"{_num(e.point)} [{_num(e.lo)}, {_num(e.hi)}], {word(r.verdict)}")
                elif t in p.untested:
                    cells.append(f"{NOT_TESTABLE} ({_short_reason(inp, t, _algos_of(p))})")
                else:
                    cells.append("–")
            per.append([t, *cells])
        lines += ["Task by task (the same statistic on one task's runs):", "",
                  *md_table(["task", *(p.subject for p in heads)], per)]
    if v.by_construction:
        counted = _algos_of(v.parts[0])
        table = claims.claim_compute(inp.run_stats, counted, table2).tables.get("compute")
        if table is not None and len(table):
            rows = [[r.algo, str(r.runs), f"{r.fp_min:g}–{r.fp_max:g}", f"{r.bp_min:g}–{r.bp_max:g}",
                     f"{r.paper_fp:g}/{r.paper_bp:g}"] for r in table.itertuples()]
            lines += ["Counted per critic update by the compute instrument, over every run:", "",
                      *md_table(["algorithm", "runs", "FP", "BP", "Table II FP/BP"], rows)]
    fig = figures.get(v.figure)
    if fig:
        lines += [f"![claim {v.key}]({Path(os.path.relpath(fig, readme.parent)).as_posix()})", ""]
    return lines
