"""Tests for bench.run.storage on throwaway SQLite files."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import sqlite3
import subprocess
from contextlib import closing
from datetime import timezone

import pandas as pd
import pytest
import sqlalchemy as sa

from bench.run.schema import SCHEMA_VERSION
from bench.run.storage import BadDatabaseURL, NoSpace, Store, metrics_table


@pytest.fixture
def store(tmp_path) -> Store:
    s = Store(f"sqlite:///{tmp_path}/sub/dir/test.db")
    yield s
    s.close()


def add_run(store: Store, run_id: str = "td3-pendulum-0", seed: int = 0, **kw) -> dict:
    kw = {
        "algo": "td3",
        "env": "Pendulum-v1",
        "seed": seed,
        "config": {"lr": 3e-4, "k": 2},
        "total_steps": 1000,
    } | kw
    return store.upsert_run(run_id, **kw)


def test_creates_parent_dir_and_wal(tmp_path):
    url = f"sqlite:///{tmp_path}/a/b/c.db"
    with Store(url) as s, s.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000
    assert (tmp_path / "a" / "b" / "c.db").exists()
    Store(url).close()  # create_all is idempotent


def test_run_round_trip_and_lifecycle(store):
    row = add_run(store, suite="smoke")
    assert row["status"] == "queued" and row["step"] == 0 and row["config"] == {"k": 2, "lr": 3e-4}
    assert row["suite"] == "smoke" and row["created"].tzinfo is not None

    store.mark_running("td3-pendulum-0", host="node1", versions={"torch": "2.5"})
    store.set_step("td3-pendulum-0", 500)
    run = store.get_run("td3-pendulum-0")
    assert run["status"] == "running" and run["host"] == "node1" and run["versions"] == {"torch": "2.5"}
    assert run["started"].tzinfo == timezone.utc and run["finished"] is None

    # re-upserting a live run refreshes config/total_steps but keeps step and status
    row = add_run(store, config={"lr": 1e-3}, total_steps=2000)
    assert (row["step"], row["status"], row["config"], row["total_steps"]) == (
        500,
        "running",
        {"lr": 1e-3},
        2000,
    )

    store.mark_done("td3-pendulum-0")
    row = add_run(store, config={"lr": 9.0}, total_steps=1)  # a done run is not touched
    assert row["status"] == "done" and row["config"] == {"lr": 1e-3} and row["finished"] >= row["started"]

    add_run(store, "td3-pendulum-1", seed=1)
    store.mark_failed("td3-pendulum-1", "Q exploded", status="diverged", step=42)
    run = store.get_run("td3-pendulum-1")
    assert (run["status"], run["error"], run["step"]) == ("diverged", "Q exploded", 42)

    assert [r["id"] for r in store.runs()] == ["td3-pendulum-0", "td3-pendulum-1"]
    assert [r["id"] for r in store.runs(status="done")] == ["td3-pendulum-0"]
    assert store.get_run("nope") is None
    assert list(store.runs_frame()["id"]) == ["td3-pendulum-0", "td3-pendulum-1"]
    with pytest.raises(KeyError):
        store.set_step("nope", 1)
    with pytest.raises(ValueError):
        store.mark_failed("td3-pendulum-1", "x", status="done")


def count_rows(store: Store, run_id: str | None = None) -> int:
    query = sa.select(sa.func.count()).select_from(metrics_table)
    if run_id is not None:
        query = query.where(metrics_table.c.run_id == run_id)
    with store.engine.connect() as conn:
        return conn.execute(query).scalar()


def test_log_metrics_idempotent_and_truncate(store):
    add_run(store)
    for step in (100, 200, 300):
        store.log_metrics("td3-pendulum-0", step, {"return": float(step), "q_mean": step / 10})
    store.log_metrics("td3-pendulum-0", 200, {"return": -1.0, "q_mean": -2.0})  # same step again
    assert count_rows(store) == 6
    df = store.metrics_frame()
    assert df.loc[df.step == 200, ["return", "q_mean"]].values.tolist() == [[-1.0, -2.0]]

    assert store.truncate_metrics("td3-pendulum-0", after_step=100) == 4
    assert list(store.metrics_frame()["step"]) == [100]


def test_metrics_frame_pivot_and_nan(store):
    add_run(store, "b-run", seed=1)
    add_run(store, "a-run", seed=0, algo="ddpg")
    store.log_metrics("b-run", 20, {"return": 2.0, "bias": float("nan")})
    store.log_metrics("b-run", 10, {"return": 1.0, "bias": None})
    store.log_metrics("a-run", 10, {"return": 5.0, "flops": 7.0})

    df = store.metrics_frame()
    assert list(df.columns) == ["run_id", "algo", "env", "seed", "step", "bias", "flops", "return"]
    assert df[["run_id", "step"]].values.tolist() == [["a-run", 10], ["b-run", 10], ["b-run", 20]]
    assert df["return"].tolist() == [5.0, 1.0, 2.0] and df["algo"].tolist() == ["ddpg", "td3", "td3"]
    assert df["bias"].isna().all() and df["bias"].dtype == float  # NaN/None were stored as NULL
    assert math.isnan(df["flops"][1])
    with store.engine.connect() as conn:
        assert conn.execute(sa.select(sa.func.count()).where(metrics_table.c.value.is_(None))).scalar() == 2

    assert store.metrics_frame(run_ids=["b-run"]).shape == (2, 7)  # a-run's flops is absent
    assert list(store.metrics_frame(run_ids=[]).columns) == ["run_id", "algo", "env", "seed", "step"]

    store.log_run_stats("a-run", {"flops_total": 1e12, "wall_s": 3.5})
    store.log_run_stats("a-run", {"wall_s": 4.0})
    stats = store.run_stats_frame()
    assert stats.to_dict("records") == [
        {
            "run_id": "a-run",
            "algo": "ddpg",
            "env": "Pendulum-v1",
            "seed": 0,
            "flops_total": 1e12,
            "wall_s": 4.0,
        }
    ]


@pytest.mark.parametrize(
    "url",
    [
        "nosuch://x",
        "sqlite:////proc/forbidden/x.db",
        "not a url",
        "mysql://u@h/db",
        "postgresql+asyncpg://h/d",
    ],
)
def test_bad_urls(url):
    with pytest.raises(BadDatabaseURL) as info:
        Store(url)
    assert "\n" not in str(info.value)


def test_sqlite_path_is_directory(tmp_path):
    with pytest.raises(BadDatabaseURL):
        Store(f"sqlite:///{tmp_path}")


def _writer(url: str, run_id: str, n: int, start) -> None:
    store = Store(url)
    store.upsert_run(run_id, algo="td3", env="Pendulum-v1", seed=0, config={}, total_steps=n)
    start.wait()
    for step in range(n):
        store.log_metrics(run_id, step, {"return": float(step)})
    store.close()


def test_concurrent_writer_processes(tmp_path):
    url = f"sqlite:///{tmp_path}/shared.db"
    ctx = mp.get_context("spawn")
    start = ctx.Event()
    procs = [ctx.Process(target=_writer, args=(url, f"run-{i}", 200, start)) for i in range(3)]
    for p in procs:
        p.start()
    start.set()
    for p in procs:
        p.join(timeout=60)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    with Store(url) as store:
        assert count_rows(store) == 600
        df = store.metrics_frame()
        assert df.groupby("run_id").size().to_dict() == {"run-0": 200, "run-1": 200, "run-2": 200}
        assert isinstance(df, pd.DataFrame)


def test_package_versions_name_the_machine_and_the_source_commit():
    import re
    from pathlib import Path

    from bench.run.grid import package_versions

    v = package_versions()
    assert {"python", "machine", "torch", "gymnasium"} <= set(v)
    if (Path(__file__).resolve().parent.parent / ".git").exists():
        assert re.fullmatch(r"[0-9a-f]{7,40}(-dirty)?", v["commit"]), v["commit"]
    else:  # an exported tree: no commit rather than a made-up one
        assert "commit" not in v


# -- whose database: checked before anything is written ------------------------------------------------------
def _fingerprint(path) -> tuple[bytes, int]:
    return path.read_bytes(), path.stat().st_mtime_ns


@pytest.mark.parametrize("read_only", [False, True])
@pytest.mark.parametrize("schema, words", [
    ("CREATE TABLE runs (x INTEGER)", ["not an overbench database", "'runs'", "algo"]),
    ("CREATE TABLE users (name TEXT); CREATE TABLE orders (id INTEGER)", ["other tables: orders, users"]),
])
def test_a_foreign_database_is_refused_and_left_byte_identical(tmp_path, schema, words, read_only):
    path = tmp_path / "theirs.db"
    with closing(sqlite3.connect(path)) as c:
        c.executescript(schema)
    before = _fingerprint(path)
    with pytest.raises(BadDatabaseURL) as info:
        Store(f"sqlite:///{path}", read_only=read_only)
    assert all(w in str(info.value) for w in words) and "\n" not in str(info.value), info.value
    assert _fingerprint(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["theirs.db"]  # no -wal/-shm left either


def test_a_database_of_a_newer_schema_is_refused(tmp_path):
    url = f"sqlite:///{tmp_path}/x.db"
    add_run(Store(url))
    with closing(sqlite3.connect(tmp_path / "x.db")) as c, c:
        c.execute("UPDATE overbench_schema SET version = ?", (SCHEMA_VERSION + 1,))
    with pytest.raises(BadDatabaseURL, match=f"newer overbench \\(schema {SCHEMA_VERSION + 1}"):
        Store(url)


def test_optuna_tables_beside_ours_are_not_foreign(tmp_path):
    """``bench tune`` keeps its study in the run database by default: either may come first."""
    import optuna

    url = f"sqlite:///{tmp_path}/studies.db"
    optuna.storages.RDBStorage(url).remove_session()
    with Store(url) as store:
        add_run(store)
    assert len(Store(url, read_only=True).runs()) == 1


OLD_SCHEMA = """
CREATE TABLE runs (id TEXT PRIMARY KEY, algo TEXT NOT NULL, env TEXT NOT NULL, seed INTEGER NOT NULL, suite TEXT,
    config TEXT NOT NULL, status TEXT DEFAULT 'queued' NOT NULL, error TEXT, step INTEGER DEFAULT '0' NOT NULL,
    total_steps INTEGER NOT NULL, created DATETIME, started DATETIME, finished DATETIME, host TEXT, versions TEXT);
