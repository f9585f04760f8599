"""End-to-end tests of the ``bench`` command line (DESIGN §4–5) at tiny budgets.

Every test works in its own ``tmp_path`` and passes ``--out <tmp>/res``, so the database is
``<tmp>/res/overbench.db`` and checkpoints land in ``<tmp>/res/runs/<run-id>/``. ``bench`` runs as a
subprocess (``python -m bench.cli``), as a user would run it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import sqlalchemy as sa

from algorithms import registry
from algorithms.config import apply_overrides
from bench.run import executors
from bench.run.executors import PROCESS_NAME, LocalExecutor
from bench.run.grid import make_grid
from bench.run.storage import Store, metrics_table

OVERRIDES = ["start_steps=100", "update_after=100", "eval_episodes=1", "batch_size=32", "hidden=64,64"]
TINY = ["--steps", "600", "--eval-every", "200", "--set", *OVERRIDES]
"""600 steps, evaluations at 200/400/600, a small network: a few seconds per run."""


# ------------------------------------------------------------------------------------------------ helpers
def _env() -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    env.update(COLUMNS="250", OMP_NUM_THREADS="1", NO_COLOR="1")  # wide, plain rich output
    return env


def bench(cwd: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], check=False, cwd=cwd, env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def start_bench(cwd: Path, *args: str) -> subprocess.Popen:
    """Start ``bench`` in its own session (process group), so the whole tree can be killed at once."""
    return subprocess.Popen([sys.executable, "-m", "bench.cli", *args], cwd=cwd, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def db_url(out: Path) -> str:
    return f"sqlite:///{out / 'overbench.db'}"


def eval_steps(store: Store, run_id: str) -> list[int]:
    """The steps of every ``eval_return`` row of a run, in step order (duplicates would show)."""
    m = metrics_table
    q = sa.select(m.c.step).where(m.c.run_id == run_id, m.c.name == "eval_return").order_by(m.c.step)
    with store.engine.connect() as conn:
        return [int(s) for s in conn.execute(q).scalars()]


def metric_rows(store: Store) -> int:
    with store.engine.connect() as conn:
        return int(conn.execute(sa.select(sa.func.count()).select_from(metrics_table)).scalar_one())


def wait_for(predicate, timeout: float, proc: subprocess.Popen | None = None, what: str = "") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"bench exited ({proc.returncode}) before {what}:\n{out}\n{err}")
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL ``bench``'s process group (``start_bench`` gives it its own: bench, the forkserver, the run
    processes) and return once no process of it is left (a killed worker's pid still exists for a moment, and
    while it does its claim on the run looks live: a re-run would skip the run as held)."""
    if proc.poll() is None or group_members(proc.pid):  # a group with members keeps its id: not a reused pid
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(timeout=30)
    for pipe in (proc.stdout, proc.stderr):
        if pipe is not None and not pipe.closed:
            pipe.close()
    deadline = time.monotonic() + 30
    while group_members(proc.pid):
        if time.monotonic() > deadline:
            raise AssertionError(f"bench's processes {group_members(proc.pid)} still exist 30 s after SIGKILL")
        time.sleep(0.1)


def _processes() -> dict[int, tuple[int, int, str]]:
    """``{pid: (ppid, process group, comm)}`` of every live process in /proc (zombies left out)."""
    table = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            comm, rest = (entry / "stat").read_text().split(" (", 1)[1].rsplit(")", 1)
        except (OSError, IndexError, ValueError):
            continue
        state, ppid, pgid = rest.split()[:3]
        if state != "Z":
            table[int(entry.name)] = (int(ppid), int(pgid), comm)
    return table


def group_members(pgid: int) -> list[int]:
    return [pid for pid, (_, group, _) in _processes().items() if group == pgid]


def worker_pids(parent: int) -> list[int]:
    """The run processes (named :data:`bench.run.executors.PROCESS_NAME`) below ``parent``: its children or
    grandchildren (forked by a forkserver it started)."""
    table, found, frontier = _processes(), [], {parent}
    while frontier:
        frontier = {pid for pid, (ppid, _, _) in table.items() if ppid in frontier}
        found += [pid for pid in frontier if table[pid][2] == PROCESS_NAME.decode()]
    return found


