"""A SQLite run database packed for git, and back (``bench db pack`` / ``bench db unpack``): two layouts.

**Shards** (:mod:`bench.run.shards`, DESIGN §5): append-only, byte-deterministic files in ``<db folder>/shards/``,
one per algorithm × task for the runs finished since the last pack; ``unpack`` merges them into the working
database. :func:`pack_db` writes them unless the folder holds only the single file below.

**One file** (this module's :func:`pack` / :func:`unpack`), the layout of the 5,000-step campaign: its database as
``overbench.db.xz``: a VACUUMed SQLite file
compresses ~9× (the 160-run core part: 7.6 MB → 0.83 MB), which keeps ``results/`` under its size
guide and every commit of a new campaign part from adding a full copy of the database to git history.
The working copy ``overbench.db`` beside it is what ``bench run`` resumes and the reports read; git
ignores it.

Both directions write a temporary file in the target's folder and rename it over the target, so an
interrupted pack or unpack leaves the old file whole, and neither replaces a file holding runs the
other lacks unless forced: a working copy with unpacked runs is never overwritten by ``unpack``, a
newer packed copy (pulled with git) never by ``pack`` of a stale working copy. A working copy with a live
claim (a run a process is training: a heartbeat younger than the lease, :mod:`bench.run.leases`) is never
replaced, forced or not. The check sees claims, not grids: a ``bench run`` between two runs (or still
registering its grid) holds none, so stop a grid before unpacking over its database.
"""

from __future__ import annotations

import lzma
import os
import shutil
import sqlite3
import tempfile
from contextlib import closing
from datetime import datetime, timezone
from pathlib import Path

from bench.run.leases import LEASE_S, live_owner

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


