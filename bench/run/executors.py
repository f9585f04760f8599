"""Executors: where the runs of a grid execute.

``Executor.run(specs, db_url, results_dir, on_event) -> dict[run_id, status]`` is the whole
interface; the harness (``bench run``, ``bench tune``) does not care whether runs go to local processes or
to a Ray cluster (:class:`bench.run.ray_executor.RayExecutor`, ``--executor ray``).

:class:`LocalExecutor` starts one fresh process per run, at most ``workers`` at a time (each with
``torch.set_num_threads(1)``). A process per run isolates hard crashes: a run whose process dies (segfault,
SIGKILL, out of memory) is marked ``failed`` and the others go on. The processes are forked from a
*forkserver* that imported torch and the training code once (:data:`PRELOAD`), so a run does not pay the
≈ 4 CPU-seconds of imports a spawned interpreter does (tests and tuning studies make hundreds of short runs);
where the platform has no forkserver, they are spawned. Every run process is named ``overbench-run``
(``/proc/<pid>/comm``, what ``ps``/``top`` show).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections.abc import Callable
from typing import Protocol

from bench.run.grid import RunSpec
from bench.run.worker import execute

Event = tuple  # (run_id, kind, step, total, last_return)


class Executor(Protocol):
    def run(self, specs: list[RunSpec], db_url: str, results_dir: str,
            on_event: Callable[[Event], None], stop: Callable[[], bool] | None = None) -> dict[str, str]: ...


PRELOAD = ("torch", "algorithms.trainer", "bench.measure.compute", "bench.measure.instruments",
           "bench.run.leases", "bench.run.storage")
"""Modules the forkserver imports before it forks a run's process (what :func:`bench.run.worker.execute` imports)."""

PROCESS_NAME = b"overbench-run"


def _die_with_parent(parent: int) -> None:
    """Make this worker exit when ``bench`` (pid ``parent``) dies: a SIGKILLed ``bench run`` must not leave
    workers training on. PR_SET_PDEATHSIG ties the worker to its own parent: ``bench`` itself (spawn), or the
    forkserver, which exits as soon as ``bench`` is gone (its end of a pipe closes); where the immediate parent
    is not ``bench``, or prctl is missing, a thread also watches ``bench``'s pid. A ``bench`` that died before
    this call is caught by checking that its pid still exists."""
    import ctypes
    import os
    import signal
    import threading
    import time

    def alive() -> bool:
        try:
            os.kill(parent, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    tied = False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        tied = libc.prctl(1, signal.SIGKILL, 0, 0, 0) == 0  # 1 = PR_SET_PDEATHSIG
        libc.prctl(15, ctypes.c_char_p(PROCESS_NAME), 0, 0, 0)  # 15 = PR_SET_NAME
    except (OSError, AttributeError):
        pass
    if not alive():
        os._exit(1)
    if tied and os.getppid() == parent:
        return

    def watch() -> None:
        while alive():
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _worker(spec: RunSpec, db_url: str, results_dir: str, events, parent: int) -> None:
    import os

    _die_with_parent(parent)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    execute(spec, db_url, results_dir, events)


def _context():
    """The forkserver (with :data:`PRELOAD`) where the platform has one, else spawn."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))  # the forkserver starts with the first run (once per process)
    return ctx


class LocalExecutor:
    """Runs on this machine, ``workers`` processes at a time."""

    def __init__(self, workers: int, checkpoint_dir: str | None = None):
        self.workers = max(1, workers)
        self.checkpoint_dir = checkpoint_dir  # replaces the caller's ``results_dir`` (``--checkpoint-dir``)
        self.ctx = _context()

    def run(self, specs: list[RunSpec], db_url: str, results_dir: str,
            on_event: Callable[[Event], None], stop: Callable[[], bool] | None = None) -> dict[str, str]:
        """Run ``specs``; return ``{run_id: status}``.

        ``stop`` (``bench tune``'s pruner) is asked after every batch of events: when it returns True,
        the active runs are terminated (their last checkpoint stays usable), no further run starts, and the
        runs that did not finish are left out of the result (their database rows are the caller's to mark).
        """
        from bench.run.storage import Store

        store = Store(db_url)
        results_dir = self.checkpoint_dir or results_dir
        events = self.ctx.Queue()
        pending = list(specs)
        active: dict[str, mp.Process] = {}
        statuses: dict[str, str] = {}

        def drain(timeout: float) -> None:
            try:
                ev = events.get(timeout=timeout)
            except queue.Empty:
                return
            while True:
                on_event(ev)
                if ev[1] in ("done", "failed", "diverged", "held"):
                    statuses[ev[0]] = ev[1]
                try:
                    ev = events.get_nowait()
                except queue.Empty:
                    return

        try:
            while pending or active:
                while pending and len(active) < self.workers:
                    spec = pending.pop(0)
                    proc = self.ctx.Process(target=_worker, args=(spec, db_url, results_dir, events, os.getpid()),
                                            name=f"overbench-{spec.run_id}", daemon=False)
                    proc.start()
                    active[spec.run_id] = proc
                drain(0.2)
                if stop is not None and stop():
                    _terminate(active.values())
                    return statuses
                for run_id, proc in list(active.items()):
                    if proc.is_alive():
                        continue
                    proc.join()
                    del active[run_id]
                    drain(0.0)
                    if run_id not in statuses:
                        row = store.get_run(run_id) or {}
                        status = row.get("status")
                        if status not in ("done", "failed", "diverged"):
                            message = f"worker process died (exit code {proc.exitcode})"
                            store.mark_failed(run_id, message, step=row.get("step"))
                            status = "failed"
                        statuses[run_id] = status
                        on_event((run_id, status, row.get("step") or 0, None, None))
        except KeyboardInterrupt:
            _terminate(active.values())
            raise
        return statuses


def _terminate(procs) -> None:
    procs = list(procs)
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


EXECUTORS = ("local", "ray")


def make_executor(kind: str, workers: int, ray_address: str | None = None, checkpoint_dir: str | None = None,
                  gpus_per_run: float = 0.0):
    """The executor ``bench run --executor KIND`` names (``ray``: :class:`bench.run.ray_executor.RayExecutor`,
    which joins its cluster here, so an unreachable one is reported before anything runs)."""
    if kind == "local":
        return LocalExecutor(workers, checkpoint_dir)
    from bench.run.ray_executor import RayExecutor

    executor = RayExecutor(ray_address, workers=workers, gpus=gpus_per_run, checkpoint_dir=checkpoint_dir)
    executor.connect()
    return executor
