"""``bench profile``: the paper's Table II measured, with FLOPs and wall-clock per phase.

(Importing this module does not import torch, so ``bench --help`` stays fast.)

For each algorithm, one short *real* run on the task (:func:`profile_algo`): ``warmup`` env steps with
uniformly random actions fill the buffer, then env steps with the learner's exploration and the preset's
G = ``updates_per_step`` gradient updates each (1; REDQ 20), ``updates`` updates in all, then one
evaluation episode, all under a
:class:`~bench.measure.compute.ComputeInstrument` on one CPU thread. The single-core float32 matmul peak
(:func:`matmul_peak`) is measured in the same command, so the FLOP/s an update achieves can be read
as a fraction of what this core does on a large matmul.

:func:`run_profile` returns one :class:`~bench.measure.profile_result.ProfileResult` per algorithm;
:func:`render_markdown` writes ``results/profile.md`` and :func:`print_tables` prints the same tables
(:mod:`bench.measure.profile_tables`) with rich.
"""

from __future__ import annotations

import dataclasses
import platform
import socket
import time
from collections.abc import Callable
from datetime import datetime, timezone

from bench.measure.profile_result import ProfileResult
from bench.measure.profile_tables import (
    FLOP_HEAD,
    PROP_HEAD,
    TABLE2_HEAD,
    comparison_sentences,
    crossover_sentences,
    flop_rows,
    phase_rows,
    propagation_rows,
    table2_rows,
)

DEFAULT_ALGOS = "ddpg,td3,mddpg-8,mmddpg-8-avg,sac,mve,steve"
DEFAULT_ENV = "HalfCheetahBulletEnv-v0"
FLOP_EVERY = 100
"""In a profile run, one update in every FLOP_EVERY runs under the FLOP counter (left out of the timings)."""


# -- planning and measuring ------------------------------------------------------------------------
def plan(algos: str, env: str) -> tuple[list, list[str], str]:
    """Validate ``--algos`` and ``--env`` before anything runs.

    Returns (specs to profile, ids skipped (none since every registry id is implemented), resolved env id). Unknown ids raise
    :class:`~algorithms.registry.UnknownAlgorithm`, unknown envs :class:`suites.UnknownEnv`.
    """
    import suites
    from algorithms import registry

    specs, skipped = {}, []
    for item in (i.strip().lower() for i in algos.split(",") if i.strip()):
        for member in registry.SETS.get(item, (item,)):
            spec = registry.parse(member)
            specs.setdefault(spec.id, spec)
    if not specs:
        what = f"valid forms: {registry.VALID_FORMS}"
        raise registry.UnknownAlgorithm(f"nothing to profile ({what})")
    return list(specs.values()), skipped, suites.resolve_env_id(env)


