"""The run database's tables (SQLAlchemy Core; DESIGN.md §5), shared by :mod:`bench.run.storage` and
:mod:`bench.run.leases`, its schema version, and the check that a database is overbench's
(:func:`schema_state`) before anything is written to it."""

from __future__ import annotations

import json
from datetime import datetime, timezone
from typing import Any

import sqlalchemy as sa


# --------------------------------------------------------------------------------------------- column types
def _to_utc(value: datetime | None) -> datetime | None:
    if value is None:
        return None
    return value.replace(tzinfo=timezone.utc) if value.tzinfo is None else value.astimezone(timezone.utc)


class UTCDateTime(sa.TypeDecorator):
    """Timezone-aware UTC datetimes on every backend (SQLite stores naive UTC text; naive input = UTC)."""

    impl = sa.DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect) -> datetime | None:
        return _to_utc(value)

    def process_result_value(self, value: datetime | None, dialect) -> datetime | None:
        return _to_utc(value)


class JSONText(sa.TypeDecorator):
    """A dict stored as sorted-key JSON text (``default=str`` for paths, enums, numpy scalars)."""

    impl = sa.Text
    cache_ok = True

    def process_bind_param(self, value: Any, dialect) -> str | None:
        return None if value is None else json.dumps(value, sort_keys=True, default=str)

    def process_result_value(self, value: str | None, dialect) -> Any:
        return None if value is None else json.loads(value)


metadata = sa.MetaData()

runs_table = sa.Table(
    "runs",
    metadata,
    sa.Column("id", sa.Text, primary_key=True),
    sa.Column("algo", sa.Text, nullable=False),
    sa.Column("env", sa.Text, nullable=False),
    sa.Column("seed", sa.Integer, nullable=False),
    sa.Column("suite", sa.Text, nullable=True),
    sa.Column("config", JSONText, nullable=False),
    sa.Column("status", sa.Text, nullable=False, server_default="queued"),
    sa.Column("error", sa.Text, nullable=True),
    sa.Column("step", sa.Integer, nullable=False, server_default="0"),
    sa.Column("total_steps", sa.Integer, nullable=False),
    sa.Column("created", UTCDateTime, nullable=True),
    sa.Column("started", UTCDateTime, nullable=True),
    sa.Column("finished", UTCDateTime, nullable=True),
    sa.Column("host", sa.Text, nullable=True),
    sa.Column("versions", JSONText, nullable=True),
    sa.Column("owner", sa.Text, nullable=True),  # the process training it (bench.run.leases)
    sa.Column("heartbeat", UTCDateTime, nullable=True),  # its owner's last sign of life
    sa.Column("checkpoint", sa.Text, nullable=True),  # where its checkpoint lives
    sa.Index("ix_runs_algo_env", "algo", "env"),
)
ADDED_COLUMNS = {"owner": "TEXT", "heartbeat": "TIMESTAMP", "checkpoint": "TEXT"}
"""Columns added after the first schema: an older database gets them on open (``ALTER TABLE ... ADD``)."""

run_events_table = sa.Table(
    "run_events",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("run_id", sa.Text, nullable=False, index=True),
    sa.Column("time", UTCDateTime, nullable=False),
    sa.Column("message", sa.Text, nullable=False),
)
"""What a reader of a run must know that is not a metric: a corrupt checkpoint, a restart, a lost claim."""

trial_runs_table = sa.Table(  # bench tune: which runs a trial of an Optuna study ran (its seeds)
    "trial_runs",
    metadata,
    sa.Column("study", sa.Text, primary_key=True),
    sa.Column("trial", sa.Integer, primary_key=True),
    sa.Column("run_id", sa.Text, sa.ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True),
)

