"""``bench findings --readme``: the skeleton of ``results/README.md`` around the findings (issue 15).

:func:`render_readme` writes what was run (against the campaign's :class:`Plan`), the machine, the time taken,
the hand-written ``NOTES.md``, every claim of :mod:`bench.report.findings` with its rows, the leaderboard and
the figures embedded, and the published numbers. Rendering only: every number comes from the database or,
labelled, from the paper; links are rewritten relative to the README.
"""

from __future__ import annotations

import datetime as dt
import os
import re
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from bench.report.findings import README_TABLES, RULE, Report, finding_lines, md_table, published_lines
from bench.report.model import Group


def time_taken(runs: pd.DataFrame, run_stats: pd.DataFrame) -> list[str]:
    """CPU time (Σ of the runs' measured wall time, each on one core) and the calendar span of the runs."""
    lines = []
    if len(run_stats) and "wall_s" in run_stats:
        per = run_stats.groupby("algo")["wall_s"].sum() / 3600
        lines.append(f"- CPU time: {per.sum():,.2f} CPU-hours over {len(run_stats)} run(s) with stats (Σ of each "
                     "run's measured wall time; each run trains on one core): "
                     + ", ".join(f"{a} {v:,.2f}" for a, v in per.items()))
    started, finished = runs.get("started", pd.Series(dtype=object)).dropna(), \
        runs.get("finished", pd.Series(dtype=object)).dropna()
    if len(started) and len(finished):
        span = (max(finished) - min(started)).total_seconds() / 3600
        lines.append(f"- Calendar span: {min(started):%Y-%m-%d %H:%M} → {max(finished):%Y-%m-%d %H:%M} UTC "
                     f"({span:,.1f} h, resumed parts and pauses included)")
    return lines or ["- No run has finished yet."]


@dataclass
class Plan:
    """The campaign's planned grid (``bench findings --plan-*``): what the README measures completeness against."""

    tasks: list[str]
    algos: list[str]
    seeds: int | dict[str, int]
    """Seeds per task, for every algorithm or per algorithm (``{algo: seeds}``)."""

    def seeds_of(self, algo: str) -> int:
        return self.seeds[algo] if isinstance(self.seeds, dict) else self.seeds

    def grid(self) -> str:
        """'4 tasks × 5 algorithms × 5 seeds', or with seeds per algorithm '4 tasks × (3 algorithms × 10 seeds
        + 2 × 5)'."""
        by: dict[int, int] = {}
        for a in self.algos:
            by[self.seeds_of(a)] = by.get(self.seeds_of(a), 0) + 1
        if len(by) == 1:
            return f"{len(self.tasks)} tasks × {len(self.algos)} algorithms × {next(iter(by))} seeds"
        parts = [f"{n} algorithm{'s' if n != 1 else ''} × {k} seeds" if i == 0 else f"{n} × {k}"
                 for i, (k, n) in enumerate(sorted(by.items(), reverse=True))]
        return f"{len(self.tasks)} tasks × ({' + '.join(parts)})"


def plan_lines(plan: Plan, group: Group) -> list[str]:
    """Planned vs scored runs per task × algorithm, and what of the plan is missing (counts from the DB)."""
    cells, missing, total, scored = [], {}, 0, 0
    for env in plan.tasks:
        row = [env]
        for algo in plan.algos:
            c = group.counts.get((env, algo), {})
            n = int(c.get("done", 0)) + int(c.get("diverged", 0))
            k = plan.seeds_of(algo)
            total, scored = total + k, scored + min(n, k)
            row.append(f"{n}/{k}" if n >= k else f"**{n}/{k}**")
            if n < k:
                missing.setdefault(algo, []).append(env)
        cells.append(row)
    lines = [(f"Planned: {plan.grid()} = {total} runs; "
              f"**{scored} of them scored** (done or diverged) "
              + ("— the campaign is complete." if scored == total else
                 "— the campaign is **not complete**; every table, figure and verdict below covers only the runs "
                 "done. `make campaign` resumes it.")), "",
             "Scored runs / planned, per task × algorithm (bold: not complete):", "",
             *md_table(["task", *plan.algos], cells)]
    if missing:
        lines += ["Not yet run (or not finished): " + "; ".join(
            f"{a} on {len(e)} task(s)" if len(e) > 1 else f"{a} on {e[0]}" for a, e in missing.items()) + ".", ""]
    return lines


_LINK = re.compile(r"(\]\()([^)\s]+)(\))")


def rebase_links(text: str, src: Path, readme: Path) -> str:
    """Relative markdown link targets of a file in folder ``src`` rewritten to be relative to ``readme``'s
    folder (URLs, absolute paths and #anchors are left as they are)."""
    def sub(m: re.Match) -> str:
        target = m.group(2)
        if re.match(r"^([a-z][a-z0-9+.-]*:|/|#)", target):
            return m.group(0)
        return m.group(1) + Path(os.path.relpath(src / target, readme.parent)).as_posix() + m.group(3)

    return _LINK.sub(sub, text)


def _demote(markdown: str) -> list[str]:
    """A leaderboard file's body, headings one level down: from its first section up to its own figures
    (the README embeds the figures itself) or the next setting's section."""
    lines, body = [], False
    for line in markdown.splitlines():
        if line.startswith("## "):
            if body and line.startswith("## Figures"):
                break
            body = True
        elif body and line.startswith("# "):  # the next setting's section
            break
        if body:
            lines.append("#" + line if line.startswith("#") else line)
    return lines + [""]


