"""Plots of the overestimation instruments (bench/measure/instruments.py), one set per task.

``plot_instruments(frame, out_dir, colors) -> list[Path]`` takes ``Store.metrics_frame()`` (wide:
run_id, algo, env, seed, step + metric columns) and writes, per env, the figures whose columns are
present (curves are the mean over seeds at each step, the band ± one std over seeds):

* ``<env>_instr_return_q.png`` — learning curve beside average Q(s, a) (paper Fig. 2 layout);
* ``<env>_instr_backup_gaps.png`` — Q̂(1) − Q̂(k), k = 2..diag_n, and Q̂(1) minus the avg / min
  mixtures over time, one panel per algorithm (Fig. 3);
* ``<env>_instr_expansion.png`` — offline and online k-step expansion and their gap (online −
  offline) at the largest recorded k, one panel per algorithm (Fig. 5);
* ``<env>_instr_bias.png`` — bias Q − G, relative bias (Q − G)/|mean G|, and Q(s, μ(s)) against the
  Monte-Carlo return G over time, per algorithm (TD3 paper Fig. 1 methodology).
"""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
from matplotlib.figure import Figure

from bench.report.palette import COLORS as DEFAULT_COLORS
from bench.report.palette import color as _palette_color


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


def _color_map(algos: list[str], colors: dict[str, str]) -> dict[str, str]:
    return {algo: colors.get(algo) or _palette_color(algo) for algo in algos}


def _curve(ax, sub: pd.DataFrame, column: str, color: str, label: str | None, **style) -> bool:
    """Mean over seeds at each step with a ± std band; False if the column has no values."""
    if column not in sub or sub[column].isna().all():
        return False
    g = sub.dropna(subset=[column]).groupby("step")[column]
    mean, std = g.mean(), g.std().fillna(0.0)
    ax.plot(mean.index, mean.values, color=color, label=label, **style)
    ax.fill_between(mean.index, (mean - std).values, (mean + std).values, color=color, alpha=0.15, linewidth=0)
    return True


def _has(frame: pd.DataFrame, *columns: str) -> bool:
    return all(c in frame and frame[c].notna().any() for c in columns)


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})  # no version: same database, same bytes
    return path


def _ks(frame: pd.DataFrame, prefix: str) -> list[int]:
    ks = [int(m.group(1)) for c in frame.columns if (m := re.fullmatch(rf"{prefix}(\d+)", c))]
    return sorted(k for k in ks if frame[f"{prefix}{k}"].notna().any())


def _return_and_q(env: str, sub: pd.DataFrame, cmap: dict, out: Path) -> Path | None:
    if not _has(sub, "eval_return", "q_mean"):
        return None
    fig = Figure(figsize=(10, 3.8))
    ax_r, ax_q = fig.subplots(1, 2)
    for algo, color in cmap.items():
        a = sub[sub.algo == algo]
        _curve(ax_r, a, "eval_return", color, algo)
        _curve(ax_q, a, "q_mean", color, algo)
    ax_r.set(title=f"{env}: evaluation return", xlabel="environment steps", ylabel="average return")
    ax_q.set(title="average Q(s, a) on training batches", xlabel="environment steps",
             ylabel="Q (discounted return units)")
    ax_r.legend(fontsize=8)
    return _save(fig, out / f"{_slug(env)}_instr_return_q.png")


def _panels(n: int, width: float = 4.2, height: float = 3.4):
    fig = Figure(figsize=(width * n, height))
    axes = fig.subplots(1, n, squeeze=False)[0]
    return fig, axes


def _backup_gaps(env: str, sub: pd.DataFrame, cmap: dict, out: Path) -> Path | None:
    ks = [k for k in _ks(sub, "diag_gap_") if k >= 2]
    if not ks:
        return None
    fig, axes = _panels(len(cmap))
    shades = {k: c for k, c in zip(ks, ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
                                         "#e377c2", "#7f7f7f", "#bcbd22"])}
    for ax, algo in zip(axes, cmap):
        a = sub[sub.algo == algo].copy()
        for k in ks:
            _curve(ax, a, f"diag_gap_{k}", shades.get(k, "k"), f"Q̂(1) − Q̂({k})")
        for mix, style in (("avg", "--"), ("min", ":")):
            if _has(a, "diag_backup_1", f"diag_mix_{mix}"):
                a[f"gap_{mix}"] = a["diag_backup_1"] - a[f"diag_mix_{mix}"]
                _curve(ax, a, f"gap_{mix}", "k", f"Q̂(1) − Q̂({ks[-1]}-{mix})", linestyle=style)
        ax.axhline(0.0, color="grey", linewidth=0.6)
        ax.set(title=f"{algo}", xlabel="environment steps")
    axes[0].set_ylabel(f"{env}: backup gap (return units)")
    axes[0].legend(fontsize=7)
    return _save(fig, out / f"{_slug(env)}_instr_backup_gaps.png")


