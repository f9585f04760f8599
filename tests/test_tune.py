"""``bench tune``: search space parsing, the reporting path to the pruner, a real study killed and resumed,
``--report`` rebuilt identically, bad input. Real runs are Pendulum-v1 at tiny budgets."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest

from bench.cli import main
from bench.run.leases import host_id
from bench.run.storage import Store
from bench.tune import storage as tstore
from bench.tune import study as tune
from bench.tune.space import BadTuneInput, Space, parse_n

ROOT = Path(__file__).resolve().parent.parent
TINY = ["--env", "Pendulum-v1", "--algo", "ddpg", "--n", "1:4", "--steps", "200", "--eval-every", "100",
        "--seeds", "2", "--workers", "2", "--heartbeat", "1", "--retry-failed", "1",
        "--set", "start_steps=100", "update_after=100", "update_every=50", "eval_episodes=1", "instrument_every=0"]


# -- the search space ------------------------------------------------------------------------------------------
def test_space_parsing_and_suggestion():
    from algorithms.config import Config

    assert parse_n("1:16") == (1, 16) and parse_n("5") == (5, 5)
    space = Space.parse("1:8", "fixed,avg", ["critic_lr=1e-4:1e-2:log", "batch_size=64,256", "hidden=64x64,256x256"],
                        Config())
    assert [p.kind for p in space.params] == ["float", "choice", "choice"]
    assert space.params[2].choices == ("64x64", "256x256")
    trial = optuna.create_study().ask()
    fields = space.suggest(trial)
    assert set(trial.params) == {"n", "mix", "critic_lr", "batch_size", "hidden"}
    assert fields["mixture"] == ("fixed" if fields["n"] == 1 else trial.params["mix"])
    with pytest.raises(BadTuneInput, match="finite list"):
        space.grid()
    assert Space.parse("1:3", "fixed,avg", [], Config()).grid_size() == 6


def test_n_one_is_the_one_step_backup_for_every_rule(tmp_path):
    plan = tune.Plan(study="s", env="Pendulum-v1", family="ddpg", trials=1, steps=300, seeds=2, eval_every=100,
                     overrides=["start_steps=100", "update_after=100"], out=str(tmp_path))
    plan.space = Space.parse("1:4", "avg1,min", [], plan.base)
    objective = tune.Objective(plan, store=None, executor=None)
    assert {s.algo for s in objective.specs({"n": 1, "mixture": "fixed"})} == {"ddpg"}
    study = optuna.create_study()
    study.enqueue_trial({"n": 1, "mix": "avg1"})
    assert plan.space.suggest(study.ask())["mixture"] == "fixed"  # avg1 or min at n = 1: the 1-step backup
    assert {s.algo for s in objective.specs({"n": 5, "mixture": "avg"})} == {"mmddpg-5-avg"}


# -- the reporting path, with a stub executor ----------------------------------------------------------------------
class StubExecutor:
    """Writes a scripted learning curve per run (return = curve(n, step)) seed by seed, as parallel workers
    would, emitting the same eval events as LocalExecutor, and honours ``stop`` after each evaluation."""

    def __init__(self, store: Store, curve):
        self.store, self.curve, self.emitted = store, curve, []

    def run(self, specs, db_url, results_dir, on_event, stop=None):
        steps = range(100, specs[0].config["total_steps"] + 1, 100)
        for step in steps:
            for spec in specs:
                value = self.curve(spec.config["n"], step) + spec.seed
                self.store.log_metrics(spec.run_id, step, {"eval_return": value})
                self.emitted.append((spec.run_id, step))
                on_event((spec.run_id, "eval", step, spec.config["total_steps"], value))
                if stop is not None and stop():
                    return {}
        for spec in specs:
            self.store.mark_done(spec.run_id)
            on_event((spec.run_id, "done", steps[-1], None, None))
        return {s.run_id: "done" for s in specs}


def test_pruner_stops_a_clearly_worse_trial_through_the_reporting_path(tmp_path):
    plan = tune.Plan(study="stub", env="Pendulum-v1", family="ddpg", trials=3, steps=600, seeds=2, eval_every=100,
                     overrides=["start_steps=100", "update_after=100"], out=str(tmp_path))
    plan.space = Space.parse("1:8", "fixed", [], plan.base)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    stub = StubExecutor(store, lambda n, step: -1000.0 if n == 7 else step / 10)
    study = optuna.create_study(direction="maximize",
                                pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=200))
    for n in (2, 3, 7):
        study.enqueue_trial({"n": n, "mix": "fixed"})
    study.optimize(tune.Objective(plan, store, stub), n_trials=3)
    good, other, bad = study.trials
    assert good.state == other.state == optuna.trial.TrialState.COMPLETE
    assert good.intermediate_values == {s: s / 10 + 0.5 for s in range(100, 601, 100)}  # the seed mean
    assert good.value == pytest.approx((600 + 500 + 400) / 30 + 0.5)  # mean of the last 3 evaluations
    assert good.user_attrs["seed_values"] == pytest.approx([50.0, 51.0])
    assert bad.state == optuna.trial.TrialState.PRUNED
    assert bad.user_attrs["pruned_at"] == 200 == max(bad.intermediate_values)  # the first step warm-up allows
    bad_runs = bad.user_attrs["run_ids"]
    assert max(step for rid, step in stub.emitted if rid in bad_runs) == 200  # its runs were stopped there
    assert all(store.get_run(r)["status"] == "failed" and "pruned" in store.get_run(r)["error"] for r in bad_runs)
    assert [r["run_id"] for r in store.trial_runs("stub") if r["trial"] == 2] == sorted(bad_runs)


def test_a_rerun_extends_the_study_with_new_points(tmp_path):
    """optimize() to T finished trials; a re-run with a larger T adds trials, its sampler does not replay the
    first call's random start (the bug that made a resumed study repeat its first trial)."""
    storage = f"sqlite:///{tmp_path}/studies.db"
    plan = tune.Plan(study="again", env="Pendulum-v1", family="ddpg", trials=2, steps=300, seeds=2, eval_every=100,
                     overrides=["start_steps=100", "update_after=100"], storage=storage, db=storage,
                     out=str(tmp_path), sampler="random", pruner="none")
    plan.space = Space.parse("1:16", "fixed,avg,min,avg1", [], plan.base)
    store = Store(storage)
    lines = []
    made = tune.optimize(plan, tune.load_or_create(plan), store, StubExecutor(store, lambda n, step: n), lines.append)
    assert made == {"COMPLETE": 2} and any("trial 1" in line and "(seeds" in line for line in lines)
    plan.trials = 4
    study = tune.load_or_create(plan)
    assert tune.optimize(plan, study, store, StubExecutor(store, lambda n, step: n)) == {"COMPLETE": 2}
    params = [tuple(t.params.values()) for t in study.trials]
    assert params[2:] != params[:2]
    assert tune.optimize(plan, study, store, StubExecutor(store, lambda n, step: n)) == {}  # nothing left to do