AGGREGATE_FIGURES = ("aggregate_iqm", "probability_of_improvement")
TASK_FIGURES = (("learning curves", "learning_curves_{}"), ("return and Q", "{}_instr_return_q"),
                ("bias vs MC return", "{}_instr_bias"), ("backup gaps", "{}_instr_backup_gaps"),
                ("expansion", "{}_instr_expansion"))
"""File stems of the figures `bench plot` draws (bench/report/plots.py, instrument_plots.py); ``{}`` is the
task id made file-name safe."""


def figure_lines(plots: Path, readme: Path, tasks: list[str]) -> list[str]:
    """The PNGs of one setting's figure folder ``plots`` embedded: the aggregates, one row of images per
    task (matched by exact file name), then any other PNG there."""
    from bench.report.plots import safe_name

    if not plots.is_dir():
        return [f"No figures yet (`bench plot --out {plots}`).", ""]
    pngs = {p.stem: p for p in sorted(plots.glob("*.png"))}

    def img(stem: str) -> str:
        return f"![{stem}]({Path(os.path.relpath(pngs[stem], readme.parent)).as_posix()})"

    used = [s for s in AGGREGATE_FIGURES if s in pngs]
    lines = [line for s in used for line in (img(s), "")]
    rows = []
    for t in tasks:
        stems = [pattern.format(safe_name(t)) for _, pattern in TASK_FIGURES]
        rows.append([t, *[img(s) if s in pngs else "–" for s in stems]])
        used += [s for s in stems if s in pngs]
    if rows:
        lines += ["Per task (click an image for full size):", "",
                  *md_table(["task", *[title for title, _ in TASK_FIGURES]], rows)]
    lines += [line for s in pngs if s not in used for line in (img(s), "")]
    return lines


def render_readme(report: Report, readme: Path, out: Path, findings_path: Path, plan: Plan | None = None) -> str:
    """results/README.md: what was run (against ``plan``), machine, time, the leaderboard and figures embedded,
    every claim's rows with CIs and seeds, published numbers, and ``out/NOTES.md`` (hand-written) verbatim.
    Links are relative to ``readme``'s folder."""
    g, h = report.group, report.header
    rel = Path(os.path.relpath(out, readme.parent))
    versions = ", ".join(f"{k} {v}" for k, v in h["versions"].items())
    status = ", ".join(f"{n} {s}" for s, n in h["status"].items()) or "none"
    lines = ["# overbench results", "",
             ("Generated by `bench findings --readme` from the run database; every number below is from it, "
             "except the paper's, which are labelled."), "", "## What was run", "",
             (f"- Command: `make campaign` (Makefile; its variables set the budget), database `{rel}/overbench.db`, "
              f"committed packed as `{rel}/overbench.db.xz` (`make campaign-db` or `bench db unpack --out {rel}` "
              "restores it)"),
             f"- Tasks: {', '.join(h['tasks']) or '–'}", f"- Algorithms: {', '.join(h['algos']) or '–'}",
             (f"- Budget: {', '.join(f'{s:,}' for s in h['steps']) or '–'} environment steps per run, "
             f"{', '.join(map(str, h['seeds'])) or 0} seed(s) per task × algorithm; {h['runs']} run(s) ({status})"),
             (f"- Evaluation every {', '.join(f'{e:,}' for e in h['eval_every'] if e) or '–'} steps, "
             f"{', '.join(str(e) for e in h['episodes'] if e) or '–'} deterministic episode(s) each"),
             (f"- Settings that differ from the presets: "
             f"{', '.join(f'{k}={v}' for k, v in g.setting.items()) or 'none'}"), ""]
    if plan is not None:
        lines += plan_lines(plan, g)
    lines += ["## Machine", "", f"- Hosts: {', '.join(h['hosts']) or 'unknown'}",
              f"- Versions: {versions or 'unknown'}", "", "## Time taken", "",
              *time_taken(g.runs, report.run_stats), ""]
    notes = out / "NOTES.md"
    if notes.is_file():
        lines += ["## Reading the results (hand-written)", "", rebase_links(notes.read_text().strip(), out, readme), ""]
    link = Path(os.path.relpath(findings_path, readme.parent)).as_posix()
    lines += ["## Findings", "", RULE, "",
              f"The per-task tables behind every row: [{link}]({link}).", ""]
    lines += md_table(["claim", "verdict"], [[f"({f.number}) {f.claim}", f.verdict_text] for f in report.findings])
    for f in report.findings:
        lines += ["#" + line if line.startswith("## ") else line for line in finding_lines(f, tables=README_TABLES)]
    lines += ["## Leaderboard", "",
              f"`bench leaderboard` of the same database ([{rel}/leaderboard.md]({rel}/leaderboard.md), CSV beside it):", ""]
    board = out / "leaderboard.md"
    lines += (_demote(rebase_links(board.read_text(), out, readme)) if board.is_file()
              else ["No leaderboard yet (`bench leaderboard`).", ""])
    plots = out / "plots" if report.groups == 1 else out / "plots" / g.key  # bench.report.plots.group_dir
    lines += ["## Figures", "", *figure_lines(plots, readme, h["tasks"])]
    lines += published_lines(g)
    lines += [f"_Generated {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC._"]
    return "\n".join(lines) + "\n"
