"""How long a grid will take, before it starts: CPU-hours and wall time on the given workers (issue 15).

Every run trains on one thread (one core), so a grid's CPU time is the sum of its runs' times and its wall
time on W workers is the longest-first schedule of those times on W slots (each worker assumed to run at
the measured single-run speed; a loaded machine is slower). A run's time is built from measured speeds,
never guessed; each estimate line says what it rests on:

1. **database** — finished runs of the same algorithm × task × cost config at *any* budget, in the run
   database and the ``--calibration-db`` ones (:mod:`bench.run.cost_model`): their measured seconds per env
   step, per policy action, per gradient update and per evaluation episode step (their run stats and
   evaluation rows: everything the run did, instruments and checkpoints included), each times what this
   run does of it — the budget, random start, first update, evaluation interval and episodes are the
   model's, so a 5,000-step run prices a 100,000-step one; every other config field must agree
   (:func:`bench.run.cost_model.cost_key`).
2. **database, other tasks** — no finished run of the config on this task, but some on other tasks: each
   such task's per-step time (the phase model's, at this run's config) plus the difference between the two
   tasks measured in the same database (the median, over the other configs finished on both, of their
   per-step time here minus there, also at this run's config: an env step costs the same whatever the
   learner, and an update roughly the same whatever the task); the median over those tasks. Only roughly:
   observation sizes differ (Ant-v5 105 inputs, AntBulletEnv-v0 28), so a shift measured on cheap learners
   under-shifts a heavy one, and machine load during either task's runs is in it; predicting each campaign
   algorithm's four MuJoCo tasks from its PyBullet runs this way gave 0.60–1.50× the measured time (44 pairs,
   median 1.01; tqc 0.60–0.92).
   Still, it is the real run on this machine with every overhead in it, so it comes before the speeds file
   (a short timing, once, on a busy machine: its tqc entry came out ≈ 3.6× slow).
3. **speeds file** — :data:`SPEEDS_FILE`, written by ``bench run … --estimate --calibrate`` from short timed
   runs (:func:`measure`) in fresh one-thread processes: seconds per random-action env step and per
   training env step (its updates included, steady state after the random start; model-based learners
   with their model targets on from the first update, as ``bench perf`` does). A run costs
   ``start_steps · random + (total − start_steps) · train + evaluations · episodes · time limit · random``
   (``random``: the median over the file's entries on that task, since acting at random costs the same
   whatever the learner; one timing taken while the machine was busy does not skew it)
   (evaluation episodes counted at the time limit, an upper bound; instrument and checkpoint time left
   out — 0.3–2.7 % of a run's wall time in the 30k campaign, README). Entries are keyed by algorithm,
   task and a digest of the config fields that change the cost of a step (:func:`speed_key`).
4. **scaled** — no entry for the task but one for the algorithm on :data:`REFERENCE_ENV`: its training
   cost there, with the reference task's random-step time swapped for this task's (medians over the entries).

A run with none of these is counted as unestimated and named; the totals then cover the others only.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import hashlib
import heapq
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SPEEDS_FILE = Path(__file__).with_name("speeds.json")
REFERENCE_ENV = "HalfCheetahBulletEnv-v0"
CALIBRATION_WARMUP = 1000
CALIBRATION_STEPS = 300
NOT_SPEED_FIELDS = ("seed", "algo", "total_steps", "start_steps", "update_after", "eval_every", "eval_episodes",
                    "max_episode_steps", "diag_every", "instrument_every", "instrument_reservoir",
                    "instrument_bias_states", "q_bound", "buffer_size", "model_warmup", "act_noise")
"""Config fields that do not change what one random or one training env step costs."""


def speed_key(algo: str, env: str, config: dict) -> str:
    """``algo|env|digest`` with the digest over the config fields that set a step's cost and differ from their
    defaults (so a field added to the config later, at its default, leaves every key as it was)."""
    from algorithms.config import Config, ConfigError

    try:
        config = Config.from_dict(config).to_dict()
    except (ConfigError, TypeError, ValueError):
        pass
    defaults = json.loads(json.dumps(Config().to_dict(), default=str))
    speed = {k: v for k, v in sorted(config.items()) if k not in NOT_SPEED_FIELDS
             and json.loads(json.dumps(v, default=str)) != defaults.get(k, object())}
    digest = hashlib.sha1(json.dumps(speed, sort_keys=True, default=str).encode()).hexdigest()[:8]
    return f"{algo}|{env}|{digest}"


# -- measuring (in a fresh process) ---------------------------------------------------------------
def measure(config: dict, env: str, warmup: int = CALIBRATION_WARMUP, steps: int = CALIBRATION_STEPS) -> dict:
    """Seconds per random env step (over ``warmup`` steps) and per training env step (over ``steps`` steps
    after them, updates included) of ``config`` on ``env``; one torch thread, nothing stored."""
    import torch

    from algorithms.config import Config
    from algorithms.trainer import Trainer

    torch.set_num_threads(1)
    cfg = Config.from_dict(config)
    block = max(1, cfg.update_every)
    steps = max(steps, 2 * block) // block * block  # whole update blocks
    # update_after = warmup + 1: the first update block runs at warmup + update_every, inside the timed
    # training steps (at update_after = warmup it would run at step `warmup`, inside the random interval)
    cfg = dataclasses.replace(cfg, total_steps=warmup + steps + 1, start_steps=warmup, update_after=warmup + 1,
                              eval_every=10**9, eval_episodes=1, model_warmup=0).validate()
    trainer = Trainer(cfg, env)
    marks: dict[int, float] = {}

    def clock(step, _ret):
        if step in (1, warmup, warmup + steps):
            marks[step] = time.perf_counter()

    try:
        trainer.train(on_progress=clock, progress_every=1)
    finally:
        trainer.close()
    return {"random_s": (marks[warmup] - marks[1]) / (warmup - 1),
            "train_s": (marks[warmup + steps] - marks[warmup]) / steps, "warmup": warmup, "steps": steps,
            "method": 2}  # 2: no update block inside the random interval (1, before: its first block was)


def calibrate(pairs: list[tuple[str, str, dict]], path: Path = SPEEDS_FILE, log=print, warmup: int = CALIBRATION_WARMUP,
              steps: int = CALIBRATION_STEPS) -> dict:
    """Measure each (algo, env, config) in a fresh process and merge the results into ``path``; the file."""
    from bench.measure.perf import run_child
    from bench.run.grid import package_versions

    data = load_speeds(path)
    versions = package_versions()
    for algo, env, config in pairs:
        t0, load = time.perf_counter(), os.getloadavg()[0]
        result = run_child("bench.run.estimate", {"config": config, "env": env, "warmup": warmup, "steps": steps})
        data["entries"][speed_key(algo, env, config)] = {
            **result, "algo": algo, "env": env, "load": round(load, 2), "host": versions.get("machine", ""),
            "commit": versions.get("commit", ""), "date": dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d")}
        path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")  # after each: an interrupt keeps them
        log(f"calibrated {algo} on {env}: {1 / result['train_s']:.1f} training steps/s, "
            f"{1 / result['random_s']:.0f} random steps/s ({time.perf_counter() - t0:.0f} s, load {load:.1f})")
    return data


def load_speeds(path: Path = SPEEDS_FILE) -> dict:
    if path.exists():
        return json.loads(path.read_text())
    return {"about": "bench run --estimate --calibrate (bench/run/estimate.py): seconds per env step", "entries": {}}


# -- the estimate ---------------------------------------------------------------------------------
@dataclass
class Estimate:
    """What a grid will cost: totals over the estimated runs and what each rests on."""

    runs: int = 0
    steps: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    workers: int = 1
    basis: dict[str, int] = field(default_factory=dict)  # "database" / "database, other tasks" / "speeds file" /
    # "scaled" -> runs
    missing: list[str] = field(default_factory=list)  # "algo on env" without any measurement
    per_run: dict[str, float] = field(default_factory=dict)  # run id -> seconds
    sources: list[str] = field(default_factory=list)  # where the file's measurements come from
    by_algo: dict[str, tuple[float, int]] = field(default_factory=dict)  # algo -> (seconds, runs)

    def line(self) -> str:
        if not self.runs:
            return "estimate: nothing to run"
        done = len(self.per_run)
        if not done:
            return (f"estimate: {self.runs} run(s) to run, {self.steps:,} env steps: not estimated, no measured "
                    f"speed for {', '.join(self.missing)} (`bench run … --estimate --calibrate` measures them)")
        text = (f"estimate: {self.runs} run(s) to run, {self.steps:,} env steps: "
                f"≈ {_num(self.cpu_s / 3600)} CPU-hours, ≈ {_hours(self.wall_s)} wall on {self.workers} worker(s)")
        words = {"database": "from finished runs of the same config in the database (any budget, priced phase "
                             "by phase)",
                 "database, other tasks": "from the same config's finished runs on other tasks in the database, "
                                          "shifted by the tasks' measured difference",
                 "speeds file": "from bench/run/speeds.json", "scaled": f"scaled from {REFERENCE_ENV} in it"}
        basis = ", ".join(f"{n} {words.get(k, k)}" for k, n in self.basis.items() if n)
        text += f" (based on {basis}" if basis else " (no measurement"
        text += f"; {self.runs - done} run(s) not estimated: no measured speed for {_missing(self.missing)}"\
            if self.missing else ""
        text += ")"
        if self.sources:
            text += f"; speeds file: {'; '.join(self.sources)}"
        return text

    def by_algo_lines(self) -> list[str]:
        """One line per algorithm: its runs' CPU-hours, largest first."""
        return [f"  {a}: {_num(s / 3600)} CPU-hours ({n} run(s))"
                for a, (s, n) in sorted(self.by_algo.items(), key=lambda x: -x[1][0])]


