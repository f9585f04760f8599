"""`bench db pack|unpack` (bench/run/archive.py): the committed campaign's DB as one xz file, and back."""

from __future__ import annotations

import lzma
import os
import sqlite3
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

from bench.cli import main
from bench.run import archive, leases
from bench.run.storage import Store


def _db(path, runs=3, algo="ddpg"):
    with Store(f"sqlite:///{path}") as store:
        for i in range(runs):
            rid = f"{algo}__E__s{i}"
            store.upsert_run(rid, algo=algo, env="E", seed=i, config={"seed": i}, total_steps=1000)
            store.log_metrics(rid, 1000, {"eval_return": float(i), "q_mean": 0.5 * i})
    return path


def _rows(path):
    """(run ids, every metrics row) of the database at ``path``."""
    with sqlite3.connect(path) as c:
        return ([r[0] for r in c.execute("SELECT id FROM runs ORDER BY id")],
                c.execute("SELECT * FROM metrics ORDER BY run_id, step, name").fetchall())


def test_pack_then_unpack_gives_the_same_runs_and_metrics(tmp_path):
    db = _db(tmp_path / "a" / "overbench.db")
    packed = archive.pack(db)
    assert packed == tmp_path / "a" / "overbench.db.xz"
    with lzma.open(packed) as z:
        assert z.read(16) == b"SQLite format 3\x00"  # a whole SQLite file inside
    assert not list(packed.parent.glob(".overbench*"))  # no temporary left behind
    out, _ = archive.unpack(tmp_path / "b" / "overbench.db", source=packed)
    assert _rows(out) == _rows(db)
    with sqlite3.connect(out) as c:
        assert c.execute("PRAGMA journal_mode").fetchone()[0] == "delete"  # self-contained, no -wal needed


def test_pack_sees_writes_still_in_the_wal(tmp_path):
    """The snapshot is SQLite's online backup: a run another connection committed that is still only in the
    -wal (not checkpointed into the main file) is in the packed copy."""
    db = _db(tmp_path / "overbench.db", runs=1)
    writer = sqlite3.connect(db)
    writer.execute("PRAGMA journal_mode=WAL")
    writer.execute("PRAGMA wal_autocheckpoint=0")
    writer.execute("INSERT INTO runs (id, algo, env, seed, config, status, step, total_steps) "
                   "SELECT 'td3__E__s0', 'td3', env, seed, config, status, step, total_steps FROM runs")
    writer.commit()
    assert (tmp_path / "overbench.db-wal").stat().st_size > 0
    with sqlite3.connect(f"file:{db}?mode=ro&immutable=1", uri=True) as main_file_only:
        assert [r[0] for r in main_file_only.execute("SELECT id FROM runs")] == ["ddpg__E__s0"]
    archive.pack(db)
    writer.close()
    ids, _ = _rows(archive.unpack(tmp_path / "copy.db", source=f"{db}.xz")[0])
    assert ids == ["ddpg__E__s0", "td3__E__s0"]


def test_unpack_replaces_a_working_copy_only_when_that_loses_no_run(tmp_path):
    db = tmp_path / "overbench.db"
    archive.pack(_db(tmp_path / "packed.db", runs=2), dest=f"{db}.xz")
    _db(db, runs=5)  # ahead: the packed copy's 2 runs and 3 more
    before = db.read_bytes()
    assert "ahead by 3 run(s)" in archive.unpack(db)[1] and db.read_bytes() == before
    db.unlink()
    _db(db, runs=1)  # behind: a subset of the packed copy (a fresh pull of a newer part)
    Path(f"{db}-wal").write_bytes(b"stale log of the old file")
    assert archive.unpack(db)[1].startswith("written") and len(_rows(db)[0]) == 2
    assert not Path(f"{db}-wal").exists() or Path(f"{db}-wal").stat().st_size == 0
    assert "up to date" in archive.unpack(db)[1]
    with sqlite3.connect(f"{db}.xz".replace(".xz", "")) as c:  # a run done in the packed copy only: behind
        c.execute("UPDATE runs SET status = 'queued'")
    archive.pack(_db(tmp_path / "done.db", runs=2), dest=f"{db}.xz", force=True)
    with sqlite3.connect(tmp_path / "done.db") as c:
        c.execute("UPDATE runs SET status = 'done'")
    archive.pack(tmp_path / "done.db", dest=f"{db}.xz")
    assert archive.unpack(db)[1].startswith("written")
    assert {r[0] for r in sqlite3.connect(db).execute("SELECT status FROM runs")} == {"done"}
    umask = os.umask(0)
    os.umask(umask)
    assert db.stat().st_mode & 0o777 == 0o666 & ~umask and Path(f"{db}.xz").stat().st_mode & 0o777 == 0o666 & ~umask


def test_diverged_copies_are_never_replaced_unless_forced(tmp_path):
    db = _db(tmp_path / "overbench.db", runs=2)
    archive.pack(_db(tmp_path / "other.db", runs=2, algo="td3"), dest=f"{db}.xz")  # each has runs the other lacks
    before = db.read_bytes()
    with pytest.raises(archive.ArchiveError, match="each gained runs"):
        archive.unpack(db)
    assert db.read_bytes() == before
    archive.unpack(db, force=True)
    assert _rows(db)[0] == ["td3__E__s0", "td3__E__s1"]


