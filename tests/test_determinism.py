"""Tier 3: determinism snapshots (same seed, same metrics), diagnostics that never perturb
learning, and a checkpoint round trip, on short Pendulum-v1 runs."""

import io
import math

import pytest
import torch

from algorithms.config import apply_overrides
from algorithms.registry import parse
from algorithms.trainer import Trainer

ENV = "Pendulum-v1"
TINY = ["total_steps=600", "start_steps=100", "update_after=100", "update_every=50", "eval_every=300",
        "eval_episodes=1", "batch_size=32", "hidden=64,64", "diag_every=50"]
ALGOS = ["ddpg", "td3", "sac"]


def config(algo_id, *extra):
    return apply_overrides(parse(algo_id).config(), TINY + list(extra))


def train(cfg, **kwargs):
    trainer = Trainer(cfg, ENV)
    try:
        rows = trainer.train(**kwargs)
    finally:
        trainer.close()
    return trainer, rows


_RUNS: dict = {}


def rows_of(algo_id, *extra, rep=0):
    """Metrics rows of one tiny run, cached per (algo, overrides, repetition) within this module."""
    key = (algo_id, extra, rep)
    if key not in _RUNS:
        _RUNS[key] = train(config(algo_id, *extra))[1]
    return _RUNS[key]


def without(row, drop_diag=False):
    return {k: v for k, v in row.items() if k != "sps" and not (drop_diag and k.startswith("diag_"))}


@pytest.mark.parametrize("algo_id", ALGOS)
def test_same_seed_same_rows(algo_id):
    first, second = rows_of(algo_id), rows_of(algo_id, rep=1)
    assert len(first) == len(second) == 2
    assert [without(r) for r in first] == [without(r) for r in second]
    assert all(math.isfinite(r["eval_return"]) and math.isfinite(r["q_mean"]) for r in first)


@pytest.mark.parametrize("algo_id", ALGOS)
def test_different_seed_different_rows(algo_id):
    seed0, seed1 = rows_of(algo_id), rows_of(algo_id, "seed=1")
    assert seed0[-1]["eval_return"] != seed1[-1]["eval_return"]
    assert seed0[-1]["q_mean"] != seed1[-1]["q_mean"]


@pytest.mark.parametrize("algo_id", ALGOS)
def test_diagnostics_do_not_perturb_learning(algo_id):
    """diag_every=0 changes nothing but the diag_* columns (TD3 and SAC draw torch noise in the
    diagnostic backups; it must not come out of the learning stream)."""
    with_diag, no_diag = rows_of(algo_id), rows_of(algo_id, "diag_every=0")
    assert all(f"diag_backup_{k}" in r for r in with_diag for k in range(1, 6))
    assert not any(k.startswith("diag_") for r in no_diag for k in r)
    assert [without(r, drop_diag=True) for r in with_diag] == [without(r, drop_diag=True) for r in no_diag]


def test_checkpoint_round_trip():
    cfg = config("td3", "total_steps=800", "eval_every=200")
    straight, straight_rows = train(cfg)

    first = Trainer(cfg, ENV)
    first_rows = first.train(stop=lambda step, row: step >= 400)
    assert first.step == 400 and len(first_rows) == 2
    buf = io.BytesIO()
    torch.save(first.state_dict(), buf)  # through bytes, as bench writes checkpoint.pt
    first.close()
    buf.seek(0)
    state = torch.load(buf, weights_only=False)

    resumed = Trainer(cfg, ENV)
    resumed.load_state_dict(state)
    assert resumed.step == 400 and len(resumed.buffer) == 400 and resumed.learner.updates == 350
    loaded = resumed.learner.state_dict()
    for part in ("critics", "policy"):
        for name, tensor in state["learner"][part].items():
            assert torch.equal(loaded[part][name], tensor), (part, name)
    steps = []
    resumed_rows = resumed.train(on_eval=lambda step, row: steps.append(step))
    resumed.close()

    assert steps == [600, 800] and resumed.step == 800
    rows = first_rows + resumed_rows
    assert len(rows) == len(straight_rows) == 4
    assert [r["updates"] for r in rows] == [r["updates"] for r in straight_rows] == [150, 350, 550, 750]
    assert [r["episodes"] for r in rows] == [r["episodes"] for r in straight_rows]
    assert resumed.learner.updates == straight.learner.updates == 750
    assert resumed.evals == straight.evals == 4
    for row in resumed_rows:
        for key in ("eval_return", "critic_loss", "q_mean", "actor_loss", "diag_backup_1"):
            assert math.isfinite(row[key]), key
