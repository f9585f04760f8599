"""Tier-4 learning tests: one per family on Pendulum-v1 (random policy ≈ −1200).

Each must reach a mean evaluation return ≥ −400 within 15,000 environment steps. A run stops
at the first evaluation that reaches the threshold, so a passing test costs less than the cap.
The overrides shorten only the warm-up (start_steps/update_after) and evaluation; the learners
keep their DESIGN §2 defaults (300-300 networks, lr, γ, τ, batch 100, 1 update per step; REDQ, TQC: see EXTRA).
"""

import time

import pytest
import torch

from algorithms.config import apply_overrides
from algorithms.registry import parse
from algorithms.trainer import Trainer

THRESHOLD = -400.0
OVERRIDES = ["total_steps=15000", "start_steps=1000", "update_after=1000", "eval_every=500",
             "eval_episodes=5", "diag_every=0", "instrument_every=0"]
"""Evaluations every 500 steps (every earlier check point, 2500, 5000, …, is still one, and evaluation and the
instruments never move the training streams — tests/test_compute.py, tests/test_instruments.py — so a run stops
no later than with evaluations every 2500) and no overestimation instruments: only the stop comes sooner."""


# REDQ at its G = 20 would make ~20× SAC's updates (minutes here); the learning test runs it at G = 5 with
# one actor step per env step as in the preset (policy_delay = G), N = 10, M = 2 unchanged.
# TQC with sb3-contrib's default of 2 critics (25 quantiles each, the top 2 per critic dropped, as the preset):
# it reached the threshold at the same evaluation (step 4,000) as with the preset's 5, in 129 s instead of 279 s
# (one run each, side by side, 2-core VM beside the campaign; 2026-12-17). The 5-critic preset is in the smoke tests.
EXTRA = {"redq": ["updates_per_step=5", "policy_delay=5"], "tqc": ["critics=2"]}


@pytest.mark.parametrize("algo", ["td3", "sac", "mmddpg-3-avg", "redq", "tqc"])
def test_reaches_threshold_on_pendulum(algo):
    torch.set_num_threads(1)
    cfg = apply_overrides(parse(algo).config(), OVERRIDES + EXTRA.get(algo, []))
    trainer = Trainer(cfg, "Pendulum-v1")
    t0 = time.perf_counter()
    rows = trainer.train(stop=lambda step, row: row["eval_return"] >= THRESHOLD)
    trainer.close()
    best = max(r["eval_return"] for r in rows)
    print(f"{algo}: best eval return {best:.1f} at step {trainer.step} in {time.perf_counter() - t0:.0f}s")
    assert best >= THRESHOLD, f"{algo} reached only {best:.1f} in {trainer.step} steps"
