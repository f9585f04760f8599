"""Executors: where the runs of a grid execute.

``Executor.run(specs, db_url, results_dir, on_event) -> dict[run_id, status]`` is the whole
interface; the harness (``bench run``, ``bench tune``) does not care whether runs go to local processes or
to a Ray cluster (:class:`bench.run.ray_executor.RayExecutor`, ``--executor ray``).

:class:`LocalExecutor` starts one fresh process per run, at most ``workers`` at a time (each with
``torch.set_num_threads(1)``). A process per run isolates hard crashes: a run whose process dies (segfault,
SIGKILL, out of memory) is marked ``failed`` and the others go on. The processes are forked from a
*forkserver* that imported torch and the training code once (:data:`PRELOAD`, :func:`start_forkserver`), so a
run does not pay the ≈ 4 CPU-seconds of imports a spawned interpreter does (a grid of many short runs, a
tuning study); where the platform has no forkserver, they are spawned. Every run process is named
``overbench-run`` (its ``comm``: ``ps -e``, ``top``, ``pgrep -x overbench-run``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from multiprocessing.connection import wait
from typing import Protocol

from bench.run.engine import NoSpace
from bench.run.grid import RunSpec
from bench.run.worker import execute

Event = tuple  # (run_id, kind, step, total, last_return)


class Executor(Protocol):
    def run(self, specs: list[RunSpec], db_url: str, results_dir: str,
            on_event: Callable[[Event], None], stop: Callable[[], bool] | None = None) -> dict[str, str]: ...


PRELOAD = ("torch", "algorithms.trainer", "bench.measure.compute", "bench.measure.instruments",
           "bench.run.leases", "bench.run.storage")
"""Modules the forkserver imports before it forks a run's process (what :func:`bench.run.worker.execute` imports;
gymnasium and the suites are imported by each run)."""

PROCESS_NAME = b"overbench-run"

ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""Thread pools sized when their library loads (numpy's OpenBLAS reads its variable then): set to 1 for the
forkserver, unless the user set them, since the libraries are loaded there, before any run exists."""


def _die_with_parent() -> None:
    """Name this run process and make it exit when ``bench`` dies: a SIGKILLed ``bench run`` must not leave
    workers training on.

    A thread waits on multiprocessing's parent sentinel, a pipe whose other end only ``bench`` holds (it reads
    as closed once ``bench`` is gone, reaped or not, whatever the process tree). PR_SET_PDEATHSIG also ties the
    worker to its immediate parent: ``bench`` under spawn, else the forkserver — if the forkserver dies, its
    runs die with it and ``bench`` marks them failed (a re-run resumes them), rather than train on unseen."""
    import ctypes
    import signal
    import threading

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(15, ctypes.c_char_p(PROCESS_NAME), 0, 0, 0)  # 15 = PR_SET_NAME
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    sentinel = mp.parent_process().sentinel
    if wait([sentinel], 0):  # bench died before this call
        os._exit(1)

    def watch() -> None:
        wait([sentinel])
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _worker(spec: RunSpec, db_url: str, results_dir: str, events, environ: dict[str, str]) -> None:
    """One run's process: ``environ`` is ``bench``'s environment when the run started (a forked process has
    the forkserver's, set when it started), with :data:`ONE_THREAD` at 1 unless given."""
    _die_with_parent()
    os.environ.clear()
    os.environ.update(environ)
    for key in ONE_THREAD:
        os.environ.setdefault(key, "1")
    try:
        execute(spec, db_url, results_dir, events)
    except NoSpace as exc:  # before the run was claimed (after, execute records it): one line, not a traceback
        print(f"overbench: run {spec.run_id}: {exc}", file=sys.stderr, flush=True)
        sys.exit(1)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group; bench itself reports it
        sys.exit(130)