def _missing(pairs: list[str]) -> str:
    """'a on E, b on E' for a few; grouped by task for many."""
    if len(pairs) <= 4:
        return ", ".join(pairs)
    per_env: dict[str, int] = {}
    for pair in pairs:
        env = pair.rsplit(" on ", 1)[1]
        per_env[env] = per_env.get(env, 0) + 1
    return ", ".join(f"{n} algorithm(s) on {env}" for env, n in per_env.items())


def _num(x: float) -> str:
    return f"{x:,.1f}" if x >= 10 else f"{x:.2g}"


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:,.1f} h" if seconds >= 3600 else f"{seconds / 60:,.0f} min"


def _evaluations(config: dict) -> int:
    total, every = int(config["total_steps"]), int(config["eval_every"])
    return len(set(range(every, total + 1, every)) | {total})


def run_seconds(config: dict, random_s: float, train_s: float, time_limit: int, from_step: int = 0) -> float:
    """Seconds a run of ``config`` needs from ``from_step`` on, at the given per-step speeds (module doc, 3)."""
    total, start = int(config["total_steps"]), int(config["start_steps"])
    random_steps = max(0, min(start, total) - from_step)
    train_steps = total - max(start, from_step) if total > max(start, from_step) else 0
    share = (total - from_step) / total if total else 0.0  # evaluations still to come, pro rata
    evals = _evaluations(config) * share * int(config["eval_episodes"]) * time_limit
    return random_steps * random_s + train_steps * train_s + evals * random_s


