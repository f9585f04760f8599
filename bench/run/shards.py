"""A committed campaign's run database as append-only packed shards (DESIGN §5), and back.

Layout, in ``<db folder>/shards/``:

- ``<algo>--<task>--s<seeds>.jsonl.xz``: finished runs (``done`` or ``diverged``) of one algorithm on one task,
  each with every row that belongs to it (its ``runs`` row, metrics, run stats, events, trial links). ``s0-4``
  names the seeds it holds (``s0-1_3`` for 0, 1 and 3). A name already taken by a shard of other runs (the same
  seeds under another config) gets ``--<digest of its run ids>`` added.
- ``reference_scores.jsonl.xz``: the ``reference_scores`` table (per-task random-policy scores the reports
  measure once), the union of what it held and what the database holds.

**Append-only.** :func:`pack` writes each finished run once: into a new shard with the other finished runs of
its algorithm × task that no shard holds yet. It never rewrites a run shard, so git history grows by the
shards' own size, whatever the number of commits, and a stale working copy (git ignores it) can add runs but
never remove any. A cell packed in one go (``make campaign`` packs after each cell of an algorithm × task ×
seed block) is one file; a cell packed midway is two files, never a rewritten one.

**Byte-deterministic.** A shard is JSON-lines text compressed by :func:`lzma.compress` with fixed settings
(:data:`XZ`). Line 1 names the runs it holds; then, per table, one line ``{"table": …, "columns": […]}`` (the
columns of :mod:`bench.run.schema`, in its order) and one JSON array per row. Rows are sorted by primary key
(events by run, time and message; their autoincrement ids are not written); integers are digits, floats
Python's :func:`repr` (the shortest text that reads back to the same double: a merge gives back the stored
doubles bit for bit, which SQL text read by SQLite's own parser does not), text JSON-escaped to ASCII. So the
same rows give the same bytes, whatever order a database received them in (for one liblzma; a shard once
written is never re-encoded). ``xz -dc`` and any JSON reader open a shard without overbench; ``bench db
unpack`` merges every shard into the working database (:func:`merge`).
"""

from __future__ import annotations

import hashlib
import json
import lzma
import math
import os
import sqlite3
import tempfile
from contextlib import closing
from pathlib import Path

from bench.run.archive import ArchiveError

SHARDS = "shards"
SUFFIX = ".jsonl.xz"
REFERENCE = "reference_scores"
FINISHED = ("done", "diverged")
XZ = {"format": lzma.FORMAT_XZ, "check": lzma.CHECK_CRC64, "preset": 6 | lzma.PRESET_EXTREME}
"""Fixed encoder settings (single-threaded, no timestamps in the format): part of the byte-determinism."""
FORMAT = "overbench run database shard"
"""Line 1 of every shard: ``{"format": FORMAT, "runs": [...]}``."""
RUN_TABLES = ("runs", "metrics", "run_stats", "run_events", "trial_runs")
ORDER = {"runs": ("id",), "metrics": ("run_id", "step", "name"), "run_stats": ("run_id", "name"),
         "run_events": ("run_id", "time", "message"), "trial_runs": ("run_id", "study", "trial"),
         REFERENCE: ("env", "kind")}
"""Row order of each table in a shard: its primary key (``run_events``: no id, so run, time, message)."""


class ShardError(ArchiveError):
    """A shard that cannot be read or written; the message is one line naming the file."""


def shards_dir(db_file: str | os.PathLike) -> Path:
    """``<db folder>/shards``: where the shards of the database file ``db_file`` live."""
    return Path(db_file).parent / SHARDS


def columns(table: str) -> list[str]:
    """The columns a shard writes for ``table``: the schema's, in its order (``run_events`` without its id)."""
    from bench.run.schema import metadata

    return [c.name for c in metadata.tables[table].columns if not (table == "run_events" and c.name == "id")]


# -- the text ----------------------------------------------------------------------------------------------
def _line(obj) -> str:
    """One JSON line, canonically (compact separators, ASCII escapes; floats by ``repr``)."""
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=True, allow_nan=True)


