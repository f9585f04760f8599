"""A study's storage and its trials' owners (``bench tune``): which storage URLs Optuna can use, opening one
with a heartbeat, and failing at once a trial whose process died on this host (re-enqueued with ``--retry-failed``).

An RDB storage (SQLite, PostgreSQL, MySQL) gets Optuna's heartbeat: a trial silent for ``3 × heartbeat`` s is
failed by the next process that looks; a journal file storage has none. Either way a RUNNING trial records its
owner (``host:pid``, :data:`OWNER_ATTR`), and a dead owner of this host is recognised at once, by the same rule
as a run's claim (:func:`bench.run.leases.dead_here`); the runs of a trial failed so are failed too
(:func:`release_failed_trials`: resumable, and no report counts them as running).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

from bench.tune.space import BadTuneInput

RDB_DIALECTS = ("sqlite", "postgresql", "mysql")


def journal_path(url: str) -> str | None:
    """The file of a journal storage (``journal:PATH`` or a path ending in ``.log``), else None."""
    if url.startswith("journal:"):
        return url[len("journal:"):].removeprefix("//") or None
    if "://" not in url and url.endswith(".log"):
        return url
    return None


def check_storage(url: str, write: bool = True) -> str:
    """``"journal"`` or the RDB dialect of ``url``; bad input unless it is one Optuna can use (a journal file:
    one that can be created or written, with ``write``). Writes nothing."""
    if journal_path(url) is not None:
        _check_journal(url, journal_path(url), write)
        return "journal"
    if url.startswith("journal:"):
        raise BadTuneInput("--storage journal: needs a file, e.g. journal:results/studies.log")
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    from bench.run.postgres import resolve

    url = resolve(url)  # postgresql:// → psycopg 3 when psycopg2 is absent
    try:
        dialect = make_url(url).get_backend_name()
    except ArgumentError:
        dialect = None
    if dialect not in RDB_DIALECTS:
        raise BadTuneInput(f"unknown storage scheme in --storage {url!r} (valid: sqlite:///PATH, postgresql://…, "
                           "mysql://…, journal:PATH or PATH.log for a journal file)")
    if dialect == "sqlite" and make_url(url).database in (None, "", ":memory:"):
        raise BadTuneInput(f"--storage {url}: an in-memory study cannot be resumed; give sqlite:///PATH")
    try:
        make_url(url).get_dialect().import_dbapi()
    except ImportError as exc:
        module = (getattr(exc, "name", None) or "").split(".")[0]
        package = DRIVER_PACKAGES.get(module, module or "the driver")
        raise BadTuneInput(f"--storage {url}: the {dialect} driver is not installed (no module {module!r}); "
                           f"pip install '{package}'") from None
    except Exception as exc:  # noqa: BLE001 - an unknown driver name (NoSuchModuleError) and the like
        raise BadTuneInput(f"--storage {url}: {_one_line(exc)}") from None
    return dialect


def _check_journal(url: str, path: str, write: bool) -> None:
    """Bad input if the journal file ``path`` is a folder, or (``write``) cannot be created or written."""
    p = Path(path).absolute()
    if p.is_dir():
        raise BadTuneInput(f"--storage {url}: {path} is a folder; give a file, e.g. journal:{Path(path) / 'studies.log'}")
    existing = next(q for q in (p, *p.parents) if q.exists())
    if existing != p and not existing.is_dir():
        raise BadTuneInput(f"--storage {url}: {existing} is a file, not a folder")
    if write and not os.access(existing, os.W_OK):
        why = "a read-only file system" if _read_only_fs(existing) else "not writable"
        raise BadTuneInput(f"--storage {url}: {existing} is {why}")


def _read_only_fs(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):
        return False


def check_not_foreign(url: str) -> None:
    """Bad input if the RDB storage ``url`` is another program's database (Optuna would add its tables to it):
    its tables must be Optuna's, or overbench's (:func:`bench.run.schema.schema_state`: ``bench tune`` keeps a
    study beside its runs by default). A SQLite file that does not exist yet is fine; nothing is created or written."""
    import sqlalchemy as sa

    from bench.run.postgres import resolve
    from bench.run.schema import ForeignDatabase, schema_state

    if journal_path(url) is not None:
        return
    parsed = sa.engine.make_url(resolve(url))
    if parsed.get_backend_name() == "sqlite" and not os.path.isfile(parsed.database or ""):
        return
    engine = sa.create_engine(parsed, poolclass=sa.pool.NullPool)
    try:
        with engine.connect() as conn:
            schema_state(conn, f"--storage {parsed.render_as_string(hide_password=True)}", "--storage")
    except ForeignDatabase as exc:
        raise BadTuneInput(str(exc).replace("is not an overbench database", "is another program's database")) from None
    except sa.exc.SQLAlchemyError:
        return  # unreachable or unreadable: open_storage says so in one line
    finally:
        engine.dispose()


def stored_studies(url: str) -> list[str] | None:
    """The study names an RDB storage holds, read without opening it through Optuna (which would create its
    tables); None for a journal storage. Bad input if it cannot be read."""
    import sqlalchemy as sa

    from bench.run.postgres import resolve

    if journal_path(url) is not None:
        return None
    engine = sa.create_engine(resolve(url), poolclass=sa.pool.NullPool)
    try:
        with engine.connect() as conn:
            if not sa.inspect(conn).has_table("studies"):
                return []
            return sorted(conn.execute(sa.text("SELECT study_name FROM studies")).scalars())
    except sa.exc.SQLAlchemyError as exc:
        raise BadTuneInput(f"cannot read --storage {url}: {_one_line(getattr(exc, 'orig', None) or exc)}") from None
    finally:
        engine.dispose()


STUDY_NAME_HELP = "a study name is one folder name under <out>/studies/ (no '/' or '\\', not '.' or '..')"


def check_study_name(name: str) -> str:
    """Bad input unless ``name`` is one path component (its summary goes to ``<out>/studies/<name>/``)."""
    if not name.strip() or name in (".", "..") or any(c in name for c in "/\\\0"):
        raise BadTuneInput(f"--study {name!r}: {STUDY_NAME_HELP}")
    return name


def check_db(url: str) -> None:
    """Bad input unless ``url`` is a run database ``bench run``'s store can open (SQLite or PostgreSQL, its
    driver installed); writes nothing (the storage is only touched once every input is checked)."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    from bench.run.engine import SUPPORTED_DIALECTS

    try:
        parsed = make_url(url)
    except (ArgumentError, ValueError):
        raise BadTuneInput(f"--db {url!r}: cannot parse the database URL (sqlite:///PATH or postgresql://…)") from None
    if parsed.get_backend_name() not in SUPPORTED_DIALECTS:
        raise BadTuneInput(f"--db {url}: unsupported run database {parsed.get_backend_name()!r}; "
                           "use sqlite:///PATH or postgresql://…")
    try:
        parsed.get_dialect().import_dbapi()
    except ImportError as exc:
        module = (getattr(exc, "name", None) or "").split(".")[0]
        raise BadTuneInput(f"--db {url}: the {parsed.get_backend_name()} driver is not installed (no module "
                           f"{module!r}); pip install '{DRIVER_PACKAGES.get(module, module or 'the driver')}'") from None
    except Exception as exc:  # noqa: BLE001 - an unknown driver name and the like
        raise BadTuneInput(f"--db {url}: {_one_line(exc)}") from None