def _time_limit(env: str, config: dict, time_limits: dict | None) -> int:
    """The episode time limit of ``env`` for ``config`` (``time_limits``, the config, the registry, else 1000)."""
    import suites

    limit = (time_limits or {}).get(env) or config.get("max_episode_steps")
    if not limit:
        try:
            limit = suites.env_info(env)["max_episode_steps"]
        except (KeyError, ValueError):  # an env the registry does not know
            limit = None
    return int(limit or 1000)  # no registered limit: a common one


def _db_per_step(rates: dict, config: dict, from_step: int,
                 time_limits: dict | None) -> dict[str, dict[str, list[float]]]:
    """cost key -> task -> the seconds per env step a run of ``config`` would take there at the rates measured
    for that key and task (:func:`bench.run.cost_model.fit`): what :func:`_other_tasks` shifts between tasks."""
    steps = max(1, int(config["total_steps"]) - from_step)
    out: dict[str, dict[str, list[float]]] = {}
    for (key, env), r in rates.items():
        out.setdefault(key, {})[env] = [r.seconds(config, _time_limit(env, config, time_limits), from_step) / steps]
    return out


def _other_tasks(db: dict[str, dict[str, list[float]]], key: str, env: str) -> float | None:
    """Seconds per env step of config ``key`` on ``env`` from its finished runs on other tasks (module doc, 2):
    the median over those tasks ``S`` of ``t(S) + median over other configs c on both (t_c(env) - t_c(S))``;
    None when no task of it shares another config with ``env``."""
    per_task = {e: float(np.median(v)) for e, v in db.get(key, {}).items() if e != env}
    protocol = _protocol(key)
    guesses = []
    for source, seconds in per_task.items():
        shifts = [np.median(tasks[env]) - np.median(tasks[source]) for other, tasks in db.items()
                  if other != key and env in tasks and source in tasks and _protocol(other) == protocol]
        if shifts and seconds + np.median(shifts) > 0:
            guesses.append(seconds + float(np.median(shifts)))
    return float(np.median(guesses)) if guesses else None


PROTOCOL_FIELDS = ("total_steps", "start_steps", "eval_every", "eval_episodes", "max_episode_steps")
"""What a run does besides its learner's updates; the task shifts of :func:`_other_tasks` come from configs
that agree on them (evaluation episodes cost env steps of their own)."""