def _rows(conn: sqlite3.Connection, table: str, where: str = "", args: tuple = ()) -> list[tuple]:
    """``table``'s rows in shard order, one value per :func:`columns` entry (a column the database lacks: NULL)."""
    have = {r[1] for r in conn.execute(f"PRAGMA table_info({table})")}
    if not have:
        return []
    cols = ", ".join(c if c in have else "NULL" for c in columns(table))
    order = ", ".join(ORDER[table])
    return conn.execute(f"SELECT {cols} FROM {table} {where} ORDER BY {order}", args).fetchall()


def encode(tables: dict[str, list[tuple]], runs: list[str]) -> bytes:
    """The bytes of a shard holding ``tables`` (name -> rows in shard order, :func:`columns` each) of ``runs``."""
    lines = [_line({"format": FORMAT, "runs": list(runs)})]
    for table, rows in tables.items():
        if rows:
            lines.append(_line({"table": table, "columns": columns(table)}))
            lines += [_line([None if isinstance(v, float) and math.isnan(v) else v for v in row]) for row in rows]
    return lzma.compress(("\n".join(lines) + "\n").encode("ascii"), **XZ)


def run_tables(conn: sqlite3.Connection, run_ids: list[str]) -> dict[str, list[tuple]]:
    """Every row of the runs ``run_ids`` in each of :data:`RUN_TABLES`, in shard order."""
    marks = ", ".join("?" * len(run_ids))
    return {t: _rows(conn, t, f"WHERE {_run_column(t)} IN ({marks})", tuple(run_ids))
            for t in RUN_TABLES}


# -- reading shards ----------------------------------------------------------------------------------------
def shard_files(folder: Path) -> list[Path]:
    """The shards in ``folder``, sorted by name (the reference-score shard among them)."""
    return sorted(p for p in folder.glob(f"*{SUFFIX}") if not p.name.startswith("."))


def held_runs(path: Path) -> list[str]:
    """The run ids a shard holds, from its first line (only the start of the file is decoded)."""
    try:
        with lzma.open(path, "rt", encoding="ascii") as f:
            head = json.loads(f.readline())
    except (lzma.LZMAError, EOFError, OSError, UnicodeDecodeError, ValueError) as e:
        raise ShardError(f"cannot read shard {path}: {e}") from None
    if not isinstance(head, dict) or head.get("format") != FORMAT or not isinstance(head.get("runs"), list):
        raise ShardError(f"{path} is not an overbench shard (bench db pack writes them)")
    return [str(r) for r in head["runs"]]


def read(path: Path) -> dict[str, tuple[list[str], list[tuple]]]:
    """Every table of the shard at ``path``: name -> (its columns, its rows), checked whole."""
    held_runs(path)
    try:
        lines = lzma.decompress(path.read_bytes()).decode("ascii").splitlines()[1:]
        tables: dict[str, tuple[list[str], list[tuple]]] = {}
        rows: list[tuple] = []
        for text in lines:
            item = json.loads(text)
            if isinstance(item, dict):
                rows = []
                tables[str(item["table"])] = (list(item["columns"]), rows)
            elif isinstance(item, list) and tables and len(item) == len(next(reversed(tables.values()))[0]):
                rows.append(tuple(item))
            else:
                raise ValueError(f"unexpected line {text[:60]!r}")
    except (lzma.LZMAError, EOFError, UnicodeDecodeError, ValueError, KeyError, TypeError) as e:
        raise ShardError(f"cannot unpack shard {path}: {e}") from None
    return tables