# ------------------------------------------------------------------------------------------------ bench list
@pytest.mark.parametrize("what, expected", [
    ("algos", ["ddpg", "td3", "sac", "mmddpg-8-avg", "mddpg-3", "paper"]),
    ("suites", ["pybullet", "mujoco", "classic", "Pendulum-v1", "HopperBulletEnv-v0"]),
    ("config", ["batch_size", "total_steps", "eval_every", "critic_lr", "mixture"]),
])
def test_list(tmp_path, what, expected):
    r = bench(tmp_path, "list", what)
    assert r.returncode == 0, r.stderr
    for word in expected:
        assert word in r.stdout, f"{word!r} missing from `bench list {what}`"
    assert list(tmp_path.iterdir()) == []  # listing writes nothing


# ------------------------------------------------------------------------------------------------ bench run
def test_run_grid_then_rerun_skips_finished(tmp_path):
    out = tmp_path / "res"
    cmd = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg,td3", "--seeds", "2", "--workers", "2",
           "--out", str(out), "--no-progress", *TINY]
    r = bench(tmp_path, *cmd)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "4 to run" in r.stdout
    assert "4 done, 0 failed" in r.stdout

    store = Store(db_url(out))
    runs = store.runs()
    assert len(runs) == 4
    assert {(row["algo"], row["seed"]) for row in runs} == {("ddpg", 0), ("ddpg", 1), ("td3", 0), ("td3", 1)}
    for row in runs:
        assert row["status"] == "done", row
        assert row["env"] == "Pendulum-v1"
        assert row["step"] == row["total_steps"] == 600
        assert row["config"]["batch_size"] == 32 and row["config"]["hidden"] == [64, 64]
        assert eval_steps(store, row["id"]) == [200, 400, 600]
        assert (out / "runs" / row["id"] / "checkpoint.pt").is_file()

    md, csv = (out / "leaderboard.md").read_text(), (out / "leaderboard.csv").read_text()
    for text in (md, csv):
        assert "ddpg" in text and "td3" in text and "Pendulum-v1" in text
    assert csv.splitlines()[0] == "table,env,algo,mean,std,seeds,setting,tasks"

    rows_before = metric_rows(store)
    again = bench(tmp_path, *cmd)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "0 to run, 4 already finished" in again.stdout
    assert metric_rows(store) == rows_before
    assert all(row["status"] == "done" for row in store.runs())
    store.close()