def test_pack_never_replaces_a_newer_packed_copy_unless_forced(tmp_path):
    """A stale working copy (git ignores it, so a pull does not refresh it) beside a newer packed copy."""
    db = tmp_path / "overbench.db"
    archive.pack(_db(tmp_path / "newer.db", runs=5), dest=f"{db}.xz")
    _db(db, runs=2)
    packed = Path(f"{db}.xz").read_bytes()
    with pytest.raises(archive.ArchiveError, match="--force"):
        archive.pack(db)
    assert Path(f"{db}.xz").read_bytes() == packed
    _db(db, runs=6)  # now ahead of it: packing loses nothing
    archive.pack(db)
    assert len(_rows(archive.unpack(tmp_path / "check.db", source=f"{db}.xz")[0])[0]) == 6


def test_unpack_rejects_a_file_that_is_not_a_packed_database(tmp_path):
    bad = tmp_path / "overbench.db.xz"
    bad.write_bytes(b"not xz")
    with pytest.raises(archive.ArchiveError, match="cannot unpack"):
        archive.unpack(tmp_path / "overbench.db")
    with lzma.open(bad, "wb") as z:
        z.write(b"neither is this SQLite")
    with pytest.raises(archive.ArchiveError, match="cannot unpack"):
        archive.unpack(tmp_path / "overbench.db")
    assert not (tmp_path / "overbench.db").exists() and not list(tmp_path.glob(".overbench*"))


def test_cli_db_pack_unpack_and_their_bad_input(tmp_path, capsys):
    db = _db(tmp_path / "overbench.db")
    assert main(["db", "pack", "--out", str(tmp_path)]) == 0
    db.unlink()
    # a reading command names the way out instead of "no database"
    assert main(["leaderboard", "--out", str(tmp_path)]) == 2
    assert "bench db unpack --db" in capsys.readouterr().err
    assert main(["db", "unpack", "--out", str(tmp_path)]) == 0
    assert main(["db", "unpack", "--out", str(tmp_path)]) == 0  # there now, the same runs: left as it is
    assert "up to date" in capsys.readouterr().out
    _db(tmp_path / "overbench.db", runs=1, algo="sac")  # gains a run the packed copy lacks
    _db(tmp_path / "other.db", runs=1, algo="td3")
    assert main(["db", "pack", "--db", f"sqlite:///{tmp_path / 'other.db'}", "--out", str(tmp_path)]) == 0
    (tmp_path / "other.db.xz").replace(tmp_path / "overbench.db.xz")  # ... and the packed one a run it lacks
    assert main(["db", "unpack", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--force" in err and "Traceback" not in err
    assert main(["db", "unpack", "--force", "--db", f"sqlite:///{tmp_path / 'dir'}"]) == 2  # an OSError: one line
    (tmp_path / "dir.xz").write_bytes((tmp_path / "overbench.db.xz").read_bytes())
    (tmp_path / "dir").mkdir()
    assert main(["db", "unpack", "--force", "--db", f"sqlite:///{tmp_path / 'dir'}"]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert main(["db", "pack", "--db", "postgresql://h/d"]) == 2
    assert main(["db", "pack", "--out", str(tmp_path / "none")]) == 2
    assert main(["db", "squash"]) == 2
    assert "pack" in capsys.readouterr().err


@pytest.mark.parametrize("folder", ["plain", "odd#dir"])  # a "#" must not cut the file: URI short
def test_unpack_never_replaces_a_database_a_grid_is_writing_even_forced(tmp_path, folder, capsys):
    db = tmp_path / folder / "overbench.db"
    db.parent.mkdir()
    archive.pack(_db(tmp_path / "packed.db", runs=3), dest=f"{db}.xz")
    _db(db, runs=2)
    with Store(f"sqlite:///{db}") as store:  # a live worker (this process) holds the run
        assert leases.claim(store, "ddpg__E__s0", leases.new_owner())
        store.mark_failed("ddpg__E__s1", "boom")  # a failed run being retried is claimed while it reads failed
        assert leases.claim(store, "ddpg__E__s1", leases.new_owner())
    before = db.read_bytes()
    ahead = tmp_path / f"{folder}-ahead.db.xz"  # nothing to replace: left as it is, no error (reports mid-campaign)
    archive.pack(_db(tmp_path / f"{folder}-one.db", runs=1), dest=ahead)
    assert "left as it is" in archive.unpack(db, source=ahead)[1] and db.read_bytes() == before
    for force in (False, True):
        with pytest.raises(archive.ArchiveError, match=r"being written by a running grid \(2 run\(s\) claimed"):
            archive.unpack(db, force=force)
        assert db.read_bytes() == before
    assert main(["db", "unpack", "--force", "--db", f"sqlite:///{db}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "being written" in err and "Traceback" not in err
    with Store(f"sqlite:///{db}") as store:
        # a claim of another host whose heartbeat is older than the lease is not live ...
        store._update_run("ddpg__E__s0", owner="elsewhere/abc-1:123:x",
                          heartbeat=datetime.now(timezone.utc) - timedelta(seconds=leases.LEASE_S + 5))
        # ... nor one of a process of this host that is gone, whatever its heartbeat
        store._update_run("ddpg__E__s1", owner=f"{leases.host_id()}:{2 ** 22 + 7}:dead")
    assert archive.unpack(db)[1].startswith("written") and len(_rows(db)[0]) == 3
