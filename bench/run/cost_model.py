"""What a run costs, phase by phase, from finished runs of the same algorithm × task at any budget.

A run's wall time is what its trainer does (:meth:`algorithms.trainer.Trainer.train`), each part at a rate
measured on finished runs (their run stats, :mod:`bench.measure.compute`, and evaluation rows):

    wall ≈ steps · env_s                 every env step: the env, the replay buffer, the step hooks
         + policy_steps · act_s          steps from ``start_steps`` on: the policy picks the action
         + updates · update_s            gradient updates, their blocks' sampling and model training included
         + Σ_evaluations [ (episodes + r) · L(step) · eval_s + r · instr_s + other_s ]

``updates`` counts the update blocks the trainer runs (every ``update_every`` steps from ``update_after``
on), so a random phase that already trains (``update_after < start_steps``) is priced as it runs. ``L(step)``
is the mean evaluation-episode length the calibrating runs measured at that step (interpolated); past their
last evaluation, halfway between that length and the time limit (policies learn to stay up, at a pace no
short run shows: HopperBulletEnv-v0's evaluation episodes averaged 30-43 steps at 5k and 537-940 at 30k in a
30k-step grid of five learners, 82-311 at 25k in a check of ddpg and mmddpg-8-avg; HalfCheetah's stay at the
limit). ``r`` is 1 at an evaluation the instruments run (their Monte-Carlo bias replays one evaluation
episode, so it costs one more episode, plus ``instr_s`` for the online expansion), else 0; ``other_s`` is the
rest of the wall time per evaluation (the metrics row, the checkpoint).

The rates are pooled over the calibrating runs (total seconds over total count); the budget (``total_steps``),
``start_steps``, ``update_after``, ``eval_every`` and ``eval_episodes`` are in the model, so runs at any of
them calibrate one another (:func:`cost_key`); every other config field is part of the key. A run without
phase stats calibrates by its wall time per env step alone ("scaled by steps").
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

MODELLED_FIELDS = ("seed", "algo", "total_steps", "start_steps", "update_after", "eval_every", "eval_episodes")
"""Config fields the model prices itself; runs that differ only in them share rates."""
NO_COST_FIELDS = ("q_bound", "act_noise")
"""Config fields that change no step's cost."""
PHASE_STATS = ("total_s_loop_env_step", "total_s_action_selection", "total_s_loop_updates", "total_s_evaluation",
               "n_action_selection", "n_update")
"""Run stats the phase model reads (:meth:`bench.measure.compute.ComputeInstrument.totals`)."""


def cost_key(algo: str, config: dict) -> str:
    """``algo|json`` of the config fields that set what one step, update or evaluation step costs (fields added
    since a run was stored compare at their defaults)."""
    from algorithms.config import Config, ConfigError

    try:
        config = Config.from_dict(config).to_dict()
    except (ConfigError, TypeError, ValueError):
        pass
    drop = set(MODELLED_FIELDS) | set(NO_COST_FIELDS)
    return algo + "|" + json.dumps({k: v for k, v in config.items() if k not in drop}, sort_keys=True, default=str)


# -- counting what a run does ---------------------------------------------------------------------------------
def update_count(config: dict, from_step: int = 0) -> int:
    """Gradient updates in steps ``from_step+1 .. total_steps``: a block of ``round(update_every ·
    updates_per_step)`` at every step ``s >= update_after`` with ``s % update_every == 0``."""
    total, every = int(config["total_steps"]), max(1, int(config.get("update_every", 50)))
    first = max(int(config.get("update_after", 0)), from_step + 1)
    blocks = total // every - (first - 1) // every if total >= first else 0
    return max(0, blocks) * round(every * float(config.get("updates_per_step", 1.0)))


def evaluation_steps(config: dict, from_step: int = 0) -> list[int]:
    """Steps after ``from_step`` at which the run evaluates: every ``eval_every`` and the last."""
    total, every = int(config["total_steps"]), int(config["eval_every"])
    steps = {s for s in range(every, total + 1, every) if s > from_step}
    return sorted(steps | ({total} if total > from_step else set()))


def instrumented(config: dict, steps: list[int]) -> list[bool]:
    """For each evaluation index of a whole run, whether the instruments run there (every ``instrument_every``-th
    evaluation and the last; none when it is 0)."""
    k = int(config.get("instrument_every", 1))
    every = evaluation_steps(config)
    last = every[-1] if every else None
    index = {s: i for i, s in enumerate(every, start=1)}
    return [k > 0 and (s == last or index.get(s, 0) % k == 0) for s in steps]


