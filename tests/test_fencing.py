"""Issue 14, review items: owner-fenced writes, which checkpoint a resume uses, ``--gpus-per-run``.

The checks that need a real server or cluster (the fence on PostgreSQL, GPU requests reaching Ray, a lost
event actor, held runs never submitted) are in tests/test_cluster.py; they reuse :func:`two_owners_on_one_run`.
"""

from __future__ import annotations

import threading
import time
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
import sqlalchemy as sa

from algorithms import registry
from algorithms.config import apply_overrides
from bench.run import leases, worker
from bench.run.grid import make_grid
from bench.run.schema import runs_table
from bench.run.storage import Store
from tests.test_cli import OVERRIDES, eval_steps


def _spec(store: Store, total: int = 200, seed: int = 0):
    cfg = apply_overrides(registry.parse("ddpg").config(), [f"total_steps={total}", "eval_every=100", *OVERRIDES])
    (spec,) = make_grid([("ddpg", cfg)], ["Pendulum-v1"], [seed])
    store.upsert_run(spec.run_id, algo=spec.algo, env=spec.env, seed=seed, config=spec.config, total_steps=total)
    return spec


def _expire(store: Store, run_id: str) -> None:
    """Age the holder's heartbeat past the lease (it stopped beating)."""
    old = datetime.now(timezone.utc) - timedelta(seconds=leases.LEASE_S + 1)
    store._write(lambda c: c.execute(sa.update(runs_table).where(runs_table.c.id == run_id).values(heartbeat=old)))


# ------------------------------------------------------------------------------------------------ fenced writes
def two_owners_on_one_run(store: Store) -> None:
    """Owner A holds a run and writes; B takes it over (A's lease expired): A's writes are refused from then on,
    nothing of them lands, and B's go through. A takeover attempted while A's write transaction is open waits
    for it (the fence is part of the write's transaction). Runs on SQLite here, on PostgreSQL in test_cluster."""
    spec = _spec(store)
    rid = spec.run_id
    a, b = leases.new_owner(), leases.new_owner()
    assert leases.claim(store, rid, a)
    data_a = store.fenced(leases.owner_fence(rid, a))
    data_a.log_metrics(rid, 100, {"eval_return": 1.0})
    data_a.set_step(rid, 100)

    entered = threading.Event()  # A's write is in progress when B tries to take over
    m = sa.table("metrics", sa.column("run_id"), sa.column("step"), sa.column("name"), sa.column("value"))

    def slow_write(conn) -> None:
        entered.set()
        time.sleep(1.0)
        conn.execute(sa.insert(m).values(run_id=rid, step=150, name="eval_return", value=1.5))

    writer = threading.Thread(target=lambda: data_a._write(slow_write))
    writer.start()
    assert entered.wait(30)
    assert leases.claim(store, rid, b, lease_s=0)  # the fence refreshed A's beat: only lease_s=0 lets B in now
    assert 150 in store.metric_steps(rid)  # B's claim committed after A's open write, never in its middle
    writer.join(timeout=30)

    for write in (lambda: data_a.log_metrics(rid, 200, {"eval_return": 2.0}), lambda: data_a.set_step(rid, 200),
                  lambda: data_a.truncate_metrics(rid, after_step=0), lambda: data_a.log_run_stats(rid, {"x": 1.0}),
                  lambda: data_a.log_event(rid, "stale"), lambda: data_a.mark_done(rid),
                  lambda: data_a.mark_failed(rid, "stale")):
        with pytest.raises(leases.ClaimLost):
            write()
    row = store.get_run(rid)
    assert row["owner"] == b and row["status"] == "queued" and row["step"] == 100
    assert store.metric_steps(rid) == {100, 150} and not store.has_run_stats(rid) and not store.events(rid)

    data_b = store.fenced(leases.owner_fence(rid, b))
    data_b.log_metrics(rid, 200, {"eval_return": 2.0})
    data_b.mark_done(rid)
    assert store.metric_steps(rid) == {100, 150, 200} and store.get_run(rid)["status"] == "done"


def test_a_taken_over_owner_writes_nothing_sqlite(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'db.sqlite'}")
    try:
        two_owners_on_one_run(store)
    finally:
        store.close()


