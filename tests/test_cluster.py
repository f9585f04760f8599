"""Scale-out (issue 14): runs as Ray tasks on a real local cluster, results in a real PostgreSQL server.

The cluster and the server are module fixtures (tests/clusters.py): started once on loopback, torn down
after. ``bench`` runs as a subprocess where a process boundary matters (a killed driver, two concurrent
drivers); the worker-death test drives :class:`RayExecutor` in this process to see every event it delivers.
"""

from __future__ import annotations

import io
import os
import re
import signal
import threading
import time
from datetime import datetime, timedelta, timezone

import pytest
import sqlalchemy as sa
from rich.console import Console

from algorithms import registry
from algorithms.config import apply_overrides
from bench.run import leases
from bench.run.grid import make_grid
from bench.run.progress import LiveView
from bench.run.schema import runs_table
from bench.run.storage import Store
from tests import clusters
from tests.test_cli import OVERRIDES, TINY, eval_steps, kill_group, start_bench, wait_for

pytestmark = pytest.mark.xdist_group("cluster")  # `make test` runs tests on 2 workers: one cluster, one worker

ray_cluster, ray_here, postgres = clusters.ray_cluster, clusters.ray_here, clusters.postgres  # module fixtures

GRID = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg,td3", "--seeds", "2", "--no-progress", "--no-leaderboard"]
"""The 2 × 2 grid (two algorithms × two seeds) of every test here."""


def _done_count(stdout: str) -> int:
    found = re.search(r"finished: (\d+) done", stdout)
    assert found, stdout
    return int(found.group(1))


def _pid(owner: str | None) -> int | None:
    parts = (owner or "").split(":")
    return int(parts[-2]) if len(parts) >= 3 and parts[-2].isdigit() else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


# ------------------------------------------------------------------------------------------------ claims
def test_claim_of_a_dead_remote_holder_is_taken_after_its_lease(tmp_path):
    """A Ray task retried on another node finds the dead worker's claim (a foreign host: no pid to check);
    it takes the run once the lease runs out, and never while the holder beats."""
    store = Store(f"sqlite:///{tmp_path / 'db.sqlite'}")
    store.upsert_run("r", algo="ddpg", env="Pendulum-v1", seed=0, config={}, total_steps=10)
    with store.engine.begin() as conn:
        conn.execute(sa.update(runs_table).where(runs_table.c.id == "r")
                     .values(owner="elsewhere:123:abcd", heartbeat=datetime.now(timezone.utc)))
    assert not leases.claim(store, "r", "here:1:x", lease_s=1.0)
    started = time.monotonic()
    assert leases.claim_within_lease(store, "r", "here:1:x", lease_s=1.0)
    assert time.monotonic() - started >= 0.5  # it waited for the lease, it did not steal
    assert store.get_run("r")["owner"] == "here:1:x"

    live = "elsewhere:456:efgh"
    with store.engine.begin() as conn:
        conn.execute(sa.update(runs_table).where(runs_table.c.id == "r")
                     .values(owner=live, heartbeat=datetime.now(timezone.utc) + timedelta(hours=1)))
    assert not leases.claim_within_lease(store, "r", "here:2:y", lease_s=0.5)  # a live holder keeps it
    assert store.get_run("r")["owner"] == live
    store.close()


