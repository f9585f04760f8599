"""Reliability (issue 17): kill it, corrupt it, race it, feed it nonsense — nothing lost, every failure explained.

One test (or group) per promise; ``bench`` runs as a subprocess where a real process boundary matters.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
import sqlalchemy as sa
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from algorithms import registry
from algorithms.config import Config, ConfigError, apply_overrides
from bench import cli
from bench.run import leases, worker
from bench.run.grid import make_grid
from bench.run.schema import runs_table
from bench.run.storage import Store
from tests.test_cli import (
    OVERRIDES,
    _processes,
    bench,
    db_url,
    eval_steps,
    kill_group,
    start_bench,
    wait_for,
    worker_pids,
)
from tests.test_storage import fill, tiny_tmpfs  # noqa: F401 (a fixture)

GRID = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--workers", "2", "--no-progress",
        "--steps", "2000", "--eval-every", "250", "--set", *OVERRIDES]
"""Two-worker grids of short runs (evaluations every 250 steps: many checkpoints to be killed in)."""


@pytest.fixture
def store(tmp_path):
    s = Store(f"sqlite:///{tmp_path / 'overbench.db'}")
    yield s
    s.close()


def _spec(store: Store, total: int = 400):
    cfg = apply_overrides(registry.parse("ddpg").config(), [f"total_steps={total}", "eval_every=100", *OVERRIDES])
    (spec,) = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [0])
    store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=0, config=spec.config, total_steps=total)
    return spec


def killed_after(tmp_path: Path, cmd: list[str], out: Path, evaluations: int) -> tuple[Store, str]:
    """Start ``bench`` with ``cmd``, SIGKILL its process group once its (only) run logged ``evaluations``
    evaluations and checkpointed the last of them (a kill between an evaluation's row and its checkpoint
    resumes from the checkpoint before: a window a loaded machine widens); return the store and the run id
    once the killed worker is gone (until then its claim is live and a re-run would skip the run as held)."""
    proc = start_bench(tmp_path, *cmd, "--out", str(out))

    def checkpointed() -> bool:
        steps = eval_steps(store, store.runs()[0]["id"]) if store.runs() else []
        if len(steps) < evaluations:
            return False
        state, _ = worker.read_checkpoint(out / "runs" / store.runs()[0]["id"] / "checkpoint.pt")
        return state is not None and state["counters"]["step"] >= steps[-1]

    try:
        wait_for(lambda: (out / "overbench.db").exists(), 60, proc, "the database")
        store = Store(db_url(out))
        wait_for(checkpointed, 120, proc, f"{evaluations} evaluations and their checkpoint")
    finally:
        kill_group(proc)
    owner = store.runs()[0]["owner"]
    wait_for(lambda: owner is None or leases.dead_here(owner), 30, what="the killed worker to exit")
    return store, store.runs()[0]["id"]


# 4. concurrency: an atomic claim with a heartbeat and a lease ---------------------------------------------
def test_a_claim_is_exclusive_until_released_or_expired(store):
    spec = _spec(store)
    a, b = leases.new_owner(), leases.new_owner()
    assert leases.claim(store, spec.run_id, a) and not leases.claim(store, spec.run_id, b)
    assert leases.claim(store, spec.run_id, a)  # the holder may renew
    leases.release(store, spec.run_id, a)
    assert leases.claim(store, spec.run_id, b)
    old = datetime.now(timezone.utc) - timedelta(seconds=leases.LEASE_S + 1)  # b stopped beating
    store._write(lambda c: c.execute(sa.update(runs_table).values(heartbeat=old)))
    assert leases.claim(store, spec.run_id, a)
    store.mark_done(spec.run_id)
    assert not leases.claim(store, spec.run_id, b)  # a finished run is never claimed


def test_a_dead_process_of_this_host_frees_its_claim_at_once(store):
    spec = _spec(store)
    dead = f"{leases.host_id()}:{2**22 + 12345}:deadbeef"  # beyond pid_max: no such process
    assert leases.claim(store, spec.run_id, dead)
    assert leases.live_owner(store.get_run(spec.run_id)) is None
    assert leases.claim(store, spec.run_id, leases.new_owner())


def test_an_exited_but_unreaped_process_counts_as_dead():
    """A zombie's pid still answers ``kill(pid, 0)``; under an init that never reaps (some containers' PID 1)
    a SIGKILLed worker would hold its claim until the lease ran out."""
    child = subprocess.Popen(["true"])  # not waited for: a zombie once it exits
    try:
        wait_for(lambda: leases._zombie(child.pid), 10, what="the child to exit")
        assert leases.dead_here(f"{leases.host_id()}:{child.pid}:deadbeef")
        assert not leases.dead_here(f"{leases.host_id()}:{os.getpid()}:deadbeef")
    finally:
        child.wait()


def test_a_holder_that_lost_its_claim_stops_before_writing(store):
    spec = _spec(store)
    me = leases.new_owner()
    assert leases.claim(store, spec.run_id, me)
    with leases.Heartbeat(store, spec.run_id, me, every=0.05) as hb:
        store._write(lambda c: c.execute(sa.update(runs_table).values(owner="other:1:x")))  # taken over
        wait_for(lambda: hb.lost, 10, what="the heartbeat notices")
        with pytest.raises(leases.ClaimLost):
            hb.check()


def test_two_bench_processes_on_one_grid_never_train_a_run_twice(tmp_path):
    out = tmp_path / "res"
    cmd = [*GRID, "--seeds", "3", "--out", str(out)]
    procs = [start_bench(tmp_path, *cmd)]
    try:
        wait_for(lambda: (out / "overbench.db").exists() and len(Store(db_url(out)).runs()) == 3, 60, procs[0],
                 "the grid is registered")
        procs.append(start_bench(tmp_path, *cmd))
        outs = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            kill_group(p)
    text = "\n".join(o for pair in outs for o in pair)
    store = Store(db_url(out))
    for run in store.runs():
        assert run["status"] == "done", run
        assert text.count(f"done {run['id']}") == 1, text  # trained to completion by exactly one process
        assert eval_steps(store, run["id"]) == list(range(250, 2001, 250))
    assert "held" in text or "being run by another process" in text or "already finished" in text
    store.close()


def test_workers_exit_when_their_parent_is_killed(tmp_path):
    out = tmp_path / "res"
    proc = start_bench(tmp_path, *GRID, "--seeds", "2", "--steps", "20000", "--out", str(out))
    try:
        wait_for(lambda: len(worker_pids(proc.pid)) == 2, 120, proc, "two workers")
        workers = worker_pids(proc.pid)
        # forked from one forkserver (bench's child), not bench's children: killing bench alone must still end them
        if sys.version_info >= (3, 11):  # 3.10 spawns them (bench.run.executors.start_forkserver)
            (server,) = {_parent(pid) for pid in workers}
            assert server != proc.pid and _parent(server) == proc.pid
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, not its process group
        proc.wait(timeout=30)

        def gone() -> bool:
            return not any(Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid) for pid in workers)
        wait_for(gone, 30, what="the workers exit")
    finally:
        kill_group(proc)


def _parent(pid: int) -> int:
    return _processes()[pid][0]


def _state(pid: int) -> str:
    try:
        return "zombie" if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z" else "alive"
    except OSError:
        return "zombie"


# 1. kill safety, 7. compute stats survive resume, 8. checkpoints beside the database ---------------------
def test_random_sigkills_then_the_same_command_finishes_every_run_with_continuous_rows(tmp_path):
    out = tmp_path / "res"
    cmd = [*GRID, "--seeds", "2", "--out", str(out)]
    rng = random.Random(0)
    kills = 0
    for _ in range(5):  # SIGKILL at random moments: during updates, checkpoint writes, database writes
        proc = start_bench(tmp_path, *cmd)
        time.sleep(rng.uniform(2.0, 7.0))
        if proc.poll() is None:
            kills += 1
        kill_group(proc)
    r = bench(tmp_path, *cmd, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert kills >= 3
    store = Store(db_url(out))
    stats = store.run_stats_frame().set_index("run_id")
    for run in store.runs():
        assert run["status"] == "done", run
        assert eval_steps(store, run["id"]) == list(range(250, 2001, 250))  # no duplicate, no gap
        assert stats.loc[run["id"], "env_steps"] == 2000  # compute stats cover every segment
        assert not list((out / "runs" / run["id"]).glob(".ckpt-*.tmp"))
    store.close()


def test_resume_from_another_out_finds_the_checkpoint_beside_the_database(tmp_path):
    out = tmp_path / "res"
    store, run_id = killed_after(tmp_path, [*GRID, "--seeds", "1", "--workers", "1"], out, 3)
    r = bench(tmp_path, "run", "--resume", "--db", db_url(out), "--out", str(tmp_path / "elsewhere"), "--no-progress")
    assert r.returncode == 0, r.stdout + r.stderr
    assert eval_steps(store, run_id) == list(range(250, 2001, 250))
    # resumed from the checkpoint beside the database, not from scratch (a kill between an evaluation's row
    # and its checkpoint makes the resume start at the checkpoint before it: "restarting from step 500")
    assert not [e for e in store.events(run_id) if "restarting from step 0 " in e["message"]]
    assert store.get_run(run_id)["checkpoint"] == str(out / "runs" / run_id / "checkpoint.pt")
    store.close()


# 2. integrity: checksum and config digest --------------------------------------------------------------
def _ckpt_state(step: int, cfg: dict) -> dict:
    return {"cfg": cfg, "counters": {"step": step}, "weights": list(range(1000))}


def test_a_corrupt_checkpoint_is_detected_reported_and_the_previous_one_used(store, tmp_path):
    spec = _spec(store)
    for step in (100, 200):
        store.log_metrics(spec.run_id, step, {"eval_return": -1.0})
    path = tmp_path / "runs" / spec.run_id / "checkpoint.pt"
    worker.save_checkpoint(path, _ckpt_state(100, spec.config))
    worker.save_checkpoint(path, _ckpt_state(200, spec.config))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated
    state, problems = worker._resume_state(spec, store, path)
    assert state["counters"]["step"] == 100
    assert problems and problems[0].startswith("checkpoint.pt: unreadable")
    flipped = bytearray(worker.previous(path).read_bytes())
    flipped[-200] ^= 0xFF  # altered payload, same length
    worker.previous(path).write_bytes(bytes(flipped))
    state, problems = worker._resume_state(spec, store, path)
    assert state is None and len(problems) == 2
    assert any("checksum" in p or "unreadable" in p for p in problems[1:])


def test_a_checkpoint_of_another_config_is_never_used(store, tmp_path):
    spec = _spec(store)
    store.log_metrics(spec.run_id, 100, {"eval_return": -1.0})
    path = tmp_path / "checkpoint.pt"
    worker.save_checkpoint(path, _ckpt_state(100, {**spec.config, "batch_size": 7}))
    state, problems = worker._resume_state(spec, store, path)
    assert state is None and problems == ["checkpoint.pt: it belongs to another config"]


def test_a_corrupt_checkpoint_of_a_real_run_restarts_it_with_a_report(tmp_path):
    out = tmp_path / "res"
    store, run_id = killed_after(tmp_path, [*GRID, "--seeds", "1", "--workers", "1"], out, 2)
    cmd = [*GRID, "--seeds", "1", "--workers", "1", "--out", str(out)]
    folder = out / "runs" / run_id
    for f in folder.glob("checkpoint*.pt"):
        f.write_bytes(b"garbage")
    (folder / ".ckpt-stale.tmp").write_bytes(b"x" * 1000)
    r = bench(tmp_path, *cmd)
    assert r.returncode == 0, r.stdout + r.stderr
    joined = " ".join(r.stdout.split())
    assert f"run {run_id}: progress logged up to step" in joined and "unreadable" in joined
    assert "restarting from step 0" in joined
    assert any("restarting from step 0" in e["message"] for e in store.events(run_id))
    assert not (folder / ".ckpt-stale.tmp").exists()
    assert eval_steps(store, run_id) == list(range(250, 2001, 250))
    store.close()


# 3. runaway values -------------------------------------------------------------------------------------
def test_a_runaway_q_stops_the_run_as_diverged(tmp_path):
    out = tmp_path / "res"
    r = bench(tmp_path, *GRID, "q_bound=1e-9", "--seeds", "1", "--out", str(out))
    assert r.returncode == 1, r.stdout + r.stderr
    (row,) = Store(db_url(out)).runs()
    assert row["status"] == "diverged" and "runaway Q" in row["error"] and "exceeds q_bound 1e-09" in row["error"]
    with pytest.raises(ConfigError, match="q_bound"):
        apply_overrides(Config(), ["q_bound=-1"])


# 6. resource limits ---------------------------------------------------------------------------------------
def test_a_buffer_that_cannot_fit_in_memory_is_refused_up_front(tmp_path, capsys):
    code = cli.main(["run", "--envs", "AntBulletEnv-v0", "--algos", "ddpg", "--steps", "400000000", "--out",
                     str(tmp_path / "res"), "--set", "buffer_size=400000000"])
    err = capsys.readouterr().err
    assert code == 2 and "replay buffer (4e+08 transitions of AntBulletEnv-v0" in err and "GiB free" in err
    assert not (tmp_path / "res").exists()


# 5. nonsense: property-based tests of the two parsers ------------------------------------------------------
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=40))
def test_any_algorithm_id_parses_or_raises_the_documented_error(text):
    try:
        spec = registry.parse(text)
    except registry.UnknownAlgorithm as exc:
        assert "\n" not in str(exc)
    else:
        assert registry.parse(spec.id).id == spec.id  # a parsed id is canonical and parses again


FIELDS = [f for f in Config.__dataclass_fields__]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.text(max_size=30), st.builds(lambda k, v: f"{k}={v}", st.sampled_from(FIELDS),
                                                          st.text(max_size=12))), max_size=4))
def test_any_set_override_applies_or_raises_the_documented_error(items):
    try:
        cfg = apply_overrides(Config(total_steps=2000), items)
    except ConfigError as exc:
        assert "\n" not in str(exc)
    else:
        assert isinstance(cfg, Config)


def test_a_resumed_run_continues_exactly_where_the_simulator_state_can_be_restored(tmp_path):
    """Pendulum's state is plain data, so a checkpoint holds the episode in progress: killed and resumed,
    the run's later metrics equal an uninterrupted run's (MuJoCo/PyBullet restart their episode instead)."""
    cmd = [*GRID, "--seeds", "1", "--workers", "1"]  # instruments on: the reservoir travels too
    whole = tmp_path / "whole"
    assert bench(tmp_path, *cmd, "--out", str(whole)).returncode == 0
    out = tmp_path / "cut"
    store, run_id = killed_after(tmp_path, cmd, out, 3)
    assert store.runs()[0]["status"] != "done"
    state, _ = worker.read_checkpoint(out / "runs" / run_id / "checkpoint.pt")
    assert state["counters"]["step"] >= 500 and state["episode"] is not None  # resumed mid-run, mid-episode
    assert bench(tmp_path, *cmd, "--out", str(out)).returncode == 0
    assert not [e for e in store.events(run_id) if "restarting" in e["message"]]
    keep = ["eval_return", "critic_loss", "actor_loss", "q_mean", "target_mean", "train_return", "episodes",
            "exp_offline_5", "exp_online_5", "exp_gap_5", "bias_mean", "diag_backup_5"]
    a = Store(db_url(whole)).metrics_frame()[["step", *keep]].reset_index(drop=True)
    b = store.metrics_frame()[["step", *keep]].reset_index(drop=True)
    assert a.equals(b), (a, b)
    store.close()


# 7. the disk fills: one line naming the place; freed, the same command goes on ------------------------------------
def test_a_resume_that_does_not_start_where_the_rows_end_says_what_it_did(store, tmp_path, monkeypatch):
    """Rows up to step 300, the newest checkpoint at 200: the run resumes from that checkpoint and says so (not
    "no usable checkpoint")."""
    spec = _spec(store)
    real = worker.save_checkpoint

    def fail_at_300(path, state):
        if state["counters"]["step"] == 300:
            raise RuntimeError("killed while writing the checkpoint of step 300")
        real(path, state)

    monkeypatch.setattr(worker, "save_checkpoint", fail_at_300)
    assert worker.execute(spec, store.url, str(tmp_path)) == "failed"
    monkeypatch.setattr(worker, "save_checkpoint", real)
    assert eval_steps(store, spec.run_id) == [100, 200, 300]
    assert worker.execute(spec, store.url, str(tmp_path)) == "done"
    (note,) = [e["message"] for e in store.events(spec.run_id) if "progress logged" in e["message"]]
    assert note.endswith("progress logged up to step 300; resuming from the checkpoint at step 200 (later rows "
                         "are replaced)"), note
    assert eval_steps(store, spec.run_id) == [100, 200, 300, 400]
    assert worker.resume_note(300, 0, False, ["checkpoint.pt: unreadable (EOFError)"]) == (
        "progress logged up to step 300; checkpoint.pt: unreadable (EOFError); no usable checkpoint: restarting "
        "from step 0 (later rows are replaced)")


DISK_GRID = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--workers", "1", "--no-progress", "--no-leaderboard",
             "--steps", "600", "--eval-every", "200", "--set", *OVERRIDES, "hidden=256,256"]
"""A checkpoint of ≈ 2 MB (networks 256-256): more than a 512 KiB file system holds."""


def _no_upfront_check(monkeypatch) -> None:
    """The up-front check would refuse these grids (as it should): switched off to let the disk fill mid-run."""
    monkeypatch.setattr("bench.run.resources.check_resources", lambda *a, **k: None)


def test_checkpoints_that_do_not_fit_fail_the_run_with_no_space_left_then_it_resumes(tmp_path, tiny_tmpfs,  # noqa: F811
                                                                                      monkeypatch, capfd):
    _no_upfront_check(monkeypatch)
    out = tmp_path / "res"
    cmd = [*DISK_GRID, "--out", str(out), "--checkpoint-dir", str(tiny_tmpfs)]
    assert cli.main(cmd) == 2
    printed = capfd.readouterr()
    (row,) = Store(db_url(out)).runs()
    where = f"no space left on {tiny_tmpfs / 'runs' / row['id']} (writing a checkpoint)"
    assert row["status"] == "failed" and row["error"] == where, row["error"]
    assert printed.err.splitlines() == [f"bench: error: {where}; free space and re-run the same command to continue"]
    assert "Traceback" not in printed.out + printed.err and "unexpected pos" not in printed.out + printed.err
    assert not list((tiny_tmpfs / "runs" / row["id"]).glob(".ckpt-*"))  # no partial file left behind
    subprocess.run(["mount", "-o", "remount,size=32m", str(tiny_tmpfs)], check=True)
    assert cli.main(cmd) == 0
    (row,) = Store(db_url(out)).runs()
    assert row["status"] == "done" and eval_steps(Store(db_url(out)), row["id"]) == [200, 400, 600]


def test_a_database_disk_that_fills_mid_grid_stops_it_with_one_line_then_it_goes_on(tmp_path, tiny_tmpfs,  # noqa: F811
                                                                                    monkeypatch, capfd):
    _no_upfront_check(monkeypatch)
    from bench.run.executors import LocalExecutor

    start = LocalExecutor._start

    def fill_then_start(self, *args):
        fill(tiny_tmpfs)  # the grid is registered; its first run finds the disk full
        return start(self, *args)

    monkeypatch.setattr(LocalExecutor, "_start", fill_then_start)
    cmd = [*DISK_GRID, "--db", f"sqlite:///{tiny_tmpfs}/overbench.db", "--out", str(tmp_path / "res"),
           "--checkpoint-dir", str(tmp_path / "ck")]
    assert cli.main(cmd) == 2
    printed = capfd.readouterr()
    assert "Traceback" not in printed.out + printed.err
    errors = [line for line in printed.err.splitlines() if line.startswith("bench: error:")]
    assert errors == [(f"bench: error: no space left on {tiny_tmpfs} (the database overbench.db); free space and "
                       "re-run the same command to continue")], printed.err
    monkeypatch.setattr(LocalExecutor, "_start", start)
    for f in tiny_tmpfs.glob("filler*"):
        f.unlink()
    assert cli.main(cmd) == 0
    (row,) = Store(f"sqlite:///{tiny_tmpfs}/overbench.db").runs()
    assert row["status"] == "done" and row["step"] == 600


# 6b. what a run needs, from the config's sizes ----------------------------------------------------------------------
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac", "redq", "tqc", "mve", "steve", "mmddpg-8-avg"])
def test_the_parameter_count_of_the_estimate_is_the_learners(algo):
    """Learned parameters and target copies as :func:`bench.run.resources.run_needs` counts them, against the
    modules a trainer builds (Pendulum: O = 3, A = 1)."""
    import torch

    from algorithms.trainer import Trainer
    from bench.run.resources import FLOAT, run_needs

    cfg = apply_overrides(registry.parse(algo).config(), ["total_steps=2000", "buffer_size=1000"])
    trainer = Trainer(cfg, "Pendulum-v1")
    try:
        params = {id(p): p for m in vars(trainer.learner).values() if isinstance(m, torch.nn.Module)
                  for p in m.parameters()}.values()
        learned = sum(p.numel() for p in params if p.requires_grad)
        every = sum(p.numel() for p in params)
    finally:
        trainer.close()
    needs = run_needs(cfg.to_dict(), 3, 1)
    assert needs.parameters == learned
    assert needs.networks == FLOAT * (3 * learned + every)  # + gradients and Adam's two moments of the learned


def test_the_checkpoint_estimate_bounds_a_real_checkpoint(tmp_path):
    """The 1,000-step Pendulum run of the review (default networks): a checkpoint of ≈ 4 MB, estimated within 2×."""
    from bench.run.resources import run_needs

    store = Store(f"sqlite:///{tmp_path}/o.db")
    cfg = apply_overrides(registry.parse("ddpg").config(), ["total_steps=1000", "eval_every=500", "start_steps=100",
                                                            "update_after=100", "eval_episodes=1"])
    (spec,) = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [0])
    store.upsert_run(spec.run_id, algo="ddpg", env="Pendulum-v1", seed=0, config=spec.config, total_steps=1000)
    assert worker.execute(spec, store.url, str(tmp_path)) == "done"
    size = (tmp_path / "runs" / spec.run_id / "checkpoint.pt").stat().st_size
    estimate = run_needs(spec.config, 3, 1).checkpoint
    assert 3e6 < size <= estimate <= 2 * size, (size, estimate)


def test_a_default_grid_is_not_refused(tmp_path):
    """The estimate must not refuse what runs: the paper's set on the largest task, 2 at once, here."""
    from bench.run.resources import _mem_available, run_needs

    specs = make_grid([(s.id, s.config()) for s in registry.expand("all")], ["AntBulletEnv-v0"], [0])
    worst = max(run_needs(s.config, 28, 8).memory for s in specs)
    assert worst < 2 * 2**30, worst  # < 2 GiB per run (1e6 transitions of Ant, saved twice at a checkpoint)
    available = _mem_available()
    if available is not None and available > 4 * 2**30:
        from bench.run.resources import check_resources

        check_resources(specs, 2, tmp_path)  # raises if refused (and the disk here holds ≥ the checkpoints)


