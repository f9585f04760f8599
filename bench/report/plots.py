"""Figures from the run database (``bench plot``): learning curves, aggregate IQM, probability of improvement.

* ``learning_curves_<task>``: per task, the seed-mean evaluation return against environment steps with
  a shaded band of ± half a standard deviation across seeds (the paper's learning-curve layout,
  :func:`bench.report.stats.mean_and_half_std_band`);
* ``aggregate_iqm``: IQM and mean of normalised final returns per algorithm with 95% stratified
  bootstrap CIs (:func:`bench.report.aggregate.aggregates`, the numbers of the leaderboard);
* ``probability_of_improvement``: P(algorithm > DDPG) with 95% CIs;
* the overestimation-instrument figures of :mod:`bench.report.instrument_plots`.

Each figure is written as PNG and SVG. Every algorithm has one colour in every figure
(:mod:`bench.report.palette`). Output is deterministic: no dates or versions in the metadata, a fixed SVG hash salt.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench.report import model, stats
from bench.report.aggregate import Aggregates, aggregates
from bench.report.instrument_plots import plot_instruments
from bench.report.palette import COLORS, FALLBACK, color, colors  # noqa: F401 - the one colour map, re-exported

FORMATS = ("png", "svg")
DPI = 110
RC = {"svg.hashsalt": "overbench", "svg.fonttype": "path", "font.size": 10, "axes.grid": True,
      "grid.alpha": 0.3, "axes.spines.top": False, "axes.spines.right": False}
METADATA = {"png": {"Software": None}, "svg": {"Date": None, "Creator": None}}


def safe_name(text: str) -> str:
    """A file-name-safe version of a task id (``HopperBulletEnv-v0`` stays as it is)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text)


def planned_figures(envs: list[str], agg: Aggregates) -> list[tuple[str, str, Callable]]:
    """(title, file stem, draw) of every figure :func:`write` draws, in the leaderboard's order;
    ``draw(by_env, episodes, diverged)`` returns the figure (``by_env``: env -> algo -> (steps, curves);
    ``diverged``: env -> algo -> diverged seeds)."""
    out: list[tuple[str, str, Callable]] = [
        (f"{env}: learning curves", f"learning_curves_{safe_name(env)}",
         lambda by_env, episodes, diverged, env=env: learning_curves(env, by_env[env], episodes,
                                                                     diverged.get(env))) for env in envs]
    if agg.iqm:
        out.append(("Aggregate IQM and mean of normalised final return, 95% CIs", "aggregate_iqm",
                    lambda by_env, episodes, diverged: aggregate_iqm(agg)))
    if agg.poi:
        out.append((f"Probability of improvement over {agg.baseline}, 95% CIs", "probability_of_improvement",
                    lambda by_env, episodes, diverged: probability_of_improvement(agg)))
    return out


def figure_files(envs: list[str], agg: Aggregates) -> list[tuple[str, str]]:
    """(title, file stem) of every figure :func:`write` draws, in the leaderboard's order."""
    return [(title, stem) for title, stem, _ in planned_figures(envs, agg)]


def embedded_figures(envs: list[str], agg: Aggregates, out: Path,
                     plots_dir: Path) -> list[tuple[str, str]]:
    """(title, path relative to ``out``) of the PNGs the leaderboard in ``out`` embeds: the figures
    :func:`write` draws into ``plots_dir``, then any other PNG already there (instrument plots), by name."""
    found = sorted(p.stem for p in plots_dir.glob("*.png")) if plots_dir.is_dir() else []
    mine = [(title, name) for title, name in figure_files(envs, agg) if name in found]  # drawn by `bench plot`
    names = {name for _, name in mine}
    extra = [stem for stem in found if stem not in names]
    rel = Path(os.path.relpath(plots_dir, out))
    extra_titles = [(stem.replace("_", " "), stem) for stem in extra]
    return [(title, (rel / f"{name}.png").as_posix()) for title, name in mine + extra_titles]


# ------------------------------------------------------------------------------------------------ figures
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _steps_formatter():
    from matplotlib.ticker import FuncFormatter

    def fmt(x: float, _pos) -> str:
        if abs(x) >= 1e6:
            return f"{x / 1e6:g}M"
        return f"{x / 1e3:g}k" if abs(x) >= 1e3 else f"{x:g}"

    return FuncFormatter(fmt)


