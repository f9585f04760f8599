"""The campaign case of ``bench perf``: where the wall time of one campaign-shaped run goes.

One run of the committed campaign's shape (the Makefile's protocol of its core part, ``CAMPAIGN_SET_a``, and
``CAMPAIGN_EVAL``: :data:`CAMPAIGN_SET`, :data:`CAMPAIGN_EVAL`; DDPG; ``--steps`` env steps) is executed by the campaign's own code,
:func:`bench.run.worker.execute` — instruments, evaluations, checkpoints, database writes and progress events
as in ``make campaign`` — on a temporary SQLite database, in a fresh process whose imports are done before
the clock starts (as in the campaign's forkserver). Its wall time is split into

    updates       the trainer's update blocks (window sampling, learner updates, the block's own loop)
    env steps     the trainer's env steps (action selection, ``env.step``, the buffer insert)
    evaluation    the evaluation episodes' own steps and actions (``Trainer.evaluate``)
    everything else = wall − the three above, itemised as
        instruments   the hooks' ``on_step``/``on_update``/``on_eval``/``on_diagnose``, the diagnostic
                      backups (``Trainer.diagnose``) and the FLOP counter's sampled calls (also given apart:
                      ``instruments_in_env_steps``, ``_in_updates``, ``_at_evaluations``, ``_flop_counter``)
        checkpoints   ``save_checkpoint`` and the ``state_dict`` calls that fill it
        db            every read and write of the run database from the run's thread (``Store``)
        progress      the events sent to the live view
        setup         building the trainer (envs, learner, buffer) and the package versions of the runs row
        unattributed  the rest (claims' thread start, closing, the final run stats)

The three training phases come from :class:`~bench.measure.compute.ComputeInstrument`'s totals, which the run
writes to ``run_stats`` (``total_s_loop_env_step``, ``total_s_loop_updates``, ``total_s_evaluation``); the
time of the items nested inside them (step and update hooks, diagnostics, the FLOP counter's sampled calls:
``total_s_<phase> − n_<phase> · ms_<phase>``) is moved from the phase to ``instruments``. The items are timed
here by wrappers installed in this process only (nested ones count once, in the outermost). The parts are
disjoint, so ``updates + env steps + evaluation + everything else = wall`` and the items sum to everything else.
"""

from __future__ import annotations

import contextlib
import functools
import json
import sys
import threading
import time
from collections import defaultdict

CAMPAIGN_SET = ("start_steps=10000", "update_after=1000", "update_every=50", "hidden=300,300", "batch_size=100",
                "eval_episodes=10", "instrument_every=1")
"""The Makefile's ``CAMPAIGN_SET_a`` (the core part's ``--set``; a test checks they agree)."""
CAMPAIGN_EVAL = 5000
"""The Makefile's ``CAMPAIGN_EVAL``: evaluation every this many env steps."""
ITEMS = ("instruments", "checkpoints", "db", "progress", "setup", "unattributed")
PARTS = ("updates", "env_steps", "evaluation", "everything_else")


def campaign_spec(algo: str, env_id: str, steps: int, seed: int = 0):
    """The :class:`~bench.run.grid.RunSpec` ``bench run --steps STEPS --eval-every CAMPAIGN_EVAL --set
    CAMPAIGN_SET`` makes for ``algo`` on ``env_id`` (as :func:`bench.cli.run.plan_run` builds it)."""
    import dataclasses

    import suites
    from algorithms import registry
    from algorithms.config import apply_overrides
    from bench.run.grid import make_grid

    cfg = apply_overrides(registry.parse(algo).config(),
                          [*CAMPAIGN_SET, f"total_steps={steps}", f"eval_every={CAMPAIGN_EVAL}"])
    name = registry.name_for(cfg)
    suite = next((s.name for s in suites.SUITES.values() if env_id in s.env_ids), None)
    return make_grid([(name, dataclasses.replace(cfg, algo=name))], [env_id], [seed], suite=suite)[0]


class Timers:
    """Seconds per item, timed on the run's (main) thread only; a call inside another timed call counts once."""

    def __init__(self):
        self.s: dict[str, float] = defaultdict(float)
        self._active = False
        self._main = threading.main_thread()

    def wrap(self, fn, item: str):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if self._active or threading.current_thread() is not self._main:
                return fn(*args, **kwargs)
            self._active = True
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.s[item] += time.perf_counter() - t
                self._active = False

        return timed


@contextlib.contextmanager
def timing_hooks(timers: Timers):
    """Install the item wrappers (class attributes of this process's ``Trainer`` and ``Store``, module
    attributes of ``bench.run.worker``); everything is restored on exit."""
    from algorithms.trainer import Trainer
    from bench.run import worker
    from bench.run.storage import Store

    saved = [(Trainer, "__init__"), (Store, "__init__"), (Store, "_write"), (Store, "_read"),
             (worker, "save_checkpoint"), (worker, "package_versions")]
    originals = [(obj, name, getattr(obj, name)) for obj, name in saved]
    init = Trainer.__init__

    def trainer_init(self, *args, **kwargs):
        timers.wrap(init, "setup")(self, *args, **kwargs)
        # nested inside the env-step and update phases: counted there by ComputeInstrument, moved to instruments
        self.diagnose = timers.wrap(self.diagnose, "instruments_in_updates")
        self.state_dict = timers.wrap(self.state_dict, "checkpoints")
        where = {"on_step": "instruments_in_env_steps", "on_update": "instruments_in_updates",
                 "on_diagnose": "instruments_in_updates", "on_eval": "instruments", "state_dict": "checkpoints"}
        for hook in self.hooks:
            for method, item in where.items():
                if hasattr(hook, method):
                    setattr(hook, method, timers.wrap(getattr(hook, method), item))

    Trainer.__init__ = trainer_init
    Store.__init__ = timers.wrap(Store.__init__, "db")
    Store._write = timers.wrap(Store._write, "db")
    Store._read = timers.wrap(Store._read, "db")
    worker.save_checkpoint = timers.wrap(worker.save_checkpoint, "checkpoints")
    worker.package_versions = timers.wrap(worker.package_versions, "setup")
    try:
        yield timers
    finally:
        for obj, name, fn in originals:
            setattr(obj, name, fn)


