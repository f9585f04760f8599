"""The Ray executor: each run of a grid is one Ray task on a cluster (``bench run --executor ray``).

Same interface as :class:`bench.run.executors.LocalExecutor` (``run(specs, db_url, results_dir, on_event,
stop) -> {run_id: status}``); a task calls the same :func:`bench.run.worker.execute`, so claims, checkpoints,
resume and failure isolation are the local ones. What Ray adds:

* placement: a task asks for 1 CPU and ``gpus`` GPUs (``--gpus-per-run``, 0 by default: :func:`task_options`);
  ``execute`` trains on one torch thread, on the CPU (a GPU request only reserves a device for scheduling).
  ``address`` is an existing cluster (``auto`` or ``host:port``); None starts a local one with ``workers`` CPUs.
* worker death: Ray re-runs a task whose worker process died (``max_retries``, default 3; exceptions are not
  retried: ``execute`` records them as a failed run). The retried task claims the run once the dead
  worker's claim is free (at once on the same host; after one lease elsewhere,
  :func:`bench.run.leases.claim_within_lease`) and resumes from its last checkpoint, so its metrics continue.
* paths: every node must see the database and the checkpoint directory (a server URL such as
  ``postgresql://…`` and a shared folder, ``--checkpoint-dir``); relative SQLite paths and folders are
  made absolute on the driver.
* progress: tasks send their events to one small actor (:class:`_Events`: no CPU, restarted if its process
  dies), which the driver drains into ``on_event``: the rich live view shows remote runs as it shows local ones.
  The stream is only a view: statuses come from the tasks' results and the database, so a lost actor or a
  failed call loses events, never results; once the actor is gone for good, the driver shows each run's step
  from the database instead (:class:`_Stream`).
* held runs: a run another process holds (a live lease, :func:`bench.run.leases.live_owner`) is not submitted;
  it comes back "held" with a note, and a later call runs it once that lease has expired.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from pathlib import Path

from bench.run.grid import RunSpec

Event = tuple  # (run_id, kind, step, total, last_return)
FINAL = ("done", "failed", "diverged", "held")
EVENTS_ACTOR = {"num_cpus": 0, "max_restarts": 3, "max_task_retries": 3}
"""The event actor's options: it needs no CPU slot (never takes one from a run) and is restarted (its
pending calls retried) when its process dies; its buffered events are lost then, the runs go on."""
PASSED_ENV = ("OVERBENCH_LEASE_S",)
"""Driver environment variables a task sees too (workers of a ``ray start`` cluster inherit its own)."""


def absolute_db_url(url: str) -> str:
    """A SQLite URL with an absolute file path (a Ray worker's working directory is not the driver's)."""
    from sqlalchemy.engine import make_url

    from bench.run.storage import sqlite_file

    path = sqlite_file(url)
    if not path or os.path.isabs(path):
        return url
    return make_url(url).set(database=os.path.abspath(path)).render_as_string(hide_password=False)


class RayUnavailable(RuntimeError):
    """Ray is not installed, or the cluster cannot be reached (bad input: one line, exit 2)."""


@functools.lru_cache(maxsize=1)
def _remote_functions():
    """The task and the event actor, defined on first use (``import ray`` only when Ray is asked for)."""
    import ray

    @ray.remote(**EVENTS_ACTOR)
    class _Events:
        """Collects task events in order; the driver takes them with :meth:`drain`."""

        def __init__(self):
            self.items: list = []

        def put(self, event) -> None:
            self.items.append(event)

        def drain(self) -> list:
            items, self.items = self.items, []
            return items

    @ray.remote(num_cpus=1, max_retries=3, retry_exceptions=False)
    def run_task(spec: RunSpec, db_url: str, results_dir: str, events) -> str:
        from bench.run.worker import execute

        os.environ.setdefault("OMP_NUM_THREADS", "1")
        queue = _ActorQueue(events)
        try:
            return execute(spec, db_url, results_dir, queue, wait_for_lease=True)
        finally:
            queue.flush()

    return _Events, run_task


class _ActorQueue:
    """``put`` for :func:`execute`: fire-and-forget calls to the event actor (one caller's calls stay in
    order); :meth:`flush` waits for the last one, so the driver sees every event once the task has returned."""

    def __init__(self, actor):
        self.actor, self.last = actor, None

    def put(self, event) -> None:
        try:
            self.last = self.actor.put.remote(event)
        except Exception:  # noqa: BLE001, S110 - a lost progress event never fails a run
            pass

    def flush(self) -> None:
        import ray

        if self.last is not None:
            try:
                ray.get(self.last, timeout=30)
            except Exception:  # noqa: BLE001, S110 - a lost progress event never fails a run
                pass


class RayExecutor:
    """Runs each spec as a Ray task; see the module docstring."""

    def __init__(self, address: str | None = None, workers: int | None = None, gpus: float = 0.0,
                 checkpoint_dir: str | None = None):
        self.address, self.workers, self.gpus = address, workers, gpus
        self.checkpoint_dir = checkpoint_dir

    def connect(self) -> None:
        """Join the cluster at ``address`` (or start a local one); :class:`RayUnavailable` if that fails."""
        try:
            import ray
        except ImportError:
            raise RayUnavailable("--executor ray needs Ray: pip install 'overbench[ray]' (or 'ray>=2.9')") from None
        if ray.is_initialized():
            return
        if self.address and self.address != "auto":
            _probe(self.address)  # ray.init retries an unreachable address for minutes
        env = {k: os.environ[k] for k in PASSED_ENV if k in os.environ}
        kwargs = {"runtime_env": {"env_vars": env}} if env else {}
        try:
            if self.address:
                ray.init(address=self.address, log_to_driver=False, logging_level="ERROR", **kwargs)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False, **kwargs)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise RayUnavailable(f"cannot join the Ray cluster at {self.address or '(local)'}: {first}") from None

    def run(self, specs: list[RunSpec], db_url: str, results_dir: str,
            on_event: Callable[[Event], None], stop: Callable[[], bool] | None = None) -> dict[str, str]:
        """Run ``specs`` as tasks; return ``{run_id: status}`` (``stop`` as in :class:`LocalExecutor`: the
        tasks still running are cancelled, their runs left to the caller)."""
        import ray

        from bench.run.leases import live_owner
        from bench.run.storage import Store

        self.connect()
        _Events, run_task = _remote_functions()
        db_url = absolute_db_url(db_url)
        root = str(Path(self.checkpoint_dir or results_dir).absolute())
        store = Store(db_url)
        statuses: dict[str, str] = {}
        submit = []
        for spec in specs:  # a run another process holds is left to it (a later call takes it once its lease expires)
            row = store.get_run(spec.run_id) or {}
            holder = live_owner(row)
            if holder is None:
                submit.append(spec)
                continue
            step = int(row.get("step") or 0)
            message = (f"run {spec.run_id} is held by {holder} (its lease is live): not submitted; "
                       "run the command again once that lease has expired")
            on_event((spec.run_id, "note", step, spec.config["total_steps"], message))
            on_event((spec.run_id, "held", step, spec.config["total_steps"], None))
            statuses[spec.run_id] = "held"
        if not submit:
            store.close()
            return statuses
        self.events = _Events.remote()
        stream = _Stream(self.events, store, on_event)
        task = run_task.options(**task_options(self.gpus))
        refs = {task.remote(spec, db_url, root, self.events): spec for spec in submit}
        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=0.25, fetch_local=False)
                if ready:  # a finished task flushed its events to the actor: deliver them before its final event
                    stream.flush([refs[ref] for ref in ready])
                else:
                    stream.pump(refs.values())
                for ref in ready:
                    spec = refs.pop(ref)
                    try:
                        status = ray.get(ref)
                    except ray.exceptions.RayError as exc:  # its worker died more than max_retries times
                        status = self._lost(store, spec.run_id, exc)
                    statuses[spec.run_id] = status
                    row = store.get_run(spec.run_id) or {}
                    on_event((spec.run_id, status, int(row.get("step") or 0), spec.config["total_steps"], None))
                if stop is not None and stop():
                    self._cancel(refs)
                    return statuses
        except KeyboardInterrupt:
            self._cancel(refs)
            raise
        finally:
            store.close()
            try:
                ray.kill(self.events)
            except Exception:  # noqa: BLE001, S110 - already gone
                pass
        return statuses

    @staticmethod
    def _lost(store, run_id: str, exc: BaseException) -> str:
        row = store.get_run(run_id) or {}
        status = row.get("status")
        if status in ("done", "failed", "diverged"):
            return status
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        store.mark_failed(run_id, f"Ray task lost ({type(exc).__name__}): {first}", step=row.get("step"))
        return "failed"

    @staticmethod
    def _cancel(refs: dict) -> None:
        import ray

        for ref in refs:
            ray.cancel(ref, force=True)  # kills the worker; its claim goes with it (dead process)


def task_options(gpus: float = 0.0) -> dict:
    """A run task's resource request: 1 CPU and ``gpus`` GPUs (``--gpus-per-run``; Ray then sets
    ``CUDA_VISIBLE_DEVICES`` for the task, but the learners compute on the CPU: the request only reserves devices)."""
    if not 0 <= gpus < float("inf"):
        raise ValueError(f"gpus per run must be a finite number >= 0, got {gpus!r}")
    return {"num_cpus": 1, "num_gpus": float(gpus)}


class _Stream:
    """The driver's side of the event actor: one ``drain`` call in flight at a time (events stay in order), a
    failed or slow call skipped, never awaited for long. Once a call fails with the actor dead for good (its
    restarts spent, or killed without restart), the stream is *lost*: a note says so, and from then on each
    running run's new evaluations come from the database's metrics rows (``eval`` events: ``bench tune``'s pruner
    still sees them), every ``poll_s`` seconds, until its task returns."""

    def __init__(self, actor, store, on_event: Callable[[Event], None], patience_s: float = 30.0,
                 poll_s: float = 2.0):
        self.actor, self.store, self.on_event, self.patience_s, self.poll_s = actor, store, on_event, patience_s, poll_s
        self.pending, self.since, self.lost, self.polled = None, 0.0, False, 0.0
        self.evaluated: dict[str, int] = {}  # run id -> last evaluation step passed on

    def pump(self, running) -> None:
        import time

        import ray

        if self.lost:
            return self._from_database(running)
        if self.pending is None:
            try:
                self.pending, self.since = self.actor.drain.remote(), time.monotonic()
            except Exception as exc:  # noqa: BLE001 - the handle itself refuses: the actor is gone
                return self._lose(exc)
        done, _ = ray.wait([self.pending], timeout=0)
        if not done:
            if time.monotonic() - self.since > self.patience_s:
                self.pending = None  # a call lost in a restart: ask again
            return None
        self._take(0)
        return None

    def flush(self, finished, timeout_s: float = 10.0) -> None:
        """Deliver every event already in the actor (the call in flight may predate a finished task's last
        events: it, then one more), each waited on for at most ``timeout_s``; lost: read the database now."""
        if self.lost:
            self.polled = 0.0
            return self._from_database(finished)
        for _ in range(2):
            if self.pending is None:
                try:
                    self.pending = self.actor.drain.remote()
                except Exception as exc:  # noqa: BLE001
                    return self._lose(exc)
            if self._take(timeout_s) is False:
                return None
        return None

    def _take(self, timeout_s: float) -> bool:
        """Get the call in flight and pass its events on; False if it failed or timed out."""
        import ray

        ref, self.pending = self.pending, None
        try:
            items = ray.get(ref, timeout=timeout_s) if timeout_s else ray.get(ref)
        except ray.exceptions.ActorDiedError as exc:
            self._lose(exc)
            return False
        except ray.exceptions.RayError:  # one failed or slow call (e.g. during a restart): the next one asks again
            return False
        for ev in items:
            if ev[1] not in FINAL:  # the final event comes from the task's result, once
                self.on_event(ev)
            if ev[1] == "eval":
                self.evaluated[ev[0]] = max(self.evaluated.get(ev[0], 0), ev[2])
        return True

    def _lose(self, exc: BaseException) -> None:
        self.lost = True
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        message = (f"the progress stream of the Ray tasks is lost ({type(exc).__name__}: {first}); "
                   "evaluations come from the database now, results are unaffected")
        self.on_event(("", "note", 0, None, message))

    def _from_database(self, running) -> None:
        import time

        import sqlalchemy as sa

        from bench.run.schema import metrics_table as m

        if time.monotonic() - self.polled < self.poll_s:
            return
        self.polled = time.monotonic()
        specs = {spec.run_id: spec for spec in running}
        if not specs:
            return
        query = (sa.select(m.c.run_id, m.c.step, m.c.value).where(m.c.name == "eval_return", m.c.run_id.in_(specs))
                 .order_by(m.c.run_id, m.c.step))
        for row in self.store._read(query):
            run_id, step = row["run_id"], int(row["step"])
            if step > self.evaluated.get(run_id, 0):
                self.evaluated[run_id] = step
                self.on_event((run_id, "eval", step, specs[run_id].config["total_steps"], row["value"]))


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """:class:`RayUnavailable` unless ``host:port`` accepts a TCP connection within ``timeout_s``."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise RayUnavailable(f"--ray-address {address!r}: expected host:port or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise RayUnavailable(f"cannot join the Ray cluster at {address}: nothing answers there ({exc.strerror or exc})"
                             ) from None
