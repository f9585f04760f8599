"""``bench perf``: training throughput against Stable-Baselines3, side by side (issue 10).

Every measurement runs in a fresh process with one torch thread (``OMP_NUM_THREADS=1``,
``torch.set_num_threads(1)``); SB3's side is :mod:`bench.measure.perf_sb3`, overbench's side and the
limit measurements are :func:`child` here. Jobs are interleaved — repetition r runs every job once
before repetition r + 1 — and each case reports the median over repetitions, so a neighbour that
loads the machine for a while slows both sides of a ratio alike.

Cases (each one ratio against its baseline; ``met`` = ratio ≥ target, memory and cost: ≤ target)::

    <algo> / <algo>@update_every=1   env steps/s after the random start phase, vs SB3 (target 2.0;
                                     mmddpg-8-avg 1.2; mddpg-8 and mmddpg-8-avg vs SB3 DDPG n_steps=8)
    ddpg update / td3 update         FLOP/s of learner.update on pre-drawn batches ÷ the single-core
                                     matmul peak measured in the same process (target 0.6)
    acting                           learner.explore calls/s ÷ 20 000/s (= 0.05 ms each; target 1.0)
    grid                             env steps/s of a local-executor grid with 2 workers ÷ 1 worker
                                     on the same runs (target 1.7)
    memory                           bytes of a 1e6-transition AntBulletEnv-v0 buffer ÷ the bytes of
                                     each obs, action, reward and flag once (target ≤ 1.1)
    mve cost / steve cost            time per training env step ÷ overbench ddpg's (targets ≤ 3, ≤ 4)
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time

THROUGHPUT = {  # overbench id -> (SB3 algo, SB3 n_steps, target)
    "ddpg": ("ddpg", 1, 2.0), "td3": ("td3", 1, 2.0), "sac": ("sac", 1, 2.0),
    "mddpg-8": ("ddpg", 8, 2.0), "mmddpg-8-avg": ("ddpg", 8, 1.2),
}
COST = {"mve": 3.0, "steve": 4.0}
"""Model-based expansion (issue 11): time per training env step ÷ overbench ddpg's, measured side by side
(env steps/s of ddpg ÷ of the case; met = ratio ≤ target). Model targets are on from the first update."""
GROUPS = ("limit", "grid", "memory")
ALL_CASES = (*THROUGHPUT, *COST, *GROUPS)
DEFAULT_ENV = "HalfCheetahBulletEnv-v0"


# -- children: one measurement per fresh process ---------------------------------------------------
def ours_steps_per_s(algo: str, env_id: str, steps: int, warmup: int, update_every: int | None = None,
                     seed: int = 0) -> float:
    """overbench's env steps/s over ``steps`` steps after ``warmup`` random ones (the preset's config,
    one update per env step, in blocks of ``update_every``; the final evaluation is not timed)."""
    import torch

    from algorithms.registry import parse
    from algorithms.trainer import Trainer

    torch.set_num_threads(1)
    cfg = parse(algo).config()
    if cfg.expansion != "none":  # the steady state's cost: model targets (and their rollouts) from the start
        cfg = dataclasses.replace(cfg, model_warmup=0)
    cfg = dataclasses.replace(cfg, total_steps=warmup + steps + 1, start_steps=warmup, update_after=warmup,
                              update_every=update_every or cfg.update_every, eval_every=10**9,
                              eval_episodes=1, seed=seed).validate()
    trainer = Trainer(cfg, env_id)
    marks: dict[int, float] = {}

    def clock(step, _ret):
        if step in (warmup, warmup + steps):
            marks[step] = time.perf_counter()

    try:
        trainer.train(on_progress=clock, progress_every=1)
    finally:
        trainer.close()
    return steps / (marks[warmup + steps] - marks[warmup])


def limit(algo: str, env_id: str, warmup: int, updates: int, seed: int = 0) -> dict:
    """Updates/s and FLOPs per update of ``learner.update`` on pre-drawn batches, acting calls/s, and
    the single-core matmul peak (best of a measurement before and one after)."""
    import numpy as np
    import torch

    from algorithms.registry import parse
    from algorithms.trainer import Trainer
    from bench.measure.compute import count_flops
    from bench.measure.profile import matmul_peak

    torch.set_num_threads(1)
    cfg = dataclasses.replace(parse(algo).config(), total_steps=warmup + 1, start_steps=warmup,
                              update_after=warmup, seed=seed).validate()
    trainer = Trainer(cfg, env_id)
    peak = matmul_peak()
    try:
        while trainer.step < warmup:
            trainer.env_step()
        learner, buf = trainer.learner, trainer.buffer
        batches = [buf.sample(cfg.batch_size, cfg.n, cfg.gamma) for _ in range(updates)]
        for b in batches[:20]:  # warm-up
            learner.update(b)
        fwd, bwd = count_flops(lambda: [learner.update(b) for b in batches[:2]])  # a whole TD3 delay cycle
        t = time.perf_counter()
        for b in batches:
            learner.update(b)
        update_s = (time.perf_counter() - t) / updates
        obs, rng = np.asarray(trainer.obs, dtype=np.float32), np.random.default_rng(0)
        for _ in range(200):
            learner.explore(obs, rng)
        t = time.perf_counter()
        for _ in range(2000):
            learner.explore(obs, rng)
        act_s = (time.perf_counter() - t) / 2000
        alone_s, products = matmuls_alone_s(lambda: [learner.update(b) for b in batches[:2]])
    finally:
        trainer.close()
    return {"updates_per_s": 1 / update_s, "flops_per_update": (fwd + bwd) / 2, "acts_per_s": 1 / act_s,
            "matmuls_alone_s": alone_s / 2, "products_per_update": products / 2, "peak": max(peak, matmul_peak())}


def matmuls_alone_s(fn) -> tuple[float, int]:
    """(seconds, count) of the matrix products ``fn()`` issues, replayed alone: every ``mm``/``bmm``/
    ``addmm``/``baddbmm`` call is recorded (shapes and strides of its operands) and then re-issued on
    fresh random tensors of the same layout, as one loop (best of 5). What the update would cost if
    everything around its products were free: the ceiling of the fraction of peak it can reach."""
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    aten = torch.ops.aten
    products = {aten.mm.default, aten.bmm.default, aten.addmm.default, aten.baddbmm.default}
    calls: list[tuple] = []

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in products:
                calls.append((func, [(a.shape, a.stride()) if isinstance(a, torch.Tensor) else a for a in args]))
            return func(*args, **(kwargs or {}))

    with Record():
        fn()
    gen = torch.Generator().manual_seed(0)

    def fresh(shape, stride):
        size = 1 + sum((n - 1) * st for n, st in zip(shape, stride))
        return torch.randn(size, generator=gen).as_strided(shape, stride)

    replay = [(f, [fresh(*a) if isinstance(a, tuple) else a for a in args]) for f, args in calls]
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        for f, args in replay:
            f(*args)
        best = min(best, time.perf_counter() - t)
    return best, len(calls)


def child(job: dict) -> dict:
    kind = job.pop("kind")
    if kind == "ours":
        return {"steps_per_s": ours_steps_per_s(**job)}
    return limit(**job)


def run_child(module: str, job: dict) -> dict:
    """Run one job in a fresh ``python -m module`` process with one thread; its JSON answer."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-m", module, json.dumps(job)], capture_output=True, text=True,
                         env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{module} {job}: exit {out.returncode}: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- in-process measurements --------------------------------------------------------------------
