"""The report's figures: one per claim, tasks in a grid of two columns (four tasks: 2 × 2), at most
:data:`MAX_CURVES` curves per panel, one colour and marker per algorithm (:mod:`bench.report.palette`).

They are drawn to be read where results/README.md embeds them: :data:`WIDTH` inches at :data:`DPI` dots per
inch is 800 pixels, narrower than a rendered README's text column, so they are shown at their own size and
every font is at least 10 pt there (:data:`RC`). Intervals are 95 % bootstrap CIs of the mean over runs
(:func:`bench.report.stats.mean_ci_band` for curves; :func:`bench.report.verdicts.mean_ci` for points). A
learner that has not learned on a task (:mod:`bench.report.learned`) is drawn dashed there: no claim is tested
on it. Each function returns a :class:`matplotlib.figure.Figure` (no pyplot state), which :func:`save` writes
deterministically (no date or version in the file).
"""

from __future__ import annotations

import functools
import math
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from bench.report import model, stats
from bench.report.learned import Learned
from bench.report.palette import color, marker
from bench.report.verdicts import mean_ci, per_run

MAX_CURVES = 6
WIDTH, ROW_HEIGHT, DPI = 8.0, 2.7, 100
RC = {"font.size": 11, "axes.titlesize": 11, "axes.labelsize": 11, "xtick.labelsize": 10, "ytick.labelsize": 10,
      "legend.fontsize": 10, "figure.titlesize": 11, "axes.grid": True, "grid.alpha": 0.3,
      "axes.spines.top": False, "axes.spines.right": False}
REFERENCE = "_reference"
"""Label of reference lines (y = 0): not a curve, never in a legend."""


def _rc(draw):
    """Run a figure function under :data:`RC` (fonts are fixed when their text is made)."""
    @functools.wraps(draw)
    def wrapped(*args, **kwargs):
        import matplotlib

        with matplotlib.rc_context(RC):
            return draw(*args, **kwargs)

    return wrapped


def _steps(x: float, _pos) -> str:
    return f"{x / 1e6:g}M" if abs(x) >= 1e6 else f"{x / 1e3:g}k" if abs(x) >= 1e3 else f"{x:g}"