def test_sigkill_mid_run_then_resume(tmp_path):
    out = tmp_path / "res"
    cmd = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--seeds", "1", "--workers", "1",
           "--steps", "3000", "--eval-every", "500", "--out", str(out), "--no-progress", "--set", *OVERRIDES]
    proc = start_bench(tmp_path, *cmd)
    try:
        wait_for(lambda: (out / "overbench.db").exists(), 60, proc, "the database exists")
        store = Store(db_url(out))
        wait_for(lambda: len(store.runs()) == 1, 60, proc, "the run is registered")
        run_id = store.runs()[0]["id"]
        wait_for(lambda: len(eval_steps(store, run_id)) >= 2, 120, proc, "two evaluations")
    finally:
        kill_group(proc)
    assert proc.returncode == -signal.SIGKILL

    row = store.get_run(run_id)
    assert row["status"] != "done"
    killed_at = eval_steps(store, run_id)
    assert 2 <= len(killed_at) < 6 and killed_at == [500 * (i + 1) for i in range(len(killed_at))]
    assert (out / "runs" / run_id / "checkpoint.pt").is_file()

    r = bench(tmp_path, "run", "--resume", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 to run" in r.stdout
    row = store.get_run(run_id)
    assert row["status"] == "done", row
    assert row["step"] == 3000
    assert eval_steps(store, run_id) == [500, 1000, 1500, 2000, 2500, 3000]
    assert (out / "runs" / run_id / "checkpoint.pt").is_file()
    assert len(store.runs()) == 1
    store.close()


def test_resume_without_database_is_bad_input(tmp_path):
    r = bench(tmp_path, "run", "--resume", "--out", str(tmp_path / "res"))
    assert r.returncode == 2
    assert r.stderr.startswith("bench: error:") and "no database" in r.stderr
    assert not (tmp_path / "res").exists()


# ------------------------------------------------------------------------------------------------ bad input
RUN = ["run", "--algos", "ddpg", "--envs", "Pendulum-v1", "--no-progress"]
BAD_INPUT = {
    "unknown suite": (["run", "--suite", "nosuch", "--algos", "ddpg"], ["nosuch", "pybullet", "mujoco", "classic"]),
    "unknown env": (["run", "--envs", "NoSuchEnv-v0", "--algos", "ddpg"], ["NoSuchEnv-v0"]),
    "discrete env": (["run", "--envs", "CartPole-v1", "--algos", "ddpg"], ["CartPole-v1", "Box"]),
    "unknown algo": ([*RUN, "--algos", "foo"], ["'foo'", "ddpg", "mmddpg-<n>-{avg,min,avg1}", "td3"]),
    "unknown mixture": ([*RUN, "--algos", "mmddpg-8-mean"], ["mean", "avg, min, avg1"]),
    "steps 0": ([*RUN, "--steps", "0"], ["--steps"]),
    "steps abc": ([*RUN, "--steps", "abc"], ["--steps", "abc"]),
    "seeds -1": ([*RUN, "--seeds", "-1"], ["--seeds"]),
    "workers 0": ([*RUN, "--workers", "0"], ["--workers"]),
    "unknown --set key": ([*RUN, "--set", "nosuchkey=1"], ["nosuchkey", "batch_size", "critic_lr", "total_steps"]),
    "bad --set value": ([*RUN, "--set", "batch_size=abc"], ["batch_size", "int"]),
    "unusable --db": ([*RUN, "--db", "nosuch://x"], ["nosuch"]),
    "no --suite/--envs": (["run", "--algos", "ddpg"], ["--suite", "classic"]),
    "leaderboard format": (["leaderboard", "--format", "xml"], ["xml", "md", "csv"]),
    "empty --envs": (["run", "--envs", ",", "--algos", "ddpg"], ["--envs", "names no env"]),
    "in-memory --db": ([*RUN, "--db", "sqlite://"], ["in-memory", "sqlite:///PATH"]),
    "zero updates per block": ([*RUN, "--set", "update_every=1", "updates_per_step=0.5"],
                               ["updates per block", "whole number"]),
    "no update in the run": ([*RUN, "--steps", "500"], ["no gradient update", "update_after"]),
    "--resume alone with --steps": (["run", "--resume", "--steps", "100"], ["--resume", "--steps"]),
    "--resume alone with --set": (["run", "--resume", "--set", "n=3"], ["--resume", "--set"]),
    "bad remedy in an id": ([*RUN, "--algos", "ddpg+nosuch=1"], ["nosuch", "remedy fields", "critics"]),
}


@pytest.mark.parametrize("case", list(BAD_INPUT))
def test_bad_input_exits_2_with_one_line(tmp_path, case):
    args, mentions = BAD_INPUT[case]
    out = tmp_path / "res"
    r = bench(tmp_path, *args, "--out", str(out), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("bench: error: "), r.stderr
    for word in mentions:
        assert word in lines[0], f"{word!r} not in {lines[0]!r}"
    assert r.stdout == ""
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["leaderboard", "plot", "profile"])
def test_out_that_is_a_file_is_bad_input(tmp_path, command):
    url = f"sqlite:///{tmp_path}/overbench.db"
    Store(url).close()  # an empty database, so the --out check is what fails
    blocker = tmp_path / "afile"
    blocker.write_text("keep me")
    args = {"leaderboard": ["leaderboard", "--db", url], "plot": ["plot", "--db", url],
            "profile": ["profile", "--algos", "ddpg", "--env", "Pendulum-v1"]}[command]
    r = bench(tmp_path, *args, "--out", str(blocker), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.splitlines() == [r.stderr.strip()] and "cannot use --out" in r.stderr, r.stderr
    assert blocker.read_text() == "keep me"


def test_grid_names_each_run_once():
    cfg = registry.parse("ddpg").config()
    grid = make_grid([("ddpg", cfg), ("ddpg", cfg)], ["Pendulum-v1", "Pendulum-v1"], [0, 1])
    assert sorted(s.seed for s in grid) == [0, 1]
    assert len({s.run_id for s in grid}) == 2


def test_checkpoint_is_used_only_with_its_config_and_its_evaluation_rows(tmp_path):
    from bench.run.worker import usable_checkpoint

    store = Store(f"sqlite:///{tmp_path}/overbench.db")
    (spec,) = make_grid([("ddpg", registry.parse("ddpg").config())], ["Pendulum-v1"], [0])
    store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                     total_steps=spec.config["total_steps"])
    state = {"cfg": dict(spec.config), "counters": {"step": 1000}}
    assert usable_checkpoint(None, spec, store) is None
    assert usable_checkpoint(state, spec, store) is None  # this database has no evaluation at 1000
    store.log_metrics(spec.run_id, 1000, {"eval_return": -1.0})
    assert usable_checkpoint(state, spec, store) is state
    other = {**state, "cfg": {**spec.config, "batch_size": 7}}
    assert usable_checkpoint(other, spec, store) is None  # another run's checkpoint
    hidden_as_tuple = {**state, "cfg": {**spec.config, "hidden": tuple(spec.config["hidden"])}}
    assert usable_checkpoint(hidden_as_tuple, spec, store) is hidden_as_tuple  # pickled vs JSON config


# ------------------------------------------------------------------------------------------------ failures
def test_executor_isolates_a_failed_run(tmp_path):
    out = tmp_path / "res"
    cfg = apply_overrides(registry.parse("ddpg").config(), [*OVERRIDES, "total_steps=600", "eval_every=200"])
    good, broken = make_grid([("ddpg", cfg)], ["Pendulum-v1", "NoSuchEnv-v0"], [0])
    url = db_url(out)
    store = Store(url)
    for spec in (good, broken):
        store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                         total_steps=spec.config["total_steps"])
    events: list[tuple] = []
    statuses = LocalExecutor(2).run([broken, good], url, str(out), events.append)

    assert statuses == {good.run_id: "done", broken.run_id: "failed"}
    bad_row, good_row = store.get_run(broken.run_id), store.get_run(good.run_id)
    assert bad_row["status"] == "failed" and "NoSuchEnv-v0" in bad_row["error"]
    assert bad_row["finished"] is not None
    assert eval_steps(store, broken.run_id) == []
    assert good_row["status"] == "done" and good_row["error"] is None
    assert eval_steps(store, good.run_id) == [200, 400, 600]
    assert (broken.run_id, "failed") in {(e[0], e[1]) for e in events}
    assert (good.run_id, "done") in {(e[0], e[1]) for e in events}
    store.close()