# -- the rates --------------------------------------------------------------------------------------------
@dataclass
class Rates:
    """Seconds per unit of each phase, pooled over the finished runs of one algorithm × task × :func:`cost_key`."""

    runs: int
    env_s: float  # per env step (a run without phase stats: its whole wall time per env step)
    act_s: float | None = None  # per policy action; None: no phase stats
    update_s: float | None = None  # per gradient update
    eval_s: float | None = None  # per evaluation env step
    instr_s: float = 0.0  # per instrumented evaluation, beyond the replayed episode
    other_s: float = 0.0  # per evaluation: what no phase above covers
    lengths: list[tuple[int, float]] = field(default_factory=list)  # (step, mean evaluation episode length)

    @property
    def phased(self) -> bool:
        return self.update_s is not None

    def length_at(self, step: int, limit: int) -> float:
        """Expected evaluation-episode length at ``step`` (module doc): measured, interpolated, or past the last
        measurement halfway to the time limit ``limit``."""
        if not self.lengths:
            return float(limit)
        steps, means = zip(*self.lengths)
        if step <= steps[-1]:
            return float(np.interp(step, steps, means))
        return (means[-1] + limit) / 2

    def seconds(self, config: dict, limit: int, from_step: int = 0) -> float:
        """Wall seconds of a run of ``config`` from ``from_step`` to its end, with episode time limit ``limit``."""
        total, start = int(config["total_steps"]), int(config["start_steps"])
        steps = max(0, total - from_step)
        if not self.phased:
            return steps * self.env_s
        policy = max(0, total - max(start, from_step))
        when = evaluation_steps(config, from_step)
        evals = 0.0
        for s, instr in zip(when, instrumented(config, when)):
            length = self.length_at(s, limit)
            evals += (int(config["eval_episodes"]) + instr) * length * self.eval_s + instr * self.instr_s + self.other_s
        return max(0.0, steps * self.env_s + policy * (self.act_s or 0.0) + update_count(config, from_step)
                   * self.update_s + evals)


def _finite(x) -> float | None:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def fit(stores) -> dict[tuple[str, str], Rates]:
    """(cost key, task) -> the :class:`Rates` of the finished (``done``) runs in ``stores`` (a run id in several
    stores counts once, from the first)."""
    seen: set[str] = set()
    groups: dict[tuple[str, str], list[dict]] = {}
    for store in stores:
        if store is None:
            continue
        frame = store.run_stats_frame()
        if frame.empty or not {"wall_s", "env_steps"} <= set(frame.columns):
            continue
        runs = {r["id"]: r for r in store.runs(status="done") if r["id"] not in seen}
        stats = {r["run_id"]: r for r in frame.to_dict("records") if r["run_id"] in runs}
        evals = _evaluations(store, list(stats))
        for run_id, st in stats.items():
            wall, steps = _finite(st.get("wall_s")), _finite(st.get("env_steps"))
            if not (wall and steps and wall > 0 and steps > 0):  # a run without its stats reads NaN in the frame
                continue
            seen.add(run_id)
            run = runs[run_id]
            part = {"wall": wall, "steps": steps, "config": run["config"], "evals": evals.get(run_id, {})}
            for name in PHASE_STATS:
                part[name] = _finite(st.get(name))
            groups.setdefault((cost_key(run["algo"], run["config"]), run["env"]), []).append(part)
    return {key: _pool(parts) for key, parts in groups.items()}


def _evaluations(store, run_ids: list[str]) -> dict[str, dict[int, tuple[float, float]]]:
    """run id -> step -> (mean evaluation episode length, instrument seconds) of its evaluation rows."""
    frame = store.metrics_frame(run_ids) if run_ids and hasattr(store, "metrics_frame") else None
    if frame is None or frame.empty or "eval_length" not in frame.columns:
        return {}
    instr = frame["instr_seconds"] if "instr_seconds" in frame.columns else np.zeros(len(frame))
    out: dict[str, dict[int, tuple[float, float]]] = {}
    for run_id, step, length, seconds in zip(frame["run_id"], frame["step"], frame["eval_length"], instr):
        if _finite(length) is not None:
            out.setdefault(run_id, {})[int(step)] = (float(length), _finite(seconds) or 0.0)
    return out


def _pool(parts: list[dict]) -> Rates:
    """Pooled rates of one group's runs (:class:`Rates`); by wall time per step if any lacks phase stats."""
    if any(p[n] is None for p in parts for n in PHASE_STATS) or not all(p["evals"] for p in parts):
        return Rates(runs=len(parts), env_s=sum(p["wall"] for p in parts) / sum(p["steps"] for p in parts))
    env = sum(p["total_s_loop_env_step"] - p["total_s_action_selection"] for p in parts)
    acts, updates = sum(p["n_action_selection"] for p in parts), sum(p["n_update"] for p in parts)
    eval_steps = instr = instr_replay = rest = 0.0
    n_eval = n_instr = 0
    lengths: dict[int, list[float]] = {}
    for p in parts:
        cfg, first = p["config"], int(p["config"]["total_steps"]) - int(p["steps"])  # first > 0: a resumed run
        when = [s for s in sorted(p["evals"]) if s > first]
        flags = instrumented(cfg, when)
        for s, on in zip(when, flags):
            length, seconds = p["evals"][s]
            lengths.setdefault(s, []).append(length)
            eval_steps += length * int(cfg["eval_episodes"])
            if on:
                instr += seconds
                instr_replay += length
                n_instr += 1
        n_eval += len(when)
        rest += p["wall"] - (p["total_s_loop_env_step"] + p["total_s_loop_updates"] + p["total_s_evaluation"]
                             + sum(p["evals"][s][1] for s in when))
    eval_s = sum(p["total_s_evaluation"] for p in parts) / eval_steps if eval_steps else 0.0
    return Rates(
        runs=len(parts), env_s=env / sum(p["steps"] for p in parts),
        act_s=sum(p["total_s_action_selection"] for p in parts) / acts if acts else 0.0,
        update_s=sum(p["total_s_loop_updates"] for p in parts) / updates if updates else 0.0,
        eval_s=eval_s, instr_s=max(0.0, (instr - instr_replay * eval_s) / n_instr) if n_instr else 0.0,
        other_s=rest / n_eval if n_eval else 0.0,
        lengths=[(s, float(np.mean(v))) for s, v in sorted(lengths.items())])
