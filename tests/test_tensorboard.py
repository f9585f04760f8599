"""TensorBoard output: ``bench export tensorboard`` and ``bench run --tensorboard`` write every metrics row of
the database as scalars, read back here with TensorBoard's own ``EventAccumulator`` and compared row by row."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.measure.tensorboard import tag_for
from bench.run.storage import Store

pytest.importorskip("tensorboard", reason="the optional tensorboard extra is not installed")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

TINY = ["--steps", "600", "--eval-every", "200", "--set", "start_steps=100", "update_after=100",
        "eval_episodes=1", "batch_size=32", "hidden=64,64"]


def read_scalars(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value)] of every scalar in the event files of ``folder``."""
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def stored_scalars(store: Store, run_id: str) -> dict[str, list[tuple[int, float]]]:
    """The same from the database: tag -> [(step, value)] of every finite metric of ``run_id``."""
    frame = store.metrics_frame([run_id])
    out: dict[str, list[tuple[int, float]]] = {}
    for name in frame.columns.drop(["run_id", "algo", "env", "seed", "step"]):
        pairs = [(int(s), float(v)) for s, v in zip(frame["step"], frame[name]) if not math.isnan(v)]
        if pairs:
            out[tag_for(name)] = pairs
    return out


def assert_same(events: dict, stored: dict) -> None:
    assert sorted(events) == sorted(stored)
    for tag, pairs in stored.items():
        assert [s for s, _ in events[tag]] == [s for s, _ in pairs], tag
        np.testing.assert_allclose([v for _, v in events[tag]], [v for _, v in pairs], rtol=1e-6, err_msg=tag)


def bench(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, check=False)


def test_tags_group_the_instruments():
    assert tag_for("eval_return") == "return/eval_return"
    assert tag_for("q_mean") == "q/q_mean" and tag_for("backup_8") == "q/backup_8"
    assert tag_for("bias_mean") == "bias/bias_mean" and tag_for("mc_return_mean") == "bias/mc_return_mean"
    assert tag_for("diag_gap_3") == "gaps/diag_gap_3" and tag_for("exp_online_2") == "gaps/exp_online_2"
    assert tag_for("critic_loss") == "loss/critic_loss" and tag_for("sps") == "speed/sps"
    assert tag_for("alpha") == "sac/alpha" and tag_for("episodes") == "other/episodes"


def test_export_writes_every_stored_row(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'o.db'}")
    for run_id in ("a__Pendulum-v1__s0__x", "b__Pendulum-v1__s1__x"):
        store.upsert_run(run_id, algo=run_id[0], env="Pendulum-v1", seed=0, config={}, total_steps=2000)
    store.log_metrics("a__Pendulum-v1__s0__x", 1000, {"eval_return": -512.25, "q_mean": 3.5, "bias_mean": None})
    store.log_metrics("a__Pendulum-v1__s0__x", 2000, {"eval_return": -140.0, "q_mean": -7.125, "bias_mean": 1.5})
    store.log_metrics("b__Pendulum-v1__s1__x", 1000, {"eval_return": 12.0, "alpha": float("nan")})
    before = (tmp_path / "o.db").read_bytes()
    out = tmp_path / "tb"
    for _ in range(2):  # a second export replaces the folders: the same scalars, not doubled curves
        r = bench("export", "tensorboard", str(out), "--db", f"sqlite:///{tmp_path / 'o.db'}", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    assert (tmp_path / "o.db").read_bytes() == before  # a reading command
    a = read_scalars(out / "a__Pendulum-v1__s0__x")
    assert a == {"return/eval_return": [(1000, -512.25), (2000, -140.0)], "q/q_mean": [(1000, 3.5), (2000, -7.125)],
                 "bias/bias_mean": [(2000, 1.5)]}
    assert read_scalars(out / "b__Pendulum-v1__s1__x") == {"return/eval_return": [(1000, 12.0)]}


def test_export_refuses_an_unknown_run_in_one_line(tmp_path):
    store = Store(f"sqlite:///{tmp_path / 'o.db'}")
    store.upsert_run("a__Pendulum-v1__s0__x", algo="a", env="Pendulum-v1", seed=0, config={}, total_steps=10)
    r = bench("export", "tensorboard", str(tmp_path / "tb"), "--db", f"sqlite:///{tmp_path / 'o.db'}",
              "--runs", "nope", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "nope" in r.stderr
    assert not (tmp_path / "tb").exists()


def test_run_writes_live_scalars_equal_to_the_database(tmp_path):
    out, tb = tmp_path / "res", tmp_path / "tb"
    r = bench("run", "--envs", "Pendulum-v1", "--algos", "ddpg", "--seeds", "1", "--workers", "1", "--out", str(out),
              "--no-progress", "--no-leaderboard", "--tensorboard", str(tb), *TINY, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    store = Store(f"sqlite:///{out / 'overbench.db'}")
    (run,) = store.runs()
    events = read_scalars(tb / run["id"])
    assert [s for s, _ in events["return/eval_return"]] == [200, 400, 600]
    assert {"q/q_mean", "bias/bias_mean", "gaps/exp_gap_1", "loss/critic_loss", "speed/sps"} <= set(events)
    assert_same(events, stored_scalars(store, run["id"]))