def test_nan_loss_marks_run_diverged(tmp_path):
    """A step size of 1e30 overflows the first update: diverged, exit 1, and a re-run skips it."""
    out = tmp_path / "res"
    cmd = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--out", str(out), "--no-progress",
           *TINY, "critic_lr=1e30", "actor_lr=1e30"]
    r = bench(tmp_path, *cmd)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    store = Store(db_url(out))
    (row,) = store.runs()
    assert row["status"] == "diverged", row
    assert "diverged at step" in row["error"]
    assert 100 <= row["step"] < 600
    assert "0 done, 1 failed or diverged" in r.stdout
    assert f"diverged {row['id']}: diverged at step" in r.stdout
    assert (out / "leaderboard.md").is_file() and (out / "leaderboard.csv").is_file()  # empty, but written

    again = bench(tmp_path, *cmd)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "0 to run, 1 already finished" in again.stdout
    store.close()


def test_killed_worker_fails_alone_and_exit_code_is_1(tmp_path):
    """A hard crash of one run's process (SIGKILL) marks only that run failed; the grid goes on."""
    out = tmp_path / "res"
    cmd = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--seeds", "2", "--workers", "1",
           "--out", str(out), "--no-progress", *TINY]
    proc = start_bench(tmp_path, *cmd)
    try:
        wait_for(lambda: (out / "overbench.db").exists(), 60, proc, "the database exists")
        store = Store(db_url(out))

        def first_running() -> bool:
            return any(row["seed"] == 0 and row["status"] == "running" for row in store.runs())

        wait_for(first_running, 60, proc, "seed 0 is running")
        wait_for(lambda: len(worker_pids(proc.pid)) == 1, 30, proc, "its worker process")
        (victim,) = worker_pids(proc.pid)
        os.kill(victim, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        kill_group(proc)
    assert proc.returncode == 1, stdout + stderr
    assert "Traceback" not in stderr

    by_seed = {row["seed"]: row for row in store.runs()}
    assert by_seed[0]["status"] == "failed" and "worker process died" in by_seed[0]["error"]
    assert by_seed[1]["status"] == "done"
    assert eval_steps(store, by_seed[1]["id"]) == [200, 400, 600]
    assert "1 done, 1 failed or diverged" in stdout
    assert f"failed {by_seed[0]['id']}: worker process died" in stdout
    leaderboard = (out / "leaderboard.md").read_text()
    assert "ddpg" in leaderboard and "Pendulum-v1" in leaderboard

    # the same command retries the failed run and skips the finished one
    again = bench(tmp_path, *cmd)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "1 to run, 1 already finished" in again.stdout
    assert {row["status"] for row in store.runs()} == {"done"}
    assert eval_steps(store, by_seed[0]["id"]) == [200, 400, 600]
    store.close()


def test_start_up_imports_stay_light():
    """Building the parser loads no heavy library, and a run's worker path neither pandas nor SciPy: seconds
    per `bench` process and per run process (a regression here costs the test suite minutes)."""
    heavy = "('torch', 'scipy', 'pandas', 'optuna', 'matplotlib')"
    probes = {
        "from bench.cli import build_parser; build_parser()": "[]",
        ("import bench.run.worker, bench.run.storage, algorithms.trainer, bench.measure.compute, "
         "bench.measure.instruments"): "['torch']",
    }
    for code, expected in probes.items():
        probe = f"import sys; {code}; print(sorted({{m.split('.')[0] for m in sys.modules}} & set({heavy})))"
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == expected, (code, out.stdout)


def test_run_processes_import_benchs_code_not_a_checkout_in_the_working_directory(tmp_path):
    """Started from a folder holding another copy of the packages (a second checkout), the run processes use
    what ``bench`` imports: Python 3.11's forkserver would put its working directory first on its path."""
    decoy = tmp_path / "algorithms"
    decoy.mkdir()
    (decoy / "__init__.py").write_text("from pathlib import Path\nPath(__file__).with_name('IMPORTED').touch()\n")
    script = Path(sys.executable).with_name("bench")  # the console script: its path starts with the venv's bin/
    assert script.is_file(), f"{script} missing (pip install -e . makes it)"
    r = subprocess.run([str(script), "run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--workers", "1",
                        "--out", str(tmp_path / "res"), "--no-progress", "--no-leaderboard", *TINY],
                       check=False, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=240)
    assert r.returncode == 0 and "1 done, 0 failed" in r.stdout, r.stdout + r.stderr
    assert not (decoy / "IMPORTED").exists()


THREADS_IN_A_RUN_PROCESS = """
import os
from bench.run.executors import start_forkserver

def threads_after_a_matmul(answer):
    import numpy as np
    a = np.ones((512, 512))
    a @ a  # an OpenBLAS gemm: its thread pool, sized when numpy loaded (in the forkserver), would start here
    answer.put(len(os.listdir("/proc/self/task")))  # counted before put starts the queue's feeder thread

if __name__ == "__main__":
    ctx = start_forkserver()
    answer = ctx.Queue()
    proc = ctx.Process(target=threads_after_a_matmul, args=(answer,))
    proc.start()
    print(answer.get(timeout=120))
    proc.join(timeout=30)
"""


@pytest.mark.skipif(sys.version_info < (3, 11), reason="Python 3.10 spawns run processes (no PYTHONSAFEPATH)")
def test_a_process_forked_for_a_run_computes_on_one_thread(tmp_path):
    """In a fresh process (so the forkserver is this test's), with no thread variable set by the caller."""
    script = tmp_path / "threads.py"
    script.write_text(THREADS_IN_A_RUN_PROCESS)
    env = {k: v for k, v in _env().items() if k not in executors.ONE_THREAD}
    r = subprocess.run([sys.executable, str(script)], check=False, cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=240)
    assert r.returncode == 0, r.stderr
    assert int(r.stdout.split()[-1]) == 1


@pytest.mark.skipif(sys.version_info < (3, 11), reason="Python 3.10 spawns run processes (no PYTHONSAFEPATH)")
def test_a_forkserver_that_dies_mid_grid_is_restarted_with_benchs_path(tmp_path):
    """The forkserver killed while the first of two runs trains (that run fails with it); the second run's
    process comes from a new forkserver started as the first was (multiprocessing's own restart would have
    neither bench's path nor the thread settings)."""
    from multiprocessing import forkserver

    out = tmp_path / "res"
    cfg = apply_overrides(registry.parse("ddpg").config(), [*OVERRIDES, "total_steps=600", "eval_every=200"])
    specs = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [0, 1])
    url = db_url(out)
    store = Store(url)
    for spec in specs:
        store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                         total_steps=spec.config["total_steps"])
    servers: list[int] = []

    def on_event(event: tuple) -> None:
        pid = forkserver._forkserver._forkserver_pid  # private: the pid multiprocessing keeps
        if not servers or servers[-1] != pid:
            servers.append(pid)
            if len(servers) == 1:
                os.kill(pid, signal.SIGKILL)

    statuses = LocalExecutor(1).run(specs, url, str(out), on_event)
    assert statuses == {specs[0].run_id: "failed", specs[1].run_id: "done"}
    server = forkserver._forkserver._forkserver_pid
    assert server != servers[0]
    assert b"PYTHONSAFEPATH=1" in Path(f"/proc/{server}/environ").read_bytes()
    store.close()


