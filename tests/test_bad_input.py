"""Bad input, as a table: every row gives one line on stderr, exit code 2, no traceback, and leaves the run
database that exists (and any other database it names) byte-identical, its modification time too.

The rows call :func:`bench.cli.main` in-process; none may start a run (the executors are replaced by one that
fails the test), so a row whose check regressed fails instead of training a network that fills the machine.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sqlite3
import subprocess
from contextlib import closing
from pathlib import Path

import pytest

from bench import cli
from bench.run.schema import SCHEMA_VERSION
from tests.fixtures import fixture_db

RUN = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--no-progress", "--db", "{db}", "--out", "{out}"]
TUNE = ["tune", "--env", "Pendulum-v1", "--algo", "ddpg", "--trials", "2", "--db", "{db}", "--storage", "{storage}",
        "--out", "{out}"]
MIB = 2**20

ROWS = {
    # a database that is not overbench's: refused before anything is written, by reading and writing commands
    "leaderboard on a foreign db": (["leaderboard", "--db", "{foreign}", "--out", "{out}"],
                                    ["not an overbench database", "'runs'", "algo"]),
    "plot on a foreign db": (["plot", "--db", "{foreign}", "--out", "{out}"], ["not an overbench database"]),
    "findings on a foreign db": (["findings", "--db", "{foreign}", "--out", "{out}"], ["not an overbench database"]),
    "run on a foreign db": ([*RUN[:-4], "--db", "{foreign}", "--out", "{out}"], ["not an overbench database"]),
    "run --resume on a foreign db": (["run", "--resume", "--db", "{foreign}", "--out", "{out}", "--no-progress"],
                                     ["not an overbench database"]),
    "db pack of a foreign db": (["db", "pack", "--db", "{foreign}"], ["not an overbench database"]),
    "db unpack into a foreign db": (["db", "unpack", "--db", "{foreign}"], ["not an overbench database"]),
    "run --estimate on a foreign db": ([*RUN[:-4], "--estimate", "--db", "{foreign}"], ["not an overbench database"]),
    "tune on a foreign db": ([*TUNE[:-4], "--db", "{foreign}", "--storage", "{storage}", "--out", "{out}"],
                             ["not an overbench database"]),
    "tune with a foreign storage": ([*TUNE[:-4], "--storage", "{foreign}", "--out", "{out}"],
                                    ["another program's database", "runs"]),
    "run on an unrelated sqlite file": ([*RUN[:-4], "--db", "{other}", "--out", "{out}"],
                                        ["not an overbench database", "other tables", "users"]),
    "leaderboard on a newer schema": (["leaderboard", "--db", "{newer}", "--out", "{out}"],
                                      ["newer overbench", f"schema {SCHEMA_VERSION + 1}"]),
    "run on a newer schema": ([*RUN[:-4], "--db", "{newer}", "--out", "{out}"], ["newer overbench"]),
    # networks, batches, windows that cannot fit in memory: refused up front, naming the quantity and the limit
    "hidden 1e9": ([*RUN, "--set", "hidden=1000000000"], ["memory:", "per run", "free", "hidden"]),
    "critics 1e9": ([*RUN, "--set", "critics=1000000000"], ["memory:", "1e+09 critic(s)", "free"]),
    "batch_size 1e12": ([*RUN, "--set", "batch_size=1e12"], ["memory:", "batch_size 1e+12", "free"]),
    "n 1e9": ([*RUN, "--set", "n=1e9"], ["memory:", "1e+09 windows", "free"]),
    "tune hidden 1e9": ([*TUNE, "--set", "hidden=1000000000"], ["memory:", "free"]),
    "tune n 1:1e9": ([*TUNE, "--n", "1:1000000000"], ["memory:", "1e+09 windows"]),
    "tune a space up to batch 1e12": ([*TUNE, "--space", "batch_size=32,1000000000000"], ["memory:", "1e+12"]),
    # numbers too large for the database (64-bit integers) or the arithmetic; infinities
    "--steps 1e19": ([*RUN, "--steps", "1e19"], ["--steps", "9,223,372,036,854,775,807"]),
    "total_steps 1e30": ([*RUN, "--set", "total_steps=1e30"], ["total_steps=1e+30", "64-bit"]),
    "--seeds 1e11": ([*RUN, "--seeds", "100000000000"], ["--seeds", "at most 100,000"]),
    "updates_per_step inf": ([*RUN, "--set", "updates_per_step=inf"], ["updates_per_step", "finite"]),
    "tune --steps 1e30": ([*TUNE, "--steps", "1e30"], ["--steps", "64-bit"]),
    "tune --seeds 1e11": ([*TUNE, "--seeds", "100000000000"], ["--seeds", "at most 100,000"]),
    "tune --retry-failed 1e30": ([*TUNE, "--retry-failed", str(10**30)], ["--retry-failed"]),
    "critic_lr inf": ([*RUN, "--set", "critic_lr=inf"], ["critic_lr", "finite"]),
    "target_noise inf": ([*RUN, "--set", "target_noise=inf"], ["target_noise", "finite"]),
    "steve_eps 0": (["run", "--algos", "steve", "--envs", "Pendulum-v1", "--no-progress", "--set", "steve_eps=0"],
                    ["steve_eps", "> 0"]),
    "target_entropy nan": ([*RUN, "--set", "target_entropy=nan"], ["target_entropy", "finite"]),
    "q_bound inf": ([*RUN, "--set", "q_bound=inf"], ["q_bound", "finite"]),
    # study storage and names
    "journal storage that is a folder": ([*TUNE[:-4], "--storage", "journal:{tmp}", "--out", "{out}"],
                                         ["is a folder", "journal:"]),
    "--study ../../escape": ([*TUNE, "--study", "../../escape"], ["--study", "one folder name"]),
    "--report --study ../x": (["tune", "--report", "--study", "../x", "--storage", "{storage}"], ["one folder name"]),
    "--report of a study a run db lacks": (["tune", "--report", "--study", "Nope", "--storage", "{db}"],
                                           ["no study 'Nope'", "none"]),
    # disk: checkpoints (2 generations while a run trains) and rows must fit where they go
    "2 MiB free for a 1,000-step run": ([*RUN, "--steps", "1000", "--eval-every", "500"],
                                        ["disk:", "checkpoints of 1 run(s)", "2.0 MiB free"]),
}
FREE_DISK = {"2 MiB free for a 1,000-step run": 2 * MIB}
"""Rows run with ``shutil.disk_usage`` reporting this much free space (the real disk is never filled)."""


def fingerprint(*paths: Path) -> dict:
    """``{file: (sha256, mtime_ns)}`` of every file in or under ``paths``."""
    out = {}
    for p in paths:
        for f in sorted([p] if p.is_file() else p.rglob("*")):
            if f.is_file():
                out[str(f)] = (hashlib.sha256(f.read_bytes()).hexdigest(), f.stat().st_mtime_ns)
    return out


def sql(path: Path, statement: str) -> None:
    with closing(sqlite3.connect(path)) as c, c:
        c.execute(statement)


@pytest.fixture(scope="module")
def databases(tmp_path_factory) -> Path:
    """Built once: an overbench database with runs, a foreign one with a ``runs`` table, an unrelated SQLite
    file, and an overbench database of a newer schema."""
    dbs = tmp_path_factory.mktemp("databases")
    fixture_db.build(f"sqlite:///{dbs / 'overbench.db'}").close()
    sql(dbs / "foreign.db", "CREATE TABLE runs (x INTEGER)")
    sql(dbs / "other.db", "CREATE TABLE users (name TEXT)")
    shutil.copyfile(dbs / "overbench.db", dbs / "newer.db")
    sql(dbs / "newer.db", f"UPDATE overbench_schema SET version = {SCHEMA_VERSION + 1}")
    return dbs


@pytest.fixture
def places(tmp_path, databases):
    """Copies of :func:`databases` and paths for the study storage and the output (not created)."""
    dbs = tmp_path / "dbs"
    shutil.copytree(databases, dbs)
    url = {name: f"sqlite:///{dbs / f'{name}.db'}" for name in ("foreign", "other", "newer")}
    return {"db": f"sqlite:///{dbs / 'overbench.db'}", **url, "storage": f"sqlite:///{tmp_path / 'st' / 'studies.db'}",
            "out": str(tmp_path / "out"), "tmp": str(tmp_path), "dbs": dbs}


@pytest.fixture
def no_runs(monkeypatch):
    """No row may get as far as running anything."""
    class Refuse:
        def run(self, *_a, **_k):
            raise AssertionError("a bad-input row reached the executor")

    def refuse(*_a, **_k):
        return Refuse()

    monkeypatch.setattr("bench.cli.run.make_executor", refuse)
    monkeypatch.setattr("bench.cli.tune.make_executor", refuse)


@pytest.mark.parametrize("row", list(ROWS))
def test_bad_input_is_one_line_exit_2_and_leaves_every_database_as_it_was(row, places, no_runs, capsys,
                                                                          monkeypatch):
    argv, mentions = ROWS[row]
    argv = [a.format(**places) for a in argv]
    if row in FREE_DISK:
        real = shutil.disk_usage
        monkeypatch.setattr("bench.run.resources.shutil.disk_usage",
                            lambda p: real(p)._replace(free=FREE_DISK[row]))
    before = fingerprint(places["dbs"])
    code = cli.main(argv)
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert code == 2, captured.out + captured.err
    assert len(lines) == 1 and lines[0].startswith("bench: error: "), captured.err
    assert "Traceback" not in captured.err + captured.out
    for word in mentions:
        assert word in lines[0], f"{word!r} not in {lines[0]!r}"
    assert fingerprint(places["dbs"]) == before  # bytes and mtime of every database
    assert not Path(places["out"]).exists() and not Path(places["storage"][len("sqlite:///"):]).parent.exists()


def test_a_journal_storage_on_a_read_only_file_system_is_one_line(tmp_path, capsys):
    mnt = tmp_path / "ro"
    mnt.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(mnt)], check=True,
                       capture_output=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a read-only tmpfs here ({exc}); the check is os.access on the nearest folder")
    try:
        argv = [*(a.format(db=f"sqlite:///{tmp_path}/o.db", storage="", out=str(tmp_path / "out"))
                  for a in TUNE[:-4]), "--storage", f"journal:{mnt}/studies.log", "--out", str(tmp_path / "out")]
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "read-only file system" in err and "Traceback" not in err, err
        assert not (tmp_path / "o.db").exists()
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
    assert os.listdir(mnt) == []
