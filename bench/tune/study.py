"""A study: sampler and pruner (its storage: :mod:`bench.tune.storage`); the objective that runs a trial's
seeds; optimize and resume.

A trial's config is the family's preset plus ``--set``, ``--steps``/``--eval-every`` and the trial's fields
(:meth:`bench.tune.space.Space.suggest`); its runs (seeds 0..K-1) are named by
:func:`algorithms.registry.name_for` and executed by the executor of ``bench run`` (so a config a study has
already run, finished or not, is reused or resumed from its checkpoint, not run twice). Each evaluation's
seed mean goes to ``trial.report`` as soon as every seed has reached that step, and the pruner is asked
then (:class:`TrialReporter`); a pruned trial's runs are stopped. The objective (:func:`objective_per_seed`)
uses the leaderboard's statistics: per seed the mean of the last ``LAST_K`` evaluations (``final``) or the
normalised area under the learning curve (``auc``), averaged over the seeds.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from algorithms import registry
from algorithms.config import Config, ConfigError, apply_overrides
from bench.report import stats
from bench.report.model import LAST_K
from bench.run.engine import NoSpace
from bench.run.grid import RunSpec, machine_description, make_grid
from bench.tune import DEFAULT_STORAGE, OBJECTIVES, PRUNERS, SAMPLERS  # noqa: F401 (also study's names)
from bench.tune.space import BadTuneInput, Space, trial_config
from bench.tune.storage import (
    OWNER_ATTR,
    fail_dead_owners,
    journal_path,
    open_storage,
    release_failed_trials,
    release_runs,
    stored_studies,
    this_owner,
)

STARTUP_TRIALS = 5
"""Trials before TPE models the space and before the median pruner compares (rl-baselines3-zoo's 5)."""


class TrialFailed(RuntimeError):
    """A run of the trial failed or diverged: the trial is marked FAIL and the study goes on."""


@dataclass
class Plan:
    """Everything ``bench tune`` was asked for, validated."""

    study: str
    env: str
    family: str
    trials: int
    steps: int
    seeds: int
    eval_every: int
    overrides: list[str]
    objective: str = "final"
    sampler: str = "tpe"
    pruner: str = "median"
    storage: str = DEFAULT_STORAGE
    db: str = DEFAULT_STORAGE
    out: str = "results"
    workers: int = 1
    retries: int = 0
    heartbeat: int = 10
    command: str = ""
    space: Space | None = None
    """Parsed after the base config exists (``--space`` values are checked against it)."""
    base: Config = field(init=False)

    def __post_init__(self):
        self.base = base_config(self.family, self.overrides, self.steps, self.eval_every)

    def setup(self) -> dict:
        """What defines the study; a re-run with another setup under the same name is refused."""
        return {"env": self.env, "algo": self.family, **self.space.to_dict(), "steps": self.steps,
                "seeds": self.seeds, "eval_every": self.eval_every, "set": sorted(self.overrides),
                "objective": self.objective, "sampler": self.sampler, "pruner": self.pruner}


def base_config(family: str, overrides: list[str], steps: int, eval_every: int) -> Config:
    try:
        cfg = apply_overrides(registry.BASES[family], [*overrides, f"total_steps={steps}", f"eval_every={eval_every}"])
    except ConfigError as exc:
        raise BadTuneInput(str(exc)) from None
    return cfg


# -- sampler, pruner ---------------------------------------------------------------------------------------
def make_sampler(name: str, space: Space, trials: int, seed: int = 0):
    import optuna

    if name == "tpe":
        return optuna.samplers.TPESampler(n_startup_trials=min(STARTUP_TRIALS, max(1, trials // 2)), seed=seed)
    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    return optuna.samplers.GridSampler(space.grid(), seed=seed)


def make_pruner(name: str, steps: int, eval_every: int, trials: int):
    """``median``: prune below the median of earlier trials at the same step, after the first third of the
    run and ``min(5, trials // 3)`` trials; ``hyperband`` over [eval_every, steps]; ``none``."""
    import optuna

    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=max(1, min(STARTUP_TRIALS, trials // 3)),
                                           n_warmup_steps=steps // 3)
    if name == "hyperband":
        return optuna.pruners.HyperbandPruner(min_resource=eval_every, max_resource=steps, reduction_factor=3)
    return optuna.pruners.NopPruner()


# -- reporting -----------------------------------------------------------------------------------------------
class TrialReporter:
    """Collects the runs' evaluation returns; reports each step's seed mean once every seed has it.

    ``add(run_id, step, value)`` is fed from stored metrics (runs already run) and from the executor's
    ``eval`` events; after each report the pruner is asked, and :meth:`stop` turns True once it says prune.
    """

    def __init__(self, trial, run_ids: list[str], on_report: Callable[[int, float], None] | None = None):
        self.trial = trial
        self.values: dict[str, dict[int, float]] = {rid: {} for rid in run_ids}
        self.reported: dict[int, float] = {}
        self.pruned_at: int | None = None
        self.on_report = on_report
        self.stored_steps = 0

    def add(self, run_id: str, step: int, value: float | None) -> None:
        if run_id not in self.values or value is None:
            return
        self.values[run_id][int(step)] = float(value)
        common = set.intersection(*(set(v) for v in self.values.values())) - set(self.reported)
        for s in sorted(common):
            mean = float(np.mean([v[s] for v in self.values.values()]))
            self.trial.report(mean, s)
            self.reported[s] = mean
            if self.on_report is not None:
                self.on_report(s, mean)
            if self.pruned_at is None and self.trial.should_prune():
                self.pruned_at = s

    def on_event(self, event) -> None:
        run_id, kind, step, _total, ret = event
        if kind == "eval":
            self.add(run_id, step, ret)

    def feed_frame(self, frame) -> None:
        if frame is None or frame.empty or "eval_return" not in frame:
            return
        for row in frame[["run_id", "step", "eval_return"]].itertuples(index=False):
            self.add(row.run_id, row.step, row.eval_return)
        self.stored_steps = self.steps_reached()

    def stop(self) -> bool:
        return self.pruned_at is not None

    def steps_reached(self) -> int:
        """Environment steps evaluated, summed over the seeds."""
        return sum(max(v, default=0) for v in self.values.values())

    def steps_run(self) -> int:
        """Environment steps this trial trained (up to its last evaluation), not counting reused runs."""
        return self.steps_reached() - self.stored_steps


def curves_of(frame, run_ids: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(steps [evals], curves [seeds, evals])`` of eval_return at the steps every run has."""
    per_run = [frame[frame["run_id"] == rid].set_index("step")["eval_return"].dropna() for rid in run_ids]
    steps = sorted(set.intersection(*(set(s.index) for s in per_run)))
    if not steps:
        raise TrialFailed("the runs have no common evaluation step")
    return np.asarray(steps, dtype=float), np.stack([s.loc[steps].to_numpy(float) for s in per_run])


def objective_per_seed(curves: np.ndarray, steps: np.ndarray, objective: str) -> np.ndarray:
    """``[seeds]``: the leaderboard's final return (mean of the last ``LAST_K`` evaluations, fewer if the run
    has fewer) or its normalised AUC (:func:`bench.report.stats.auc`)."""
    if objective == "auc":
        return stats.auc(curves, steps)
    return stats.final_mean(curves, min(LAST_K, curves.shape[1]))


# -- the objective -------------------------------------------------------------------------------------------
class Objective:
    """``study.optimize(Objective(plan, store, executor))``: one trial = the plan's seeds of one config."""

    def __init__(self, plan: Plan, store, executor, echo: Callable[[str], None] = lambda _: None,
                 on_event: Callable | None = None):
        self.plan, self.store, self.executor, self.echo, self.on_event = plan, store, executor, echo, on_event

    def specs(self, fields: dict) -> list[RunSpec]:
        cfg = trial_config(self.plan.base, fields)
        name = registry.name_for(cfg)
        return make_grid([(name, dataclasses.replace(cfg, algo=name))], [self.plan.env],
                         list(range(self.plan.seeds)))

    def __call__(self, trial) -> float:
        try:
            return self._trial(trial)
        except TrialFailed as exc:
            trial.set_user_attr("error", str(exc))  # for the trial's line (Optuna's own log is off)
            raise
        except KeyboardInterrupt:  # Ctrl-C: the executor stopped the runs; they stay resumable
            release_runs(self.store, trial.user_attrs.get("run_ids", []), "interrupted (Ctrl-C)")
            raise

    def _trial(self, trial) -> float:
        import optuna

        plan, store = self.plan, self.store
        trial.storage.set_trial_system_attr(trial._trial_id, OWNER_ATTR, this_owner())
        fields = plan.space.suggest(trial)
        try:
            specs = self.specs(fields)
        except BadTuneInput as exc:
            raise TrialFailed(str(exc)) from None
        run_ids = [s.run_id for s in specs]
        for s in specs:
            store.upsert_run(s.run_id, algo=s.algo, env=s.env, seed=s.seed, config=s.config,
                             total_steps=s.config["total_steps"])
            store.link_trial_run(plan.study, trial.number, s.run_id)
        trial.set_user_attr("algo", specs[0].algo)
        trial.set_user_attr("fields", {k: v if isinstance(v, (int, float, str, bool)) else str(v)
                                       for k, v in fields.items()})
        trial.set_user_attr("run_ids", run_ids)
        self.echo(f"trial {trial.number}: {_params_text(trial.params)} → {specs[0].algo}")

        reporter = TrialReporter(trial, run_ids, on_report=lambda step, mean: self.echo(
            f"  trial {trial.number}: step {step}, seed mean {mean:.1f}"))
        reporter.feed_frame(store.metrics_frame(run_ids))
        status = {rid: (store.get_run(rid) or {}).get("status") for rid in run_ids}
        todo = [s for s in specs if status[s.run_id] not in ("done", "diverged")]

        def on_event(event) -> None:
            reporter.on_event(event)
            if self.on_event is not None:
                self.on_event(trial.number, event)

        if todo and not reporter.stop():
            self.executor.run(todo, store.url, plan.out, on_event, stop=reporter.stop)
        trial.set_user_attr("steps_run", reporter.steps_run())
        if reporter.stop():
            for rid in run_ids:
                if (store.get_run(rid) or {}).get("status") not in ("done", "diverged"):
                    store.mark_failed(rid, f"stopped: trial {trial.number} of study {plan.study} pruned "
                                           f"at step {reporter.pruned_at}")
            trial.set_user_attr("pruned_at", reporter.pruned_at)
            raise optuna.TrialPruned(f"seed mean {reporter.reported[reporter.pruned_at]:.1f} at step "
                                     f"{reporter.pruned_at}")
        rows = {rid: store.get_run(rid) or {} for rid in run_ids}
        bad = {rid: r for rid, r in rows.items() if r.get("status") != "done"}
        full = [r["error"].splitlines()[0] for r in bad.values() if (r.get("error") or "").startswith(NoSpace.PREFIX)]
        if full:  # not this trial's failure: no later trial can save its checkpoints either
            raise NoSpace(message=full[0])
        if bad:
            rid, r = next(iter(bad.items()))
            error = (r.get("error") or "").splitlines()[:1]
            raise TrialFailed(f"{len(bad)} run(s) not done; {rid}: {r.get('status')} {' '.join(error)}")
        steps, curves = curves_of(store.metrics_frame(run_ids), run_ids)
        per_seed = objective_per_seed(curves, steps, plan.objective)
        trial.set_user_attr("seed_values", [float(v) for v in per_seed])
        return float(per_seed.mean())


def _finished_text(t) -> str:
    seconds = (t.datetime_complete - t.datetime_start).total_seconds() if t.datetime_complete else 0.0
    if t.state.name == "COMPLETE":
        seeds = ", ".join(f"{v:.1f}" for v in t.user_attrs.get("seed_values", []))
        what = f"{t.value:.1f} (seeds {seeds})"
    elif t.state.name == "PRUNED":
        what = f"pruned at step {t.user_attrs.get('pruned_at')}"
    else:
        what = t.state.name.lower() + (f": {t.user_attrs['error']}" if t.user_attrs.get("error") else "")
    return f"trial {t.number} {t.user_attrs.get('algo', '')}: {what} in {seconds:.0f} s"


def _params_text(params: dict) -> str:
    return " ".join(f"{k}={v}" for k, v in params.items())


# -- optimize / resume ---------------------------------------------------------------------------------------
FINISHED = ("COMPLETE", "PRUNED")


def load_or_create(plan: Plan):
    """The study named ``plan.study`` (created with the plan's setup, or checked against it)."""
    import optuna

    storage = open_storage(plan.storage, plan.heartbeat, plan.retries)
    names = [s.study_name for s in optuna.get_all_study_summaries(storage, include_best_trial=False)]
    # Seeded with the trials already stored: a re-run must not replay the random start of the first call
    # (the same history still gives the same suggestions).
    stored = len(optuna.load_study(study_name=plan.study, storage=storage).trials) if plan.study in names else 0
    sampler = make_sampler(plan.sampler, plan.space, plan.trials, seed=stored)
    pruner = make_pruner(plan.pruner, plan.steps, plan.eval_every, plan.trials)
    study = optuna.create_study(storage=storage, study_name=plan.study, direction="maximize", sampler=sampler,
                                pruner=pruner, load_if_exists=True)
    if plan.study in names:
        stored = study.user_attrs.get("setup")
        if stored is not None and stored != plan.setup():
            diff = ", ".join(f"{k}: {stored.get(k)!r} (now {v!r})" for k, v in plan.setup().items()
                             if stored.get(k) != v)
            raise BadTuneInput(f"study {plan.study!r} exists with another setup ({diff}); "
                               "use another --study or the same arguments")
        earlier = study.user_attrs.get("commands") or [c for c in [study.user_attrs.get("command")] if c]
        study.set_user_attr("commands", [*earlier, plan.command])  # every invocation, for the summary
    else:
        study.set_user_attr("setup", plan.setup())
        study.set_user_attr("commands", [plan.command])
        study.set_user_attr("machine", machine_description())
    return study


def load_existing(name: str, storage_url: str):
    """An existing study (for ``--report``); bad input if the storage does not hold it."""
    import optuna

    if journal_path(storage_url) is None:
        from sqlalchemy.engine import make_url

        path = make_url(storage_url).database if make_url(storage_url).get_backend_name() == "sqlite" else None
        if path is not None and not os.path.exists(path):
            raise BadTuneInput(f"no study storage at {storage_url} (run bench tune first or pass --storage)")
        names = stored_studies(storage_url)  # read first: opening a storage through Optuna creates its tables
        if name not in names:
            raise BadTuneInput(f"no study {name!r} in {storage_url} (studies there: {', '.join(names) or 'none'})")
    elif not os.path.exists(journal_path(storage_url)):
        raise BadTuneInput(f"no journal file at {journal_path(storage_url)}")
    storage = open_storage(storage_url)
    names = sorted(s.study_name for s in optuna.get_all_study_summaries(storage, include_best_trial=False))
    if name not in names:
        raise BadTuneInput(f"no study {name!r} in {storage_url} (studies there: {', '.join(names) or 'none'})")
    return optuna.load_study(study_name=name, storage=storage)


def counts(study) -> dict[str, int]:
    out: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        out[t.state.name] = out.get(t.state.name, 0) + 1
    return out


def fail_stale(study) -> None:
    """Mark trials whose process died (no heartbeat within the grace period) failed; RDB storages only."""
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)  # a no-op on a journal storage (no heartbeat)


def optimize(plan: Plan, study, store, executor, echo=lambda _: None, on_event=None) -> dict[str, int]:
    """Run trials until the study holds ``plan.trials`` finished (complete or pruned) trials.

    Returns ``{state: count}`` of the trials this call ran (new ones and retries enqueued before it, which
    run first), plus ``STALE``: trials of an earlier, dead process marked failed during this call, and
    ``WAITING``: retries still enqueued at the end (the study already held T finished trials)."""
    import optuna

    running = {t.number for t in study.get_trials(deepcopy=False) if t.state.name == "RUNNING"}
    fail_dead_owners(study, plan.retries)
    fail_stale(study)
    release_failed_trials(study, store, running, plan.study)
    before = {t.number: t.state.name for t in study.get_trials(deepcopy=False)}
    remaining = plan.trials - sum(1 for state in before.values() if state in FINISHED)
    if remaining > 0:
        level = optuna.logging.get_verbosity()
        optuna.logging.set_verbosity(optuna.logging.ERROR)  # its per-trial warnings (with tracebacks): ours say it
        try:
            study.optimize(Objective(plan, store, executor, echo, on_event), n_trials=remaining,
                           catch=(TrialFailed,), gc_after_trial=True,
                           callbacks=[optuna.study.MaxTrialsCallback(plan.trials, states=(
                               optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)),
                               lambda _study, t: echo(_finished_text(t))])
        finally:
            optuna.logging.set_verbosity(level)
    fail_stale(study)
    me = this_owner()
    made: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        state = t.state.name
        if state == "WAITING":
            made["WAITING"] = made.get("WAITING", 0) + 1
        elif before.get(t.number, "WAITING") == "WAITING" and t.system_attrs.get(OWNER_ATTR, me) == me:
            made[state] = made.get(state, 0) + 1  # started by this call: new, or a retry enqueued earlier
        elif t.number in running and state == "FAIL":  # an earlier, dead process's trial
            made["STALE"] = made.get("STALE", 0) + 1
    return made
