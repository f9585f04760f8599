"""`bench db pack|unpack`: the committed campaign's DB as append-only shards (bench/run/shards.py) or, the
5,000-step campaign's layout, one xz file (bench/run/archive.py), and back."""

from __future__ import annotations

import json
import lzma
import os
import sqlite3
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

from bench.cli import main
from bench.run import archive, leases, shards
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
    archive.pack(db)  # a folder of the single-file layout: bench db pack and unpack keep to it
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
    archive.pack(tmp_path / "other.db")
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


# ------------------------------------------------------------------------------------------------ the shards
FLOATS = [0.1, 17.73432659089565, 5.9756627368927, 1e-300, -2.5e17, 1000.0, float("inf"), None]
"""Values a shard must give back bit for bit (17.73432659089565 and 5.9756627368927 are ones SQLite's own text
parser reads back one ulp off: the campaign's database has both)."""


def _campaign_db(path, runs, reverse=False):
    """A database with ``runs`` (algo, env, seed, status) and rows in every table that packs, inserted in order
    or all in ``reverse`` order (a database that received the same rows differently)."""
    runs = list(reversed(runs)) if reverse else list(runs)
    with Store(f"sqlite:///{path}") as store:
        for algo, env, seed, status in runs:
            rid = f"{algo}__{env}__s{seed}"
            store.upsert_run(rid, algo=algo, env=env, seed=seed, config={"seed": seed, "n": 5}, total_steps=2000)
            steps = [2000, 1000] if reverse else [1000, 2000]
            for step in steps:
                values = {"eval_return": FLOATS[(seed + step // 1000) % len(FLOATS)], "q_mean": 0.5 * seed,
                          "eval_length": 1000.0}
                store.log_metrics(rid, step, dict(reversed(values.items())) if reverse else values)
            store.log_run_stats(rid, {"wall_s": 12.5 + seed, "env_steps": 2000.0})
            store.log_event(rid, f"run {rid}: a note with a 'quote' and é")
            if status == "done":
                store.mark_done(rid)
            elif status != "queued":
                store.mark_failed(rid, "boom", status=status)
        envs = sorted({env for _, env, _, _ in runs}, reverse=reverse)
        for env in envs:
            store.set_reference_score(env, "random", -57.19449014167187, {"episodes": 10})
    with sqlite3.connect(path) as c:  # the same rows: the same times too
        c.execute("UPDATE runs SET created = '2026-12-16 17:09:35.736725', started = '2026-12-16 17:09:42.219901', "
                  "finished = CASE WHEN finished IS NULL THEN NULL ELSE '2026-12-16 17:11:26.393372' END")
        c.execute("UPDATE run_events SET time = '2026-12-16 17:10:00.000001'")
    return path


CELLS = [("ddpg", "HopperBulletEnv-v0", s, "done") for s in range(3)] + [
    ("td3", "HopperBulletEnv-v0", 0, "diverged"), ("td3", "Walker2DBulletEnv-v0", 1, "done"),
    ("td3", "Walker2DBulletEnv-v0", 2, "queued"), ("sac", "Walker2DBulletEnv-v0", 0, "failed")]


def _tree(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_packing_the_same_rows_gives_the_same_bytes_whatever_their_insert_order(tmp_path):
    a = _campaign_db(tmp_path / "a" / "overbench.db", CELLS)
    b = _campaign_db(tmp_path / "b" / "overbench.db", CELLS, reverse=True)
    with sqlite3.connect(a) as ca, sqlite3.connect(b) as cb:  # the same rows, stored in another order
        assert sorted(ca.execute("SELECT * FROM metrics")) == sorted(cb.execute("SELECT * FROM metrics"))
        stored = "SELECT run_id, step, name FROM metrics ORDER BY rowid"
        assert ca.execute(stored).fetchall() != cb.execute(stored).fetchall()
    written_a, _ = shards.pack(a)
    written_b, _ = shards.pack(b)
    assert [p.name for p in written_a] == [p.name for p in written_b] == [
        "ddpg--HopperBulletEnv-v0--s0-2.jsonl.xz", "td3--HopperBulletEnv-v0--s0.jsonl.xz",
        "td3--Walker2DBulletEnv-v0--s1.jsonl.xz", "reference_scores.jsonl.xz"]  # finished runs only
    assert _tree(a.parent / "shards") == _tree(b.parent / "shards")
    assert not list((a.parent / "shards").glob(".*"))  # no temporary left behind


def test_shards_merge_back_every_row_bit_for_bit(tmp_path):
    src = _campaign_db(tmp_path / "a" / "overbench.db", CELLS)
    shards.pack(src)
    dst = tmp_path / "b" / "overbench.db"
    assert shards.merge(dst, src.parent / "shards") == (5, 0, 4)
    finished = "(SELECT id FROM runs WHERE status IN ('done', 'diverged'))"
    with sqlite3.connect(src) as c1, sqlite3.connect(dst) as c2:
        for query in ("SELECT * FROM runs WHERE id IN {f} ORDER BY id",
                      "SELECT * FROM metrics WHERE run_id IN {f} ORDER BY run_id, step, name",
                      "SELECT * FROM run_stats WHERE run_id IN {f} ORDER BY run_id, name",
                      "SELECT run_id, time, message FROM run_events WHERE run_id IN {f} ORDER BY run_id",
                      "SELECT * FROM reference_scores ORDER BY env"):
            assert c1.execute(query.format(f=finished)).fetchall() == c2.execute(query.format(f=finished)).fetchall()
        values = {v for (v,) in c2.execute("SELECT value FROM metrics WHERE name = 'eval_return'")}
    assert {17.73432659089565, 5.9756627368927, 1e-300, -2.5e17} <= values
    with lzma.open(next((src.parent / "shards").glob("ddpg*"))) as z:  # plain JSON lines inside
        head = json.loads(z.readline())
    assert head["runs"] == [f"ddpg__HopperBulletEnv-v0__s{s}" for s in range(3)]


def test_pack_is_append_only(tmp_path):
    db = _campaign_db(tmp_path / "overbench.db", CELLS[:2] + [("ddpg", "HopperBulletEnv-v0", 2, "queued")])
    folder = tmp_path / "shards"
    assert shards.pack(db)[0][0].name == "ddpg--HopperBulletEnv-v0--s0-1.jsonl.xz"
    first = _tree(folder)
    assert shards.pack(db) == ([], 2)  # nothing new: nothing written
    with Store(f"sqlite:///{db}") as store:
        store.mark_done("ddpg__HopperBulletEnv-v0__s2")
    written, before = shards.pack(db)
    assert [p.name for p in written] == ["ddpg--HopperBulletEnv-v0--s2.jsonl.xz"] and before == 2
    assert {k: v for k, v in _tree(folder).items() if k in first} == first  # no shard rewritten
    stale = _campaign_db(tmp_path / "stale" / "overbench.db", CELLS[:1])  # a working copy behind the shards
    assert shards.pack(stale, folder) == ([], 1) and set(_tree(folder)) == set(first) | {written[0].name}
    other = _campaign_db(tmp_path / "other" / "overbench.db", [("ddpg", "HopperBulletEnv-v0", 2, "done")])
    with sqlite3.connect(other) as c:  # the same seed under another config: another run id, the same name
        for table, col in (("runs", "id"), ("metrics", "run_id"), ("run_stats", "run_id"), ("run_events", "run_id")):
            c.execute(f"UPDATE {table} SET {col} = {col} || '__cfg2'")
    name = shards.pack(other, folder)[0][0].name
    assert name.startswith("ddpg--HopperBulletEnv-v0--s2--") and name.endswith(".jsonl.xz")


def test_unpack_merges_the_shards_and_loses_no_run(tmp_path):
    src = _campaign_db(tmp_path / "src" / "overbench.db", CELLS)
    with Store(f"sqlite:///{src}") as store:  # the packed copy of sac s0 is finished
        store.mark_done("sac__Walker2DBulletEnv-v0__s0")
    shards.pack(src)
    db = tmp_path / "src" / "work.db"
    _campaign_db(db, [("ddpg", "HopperBulletEnv-v0", 0, "done"), ("sac", "Walker2DBulletEnv-v0", 0, "failed"),
                      ("redq", "HopperBulletEnv-v0", 9, "queued")])
    with Store(f"sqlite:///{db}") as store:  # the working copy's own finished ddpg s0 differs from the shard's
        store.log_run_stats("ddpg__HopperBulletEnv-v0__s0", {"wall_s": 99.0})
    assert shards.merge(db, src.parent / "shards") == (5, 1, 5)
    with sqlite3.connect(db) as c:
        status = dict(c.execute("SELECT id, status FROM runs"))
        wall = dict(c.execute("SELECT run_id, value FROM run_stats WHERE name = 'wall_s'"))
        events = c.execute("SELECT COUNT(*) FROM run_events WHERE run_id = 'sac__Walker2DBulletEnv-v0__s0'").fetchone()
    assert status["redq__HopperBulletEnv-v0__s9"] == "queued"  # only the working copy has it: kept
    assert status["sac__Walker2DBulletEnv-v0__s0"] == "done" and events == (1,)  # failed here: the shard's copy
    assert wall["ddpg__HopperBulletEnv-v0__s0"] == 99.0  # finished here: left as it is
    assert shards.merge(db, src.parent / "shards") == (0, 6, 5)
    assert shards.merge(db, src.parent / "shards", force=True)[0] == 6
    with sqlite3.connect(db) as c:
        assert c.execute("SELECT value FROM run_stats WHERE run_id = 'ddpg__HopperBulletEnv-v0__s0' AND "
                         "name = 'wall_s'").fetchone() == (12.5,)


def test_unpack_never_merges_into_a_database_a_grid_is_writing(tmp_path):
    db = tmp_path / "overbench.db"
    shards.pack(_campaign_db(tmp_path / "packed" / "overbench.db", CELLS[:3]), tmp_path / "shards")
    _campaign_db(db, [("ddpg", "HopperBulletEnv-v0", 0, "queued"), ("redq", "HopperBulletEnv-v0", 9, "queued")])
    with Store(f"sqlite:///{db}") as store:
        assert leases.claim(store, "ddpg__HopperBulletEnv-v0__s0", leases.new_owner())
    before = db.read_bytes()
    for force in (False, True):
        with pytest.raises(archive.ArchiveError, match="being written by a running grid"):
            archive.unpack_db(db, force=force)
        assert db.read_bytes() == before
    with Store(f"sqlite:///{db}") as store:
        store._update_run("ddpg__HopperBulletEnv-v0__s0", owner=f"{leases.host_id()}:{2 ** 22 + 7}:dead")
    assert archive.unpack_db(db).startswith("merged 3 run(s) from 2 shard(s)")
    with Store(f"sqlite:///{db}") as store:  # a grid writes it again, but nothing is left to merge: no error
        assert leases.claim(store, "redq__HopperBulletEnv-v0__s9", leases.new_owner())
    assert "left as it is" in archive.unpack_db(db)


def test_db_pack_keeps_a_single_file_folder_single_and_shards_a_new_one(tmp_path, capsys):
    old = _db(tmp_path / "old" / "overbench.db")
    archive.pack(old)  # the 5,000-step campaign's layout: overbench.db.xz, no shards/
    _db(old, runs=4)
    assert main(["db", "pack", "--out", str(old.parent)]) == 0
    assert "overbench.db.xz" in capsys.readouterr().out and not (old.parent / "shards").exists()
    old.unlink()
    assert main(["db", "unpack", "--out", str(old.parent)]) == 0 and len(_rows(old)[0]) == 4
    new = _campaign_db(tmp_path / "new" / "overbench.db", CELLS)
    assert main(["db", "pack", "--out", str(new.parent)]) == 0
    assert "written: 4 shard(s)" in capsys.readouterr().out and not (new.parent / "overbench.db.xz").exists()
    assert main(["db", "pack", "--out", str(new.parent)]) == 0 and "nothing written" in capsys.readouterr().out
    new.unlink()
    assert main(["leaderboard", "--out", str(new.parent)]) == 2  # the way out is named
    assert "bench db unpack" in capsys.readouterr().err
    assert main(["db", "unpack", "--out", str(new.parent)]) == 0
    assert "merged 5 run(s) from 4 shard(s)" in capsys.readouterr().out
    (new.parent / "shards" / "td3--HopperBulletEnv-v0--s0.jsonl.xz").write_bytes(b"not xz")
    new.unlink()
    assert main(["db", "unpack", "--out", str(new.parent)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "td3--HopperBulletEnv-v0--s0.jsonl.xz" in err and "Traceback" not in err
    assert main(["db", "unpack", "--out", str(tmp_path / "none")]) == 2
    assert "no packed database" in capsys.readouterr().err


def test_seed_ranges_and_values_a_database_keeps():
    assert shards.seed_ranges([4, 0, 1, 2, 6, 7]) == "0-2_4_6-7"
    assert shards.seed_ranges([3]) == "3"
    row = ("r", 1000, "x", float("inf"))
    data = shards.encode({"metrics": [row, ("r", 2000, "x", float("nan"))]}, ["r"])
    assert data == shards.encode({"metrics": [row, ("r", 2000, "x", float("nan"))]}, ["r"])
    assert lzma.decompress(data).decode().splitlines()[2:] == ['["r",1000,"x",Infinity]', '["r",2000,"x",null]']