# -- a real study: killed mid-trial, resumed; --report rebuilt identically ----------------------------------------
def _trials(storage: str, name: str):
    try:
        return optuna.load_study(study_name=name, storage=storage).trials
    except KeyError:
        return []


def test_real_study_sigkill_resume_and_report(tmp_path):
    storage = f"sqlite:///{tmp_path}/studies.db"
    argv = ["tune", *TINY, "--trials", "4", "--storage", storage, "--study", "pend", "--out", str(tmp_path)]
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", *argv], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 150
    try:  # kill once a trial has completed and a later one has reported an evaluation
        while time.time() < deadline and proc.poll() is None:
            trials = _trials(storage, "pend")
            done = [t for t in trials if t.state.name == "COMPLETE"]
            running = [t for t in trials if t.state.name == "RUNNING" and t.intermediate_values]
            if done and running:
                break
            time.sleep(0.3)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    before = {t.number: t for t in _trials(storage, "pend")}
    killed = [t.number for t in before.values() if t.state.name == "RUNNING"]
    complete = {n: t.value for n, t in before.items() if t.state.name == "COMPLETE"}
    assert len(killed) == 1 and complete
    time.sleep(4)  # past the grace period (3 heartbeats of 1 s)

    assert main(argv) == 0  # the same command resumes the study
    after = {t.number: t for t in _trials(storage, "pend")}
    assert after[killed[0]].state.name == "FAIL"  # failed by the heartbeat, not left RUNNING
    assert {n: after[n].value for n in complete} == complete  # no completed trial lost or changed
    retried = [t for t in after.values() if t.system_attrs.get("failed_trial") == killed[0]]
    assert retried and retried[0].params == after[killed[0]].params  # retried with the same parameters
    finished = [t for t in after.values() if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(finished) == 4 and not [t for t in after.values() if t.state.name == "RUNNING"]
    for t in finished:
        assert {"n", "mix"} <= set(t.params) and 1 <= t.params["n"] <= 4
        if t.state.name == "COMPLETE":
            assert set(t.intermediate_values) == {100, 200}  # every evaluation reported to the pruner
            assert len(t.user_attrs["seed_values"]) == 2
    store = Store(storage)  # the runs land in the same database, linked to their trials
    links = store.trial_runs("pend")
    assert {r["trial"] for r in links} >= {t.number for t in finished}
    assert all(store.get_run(r["run_id"]) is not None for r in links)

    first = tmp_path / "studies" / "pend"
    written = {p.name: p.read_bytes() for p in first.iterdir()}
    assert {"README.md", "trials.csv", "best.json", "objective_vs_n.png", "history.png", "slice.png"} <= set(written)
    assert "objective vs n" in written["README.md"].decode().lower()
    again = tmp_path / "again"
    assert main(["tune", "--report", "--study", "pend", "--storage", storage, "--out", str(again)]) == 0
    rebuilt = {p.name: p.read_bytes() for p in (again / "studies" / "pend").iterdir()}
    assert rebuilt == written  # byte for byte, figures included


def test_resume_with_another_setup_is_refused(tmp_path, capsys):
    storage = f"sqlite:///{tmp_path}/studies.db"
    plan = tune.Plan(study="x", env="Pendulum-v1", family="ddpg", trials=1, steps=300, seeds=2, eval_every=100,
                     overrides=["start_steps=100", "update_after=100"], storage=storage, out=str(tmp_path))
    plan.space = Space.parse("1:4", "fixed", [], plan.base)
    tune.load_or_create(plan)
    argv = ["tune", "--env", "Pendulum-v1", "--algo", "ddpg", "--trials", "1", "--n", "1:8", "--mix", "fixed",
            "--steps", "300", "--eval-every", "100", "--storage", storage, "--study", "x", "--out", str(tmp_path),
            "--set", "start_steps=100", "update_after=100"]
    assert main(argv) == 2
    assert "exists with another setup" in capsys.readouterr().err


# -- bad input ---------------------------------------------------------------------------------------------------
BASE = ["tune", "--env", "Pendulum-v1", "--algo", "ddpg", "--trials", "2"]


@pytest.mark.parametrize("extra, message", [
    (["--n", "0:4"], "n must be >= 1"),
    (["--n", "5:2"], "LO must not exceed HI"),
    (["--n", "a:b"], "expected LO:HI"),
    (["--algo", "ppo"], "unknown --algo"),
    (["--mix", "fixed,median"], "unknown mixture rule"),
    (["--n", "1:1", "--mix", "avg1"], "avg1"),
    (["--storage", "redis://localhost/0"], "unknown storage scheme"),
    (["--storage", "sqlite://"], "in-memory"),
    (["--db", "redis://x"], "unsupported run database"),
    (["--db", "postgresql+psycopg2://u@localhost:1/x"], "pip install"),
    (["--db", "sqlite://"], "in-memory"),
    (["--space", "nosuch=1:2"], "unknown config field"),
    (["--space", "n=1:4"], "use --n"),
    (["--space", "critic_lr=1e-2:1e-4"], "low < high"),
    (["--space", "critic_lr=1e-4:1e-2"], "grid needs a finite list"),
    (["--seeds", "1"], "K >= 2"),
    (["--sampler", "grid", "--n", "1:2", "--mix", "fixed,avg", "--trials", "5"], "the grid has 4 point(s)"),
    (["--env", "CartPole-v1"], "CartPole"),
    (["--set", "nosuch=1"], "unknown key"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, extra, message):
    argv = [*BASE, "--storage", f"sqlite:///{tmp_path}/s/studies.db", "--out", str(tmp_path / "out"), *extra]
    if "grid needs" in message:
        argv += ["--sampler", "grid"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and err.startswith("bench: error:")
    assert not (tmp_path / "s").exists() and not (tmp_path / "out").exists()  # nothing written


def test_report_of_a_missing_study_is_bad_input(tmp_path, capsys):
    assert main(["tune", "--report", "--study", "nope", "--storage", f"sqlite:///{tmp_path}/x.db"]) == 2
    assert "no study storage" in capsys.readouterr().err


# -- review fixes ------------------------------------------------------------------------------------------------
def _dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def _stub_plan(tmp_path, trials: int, **kw) -> tune.Plan:
    storage = f"sqlite:///{tmp_path}/studies.db"
    plan = tune.Plan(study="fix", env="Pendulum-v1", family="ddpg", trials=trials, steps=300, seeds=2,
                     eval_every=100, overrides=["start_steps=100", "update_after=100"], storage=storage, db=storage,
                     out=str(tmp_path), sampler="random", pruner="none", **kw)
    plan.space = Space.parse("1:16", "fixed,avg", [], plan.base)
    return plan


@pytest.mark.filterwarnings("ignore:Heartbeat of storage")
def test_a_dead_owners_trial_is_failed_and_retried_at_once(tmp_path):
    """A RUNNING trial whose owner (host:pid) is a dead process of this host is failed when the study opens,
    without waiting for the heartbeat's grace period, retried with --retry-failed and counted as STALE."""

    plan = _stub_plan(tmp_path, trials=1, retries=1, heartbeat=60)
    study = tune.load_or_create(plan)
    killed = study.ask({"n": optuna.distributions.IntDistribution(1, 16),
                        "mix": optuna.distributions.CategoricalDistribution(["fixed", "avg"])})
    study._storage.set_trial_system_attr(killed._trial_id, tstore.OWNER_ATTR, f"{host_id()}:{_dead_pid()}")
    alive = study.ask()  # a live owner (this process) is left alone
    study._storage.set_trial_system_attr(alive._trial_id, tstore.OWNER_ATTR, tstore.this_owner())
    store = Store(plan.storage)
    made = tune.optimize(plan, tune.load_or_create(plan), store, StubExecutor(store, lambda n, step: n))
    trials = tune.load_or_create(plan).trials
    assert trials[killed.number].state.name == "FAIL" and trials[alive.number].state.name == "RUNNING"
    retried = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert len(retried) == 1 and retried[0].params == killed.params and retried[0].state.name == "COMPLETE"
    assert tstore.OWNER_ATTR in retried[0].system_attrs  # its own owner, not the dead one
    assert retried[0].system_attrs[tstore.OWNER_ATTR] == tstore.this_owner()
    assert made["STALE"] == 1


def test_real_study_sigkill_then_immediate_rerun(tmp_path, capsys):
    """SIGKILL mid-trial, then the same command at once (default 10 s heartbeat: 30 s grace): the killed
    trial is failed and retried now, and the summary says so."""
    storage = f"sqlite:///{tmp_path}/studies.db"
    at = TINY.index("--heartbeat")
    tiny = TINY[:at] + TINY[at + 2:]  # the default 10 s heartbeat
    argv = ["tune", *tiny, "--trials", "2", "--storage", storage, "--study", "now", "--out", str(tmp_path)]
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", *argv], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            if [t for t in _trials(storage, "now") if t.state.name == "RUNNING" and tstore.OWNER_ATTR in t.system_attrs
                    and "mix" in t.params]:
                break
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    killed = [t for t in _trials(storage, "now") if t.state.name == "RUNNING"]
    assert len(killed) == 1
    capsys.readouterr()
    assert main(argv) == 0  # at once: no sleep past any grace period
    out = capsys.readouterr().out
    after = {t.number: t for t in _trials(storage, "now")}
    assert after[killed[0].number].state.name == "FAIL"
    retried = [t for t in after.values() if t.system_attrs.get("failed_trial") == killed[0].number]
    assert retried and retried[0].params == killed[0].params and retried[0].state.name in ("COMPLETE", "PRUNED")
    assert "1 trial(s) of a dead process marked failed" in out
    assert not [t for t in after.values() if t.state.name in ("RUNNING", "WAITING")]


def _enqueue_retry(study, params: dict) -> None:
    """A trial of a dead process, failed, with its retry enqueued (as the heartbeat's callback leaves it)."""
    from optuna.distributions import CategoricalDistribution, IntDistribution

    dists = {"n": IntDistribution(1, 16), "mix": CategoricalDistribution(["fixed", "avg"])}
    study.add_trial(optuna.create_trial(state=optuna.trial.TrialState.FAIL, params=params, distributions=dists))
    assert tstore.retry(study, study.trials[-1], 1)


def test_retries_enqueued_before_a_call_are_counted_and_not_left_waiting(tmp_path):
    plan = _stub_plan(tmp_path, trials=1, retries=1)
    store = Store(plan.storage)
    assert tune.optimize(plan, tune.load_or_create(plan), store, StubExecutor(store, lambda n, step: n)) \
        == {"COMPLETE": 1}
    study = tune.load_or_create(plan)
    _enqueue_retry(study, {"n": 3, "mix": "avg"})
    # (a) T already reached: the retry stays enqueued, and the result says so
    assert tune.optimize(plan, study, store, StubExecutor(store, lambda n, step: n)) == {"WAITING": 1}
    # (b) T raised: the retry runs first and is counted (it was enqueued before this call)
    plan.trials = 2
    made = tune.optimize(plan, tune.load_or_create(plan), store, StubExecutor(store, lambda n, step: n))
    assert made == {"COMPLETE": 1}
    retried = [t for t in tune.load_or_create(plan).trials if t.system_attrs.get("failed_trial") == 1]
    assert retried[0].state.name == "COMPLETE" and retried[0].params == {"n": 3, "mix": "avg"}


def test_a_failing_retry_gives_exit_1(tmp_path, monkeypatch, capsys):
    plan = _stub_plan(tmp_path, trials=1)
    study = tune.load_or_create(plan)
    _enqueue_retry(study, {"n": 3, "mix": "avg"})

    def failing(self, trial):
        trial.storage.set_trial_system_attr(trial._trial_id, tstore.OWNER_ATTR, tstore.this_owner())
        raise tune.TrialFailed("a run diverged")

    monkeypatch.setattr(tune.Objective, "__call__", failing)
    argv = ["tune", "--env", "Pendulum-v1", "--algo", "ddpg", "--trials", "1", "--n", "1:16", "--mix", "fixed,avg",
            "--steps", "300", "--eval-every", "100", "--seeds", "2", "--sampler", "random", "--pruner", "none",
            "--storage", plan.storage, "--study", "fix", "--out", str(tmp_path),
            "--set", "start_steps=100", "update_after=100"]
    assert main(argv) == 1
    assert "finished: 1 fail" in capsys.readouterr().out


def test_report_is_byte_identical_across_processes_when_importances_tie(tmp_path):
    """Tied importances (PED-ANOVA over 3 trials gives every parameter the same value) are ordered by name,
    not by a set whose order follows the hash seed: README.md, importance.csv and importance.png match."""
    from optuna.distributions import CategoricalDistribution, IntDistribution

    storage = f"sqlite:///{tmp_path}/studies.db"
    study = optuna.create_study(storage=storage, study_name="tie", direction="maximize")
    dists = {"n": IntDistribution(1, 8), "mix": CategoricalDistribution(["fixed", "avg"]),
             "batch_size": CategoricalDistribution([64, 256]), "tau": CategoricalDistribution([0.005, 0.01])}
    for i, (n, mix, bs, tau) in enumerate([(1, "fixed", 64, 0.005), (4, "avg", 256, 0.01), (8, "avg", 64, 0.01)]):
        study.add_trial(optuna.create_trial(value=float(i), params={"n": n, "mix": mix, "batch_size": bs, "tau": tau},
                                            distributions=dists))
    written = []
    for seed in ("1", "2", "3"):
        out = tmp_path / f"out{seed}"
        subprocess.run([sys.executable, "-m", "bench.cli", "tune", "--report", "--study", "tie", "--storage", storage,
                        "--out", str(out)], cwd=ROOT, check=True, capture_output=True,
                       env={**os.environ, "PYTHONHASHSEED": seed})
        written.append({n: (out / "studies" / "tie" / n).read_bytes()
                        for n in ("README.md", "importance.csv", "importance.png")})
    assert written[0] == written[1] == written[2]
    imp = written[0]["importance.csv"].decode().splitlines()[1:]
    values = [float(line.split(",")[1]) for line in imp]
    names = [line.split(",")[0] for line in imp]
    assert values == sorted(values, reverse=True)
    assert all(a < b for a, b, va, vb in zip(names, names[1:], values, values[1:]) if va == vb)


@pytest.mark.parametrize("url, module, package", [
    ("postgresql://u@localhost:1/x", "psycopg", "psycopg[binary]"),
    ("postgresql+psycopg2://u@localhost:1/x", "psycopg2", "psycopg2-binary"),
    ("mysql://u@localhost:1/x", "MySQLdb", "mysqlclient"),
])
def test_a_storage_without_its_driver_is_one_line_and_exit_2(tmp_path, capsys, url, module, package):
    import importlib.util

    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed here")
    argv = [*BASE, "--storage", url, "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"pip install '{package}'" in err and url in err
    assert not (tmp_path / "out").exists()


def test_a_storage_that_cannot_be_opened_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "adir").mkdir()  # a directory where the SQLite file should be: the connection fails
    argv = [*BASE, "--storage", f"sqlite:///{tmp_path}/adir", "--db", f"sqlite:///{tmp_path}/runs.db",
            "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open --storage" in err


# -- break-it review: what a user must never see or find --------------------------------------------------------
@pytest.mark.filterwarnings("ignore:Heartbeat of storage")
def test_a_dead_trials_runs_are_failed_not_left_running(tmp_path):
    """A trial killed without --retry-failed: its runs under a dead owner are marked failed (resumable) when the
    study next opens, so no report counts them as running; a run a live process holds is left alone."""
    from bench.run import leases

    plan = _stub_plan(tmp_path, trials=1, heartbeat=60)
    study = tune.load_or_create(plan)
    killed = study.ask({"n": optuna.distributions.IntDistribution(1, 16),
                        "mix": optuna.distributions.CategoricalDistribution(["fixed", "avg"])})
    study._storage.set_trial_system_attr(killed._trial_id, tstore.OWNER_ATTR, f"{host_id()}:{_dead_pid()}")
    killed.set_user_attr("run_ids", ["dead-run", "live-run"])
    store = Store(plan.storage)
    for rid, owner in (("dead-run", f"{host_id()}:{_dead_pid()}:x"), ("live-run", leases.new_owner())):
        store.upsert_run(rid, algo="ddpg", env="Pendulum-v1", seed=0, config={}, total_steps=300)
        store.mark_running(rid, host="h", versions={})
        assert leases.claim(store, rid, owner)
    tune.optimize(plan, tune.load_or_create(plan), store, StubExecutor(store, lambda n, step: n))
    dead, live = store.get_run("dead-run"), store.get_run("live-run")
    assert dead["status"] == "failed" and dead["owner"] is None
    assert dead["error"] == f"interrupted: the process of trial {killed.number} of study fix died"
    assert live["status"] == "running" and live["owner"] is not None


def test_tune_help_says_where_checkpoints_go(capsys):
    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "run checkpoints to <out>/runs/ (or --checkpoint-dir)" in text and "beside a SQLite --db" not in text


@pytest.mark.parametrize("trials", [1, 2, 3])
def test_too_few_trials_for_importances_warn_nobody(trials):
    import warnings

    from optuna.distributions import CategoricalDistribution, IntDistribution

    from bench.tune import report

    study = optuna.create_study(direction="maximize")
    dists = {"n": IntDistribution(1, 8), "mix": CategoricalDistribution(["fixed", "avg"])}
    for i in range(trials):
        study.add_trial(optuna.create_trial(value=float(i), params={"n": 1 + i, "mix": "avg"}, distributions=dists))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report.importances(study)


def test_the_report_of_a_stored_study_writes_nothing_to_its_storage(tmp_path, capsys):
    from optuna.distributions import CategoricalDistribution, IntDistribution

    storage = tmp_path / "studies.db"
    study = optuna.create_study(storage=f"sqlite:///{storage}", study_name="s", direction="maximize")
    dists = {"n": IntDistribution(1, 8), "mix": CategoricalDistribution(["fixed", "avg"])}
    for i in range(3):
        study.add_trial(optuna.create_trial(value=float(i), params={"n": 1 + i, "mix": "avg"}, distributions=dists))
    del study
    before = storage.read_bytes(), storage.stat().st_mtime_ns
    assert main(["tune", "--report", "--study", "s", "--storage", f"sqlite:///{storage}", "--out",
                 str(tmp_path / "out")]) == 0
    assert (storage.read_bytes(), storage.stat().st_mtime_ns) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "studies.db"]
    assert "Warning" not in capsys.readouterr().err


def test_ctrl_c_in_bench_tune_is_one_line_and_its_runs_stay_resumable(tmp_path):
    storage = f"sqlite:///{tmp_path}/studies.db"
    tiny = [a if a != "200" else "5000" for a in TINY]  # --steps 5000: a trial runs long enough to be interrupted
    argv = ["tune", *tiny, "--trials", "2", "--storage", storage, "--study", "c", "--out", str(tmp_path)]

    # a shell's background job may start it with SIGINT ignored; a terminal's Ctrl-C reaches Python's handler
    start = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
             "sys.argv = ['bench', *sys.argv[1:]]; runpy.run_module('bench.cli', run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", start, *argv], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            runs = Store(storage, read_only=True).runs() if os.path.exists(tmp_path / "studies.db") else []
            if any(r["status"] == "running" and r["step"] > 0 for r in runs):
                break
            time.sleep(0.3)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole foreground group
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert err.splitlines() == ["bench: interrupted; re-run the same command (or `bench run --resume`) to continue"], err
    assert "Traceback" not in out + err
    runs = Store(storage, read_only=True).runs()
    assert runs and all(r["status"] in ("done", "failed") and r["owner"] is None for r in runs), runs
