"""``bench perf``: training throughput against a peer library (SB3 or SBX), side by side (issue 10).

Every measurement runs in a fresh process with one thread (``OMP_NUM_THREADS=1``, ``torch.set_num_threads(1)``;
SBX: JAX on the CPU with one XLA thread); SB3's side is :mod:`bench.measure.perf_sb3`, SBX's
:mod:`bench.measure.perf_sbx` (in its own virtual environment), overbench's side and the limit measurements
are :func:`child` here. Jobs are interleaved — repetition r runs every job once before repetition r + 1 — and
each case reports the median over repetitions, so a neighbour that loads the machine for a while slows both
sides of a ratio alike.

Cases (each one ratio against its baseline; ``met`` = ratio ≥ target, memory, cost and campaign: ≤ target)::

    <algo> / <algo>@update_every=1   env steps/s after the random start phase, vs the peer (:data:`PEERS`:
                                     SB3 at train_freq 1 for both rows, target 2.0, mmddpg-8-avg 1.2;
                                     SBX at train_freq = update_every, 50 and 1, JIT warm-up untimed,
                                     target 1.5 (1.3 at update_every=1), mmddpg-8-avg 1.0 (0.9); n-step cases
                                     vs the peer's DDPG n_steps=8)
    ddpg update / td3 update         FLOP/s of learner.update on pre-drawn batches ÷ the single-core
                                     matmul peak measured in the same process (target 0.6)
    acting                           learner.explore calls/s ÷ 20 000/s (= 0.05 ms each; target 1.0)
    grid                             env steps/s of a local-executor grid with 2 workers ÷ 1 worker
                                     on the same runs (target 1.7)
    memory                           bytes of a 1e6-transition AntBulletEnv-v0 buffer ÷ the bytes of
                                     each obs, action, reward and flag once (target ≤ 1.1)
    mve cost / steve cost            time per training env step ÷ overbench ddpg's (targets ≤ 3, ≤ 4)
    campaign                         one campaign-shaped run (:mod:`bench.run.perf_campaign`): the share of
                                     its wall time outside updates, env steps and evaluation episodes (≤ 0.05)
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import subprocess
import sys
import time


@dataclasses.dataclass(frozen=True)
class Peer:
    """One throughput case against a peer library: overbench runs ``ours``, the peer ``algo`` with ``n_steps``."""

    ours: str
    algo: str
    n_steps: int
    target: float
    target_every_step: float | None = None
    """The target of the ``@update_every=1`` row, where it differs (SBX: 1.3 against 1.5)."""


PEERS: dict[str, dict[str, Peer]] = {
    "sb3": {"ddpg": Peer("ddpg", "ddpg", 1, 2.0), "td3": Peer("td3", "td3", 1, 2.0), "sac": Peer("sac", "sac", 1, 2.0),
            "mddpg-8": Peer("mddpg-8", "ddpg", 8, 2.0), "mmddpg-8-avg": Peer("mmddpg-8-avg", "ddpg", 8, 1.2)},
    # SBX's TQC has two critics (fixed in its code): overbench's side runs its TQC with two as well
    "sbx": {"ddpg": Peer("ddpg", "ddpg", 1, 1.5, 1.3), "td3": Peer("td3", "td3", 1, 1.5, 1.3),
            "sac": Peer("sac", "sac", 1, 1.5, 1.3), "tqc": Peer("tqc+critics=2", "tqc", 1, 1.5, 1.3),
            "mddpg-8": Peer("mddpg-8", "ddpg", 8, 1.5, 1.3), "mmddpg-8-avg": Peer("mmddpg-8-avg", "ddpg", 8, 1.0, 0.9)},
}
"""``--against`` → case → :class:`Peer`. SB3 is timed at ``train_freq=1`` only (its updates cost the same in
any block size); SBX at ``train_freq`` = overbench's ``update_every`` (50, then 1), since SBX runs a block of
updates as one compiled loop."""
PEER_NAMES = {"sb3": "Stable-Baselines3", "sbx": "SBX (Stable Baselines Jax)"}
COST = {"mve": 3.0, "steve": 4.0}
"""Model-based expansion (issue 11): time per training env step ÷ overbench ddpg's, measured side by side
(env steps/s of ddpg ÷ of the case; met = ratio ≤ target). Model targets are on from the first update."""
CAMPAIGN_TARGET = 0.05
"""Everything besides updates, env steps and evaluation episodes: at most this share of a campaign run's wall."""
GROUPS = ("limit", "grid", "memory", "campaign")
ALL_CASES = tuple(dict.fromkeys(c for peer in PEERS.values() for c in peer)) + (*COST, *GROUPS)
DEFAULT_ENV = "HalfCheetahBulletEnv-v0"
SBX_MODULE = "bench.measure.perf_sbx"


