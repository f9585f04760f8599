"""Blocks of documentation text made from committed results files, so that no number is typed by hand.

Each block function takes the repository root and the page it goes into (for relative links) and returns
Markdown. It reads only committed files (``results/…``); where one is missing or has no part the block needs,
the block says so instead of failing, so that a campaign being replaced never breaks the documentation build.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

CAMPAIGN = "results/campaign"
"""The campaign to quote when the Makefile's ``CAMPAIGN_OUT`` folder has no report yet (:func:`campaign`)."""
FIGURES = ("aggregate_iqm.png", "probability_of_improvement.png")
"""The teaser's figure: the first of these under ``<campaign>/plots/`` (else the first PNG there)."""
TRANSCRIPT = "results/make-run.txt"
"""What `make run` printed, captured by `make docs-transcript`; the excerpts quote it."""


def campaign(root: Path) -> str:
    """The committed campaign the documentation quotes: the Makefile's ``CAMPAIGN_OUT`` (what ``make campaign``
    writes) once it holds a leaderboard or findings, else :data:`CAMPAIGN`."""
    m = re.search(r"^CAMPAIGN_OUT\s*\??=\s*(\S+)", read(root, "Makefile") or "", flags=re.MULTILINE)
    if m and any((root / m.group(1) / f).is_file() for f in ("leaderboard.md", "findings.md")):
        return m.group(1)
    return CAMPAIGN


def read(root: Path, rel: str) -> str | None:
    path = root / rel
    return path.read_text() if path.is_file() else None


def link(root: Path, page: str, target: str) -> str:
    """``target`` (relative to the root) as a link relative to ``page``'s folder, '/'-separated."""
    return Path(os.path.relpath(root / target, (root / page).parent)).as_posix()


def section(text: str, heading: str) -> str | None:
    """The body under the first ``## heading`` (up to the next heading of level ≤ 2), or None."""
    m = re.search(rf"^## {re.escape(heading)}\s*$(.*?)(?=^#{{1,2}} |\Z)", text, flags=re.MULTILINE | re.DOTALL)
    return m.group(1) if m else None


def tables(text: str) -> list[str]:
    """Every Markdown table in ``text`` (its lines, header and separator included), in order."""
    found, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(line)
        else:
            if len(current) >= 2 and re.match(r"^\|[\s:|-]+\|$", current[1]):
                found.append("\n".join(current))
            current = []
    return found


def _budget(leaderboard: str) -> str | None:
    m = re.search(r"^- Budget: (.*)$", leaderboard, flags=re.MULTILINE)
    if not m:
        return None
    parts = [p.strip() for p in m.group(1).split(";")]
    kept = [p for p in parts if not p.startswith(("tasks:", "algorithms:"))]
    for p in parts:
        for label in ("tasks", "algorithms"):
            if p.startswith(f"{label}:"):
                kept.append(f"{len(p.split(':', 1)[1].split(','))} {label}")
    return "; ".join(kept)


def verdict_table(report: str) -> str | None:
    """The verdict table of the campaign report (``results/README.md``: ``| # | claim …``) with its claim, verdict
    and effect columns only (its anchors and figure links are relative to that file)."""
    lines = report.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("| # | claim")), None)
    if start is None:
        return None
    rows = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows.append("| " + " | ".join(cells[1:4]) + " |")
    return "\n".join(rows)


def verdict_rule(root: Path, page: str) -> str:
    """The report's verdict rule, as ``results/README.md`` states it (its **Verdict rule.** paragraph)."""
    report = read(root, "results/README.md") or ""
    para = next((p for p in report.split("\n\n") if p.startswith("**Verdict rule.**")), None)
    if para is None:
        return "No campaign report yet: `make campaign-report` writes `results/README.md` and its verdict rule."
    return f"{para}\n\n(Quoted from [`results/README.md`]({link(root, page, 'results/README.md')}).)"


def teaser(root: Path, page: str) -> str:
    """The results teaser: the campaign's budget, the paper's claims with their verdicts (the report's verdict
    table, ``results/README.md``), the aggregate table and one figure, from ``results/campaign/leaderboard.md`` and
    its ``plots/``."""
    camp = campaign(root)
    leaderboard, findings = read(root, f"{camp}/leaderboard.md"), read(root, f"{camp}/findings.md")
    if leaderboard is None and findings is None:
        return "No committed campaign yet: `make campaign` runs it and `make campaign-report` writes its report."
    out = []
    budget = _budget(leaderboard or "") or _budget(findings or "")
    if budget:
        out.append(f"Budget of the committed campaign (`{camp}/`): {budget}.")
    claims = section(findings or "", "Summary")
    verdicts = verdict_table(read(root, "results/README.md") or "")
    if verdicts:
        out.append(f"**The paper's claims, checked** ([the report]({link(root, page, 'results/README.md')})):")
        out.append(verdicts)
    elif claims and tables(claims):
        out.append(f"**The paper's claims, checked** ([findings]({link(root, page, camp + '/findings.md')})):")
        out.append(tables(claims)[0])
    aggregates = section(leaderboard or "", "Aggregates across tasks")
    if aggregates and tables(aggregates):
        out.append("**Across tasks**, normalised final return ([leaderboard]"
                   f"({link(root, page, camp + '/leaderboard.md')})):")
        out.append(tables(aggregates)[-1])
    plots = root / camp / "plots"
    figure = next((plots / f for f in FIGURES if (plots / f).is_file()), None)
    if figure is None and plots.is_dir():
        figure = next(iter(sorted(plots.glob("*.png"))), None)
    if figure is not None:
        rel = figure.relative_to(root).as_posix()
        alt = re.search(rf"!\[([^\]]*)\]\(plots/{re.escape(figure.name)}\)", leaderboard or "")
        out.append(f"![{alt.group(1) if alt else figure.stem.replace('_', ' ')}]({link(root, page, rel)})")
    return "\n\n".join(out)