DRIVER_PACKAGES = {"psycopg": "psycopg[binary]", "psycopg2": "psycopg2-binary", "MySQLdb": "mysqlclient",
                   "pymysql": "PyMySQL", "pg8000": "pg8000", "mysql": "mysql-connector-python",
                   "asyncpg": "asyncpg", "aiomysql": "aiomysql"}
"""The pip package of each database driver module SQLAlchemy may ask for."""


def _one_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def open_storage(url: str, heartbeat: int = 10, retries: int = 0):
    """An RDB storage with a heartbeat (a dead process's trial is failed after ``3 × heartbeat`` s and,
    with ``retries`` > 0, re-enqueued with the same parameters), or a journal file storage (no heartbeat)."""
    import optuna
    from optuna.storages import JournalStorage, RDBStorage
    from optuna.storages.journal import JournalFileBackend

    optuna.logging.set_verbosity(optuna.logging.WARNING)  # bench tune prints its own lines per trial
    path = journal_path(url)
    if path is not None:
        try:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            return JournalStorage(JournalFileBackend(path))
        except OSError as exc:
            raise BadTuneInput(f"cannot open --storage {url}: {exc.strerror or exc}") from None
    from sqlalchemy.engine import make_url

    from bench.run.postgres import resolve

    url = resolve(url)
    parsed = make_url(url)
    kwargs = {}
    if parsed.get_backend_name() == "sqlite":
        try:
            os.makedirs(os.path.dirname(os.path.abspath(parsed.database)), exist_ok=True)
        except OSError as exc:
            raise BadTuneInput(f"cannot open --storage {url}: {exc.strerror or exc}") from None
        kwargs = {"connect_args": {"timeout": 60}}
    callback = (lambda study, trial: retry(study, trial, retries)) if retries > 0 else None
    from sqlalchemy.exc import SQLAlchemyError

    with warnings.catch_warnings():  # heartbeat and retry are marked experimental
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        try:
            return RDBStorage(url, engine_kwargs=kwargs, heartbeat_interval=heartbeat,
                              grace_period=3 * heartbeat, heartbeat_stale_trial_callback=callback)
        except ImportError as exc:  # a driver (checked in check_storage; here for direct callers)
            raise BadTuneInput(f"--storage {url}: the database driver is not installed: {_one_line(exc)}") from None
        except SQLAlchemyError as exc:  # connection refused, bad credentials, a file that cannot be opened
            orig = getattr(exc, "orig", None) or exc
            raise BadTuneInput(f"cannot open --storage {url}: {_one_line(orig)}") from None


