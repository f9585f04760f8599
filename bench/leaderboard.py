"""Leaderboards from the run database: the paper's Table I layout, final return, AUC, robust aggregates.

All numbers come from the ``metrics`` table (``eval_return`` at every evaluation) of runs with status
``done``. For each task × algorithm the seeds' learning curves are aligned on the evaluation steps
they share:

* **max avg** (paper Table I): max over evaluation points of the seed-averaged return,
  ± the std over seeds (ddof=0) at that point;
* **final**: per seed the mean of the last ``last_k`` evaluations; mean ± std over seeds;
* **AUC**: per seed the area under the learning curve divided by the step span (a mean return
  over training, i.e. learning speed); mean ± std over seeds;
* **aggregates** (Agarwal et al. 2021): a run's score on a task is its final return, min–max
  normalised per task over the algorithms in the table (:func:`aggregates`); IQM and mean with 95%
  stratified-bootstrap CIs, and the probability of improvement over DDPG.

Every number is a deterministic function of the database (the bootstrap RNG is seeded per
statistic), so a rebuild reproduces the files byte for byte except the ``- Generated:`` line.
"""

from __future__ import annotations

import datetime as dt
import json
import platform
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from bench import stats

LAST_K = 3
BASELINE = "ddpg"
BOOT_REPS = 2000
BOOT_SEED = 0
CONFIDENCE = 0.95
FEW_RUNS = 5
"""Below this many runs per task, percentile bootstrap CIs understate the uncertainty (said in the output)."""


@dataclass
class Cell:
    mean: float
    std: float
    seeds: int

    def text(self, bold: bool = False) -> str:
        s = f"{self.mean:.1f} ± {self.std:.1f}"
        return f"**{s}**" if bold else s


@dataclass
class Interval:
    """A point estimate with a bootstrap CI; ``degenerate`` when there was nothing to resample."""

    point: float
    lo: float
    hi: float
    degenerate: bool

    def text(self, bold: bool = False) -> str:
        p = f"**{self.point:.2f}**" if bold else f"{self.point:.2f}"
        return f"{p} (no CI)" if self.degenerate else f"{p} [{self.lo:.2f}, {self.hi:.2f}]"


@dataclass
class Aggregates:
    """Across-task aggregates per algorithm (see :func:`aggregates`)."""

    tasks: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)  # task -> why it is not aggregated
    low: dict[str, float] = field(default_factory=dict)  # task -> normalisation 0
    high: dict[str, float] = field(default_factory=dict)  # task -> normalisation 1
    runs: dict[str, int] = field(default_factory=dict)  # algo -> runs per task used
    iqm: dict[str, Interval] = field(default_factory=dict)
    mean: dict[str, Interval] = field(default_factory=dict)
    poi: dict[str, Interval] = field(default_factory=dict)  # algo -> P(algo > baseline); baseline absent
    baseline: str | None = None


def curves(frame: pd.DataFrame, metric: str = "eval_return") -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """(env, algo) -> (steps [E], curves [seeds, E]) on the evaluation steps all seeds share.

    Rows of ``curves`` follow the seeds in increasing order.
    """
    out = {}
    if metric not in frame:  # no finished run has logged it (e.g. every run failed)
        return out
    frame = frame.dropna(subset=[metric])
    for (env, algo), group in frame.groupby(["env", "algo"], sort=True):
        wide = group.pivot_table(index=["seed", "run_id"], columns="step", values=metric).dropna(axis=1)
        if wide.shape[1] == 0:
            continue
        out[(env, algo)] = (wide.columns.to_numpy(dtype=np.int64), wide.to_numpy(dtype=np.float64))
    return out


def tables(frame: pd.DataFrame, last_k: int = LAST_K) -> dict[str, dict[tuple[str, str], Cell]]:
    """{'max': ..., 'final': ..., 'auc': ...}, each (env, algo) -> :class:`Cell`."""
    out: dict[str, dict] = {"max": {}, "final": {}, "auc": {}}
    for key, (steps, c) in curves(frame).items():
        m, s, _ = stats.max_of_mean(c)
        out["max"][key] = Cell(m, s, c.shape[0])
        f = stats.final_mean(c, min(last_k, c.shape[1]))
        out["final"][key] = Cell(float(f.mean()), float(f.std()), c.shape[0])
        a = stats.auc(c, steps)
        out["auc"][key] = Cell(float(a.mean()), float(a.std()), c.shape[0])
    return out