def _expansion(env: str, sub: pd.DataFrame, cmap: dict, out: Path) -> Path | None:
    if not _ks(sub, "exp_gap_"):
        return None
    fig, axes = _panels(len(cmap))
    for ax, algo in zip(axes, cmap):
        a = sub[sub.algo == algo]
        ks = _ks(a, "exp_gap_")
        if not ks:
            ax.set(title=f"{algo}: no expansion data")
            continue
        k = ks[-1]
        _curve(ax, a, f"exp_offline_{k}", "#1f77b4", f"offline Q̂({k})")
        _curve(ax, a, f"exp_online_{k}", "#d62728", f"online Q̂({k})")
        _curve(ax, a, f"exp_gap_{k}", "#2ca02c", "gap (online − offline)")
        ax.axhline(0.0, color="grey", linewidth=0.6)
        ax.set(title=f"{algo} (k = {k})", xlabel="environment steps")
    axes[0].set_ylabel(f"{env}: k-step backup (return units)")
    axes[0].legend(fontsize=7)
    return _save(fig, out / f"{_slug(env)}_instr_expansion.png")


def _bias(env: str, sub: pd.DataFrame, cmap: dict, out: Path) -> Path | None:
    if not _has(sub, "bias_mean"):
        return None
    fig, (ax_b, ax_rel, ax_qg) = _panels(3)
    for algo, color in cmap.items():
        a = sub[sub.algo == algo]
        _curve(ax_b, a, "bias_mean", color, algo)
        _curve(ax_rel, a, "bias_rel_mean", color, algo)
        _curve(ax_qg, a, "q_eval_mean", color, f"{algo} Q(s, μ(s))")
        _curve(ax_qg, a, "mc_return_mean", color, f"{algo} G", linestyle="--")
    for ax in (ax_b, ax_rel):
        ax.axhline(0.0, color="grey", linewidth=0.6)
    ax_b.set(title=f"{env}: bias Q − G", xlabel="environment steps", ylabel="Q − G (return units)")
    ax_rel.set_yscale("symlog", linthresh=1.0)  # |mean G| near 0 (falls at once) makes it explode
    ax_rel.set(title="relative bias (Q − G)/|mean G| (symlog)", xlabel="environment steps",
               ylabel="(Q − G) / |mean G|")
    ax_qg.set(title="Q(s, μ(s)) (solid) vs MC return G (dashed)", xlabel="environment steps",
              ylabel="discounted return")
    ax_b.legend(fontsize=8)
    return _save(fig, out / f"{_slug(env)}_instr_bias.png")


def plot_instruments(frame: pd.DataFrame, out_dir: Path, colors: dict[str, str]) -> list[Path]:
    """Write the instrument figures of every env in ``frame`` to ``out_dir``; return their paths.

    ``colors`` maps algorithm ids to matplotlib colors (missing ones: :mod:`bench.report.palette`'s).
    Figures whose columns are absent or all-null are skipped.
    """
    out_dir = Path(out_dir)
    if frame.empty or "env" not in frame:
        return []
    frame = frame.sort_values(["env", "algo", "seed", "step"])
    paths: list[Path] = []
    for env, sub in frame.groupby("env", sort=True):
        cmap = _color_map(sorted(sub["algo"].unique()), colors)
        for draw in (_return_and_q, _backup_gaps, _expansion, _bias):
            out_dir.mkdir(parents=True, exist_ok=True)
            path = draw(str(env), sub, cmap, out_dir)
            if path is not None:
                paths.append(path)
    return paths


__all__ = ["DEFAULT_COLORS", "plot_instruments"]
