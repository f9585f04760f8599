"""``bench profile``: the paper's Table II measured, with FLOPs and wall-clock per phase.

(Importing this module does not import torch, so ``bench --help`` stays fast.)

For each algorithm, one short *real* run on the task (:func:`profile_algo`): ``warmup`` env steps with
uniformly random actions fill the buffer, then env steps with the learner's exploration and the preset's
G = ``updates_per_step`` gradient updates each (1; REDQ 20), ``updates`` updates in all, then one
evaluation episode, all under a
:class:`~bench.measure.compute.ComputeInstrument` on one CPU thread. The single-core float32 matmul peak
(:func:`matmul_peak`) is measured in the same command, so the FLOP/s an update achieves can be read
as a fraction of what this core does on a large matmul.

:func:`run_profile` returns one :class:`ProfileResult` per algorithm; :func:`render_markdown` writes
``results/profile.md`` and :func:`print_tables` prints the same tables with rich.
"""

from __future__ import annotations

import dataclasses
import platform
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone

DEFAULT_ALGOS = "ddpg,td3,mddpg-8,mmddpg-8-avg,sac,mve,steve"
DEFAULT_ENV = "HalfCheetahBulletEnv-v0"
FLOP_EVERY = 100
"""In a profile run, one update in every FLOP_EVERY runs under the FLOP counter (left out of the timings)."""

PHASE_COLUMNS = ("env_step", "action_selection", "window_sampling", "target_computation", "critic_update",
                 "actor_update", "target_sync", "model_training", "imagined_rollout", "evaluation")


@dataclass
class ProfileResult:
    """The measurements of one algorithm (``totals`` is :meth:`ComputeInstrument.totals`)."""

    algo: str
    paper: tuple[int, int] | None
    totals: dict[str, float]
    peak_flops: float
    """Single-core float32 matmul FLOP/s measured in the same command."""
    config: dict = field(default_factory=dict)

    @property
    def fp(self) -> float:
        return self.totals["fp_per_critic_update"]

    @property
    def bp(self) -> float:
        return self.totals["bp_per_critic_update"]

    @property
    def flops_per_s(self) -> float:
        ms = self.totals["ms_per_update"]
        return self.totals["flops_per_update"] / (ms / 1e3) if ms else 0.0

    @property
    def peak_fraction(self) -> float:
        return self.flops_per_s / self.peak_flops if self.peak_flops else 0.0

    def phases(self) -> dict[str, float]:
        """Mean ms per call of every phase that ran."""
        return {p: self.totals[f"ms_{p}"] for p in PHASE_COLUMNS if f"ms_{p}" in self.totals}

    def to_json(self) -> dict:
        t = self.totals
        actor_share = t["actor_updates"] / t["critic_updates"] if t["critic_updates"] else 0.0
        return {
            "algo": self.algo,
            "fp": self.fp,
            "bp": self.bp,
            "total": self.fp + self.bp,
            "paper": None if self.paper is None else {"fp": self.paper[0], "bp": self.paper[1],
                                                      "total": sum(self.paper)},
            "network_calls": {"fp": t["fp_calls_per_critic_update"], "bp": t["bp_calls_per_critic_update"],
                              "all": all_calls_per_update(t)},
            "flops_per_update": {"critic": t["flops_critic_fwd"] + t["flops_critic_bwd"],
                                 "actor": (t["flops_actor_fwd"] + t["flops_actor_bwd"]) * actor_share,
                                 "model": t["flops_model_fwd"] + t["flops_model_bwd"],
                                 "total": t["flops_per_update"]},
            "ms_per_update": t["ms_per_update"],
            "phases": self.phases(),
            "peak_fraction": self.peak_fraction,
        }


def all_calls_per_update(t: dict[str, float]) -> float:
    """Every network call (forward and backward) of one update: critic phases + actor phase share."""
    share = t["actor_updates"] / t["critic_updates"] if t["critic_updates"] else 0.0
    total = 0.0
    for name, value in t.items():
        if not name.startswith("calls_"):
            continue
        phase = name[len("calls_"):]
        if phase.startswith(("target_computation_", "critic_update_", "model_training_", "imagined_rollout_")):
            total += value
        elif phase.startswith("actor_update_"):
            total += value * share
    return total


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