def _rng(statistic: str, algo: str) -> np.random.Generator:
    """A fixed RNG per (statistic, algorithm): adding an algorithm does not move the others' CIs."""
    return np.random.default_rng([BOOT_SEED, zlib.crc32(f"{statistic}:{algo}".encode())])


def _interval(point_lo_hi: tuple[float, float, float], degenerate: bool) -> Interval:
    """Rounded to 12 decimals (+ 0.0 turns -0.0 into 0.0), so float noise never prints as -0.00."""
    return Interval(*(float(np.round(v, 12)) + 0.0 for v in point_lo_hi), degenerate=degenerate)


def aggregates(frame: pd.DataFrame, last_k: int = LAST_K, baseline: str = BASELINE,
               reps: int = BOOT_REPS) -> Aggregates:
    """IQM, mean and probability of improvement of normalised final returns, with 95% CIs.

    * Score of a run on a task: its final return (mean of its last ``last_k`` evaluations).
    * Tasks: those on which every algorithm has finished runs (others are listed in ``skipped``).
    * Normalisation per task: ``low`` = lowest, ``high`` = highest seed-averaged final return among
      the algorithms (the worst algorithm's average maps to 0, the best's to 1); a task where
      ``high == low`` is skipped.
    * Per algorithm a score matrix ``[runs, tasks]`` of its runs in seed order, cut to its smallest run
      count over the tasks (a stratified bootstrap needs the same count in every task).
    * CIs: :func:`bench.stats.stratified_bootstrap_ci` / :func:`~bench.stats.probability_of_improvement_ci`
      with ``reps`` replicates and a fixed RNG per statistic and algorithm (:func:`_rng`).
    """
    finals = {key: stats.final_mean(c, min(last_k, c.shape[1])) for key, (_, c) in curves(frame).items()}
    agg = Aggregates()
    algos = sorted({a for _, a in finals})
    for env in sorted({e for e, _ in finals}):
        missing = [a for a in algos if (env, a) not in finals]
        if missing:
            agg.skipped[env] = "no finished runs of " + ", ".join(missing)
            continue
        means = [float(finals[(env, a)].mean()) for a in algos]
        if max(means) == min(means):
            agg.skipped[env] = "all algorithms have the same final return (nothing to normalise by)"
            continue
        agg.tasks.append(env)
        agg.low[env], agg.high[env] = min(means), max(means)
    if not agg.tasks:
        return agg
    low = np.array([agg.low[t] for t in agg.tasks])
    high = np.array([agg.high[t] for t in agg.tasks])
    scores = {}
    for a in algos:
        n = min(len(finals[(t, a)]) for t in agg.tasks)
        raw = np.stack([finals[(t, a)][:n] for t in agg.tasks], axis=1)  # [runs, tasks]
        scores[a] = stats.normalise(raw, low, high)
        agg.runs[a] = n
        for name, fn, target in (("iqm", stats.iqm, agg.iqm), ("mean", stats.mean_score, agg.mean)):
            ci = stats.stratified_bootstrap_ci(scores[a], fn, reps=reps, confidence=CONFIDENCE,
                                               rng=_rng(name, a))
            target[a] = _interval(ci, degenerate=n == 1)
    if baseline in scores:
        agg.baseline = baseline
        for a in algos:
            if a != baseline:
                ci = stats.probability_of_improvement_ci(scores[a], scores[baseline], reps=reps,
                                                         confidence=CONFIDENCE, rng=_rng("poi", a))
                agg.poi[a] = _interval(ci, degenerate=agg.runs[a] == 1 and agg.runs[baseline] == 1)
    return agg


def compute_frame(store, run_ids=None) -> pd.DataFrame | None:
    """``bench.compute.compute_columns`` (env, algo, flops_per_env_step, ms_per_env_step) of ``run_ids``."""
    try:
        from bench.compute import compute_columns
    except (ImportError, AttributeError):
        return None
    df = compute_columns(store, run_ids=run_ids)
    return df if df is not None and len(df) else None


# ------------------------------------------------------------------------------------------------ rendering
def _grid(cells: dict[tuple[str, str], Cell], envs: list[str], algos: list[str]) -> list[list[str]]:
    rows = []
    for env in envs:
        present = [cells[(env, a)].mean for a in algos if (env, a) in cells]
        best = max(present) if present else None
        rows.append([env] + [cells[(env, a)].text(bold=cells[(env, a)].mean == best) if (env, a) in cells else "–"
                             for a in algos])
    return rows


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


