"""The tables and generated sentences of ``bench profile`` (``results/profile.md`` and the terminal), built
from :class:`~bench.measure.profile_result.ProfileResult` rows: Table II measured against the paper, every
propagation, FLOPs and time per update, the phase breakdown.

(Importing this module does not import torch, so ``bench --help`` stays fast.)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench.measure.profile_result import PHASE_COLUMNS, all_calls_per_update, training_step_ms

if TYPE_CHECKING:
    from bench.measure.profile_result import ProfileResult


def _num(x: float) -> str:
    return f"{x:g}" if abs(x - round(x)) > 1e-9 else str(round(x))


def _flops(x: float) -> str:
    return f"{x / 1e6:.1f} M" if x else "—"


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