@functools.cache
def _protocol(key: str) -> tuple:
    """The :data:`PROTOCOL_FIELDS` of a :func:`bench.run.cost_model.cost_key` key (parsed once per key; the
    fields the phase model prices are not in it and read None)."""
    config = json.loads(key.split("|", 1)[1])
    return tuple(config.get(f) for f in PROTOCOL_FIELDS)


def estimate(todo, workers: int, store=None, speeds: dict | None = None, time_limits: dict | None = None,
             calibration=()) -> Estimate:
    """The :class:`Estimate` of running ``todo`` (RunSpecs, each from its stored step) on ``workers`` slots.

    ``store`` is the grid's database (where each run starts, and finished runs to calibrate from);
    ``calibration`` more stores to calibrate from (module doc, 1); ``time_limits`` maps env -> episode time
    limit (default: from the suite registry); ``speeds`` is the speeds file's content (default: :data:`SPEEDS_FILE`).
    """
    from bench.run import cost_model

    speeds = load_speeds() if speeds is None else speeds
    entries = speeds.get("entries", {})
    rates = cost_model.fit([store, *calibration])
    steps_done = {r["id"]: int(r.get("step") or 0) for r in store.runs()} if store is not None else {}
    random_on = {env: float(np.median([e["random_s"] for e in entries.values() if e["env"] == env]))
                 for env in {e["env"] for e in entries.values()}}  # env -> median over its entries
    est = Estimate(runs=len(todo), workers=max(1, workers), basis={"database": 0, "database, other tasks": 0,
                                                                       "speeds file": 0, "scaled": 0})
    missing: dict[str, None] = {}
    for spec in todo:
        config, start = spec.config, steps_done.get(spec.run_id, 0)
        est.steps += int(config["total_steps"]) - start
        key, limit = cost_model.cost_key(spec.algo, config), _time_limit(spec.env, config, time_limits)
        same = rates.get((key, spec.env))
        other = None if same else _other_tasks(_db_per_step(rates, config, start, time_limits), key, spec.env)
        if same:
            seconds, basis = same.seconds(config, limit, start), "database"
        elif other is not None:
            seconds, basis = (int(config["total_steps"]) - start) * other, "database, other tasks"
        else:
            entry = entries.get(speed_key(spec.algo, spec.env, config))
            basis = "speeds file"
            if entry is not None:
                entry = {**entry, "random_s": random_on[spec.env]}
            else:
                ref = entries.get(speed_key(spec.algo, REFERENCE_ENV, config))
                if ref is None or spec.env not in random_on:
                    missing[f"{spec.algo} on {spec.env}"] = None
                    continue
                entry = {"random_s": random_on[spec.env],
                         "train_s": ref["train_s"] - random_on[REFERENCE_ENV] + random_on[spec.env]}
                basis = "scaled"
            seconds = run_seconds(config, entry["random_s"], entry["train_s"], int(limit), start)
        est.per_run[spec.run_id] = seconds
        est.basis[basis] += 1
        total, n = est.by_algo.get(spec.algo, (0.0, 0))
        est.by_algo[spec.algo] = (total + seconds, n + 1)
    est.missing = list(missing)
    est.cpu_s = sum(est.per_run.values())
    est.wall_s = makespan(list(est.per_run.values()), est.workers)
    if est.basis["speeds file"] or est.basis["scaled"]:
        used = list(entries.values())
        loads = [e["load"] for e in used if "load" in e]
        for host in sorted({e["host"] for e in used}):
            mine = [e for e in used if e["host"] == host]
            est.sources.append(
                f"measured on {host}, {', '.join(sorted({e['date'] for e in mine}))} (commit "
                f"{', '.join(sorted({e['commit'] or '?' for e in mine}))}"
                + (f"; load average {min(loads):.1f}–{max(loads):.1f} while timing" if loads else "") + ")")
    return est


def makespan(seconds: list[float], workers: int) -> float:
    """Wall time of jobs of ``seconds`` on ``workers`` slots, longest first onto the least-loaded slot."""
    slots = [0.0] * max(1, min(workers, len(seconds) or 1))
    for s in sorted(seconds, reverse=True):
        heapq.heapreplace(slots, slots[0] + s)
    return max(slots)


if __name__ == "__main__":  # a calibration child (bench.measure.perf.run_child): one JSON line
    job = json.loads(sys.argv[1])
    print(json.dumps(measure(**job)))