CAPTIONS = {
    "max": "Maximum average return (paper Table I layout): for each task and algorithm, the maximum over "
           "evaluation points of the return averaged over seeds, ± the standard deviation over seeds "
           "(ddof = 0) at that evaluation point. Each evaluation is the mean of {episodes} deterministic "
           "episodes. Best per task in bold.",
    "final": "Final return: per seed, the mean evaluation return of the last {last_k} evaluations; "
             "mean ± std over seeds. Best per task in bold.",
    "auc": "Area under the learning curve divided by the step span (mean evaluation return over training; "
           "higher = learns faster); mean ± std over seeds. Best per task in bold.",
    "agg": "Score of a run on a task = its final return (mean of its last {last_k} evaluations). "
           "**Normalisation**, per task: (score − low) / (high − low), where low and high are the lowest and highest seed-averaged final return among the algorithms in this table (worst "
           "algorithm = 0, best = 1; single runs may fall outside [0, 1]); so these numbers compare the "
           "algorithms of this table only. IQM = mean of the middle 50% of all run × task scores; "
           "P(X > {baseline}) = probability that a random run of X beats a random run of {baseline} on the "
           "same task (ties ½), averaged over tasks; 0.5 = no difference. Brackets: 95% stratified bootstrap "
           "percentile CIs ({reps} replicates, runs resampled within each task, fixed seed). With 1 seed per "
           "task there is nothing to resample: '(no CI)' marks a point estimate alone. Best IQM and mean in bold.",
    "compute": "Compute per environment step, from the compute stats every `bench run` run stores "
               "(`run_stats`, measured by `bench.compute.ComputeInstrument`; mean over seeds): "
               "floating-point operations of the learner's updates (sampled with torch's FLOP counter) "
               "and training wall-clock milliseconds (env step + action + updates; evaluation and "
               "checkpoints excluded). The milliseconds depend on the machine's load while the runs "
               "ran (several runs share the cores); the FLOPs do not. For a controlled timing "
               "comparison use `bench profile` (results/profile.md).",
    "curves": "Learning curves: evaluation return against environment steps; line = mean over seeds, shaded "
              "band = ± half a standard deviation across seeds (ddof = 0), as in the paper.",
}
TITLES = {"max": "Maximum average return", "final": "Final return", "auc": "Learning speed (AUC)"}


def _shared_overrides(configs: list[dict]) -> dict:
    """Config fields every run has with one value that differs from ``Config()``'s default (seed aside)."""
    try:
        from algorithms.config import Config
    except ImportError:
        return {}
    default = json.loads(json.dumps(Config().to_dict(), default=str))
    shared = {}
    for key in sorted(set.intersection(*(set(c) for c in configs)) - {"seed"}) if configs else []:
        values = {json.dumps(c[key], sort_keys=True, default=str) for c in configs}
        if len(values) == 1 and json.loads(values.pop()) != default.get(key):
            shared[key] = configs[0][key]
    return shared


def header(runs: pd.DataFrame, frame: pd.DataFrame) -> dict:
    """Budget and provenance of the runs behind a leaderboard (all from the database except ``date``)."""
    configs = runs["config"].dropna().tolist() if "config" in runs else []
    versions: dict[str, set] = {}
    for v in runs["versions"].dropna() if "versions" in runs else []:
        for k, ver in (v.items() if isinstance(v, dict) else []):
            versions.setdefault(k, set()).add(str(ver))
    return {
        "steps": sorted({int(s) for s in runs["total_steps"].dropna()}) if len(runs) else [],
        "seeds": sorted({int(n) for n in frame.groupby(["env", "algo"])["seed"].nunique()}) if len(frame)
        else [],
        "tasks": sorted(frame["env"].unique().tolist()) if len(frame) else [],
        "algos": sorted(frame["algo"].unique().tolist()) if len(frame) else [],
        "runs": len(runs),
        "eval_every": sorted({c.get("eval_every") for c in configs if isinstance(c, dict)}, key=str),
        "episodes": sorted({c.get("eval_episodes") for c in configs if isinstance(c, dict)}, key=str),
        "overrides": _shared_overrides([c for c in configs if isinstance(c, dict)]),
        "hosts": sorted({h for h in runs.get("host", pd.Series(dtype=str)).dropna()}),
        "versions": {k: "/".join(sorted(v)) for k, v in sorted(versions.items())},
        "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "built_on": f"{platform.system()} {platform.machine()}",
    }