def sampled_extra_s(stats: dict, phase: str) -> float:
    """Seconds the FLOP counter's sampled calls of ``phase`` took beyond unsampled ones (from ``run_stats``)."""
    n, total, ms = (stats.get(f"{k}_{phase}") for k in ("n", "total_s", "ms"))
    return max(0.0, total - n * ms / 1e3) if None not in (n, total, ms) else 0.0


def breakdown(wall_s: float, stats: dict, timed: dict[str, float]) -> dict[str, float]:
    """Seconds per part and item (module doc) from the run's ``wall_s``, its ``run_stats`` and the item timers.

    ``stats``: ``total_s_loop_env_step``, ``total_s_loop_updates``, ``total_s_evaluation`` and the
    ``n_``/``total_s_``/``ms_`` of the FLOP-sampled phases; ``timed``: :class:`Timers` ``.s``."""
    flops_env = sampled_extra_s(stats, "action_selection")
    flops_upd = sampled_extra_s(stats, "update") + sampled_extra_s(stats, "model_training")
    in_env, in_upd = timed.get("instruments_in_env_steps", 0.0), timed.get("instruments_in_updates", 0.0)
    out = {"wall": wall_s,
           "env_steps": stats.get("total_s_loop_env_step", 0.0) - in_env - flops_env,
           "updates": stats.get("total_s_loop_updates", 0.0) - in_upd - flops_upd,
           "evaluation": stats.get("total_s_evaluation", 0.0)}
    out["everything_else"] = wall_s - out["env_steps"] - out["updates"] - out["evaluation"]
    out["instruments"] = timed.get("instruments", 0.0) + in_env + in_upd + flops_env + flops_upd
    out.update(instruments_in_env_steps=in_env, instruments_in_updates=in_upd,
               instruments_at_evaluations=timed.get("instruments", 0.0), instruments_flop_counter=flops_env + flops_upd)
    for item in ("checkpoints", "db", "progress", "setup"):
        out[item] = timed.get(item, 0.0)
    out["unattributed"] = out["everything_else"] - sum(out[i] for i in ITEMS[:-1])
    return out


class _Events:
    """The run's progress events over a pipe, as the local executor sends them (``put`` timed as progress)."""

    def __init__(self, conn, timers: Timers):
        self.put = timers.wrap(conn.send, "progress")


def measure(env_id: str, steps: int, algo: str = "ddpg", seed: int = 0) -> dict:
    """Execute one campaign-shaped run (module doc) and return :func:`breakdown` plus ``status``, ``steps``,
    ``algo`` and ``command`` (the ``bench run`` that makes the same run)."""
    import multiprocessing as mp
    import tempfile

    import torch  # noqa: F401 -- imported before the clock, as the forkserver preloads it

    from bench.run.executors import PRELOAD
    from bench.run.storage import Store
    from bench.run.worker import execute

    for module in PRELOAD:
        __import__(module)
    spec = campaign_spec(algo, env_id, steps, seed)
    with tempfile.TemporaryDirectory(prefix="overbench-perf-campaign-") as tmp:
        db = f"sqlite:///{tmp}/overbench.db"
        store = Store(db)
        store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                         total_steps=spec.config["total_steps"], suite=spec.suite)
        recv, send = mp.Pipe(duplex=False)
        drain = threading.Thread(target=_drain, args=(recv,), daemon=True)
        drain.start()
        timers = Timers()
        with timing_hooks(timers):
            t = time.perf_counter()
            status = execute(spec, db, tmp, events=_Events(send, timers))
            wall = time.perf_counter() - t
        send.close()
        drain.join(timeout=5)
        error = (store.get_run(spec.run_id) or {}).get("error") or ""
        frame = store.run_stats_frame(run_ids=[spec.run_id])
        stats = {k: float(v) for k, v in frame.iloc[0].items() if k not in ("run_id", "algo", "env", "seed")
                 and v is not None} if len(frame) else {}
        store.close()
    if status != "done":
        raise RuntimeError(f"the campaign-shaped run ended {status}: {error.strip().splitlines()[:1]}")
    return {**breakdown(wall, stats, dict(timers.s)), "status": status, "steps": steps, "algo": spec.algo,
            "command": f"bench run --envs {env_id} --algos {algo} --steps {steps} --eval-every {CAMPAIGN_EVAL} "
                       f"--set {' '.join(CAMPAIGN_SET)}"}


def _drain(conn) -> None:
    with contextlib.suppress(EOFError, OSError):
        while True:
            conn.recv()


def campaign_case(env_id: str, steps: int) -> dict:
    """:func:`measure` in a fresh process with one thread (how ``bench perf`` runs the campaign case)."""
    from bench.measure.perf import run_child

    return run_child("bench.run.perf_campaign", {"env_id": env_id, "steps": steps})


if __name__ == "__main__":
    print(json.dumps(measure(**json.loads(sys.argv[1]))))