def _publish(tmp: Path, target: Path) -> None:
    """Rename ``tmp`` over ``target`` with the permissions a new file gets (mkstemp makes it 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, target)


def _read_only(db: Path) -> sqlite3.Connection:
    """``db`` opened read-only (a ``file:`` URI with the path escaped: a ``#`` or ``?`` in it stays a path)."""
    return sqlite3.connect(Path(db).absolute().as_uri() + "?mode=ro", uri=True)


def _progress(db: Path) -> dict[str, str]:
    """run id -> status of every run in the SQLite file ``db`` (none when it has no runs table)."""
    with closing(_read_only(db)) as c:
        try:
            return dict(c.execute("SELECT id, status FROM runs"))
        except sqlite3.OperationalError:  # no runs table yet
            return {}


def _live_claims(db: Path) -> list[tuple[str, float]]:
    """``(run id, seconds since its heartbeat)`` of the runs in ``db`` that a live process holds: not
    finished (done or diverged: what :func:`bench.run.leases.claim` refuses; a failed run being retried is
    claimed while it still reads failed), with an owner whose heartbeat is younger than the lease
    (:func:`bench.run.leases.live_owner`: a claim of a process that is gone from this host is not live).
    A database that cannot be read is an error, not "no claims"."""
    try:
        with closing(_read_only(db)) as c:
            rows = c.execute("SELECT id, owner, heartbeat FROM runs WHERE owner IS NOT NULL AND heartbeat IS NOT "
                             "NULL AND status NOT IN ('done', 'diverged')").fetchall()
    except sqlite3.DatabaseError as e:
        if "no such table" in str(e) or "no such column" in str(e):  # no runs yet, or a schema without claims
            return []
        raise ArchiveError(f"cannot read {db} to check that no grid is writing it: {e}") from None
    now, live = datetime.now(timezone.utc), []
    for run_id, owner, beat in rows:
        try:
            beat_at = datetime.fromisoformat(beat).replace(tzinfo=timezone.utc)  # stored as naive UTC
        except (TypeError, ValueError):
            continue
        if live_owner({"owner": owner, "heartbeat": beat_at}):
            live.append((run_id, (now - beat_at).total_seconds()))
    return sorted(live)


def _gained(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """Runs ``a`` has that ``b`` would lose if ``a`` were replaced by it: absent from ``b``, or done in
    ``a`` but not in ``b``."""
    return sorted(r for r, status in a.items() if r not in b or (status == "done" and b[r] != "done"))


def _decompressed(src: Path, beside: Path) -> Path:
    """``src`` decompressed into a temporary file beside ``beside``, checked to be a whole database."""
    tmp = _temp_beside(beside, ".db")
    try:
        with lzma.open(src, "rb") as z, open(tmp, "wb") as f:
            shutil.copyfileobj(z, f, 1 << 20)
        with closing(_read_only(tmp)) as db:
            verdict = db.execute("PRAGMA integrity_check").fetchone()[0]
        if verdict != "ok":
            raise ArchiveError(f"{src} does not hold a whole SQLite database ({verdict})")
    except (lzma.LZMAError, EOFError, sqlite3.DatabaseError) as e:
        tmp.unlink(missing_ok=True)
        raise ArchiveError(f"cannot unpack {src}: {e}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def pack_db(db_file: str | os.PathLike, force: bool = False) -> str:
    """``bench db pack``: new shards (:func:`bench.run.shards.pack`), or, in a folder that holds a single packed
    file and no shards, that file rewritten (:func:`pack`). Returns what was done, one line."""
    from bench.run import shards

    db = Path(db_file)
    folder = shards.shards_dir(db)
    if packed_path(db).is_file() and not folder.is_dir():
        out = pack(db, force=force)
        return f"written: {out} ({out.stat().st_size / 1e6:.2f} MB)"
    written, before = shards.pack(db, folder)
    total = sum(p.stat().st_size for p in shards.shard_files(folder)) / 1e6
    if not written:
        return (f"{folder}: every finished run of {db} is packed already ({before} run(s), {total:.2f} MB): "
                "nothing written")
    names = ", ".join(p.name for p in written[:3]) + (f" and {len(written) - 3} more" if len(written) > 3 else "")
    return f"written: {len(written)} shard(s) in {folder} ({names}); the shards hold {total:.2f} MB"


def unpack_db(db_file: str | os.PathLike, force: bool = False) -> str:
    """``bench db unpack``: the single packed file (:func:`unpack`) if there is one, then every shard merged
    (:func:`bench.run.shards.merge`). Returns what was done, one line per layout."""
    from bench.run import shards

    db = Path(db_file)
    folder = shards.shards_dir(db)
    single, sharded = packed_path(db).is_file(), bool(folder.is_dir() and shards.shard_files(folder))
    if not (single or sharded):
        raise ArchiveError(f"no packed database beside {db} (neither {packed_path(db).name} nor shards in {folder})")
    said = [unpack(db, force=force)[1]] if single else []
    if sharded:
        taken, kept, files = shards.merge(db, folder, force=force, check_claims=_refuse_live)
        said.append(f"merged {taken} run(s) from {files} shard(s) in {folder} into {db}" + (
            f" ({kept} already there)" if kept else "") if taken else
            f"{db} has every run of the {files} shard(s) in {folder} ({kept}): left as it is")
    return "; ".join(said)


def _refuse_live(db: Path) -> None:
    """The live-claim guard: an error if a live process holds a run of ``db`` (see :func:`unpack`)."""
    if db.is_file() and (live := _live_claims(db)):
        run_id, age = live[0]
        raise ArchiveError(f"{db} is being written by a running grid ({len(live)} run(s) claimed, e.g. "
                           f"{run_id}, heartbeat {age:.0f} s ago): stop it (or wait {LEASE_S:.0f} s after it "
                           "stops) and unpack again; --force does not override this")


def _some(ids: list[str]) -> str:
    return f"{len(ids)} run(s), e.g. {ids[0]}"


def pack(db_file: str | os.PathLike, dest: str | os.PathLike | None = None, preset: int = 6,
         force: bool = False) -> Path:
    """Snapshot the SQLite database ``db_file`` (consistent even while another process writes to it:
    SQLite's online backup), VACUUM the snapshot, and write it xz-compressed to ``dest``
    (default ``<db_file>.xz``). Returns ``dest``. The database itself is not changed.

    An existing ``dest`` with runs ``db_file`` lacks or has not finished (a newer packed copy, e.g.
    pulled with git, beside a stale working copy) is not replaced unless ``force``."""
    src = Path(db_file)
    if not src.is_file():
        raise ArchiveError(f"no database file at {src} to pack")
    out = Path(dest) if dest is not None else packed_path(src)
    if out.is_file() and not force:
        old = _decompressed(out, out)
        try:
            lost = _gained(_progress(old), _progress(src))
        finally:
            old.unlink(missing_ok=True)
        if lost:
            raise ArchiveError(f"{out} holds {_some(lost)}, that {src} lacks or has not finished (a newer packed "
                               f"copy?): `bench db unpack` takes it if the database has nothing it lacks; "
                               "--force replaces it")
    snapshot = _temp_beside(out, ".db")
    packed = _temp_beside(out, SUFFIX)
    try:
        with closing(sqlite3.connect(src)) as source, closing(sqlite3.connect(snapshot)) as copy:
            source.backup(copy)
            copy.execute("PRAGMA journal_mode=DELETE")  # one self-contained file, no -wal beside it
            copy.execute("VACUUM")
        with open(snapshot, "rb") as f, lzma.open(packed, "wb", preset=preset) as z:
            shutil.copyfileobj(f, z, 1 << 20)
        _publish(packed, out)
    except sqlite3.DatabaseError as e:
        raise ArchiveError(f"cannot pack {src}: {e}") from None
    finally:
        snapshot.unlink(missing_ok=True)
        packed.unlink(missing_ok=True)
    return out


def unpack(db_file: str | os.PathLike, source: str | os.PathLike | None = None,
           force: bool = False) -> tuple[Path, str]:
    """Bring the database ``db_file`` up to the copy packed in ``source`` (default ``<db_file>.xz``),
    checked to be a whole SQLite database. Returns ``(db_file, what was done)``.

    Without ``force`` an existing ``db_file`` is replaced only when that loses nothing: when the packed
    copy has every run it has, each at least as far (done stays done). It is left as it is when the
    packed copy has nothing it lacks (up to date, or ahead: its runs are not packed yet), and the two
    having each gained runs the other lacks is an error. ``force`` replaces it in any case. Never
    replace the database of a grid that is running: a replace (forced or not) of a ``db_file`` with a live
    claim is an error (a grid between two runs holds none); leaving it as it is is not (``make campaign-report``
    during a campaign)."""
    dst = Path(db_file)
    src = Path(source) if source is not None else packed_path(dst)
    if not src.is_file():
        raise ArchiveError(f"no packed database at {src} to unpack")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = _decompressed(src, dst)
    try:
        if dst.exists() and not force:
            theirs, mine = _progress(tmp), _progress(dst)
            new, lost = _gained(theirs, mine), _gained(mine, theirs)
            if lost and new:
                raise ArchiveError(f"{dst} and {src.name} have each gained runs the other lacks ({dst.name}: "
                                   f"{_some(lost)}; {src.name}: {_some(new)}); --force takes the packed copy")
            if not new:
                return dst, f"{dst} is up to date with {src.name}" + (
                    f" and ahead by {_some(lost)}" if lost else "") + ": left as it is"
        _refuse_live(dst)  # checked last, just before the replace
        for side in ("-wal", "-shm"):  # a stale log of the replaced database must not be replayed onto it
            Path(f"{dst}{side}").unlink(missing_ok=True)
        _publish(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return dst, f"written: {dst} ({dst.stat().st_size / 1e6:.2f} MB)"
