"""Leaderboards from the report model: the paper's Table I layout, final return, AUC, run accounting,
robust aggregates.

Rendering only: :mod:`bench.report.model` turns the run database into groups of one setting each
(:class:`~bench.report.model.Group`), :mod:`bench.report.aggregate` aggregates them; this module writes
one :class:`View` per group as markdown (:func:`render_markdown`), CSV and rich tables
(:func:`render_csv`, :func:`print_rich`), embedding the figures of :mod:`bench.report.plots`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from bench.report.aggregate import Aggregates, aggregates
from bench.report.captions import CAPTIONS, TITLES, last_evaluations
from bench.report.model import (
    BASELINE,
    BOOT_REPS,
    COUNT_KEYS,
    FEW_CI,
    FEW_RUNS,
    LAST_K,
    Cell,
    Group,
    compute_frame,
    final_k,
    header,
    load,
    tables,
)
from bench.report.plots import embedded_figures, group_dir


@dataclass
class View:
    """Everything one setting's leaderboard shows, computed once."""

    group: Group
    tables: dict
    agg: Aggregates
    last_k: int = LAST_K
    reps: int = BOOT_REPS
    compute: pd.DataFrame | None = None
    figures: list[tuple[str, str]] = field(default_factory=list)
    by_suite: list[tuple[str, Aggregates]] = field(default_factory=list)
    """(suite, its aggregates) for each suite whose own aggregates compare an algorithm ``agg`` leaves out."""


def suite_aggregates(frame: pd.DataFrame, agg: Aggregates, **kwargs) -> list[tuple[str, Aggregates]]:
    """When the across-task aggregates leave algorithms out (a partial grid), the aggregates of each suite
    (its tasks in ``frame``) that compare one of them, so no algorithm's aggregate is hidden by another
    suite's missing runs."""
    if not agg.left_out:
        return []
    import suites

    present, out = set(frame["env"]), []
    for name, suite in suites.SUITES.items():
        envs = set(suite.env_ids) & present
        if envs and envs != present:  # a suite that is the whole frame has the across-task aggregates
            sub = aggregates(frame[frame["env"].isin(envs)], **kwargs)
            if set(sub.iqm) & set(agg.left_out):
                out.append((name, sub))
    return out


def view(group: Group, last_k: int = LAST_K, reps: int = BOOT_REPS, normalise: str = "reference",
         compute: pd.DataFrame | None = None, figures: list[tuple[str, str]] | None = None) -> View:
    t = tables(group.frame, last_k, group.diverged_ids)
    kwargs = {"last_k": last_k, "reps": reps, "normalise": normalise, "random": group.random}
    agg = aggregates(group.frame, **kwargs)
    return View(group, t, agg, last_k, reps, compute, figures or [], suite_aggregates(group.frame, agg, **kwargs))