def _summary(t: dict, agg: Aggregates, envs: list[str]) -> list[str]:
    """One line per task (Table I leader and its margin) and one for the aggregates."""
    lines = []
    for env in envs:
        ranked = sorted(((c.mean, a) for (e, a), c in t["max"].items() if e == env), reverse=True)
        lead = t["max"][(env, ranked[0][1])]
        text = f"- **{env}**: {ranked[0][1]} leads on maximum average return ({lead.text()}, {lead.seeds} seeds)"
        if len(ranked) > 1:
            second = t["max"][(env, ranked[1][1])]
            text += f", {ranked[0][0] - ranked[1][0]:.1f} ahead of {ranked[1][1]} ({second.text()})"
        final = max(((c.mean, a) for (e, a), c in t["final"].items() if e == env))[1]
        lines.append(text + f"; on final return {final} leads ({t['final'][(env, final)].text()}).")
    if agg.iqm:
        best = max(agg.iqm, key=lambda a: (agg.iqm[a].point, a))
        text = f"- **Across tasks**: highest IQM of normalised final return: {best} ({agg.iqm[best].text()})"
        if best in agg.poi:
            p = agg.poi[best]
            verdict = ("" if p.degenerate else "; the CI excludes 0.5" if p.lo > 0.5 or p.hi < 0.5
                       else "; the CI includes 0.5, so the lead is not resolved at this budget")
            text += f"; P({best} > {agg.baseline}) = {p.text()}{verdict}"
        few = min(agg.runs.values())
        if few < FEW_RUNS:
            text += (f" (from only {few} run(s) per task: the bootstrap CIs understate the uncertainty, "
                     "see the caveat under the aggregates)")
        lines.append(text + ".")
    return lines


def _figure_lines(figures: list[tuple[str, str]]) -> list[str]:
    lines = ["## Figures", "", CAPTIONS["curves"], ""]
    for title, rel in figures:
        lines += [f"![{title}]({rel})", ""]
    return lines


def render_markdown(frame: pd.DataFrame, runs: pd.DataFrame, last_k: int = LAST_K,
                    compute: pd.DataFrame | None = None, figures: list[tuple[str, str]] | None = None,
                    reps: int = BOOT_REPS, agg: Aggregates | None = None) -> str:
    """The leaderboard as markdown; ``figures`` = (title, relative path) of the PNGs to embed."""
    t = tables(frame, last_k)
    agg = agg if agg is not None else aggregates(frame, last_k, reps=reps)
    h = header(runs, frame)
    algos = h["algos"]
    envs = sorted({e for e, _ in t["max"]})
    versions = ", ".join(f"{k} {v}" for k, v in h["versions"].items())
    budget = (f"{', '.join(f'{s:,}' for s in h['steps'])} environment steps per run; "
              f"{', '.join(map(str, h['seeds'])) or 0} seed(s) per task × algorithm; "
              f"{h['runs']} finished run(s); "
              f"tasks: {', '.join(h['tasks'])}; algorithms: {', '.join(algos)}")
    every = ", ".join(f"{e:,}" if isinstance(e, int) else str(e) for e in h["eval_every"])
    evals = (f"{every} steps, {', '.join(map(str, h['episodes']))} deterministic episodes each; "
             "runs with status `done` only")
    overrides = ", ".join(f"{k}={v}" for k, v in h["overrides"].items()) or "none"
    lines = ["# overbench leaderboard", "", f"- Budget: {budget}", f"- Evaluation every {evals}",
             f"- Settings shared by all runs that differ from the defaults: {overrides}",
             f"- Machine: {', '.join(h['hosts']) or 'unknown'}; versions: {versions}",
             *(f"- Left out: {x}" for x in runs.attrs.get("left_out", [])),
             f"- Generated: {h['date']} on {h['built_on']} by `bench leaderboard` from the run database", ""]
    if envs:
        lines += ["## Summary", "", *_summary(t, agg, envs), ""]
    else:
        lines += ["No finished runs with evaluations in the database yet.", ""]
    for key in ("max", "final", "auc"):
        caption = CAPTIONS[key].format(episodes=", ".join(map(str, h["episodes"])), last_k=last_k)
        lines += [f"## {TITLES[key]}", "", caption, "", _md_table(["Task", *algos], _grid(t[key], envs, algos)), ""]
    lines += _aggregate_lines(agg, last_k, reps)
    if compute is not None and len(compute):
        def num(v: float, fmt: str) -> str:
            return "–" if pd.isna(v) else format(v, fmt)

        rows = [[r.env, r.algo, num(r.flops_per_env_step / 1e6, ",.2f"), num(r.ms_per_env_step, ".3f")]
                for r in compute.sort_values(["env", "algo"]).itertuples()]
        lines += ["## Compute cost", "", CAPTIONS["compute"], "",
                  _md_table(["Task", "Algorithm", "MFLOP / env step", "ms / env step"], rows), ""]
    if figures:
        lines += _figure_lines(figures)
    return "\n".join(lines).rstrip("\n")