def make_run(root: Path, page: str) -> str:
    """An excerpt of what `make run` printed (``results/make-run.txt``): its first line, the last runs done, the
    summary, the first leaderboard table and where the leaderboard was written."""
    text = read(root, TRANSCRIPT)
    if text is None:
        return f"(`{TRANSCRIPT}` is missing: `make docs-transcript` captures it.)"
    lines = [line.rstrip() for line in text.splitlines() if line.strip()]
    finished = next((i for i, line in enumerate(lines) if line.startswith("finished:")), len(lines))
    done = [line for line in lines[:finished] if line.lstrip().startswith("done ")][-2:]
    board = []
    for line in lines[finished + 1:]:
        if board and not line.startswith(tuple("┏┃┡│└├╇┣")):
            break
        if board or line.startswith("Maximum average return"):
            board.append(line)
    written = [line for line in lines if line.startswith("leaderboard:")]
    body = lines[:1] + ["..."] * bool(done) + done + lines[finished:finished + 1] + board + ["..."] * bool(written)
    return "```text\n$ make run\n" + "\n".join(body + written[-1:]) + "\n```"


def _generated_line(text: str) -> str | None:
    m = re.search(r"^Generated by (`[^`]+`) on (.+?) on (\d{4}-\d\d-\d\d[^;]*?); the command took (.+?)\.(?:\s|$)",
                  text, flags=re.MULTILINE)
    return (f"Measured by {m.group(1)} on {m.group(2)} ({m.group(3)}; {m.group(4)})") if m else None


def perf(root: Path, page: str, rel: str = "results/perf.md") -> str:
    """The throughput table of ``results/perf.md`` (or another ``bench perf`` report) and how it was made."""
    text = read(root, rel)
    if text is None or not tables(text):
        return f"(`{rel}` has no table yet: `bench perf` writes it.)"
    out = [tables(text)[0]]
    made = _generated_line(text)
    out.append(f"{made}; the report: [`{rel}`]({link(root, page, rel)})." if made
               else f"The report: [`{rel}`]({link(root, page, rel)}).")
    return "\n\n".join(out)


def perf_sb3(root: Path, page: str) -> str:
    """The throughput table against Stable-Baselines3, ``results/perf-sb3.md``."""
    return perf(root, page, "results/perf-sb3.md")


def perf_limit(root: Path, page: str) -> str:
    """The limit, grid and memory cases of ``results/perf-limit.md``."""
    return perf(root, page, "results/perf-limit.md")


def profile(root: Path, page: str) -> str:
    """The measured Table II of ``results/profile.md`` (``bench profile``)."""
    text = read(root, "results/profile.md")
    body = section(text or "", "Table II, measured (per critic update)")
    if not body or not tables(body):
        return "(`results/profile.md` has no Table II yet: `bench profile` writes it.)"
    made = _generated_line(text)
    rel = link(root, page, "results/profile.md")
    return tables(body)[0] + "\n\n" + (f"{made}; the report: [`results/profile.md`]({rel})." if made
                                        else f"The report: [`results/profile.md`]({rel}).")


def _number(text: str) -> float | None:
    try:
        return float(text.replace(",", ""))
    except ValueError:
        return None


def compute_cost(root: Path, page: str) -> str:
    """Per algorithm, the campaign's mean MFLOP and ms per environment step over its tasks, and each as a
    multiple of ddpg's (from the leaderboard's "Compute cost" table)."""
    camp = campaign(root)
    body = section(read(root, f"{camp}/leaderboard.md") or "", "Compute cost")
    if not body or not tables(body):
        return "(The committed campaign's leaderboard has no compute-cost table yet.)"
    sums: dict[str, list[list[float]]] = {}
    for line in tables(body)[0].splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) < 4:
            continue
        flops, ms = _number(cells[2]), _number(cells[3])
        if flops is not None and ms is not None:
            sums.setdefault(cells[1], []).append([flops, ms])
    means = {a: (sum(r[0] for r in rows) / len(rows), sum(r[1] for r in rows) / len(rows), len(rows))
             for a, rows in sorted(sums.items())}
    base = means.get("ddpg")
    out = ["| algorithm | tasks | MFLOP / env step | ms / env step | × ddpg (FLOPs, time) |",
           "|---|:---:|:---:|:---:|:---:|"]
    for algo, (flops, ms, n) in means.items():
        ratio = f"{flops / base[0]:.1f}, {ms / base[1]:.1f}" if base and base[0] and base[1] else "—"
        out.append(f"| {algo} | {n} | {flops:,.1f} | {ms:,.2f} | {ratio} |")
    rel = link(root, page, f"{camp}/leaderboard.md")
    return "\n".join(out) + f"\n\nMeans over the tasks of the committed campaign's [leaderboard]({rel}) (Compute cost)."