# -- formatting ------------------------------------------------------------------------------------
def _num(x: float) -> str:
    return f"{x:g}" if abs(x - round(x)) > 1e-9 else str(round(x))


def _flops(x: float) -> str:
    return f"{x / 1e6:.1f} M" if x else "—"


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def training_step_ms(t: dict[str, float], updates_per_step: float = 1.0) -> float:
    """ms of one env step with its G updates: env step + action selection + window sampling (one call
    per step, for all G) + model training (one call per update block = per env step in a profile run)
    + G × update (which contains the imagined rollout of model-based expansion)."""
    once = sum(t.get(f"ms_{p}", 0.0) for p in ("env_step", "action_selection", "window_sampling",
                                                "model_training"))
    return once + updates_per_step * t.get("ms_update", 0.0)


def _per_step(r: ProfileResult) -> float:
    """G: gradient updates per env step of the profiled config."""
    return float(r.config.get("updates_per_step", 1.0))


TABLE2_HEAD = ["algo", "FP", "BP", "Total", "paper FP", "paper BP", "paper Total", "FP calls", "BP calls"]


def table2_rows(results: list[ProfileResult]) -> list[list[str]]:
    rows = []
    for r in results:
        t = r.totals
        paper = ("—", "—", "—") if r.paper is None else (str(r.paper[0]), str(r.paper[1]), str(sum(r.paper)))
        rows.append([r.algo, _num(r.fp), _num(r.bp), _num(r.fp + r.bp), *paper,
                     _num(t["fp_calls_per_critic_update"]), _num(t["bp_calls_per_critic_update"])])
    return rows


PROP_HEAD = ["algo", "target: Q′ FP", "target: μ′/π FP", "critic: Q FP", "critic: Q BP", "actor: μ/π FP",
             "actor: μ/π BP", "actor: Q FP", "actor: Q BP", "actor upd. / upd.", "calls / upd."]


def propagation_rows(results: list[ProfileResult]) -> list[list[str]]:
    def cell(t, phase, group, kind):
        logical, calls = t.get(f"prop_{phase}_{group}_{kind}", 0.0), t.get(f"calls_{phase}_{group}_{kind}", 0.0)
        return f"{_num(logical)} ({_num(calls)})" if calls else "0"

    rows = []
    for r in results:
        t = r.totals
        actor_in_target = "actor" if t.get("calls_target_computation_actor_fwd") else "target_actor"
        rows.append([r.algo, cell(t, "target_computation", "target_critic", "fwd"),
                     cell(t, "target_computation", actor_in_target, "fwd"),
                     cell(t, "critic_update", "critic", "fwd"), cell(t, "critic_update", "critic", "bwd"),
                     cell(t, "actor_update", "actor", "fwd"), cell(t, "actor_update", "actor", "bwd"),
                     cell(t, "actor_update", "critic", "fwd"), cell(t, "actor_update", "critic", "bwd"),
                     _num(t["actor_updates"] / t["critic_updates"]) if t["critic_updates"] else "0",
                     _num(all_calls_per_update(t))])
    return rows


FLOP_HEAD = ["algo", "critic fwd", "critic bwd", "critic vs DDPG", "actor fwd", "actor bwd", "model",
             "total / update", "per training step", "ms / update", "GFLOP/s", "of peak"]


def flop_rows(results: list[ProfileResult]) -> list[list[str]]:
    base = next((r for r in results if r.algo == "ddpg"), None)
    base_critic = (base.totals["flops_critic_fwd"] + base.totals["flops_critic_bwd"]) if base else 0.0
    rows = []
    for r in results:
        t = r.totals
        critic = t["flops_critic_fwd"] + t["flops_critic_bwd"]
        model = t["flops_model_fwd"] + t["flops_model_bwd"]
        rows.append([r.algo, _flops(t["flops_critic_fwd"]), _flops(t["flops_critic_bwd"]),
                     f"{critic / base_critic:.2f}×" if base_critic else "—",
                     _flops(t["flops_actor_fwd"]), _flops(t["flops_actor_bwd"]), _flops(model),
                     _flops(t["flops_per_update"]),
                     _flops(_per_step(r) * t["flops_per_update"] + t["flops_explore"]),
                     f"{t['ms_per_update']:.2f}", f"{r.flops_per_s / 1e9:.1f}", f"{100 * r.peak_fraction:.1f} %"])
    return rows


