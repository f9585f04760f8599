"""A study's summary in ``<out>/studies/<study>/``, from its Optuna storage alone (rebuilt identically).

``README.md`` (setup, budget, best trial, objective vs n table, parameter importance, all trials, figures),
``trials.csv``, ``best.json``, ``importance.csv``, and the figures ``objective_vs_n.png`` (one line per
mixture rule, band = ± std over seeds), ``history.png``, ``intermediate.png``, ``slice.png``,
``importance.png`` (``optuna.visualization.matplotlib``). Nothing here reads a clock.
"""

from __future__ import annotations

import csv
import io
import json
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

MIX_ORDER = ("fixed", "avg", "min", "avg1")
MIX_LABEL = {"fixed": "fixed (MDDPG(n), n-step)", "avg": "avg (MMDDPG(n-avg))", "min": "min (MMDDPG(n-min))",
             "avg1": "avg1 (MMDDPG(n-avg-1))"}


@contextmanager
def _quiet():
    """Optuna's matplotlib plots and fail_stale_trials are experimental: no warning for that."""
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        yield


def _effective_mix(t) -> str:
    fields = t.user_attrs.get("fields") or {}
    return fields.get("mixture", "fixed" if t.params.get("n") == 1 else t.params.get("mix"))


def trial_rows(study) -> list[dict]:
    """One row per trial (number order): state, value, parameters, run name, per-seed values, duration."""
    names = sorted({k for t in study.trials for k in t.params}, key=lambda k: ({"n": 0, "mix": 1}.get(k, 2), k))
    rows = []
    first_with: dict[tuple, int] = {}  # params -> the first trial that ran them (a repeat reuses its runs)
    for t in study.trials:
        key = tuple(sorted((k, str(v)) for k, v in t.params.items()))
        repeat_of = first_with.get(key) if t.state.name in ("COMPLETE", "PRUNED") else None
        if t.state.name in ("COMPLETE", "PRUNED"):
            first_with.setdefault(key, t.number)
        duration = (t.datetime_complete - t.datetime_start).total_seconds() \
            if t.datetime_complete and t.datetime_start else None
        seeds = t.user_attrs.get("seed_values")
        row = {"trial": t.number, "state": t.state.name,
               "value": t.value if t.value is not None else None,
               **{k: t.params.get(k) for k in names},
               "algo": t.user_attrs.get("algo"), "seed_values": " ".join(f"{v:.1f}" for v in seeds) if seeds else "",
               "pruned_at": t.user_attrs.get("pruned_at"), "steps_run": t.user_attrs.get("steps_run"),
               "retry_of": t.system_attrs.get("failed_trial"), "repeat_of": repeat_of,
               "duration_s": round(duration, 1) if duration is not None else None}
        rows.append(row)
    return rows


def by_n_and_mix(study) -> dict[str, dict[int, list[float]]]:
    """mixture -> n -> per-seed objective values of the complete trials (n = 1 pooled into every line).

    A run shared by several trials (the same config sampled twice) counts once."""
    from optuna.trial import TrialState

    by_run: dict[tuple[str, int], dict[str, float]] = {}
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        seeds = t.user_attrs.get("seed_values") or [t.value]
        run_ids = t.user_attrs.get("run_ids") or [f"trial{t.number}-{i}" for i in range(len(seeds))]
        n = int(t.params["n"])
        by_run.setdefault((_effective_mix(t) if n > 1 else "*", n), {}).update(zip(run_ids, seeds, strict=True))
    asked = (study.user_attrs.get("setup", {}).get("mix") or "").split(",")
    mixes = [m for m in MIX_ORDER if m in asked or any(k[0] == m for k in by_run)]
    out = {}
    for m in mixes:
        line = {n: list(v.values()) for (mix, n), v in by_run.items() if mix in (m, "*")}
        if line:
            out[m] = dict(sorted(line.items()))
    return out


def _evaluator():
    """PED-ANOVA with its result ordered by (-importance, name): Optuna's order of tied parameters follows
    a set of names, which changes with the process's hash seed (the summary must be byte-identical)."""
    from optuna.importance import PedAnovaImportanceEvaluator
    from optuna.trial import TrialState

    class Sorted(PedAnovaImportanceEvaluator):
        def evaluate(self, study, params=None, *, target=None):
            if params is None:
                done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                params = {k for t in done for k in t.distributions}
            res = super().evaluate(study, params=sorted(params), target=target)
            return dict(sorted(res.items(), key=lambda kv: (-kv[1], kv[0])))

    return Sorted()


