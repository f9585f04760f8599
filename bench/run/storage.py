"""Results database: runs, their metrics, and per-run scalar stats (DESIGN.md §5).

One URL (``sqlite:///results/overbench.db``, or ``postgresql://...`` on a cluster) names the database
(:mod:`bench.run.engine`); the schema (:mod:`bench.run.schema`) is SQLAlchemy Core and runs unchanged on both.
Tables: ``runs`` (one row per run, keyed by a deterministic id from the caller), ``metrics`` (long
``(run_id, step, name) -> value``, so a new metric needs no migration) and ``run_stats`` (``(run_id, name) ->
value``: per-run totals and averages).

Opening a database first checks that it is overbench's (:func:`bench.run.schema.schema_state`), before
anything is written: another program's database is refused, whole. A writable store then brings an older
overbench database up to the current schema; a read-only one (``read_only=True``: the reading commands) never
writes, and reads an older database as it is (a column or table it lacks reads as empty).

Several writer *processes* may share one SQLite file, each with its own ``Store``: SQLite in WAL mode, a
write that still finds the database locked is retried with exponential backoff, and a write that finds the
disk full raises :class:`~bench.run.engine.NoSpace` (one line: ``no space left on <folder>``).
"""

from __future__ import annotations

import copy
import math
import random
import time
from collections.abc import Callable, Iterable
from datetime import datetime, timezone
from typing import Any, TypeVar

import sqlalchemy as sa
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Connection
from sqlalchemy.exc import DBAPIError

from bench.run.engine import (
    SUPPORTED_DIALECTS,
    BadDatabaseURL,
    NoSpace,
    is_create_race,
    is_locked,
    make_engine,
    no_space,
    one_line,
    set_wal,
    sqlite_file,
)
from bench.run.frames import Frames
from bench.run.schema import (
    ADDED_COLUMNS,
    SCHEMA_VERSION,
    ForeignDatabase,
    metadata,
    metrics_table,
    reference_scores_table,
    run_events_table,
    run_stats_table,
    runs_table,
    schema_state,
    schema_table,
    trial_runs_table,
)

__all__ = ["ADDED_COLUMNS", "STATUSES", "SUPPORTED_DIALECTS", "BadDatabaseURL", "NoSpace", "Store", "make_engine",
           "metadata", "metrics_table", "reference_scores_table", "run_events_table", "run_stats_table", "runs_table",
           "sqlite_file", "trial_runs_table"]

DEFAULT_URL = "sqlite:///results/overbench.db"
STATUSES = ("queued", "running", "done", "failed", "diverged")
WRITE_TRIES = 10
"""Attempts per write transaction before a lock error is re-raised."""

T = TypeVar("T")


def _utcnow() -> datetime:
    return datetime.now(timezone.utc)


def _as_value(value: float | None) -> float | None:
    """A metric value as a float, with None and NaN stored as NULL."""
    if value is None:
        return None
    value = float(value)
    return None if math.isnan(value) else value


