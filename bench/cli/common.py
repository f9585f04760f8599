"""What several commands check: the default database, a database that must exist, a writable folder, the
committed campaign's guard; and :class:`BadInput`, the one-line error (exit 2) every check raises."""

from __future__ import annotations

import os
from pathlib import Path


class BadInput(ValueError):
    """Bad command-line input: reported as one line, exit code 2."""


def default_db(out: str) -> str:
    return f"sqlite:///{os.path.join(out, 'overbench.db')}"


def require_db(db: str) -> None:
    """Bad input unless ``db`` names a database that exists (reading commands create nothing)."""
    from bench.run.engine import sqlite_file

    path = sqlite_file(db)
    if path is not None and (not path or not os.path.exists(path)):
        from bench.run.archive import packed_path
        from bench.run.shards import shards_dir

        if path and (packed_path(path).is_file() or shards_dir(path).is_dir()):
            raise BadInput(f"no database at {db}, but its packed copy is beside it: "
                           f"`bench db unpack --db {db}` first")
        raise BadInput(f"no database at {db} (run `bench run` first or pass --db)")


def writable_dir(path: str, flag: str = "--out") -> str:
    """Bad input unless ``path`` is, or can be created as, a writable directory (creates nothing)."""
    p = Path(path).absolute()
    existing = next(q for q in (p, *p.parents) if q.exists())
    if not existing.is_dir():
        where = "is a file" if existing == p else f"is inside a file ({existing})"
        raise BadInput(f"cannot use {flag} {path}: it {where}")
    if not os.access(existing, os.W_OK):
        raise BadInput(f"cannot use {flag} {path}: {existing} is not writable")
    return path


CAMPAIGN_MARKER = "CAMPAIGN"
"""A folder holding this file is the committed campaign: only `make campaign` (``--campaign``) adds runs."""


def guard_campaign(out: str, campaign: bool, db: str | None = None) -> None:
    """Bad input if ``out`` or the SQLite file of ``db`` lies in (or under) the committed campaign's folder."""
    from bench.run.engine import sqlite_file

    if campaign:
        return
    places = [Path(out)]
    path = sqlite_file(db) if db else None
    if path:
        places.append(Path(path).parent)
    for place in places:
        for folder in (place.absolute(), *place.absolute().parents):
            marker = folder / CAMPAIGN_MARKER
            if marker.exists():
                raise BadInput(f"{place} is inside the committed campaign ({marker}); only `make campaign` adds "
                               "runs there (use another --out/--db, e.g. the default results/)")