# ------------------------------------------------------------------------------------------------ Ray
def test_ray_worker_killed_mid_run_is_retried_from_its_checkpoint(ray_here, tmp_path):
    from bench.run.ray_executor import RayExecutor

    store = Store(f"sqlite:///{tmp_path / 'overbench.db'}")
    cfg = apply_overrides(registry.parse("ddpg").config(), ["total_steps=1500", "eval_every=250", *OVERRIDES])
    (spec,) = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [0])
    store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=0, config=spec.config, total_steps=1500)
    killed: dict = {}

    def kill_the_worker() -> None:  # the run's owner row names the Ray worker process (host:pid:tag)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            row = store.get_run(spec.run_id) or {}
            at = eval_steps(store, spec.run_id)
            if len(at) >= 2 and _pid(row.get("owner")) and row.get("owner", "").startswith(leases.host_id()):
                killed.update(pid=_pid(row["owner"]), at=at)
                os.kill(killed["pid"], signal.SIGKILL)
                return
            time.sleep(0.1)

    events: list[tuple] = []
    screen = io.StringIO()
    view = LiveView(1, 1500, console=Console(file=screen, width=200), enabled=True)

    def on_event(event) -> None:
        events.append(event)
        view.on_event(event)

    killer = threading.Thread(target=kill_the_worker, daemon=True)
    killer.start()
    with view:
        statuses = RayExecutor(ray_here.address, checkpoint_dir=str(tmp_path / "shared")).run(
            [spec], store.url, str(tmp_path / "unused"), on_event)
    killer.join(timeout=5)
    assert killed, "the run's worker was never seen training"
    assert not _alive(killed["pid"])
    assert statuses == {spec.run_id: "done"}
    row = store.get_run(spec.run_id)
    assert row["status"] == "done" and row["step"] == 1500 and row["owner"] is None
    assert eval_steps(store, spec.run_id) == list(range(250, 1501, 250))  # continuous: none missing, none twice
    starts = [ev[2] for ev in events if ev[1] == "start"]
    assert len(starts) == 2 and starts[0] == 0 and starts[1] >= 250  # the retry resumed from a checkpoint
    assert starts[1] <= killed["at"][-1]
    assert not any("restarting from step 0" in e["message"] for e in store.events(spec.run_id))
    seen = {ev[2] for ev in events if ev[1] == "eval"}  # progress reached the view, before and after the kill
    assert 250 in seen and set(range(starts[1] + 250, 1501, 250)) <= seen
    assert f"done {spec.run_id}" in " ".join(screen.getvalue().split())
    assert (tmp_path / "shared" / "runs" / spec.run_id / "checkpoint.pt").is_file()
    assert store.has_run_stats(spec.run_id)
    store.close()


def test_ray_grid_on_postgres_killed_driver_restarted_beside_a_second_bench_run(ray_cluster, postgres, tmp_path):
    """The 2 × 2 grid as Ray tasks with its results in PostgreSQL. The driver is SIGKILLed mid-grid; the same
    command, run again, and a second ``bench run`` of the same grid (local executor) started at the same
    moment on the same server finish what is left between them: every run done by exactly one process,
    none of the killed driver's work lost or redone, no metrics row lost or doubled."""
    db = postgres.new_database()
    shared = ["--db", db, "--checkpoint-dir", str(tmp_path / "shared"), "--out", str(tmp_path / "res"),
              "--steps", "800", "--eval-every", "200", "--set", *OVERRIDES]
    cmd = [*GRID, "--workers", "2", "--executor", "ray", "--ray-address", ray_cluster.address, *shared]
    store = Store(db)
    evaluations = sa.select(sa.func.count()).select_from(sa.table("metrics", sa.column("name"))).where(
        sa.column("name") == "eval_return")

    def evaluated() -> int:
        with store.engine.connect() as conn:
            return int(conn.execute(evaluations).scalar_one())

    proc = start_bench(tmp_path, *cmd)
    try:
        wait_for(lambda: len(store.runs()) == 4 and evaluated() >= 3, 240, proc, "three evaluations")
        workers = {p for p in (_pid(r["owner"]) for r in store.runs()) if p}
    finally:
        kill_group(proc)
    wait_for(lambda: not any(_alive(p) for p in workers), 60, what="Ray to stop the killed driver's tasks")
    before = {r["id"]: r["finished"] for r in store.runs() if r["status"] == "done"}
    assert len(before) < 4

    procs = [start_bench(tmp_path, *cmd), start_bench(tmp_path, *GRID, "--workers", "1", *shared)]
    outs = []
    for p in procs:
        try:
            out, err = p.communicate(timeout=400)
        finally:
            kill_group(p)
        assert p.returncode == 0, out + err
        outs.append(out)
    assert f"{len(before)} already finished" in outs[0]
    assert sum(_done_count(out) for out in outs) == 4 - len(before)  # none done twice, none left out
    runs = store.runs()
    assert len(runs) == 4 and all(r["status"] == "done" and r["step"] == 800 and r["owner"] is None for r in runs)
    m = sa.table("metrics", sa.column("run_id"), sa.column("step"))
    shape: dict[str, dict] = {}
    for row in runs:
        assert eval_steps(store, row["id"]) == [200, 400, 600, 800], row["id"]
        per_step = sa.select(m.c.step, sa.func.count()).where(m.c.run_id == row["id"]).group_by(m.c.step)
        with store.engine.connect() as conn:
            counts = dict(conn.execute(per_step).all())
        assert len({counts[s] for s in (200, 400, 600)}) == 1, counts  # the same metrics each time
        assert shape.setdefault(row["algo"], counts) == counts  # and the same rows as its other seed: none lost
        assert store.has_run_stats(row["id"])
        assert row["checkpoint"].startswith(str(tmp_path / "shared"))
    assert {r["id"]: r["finished"] for r in runs if r["id"] in before} == before  # not run again
    assert not [e for e in store.events() if "took it over" in e["message"]]
    store.close()