CREATE TABLE metrics (run_id TEXT NOT NULL, step INTEGER NOT NULL, name TEXT NOT NULL, value FLOAT,
    PRIMARY KEY (run_id, step, name));
CREATE TABLE run_stats (run_id TEXT NOT NULL, name TEXT NOT NULL, value FLOAT, PRIMARY KEY (run_id, name));
INSERT INTO runs (id, algo, env, seed, config, status, step, total_steps)
    VALUES ('r0', 'ddpg', 'Pendulum-v1', 0, '{"total_steps": 400}', 'done', 400, 400);
INSERT INTO metrics VALUES ('r0', 400, 'eval_return', -150.5);
"""
"""A database of the first schema: no claims (owner, heartbeat, checkpoint), events, trials, reference scores
or schema version."""


def test_an_older_overbench_database_is_read_as_it_is_and_brought_up_when_written(tmp_path):
    path = tmp_path / "old.db"
    with closing(sqlite3.connect(path)) as c:
        c.executescript(OLD_SCHEMA)
    before = _fingerprint(path)
    with Store(f"sqlite:///{path}", read_only=True) as old:
        (row,) = old.runs()
        assert row["id"] == "r0" and row["owner"] is None and row["checkpoint"] is None
        assert old.metrics_frame()["eval_return"].tolist() == [-150.5]
        assert old.events() == [] and old.reference_scores() == {} and old.trial_runs("s") == []
        old.set_reference_score("Pendulum-v1", "random", -1200.0)  # measured by a report: kept in memory only
        assert old.reference_scores()["Pendulum-v1"]["value"] == -1200.0
        with pytest.raises(RuntimeError, match="read-only"):
            old.log_event("r0", "x")
    assert _fingerprint(path) == before
    with Store(f"sqlite:///{path}") as store:  # a writer brings it up to the current schema
        assert store.get_run("r0")["status"] == "done"
        store.set_checkpoint("r0", "/x")
        store.log_event("r0", "resumed")
    with closing(sqlite3.connect(path)) as c:
        assert c.execute("SELECT version FROM overbench_schema").fetchall() == [(SCHEMA_VERSION,)]
        assert c.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_a_read_only_store_changes_no_byte_of_a_rollback_journal_database(tmp_path):
    """A packed campaign unpacks in rollback-journal mode: reading it must not switch it to WAL (a header write)."""
    path = tmp_path / "x.db"
    with Store(f"sqlite:///{path}") as store:
        add_run(store)
        store.log_metrics("td3-pendulum-0", 100, {"eval_return": 1.0})
    with closing(sqlite3.connect(path)) as c:
        c.execute("PRAGMA journal_mode=DELETE")
    before = _fingerprint(path)
    with Store(f"sqlite:///{path}", read_only=True) as store:
        assert len(store.metrics_frame()) == 1 and store.get_run("td3-pendulum-0")["config"]["k"] == 2
    assert _fingerprint(path) == before


def test_a_read_only_store_of_a_missing_file_creates_nothing(tmp_path):
    with pytest.raises(BadDatabaseURL, match="no database file"):
        Store(f"sqlite:///{tmp_path}/nope/x.db", read_only=True)
    assert list(tmp_path.iterdir()) == []


# -- a full disk: one line naming the folder ---------------------------------------------------------------------
@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A 512 KiB tmpfs, mounted here and unmounted after (skips where mounting is not allowed)."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mnt)], check=True,
                       capture_output=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc}; needs root); the message is tested with an injected error")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(folder) -> None:
    """Take every free block of ``folder``'s file system."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * 65536)
    except OSError:
        pass
    finally:
        os.close(fd)
    try:  # the last, partial block
        fd = os.open(folder / "filler2", os.O_WRONLY | os.O_CREAT)
        while True:
            os.write(fd, b"\0" * 512)
    except OSError:
        pass
    finally:
        os.close(fd)


def test_a_full_disk_under_the_database_is_no_space_left_on_its_folder(tiny_tmpfs):
    url = f"sqlite:///{tiny_tmpfs}/o.db"
    store = Store(url)
    add_run(store)
    fill(tiny_tmpfs)
    for use in (lambda: add_run(store, "another"), lambda: store.log_metrics("td3-pendulum-0", 1, {"x": 1.0}),
                store.runs, lambda: Store(url)):
        with pytest.raises(NoSpace) as info:
            use()
        assert str(info.value) == f"no space left on {tiny_tmpfs} (the database o.db)"
    (tiny_tmpfs / "filler").unlink()
    add_run(store, "another")  # space freed: it goes on
    assert [r["id"] for r in store.runs()] == ["another", "td3-pendulum-0"]


def test_sqlites_full_database_error_is_no_space_left(store, monkeypatch):
    from sqlalchemy.exc import OperationalError

    def full(_conn):
        raise OperationalError("INSERT", {}, sqlite3.OperationalError("database or disk is full"))

    with pytest.raises(NoSpace, match=r"^no space left on .*sub/dir \(the database test.db\)$"):
        store._write(full)