def importances(study) -> dict[str, float]:
    import optuna

    try:
        with _quiet():
            # "too few trials" / "quantiles select the same trials": the importances are then equal, as shown
            warnings.simplefilter("ignore", UserWarning)
            imp = optuna.importance.get_param_importances(study, evaluator=_evaluator())
            return dict(sorted(imp.items(), key=lambda kv: (-kv[1], kv[0])))
    except (RuntimeError, ValueError):
        return {}  # fewer than two complete trials, or no parameter varied


def best_trial(study):
    from optuna.trial import TrialState

    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return max(done, key=lambda t: (t.value, -t.number)) if done else None


# -- files ---------------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.1f}"
    return str(v)


def render_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    return buf.getvalue()


def _md_table(rows: list[dict]) -> list[str]:
    if not rows:
        return ["(no trials)"]
    cols = list(rows[0])
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols),
            *("| " + " | ".join(_fmt(r[c]) for c in cols) + " |" for r in rows)]


def wall_time(study) -> tuple[float, float]:
    """(sum of trial durations, first start to last completion) in seconds."""
    starts = [t.datetime_start for t in study.trials if t.datetime_start]
    ends = [t.datetime_complete for t in study.trials if t.datetime_complete]
    total = sum((t.datetime_complete - t.datetime_start).total_seconds() for t in study.trials
                if t.datetime_start and t.datetime_complete)
    span = (max(ends) - min(starts)).total_seconds() if starts and ends else 0.0
    return total, span


def render_markdown(study, rows, lines_by_mix, imp, best) -> str:
    setup = study.user_attrs.get("setup", {})
    states: dict[str, int] = {}
    for r in rows:
        states[r["state"]] = states.get(r["state"], 0) + 1
    total, span = wall_time(study)
    objective = setup.get("objective", "final")
    definition = ("per seed the mean of the last 3 evaluations (the leaderboard's final return), averaged "
                  "over the seeds" if objective == "final" else
                  "per seed the normalised area under the learning curve (the leaderboard's AUC), averaged "
                  "over the seeds")
    steps_run = sum(r["steps_run"] or 0 for r in rows)
    distinct = sum(1 for r in rows if r["state"] in ("COMPLETE", "PRUNED") and r["repeat_of"] is None)
    out = [f"# Study `{study.study_name}`: {setup.get('algo', '?')} on {setup.get('env', '?')}", "",
           *(f"- Command{f' ({i + 1})' if i else ''}: `{c}`" for i, c in enumerate(study.user_attrs.get("commands", []))),
           f"- Search space: n ∈ [{setup.get('n')}], mixture ∈ {{{setup.get('mix')}}}"
           + (f", {', '.join(setup['space'])}" if setup.get("space") else "")
           + f"; sampler {setup.get('sampler')}, pruner {setup.get('pruner')}",
           f"- Objective ({objective}, maximised): {definition}",
           (f"- Budget: {setup.get('steps')} environment steps per run, {setup.get('seeds')} seeds per trial, "
           f"evaluation every {setup.get('eval_every')} steps; --set {' '.join(setup.get('set') or []) or '(none)'}"),
           (f"- Trials: {', '.join(f'{v} {k.lower()}' for k, v in sorted(states.items()))}; {distinct} distinct "
           f"configurations finished (a repeat reuses the runs of the trial it repeats); "
           f"{steps_run} environment steps run in all"),
           (f"- Wall time: {total / 60:.1f} min in trials ({span / 60:.1f} min first start to last end), "
           f"on {study.user_attrs.get('machine', '?')}"), ""]
    out += ["## Best trial", ""]
    if best is None:
        out += ["No trial completed.", ""]
    else:
        seeds = best.user_attrs.get("seed_values") or []
        out += [(f"Trial {best.number}: **{best.value:.1f}** (seeds: {', '.join(f'{v:.1f}' for v in seeds)}), "
                f"{_params_text(best.params)}, runs named `{best.user_attrs.get('algo')}` (`best.json` has its "
                "config fields and run ids)."), ""]
    out += ["## Objective vs n", "",
            ("Mean ± std over seeds (ddof 0) of the complete trials at each (mixture, n); at n = 1 every rule "
            "is the 1-step backup, so those trials are shared by every line. Pruned trials are left out."), ""]
    ns = sorted({n for line in lines_by_mix.values() for n in line})
    if ns:
        out += ["| mixture | " + " | ".join(f"n={n}" for n in ns) + " |", "|---|" + "---|" * len(ns)]
        for mix, line in lines_by_mix.items():
            cells = [f"{np.mean(line[n]):.1f} ± {np.std(line[n]):.1f} ({len(line[n])})" if n in line else ""
                     for n in ns]
            out.append(f"| {mix} | " + " | ".join(cells) + " |")
        out += ["", "(in brackets: seeds pooled over trials)", ""]
    else:
        out += ["No complete trial yet.", ""]
    out += ["## Parameter importance", "",
            ("PED-ANOVA (Watanabe et al., IJCAI 2023; Optuna's evaluator that needs no scikit-learn and no RNG): "
            "how much each parameter matters for reaching the top 10% of the complete trials."), ""]
    out += ([f"- {k}: {v:.3f}" for k, v in imp.items()] or ["Not enough complete trials with varied parameters."])
    out += ["", "## Trials", "", *_md_table(rows), "", "## Figures", ""]
    out += [f"![{name}]({name}.png)" for name in FIGURES]
    return "\n".join(out) + "\n"