def test_tune_on_ray_with_postgres_storage_resumes(ray_here, postgres, tmp_path, capsys):
    """``bench tune --executor ray`` with a bare ``postgresql://`` storage (psycopg 3 is picked): a second
    command with more trials continues the stored study (in this process: the session's Ray job)."""
    import optuna

    from bench.cli import main

    storage = postgres.new_database().replace("postgresql+psycopg://", "postgresql://")
    argv = ["tune", "--env", "Pendulum-v1", "--algo", "ddpg", "--n", "1:4", "--steps", "200", "--eval-every", "100",
            "--seeds", "2", "--workers", "2", "--heartbeat", "1", "--storage", storage, "--study", "pg",
            "--executor", "ray", "--ray-address", ray_here.address, "--checkpoint-dir", str(tmp_path / "shared"),
            "--out", str(tmp_path / "res"), "--set", "start_steps=100", "update_after=100", "update_every=50",
            "eval_episodes=1", "instrument_every=0"]
    assert main([*argv, "--trials", "1"]) == 0, capsys.readouterr()
    (t0,) = optuna.load_study(study_name="pg", storage=storage).trials
    assert t0.state.name == "COMPLETE" and len(t0.user_attrs["seed_values"]) == 2
    capsys.readouterr()

    assert main([*argv, "--trials", "2"]) == 0, capsys.readouterr()
    assert "1 trial(s) stored" in capsys.readouterr().out
    trials = optuna.load_study(study_name="pg", storage=storage).trials
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE"]
    assert trials[0].value == t0.value and trials[0].params == t0.params  # the stored trial is kept as it was
    store = Store(storage)  # the trials' runs are in the same server, linked to their trials
    links = store.trial_runs("pg")
    assert {r["trial"] for r in links} == {0, 1} and len(links) == 4
    assert all(store.get_run(r["run_id"])["status"] == "done" for r in links)
    assert all(store.get_run(r["run_id"])["checkpoint"].startswith(str(tmp_path / "shared")) for r in links)
    store.close()


# ------------------------------------------------------------------------------------------------ inputs
def test_ray_address_without_ray_executor_is_bad_input(tmp_path, capsys):
    from bench.cli import main

    assert main([*GRID, "--ray-address", "127.0.0.1:1", "--out", str(tmp_path / "res"), *TINY]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error:") and "--executor ray" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "res").exists()


def test_bare_postgresql_url_uses_the_installed_driver():
    from sqlalchemy.engine import make_url

    from bench.run.postgres import resolve, with_available_driver

    url = "postgresql://u:p@h:5/db"
    try:
        import psycopg2  # noqa: F401
        want = "postgresql"
    except ImportError:
        want = "postgresql+psycopg"
    assert make_url(resolve(url)).drivername == want
    assert with_available_driver(make_url("postgresql+pg8000://h/db")).drivername == "postgresql+pg8000"
    assert resolve("sqlite:///x.db") == "sqlite:///x.db"


# ------------------------------------------------------------------------------------------------ review items
def test_owner_fenced_writes_on_postgres(postgres):
    """The two-owner check of tests/test_fencing.py on PostgreSQL: a takeover waits for the open write (the fence
    locks the runs row), and the old owner's writes are refused after it."""
    from tests.test_fencing import two_owners_on_one_run

    store = Store(postgres.new_database())
    try:
        two_owners_on_one_run(store)
    finally:
        store.close()


def _tiny_specs(store: Store, total: int, seeds: int) -> list:
    cfg = apply_overrides(registry.parse("ddpg").config(), [f"total_steps={total}", "eval_every=250", *OVERRIDES])
    specs = make_grid([("ddpg", cfg)], ["Pendulum-v1"], list(range(seeds)))
    for spec in specs:
        store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=spec.seed, config=spec.config,
                         total_steps=total)
    return specs