# --------------------------------------------------------------------------------------------- the store
class Store(Frames):
    """Runs, metrics and run stats in one SQL database (SQLite or PostgreSQL).

    Args:
        url: SQLAlchemy database URL. For a SQLite file, its parent directory is created (not read-only).
        read_only: open an existing database only to read it: nothing is created, migrated or written (a write
            raises ``RuntimeError``; reference scores it is given stay in memory).

    Raises:
        BadDatabaseURL: the URL cannot be used, or the database is not overbench's (nothing was written to it).
        NoSpace: bringing the database up to the current schema found the disk full.
    """

    fence: Callable[[Connection], None] | None = None
    """Run first in every write transaction (:meth:`fenced`); it raises to abort the write."""

    def __init__(self, url: str = DEFAULT_URL, read_only: bool = False):
        self.url = url
        self.read_only = read_only
        self.engine = make_engine(url, read_only=read_only)
        self._upsert_insert = postgresql.insert if self.engine.dialect.name == "postgresql" else sqlite.insert
        self._scores: dict[tuple[str, str], dict] = {}  # read-only: reference scores measured, not stored
        where = self.engine.url.render_as_string(hide_password=True)
        try:
            with self.engine.connect() as conn:  # a read: nothing is written to a database that is not ours
                state = schema_state(conn, where)
            if read_only:
                self._present = self._present_columns()
            elif state != "current":
                self._write(lambda conn: self._bring_up(conn, where), retry_if=is_create_race)
            if not read_only:
                set_wal(self.engine)
        except ForeignDatabase as e:
            self.engine.dispose()
            raise BadDatabaseURL(str(e)) from None
        except DBAPIError as e:
            self.engine.dispose()
            full = no_space(self.engine, e)
            if full is not None:
                raise full from None
            raise BadDatabaseURL(f"cannot open {where}: {one_line(e)}") from None

    @staticmethod
    def _bring_up(conn: Connection, where: str) -> None:
        """Create the missing tables and columns and record :data:`SCHEMA_VERSION`, in one write transaction
        that first checks again (in its lock) that the database is overbench's."""
        if schema_state(conn, where) == "current":
            return
        metadata.create_all(conn, checkfirst=True)
        have = {c["name"] for c in sa.inspect(conn).get_columns("runs")}
        for name, kind in ADDED_COLUMNS.items():
            if name not in have:
                conn.execute(sa.text(f"ALTER TABLE runs ADD COLUMN {name} {kind}"))
        conn.execute(sa.delete(schema_table))
        conn.execute(sa.insert(schema_table).values(version=SCHEMA_VERSION))

    def _present_columns(self) -> dict[str, set[str]]:
        """Table -> its columns, for the tables this (read-only, maybe older) database has."""
        with self.engine.connect() as conn:
            insp = sa.inspect(conn)
            return {t: {c["name"] for c in insp.get_columns(t)} for t in insp.get_table_names() if t in metadata.tables}

    def _has(self, table: sa.Table) -> bool:
        return not self.read_only or table.name in self._present

    def __repr__(self) -> str:
        return f"Store({self.engine.url.render_as_string(hide_password=True)!r})"

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def fenced(self, fence: Callable[[Connection], None]) -> Store:
        """This store (same engine; close only the original) with ``fence(conn)`` run first in each of its write
        transactions, e.g. :func:`bench.run.leases.owner_fence`: the check and the write commit together or not at all."""
        twin = copy.copy(self)
        twin.fence = fence
        return twin

    def _write(self, fn: Callable[[Connection], T], retry_if: Callable[[DBAPIError], bool] = is_locked) -> T:
        """Run ``fn(conn)`` in one write transaction (after :attr:`fence`), retrying with backoff while locked;
        a full disk raises :class:`~bench.run.engine.NoSpace`."""
        if self.read_only:
            raise RuntimeError(f"{self} is read-only")
        for attempt in range(WRITE_TRIES):
            try:
                with self.engine.connect() as conn:
                    conn.execution_options(overbench_write=True)
                    with conn.begin():
                        if self.fence is not None:
                            self.fence(conn)
                        return fn(conn)
            except DBAPIError as e:
                full = no_space(self.engine, e)
                if full is not None:
                    raise full from None
                if not retry_if(e) or attempt == WRITE_TRIES - 1:
                    raise
                time.sleep(min(2.0, 0.02 * 2**attempt) * (0.5 + random.random()))
        raise AssertionError("unreachable")

    def _read(self, query: sa.Executable, *tables: sa.Table) -> list[dict]:
        """The rows of ``query``; none where a read-only older database lacks one of its ``tables``."""
        if not all(self._has(t) for t in tables):
            return []
        try:
            with self.engine.connect() as conn:
                return [dict(row) for row in conn.execute(query).mappings()]
        except DBAPIError as e:  # in WAL mode a reader may need to create the -shm file
            full = no_space(self.engine, e)
            if full is not None:
                raise full from None
            raise

    def _runs_query(self) -> sa.Select:
        """``SELECT`` every runs column; in a read-only older database, the columns it lacks as NULL."""
        r = runs_table
        have = self._present.get("runs", set()) if self.read_only else None
        return sa.select(*(c if have is None or c.name in have else sa.null().label(c.name) for c in r.columns))

    # -- runs ---------------------------------------------------------------------------------------------
    def upsert_run(
        self,
        run_id: str,
        *,
        algo: str,
        env: str,
        seed: int,
        config: dict,
        total_steps: int,
        suite: str | None = None,
        status: str = "queued",
    ) -> dict:
        """Insert a run if missing; if present and not done, refresh its config/total_steps (keeps step/status).

        Returns the run's current row.
        """
        if status not in STATUSES:
            raise ValueError(f"unknown status {status!r}; expected one of {STATUSES}")
        r = runs_table

        changes: dict[str, Any] = {"config": config, "total_steps": int(total_steps)}
        if suite is not None:
            changes["suite"] = suite
        new = {"id": run_id, "algo": algo, "env": env, "seed": int(seed), "status": status, "step": 0}

        def txn(conn: Connection) -> dict:
            ins = self._upsert_insert(r).values(**new, **changes, created=_utcnow())
            if conn.execute(ins.on_conflict_do_nothing(index_elements=["id"])).rowcount == 0:
                conn.execute(sa.update(r).where(r.c.id == run_id, r.c.status != "done").values(**changes))
            return dict(conn.execute(sa.select(r).where(r.c.id == run_id)).mappings().one())

        return self._write(txn)

    def get_run(self, run_id: str) -> dict | None:
        rows = self._read(self._runs_query().where(runs_table.c.id == run_id), runs_table)
        return rows[0] if rows else None

    def runs(self, status: str | Iterable[str] | None = None) -> list[dict]:
        """All runs (sorted by id), optionally only those with the given status or statuses."""
        query = self._runs_query().order_by(runs_table.c.id)
        if status is not None:
            wanted = [status] if isinstance(status, str) else list(status)
            query = query.where(runs_table.c.status.in_(wanted))
        return self._read(query, runs_table)

    def _update_run(self, run_id: str, **values: Any) -> None:
        stmt = sa.update(runs_table).where(runs_table.c.id == run_id).values(**values)
        if self._write(lambda conn: conn.execute(stmt).rowcount) == 0:
            raise KeyError(f"no run {run_id!r}")

    def mark_running(self, run_id: str, host: str, versions: dict) -> None:
        self._update_run(
            run_id,
            status="running",
            host=host,
            versions=versions,
            started=_utcnow(),
            finished=None,
            error=None,
        )

    def mark_done(self, run_id: str) -> None:
        self._update_run(run_id, status="done", finished=_utcnow(), error=None, owner=None, heartbeat=None)

    def mark_failed(self, run_id: str, error: str, status: str = "failed", step: int | None = None) -> None:
        """Record a crash (``status="failed"``) or a divergence (``status="diverged"``)."""
        if status not in ("failed", "diverged"):
            raise ValueError(f"mark_failed status must be 'failed' or 'diverged', got {status!r}")
        values: dict[str, Any] = {"status": status, "error": error, "finished": _utcnow(), "owner": None,
                                  "heartbeat": None}
        if step is not None:
            values["step"] = int(step)
        self._update_run(run_id, **values)

    def set_checkpoint(self, run_id: str, path: str) -> None:
        """Record where the run's checkpoint lives (any process resuming it looks there first)."""
        self._update_run(run_id, checkpoint=path)

    def has_run_stats(self, run_id: str) -> bool:
        t = run_stats_table
        return bool(self._read(sa.select(t.c.name).where(t.c.run_id == run_id).limit(1), t))

    def set_step(self, run_id: str, step: int) -> None:
        """Record the last completed environment step (the resume point)."""
        self._update_run(run_id, step=int(step))

    # -- metrics and stats --------------------------------------------------------------------------------
    def _upsert_values(self, table: sa.Table, rows: list[dict]) -> None:
        if not rows:
            return
        keys = [c.name for c in table.primary_key.columns]
        ins = self._upsert_insert(table)
        stmt = ins.on_conflict_do_update(index_elements=keys, set_={c.name: ins.excluded[c.name] for c in table.columns
                                                                    if not c.primary_key})
        self._write(lambda conn: conn.execute(stmt, rows))

    def log_metrics(self, run_id: str, step: int, values: dict[str, float | None]) -> None:
        """Store one row per metric at ``step``; logging the same (step, name) again replaces the value."""
        step = int(step)
        self._upsert_values(
            metrics_table,
            [{"run_id": run_id, "step": step, "name": k, "value": _as_value(v)} for k, v in values.items()],
        )

    def metric_steps(self, run_id: str, name: str = "eval_return") -> set[int]:
        """The steps at which ``run_id`` has a row for metric ``name``."""
        m = metrics_table
        rows = self._read(sa.select(m.c.step).where(m.c.run_id == run_id, m.c.name == name), m)
        return {int(r["step"]) for r in rows}

    def truncate_metrics(self, run_id: str, after_step: int) -> int:
        """Delete metric rows with ``step > after_step`` (at resume); returns how many were deleted."""
        m = metrics_table
        stmt = sa.delete(m).where(m.c.run_id == run_id, m.c.step > int(after_step))
        return self._write(lambda conn: conn.execute(stmt).rowcount)

    def log_run_stats(self, run_id: str, values: dict[str, float | None]) -> None:
        """Store per-run scalars (totals, averages); a name logged again replaces its value."""
        self._upsert_values(
            run_stats_table, [{"run_id": run_id, "name": k, "value": _as_value(v)} for k, v in values.items()]
        )

    # -- run events ----------------------------------------------------------------------------------------
    def log_event(self, run_id: str, message: str) -> None:
        t = run_events_table
        self._write(lambda conn: conn.execute(sa.insert(t).values(run_id=run_id, time=_utcnow(), message=message)))

    def events(self, run_id: str | None = None) -> list[dict]:
        t = run_events_table
        query = sa.select(t).order_by(t.c.id)
        return self._read(query if run_id is None else query.where(t.c.run_id == run_id), t)

    # -- reference scores (normalisation of the leaderboard's aggregates) -------------------------------------
    def set_reference_score(self, env: str, kind: str, value: float, detail: dict | None = None) -> None:
        """Store a measured reference score; a read-only store keeps it for its own reads and writes nothing."""
        if self.read_only:
            self._scores[(env, kind)] = {"value": float(value), "detail": detail or {}}
            return
        self._upsert_values(reference_scores_table,
                            [{"env": env, "kind": kind, "value": float(value), "detail": detail}])

    def reference_scores(self, kind: str = "random") -> dict[str, dict]:
        """env -> {"value": float, "detail": dict} of every stored score of ``kind``."""
        t = reference_scores_table
        rows = self._read(sa.select(t).where(t.c.kind == kind), t)
        stored = {r["env"]: {"value": r["value"], "detail": r["detail"] or {}} for r in rows}
        return stored | {env: score for (env, k), score in self._scores.items() if k == kind and env not in stored}

    # -- Optuna trials (bench tune) -------------------------------------------------------------------------
    def link_trial_run(self, study: str, trial: int, run_id: str) -> None:
        """Record that trial ``trial`` of Optuna study ``study`` ran ``run_id`` (idempotent)."""
        t = trial_runs_table
        ins = self._upsert_insert(t).values(study=study, trial=int(trial), run_id=run_id)
        self._write(lambda conn: conn.execute(ins.on_conflict_do_nothing(index_elements=["study", "trial", "run_id"])))

    def trial_runs(self, study: str) -> list[dict]:
        """``{"trial", "run_id"}`` rows of ``study``, sorted by trial and run id."""
        t = trial_runs_table
        query = sa.select(t.c.trial, t.c.run_id).where(t.c.study == study).order_by(t.c.trial, t.c.run_id)
        return self._read(query, t)
