"""Database URLs and engines for the run database (:class:`bench.run.storage.Store`), and the errors a URL or a
full disk give.

One URL (``sqlite:///results/overbench.db``, or ``postgresql://...`` on a cluster) names the database. SQLite
connections are never pooled (``NullPool``, so nothing crosses a ``fork``), wait up to 30 s for a lock, and
start write transactions with ``BEGIN IMMEDIATE`` (a read-then-write transaction cannot deadlock). A connection
itself writes nothing: WAL mode is switched on by the store once the database is known to be overbench's
(:func:`bench.run.schema.schema_state`), and a read-only store (the reading commands) never switches it.
"""

from __future__ import annotations

import errno
import os
import shutil
import weakref
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy import event
from sqlalchemy.engine import Connection, Engine, make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError, OperationalError
from sqlalchemy.pool import NullPool, StaticPool

SUPPORTED_DIALECTS = ("sqlite", "postgresql")


class BadDatabaseURL(ValueError):
    """The database URL cannot be used (unparsable, unsupported dialect, unwritable SQLite path, a database that
    is not overbench's)."""


class NoSpace(OSError):
    """A write found its file system full: ``str()`` is the one line ``no space left on <path>`` (``message``:
    that line as a run's error recorded it)."""

    PREFIX = "no space left on "

    def __init__(self, where: str | os.PathLike = "", what: str = "", message: str | None = None):
        super().__init__(errno.ENOSPC, message or f"{self.PREFIX}{where}" + (f" ({what})" if what else ""))

    def __str__(self) -> str:
        return self.strerror


DISK_FULL_ERRNOS = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))


def is_disk_full(err: BaseException) -> bool:
    """True for ENOSPC/EDQUOT, SQLite's ``database or disk is full`` and PostgreSQL's ``DiskFull`` (53100)."""
    if isinstance(err, OSError) and err.errno in DISK_FULL_ERRNOS:
        return True
    orig = getattr(err, "orig", None) or err
    msg = str(orig).lower()
    return ("database or disk is full" in msg or "no space left on device" in msg
            or getattr(orig, "sqlstate", None) == "53100" or getattr(orig, "pgcode", None) == "53100")


def is_locked(err: DBAPIError) -> bool:
    """A transient conflict with another writer (SQLite lock, PostgreSQL deadlock/serialization failure)."""
    msg = str(err.orig).lower()
    return isinstance(err, OperationalError) and any(
        s in msg for s in ("locked", "busy", "deadlock", "could not serialize")
    )


def is_create_race(err: DBAPIError) -> bool:
    """Lock, or another process created the same table between our check and our CREATE."""
    msg = str(err.orig).lower()
    return is_locked(err) or "already exists" in msg or "duplicate key" in msg


def one_line(err: BaseException) -> str:
    text = str(getattr(err, "orig", None) or err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _sqlite_file(url: sa.URL) -> str:
    """The file of a parsed SQLite URL, '' for an in-memory database."""
    db = url.database or ""
    return "" if db == ":memory:" or db.startswith("file::memory:") else db


def sqlite_file(url: str) -> str | None:
    """The file of a SQLite URL ('' for an in-memory database); None for other backends."""
    try:
        parsed = make_url(url)
    except (ArgumentError, ValueError):
        raise BadDatabaseURL(f"cannot parse database URL {url!r}") from None
    return _sqlite_file(parsed) if parsed.get_backend_name() == "sqlite" else None


def _sqlite_engine(url: sa.URL, read_only: bool) -> Engine:
    """An engine for a SQLite URL: busy timeout and ``BEGIN IMMEDIATE`` for write transactions. Read-only: the
    file must exist, nothing is created."""
    db = _sqlite_file(url)
    in_memory = not db
    if not in_memory:
        path = Path(db)
        if read_only:
            if not path.is_file():
                raise BadDatabaseURL(f"no database file at {path}")
        else:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise BadDatabaseURL(f"cannot create directory {path.parent} for {url}: {e.strerror}") from None
            if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
                raise BadDatabaseURL(f"SQLite file {path} is not writable")
    engine = sa.create_engine(
        url,
        connect_args={"timeout": 30, "check_same_thread": False},
        poolclass=StaticPool if in_memory else NullPool,
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record) -> None:  # per-connection settings only: nothing is written here
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (see _on_begin)
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA busy_timeout=30000")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        write = conn.get_execution_options().get("overbench_write", False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if write else "BEGIN")

    return engine


def make_engine(url: str, read_only: bool = False) -> Engine:
    """Validate ``url`` and build an engine for it; raises ``BadDatabaseURL`` with a one-line message."""
    try:
        parsed = make_url(url)
    except (ArgumentError, ValueError):
        raise BadDatabaseURL(f"cannot parse database URL {url!r}") from None
    from bench.run.postgres import with_available_driver

    parsed = with_available_driver(parsed)  # postgresql:// → psycopg 3 when psycopg2 is absent
    backend = parsed.get_backend_name()
    if backend not in SUPPORTED_DIALECTS:
        raise BadDatabaseURL(f"unsupported database {backend!r}; use sqlite:///PATH or postgresql://...")
    try:
        if parsed.get_dialect().is_async:
            raise BadDatabaseURL(f"async driver {parsed.drivername!r} is not supported; use a sync driver")
        if backend == "sqlite":
            return _sqlite_engine(parsed, read_only)
        timeout = {"timeout": 30} if parsed.get_driver_name() == "pg8000" else {"connect_timeout": 30}
        engine = sa.create_engine(parsed, pool_pre_ping=True, connect_args=timeout)
    except (NoSuchModuleError, ImportError) as e:
        raise BadDatabaseURL(f"no driver for {parsed.drivername!r}: {one_line(e)}") from None
    if hasattr(os, "register_at_fork"):  # a forked child must not reuse the parent's pooled sockets
        ref = weakref.ref(engine)
        os.register_at_fork(after_in_child=lambda: (e := ref()) is not None and e.dispose(close=False))
    return engine


def set_wal(engine: Engine) -> None:
    """Switch a SQLite file to WAL mode (persistent in the file; a no-op when it is in WAL mode already)."""
    if engine.dialect.name != "sqlite" or not _sqlite_file(engine.url):
        return
    raw = engine.raw_connection()
    try:
        cur = raw.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.close()
    finally:
        raw.close()


def space_place(engine: Engine) -> str:
    """Where a full disk of this database is: the SQLite file's folder, else the server."""
    path = _sqlite_file(engine.url) if engine.dialect.name == "sqlite" else None
    if path:
        return str(Path(path).absolute().parent)
    return f"the database server of {engine.url.render_as_string(hide_password=True)}"


NEARLY_FULL = 256 * 2**10
"""Free bytes below which an I/O error of SQLite is taken for a full disk (it cannot create its ``-shm`` file:
``disk I/O error``, not ``database or disk is full``)."""


def no_space(engine: Engine, err: BaseException) -> NoSpace | None:
    """The :class:`NoSpace` that ``err`` of a statement on ``engine`` is (a full disk), else None."""
    path = _sqlite_file(engine.url) if engine.dialect.name == "sqlite" else None
    full = is_disk_full(err)
    if not full and path:
        orig = getattr(err, "orig", None) or err
        io_error = (getattr(orig, "sqlite_errorname", "") or "").startswith("SQLITE_IOERR") or (
            "disk i/o error" in str(orig).lower())
        try:
            full = io_error and shutil.disk_usage(Path(path).absolute().parent).free < NEARLY_FULL
        except OSError:
            full = False
    if not full:
        return None
    return NoSpace(space_place(engine), f"the database {Path(path).name}" if path else "")
