"""Who is training a run: an atomic claim with a heartbeat and a lease (several ``bench run`` processes,
or machines, may share one database).

A worker *claims* a run before it trains it: one ``UPDATE … WHERE`` that succeeds only if the run is
not finished and nobody holds a live claim on it (no owner, the same owner, or an owner whose last
heartbeat is older than the lease). SQLite serialises writers (``BEGIN IMMEDIATE``); PostgreSQL
re-checks the ``WHERE`` on the locked row, so two claimants can never both win. While it trains, a
:class:`Heartbeat` thread refreshes the claim; if the refresh finds the claim gone (a lease that
expired while the process was stopped, and another process took the run), the worker stops before
writing anything more. A holder that dies simply stops beating: its lease expires and the run can be
claimed again.
"""

from __future__ import annotations

import os
import socket
import threading
import uuid
from datetime import datetime, timedelta, timezone

import sqlalchemy as sa

from bench.run.schema import runs_table

LEASE_S = float(os.environ.get("OVERBENCH_LEASE_S", "60"))
"""A claim whose heartbeat is older than this is free (seconds; the environment variable is for tests)."""
BEAT_S = max(LEASE_S / 6, 0.2)
"""How often a holder refreshes its claim."""


class ClaimLost(RuntimeError):
    """Another process took over this run (our lease expired): stop without writing."""


def host_id() -> str:
    """This machine as claims name it: ``hostname/<boot id>-<pid namespace>``. The hostname alone is not
    enough — containers with the host's network and VMs cloned from one image share it — so a claim is
    only judged dead "here" (its pid gone) when the kernel boot and the pid namespace match too."""
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            boot = f.read().strip()[:8]
    except OSError:
        boot = "noboot"
    try:
        ns = str(os.stat("/proc/self/ns/pid").st_ino)
    except OSError:
        ns = "nons"
    return f"{socket.gethostname()}/{boot}-{ns}"


def new_owner() -> str:
    """``host_id:pid:random`` — unique per worker process and readable in the runs table."""
    return f"{host_id()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def _now() -> datetime:
    return datetime.now(timezone.utc)


def dead_here(owner: str | None) -> bool:
    """True if ``owner`` (``host:pid`` or ``host:pid:tag``, host as :func:`host_id`) was a process on this
    machine (same boot, same pid namespace) that no longer exists or has exited unreaped (a zombie)
    (its claim can go at once, without waiting for the lease: a SIGKILLed ``bench run`` re-run at once
    continues its runs; ``bench tune`` fails a killed trial the same way)."""
    if not isinstance(owner, str) or ":" not in owner:
        return False
    parts = owner.split(":")
    host, pid = ":".join(parts[:-2] or parts[:-1]), parts[-2] if len(parts) > 2 else parts[-1]
    if host != host_id() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, OverflowError):
        return False
    return _zombie(int(pid))


def _zombie(pid: int) -> bool:
    """True if ``pid`` has exited but is not yet reaped (state Z): a SIGKILLed worker whose parent died too
    stays one until init reaps it, and forever under an init that never does (some containers' PID 1)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return False


def free_dead_claim(store, run_id: str, owner: str | None) -> bool:
    """Clear ``owner``'s claim on ``run_id`` if that owner is a dead process of this host."""
    if not dead_here(owner):
        return False
    release(store, run_id, owner)
    return True


def claim(store, run_id: str, owner: str, lease_s: float = LEASE_S) -> bool:
    """Take ``run_id`` for ``owner`` if it is unfinished and not held by a live claim; True if taken."""
    row = store.get_run(run_id) or {}
    free_dead_claim(store, run_id, row.get("owner"))
    r = runs_table
    now = _now()
    stmt = (sa.update(r)
            .where(r.c.id == run_id, r.c.status.notin_(["done", "diverged"]),
                   sa.or_(r.c.owner.is_(None), r.c.owner == owner, r.c.heartbeat.is_(None),
                          r.c.heartbeat < now - timedelta(seconds=lease_s)))
            .values(owner=owner, heartbeat=now))
    return store._write(lambda conn: conn.execute(stmt).rowcount) == 1


def claim_within_lease(store, run_id: str, owner: str, lease_s: float = LEASE_S) -> bool:
    """:func:`claim`, retried every :data:`BEAT_S` for up to one lease: a holder that died on another host (a
    killed Ray worker, whose task Ray retries elsewhere) stops beating, and its claim is taken once the lease
    runs out; a live holder keeps it, and this returns False. Stops early once the run is finished."""
    import time

    every = max(min(BEAT_S, lease_s / 6), 0.05)
    deadline = time.monotonic() + lease_s + 2 * every
    while True:
        if claim(store, run_id, owner, lease_s):
            return True
        if time.monotonic() > deadline or (store.get_run(run_id) or {}).get("status") in ("done", "diverged"):
            return False
        time.sleep(every)


def beat(store, run_id: str, owner: str) -> bool:
    """Refresh ``owner``'s claim; False if it no longer holds the run."""
    r = runs_table
    stmt = sa.update(r).where(r.c.id == run_id, r.c.owner == owner).values(heartbeat=_now())
    return store._write(lambda conn: conn.execute(stmt).rowcount) == 1


def owner_fence(run_id: str, owner: str):
    """A :meth:`bench.run.storage.Store.fenced` check: the write goes ahead only while ``owner`` holds
    ``run_id``, else :class:`ClaimLost` rolls it back. It is an ``UPDATE … WHERE owner = …`` (a beat) in the
    write's own transaction: SQLite's ``BEGIN IMMEDIATE`` serialises it with any claim; on PostgreSQL it locks the
    runs row, so a takeover either commits before it (the write is refused) or waits for the write to commit."""
    r = runs_table

    def fence(conn) -> None:
        stmt = sa.update(r).where(r.c.id == run_id, r.c.owner == owner).values(heartbeat=_now())
        if conn.execute(stmt).rowcount != 1:
            raise ClaimLost(f"run {run_id}: another process took it over (write refused: {owner} no longer holds it)")

    return fence


def release(store, run_id: str, owner: str) -> None:
    """Give the claim back (the run stays as it is; a later process may resume it)."""
    r = runs_table
    stmt = sa.update(r).where(r.c.id == run_id, r.c.owner == owner).values(owner=None, heartbeat=None)
    store._write(lambda conn: conn.execute(stmt))


def live_owner(row: dict, lease_s: float = LEASE_S) -> str | None:
    """The owner of a runs row whose claim is still live, else None (a dead process of this host is not)."""
    beat_at = row.get("heartbeat")
    if not row.get("owner") or beat_at is None or dead_here(row["owner"]):
        return None
    return row["owner"] if beat_at >= _now() - timedelta(seconds=lease_s) else None


class Heartbeat:
    """Refreshes a claim every :data:`BEAT_S` seconds in a daemon thread; ``lost`` once it is gone."""

    def __init__(self, store, run_id: str, owner: str, every: float = BEAT_S):
        self.store, self.run_id, self.owner, self.every = store, run_id, owner, every
        self.lost = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"heartbeat-{run_id}", daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _loop(self) -> None:
        while not self._stop.wait(self.every):
            try:
                if not beat(self.store, self.run_id, self.owner):
                    self.lost = True
                    return
            except Exception:  # noqa: BLE001, S112 - a failed beat is retried; the lease tolerates gaps
                continue

    def check(self) -> None:
        """Raise :class:`ClaimLost` if another process has taken the run."""
        if self.lost:
            raise ClaimLost(f"run {self.run_id}: another process took it over (this process's lease expired)")
