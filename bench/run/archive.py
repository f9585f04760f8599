"""A SQLite run database packed into one xz file, and back (``bench db pack`` / ``bench db unpack``).

The committed campaign keeps its database as ``overbench.db.xz`` (DESIGN §5): a VACUUMed SQLite file
compresses ~9× (the 160-run core part: 7.6 MB → 0.83 MB), which keeps ``results/`` under its size
guide and every commit of a new campaign part from adding a full copy of the database to git history.
The working copy ``overbench.db`` beside it is what ``bench run`` resumes and the reports read; git
ignores it.

Both directions write a temporary file in the target's folder and rename it over the target, so an
interrupted pack or unpack leaves the old file whole; ``unpack`` never replaces a database that is
there unless asked (it may hold runs the packed copy does not).
"""

from __future__ import annotations

import lzma
import os
import shutil
import sqlite3
import tempfile
from contextlib import closing
from pathlib import Path

SUFFIX = ".xz"


class ArchiveError(ValueError):
    """A pack or unpack that cannot be done; the message is one line naming the file and the way out."""


def packed_path(db_file: str | os.PathLike) -> Path:
    """``overbench.db`` → ``overbench.db.xz``."""
    return Path(f"{os.fspath(db_file)}{SUFFIX}")


def _temp_beside(target: Path, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=target.parent)
    os.close(fd)
    return Path(name)


def pack(db_file: str | os.PathLike, dest: str | os.PathLike | None = None, preset: int = 6) -> Path:
    """Snapshot the SQLite database ``db_file`` (consistent even while another process writes to it:
    SQLite's online backup), VACUUM the snapshot, and write it xz-compressed to ``dest``
    (default ``<db_file>.xz``). Returns ``dest``. The database itself is not changed."""
    src = Path(db_file)
    if not src.is_file():
        raise ArchiveError(f"no database file at {src} to pack")
    out = Path(dest) if dest is not None else packed_path(src)
    snapshot = _temp_beside(out, ".db")
    packed = _temp_beside(out, SUFFIX)
    try:
        with closing(sqlite3.connect(src)) as source, closing(sqlite3.connect(snapshot)) as copy:
            source.backup(copy)
            copy.execute("PRAGMA journal_mode=DELETE")  # one self-contained file, no -wal beside it
            copy.execute("VACUUM")
        with open(snapshot, "rb") as f, lzma.open(packed, "wb", preset=preset) as z:
            shutil.copyfileobj(f, z, 1 << 20)
        os.replace(packed, out)
    except sqlite3.DatabaseError as e:
        raise ArchiveError(f"cannot pack {src}: {e}") from None
    finally:
        snapshot.unlink(missing_ok=True)
        packed.unlink(missing_ok=True)
    return out


def unpack(db_file: str | os.PathLike, source: str | os.PathLike | None = None, force: bool = False) -> Path:
    """Write the database packed in ``source`` (default ``<db_file>.xz``) to ``db_file``, after
    checking it is a whole SQLite database. Refuses to replace an existing ``db_file`` unless
    ``force``. Returns ``db_file``."""
    dst = Path(db_file)
    src = Path(source) if source is not None else packed_path(dst)
    if not src.is_file():
        raise ArchiveError(f"no packed database at {src} to unpack")
    if dst.exists() and not force:
        raise ArchiveError(f"{dst} exists and may hold runs that {src.name} does not; "
                           "pass --force to replace it with the packed copy")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_beside(dst, ".db")
    try:
        with lzma.open(src, "rb") as z, open(tmp, "wb") as f:
            shutil.copyfileobj(z, f, 1 << 20)
        with closing(sqlite3.connect(f"file:{tmp}?mode=ro", uri=True)) as db:
            verdict = db.execute("PRAGMA integrity_check").fetchone()[0]
        if verdict != "ok":
            raise ArchiveError(f"{src} does not hold a whole SQLite database ({verdict})")
        for side in ("-wal", "-shm"):  # a stale log of the replaced database must not be replayed onto it
            Path(f"{dst}{side}").unlink(missing_ok=True)
        os.replace(tmp, dst)
    except (lzma.LZMAError, EOFError, sqlite3.DatabaseError) as e:
        raise ArchiveError(f"cannot unpack {src}: {e}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return dst