# -- writing shards ----------------------------------------------------------------------------------------
def seed_ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 4, 6, 7]`` -> ``0-2_4_6-7``."""
    out: list[str] = []
    seeds = sorted(set(seeds))
    start = prev = seeds[0]
    for s in [*seeds[1:], None]:
        if s is not None and s == prev + 1:
            prev = s
            continue
        out.append(f"{start}-{prev}" if prev > start else f"{start}")
        if s is not None:
            start = prev = s
    return "_".join(out)


def _safe(text: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-._" else "_" for ch in text)


def _write(path: Path, data: bytes) -> None:
    """``data`` to ``path`` through a temporary file beside it (``.overbench.db.*``: git ignores it)."""
    fd, name = tempfile.mkstemp(prefix=".overbench.db.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(name, 0o666 & ~umask)
        os.replace(name, path)
    finally:
        Path(name).unlink(missing_ok=True)


def _snapshot(db: Path) -> sqlite3.Connection:
    """``db`` read-only, in one read transaction (a consistent view while a grid writes it)."""
    conn = sqlite3.connect(Path(db).absolute().as_uri() + "?mode=ro", uri=True)
    conn.execute("BEGIN")
    return conn


def pack(db_file: str | os.PathLike, folder: str | os.PathLike | None = None) -> tuple[list[Path], int]:
    """Add to ``folder`` (default :func:`shards_dir`) one shard per algorithm × task with the finished runs of
    the SQLite database ``db_file`` that no shard there holds, and refresh the reference-score shard.
    Returns (the files written, the runs already packed). Nothing is rewritten or removed."""
    src = Path(db_file)
    if not src.is_file():
        raise ShardError(f"no database file at {src} to pack")
    out = Path(folder) if folder is not None else shards_dir(src)
    out.mkdir(parents=True, exist_ok=True)
    files = shard_files(out)
    held = {run: f for f in files if f.name != REFERENCE + SUFFIX for run in held_runs(f)}
    written: list[Path] = []
    try:
        with closing(_snapshot(src)) as conn:
            try:
                finished = conn.execute(f"SELECT id, algo, env, seed FROM runs WHERE status IN "
                                        f"({', '.join('?' * len(FINISHED))}) ORDER BY id", FINISHED).fetchall()
            except sqlite3.OperationalError:  # no runs table: nothing finished
                finished = []
            cells: dict[tuple[str, str], list[tuple[str, int]]] = {}
            for run_id, algo, env, seed in finished:
                if run_id not in held:
                    cells.setdefault((algo, env), []).append((run_id, int(seed)))
            for (algo, env), runs in sorted(cells.items()):
                ids = [r for r, _ in runs]
                data = encode(run_tables(conn, ids), ids)
                name = f"{_safe(algo)}--{_safe(env)}--s{seed_ranges([s for _, s in runs])}"
                path = out / f"{name}{SUFFIX}"
                if path.exists():  # the same seeds of other runs (another config): a name of their own
                    path = out / f"{name}--{hashlib.sha1(' '.join(ids).encode()).hexdigest()[:8]}{SUFFIX}"
                if path.exists():
                    raise ShardError(f"{path} exists and holds other runs than {ids[0]} ...: remove it or unpack first")
                _write(path, data)
                written.append(path)
            ref = _reference_shard(conn, out / f"{REFERENCE}{SUFFIX}")
            if ref is not None:
                written.append(ref)
    except sqlite3.DatabaseError as e:
        raise ShardError(f"cannot pack {src}: {e}") from None
    return written, len(set(held) & {r[0] for r in finished})


def _reference_shard(conn: sqlite3.Connection, path: Path) -> Path | None:
    """Write the union of ``path``'s reference scores and the database's (the database's value where both
    have one) to ``path`` if that changes it; the path written, or None."""
    rows = {row[:2]: row for row in _rows(conn, REFERENCE)}
    if path.exists():
        rows = {**{row[:2]: row for row in _table(read(path), REFERENCE)}, **rows}
    if not rows:
        return None
    data = encode({REFERENCE: [rows[k] for k in sorted(rows)]}, [])
    if path.exists() and path.read_bytes() == data:
        return None
    _write(path, data)
    return path


# -- merging shards into a database ------------------------------------------------------------------------
def merge(db_file: str | os.PathLike, folder: str | os.PathLike | None = None, force: bool = False,
          check_claims=None) -> tuple[int, int, int]:
    """Merge every shard in ``folder`` (default :func:`shards_dir`) into the SQLite database ``db_file``
    (created, or brought up to overbench's current tables), in one transaction. Returns (runs taken, runs
    already there, shards read).

    A run is taken from its shard when the database lacks it or has not finished it (a queued, running or failed
    copy is replaced by the finished one); a run the database has finished stays as it is unless ``force``.
    Runs only the database has are never touched. A run in several shards (two machines ran it) is taken from
    the first by name. Before anything is written, ``check_claims(db_file)`` (if given) may raise: the live-claim
    guard of :func:`bench.run.archive.unpack`."""
    from bench.run.storage import Store

    dst = Path(db_file)
    src = Path(folder) if folder is not None else shards_dir(dst)
    files = shard_files(src)
    if not files:
        raise ShardError(f"no shards in {src} to unpack")
    ref_file = src / f"{REFERENCE}{SUFFIX}"
    first: dict[str, Path] = {}  # run -> the first shard (by name) that holds it
    for path in files:
        if path != ref_file:
            for run in held_runs(path):
                first.setdefault(run, path)
    refs = _table(read(ref_file), REFERENCE) if ref_file in files else []
    status: dict[str, str] = {}
    have_refs: set[tuple] = set()
    if dst.exists():  # what it holds, read-only: with nothing to merge, nothing is opened for writing
        try:
            with closing(_snapshot(dst)) as conn:
                have_refs = {row[:2] for row in _rows(conn, REFERENCE)}
                status = dict(conn.execute("SELECT id, status FROM runs"))
        except sqlite3.DatabaseError as e:
            if "no such table" not in str(e):
                raise ShardError(f"cannot read {dst} to merge the shards into it: {e}") from None
    todo = sorted(r for r in first if force or status.get(r) not in FINISHED)
    new_refs = [row for row in refs if row[:2] not in have_refs]
    if not (todo or new_refs):
        return 0, len(first), len(files)
    if check_claims is not None:
        check_claims(dst)  # before the first write
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:  # overbench's tables at the current schema (created if missing; an older database brought up to it)
        Store(f"sqlite:///{dst}").close()
    except Exception as e:  # noqa: BLE001 - a foreign or unreadable database: one line
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ShardError(f"cannot merge the shards into {dst}: {why}") from None
    with closing(sqlite3.connect(dst, timeout=30)) as conn:
        conn.execute("BEGIN IMMEDIATE")
        try:
            _insert(conn, REFERENCE, new_refs)
            by_shard: dict[Path, list[str]] = {}
            for run in todo:
                by_shard.setdefault(first[run], []).append(run)
            for path, ids in sorted(by_shard.items()):
                shard, marks = read(path), ", ".join("?" * len(ids))
                for table in reversed(RUN_TABLES):
                    conn.execute(f"DELETE FROM {table} WHERE {_run_column(table)} IN ({marks})", ids)
                for table in RUN_TABLES:
                    _insert(conn, table, _table(shard, table, set(ids)))
            conn.commit()
        except BaseException:
            conn.rollback()
            raise
    return len(todo), len(first) - len(todo), len(files)


def _run_column(table: str) -> str:
    return "id" if table == "runs" else "run_id"


def _table(shard: dict[str, tuple[list[str], list[tuple]]], table: str, runs: set[str] | None = None) -> list[tuple]:
    """``table``'s rows in a :func:`read` shard as :func:`columns` tuples (a column the shard lacks: NULL),
    only those of ``runs`` if given."""
    cols, rows = shard.get(table, ([], []))
    at = [cols.index(c) if c in cols else None for c in columns(table)]
    if runs is not None and rows:
        key = cols.index(_run_column(table))
        rows = [r for r in rows if r[key] in runs]
    return [tuple(None if i is None else r[i] for i in at) for r in rows]


def _insert(conn: sqlite3.Connection, table: str, rows: list[tuple]) -> None:
    if rows:
        cols = columns(table)
        conn.executemany(f"INSERT INTO {table} ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})", rows)