def test_the_up_front_check_leaves_out_runs_the_database_has_finished(tmp_path, monkeypatch):
    """A finished run's checkpoint is on disk already and it will not run again: a re-run of a finished grid on a
    nearly full disk is not refused."""
    import shutil

    from bench.cli.run import unfinished

    out = tmp_path / "res"
    store = Store(db_url(out))
    cfg = apply_overrides(registry.parse("ddpg").config(), ["total_steps=400", "eval_every=100", *OVERRIDES])
    specs = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [0, 1])
    for s in specs:
        store.upsert_run(s.run_id, algo=s.algo, env=s.env, seed=s.seed, config=s.config, total_steps=400)
    store.mark_done(specs[0].run_id)
    assert unfinished(specs, db_url(out)) == specs[1:]
    assert unfinished(specs, f"sqlite:///{tmp_path}/none.db") == specs
    real = shutil.disk_usage
    monkeypatch.setattr("bench.run.resources.shutil.disk_usage", lambda p: real(p)._replace(free=2**20))
    store.mark_done(specs[1].run_id)
    argv = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--seeds", "2", "--steps", "400", "--eval-every", "100",
            "--out", str(out), "--no-progress", "--no-leaderboard", "--set", *OVERRIDES]
    assert cli.main(argv) == 0  # both finished: nothing to check, nothing to run