# ------------------------------------------------------------------------------------------------ reading writes nothing
def _fingerprint(folder: Path) -> dict:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


def test_reading_commands_never_write_to_the_database(tmp_path, capsys):
    """leaderboard, findings, run --estimate and list open the database read-only: its bytes, its mtime and
    its folder (no -wal/-shm left) stay as they were, in WAL mode and in rollback-journal mode (a packed copy)."""
    import sqlite3
    from contextlib import closing

    from bench.cli import main
    from tests.fixtures import fixture_db

    dbs = tmp_path / "dbs"
    url = f"sqlite:///{dbs / 'overbench.db'}"
    fixture_db.build(url).close()
    out = tmp_path / "out"
    commands = [["leaderboard", "--db", url, "--out", str(out)],  # (plot opens its store as leaderboard does)
                ["findings", "--db", url, "--out", str(out)], ["list", "algos"],
                ["run", "--envs", "HopperBulletEnv-v0", "--algos", "ddpg", "--estimate", "--db", url,
                 "--out", str(out)]]
    for mode, argvs in (("wal", commands), ("delete", commands[:1])):  # delete: a WAL switch would write the header
        with closing(sqlite3.connect(dbs / "overbench.db")) as c:
            c.execute(f"PRAGMA journal_mode={mode}")
        before = _fingerprint(dbs)
        for argv in argvs:
            assert main(argv) == 0, (argv, capsys.readouterr())
            assert _fingerprint(dbs) == before, argv
    assert (out / "leaderboard.md").is_file() and (out / "findings.md").is_file()


def test_the_committed_campaign_database_reads_as_it_is_and_opens_for_writing(tmp_path):
    import lzma
    import shutil

    from bench.run.schema import SCHEMA_VERSION

    packed = Path(__file__).resolve().parent.parent / "results" / "campaign" / "overbench.db.xz"
    if not packed.is_file():
        pytest.skip(f"no committed campaign database at {packed}")
    db = tmp_path / "overbench.db"
    with lzma.open(packed) as z, open(db, "wb") as f:
        shutil.copyfileobj(z, f)
    before = db.read_bytes(), db.stat().st_mtime_ns
    with Store(f"sqlite:///{db}", read_only=True) as store:
        runs = store.runs()
        assert len(runs) >= 480 and {r["status"] for r in runs} <= {"done", "diverged", "failed"}
        assert len(store.run_stats_frame()) == len(runs)
    assert (db.read_bytes(), db.stat().st_mtime_ns) == before
    with Store(f"sqlite:///{db}") as store:  # a writer (make campaign) brings it up to this schema
        assert len(store.runs()) == len(runs)
        with store.engine.connect() as conn:
            assert conn.exec_driver_sql("SELECT version FROM overbench_schema").scalar() == SCHEMA_VERSION