def matmul_peak(size: int = 1024, repeats: int = 10) -> float:
    """Single-thread float32 FLOP/s of a ``size``×``size`` matmul (best of ``repeats``, 2·size³ FLOPs)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        gen = torch.Generator().manual_seed(0)
        a = torch.randn(size, size, generator=gen)
        b = torch.randn(size, size, generator=gen)
        out = torch.empty(size, size)
        torch.mm(a, b, out=out)  # warm-up
        best = float("inf")
        for _ in range(repeats):
            t = time.perf_counter()
            torch.mm(a, b, out=out)
            best = min(best, time.perf_counter() - t)
    finally:
        torch.set_num_threads(threads)
    return 2.0 * size**3 / best


def profile_config(spec, updates: int, warmup: int, seed: int = 0):
    """The preset's config for a profile run: ``warmup`` random steps, then the preset's G updates per
    env step (G = ``updates_per_step``, a whole number ≥ 1; REDQ 20) until ``updates`` updates are done
    (model-based expansion: model targets from the first update, so the run measures the steady state's
    cost rather than the 1-step targets of the warm-up; the preset's model updates per env step)."""
    cfg = spec.config()
    per_step = max(1, round(cfg.updates_per_step))
    steps = -(-updates // per_step)
    return dataclasses.replace(
        cfg, total_steps=warmup + steps, start_steps=warmup, update_after=warmup + 1,
        update_every=1, updates_per_step=float(per_step), eval_every=warmup + steps, eval_episodes=1,
        diag_every=0, seed=seed, model_warmup=0).validate()


def profile_algo(spec, env_id: str, updates: int, warmup: int, seed: int = 0,
                 flop_every: int = FLOP_EVERY) -> tuple[dict[str, float], dict]:
    """One short real run under a :class:`ComputeInstrument`; returns (its totals, the config)."""
    import torch

    from algorithms.trainer import Trainer
    from bench.measure.compute import ComputeInstrument

    cfg = profile_config(spec, updates, warmup, seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    instrument = ComputeInstrument(flop_every=flop_every)
    trainer = Trainer(cfg, env_id, hooks=(instrument,))
    try:
        instrument.attach(trainer)
        trainer.train()
        return instrument.totals(), cfg.to_dict()
    finally:
        instrument.detach()
        trainer.close()
        torch.set_num_threads(threads)


def run_profile(specs, env_id: str, updates: int, warmup: int, seed: int = 0,
                on_result: Callable[[ProfileResult], None] | None = None) -> tuple[list[ProfileResult], float]:
    """Profile every spec in turn; measure the matmul peak before and after (the best of both counts,
    so a neighbour briefly loading the core does not lower it). Returns (results, peak FLOP/s)."""
    from bench.measure.table2 import analytic_table2

    peak = matmul_peak()
    results = []
    for spec in specs:
        totals, cfg = profile_algo(spec, env_id, updates, warmup, seed)
        result = ProfileResult(spec.id, analytic_table2(spec.id), totals, peak, cfg)
        results.append(result)
        if on_result is not None:
            on_result(result)
    peak = max(peak, matmul_peak())
    for result in results:
        result.peak_flops = peak
    return results, peak


# -- writing -------------------------------------------------------------------------------------
def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def render_markdown(results: list[ProfileResult], *, command: str, env_id: str, updates: int, warmup: int,
                    peak: float, skipped: list[str], wall_s: float) -> str:
    import torch

    cfg = results[0].config if results else {}
    hidden = "-".join(str(h) for h in cfg.get("hidden", ()))
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    phase_head, prows = phase_rows(results)
    header = (f"Generated by `{command}` on {socket.gethostname()} ({cpu_model()}, {platform.machine()}, "
              f"torch {torch.__version__}, 1 thread) on {stamp}; the command took {wall_s:.0f} s.")
    method = (f"Each algorithm is one short real run on `{env_id}`: {warmup} env steps with random actions "
              "fill the buffer, then env steps with exploration and the preset's G gradient updates each "
              f"(G = 1; REDQ 20), {updates} updates in all "
              f"(batch {cfg.get('batch_size')}, MLPs {hidden}, policy delay as in the preset), then one "
              "evaluation episode. FLOPs come from `torch.utils.flop_counter` on one update in every "
              f"{FLOP_EVERY} (matmul-class ops only: element-wise ops and Adam count zero); those sampled "
              "updates are left out of the timings. Times are single runs on a shared 2-core machine, so "
              "expect ±10–20 % between invocations; the counts and FLOPs are exact. Single-core float32 "
              f"matmul peak measured in the same command (1024×1024, best of 10 before and 10 after the runs): **{peak / 1e9:.1f} GFLOP/s**.")
    table2_note = ("FP and BP follow the paper's definition: **FP** = forward propagations of the *target "
                   "critic(s)* needed to form the target (one network on one mini-batch of B rows = 1; the "
                   "k-step backups of a mixture are evaluated as one batched call on K·B rows, which counts "
                   "K), **BP** = backward propagations through the critic(s) to update them. *FP calls* / "
                   "*BP calls* are the network calls actually made. The paper's columns are its analytic "
                   "Table II; '—' = not in the table.")
    prop_note = ("Logical propagations (network calls), per critic update for the target and critic phases "
                 "and per actor update for the actor phase. Q′ = target critics, μ′ = target actor (SAC forms "
                 "its target with the current policy π), Q = critics; the actor update's Q BP is the backward "
                 "pass through the frozen critics to the action. *calls / upd.* = every network call, forward "
                 "and backward, of one update (actor phase weighted by actor updates per critic update).")
    flop_note = ("Critic = target computation + critic step, per critic update; actor = one actor update "
                 "(TD3 does one every 2 critic updates); total / update = critic + model + actor × actor "
                 "updates per critic update; per training step (one env step with its G updates, as in a real "
                 "run after the warm-up) = G × total / update + action selection. GFLOP/s = total / update ÷ ms / update (the "
                 "whole `learner.update`, including Adam and bookkeeping); 'of peak' relates it to the matmul "
                 "peak above.")
    phase_note = ("env step = `env.step` only; action selection = `learner.explore`; window sampling = "
                  "`buffer.sample`; target computation … target sync are the four phases of "
                  "`learner.update`; evaluation = one deterministic episode. *training step* = env step + "
                  "action selection + window sampling + G × the whole update (G = updates / step): one env "
                  "step of a real run after its warm-up.")
    parts = [
        "# Compute profile: the paper's Table II, measured", "", header, "", method, "",
        "## Table II, measured (per critic update)", "", _md_table(TABLE2_HEAD, table2_rows(results)), "",
        table2_note, "", *(f"* {s}" for s in comparison_sentences(results)), "",
        "## Every propagation", "", prop_note, "", _md_table(PROP_HEAD, propagation_rows(results)), "",
        "## FLOPs and time per update", "", flop_note, "", _md_table(FLOP_HEAD, flop_rows(results)), "",
        *(f"* {s}" for s in crossover_sentences(results)), "",
        "## Phase breakdown (ms per call)", "", phase_note, "", _md_table(phase_head, prows), "",
    ]
    if skipped:
        parts += [f"Not profiled: {', '.join(skipped)} (not implemented yet).", ""]
    return "\n".join(parts)


def print_tables(results: list[ProfileResult], console, peak: float) -> None:
    """The tables of profile.md, printed with rich (numbers never wrap)."""
    from rich.table import Table

    def show(title, head, rows):
        t = Table(title=title, title_justify="left")
        for i, h in enumerate(head):
            t.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
        for row in rows:
            t.add_row(*row)
        console.print(t)

    show("Table II, measured (per critic update; paper = analytic)", TABLE2_HEAD, table2_rows(results))
    show("Every propagation: logical (calls)", PROP_HEAD, propagation_rows(results))
    show(f"FLOPs and time per update (matmul peak {peak / 1e9:.1f} GFLOP/s, 1 thread)", FLOP_HEAD,
         flop_rows(results))
    head, rows = phase_rows(results)
    show("Phase breakdown (ms per call)", head, rows)