def buffer_nbytes(buf) -> int:
    """Bytes of every array a :class:`~algorithms.buffer.ReplayBuffer` holds."""
    import numpy as np

    return sum(v.nbytes for v in vars(buf).values() if isinstance(v, np.ndarray))


def memory_ratio(env_id: str = "AntBulletEnv-v0", capacity: int = 1_000_000) -> tuple[float, int, int]:
    """(buffer bytes ÷ ideal bytes, buffer bytes, ideal bytes) for ``capacity`` transitions of ``env_id``;
    ideal = each observation, action, reward (float32) and the two flags (1 byte each) stored once."""
    import numpy as np

    from algorithms.buffer import ReplayBuffer
    from suites import make_env

    env = make_env(env_id)
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    env.close()
    buf = ReplayBuffer(capacity, obs_dim, act_dim)  # np.zeros: the pages are only reserved
    ideal = capacity * (4 * obs_dim + 4 * act_dim + 4 + 2)
    return buffer_nbytes(buf) / ideal, buffer_nbytes(buf), ideal


# -- the benchmark ----------------------------------------------------------------------------------
@dataclasses.dataclass
class Case:
    case: str
    ours_steps_per_s: float | None
    baseline: str
    baseline_steps_per_s: float | None
    ratio: float
    target: float
    lower_is_better: bool = False

    @property
    def met(self) -> bool:
        return self.ratio <= self.target if self.lower_is_better else self.ratio >= self.target

    def to_json(self) -> dict:
        keys = ("case", "ours_steps_per_s", "baseline", "baseline_steps_per_s", "ratio", "target")
        return {**{k: getattr(self, k) for k in keys}, "met": self.met}


