"""``bench perf``'s output: the table on the terminal and ``perf.md`` (rows from :func:`bench.measure.perf.run_perf`)."""

from __future__ import annotations

import os

from bench.measure.perf import PEER_NAMES, Case
from bench.measure.perf_sbx import JIT_STEPS

HEAD = ["case", "ours", "baseline", "baseline value", "ratio", "target", "met"]
CAMPAIGN_HEAD = ["part", "seconds", "% of wall"]
CAMPAIGN_PARTS = (("updates", "updates"), ("env_steps", "env steps + actions"),
                  ("evaluation", "evaluation episodes (their env steps + actions)"),
                  ("everything_else", "everything else"), ("instruments", "  instruments"),
                  ("instruments_in_env_steps", "    in env steps (on_step)"),
                  ("instruments_in_updates", "    in updates (on_update, diagnostic backups)"),
                  ("instruments_at_evaluations", "    at evaluations (on_eval)"),
                  ("instruments_flop_counter", "    FLOP counter's sampled calls"),
                  ("checkpoints", "  checkpoints"), ("db", "  database reads and writes"),
                  ("progress", "  progress events"), ("setup", "  setup (envs, learner, buffer)"),
                  ("unattributed", "  unattributed"), ("wall", "wall time"))
"""The campaign breakdown's rows: (key of the breakdown, label); indented ones itemise everything else (and
the instruments)."""

ALIGNED = {
    "sb3": ("Aligned hyperparameters (SB3 set explicitly, see `bench/measure/perf_sb3.py`): MLPs 300-300, batch "
            "100, Adam 1e-3 (SAC 3e-4, entropy coefficient learned with the same step size, target entropy −dim A), "
            "γ 0.99, τ 0.005, Gaussian action noise 0.1, TD3 target noise 0.2 / clip 0.5 / policy delay 2, "
            "1e6 replay, n-step cases with SB3's `n_steps=8` (`NStepReplayBuffer`). overbench runs its presets "
            "unchanged (including its diagnostic backups every 1000 updates)."),
    "sbx": ("Aligned hyperparameters (SBX's constructor arguments mapped from overbench's presets, see "
            "`bench/measure/perf_sbx.py`): MLPs 300-300, batch 100, Adam 1e-3 (SAC and TQC 3e-4; SBX's entropy "
            "coefficient learned with the actor's step size from 0.2 towards −dim A), γ 0.99, τ 0.005, Gaussian "
            "action noise 0.1, TD3 target noise 0.2 / clip 0.5 / policy delay 2, TQC 25 quantiles per critic with "
            "the top 2 per critic dropped, 1e6 replay, n-step cases with `n_steps=8`, `train_freq` = "
            "`gradient_steps` = overbench's `update_every`. SBX's TQC has two critics (fixed in its code), so the "
            "overbench side of that case is `tqc+critics=2`. SBX runs in its own virtual environment with JAX on "
            f"the CPU and one XLA thread; the first {JIT_STEPS} steps after the warm-up (JIT compilation) are not "
            "timed. "
            "overbench runs its presets unchanged (including its diagnostic backups every 1000 updates)."),
}
CASE_NOTES = (
    "*ddpg/td3 update*: `learner.update` on pre-drawn batches, FLOPs from `torch.utils.flop_counter` "
    "(matmul-class ops), ratio = achieved FLOP/s ÷ matmul peak; *its products alone*: the same update's "
    "matrix products (recorded shapes and strides) replayed back to back on fresh tensors, the fraction of "
    "peak the update could reach if everything around its products were free. *acting*: `learner.explore` on one "
    "observation, ratio = calls/s ÷ 20 000/s (≥ 1 means ≤ 0.05 ms). *grid*: 4 DDPG runs "
    "({warmup} random + {steps} update steps and one evaluation episode each, a process per run) "
    "on the local executor, 2 workers ÷ 1 worker. *memory*: bytes of every array of a 1e6-transition "
    "`AntBulletEnv-v0` buffer ÷ 1e6 × (obs + action + reward as float32 + 2 one-byte flags). "
    "*mve/steve cost*: time per training env step (acting, model training, imagined rollouts, critic and "
    "actor updates) ÷ overbench DDPG's, both at the presets' defaults with model targets from the first "
    "update (ratio ≤ target is met). *campaign*: one run of the campaign's shape (the `bench run` below) executed "
    "by the campaign's own worker code, with its instruments, evaluations, checkpoints, database writes and progress "
    "events; ratio = the share of its wall time outside updates, env steps and the evaluation episodes' own steps.")