def start_forkserver(warm: bool = False):
    """The multiprocessing context runs start in: the forkserver, started here if it is not running (again)
    with :data:`PRELOAD` imported in it, where the platform has one, Python is 3.11 or newer and ``-E``/``-I`` are off;
    else spawn. Cheap when the forkserver runs (a ``waitpid``): called before every run's start, so one that
    died mid-grid is restarted the same way. ``warm`` waits until the forkserver has imported
    :data:`PRELOAD` (its first fork waits for that), so a timing that follows does not include it.

    The forkserver is started with this process's ``sys.path`` as its ``PYTHONPATH`` and ``PYTHONSAFEPATH``
    set, so it imports the same files as ``bench`` (Python 3.11's forkserver ignores the parent's path and
    would put its working directory first: run from a folder holding another checkout, it would preload
    that one's code), and with :data:`ONE_THREAD`; the variables are this process's only while it starts (a
    subprocess another thread starts meanwhile sees them too). A forkserver that other code started first in
    this process has none of this. A run process gets ``bench``'s environment as it is when the run starts
    (:func:`_worker`), but what the preloaded modules read at import (``leases.LEASE_S``, torch's and the
    BLAS's settings), the umask and the standard streams are the forkserver's, from when it started."""
    import sys
    from multiprocessing import forkserver, process

    if ("forkserver" not in mp.get_all_start_methods() or sys.version_info < (3, 11)  # no PYTHONSAFEPATH
            or sys.flags.ignore_environment):  # -E / -I: it would ignore PYTHONPATH
        return mp.get_context("spawn")

    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(PRELOAD))
    path = [p or process.ORIGINAL_DIR for p in sys.path if isinstance(p, str)]  # '' is the start-up cwd (spawn)
    start_env = {"PYTHONPATH": os.pathsep.join(path), "PYTHONSAFEPATH": "1",
                 **{k: os.environ.get(k, "1") for k in ONE_THREAD}}
    saved = {k: os.environ.get(k) for k in start_env}
    try:
        os.environ.update(start_env)
        forkserver.ensure_running()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    if warm:
        proc = ctx.Process(target=os.getpid)
        proc.start()
        proc.join()
    return ctx


class LocalExecutor:
    """Runs on this machine, ``workers`` processes at a time."""

    def __init__(self, workers: int, checkpoint_dir: str | None = None):
        self.workers = max(1, workers)
        self.checkpoint_dir = checkpoint_dir  # replaces the caller's ``results_dir`` (``--checkpoint-dir``)
        self.ctx = None  # started with the first run() (start_forkserver)

    def _start(self, spec: RunSpec, db_url: str, results_dir: str, events) -> mp.Process:
        """Start ``spec``'s process; once more after a moment if the forkserver was just dying (a run it took
        down can be seen dead a moment before the forkserver can be reaped and restarted)."""
        for attempt in (0, 1):
            self.ctx = start_forkserver()  # restarts one that died (a waitpid when it runs)
            proc = self.ctx.Process(target=_worker, args=(spec, db_url, results_dir, events, dict(os.environ)),
                                    name=f"overbench-{spec.run_id}", daemon=False)
            try:
                proc.start()
                return proc
            except (EOFError, OSError):
                if attempt:
                    raise
                time.sleep(0.5)
        raise AssertionError("unreachable")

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
        pending = list(specs)
        active: dict[str, mp.Process] = {}
        pipes: dict = {}  # receiving end -> run id: one pipe per run, so a run killed mid-send wedges no other
        statuses: dict[str, str] = {}

        def drain(timeout: float) -> None:
            for conn in wait(list(pipes), timeout) if pipes else []:
                try:
                    while True:
                        ev = conn.recv()
                        on_event(ev)
                        if ev[1] in ("done", "failed", "diverged", "held"):
                            statuses[ev[0]] = ev[1]
                        if not conn.poll():
                            break
                except (EOFError, OSError):  # the run's process is gone
                    del pipes[conn]
                    conn.close()

        try:
            while pending or active:
                while pending and len(active) < self.workers:
                    spec = pending.pop(0)
                    recv, send = mp.Pipe(duplex=False)
                    active[spec.run_id] = self._start(spec, db_url, results_dir, _PipeEvents(send))
                    send.close()  # the run's process holds the only sending end: EOF once it is gone
                    pipes[recv] = spec.run_id
                if not pipes:
                    time.sleep(0.2)
                drain(0.2)
                if stop is not None and stop():
                    _terminate(active.values())
                    return statuses
                for run_id, proc in list(active.items()):
                    if proc.is_alive():
                        continue
                    proc.join()
                    del active[run_id]
                    drain(0.0)  # its last events, if any are still unread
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


class _PipeEvents:
    """``events.put`` for :func:`bench.run.worker.execute` over a run's own pipe: no feeder thread and no lock
    shared with other runs (a ``multiprocessing.Queue``'s write lock stays taken when its holder is killed)."""

    def __init__(self, conn):
        self.conn = conn

    def put(self, event: tuple) -> None:
        self.conn.send(event)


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