def run_perf(cases: list[str], env_id: str, steps: int, reps: int, warmup: int,
             log=lambda msg: None, grid=None) -> tuple[list[Case], float]:
    """Measure ``cases`` (names of :data:`ALL_CASES`); returns (rows, matmul peak FLOP/s).

    ``grid(workers, env_id, runs, steps, warmup) -> env steps/s`` measures the grid case; it lives
    in the run layer (:func:`bench.run.perf_grid.grid_steps_per_s`), which this layer may not import.
    """
    if "grid" in cases and grid is None:
        raise ValueError("the grid case needs a grid measurement (bench.run.perf_grid.grid_steps_per_s)")
    jobs: dict[str, tuple[str, dict]] = {}
    for algo in (c for c in cases if c in THROUGHPUT):
        sb3, n_steps, _ = THROUGHPUT[algo]
        jobs[f"sb3 {sb3} n_steps={n_steps}"] = ("bench.measure.perf_sb3", {
            "algo": sb3, "env_id": env_id, "steps": steps, "warmup": warmup, "n_steps": n_steps})
        for ue in (None, 1):
            jobs[f"{algo}@{ue}"] = ("bench.measure.perf", {"kind": "ours", "algo": algo, "env_id": env_id,
                                                           "steps": steps, "warmup": warmup, "update_every": ue})
    for algo in (c for c in cases if c in COST):
        for name in ("ddpg", algo):
            jobs.setdefault(f"{name}@None", ("bench.measure.perf", {
                "kind": "ours", "algo": name, "env_id": env_id, "steps": steps, "warmup": warmup, "update_every": None}))
    if "limit" in cases:
        for algo in ("ddpg", "td3"):
            jobs[f"limit {algo}"] = ("bench.measure.perf", {"kind": "limit", "algo": algo, "env_id": env_id,
                                                            "warmup": warmup, "updates": max(steps // 4, 50)})
    results: dict[str, list] = {name: [] for name in jobs}
    grid_rates: dict[int, list[float]] = {1: [], 2: []}
    for rep in range(reps):
        for name, (module, job) in jobs.items():
            results[name].append(run_child(module, dict(job)))
            log(f"rep {rep + 1}/{reps} {name}: {results[name][-1]}")
        if "grid" in cases:
            for workers in (1, 2):
                grid_rates[workers].append(grid(workers, env_id, 4, steps, warmup))
                log(f"rep {rep + 1}/{reps} grid {workers} worker(s): {grid_rates[workers][-1]:.1f} steps/s")

    def med(name, key):
        return statistics.median(r[key] for r in results[name])

    rows: list[Case] = []
    peak = max((r["peak"] for name in results if name.startswith("limit") for r in results[name]), default=0.0)
    for algo in (c for c in cases if c in THROUGHPUT):
        sb3, n_steps, target = THROUGHPUT[algo]
        base_name = f"sb3 {sb3} n_steps={n_steps}"
        base = med(base_name, "steps_per_s")
        label = f"SB3 {sb3.upper()}" + (f" n_steps={n_steps}" if n_steps > 1 else "")
        for ue, suffix in ((None, ""), (1, "@update_every=1")):
            ours = med(f"{algo}@{ue}", "steps_per_s")
            rows.append(Case(algo + suffix, ours, label, base, ours / base, target))
    for algo in (c for c in cases if c in COST):
        ours, ddpg = med(f"{algo}@None", "steps_per_s"), med("ddpg@None", "steps_per_s")
        rows.append(Case(f"{algo} cost", ours, "overbench DDPG", ddpg, ddpg / ours, COST[algo], lower_is_better=True))
    if "limit" in cases:
        for algo in ("ddpg", "td3"):
            ups = med(f"limit {algo}", "updates_per_s")
            flops = med(f"limit {algo}", "flops_per_update")
            rows.append(Case(f"{algo} update", ups, "matmul peak", peak / flops, ups * flops / peak, 0.6))
            alone = 1 / med(f"limit {algo}", "matmuls_alone_s")  # the ceiling: its products and nothing else
            rows.append(Case(f"{algo} update, its products alone", alone, "matmul peak", peak / flops,
                             alone * flops / peak, 0.6))
        acts = med("limit ddpg", "acts_per_s")
        rows.append(Case("acting", acts, "0.05 ms per action", 20_000.0, acts / 20_000.0, 1.0))
    if "grid" in cases:
        one, two = statistics.median(grid_rates[1]), statistics.median(grid_rates[2])
        rows.append(Case("grid 2 workers", two, "1 worker", one, two / one, 1.7))
    if "memory" in cases:
        ratio, _, _ = memory_ratio()
        rows.append(Case("memory", None, "each field once", None, ratio, 1.1, lower_is_better=True))
    return rows, peak


# -- output -----------------------------------------------------------------------------------------
HEAD = ["case", "ours", "baseline", "baseline value", "ratio", "target", "met"]


def _value(x: float | None) -> str:
    return "—" if x is None else f"{x:,.1f} /s"


def table_rows(rows: list[Case]) -> list[list[str]]:
    return [[r.case, _value(r.ours_steps_per_s), r.baseline, _value(r.baseline_steps_per_s), f"{r.ratio:.2f}",
             ("≤ " if r.lower_is_better else "≥ ") + f"{r.target:g}", "yes" if r.met else "**no**"] for r in rows]


def print_table(rows: list[Case], console, peak: float) -> None:
    from rich.table import Table

    t = Table(title=f"bench perf (matmul peak {peak / 1e9:.1f} GFLOP/s, 1 thread)", title_justify="left")
    for i, h in enumerate(HEAD):
        t.add_column(h, justify="left" if i in (0, 2) else "right", no_wrap=True)
    for row in table_rows(rows):
        t.add_row(*(c.replace("**", "") for c in row))
    console.print(t)


def render_markdown(rows: list[Case], *, command: str, env_id: str, steps: int, reps: int, warmup: int,
                    peak: float, wall_s: float, versions: dict[str, str],
                    loads: tuple[float, float] | None = None) -> str:
    from datetime import datetime, timezone

    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = table_rows(rows)
    table = ["| " + " | ".join(HEAD) + " |", "|" + "|".join("---" for _ in HEAD) + "|"]
    table += ["| " + " | ".join(r) + " |" for r in lines]
    vers = ", ".join(f"{k} {v}" for k, v in versions.items() if k != "machine")
    return "\n".join([
        "# Training throughput: overbench against Stable-Baselines3", "",
        (f"Generated by `{command}` on {versions.get('machine', '?')} on {stamp}; the command took "
        f"{wall_s / 60:.1f} min. Versions: {vers}."), "",
        (f"Env `{env_id}`; every measurement is a fresh process with 1 torch thread; {warmup} random-action "
        f"steps fill the buffer, then {steps} timed env steps with one gradient update each (overbench at its "
        "default `update_every` = 50 and at 1; SB3 `train_freq=1, gradient_steps=1`). "
        f"{reps} interleaved repetitions (every job once per repetition), median shown. "
        + (f"Single-core float32 matmul peak measured in the limit processes: **{peak / 1e9:.1f} GFLOP/s**."
           if peak else "No limit case in this run, so no matmul peak was measured.")), "",
        *table, "",
        ("Aligned hyperparameters (SB3 set explicitly, see `bench/measure/perf_sb3.py`): MLPs 300-300, batch "
        "100, Adam 1e-3 (SAC 3e-4, entropy coefficient learned with the same step size, target entropy −dim A), "
        "γ 0.99, τ 0.005, Gaussian action noise 0.1, TD3 target noise 0.2 / clip 0.5 / policy delay 2, "
        "1e6 replay, n-step cases with SB3's `n_steps=8` (`NStepReplayBuffer`). overbench runs its presets "
        "unchanged (including its diagnostic backups every 1000 updates)."), "",
        ("*ddpg/td3 update*: `learner.update` on pre-drawn batches, FLOPs from `torch.utils.flop_counter` "
        "(matmul-class ops), ratio = achieved FLOP/s ÷ matmul peak; *its products alone*: the same update's "
        "matrix products (recorded shapes and strides) replayed back to back on fresh tensors, the fraction of "
        "peak the update could reach if everything around its products were free. *acting*: `learner.explore` on one "
        "observation, ratio = calls/s ÷ 20 000/s (≥ 1 means ≤ 0.05 ms). *grid*: 4 DDPG runs "
        f"({warmup} random + {steps} update steps and one evaluation episode each, a process per run) "
        "on the local executor, 2 workers ÷ 1 worker. *memory*: bytes of every array of a 1e6-transition "
        "`AntBulletEnv-v0` buffer ÷ 1e6 × (obs + action + reward as float32 + 2 one-byte flags). "
        "*mve/steve cost*: time per training env step (acting, model training, imagined rollouts, critic and "
        "actor updates) ÷ overbench DDPG's, both at the presets' defaults with model targets from the first "
        "update (ratio ≤ target is met)."), "",
        ("The machine is shared with other work: absolute rates move by ±20 % between invocations; the "
        "ratios are measured side by side."
         + ("" if loads is None else f" 1-minute load average of the machine ({os.cpu_count()} cores) when the "
            f"command started: {loads[0]:.1f}, when it ended: {loads[1]:.1f}.")), ""])


if __name__ == "__main__":
    print(json.dumps(child(json.loads(sys.argv[1]))))