def _grid(cells: dict[tuple[str, str], Cell], envs: list[str], algos: list[str]) -> list[list[str]]:
    rows = []
    for env in envs:
        present = [cells[(env, a)].mean for a in algos if (env, a) in cells]
        best = max(present) if present else None
        rows.append([env] + [cells[(env, a)].text(bold=cells[(env, a)].mean == best) if (env, a) in cells else "–"
                             for a in algos])
    return rows


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + [":---:"] * (len(head) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _summary(v: View, envs: list[str]) -> list[str]:
    """One line per task (Table I leader and its margin) and one for the aggregates."""
    t, agg = v.tables, v.agg
    lines = []
    for env in envs:
        ranked = sorted(((c.mean, a) for (e, a), c in t["max"].items() if e == env), reverse=True)
        lead = t["max"][(env, ranked[0][1])]
        text = f"- **{env}**: {ranked[0][1]} leads on maximum average return ({lead.text()}, {lead.seeds} seeds"
        if lead.at_step is not None and lead.at_step == lead.first_step:
            text += f"; at its first evaluation, step {lead.at_step:,}"  # before most updates: not learning yet
        text += ")"
        if len(ranked) > 1:
            second = t["max"][(env, ranked[1][1])]
            text += f", {ranked[0][0] - ranked[1][0]:.1f} ahead of {ranked[1][1]} ({second.text()})"
        final = max(((c.mean, a) for (e, a), c in t["final"].items() if e == env))[1]
        lines.append(text + f"; on final return {final} leads ({t['final'][(env, final)].text()}).")
    if agg.iqm:
        where = "Across tasks" if not agg.skipped else \
            f"Across {len(agg.tasks)} of {len(agg.tasks) + len(agg.skipped)} tasks"
        text = _agg_summary(agg, where)
        if agg.left_out:
            text += f"; not in the aggregates: {', '.join(agg.left_out)} (they lack tasks, see Aggregates)"
        lines.append(text + ".")
    for suite, sub in v.by_suite:
        lines.append(_agg_summary(sub, f"{suite} only ({len(sub.tasks)} tasks, {len(sub.iqm)} algorithms)") + ".")
    return lines


def _agg_summary(agg: Aggregates, where: str) -> str:
    """The summary's sentence on one set of aggregates (``agg.iqm`` non-empty)."""
    best = max(agg.iqm, key=lambda a: (agg.iqm[a].point, a))
    text = (f"- **{where}** ({agg.normalise} normalisation): highest IQM of normalised final return: "
            f"{best} ({agg.iqm[best].text()})")
    if best in agg.poi:
        p = agg.poi[best]
        if p.degenerate or p.runs <= FEW_CI:
            verdict = "; too few runs per task to call a difference"
        elif p.lo > 0.5 or p.hi < 0.5:
            verdict = "; the CI excludes 0.5"
        else:
            verdict = "; the CI includes 0.5, so the lead is not resolved at this budget"
        text += f"; P({best} > {agg.baseline}) = {p.text()}{verdict}"
    few = min(agg.runs.values())
    if few < FEW_RUNS:
        text += (f" (from only {few} run(s) per task: the bootstrap CIs understate the uncertainty, "
                 "see the caveat under the aggregates)")
    return text


def _runs_lines(g: Group, envs: list[str], algos: list[str]) -> list[str]:
    if not g.counts:
        return []
    rows = [[env] + [" / ".join(str(g.counts[(env, a)][k]) for k in COUNT_KEYS) if (env, a) in g.counts else "–"
                     for a in algos] for env in envs]
    lines = ["## Runs", "", CAPTIONS["runs"], "", _md_table(["Task", *algos], rows), ""]
    return lines + [f"- {note}." for note in g.notes] + ([""] if g.notes else [])


def _header_lines(v: View, title: str) -> list[str]:
    h = header(v.group.runs, v.group.frame)
    versions = ", ".join(f"{k} {val}" for k, val in h["versions"].items())
    status = ", ".join(f"{n} {s}" for s, n in h["status"].items()) or "none"
    budget = (f"{', '.join(f'{s:,}' for s in h['steps'])} environment steps per run; "
              f"{', '.join(map(str, h['seeds'])) or 0} scored seed(s) per task × algorithm; "
              f"{h['runs']} run(s) ({status}); "
              f"tasks: {', '.join(h['tasks'])}; algorithms: {', '.join(h['algos'])}")
    unscored = sorted({a for _, a in v.group.counts} - set(h["algos"]))
    if unscored:
        budget += f" (no scored run, see Runs: {', '.join(unscored)})"
    every = ", ".join(f"{e:,}" if isinstance(e, int) else str(e) for e in h["eval_every"])
    evals = (f"{every} steps, {', '.join(map(str, h['episodes']))} deterministic episodes each; "
             "done and diverged runs are scored (see Runs)")
    overrides = ", ".join(f"{k}={val}" for k, val in v.group.setting.items()) or "none"
    return [f"# {title}", "", f"- Budget: {budget}", f"- Evaluation every {evals}",
            f"- Settings shared by all runs that differ from their algorithms' presets: {overrides}",
            f"- Machine: {', '.join(h['hosts']) or 'unknown'}; versions: {versions}",
            f"- Generated: {h['date']} on {h['built_on']} by `bench leaderboard` from the run database", ""]


def render_markdown(v: View, title: str = "overbench leaderboard") -> str:
    """One setting's leaderboard as markdown (``v.figures`` = (title, relative path) of PNGs to embed)."""
    t = v.tables
    h = header(v.group.runs, v.group.frame)
    algos, envs = h["algos"], sorted({e for e, _ in t["max"]})
    lines = _header_lines(v, title)
    if envs:
        lines += ["## Summary", "", *_summary(v, envs), ""]
    else:
        lines += ["No scored runs with evaluations in the database yet.", ""]
    lines += _runs_lines(v.group, sorted({e for e, _ in v.group.counts}), sorted({a for _, a in v.group.counts}))
    finals = last_evaluations(final_k(v.group.frame, v.last_k))
    for key in ("max", "final", "auc"):
        caption = CAPTIONS[key].format(episodes=", ".join(map(str, h["episodes"])), last_k=finals)
        lines += [f"## {TITLES[key]}", "", caption, "", _md_table(["Task", *algos], _grid(t[key], envs, algos)), ""]
    lines += _aggregate_lines(v, finals)
    if v.compute is not None and len(v.compute):
        def num(x: float, fmt: str) -> str:
            return "–" if pd.isna(x) else format(x, fmt)

        rows = [[r.env, r.algo, num(r.flops_per_env_step / 1e6, ",.2f"), num(r.ms_per_env_step, ".3f")]
                for r in v.compute.sort_values(["env", "algo"]).itertuples()]
        lines += ["## Compute cost", "", CAPTIONS["compute"], "",
                  _md_table(["Task", "Algorithm", "MFLOP / env step", "ms / env step"], rows), ""]
    if v.figures:
        lines += ["## Figures", "", CAPTIONS["curves"], ""]
        for fig_title, rel in v.figures:
            lines += [f"![{fig_title}]({rel})", ""]
    return "\n".join(lines).rstrip("\n")


def _aggregate_lines(v: View, finals: str) -> list[str]:
    lines = ["## Aggregates across tasks", "", *_agg_block(v.agg, finals, v.reps)]
    for suite, sub in v.by_suite:
        lines += [f"### {suite} only", "", (f"The aggregates of the {suite} suite's tasks alone, so the algorithms "
                  "left out above for lacking other tasks are compared here."), "", *_agg_block(sub, finals, v.reps)]
    return lines


def _agg_block(agg: Aggregates, finals: str, reps: int) -> list[str]:
    lines = []
    if agg.skipped:
        lines += [f"- {task} is not aggregated: {why}." for task, why in agg.skipped.items()] + [""]
    if agg.left_out:
        lines += [f"- {a} is not aggregated: {why}." for a, why in agg.left_out.items()] + [""]
    if not agg.iqm:
        return [*lines, "No task has both normalisation bounds and scored runs: nothing to aggregate.", ""]
    base = agg.baseline or BASELINE
    if agg.normalise == "reference":
        bounds = "; ".join(f"{t}: random {agg.low[t]:.1f}, reference {agg.high[t]:.1f} ({agg.sources[t]})"
                           for t in agg.tasks)
    else:
        bounds = "; ".join(f"{t}: low {agg.low[t]:.1f}, high {agg.high[t]:.1f}" for t in agg.tasks)
    lines += [CAPTIONS[f"agg_{agg.normalise}"].format(last_k=finals) + " " +
              CAPTIONS["agg_stats"].format(baseline=base, reps=f"{reps:,}"), "",
              f"Aggregated over {len(agg.tasks)} task(s), normalisation bounds: {bounds}.", ""]
    best_iqm = max(i.point for i in agg.iqm.values())
    best_mean = max(i.point for i in agg.mean.values())
    rows = [[a, str(agg.runs[a]), agg.iqm[a].text(agg.iqm[a].point == best_iqm),
             agg.mean[a].text(agg.mean[a].point == best_mean),
             agg.poi[a].text() if a in agg.poi else ("(baseline)" if a == agg.baseline else "–")]
            for a in sorted(agg.iqm)]
    head = ["Algorithm", "runs per task", "IQM [95% CI]", "Mean [95% CI]", f"P(X > {base}) [95% CI]"]
    lines += [_md_table(head, rows), ""]
    lines += [f"- {a}: the aggregates use {agg.runs[a]} run(s) per task, the fewest it has on an aggregated task "
              f"(a stratified bootstrap needs equal counts); left out: {cut}." for a, cut in agg.cut.items()]
    lines += [""] if agg.cut else []
    few = min(agg.runs.values())
    if 1 < few < FEW_RUNS:
        lines += [(f"Caveat: {few} runs per task. A bootstrap can only recombine those same runs, so with this "
                   "few the intervals are narrower than the real uncertainty: treat them as lower bounds, and "
                   f"prefer ≥ {FEW_RUNS} seeds before calling a winner."), ""]
    if agg.baseline is None:
        why = f" ({agg.left_out[BASELINE]})" if BASELINE in agg.left_out else ""
        lines += [f"No {BASELINE} in the aggregates{why}: no probability of improvement.", ""]
    return lines


def views(store, out: Path, last_k: int = LAST_K, normalise: str = "reference",
          plots_dir: Path | None = None) -> list[View]:
    """One :class:`View` per setting group of ``store`` (figures from ``plots_dir``, default ``out/plots``)."""
    groups = load(store)
    plots_dir = plots_dir if plots_dir is not None else out / "plots"
    out_views = []
    for i, g in enumerate(groups):
        scored = g.runs.loc[g.runs["status"].isin(["done", "diverged"]), "id"].tolist() if len(g.runs) else []
        v = view(g, last_k, normalise=normalise, compute=compute_frame(store, run_ids=scored))
        v.figures = embedded_figures(sorted({e for e, _ in v.tables["max"]}), v.agg, out,
                                     group_dir(plots_dir, groups, i))
        out_views.append(v)
    return out_views


def render_document(vs: list[View]) -> str:
    """The whole leaderboard.md: one setting as before, several as one section each (never mixed)."""
    if len(vs) == 1:
        return render_markdown(vs[0])
    intro = ["# overbench leaderboard", "",
             (f"This database holds runs of {len(vs)} settings. Runs are compared only within a setting "
              "(same budget and non-remedy config): each has its own tables below."), ""]
    intro += [f"- Setting {i + 1}: {v.group.label} ({len(v.group.runs)} run(s))" for i, v in enumerate(vs)]
    parts = ["\n".join(intro)]
    parts += [render_markdown(v, title=f"Setting {i + 1}: {v.group.label}") for i, v in enumerate(vs)]
    return "\n\n".join(parts)


def render_csv(vs: list[View]) -> str:
    """Long format ``table,env,algo,mean,std,seeds,setting,tasks``: one row per quantity.

    ``table`` names the quantity: ``max``/``final``/``auc`` (mean ± std over seeds); ``n_done``/``n_diverged``/
    ``n_failed``/``n_unfinished`` (run counts in ``mean``); ``iqm``/``mean_norm``/``poi_vs_ddpg`` with
    ``env = all`` (point estimate, ``seeds`` = runs per task used, ``tasks`` = the aggregated tasks, ``;``-joined)
    and their CI bounds as ``<name>_lo``/``<name>_hi``, and the same with ``env = suite:<name>`` for the per-suite
    aggregates of a partial grid (:func:`suite_aggregates`);
    ``flops_per_env_step``/``ms_per_env_step`` where compute stats exist. ``setting`` is the group label
    ('' when the database holds one setting).
    """
    rows = []
    for v in vs:
        label = v.group.label
        for key, cells in v.tables.items():
            for (env, algo), c in sorted(cells.items()):
                rows.append({"table": key, "env": env, "algo": algo, "mean": c.mean, "std": c.std,
                             "seeds": c.seeds, "setting": label})
        for (env, algo), counts in sorted(v.group.counts.items()):
            for k in COUNT_KEYS:
                rows.append({"table": f"n_{k}", "env": env, "algo": algo, "mean": counts[k], "setting": label})
        for where, agg in [("all", v.agg), *((f"suite:{name}", sub) for name, sub in v.by_suite)]:
            for name, d in (("iqm", agg.iqm), ("mean_norm", agg.mean), (f"poi_vs_{BASELINE}", agg.poi)):
                for algo, i in sorted(d.items()):
                    for suffix, x in (("", i.point), ("_lo", i.lo), ("_hi", i.hi)):
                        rows.append({"table": name + suffix, "env": where, "algo": algo, "mean": x,
                                     "seeds": agg.runs[algo], "setting": label, "tasks": ";".join(agg.tasks)})
        if v.compute is not None:
            for r in v.compute.sort_values(["env", "algo"]).itertuples():
                for name in ("flops_per_env_step", "ms_per_env_step"):
                    rows.append({"table": name, "env": r.env, "algo": r.algo, "mean": getattr(r, name),
                                 "setting": label})
    df = pd.DataFrame(rows, columns=["table", "env", "algo", "mean", "std", "seeds", "setting", "tasks"])
    df["seeds"] = df["seeds"].astype("Int64")
    return df.to_csv(index=False, float_format="%.6g")


def print_rich(vs: list[View], console) -> None:
    from rich.table import Table

    for i, v in enumerate(vs):
        if len(vs) > 1:
            console.print(f"[bold]Setting {i + 1}: {v.group.label}[/]")
        algos = sorted({a for _, a in v.tables["max"]})
        envs = sorted({e for e, _ in v.tables["max"]})
        for key in ("max", "final"):
            table = Table(title=f"{TITLES[key]} (mean ± std over seeds)", title_justify="left")
            table.add_column("Task", style="bold")
            for a in algos:
                table.add_column(a, justify="right")
            for row in _grid(v.tables[key], envs, algos):
                table.add_row(*[cell.replace("**", "") if "**" not in cell
                                else f"[bold green]{cell.replace('**', '')}[/]" for cell in row])
            console.print(table)
        if v.group.counts:
            runs = Table(title="Runs: done / diverged / failed / unfinished", title_justify="left")
            runs.add_column("Task", style="bold")
            run_algos = sorted({a for _, a in v.group.counts})
            for a in run_algos:
                runs.add_column(a, justify="right")
            for env in sorted({e for e, _ in v.group.counts}):
                runs.add_row(env, *[" / ".join(str(v.group.counts[(env, a)][k]) for k in COUNT_KEYS)
                                    if (env, a) in v.group.counts else "–" for a in run_algos])
            console.print(runs)
        for note in v.group.notes:
            console.print(f"[yellow]note:[/] {note}")
        agg = v.agg
        if agg.iqm:
            table = Table(title=f"Normalised final return ({agg.normalise}) over {len(agg.tasks)} task(s), "
                                "95% bootstrap CIs", title_justify="left")
            for col in ("Algorithm", "IQM", "Mean", f"P(X > {agg.baseline or BASELINE})"):
                table.add_column(col, justify="left" if col == "Algorithm" else "right")
            for a in sorted(agg.iqm):
                table.add_row(a, agg.iqm[a].text(), agg.mean[a].text(), agg.poi[a].text() if a in agg.poi else "–")
            console.print(table)


def write(store, out: str | Path, formats: tuple[str, ...] = ("md", "csv"), console=None,
          last_k: int = LAST_K, plots_dir: str | Path | None = None, normalise: str = "reference") -> list[Path]:
    """Write ``leaderboard.md`` / ``.csv`` under ``out`` (and print with rich); return the paths.

    The markdown embeds the figures of ``bench plot --out <plots_dir>`` (default ``<out>/plots``).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    vs = views(store, out, last_k, normalise, Path(plots_dir) if plots_dir is not None else None)
    paths = []
    if "md" in formats:
        p = out / "leaderboard.md"
        p.write_text(render_document(vs) + "\n")
        paths.append(p)
    if "csv" in formats:
        p = out / "leaderboard.csv"
        p.write_text(render_csv(vs))
        paths.append(p)
    if console is not None:
        print_rich(vs, console)
    return paths