def _aggregate_lines(agg: Aggregates, last_k: int, reps: int) -> list[str]:
    lines = ["## Aggregates across tasks", ""]
    if agg.skipped:
        lines += [f"- {task} is not aggregated: {why}." for task, why in agg.skipped.items()] + [""]
    if not agg.iqm:
        return [*lines, "No task has two algorithms with different final returns: nothing to aggregate.", ""]
    bounds = "; ".join(f"{t}: low {agg.low[t]:.1f}, high {agg.high[t]:.1f}" for t in agg.tasks)
    base = agg.baseline or BASELINE
    lines += [CAPTIONS["agg"].format(last_k=last_k, baseline=base, reps=f"{reps:,}"), "",
              f"Aggregated over {len(agg.tasks)} task(s), normalisation bounds: {bounds}.", ""]
    best_iqm = max(i.point for i in agg.iqm.values())
    best_mean = max(i.point for i in agg.mean.values())
    poi_head = f"P(X > {base}) [95% CI]"
    rows = [[a, str(agg.runs[a]), agg.iqm[a].text(agg.iqm[a].point == best_iqm),
             agg.mean[a].text(agg.mean[a].point == best_mean),
             agg.poi[a].text() if a in agg.poi else ("(baseline)" if a == agg.baseline else "–")]
            for a in sorted(agg.iqm)]
    header = ["Algorithm", "runs per task", "IQM [95% CI]", "Mean [95% CI]", poi_head]
    lines += [_md_table(header, rows), ""]
    few = min(agg.runs.values())
    if 1 < few < FEW_RUNS:
        caveat = (f"Caveat: {few} runs per task. A bootstrap can only recombine those same runs, so with this few "
                  "the intervals are narrower than the real uncertainty: treat them as lower bounds, and prefer "
                  f"≥ {FEW_RUNS} seeds before calling a winner.")
        lines += [caveat, ""]
    if agg.baseline is None:
        lines += [f"No finished {BASELINE} runs on the aggregated tasks: no probability of improvement.", ""]
    return lines


def render_csv(frame: pd.DataFrame, last_k: int = LAST_K, compute: pd.DataFrame | None = None,
               reps: int = BOOT_REPS, agg: Aggregates | None = None) -> str:
    """Long format ``table,env,algo,mean,std,seeds``: one row per quantity.

    ``table`` names the quantity: ``max``/``final``/``auc`` (mean ± std over seeds); ``iqm``/``mean_norm``/
    ``poi_vs_ddpg`` with ``env = all`` (point estimate, ``seeds`` = runs per task) and their CI bounds as
    ``<name>_lo``/``<name>_hi``; ``flops_per_env_step``/``ms_per_env_step`` where profile data exists.
    """
    rows = []
    for key, cells in tables(frame, last_k).items():
        for (env, algo), c in sorted(cells.items()):
            rows.append({"table": key, "env": env, "algo": algo, "mean": c.mean, "std": c.std, "seeds": c.seeds})
    agg = agg if agg is not None else aggregates(frame, last_k, reps=reps)
    for name, d in (("iqm", agg.iqm), ("mean_norm", agg.mean), (f"poi_vs_{BASELINE}", agg.poi)):
        for algo, i in sorted(d.items()):
            for suffix, v in (("", i.point), ("_lo", i.lo), ("_hi", i.hi)):
                rows.append({"table": name + suffix, "env": "all", "algo": algo, "mean": v,
                             "seeds": agg.runs[algo]})
    if compute is not None:
        for r in compute.sort_values(["env", "algo"]).itertuples():
            for name in ("flops_per_env_step", "ms_per_env_step"):
                rows.append({"table": name, "env": r.env, "algo": r.algo, "mean": getattr(r, name)})
    df = pd.DataFrame(rows, columns=["table", "env", "algo", "mean", "std", "seeds"])
    df["seeds"] = df["seeds"].astype("Int64")
    return df.to_csv(index=False, float_format="%.6g")