def cases_for(against: str) -> tuple[str, ...]:
    """The cases ``--against`` accepts: its peer's throughput cases and every case without a peer."""
    return (*PEERS[against], *COST, *GROUPS)


# -- children: one measurement per fresh process ---------------------------------------------------
def ours_steps_per_s(algo: str, env_id: str, steps: int, warmup: int, update_every: int | None = None,
                     seed: int = 0) -> dict:
    """``{"steps_per_s", "cores"}``: overbench's env steps/s over ``steps`` steps after ``warmup`` random ones
    (the preset's config, one update per env step, in blocks of ``update_every``; the final evaluation is not
    timed) and this process's CPU time ÷ wall time over them (as the peers' children report it)."""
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
    marks: dict[int, tuple[float, float]] = {}

    def clock(step, _ret):
        if step in (warmup, warmup + steps):
            marks[step] = (time.perf_counter(), time.process_time())

    try:
        trainer.train(on_progress=clock, progress_every=1)
    finally:
        trainer.close()
    (w0, c0), (w1, c1) = marks[warmup], marks[warmup + steps]
    return {"steps_per_s": steps / (w1 - w0), "cores": (c1 - c0) / (w1 - w0)}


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
        return ours_steps_per_s(**job)
    return limit(**job)


def pin_to_one_core():
    """A ``preexec_fn`` that pins the child to one core (the lowest this process may use): every throughput job,
    ours and the peers', runs on that core alone, so a peer's extra threads (XLA's) cannot borrow another."""
    core = min(os.sched_getaffinity(0))
    return lambda: os.sched_setaffinity(0, {core})


def run_child(module: str, job: dict) -> dict:
    """Run one job in a fresh ``python -m module`` process with one thread, pinned to one core; its JSON answer."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-m", module, json.dumps(job)], capture_output=True, text=True,
                         env=env, check=False, preexec_fn=pin_to_one_core())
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
    detail: dict | None = None
    """The campaign case's breakdown (seconds per part, :mod:`bench.run.perf_campaign`)."""

    @property
    def met(self) -> bool:
        return self.ratio <= self.target if self.lower_is_better else self.ratio >= self.target

    def to_json(self) -> dict:
        keys = ("case", "ours_steps_per_s", "baseline", "baseline_steps_per_s", "ratio", "target")
        out = {**{k: getattr(self, k) for k in keys}, "met": self.met}
        return out if self.detail is None else {**out, "breakdown": self.detail}


@dataclasses.dataclass(frozen=True)
class Pair:
    """One throughput row: overbench's job ``ours`` against the peer's job ``base`` (names in the job table)."""

    case: str
    ours: str
    base: str
    label: str
    target: float


def peer_jobs(against: str, cases: list[str], env_id: str, steps: int,
              warmup: int) -> tuple[dict[str, tuple[str, dict]], list[Pair]]:
    """The throughput jobs of ``cases`` against ``against`` (name → (module, job)) and the rows they pair into.

    Every case gives two rows: overbench at its preset's ``update_every`` and at 1. SB3's side is one job at
    ``train_freq=1`` for both; SBX's side runs at the same ``train_freq`` as the overbench row."""
    from algorithms.registry import parse

    jobs: dict[str, tuple[str, dict]] = {}
    pairs: list[Pair] = []
    for case in (c for c in cases if c in PEERS[against]):
        p = PEERS[against][case]
        hp = None
        for ue, suffix in ((None, ""), (1, "@update_every=1")):
            peer_ue = 1 if against == "sb3" else (ue or parse(p.ours).config().update_every)
            base = f"{against} {p.algo} n_steps={p.n_steps} train_freq={peer_ue}"
            label = (f"{against.upper()} {p.algo.upper()}" + (f" train_freq={peer_ue}" if against == "sbx" else "")
                     + (f" n_steps={p.n_steps}" if p.n_steps > 1 else ""))
            job = {"algo": p.algo, "env_id": env_id, "steps": steps, "warmup": warmup, "n_steps": p.n_steps}
            if against == "sb3":
                jobs[base] = ("bench.measure.perf_sb3", job)
            else:
                from bench.measure.perf_sbx import preset_hparams

                hp = hp or preset_hparams(p.ours)
                jobs[base] = (SBX_MODULE, {**job, "update_every": peer_ue, "hp": hp})
            ours = f"{p.ours}@{ue}"
            jobs[ours] = ("bench.measure.perf", {"kind": "ours", "algo": p.ours, "env_id": env_id, "steps": steps,
                                                 "warmup": warmup, "update_every": ue})
            target = p.target if ue is None or p.target_every_step is None else p.target_every_step
            pairs.append(Pair(p.ours + suffix, ours, base, label, target))
    return jobs, pairs