def phase_rows(results: list[ProfileResult]) -> tuple[list[str], list[list[str]]]:
    used = [p for p in PHASE_COLUMNS if any(f"ms_{p}" in r.totals for r in results)]
    rows = []
    for r in results:
        t = r.totals
        rows.append([r.algo, *(f"{t[f'ms_{p}']:.3f}" if f"ms_{p}" in t else "—" for p in used),
                     _num(_per_step(r)), f"{training_step_ms(t, _per_step(r)):.2f}"])
    return ["algo", *(p.replace("_", " ") for p in used), "updates / step", "training step"], rows


def comparison_sentences(results: list[ProfileResult]) -> list[str]:
    """One generated sentence per algorithm: measured FP/BP/total against the paper's Table II."""
    out = []
    for r in results:
        t = r.totals
        measured = f"FP {_num(r.fp)}, BP {_num(r.bp)}, total {_num(r.fp + r.bp)}"
        calls = (f" ({_num(t['fp_calls_per_critic_update'])} target-critic call(s), "
                 f"{_num(t['bp_calls_per_critic_update'])} critic backward call(s))")
        if r.paper is None:
            out.append(f"`{r.algo}`: measured {measured}{calls}; not in the paper's Table II.")
            continue
        verdict = "matches" if (r.fp, r.bp) == tuple(float(v) for v in r.paper) else "differs from"
        out.append(f"`{r.algo}`: measured {measured}{calls}; {verdict} the paper's "
                   f"{r.paper[0]}/{r.paper[1]}/{sum(r.paper)}.")
    return out


def crossover_sentences(results: list[ProfileResult]) -> list[str]:
    """The paper's reading of Table II ('MMDDPG(n) costs more than TD3 only when n ≥ 4', counting FP
    and BP as equally expensive) checked against measured FLOPs, when ddpg, td3 and an MMDDPG(n-avg)
    with n ≥ 2 were profiled. An extra backup costs what DDPG's target costs (μ′ and Q′ on B more rows)."""
    by_id = {r.algo: r for r in results}
    ddpg, td3 = by_id.get("ddpg"), by_id.get("td3")
    mixes = [r for r in results if r.algo.startswith("mmddpg-") and r.algo.endswith("-avg")]
    if ddpg is None or td3 is None or not mixes:
        return []
    mm = max(mixes, key=lambda r: int(r.algo.split("-")[1]))
    n = int(mm.algo.split("-")[1])
    if n < 2:
        return []

    def critic(r):
        return r.totals["flops_critic_fwd"] + r.totals["flops_critic_bwd"]

    out = []
    for label, cost in (("critic update", critic), ("whole update (TD3 updates its actor every other step)",
                                                     lambda r: r.totals["flops_per_update"])):
        extra = (cost(mm) - cost(ddpg)) / (n - 1)
        first = int((cost(td3) - cost(ddpg)) / extra) + 2 if extra > 0 else None
        out.append(f"By FLOPs per {label}: each backup beyond the first adds {extra / 1e6:.1f} M to DDPG's "
                   f"{cost(ddpg) / 1e6:.1f} M, TD3 costs {cost(td3) / 1e6:.1f} M, so MMDDPG(n) costs more than "
                   f"TD3 from n = {first} on (the paper, counting FP = BP: from n = 4).")
    ms = {r.algo: r.totals["ms_per_update"] for r in (ddpg, td3, mm)}
    out.append(f"Measured time per update: {mm.algo} {ms[mm.algo]:.2f} ms, td3 {ms['td3']:.2f} ms, "
               f"ddpg {ms['ddpg']:.2f} ms ({mm.algo} / td3 = {ms[mm.algo] / ms['td3']:.2f}×).")
    return out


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