def task_grid(tasks: list[str], title: str) -> tuple[Figure, dict[str, object]]:
    """A figure with one panel per task, two columns (one for a single task); panels left over are hidden."""
    cols = 1 if len(tasks) == 1 else 2
    rows = max(1, math.ceil(len(tasks) / cols))
    fig = Figure(figsize=(WIDTH, 1.3 + ROW_HEIGHT * rows), dpi=DPI, layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    fig.suptitle(title)
    for ax in axes[len(tasks):]:
        ax.set_visible(False)
    panels = dict(zip(tasks, axes))
    for t, ax in panels.items():
        ax.set_title(t)
        ax.tick_params(labelsize=RC["xtick.labelsize"])  # kept by the ticks made when drawn
    return fig, panels


def _labels(panels: dict[str, object], xlabel: str, ylabel: str) -> None:
    """The x label under the lowest panel of each column, the y label beside the left column only."""
    axes = list(panels.values())
    cols = 1 if len(axes) == 1 else 2
    for i, ax in enumerate(axes):
        if i + cols >= len(axes):
            ax.set_xlabel(xlabel)
        if i % cols == 0:
            ax.set_ylabel(ylabel)


def _legend(fig: Figure, algos: list[str], seeds: dict[str, int], dashed: bool) -> None:
    handles = [Line2D([], [], color=color(a), marker=marker(a), lw=2, label=f"{a} ({seeds.get(a, 0)} seeds)")
               for a in algos]
    if dashed:
        handles.append(Line2D([], [], color="0.3", ls="--", lw=1.5, label="dashed: not learned on that task"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(3, len(handles)), frameon=False)


def _rng(*key: str) -> np.random.Generator:
    return np.random.default_rng([model.BOOT_SEED, zlib.crc32(":".join(key).encode())])


def _check(algos: list[str]) -> None:
    if len(algos) > MAX_CURVES:
        raise ValueError(f"at most {MAX_CURVES} curves per panel, got {len(algos)}: {', '.join(algos)}")


def _styled(cells: dict[tuple[str, str], Learned] | None, task: str, algo: str) -> str:
    cell = (cells or {}).get((task, algo))
    return "--" if cell is not None and cell.learned is False else "-"


@_rc
def curves(frame: pd.DataFrame, metric: str | dict[str, str], algos: list[str], tasks: list[str], ylabel: str,
           title: str, cells: dict[tuple[str, str], Learned] | None = None, zero: bool = False) -> Figure:
    """Per task the mean over seeds of ``metric`` against environment steps, with its 95 % CI band, for each of
    ``algos`` (≤ :data:`MAX_CURVES`); ``metric`` may name a column per algorithm (``{algo: column}``);
    ``zero``: a reference line at 0."""
    _check(algos)
    fig, panels = task_grid(tasks, title)
    seeds: dict[str, int] = {}
    dashed = False
    for t, ax in panels.items():
        if zero:
            ax.axhline(0.0, color="0.5", lw=0.8, label=REFERENCE)
        for a in algos:
            column = metric.get(a) if isinstance(metric, dict) else metric
            found = None
            if column and column in frame:
                mine = frame.loc[(frame["env"] == t) & (frame["algo"] == a), ["run_id", "env", "algo", "seed", "step",
                                                                              column]]
                found = model.curves(mine, column).get((t, a))
            if found is None:
                continue
            steps, c = found
            mean, lo, hi = stats.mean_ci_band(c, rng=_rng("band", column, t, a))
            style = _styled(cells, t, a)
            dashed |= style == "--"
            ax.plot(steps, mean, color=color(a), marker=marker(a), markevery=max(1, len(steps) // 6), ms=5,
                    lw=1.8, ls=style, label=a)
            ax.fill_between(steps, lo, hi, color=color(a), alpha=0.18, lw=0)
            seeds[a] = max(seeds.get(a, 0), c.shape[0])
        ax.xaxis.set_major_formatter(FuncFormatter(_steps))
    _labels(panels, "environment steps", ylabel)
    _legend(fig, [a for a in algos if a in seeds], seeds, dashed)
    return fig


@_rc
def backup_gaps(frame: pd.DataFrame, algos: list[str], tasks: list[str],
                cells: dict[tuple[str, str], Learned] | None = None, budget: str = "") -> Figure:
    """Claim (1)/(2), the paper's Fig. 3 summarised: per task the gap Q̂⁽¹⁾ − Q̂⁽ᵏ⁾ (mean over training, then over
    runs, with its 95 % CI) against k, one line per learner (≤ :data:`MAX_CURVES`). Above 0: the k-step backup
    is smaller than the 1-step one; rising with k: it shrinks as k grows."""
    _check(algos)
    ks = sorted(int(c.rsplit("_", 1)[1]) for c in frame.columns if c.startswith("diag_gap_")) if len(frame) else []
    values = {k: per_run(frame, f"diag_gap_{k}") for k in ks}
    fig, panels = task_grid(tasks, "Backup gap Q̂⁽¹⁾ − Q̂⁽ᵏ⁾ against k\n" + ", ".join(
        x for x in (budget, "mean over training, then over runs; bars: its 95% CI") if x))
    seeds: dict[str, int] = {}
    dashed = False
    for t, ax in panels.items():
        ax.axhline(0.0, color="0.5", lw=0.8, label=REFERENCE)
        for i, a in enumerate(algos):
            points = []
            for k in ks:
                v = values[k]
                est = mean_ci(v[v["env"] == t], a, f"gap{k}")
                if est is not None:
                    points.append((k, est.point, est.lo, est.hi))
                    seeds[a] = max(seeds.get(a, 0), est.runs)
            if not points:
                continue
            k_, p, lo, hi = map(np.array, zip(*points))
            style = _styled(cells, t, a)
            dashed |= style == "--"
            x = k_ + (i - (len(algos) - 1) / 2) * 0.06  # side by side, so the bars do not hide each other
            ax.errorbar(x, p, yerr=[p - lo, hi - p], color=color(a), marker=marker(a), ms=5, lw=1.6, ls=style,
                        capsize=2, label=a)
        ax.set_xticks(ks)
    _labels(panels, "k (steps in the backup)", "Q̂⁽¹⁾ − Q̂⁽ᵏ⁾")
    _legend(fig, [a for a in algos if a in seeds], seeds, dashed)
    return fig


@_rc
def compute_costs(run_stats: pd.DataFrame, algos: list[str], table2, budget: str = "") -> Figure:
    """Claims (9)/(10): mean ms per update over runs and tasks with its 95 % CI, one row per algorithm
    (≤ :data:`MAX_CURVES`), labelled with its counted FP/BP per critic update and Table II's."""
    _check(algos)
    fig = Figure(figsize=(WIDTH, 1.6 + 0.6 * max(1, len(algos))), dpi=DPI, layout="constrained")
    ax = fig.subplots()
    ax.tick_params(labelsize=RC["xtick.labelsize"])
    fig.suptitle("Time per update (wall clock)\n" + ", ".join(
        x for x in (budget, "mean over runs and tasks; bars: its 95% CI") if x))
    shown = []
    values = run_stats.rename(columns={"ms_per_update": "value"}) if "ms_per_update" in run_stats else None
    for a in algos:
        est = mean_ci(values.dropna(subset=["value"]), a, "ms") if values is not None else None
        if est is None:
            continue
        mine = run_stats[run_stats["algo"] == a]
        fp, bp = mine.get("fp_per_critic_update", pd.Series(dtype=float)), mine.get("bp_per_critic_update",
                                                                                     pd.Series(dtype=float))
        paper = table2(a)
        counts = f"FP/BP {fp.max():g}/{bp.max():g}" if len(fp.dropna()) else "FP/BP –"
        counts += f", Table II {paper[0]}/{paper[1]}" if paper else ""
        y = len(shown)
        ax.errorbar([est.point], [y], xerr=[[est.point - est.lo], [est.hi - est.point]], color=color(a),
                    marker=marker(a), ms=7, capsize=3, lw=2, label=a)
        shown.append(f"{a}\n{counts}")
    ax.set_yticks(range(len(shown)), shown)
    ax.invert_yaxis()
    ax.set_xlabel("ms per update")
    return fig


def data_lines(ax) -> list:
    """The curves of a panel (what :data:`MAX_CURVES` bounds): its labelled lines and error-bar lines, not the
    reference lines (an error-bar line's label is on its container)."""
    return ([line for line in ax.get_lines() if not line.get_label().startswith("_")]
            + [c for c in ax.containers if not c.get_label().startswith("_")])


@_rc
def save(fig: Figure, path: Path) -> Path:
    """PNG at :data:`DPI`, no date or version in the file (the same database gives the same bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
    return path