def run_perf(cases: list[str], env_id: str, steps: int, reps: int, warmup: int,
             log=lambda msg: None, grid=None, against: str = "sb3", sbx_python=None,
             campaign=None) -> tuple[list[Case], float]:
    """Measure ``cases`` (names of :func:`cases_for` ``against``); returns (rows, matmul peak FLOP/s).

    ``grid(workers, env_id, runs, steps, warmup) -> env steps/s`` measures the grid case and
    ``campaign(env_id, steps) -> breakdown`` the campaign case; they live in the run layer
    (:func:`bench.run.perf_grid.grid_steps_per_s`, :func:`bench.run.perf_campaign.campaign_case`), which this
    layer may not import. ``sbx_python``: the SBX environment's interpreter (:func:`~bench.measure.perf_sbx.ensure_venv`).
    """
    if "grid" in cases and grid is None:
        raise ValueError("the grid case needs a grid measurement (bench.run.perf_grid.grid_steps_per_s)")
    if "campaign" in cases and campaign is None:
        raise ValueError("the campaign case needs a campaign measurement (bench.run.perf_campaign.campaign_case)")
    jobs, pairs = peer_jobs(against, cases, env_id, steps, warmup)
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
    campaigns: list[dict] = []
    for rep in range(reps):
        for name, (module, job) in jobs.items():
            if module == SBX_MODULE:
                from bench.measure.perf_sbx import run_sbx_child

                results[name].append(run_sbx_child(sbx_python, dict(job)))
            else:
                results[name].append(run_child(module, dict(job)))
            log(f"rep {rep + 1}/{reps} {name}: {results[name][-1]}")
        if "grid" in cases:
            for workers in (1, 2):
                grid_rates[workers].append(grid(workers, env_id, 4, steps, warmup))
                log(f"rep {rep + 1}/{reps} grid {workers} worker(s): {grid_rates[workers][-1]:.1f} steps/s")
        if "campaign" in cases:
            campaigns.append(campaign(env_id, steps))
            log(f"rep {rep + 1}/{reps} campaign: {campaigns[-1]}")

    def med(name, key):
        return statistics.median(r[key] for r in results[name])

    rows: list[Case] = []
    peak = max((r["peak"] for name in results if name.startswith("limit") for r in results[name]), default=0.0)
    for pair in pairs:
        base, ours = med(pair.base, "steps_per_s"), med(pair.ours, "steps_per_s")
        rows.append(Case(pair.case, ours, pair.label, base, ours / base, pair.target))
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
    if "campaign" in cases:
        rows.append(campaign_row(campaigns))
    return rows, peak


def campaign_row(breakdowns: list[dict]) -> Case:
    """The campaign case's row: the repetition with the median share of everything else (its whole breakdown
    kept in ``detail``, so its parts still sum to its own wall time)."""
    ranked = sorted(breakdowns, key=lambda b: b["everything_else"] / b["wall"])
    b = ranked[(len(ranked) - 1) // 2]
    return Case(f"campaign {b['algo']} {b['steps']:,} steps: everything else", None, "wall time", None,
                b["everything_else"] / b["wall"], CAMPAIGN_TARGET, lower_is_better=True, detail=b)


if __name__ == "__main__":
    print(json.dumps(child(json.loads(sys.argv[1]))))