def _params_text(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items())


FIGURES = ("objective_vs_n", "history", "intermediate", "slice", "importance")


def plot_objective_vs_n(lines_by_mix, setup: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with matplotlib.rc_context(), plt.style.context("default"):  # optuna's plots switch the global style to ggplot
        _draw_objective_vs_n(plt, lines_by_mix, setup, path)


def _draw_objective_vs_n(plt, lines_by_mix, setup: dict, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for mix, line in lines_by_mix.items():
        ns = np.array(sorted(line))
        mean = np.array([np.mean(line[n]) for n in ns])
        std = np.array([np.std(line[n]) for n in ns])
        (handle,) = ax.plot(ns, mean, marker="o", label=MIX_LABEL.get(mix, mix))
        ax.fill_between(ns, mean - std, mean + std, color=handle.get_color(), alpha=0.2, linewidth=0)
        for n in ns:
            ax.scatter([n] * len(line[n]), line[n], color=handle.get_color(), s=10, alpha=0.5)
    ax.set_xlabel("step size n")
    ax.set_ylabel(f"objective: {setup.get('objective', 'final')} return")
    ax.set_title(f"{setup.get('algo', '')} on {setup.get('env', '')}: objective vs n "
                 f"({setup.get('steps')} steps, band ± std over seeds)", fontsize=9)
    ax.xaxis.get_major_locator().set_params(integer=True)
    if lines_by_mix:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _optuna_figure(name: str, study, path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with matplotlib.rc_context(), _quiet():  # optuna sets the global style: restore it afterwards
        warnings.simplefilter("ignore", UserWarning)  # a slice over one value, tight_layout beside colour bars
        try:
            ax = _optuna_axes(name, study)
        except (RuntimeError, ValueError):
            plt.close("all")
            return False
        fig = (ax.flat[0] if isinstance(ax, np.ndarray) else ax).get_figure()
        fig.set_size_inches(max(fig.get_size_inches()[0], 7), 4.5)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close("all")
    return True


def _optuna_axes(name: str, study):
    import optuna.visualization.matplotlib as vm

    if name == "history":
        return vm.plot_optimization_history(study)
    if name == "intermediate":
        return vm.plot_intermediate_values(study)
    if name == "slice":
        return vm.plot_slice(study)
    return vm.plot_param_importances(study, evaluator=_evaluator())


def write(study, out_dir: str | Path) -> list[Path]:
    """Write every summary file of ``study`` into ``out_dir`` (created); return the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = trial_rows(study)
    lines_by_mix = by_n_and_mix(study)
    imp = importances(study)
    best = best_trial(study)
    paths = []

    def put(name: str, text: str) -> None:
        (out / name).write_text(text)
        paths.append(out / name)

    put("README.md", render_markdown(study, rows, lines_by_mix, imp, best))
    put("trials.csv", render_csv(rows))
    put("importance.csv", render_csv([{"param": k, "importance": round(v, 6)} for k, v in imp.items()]))
    best_doc = None if best is None else {
        "trial": best.number, "value": best.value, "params": best.params, "algo": best.user_attrs.get("algo"),
        "fields": best.user_attrs.get("fields"), "seed_values": best.user_attrs.get("seed_values"),
        "run_ids": best.user_attrs.get("run_ids"), "setup": study.user_attrs.get("setup")}
    put("best.json", json.dumps(best_doc, indent=2, sort_keys=True) + "\n")
    plot_objective_vs_n(lines_by_mix, study.user_attrs.get("setup", {}), out / "objective_vs_n.png")
    paths.append(out / "objective_vs_n.png")
    for name in FIGURES[1:]:
        path = out / f"{name}.png"
        if _optuna_figure(name, study, path):
            paths.append(path)
        else:
            path.unlink(missing_ok=True)
    return paths
