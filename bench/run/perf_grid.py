"""The grid case of ``bench perf`` (issue 10, target 4): the same runs on the local executor with 1 and
with 2 workers. It lives in the run layer because it drives :class:`~bench.run.executors.LocalExecutor`;
:func:`bench.measure.perf.run_perf` is handed :func:`grid_steps_per_s` by the CLI."""

from __future__ import annotations

import dataclasses
import tempfile
import time


def grid_steps_per_s(workers: int, env_id: str, runs: int, steps: int, warmup: int) -> float:
    """Env steps/s of ``runs`` DDPG runs (seeds 0..runs-1) on the local executor with ``workers``."""
    from algorithms.registry import parse
    from bench.run.executors import LocalExecutor, start_forkserver
    from bench.run.grid import make_grid
    from bench.run.storage import Store

    cfg = dataclasses.replace(parse("ddpg").config(), total_steps=warmup + steps, start_steps=warmup,
                              update_after=warmup, update_every=1, eval_every=warmup + steps, eval_episodes=1,
                              instrument_every=0).validate()
    with tempfile.TemporaryDirectory() as tmp:
        db = f"sqlite:///{tmp}/perf.db"
        specs = make_grid([("ddpg", cfg)], [env_id], list(range(runs)))
        store = Store(db)
        for s in specs:
            store.upsert_run(s.run_id, algo=s.algo, env=s.env, seed=s.seed, config=s.config,
                             total_steps=s.config["total_steps"])
        start_forkserver(warm=True)  # its imports once per process, outside every timing
        t = time.perf_counter()
        statuses = LocalExecutor(workers).run(specs, db, tmp, on_event=lambda ev: None)
        wall = time.perf_counter() - t
    if set(statuses.values()) != {"done"}:
        raise RuntimeError(f"grid runs did not finish: {statuses}")
    return runs * (warmup + steps) / wall