def test_event_actor_killed_mid_grid_loses_no_result_and_gpu_requests_reach_ray(ray_here, tmp_path):
    """The progress actor is killed twice mid-grid: once restartable (it comes back and events flow again), then
    for good (the driver says so and reads evaluations from the database). The grid completes with every
    result in the DB. Each run asks for the cluster's one (declared) GPU, so Ray runs them one after the other."""
    import ray

    from bench.run.ray_executor import RayExecutor

    store = Store(f"sqlite:///{tmp_path / 'overbench.db'}")
    specs = _tiny_specs(store, total=1000, seeds=2)
    executor = RayExecutor(ray_here.address, gpus=1, checkpoint_dir=str(tmp_path / "shared"))
    events: list[tuple] = []
    kills: dict[str, int] = {}

    def on_event(event) -> None:
        events.append(event)
        if event[1] != "eval":
            return
        if "restart" not in kills:
            ray.kill(executor.events, no_restart=False)
            kills["restart"] = len(events)
        elif "dead" not in kills:  # an evaluation that came through the restarted actor
            ray.kill(executor.events, no_restart=True)
            kills["dead"] = len(events)

    statuses = executor.run(specs, store.url, str(tmp_path / "unused"), on_event)
    assert statuses == {s.run_id: "done" for s in specs}
    assert set(kills) == {"restart", "dead"}
    lost = [i for i, ev in enumerate(events) if ev[1] == "note" and "progress stream" in str(ev[4])]
    assert len(lost) == 1 and lost[0] >= kills["dead"]  # the restartable kill did not lose the stream
    after = {(ev[0], ev[2]) for ev in events[lost[0]:] if ev[1] == "eval"}  # evaluations read from the database
    assert after and all(0 < step <= 1000 for _, step in after)
    rows = [store.get_run(s.run_id) for s in specs]
    for spec, row in zip(specs, rows):
        assert row["status"] == "done" and row["step"] == 1000 and row["owner"] is None
        assert eval_steps(store, spec.run_id) == [250, 500, 750, 1000] and store.has_run_stats(spec.run_id)
    first, second = sorted(rows, key=lambda r: r["started"])
    assert second["started"] >= first["finished"]  # one GPU, one run at a time (2 CPUs would allow two)
    store.close()


def test_a_held_run_is_not_submitted_and_runs_once_its_lease_expires(ray_here, tmp_path):
    from bench.run.ray_executor import RayExecutor

    store = Store(f"sqlite:///{tmp_path / 'overbench.db'}")
    (spec,) = _tiny_specs(store, total=250, seeds=1)
    holder = "elsewhere/0-0:123:abcd"  # a live process of another machine
    with store.engine.begin() as conn:
        conn.execute(sa.update(runs_table).values(owner=holder, heartbeat=datetime.now(timezone.utc)))
    events: list[tuple] = []
    executor = RayExecutor(ray_here.address, checkpoint_dir=str(tmp_path / "shared"))
    assert executor.run([spec], store.url, str(tmp_path), events.append) == {spec.run_id: "held"}
    assert [ev[1] for ev in events] == ["note", "held"] and "not submitted" in events[0][4]
    row = store.get_run(spec.run_id)
    assert row["owner"] == holder and row["started"] is None and row["status"] == "queued"

    expired = datetime.now(timezone.utc) - timedelta(seconds=leases.LEASE_S + 1)  # the holder stopped beating
    with store.engine.begin() as conn:
        conn.execute(sa.update(runs_table).values(heartbeat=expired))
    assert executor.run([spec], store.url, str(tmp_path), events.append) == {spec.run_id: "done"}
    assert store.get_run(spec.run_id)["status"] == "done" and eval_steps(store, spec.run_id) == [250]
    store.close()
