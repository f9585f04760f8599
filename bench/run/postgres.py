"""PostgreSQL as the shared database of a cluster: which driver a bare ``postgresql://`` URL uses.

SQLAlchemy 2.0 maps ``postgresql://`` to psycopg2 (2.1 to psycopg 3); overbench's driver is psycopg 3 (the
``postgres`` extra: ``pip install 'overbench[postgres]'``). A bare URL uses psycopg 3 when psycopg2 is not
installed, so ``--db postgresql://…`` and ``--storage postgresql://…`` work with either SQLAlchemy and driver. Nothing
else about PostgreSQL is special: the schema (:mod:`bench.run.schema`) and every write
(:meth:`bench.run.storage.Store._write`, one transaction each; :func:`bench.run.leases.claim`, one
``UPDATE … WHERE`` that PostgreSQL re-checks on the locked row) are the same SQL as on SQLite.
"""

from __future__ import annotations

import importlib.util

from sqlalchemy.engine import URL, make_url


def with_available_driver(url: URL) -> URL:
    """``url`` with ``postgresql`` (no driver named) → ``postgresql+psycopg`` if psycopg2 is absent and psycopg is
    present; any other URL unchanged."""
    if url.drivername != "postgresql":
        return url
    if importlib.util.find_spec("psycopg2") is None and importlib.util.find_spec("psycopg") is not None:
        return url.set(drivername="postgresql+psycopg")
    return url


def resolve(url: str) -> str:
    """:func:`with_available_driver` on a URL string (unparsable strings are returned as they are)."""
    try:
        parsed = make_url(url)
    except Exception:  # noqa: BLE001 - the caller's own validation reports it
        return url
    fixed = with_available_driver(parsed)
    return url if fixed is parsed else fixed.render_as_string(hide_password=False)