def test_a_worker_that_lost_its_run_before_its_first_write_reports_held(tmp_path, monkeypatch):
    """execute's own writes are fenced: a takeover between the claim and the first write (before any heartbeat
    could notice) stops the worker with "held", and the run's row stays the new holder's."""
    store = Store(f"sqlite:///{tmp_path / 'db.sqlite'}")
    spec = _spec(store)
    real_claim = leases.claim

    def claim_then_lose(st, run_id, owner, lease_s=leases.LEASE_S):
        assert real_claim(st, run_id, owner, lease_s)
        st._write(lambda c: c.execute(sa.update(runs_table).values(owner="other:1:x")))  # taken over at once
        return True

    monkeypatch.setattr(leases, "claim", claim_then_lose)
    events: list = []
    q = type("Q", (), {"put": staticmethod(events.append)})
    assert worker.execute(spec, store.url, str(tmp_path), q) == "held"
    row = store.get_run(spec.run_id)
    assert row["owner"] == "other:1:x" and row["status"] == "queued" and row["started"] is None
    assert not store.metric_steps(spec.run_id) and [e[1] for e in events] == ["held"]
    store.close()


# ------------------------------------------------------------------------------------------------ checkpoint choice
def test_choose_checkpoint():
    default = Path("/ckpt/runs/r/checkpoint.pt")
    assert worker.choose_checkpoint(None, default) == (default, None)
    assert worker.choose_checkpoint(str(default), default) == (default, None)  # nothing written yet
    path, why = worker.choose_checkpoint("/elsewhere/runs/r/checkpoint.pt", default)
    assert path == default and "does not exist here" in why and str(default) in why


def test_a_resume_uses_the_stored_checkpoint_if_it_exists_else_the_checkpoint_dir(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'db.sqlite'}")
    spec = _spec(store)
    rid = spec.run_id
    first, second = tmp_path / "a", tmp_path / "b"
    stored = first / "runs" / rid / "checkpoint.pt"

    def run_again(root: Path) -> list[tuple]:
        store._write(lambda c: c.execute(sa.update(runs_table).values(status="queued")))  # e.g. a rerun asked for
        events: list = []
        q = type("Q", (), {"put": staticmethod(events.append)})
        assert worker.execute(spec, store.url, str(root), q) == "done"
        return [e[4] for e in events if e[1] == "note"]

    assert worker.execute(spec, store.url, str(first)) == "done"
    assert store.get_run(rid)["checkpoint"] == str(stored) and stored.is_file()

    notes = run_again(second)  # the stored path exists: it wins over the new checkpoint directory
    assert len(notes) == 1 and f"stored path {stored}" in notes[0]
    assert store.get_run(rid)["checkpoint"] == str(stored) and not second.exists()
    assert any(f"stored path {stored}" in e["message"] for e in store.events(rid))
    assert eval_steps(store, rid) == [100, 200]

    for f in stored.parent.glob("checkpoint*.pt"):  # the stored path is gone (another machine's folder, moved)
        f.unlink()
    notes = run_again(second)
    moved = second / "runs" / rid / "checkpoint.pt"
    assert f"under the checkpoint directory: {moved}" in notes[0] and "does not exist here" in notes[0]
    assert any("restarting from step 0" in n for n in notes[1:])  # no checkpoint there: a fresh start, said so
    assert store.get_run(rid)["checkpoint"] == str(moved) and moved.is_file()
    assert eval_steps(store, rid) == [100, 200]
    store.close()


# ------------------------------------------------------------------------------------------------ --gpus-per-run
def test_task_options_request_the_gpus():
    from bench.run.ray_executor import task_options

    assert task_options() == {"num_cpus": 1, "num_gpus": 0.0}
    assert task_options(0.5) == {"num_cpus": 1, "num_gpus": 0.5}
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            task_options(bad)


@pytest.mark.parametrize(("flags", "says"), [
    (["--executor", "ray", "--gpus-per-run", "-0.5"], "expected a number >= 0"),
    (["--executor", "ray", "--gpus-per-run", "nan"], "expected a number >= 0"),
    (["--gpus-per-run", "1"], "needs --executor ray"),
])
def test_bad_gpus_per_run_is_one_line_exit_2(tmp_path, capsys, flags, says):
    from bench.cli import main

    argv = ["run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--no-progress", "--out", str(tmp_path / "res"), *flags]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error:") and says in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "res").exists()
    tune = ["tune", "--env", "Pendulum-v1", "--algo", "ddpg", "--n", "1:2", "--trials", "1",
            "--storage", f"sqlite:///{tmp_path / 's.db'}", "--out", str(tmp_path / "t"), *flags]
    assert main(tune) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "t").exists() and not (tmp_path / "s.db").exists()