def print_rich(frame: pd.DataFrame, console, last_k: int = LAST_K, reps: int = BOOT_REPS,
               agg: Aggregates | None = None) -> None:
    from rich.table import Table

    t = tables(frame, last_k)
    algos = sorted(frame["algo"].unique().tolist()) if len(frame) else []
    envs = sorted({e for e, _ in t["max"]})
    for key in ("max", "final"):
        table = Table(title=f"{TITLES[key]} (mean ± std over seeds)", title_justify="left")
        table.add_column("Task", style="bold")
        for a in algos:
            table.add_column(a, justify="right")
        for row in _grid(t[key], envs, algos):
            table.add_row(*[cell.replace("**", "") if "**" not in cell else f"[bold green]{cell.strip('*')}[/]"
                            for cell in row])
        console.print(table)
    agg = agg if agg is not None else aggregates(frame, last_k, reps=reps)
    if agg.iqm:
        table = Table(title=f"Normalised final return over {len(agg.tasks)} task(s), 95% bootstrap CIs",
                      title_justify="left")
        for col in ("Algorithm", "IQM", "Mean", f"P(X > {agg.baseline or BASELINE})"):
            table.add_column(col, justify="left" if col == "Algorithm" else "right")
        for a in sorted(agg.iqm):
            poi = agg.poi[a].text() if a in agg.poi else "–"
            table.add_row(a, agg.iqm[a].text(), agg.mean[a].text(), poi)
        console.print(table)


def one_config_per_cell(runs: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Keep, per (env, algo), the runs of one config (seed aside); return them and what was left out.

    Two configs of one algorithm on one task (a 5k-step quick run beside 30k-step runs, or
    ``--set n=5`` on a preset) would otherwise be averaged into one cell. The config with the most
    runs is kept (ties: the most recently finished); the others are named in the header.
    """
    if not len(runs) or "config" not in runs:
        return runs, []

    def variant(cfg) -> str:
        return json.dumps({k: v for k, v in (cfg or {}).items() if k != "seed"}, sort_keys=True, default=str)

    runs = runs.assign(_variant=runs["config"].map(variant))
    keep, left_out = [], []
    for (env, algo), group in runs.groupby(["env", "algo"], sort=True):
        sizes = group.groupby("_variant").agg(n=("id", "size"), last=("finished", "max"))
        best = sizes.sort_values(["n", "last"], ascending=False, na_position="last").index[0]
        keep.append(group[group["_variant"] == best])
        for v, row in sizes.drop(index=best).iterrows():
            kept, other = json.loads(best), json.loads(v)
            diff = ", ".join(f"{k}={other.get(k)} instead of {kept.get(k)}"
                             for k in sorted(set(kept) | set(other)) if kept.get(k) != other.get(k))
            left_out.append(f"{row['n']} run(s) of {algo} on {env} with another config ({diff})")
    return pd.concat(keep).drop(columns="_variant"), left_out


def load(store, status: tuple[str, ...] = ("done",)) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(metrics frame, runs frame) restricted to runs with the given status, one config per cell
    (:func:`one_config_per_cell`; what it leaves out is in ``runs.attrs['left_out']``)."""
    runs, left_out = one_config_per_cell(store.runs_frame(status=list(status)))
    runs.attrs["left_out"] = left_out
    frame = store.metrics_frame(run_ids=runs["id"].tolist() if len(runs) else [])
    return frame, runs


def write(store, out: str | Path, formats: tuple[str, ...] = ("md", "csv"), console=None,
          last_k: int = LAST_K, plots_dir: str | Path | None = None) -> list[Path]:
    """Write ``leaderboard.md`` / ``.csv`` under ``out`` (and print with rich); return the paths.

    The markdown embeds the figures of ``bench plot --out <plots_dir>`` (default ``<out>/plots``).
    """
    frame, runs = load(store)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    compute = compute_frame(store, run_ids=runs["id"].tolist() if len(runs) else [])
    agg = aggregates(frame, last_k)
    paths = []
    if "md" in formats:
        from bench.plots import embedded_figures

        figs = embedded_figures(sorted({e for e, _ in curves(frame)}), agg, out,
                                Path(plots_dir) if plots_dir is not None else out / "plots")
        p = out / "leaderboard.md"
        p.write_text(render_markdown(frame, runs, last_k, compute=compute, figures=figs, agg=agg) + "\n")
        paths.append(p)
    if "csv" in formats:
        p = out / "leaderboard.csv"
        p.write_text(render_csv(frame, last_k, compute=compute, agg=agg))
        paths.append(p)
    if console is not None:
        print_rich(frame, console, last_k, agg=agg)
    return paths