def _value(x: float | None) -> str:
    return "—" if x is None else f"{x:,.1f} /s"


def table_rows(rows: list[Case]) -> list[list[str]]:
    return [[r.case, _value(r.ours_steps_per_s), r.baseline, _value(r.baseline_steps_per_s),
             f"{r.ratio:.3f}" if r.detail else f"{r.ratio:.2f}",
             ("≤ " if r.lower_is_better else "≥ ") + f"{r.target:g}", "yes" if r.met else "**no**"] for r in rows]


def campaign_rows(breakdown: dict) -> list[list[str]]:
    """[label, seconds, % of wall] per part of a campaign breakdown (:data:`CAMPAIGN_PARTS`)."""
    wall = breakdown["wall"]
    return [[label, f"{breakdown[key]:.2f}", f"{100 * breakdown[key] / wall:.1f}"] for key, label in CAMPAIGN_PARTS
            if key in breakdown]


def print_table(rows: list[Case], console, peak: float) -> None:
    from rich.table import Table

    title = f"bench perf (matmul peak {peak / 1e9:.1f} GFLOP/s, 1 thread)" if peak else "bench perf (1 thread)"
    t = Table(title=title, title_justify="left")
    for i, h in enumerate(HEAD):
        t.add_column(h, justify="left" if i in (0, 2) else "right", no_wrap=True)
    for row in table_rows(rows):
        t.add_row(*(c.replace("**", "") for c in row))
    console.print(t)
    for r in (r for r in rows if r.detail):
        c = Table(title=f"where the wall time of the {r.case.split(':')[0]} run goes", title_justify="left")
        for i, h in enumerate(CAMPAIGN_HEAD):
            c.add_column(h, justify="left" if i == 0 else "right", no_wrap=True)
        for row in campaign_rows(r.detail):
            c.add_row(*row)
        console.print(c)


def _md_table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|",
            *("| " + " | ".join(r) + " |" for r in rows)]


def render_markdown(rows: list[Case], *, command: str, env_id: str, steps: int, reps: int, warmup: int,
                    peak: float, wall_s: float, versions: dict[str, str],
                    loads: tuple[float, float] | None = None, against: str = "sb3") -> str:
    from datetime import datetime, timezone

    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    vers = ", ".join(f"{k} {v}" for k, v in versions.items() if k != "machine")
    peer_rule = ("SB3 `train_freq=1, gradient_steps=1`" if against == "sb3"
                 else "SBX `train_freq` = `gradient_steps` = overbench's `update_every` of the row")
    campaign = [line for r in rows if r.detail for line in (
        "", (f"Where the wall time of the campaign-shaped run goes (`{r.detail['command']}`, executed as the campaign "
             "executes it; the repetition with the median share):"), "",
        *_md_table(CAMPAIGN_HEAD, campaign_rows(r.detail)))]
    return "\n".join([
        f"# Training throughput: overbench against {PEER_NAMES[against]}", "",
        (f"Generated by `{command}` on {versions.get('machine', '?')} on {stamp}; the command took "
         f"{wall_s / 60:.1f} min. Versions: {vers}."), "",
        (f"Env `{env_id}`; every measurement is a fresh process with 1 thread; {warmup} random-action "
         f"steps fill the buffer, then {steps} timed env steps with one gradient update each (overbench at its "
         f"default `update_every` = 50 and at 1; {peer_rule}). "
         f"{reps} interleaved repetitions (every job once per repetition), median shown. "
         + (f"Single-core float32 matmul peak measured in the limit processes: **{peak / 1e9:.1f} GFLOP/s**."
            if peak else "No limit case in this run, so no matmul peak was measured.")), "",
        *_md_table(HEAD, table_rows(rows)), *campaign, "",
        ALIGNED[against], "",
        CASE_NOTES.format(warmup=warmup, steps=steps), "",
        ("The machine is shared with other work: absolute rates move by ±20 % between invocations; the "
         "ratios are measured side by side."
         + ("" if loads is None else f" 1-minute load average of the machine ({os.cpu_count()} cores) when the "
            f"command started: {loads[0]:.1f}, when it ended: {loads[1]:.1f}.")), ""])