def learning_curves(env: str, data: dict[str, tuple[np.ndarray, np.ndarray]], episodes: str,
                    diverged: dict[str, int] | None = None):
    """One task's figure: ``data`` = algo -> (steps [E], curves [seeds, E]); ``diverged`` = algo -> how
    many of its seeds diverged (their curves are filled after the divergence; the legend says so)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.5), layout="constrained")
    for algo in sorted(data):
        steps, c = data[algo]
        mean, lower, upper = stats.mean_and_half_std_band(c)
        d = (diverged or {}).get(algo, 0)
        note = f", {d} diverged: scored as random after it" if d else ""
        ax.plot(steps, mean, color=color(algo), lw=2, marker="o", ms=3, ls="--" if d else "-",
                label=f"{algo} ({c.shape[0]} seed{'s' if c.shape[0] != 1 else ''}{note})")
        ax.fill_between(steps, lower, upper, color=color(algo), alpha=0.2, lw=0)
    ax.xaxis.set_major_formatter(_steps_formatter())
    ax.set_xlabel("environment steps")
    ax.set_ylabel(f"average return (mean of {episodes} eval episodes)")
    ax.set_title(f"{env}: learning curves\nline = mean over seeds, band = ± ½ std across seeds", fontsize=10)
    ax.legend(loc="best", fontsize=9, frameon=False)
    return fig


def _interval_panel(ax, intervals: dict[str, model.Interval], algos: list[str]) -> None:
    for i, algo in enumerate(algos):
        iv = intervals[algo]
        ax.errorbar([iv.point], [i], xerr=[[iv.point - iv.lo], [iv.hi - iv.point]], fmt="o", ms=8,
                    color=color(algo), ecolor=color(algo), elinewidth=3, capsize=5)
    ax.set_yticks(range(len(algos)), algos)
    ax.set_ylim(-0.6, len(algos) - 0.4)
    ax.invert_yaxis()


def _subtitle(agg: Aggregates, intervals: dict[str, model.Interval]) -> str:
    tasks = f"{len(agg.tasks)} task{'s' if len(agg.tasks) != 1 else ''}"
    tasks += f" ({', '.join(agg.tasks)})" if len(agg.tasks) <= 4 else ""
    tasks += f" of {len(agg.tasks) + len(agg.skipped)}" if agg.skipped else ""
    tasks += f"; not shown (they lack tasks): {', '.join(agg.left_out)}" if agg.left_out else ""
    points = sorted(a for a, i in intervals.items() if i.degenerate)
    few = min(agg.runs.values())
    caveat = f" (only {few} runs per task: they understate the uncertainty)" if few < model.FEW_RUNS else ""
    if points and len(points) == len(intervals):
        return f"over {tasks}\n1 seed per task: no CI, point only"
    return f"over {tasks}\n95% stratified bootstrap CIs" + caveat + (
        f"; {', '.join(points)}: 1 seed per task, point only" if points else "")


def aggregate_iqm(agg: Aggregates):
    """IQM and mean of normalised final returns with their 95% CIs, one row per algorithm."""
    plt = _pyplot()
    algos = sorted(agg.iqm)
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 1.9 + 0.45 * len(algos)), sharey=True, layout="constrained")
    for ax, (name, intervals) in zip(axes, (("IQM", agg.iqm), ("Mean", agg.mean))):
        _interval_panel(ax, intervals, algos)
        ax.set_title(name)
        ax.set_xlabel("normalised final return\n" + ("(per task: random policy = 0, published reference = 1)"
                      if agg.normalise == "reference" else "(per task: worst algorithm = 0, best = 1; min-max)"))
    fig.suptitle(f"Aggregate performance {_subtitle(agg, agg.iqm)}", fontsize=10)
    return fig


def probability_of_improvement(agg: Aggregates):
    """P(algorithm > baseline) with its 95% CI, one row per algorithm other than the baseline."""
    plt = _pyplot()
    algos = sorted(agg.poi)
    fig, ax = plt.subplots(figsize=(7.0, 1.9 + 0.45 * len(algos)), layout="constrained")
    ax.axvline(0.5, color="0.4", ls="--", lw=1)
    _interval_panel(ax, agg.poi, algos)
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel(f"P(X > {agg.baseline}): probability that a run of X beats a run of {agg.baseline}\n"
                  "on the same task (0.5 = no difference)")
    ax.set_title(f"Probability of improvement over {agg.baseline} {_subtitle(agg, agg.poi)}", fontsize=10)
    return fig


def _save(fig, out_dir: Path, stem: str) -> list[Path]:
    paths = []
    for fmt in FORMATS:
        path = out_dir / f"{stem}.{fmt}"
        fig.savefig(path, format=fmt, dpi=DPI, metadata=METADATA[fmt])
        paths.append(path)
    _pyplot().close(fig)
    return paths


def group_dir(plots_dir: Path, groups: list, index: int) -> Path:
    """Where group ``index``'s figures go: ``plots_dir`` itself for one setting, else a folder named by the
    setting itself (``setting-<hash>/``), so it never moves when other settings come and go."""
    return Path(plots_dir) if len(groups) == 1 else Path(plots_dir) / groups[index].key


def write(store, out_dir: str | Path, last_k: int = model.LAST_K, normalise: str = "reference") -> list[Path]:
    """Draw every figure of the scored runs in ``store`` into ``out_dir`` (one folder per setting when the
    database holds several, :func:`group_dir`); return the files written."""
    import matplotlib

    groups = model.load(store)
    paths: list[Path] = []
    for i, g in enumerate(groups):
        target = group_dir(Path(out_dir), groups, i)
        target.mkdir(parents=True, exist_ok=True)
        episodes = ", ".join(map(str, model.header(g.runs, g.frame)["episodes"])) or "?"
        by_env: dict[str, dict] = {}
        for (env, algo), steps_curves in model.curves(g.frame).items():
            by_env.setdefault(env, {})[algo] = steps_curves
        diverged: dict[str, dict[str, int]] = {}
        for (env, algo), c in g.counts.items():
            if c["diverged"]:
                diverged.setdefault(env, {})[algo] = c["diverged"]
        envs = sorted(by_env)
        agg = aggregates(g.frame, last_k, normalise=normalise, random=g.random)
        with matplotlib.rc_context(RC):
            for _, stem, draw in planned_figures(envs, agg):
                paths += _save(draw(by_env, episodes, diverged), target, stem)
            frame = g.frame[g.frame["filled"].isna()] if "filled" in g.frame else g.frame  # logged rows only
            paths += plot_instruments(frame, target, colors(frame["algo"].unique() if len(frame) else []))
    return paths