metrics_table = sa.Table(
    "metrics",
    metadata,
    sa.Column("run_id", sa.Text, sa.ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("step", sa.Integer, primary_key=True),
    sa.Column("name", sa.Text, primary_key=True),
    sa.Column("value", sa.Float, nullable=True),
)

run_stats_table = sa.Table(
    "run_stats",
    metadata,
    sa.Column("run_id", sa.Text, sa.ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("name", sa.Text, primary_key=True),
    sa.Column("value", sa.Float, nullable=True),
)

schema_table = sa.Table(  # one row: the schema version this database was last brought up to
    "overbench_schema",
    metadata,
    sa.Column("version", sa.Integer, primary_key=True),
)
SCHEMA_VERSION = 2
"""Version of the tables above. 1: a database from before :data:`schema_table` existed (recognised by its
``runs`` columns; it may lack :data:`ADDED_COLUMNS`). 2: ``overbench_schema`` holds the version."""

reference_scores_table = sa.Table(
    "reference_scores",
    metadata,
    sa.Column("env", sa.Text, primary_key=True),
    sa.Column("kind", sa.Text, primary_key=True),  # "random": measured by bench.measure.reference
    sa.Column("value", sa.Float, nullable=False),
    sa.Column("detail", JSONText, nullable=True),  # how it was measured (episodes, seed, std, versions)
)


# --------------------------------------------------------------------------------------------- whose database
OPTUNA_TABLES = frozenset({
    "alembic_version", "studies", "study_directions", "study_system_attributes", "study_user_attributes",
    "trial_heartbeats", "trial_intermediate_values", "trial_params", "trial_system_attributes",
    "trial_user_attributes", "trial_values", "trials", "version_info"})
"""An Optuna RDB storage's tables: ``bench tune`` keeps its study in the run database by default."""


def _theirs(flag: str) -> str:
    return "an Optuna storage" if flag == "--storage" else "an overbench database"


class ForeignDatabase(ValueError):
    """The database belongs to another program (or a newer overbench): nothing may be written to it."""


def schema_state(conn: sa.Connection, where: str, flag: str = "--db") -> str:
    """``"new"`` (no overbench table yet), ``"old"`` (an overbench database to bring up to
    :data:`SCHEMA_VERSION`) or ``"current"``; raise :class:`ForeignDatabase` (one line naming ``where``) for a
    database another program's tables fill, or one a newer overbench wrote (``flag``: the option that named it, for
the message). Only reads."""
    insp = sa.inspect(conn)
    version = None
    tables = {t for t in insp.get_table_names() if not t.startswith("sqlite_")}
    ours = {name: table for name, table in metadata.tables.items() if name in tables}
    if schema_table.name in ours:
        versions = [int(v) for v in conn.execute(sa.select(schema_table.c.version)).scalars()]
        version = max(versions, default=0)
        if version > SCHEMA_VERSION:
            raise ForeignDatabase(f"{where} was written by a newer overbench (schema {version}; this one knows up "
                                  f"to {SCHEMA_VERSION}): upgrade overbench to use it")
    for name, table in ours.items():
        have = {c["name"] for c in insp.get_columns(name)}
        want = {c.name for c in table.columns} - (set(ADDED_COLUMNS) if name == "runs" else set())
        if not want <= have:
            missing = sorted(want - have)
            shown = ", ".join(missing[:4]) + (", …" if len(missing) > 4 else "")
            raise ForeignDatabase(f"{where} is not an overbench database: its table {name!r} lacks overbench's "
                                  f"columns ({shown}); give {flag} a new file or {_theirs(flag)}")
    others = sorted(tables - set(metadata.tables) - OPTUNA_TABLES)
    if others and runs_table.name not in ours:
        shown = ", ".join(others[:5]) + (f" and {len(others) - 5} more" if len(others) > 5 else "")
        raise ForeignDatabase(f"{where} is not an overbench database (it holds other tables: {shown}); "
                              f"give {flag} a new file or {_theirs(flag)}")
    if not ours:
        return "new"
    complete = set(ours) == set(metadata.tables) and {c["name"] for c in insp.get_columns("runs")} >= set(ADDED_COLUMNS)
    return "current" if complete and schema_table.name in ours and version == SCHEMA_VERSION else "old"