# -- trial owners: a dead process's trial is failed at once ----------------------------------------------------
OWNER_ATTR = "owner"
"""System attr of a running trial: ``host:pid`` of the process that runs it (set when the trial starts)."""


def this_owner() -> str:
    from bench.run.leases import host_id

    return f"{host_id()}:{os.getpid()}"


def dead_owner(owner: str | None) -> bool:
    """True if ``owner`` (``host:pid``) was a process on this host that no longer exists (the same rule
    as a run's claim, :func:`bench.run.leases.dead_here`)."""
    from bench.run.leases import dead_here

    return dead_here(owner)


def retry(study, trial, max_retry: int) -> bool:
    """Enqueue a failed ``trial`` again with the same parameters (as Optuna's
    ``RetryHeartbeatStaleTrialCallback``: ``failed_trial`` and ``retry_history`` system attrs), at most
    ``max_retry`` times per original trial; the dead owner is not copied. True if enqueued."""
    import optuna

    attrs = {k: v for k, v in trial.system_attrs.items() if k != OWNER_ATTR}
    attrs = {"failed_trial": trial.number, **attrs, "retry_history": [*attrs.get("retry_history", []), trial.number]}
    if max_retry < len(attrs["retry_history"]):
        return False
    study.add_trial(optuna.create_trial(state=optuna.trial.TrialState.WAITING, params=trial.params,
                                        distributions=trial.distributions, user_attrs=trial.user_attrs,
                                        system_attrs=attrs))
    return True


def fail_dead_owners(study, retries: int = 0) -> list[int]:
    """Fail every RUNNING trial whose owner is a dead process on this host (at once, without waiting for the
    heartbeat's grace period) and, with ``retries`` > 0, enqueue it again; the numbers of the failed trials."""
    from optuna.trial import TrialState

    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if not dead_owner(t.system_attrs.get(OWNER_ATTR)):
            continue
        try:
            if not study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL):
                continue
        except RuntimeError:  # finished meanwhile (another process got there first)
            continue
        failed.append(t.number)
        if retries > 0:
            retry(study, study._storage.get_trial(t._trial_id), retries)
    return failed


def release_runs(store, run_ids: list[str], why: str) -> list[str]:
    """Mark failed (resumable: a later trial or ``bench run --resume`` continues them) the runs of ``run_ids``
    that are neither finished nor held by a live process, so none reads "running" under a dead owner."""
    from bench.run.leases import live_owner

    released = []
    for rid in run_ids:
        row = store.get_run(rid) or {}
        if row.get("status") in ("queued", "running") and not live_owner(row):
            store.mark_failed(rid, why, step=row.get("step"))
            released.append(rid)
    return released


def release_failed_trials(study, store, numbers: set[int], name: str) -> None:
    """The runs of the trials in ``numbers`` that are FAIL now (their process died): :func:`release_runs`."""
    for t in study.get_trials(deepcopy=False):
        if t.number in numbers and t.state.name == "FAIL":
            run_ids = t.user_attrs.get("run_ids") or [r["run_id"] for r in store.trial_runs(name) if
                                                      r["trial"] == t.number]
            release_runs(store, run_ids, f"interrupted: the process of trial {t.number} of study {name} died")
