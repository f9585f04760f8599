"""Not a test: the per-op floor of an update — DDPG and TD3 with 4-4 networks and batch 4 (arithmetic ≈ 0),
so the time is what the update's ~130 torch calls cost around their arithmetic.

    .venv/bin/python tests/soak/op_floor.py
"""
import dataclasses
import time

import numpy as np
import torch

from algorithms.buffer import ReplayBuffer
from algorithms.learner import ActorCritic
from algorithms.registry import parse

torch.set_num_threads(1)
O, A = 26, 6
for algo in ["ddpg", "td3"]:
    cfg = dataclasses.replace(parse(algo).config(), hidden=(4, 4), batch_size=4)
    learner = ActorCritic(cfg, O, A)
    buf = ReplayBuffer(3000, O, A, seed=0)
    rng = np.random.default_rng(0)
    o = rng.standard_normal(O).astype(np.float32)
    for _ in range(2000):
        o2 = rng.standard_normal(O).astype(np.float32)
        buf.add(o, rng.uniform(-1, 1, A).astype(np.float32), 0.5, o2, False, False)
        o = o2
    batches = [buf.sample(cfg.batch_size, cfg.n, cfg.gamma) for _ in range(60)]
    for b in batches:
        learner.update(b)
    t = time.perf_counter()
    for _ in range(10):
        for b in batches:
            learner.update(b)
    print(f"{algo}: update with 4-4 networks, batch 4: {(time.perf_counter() - t) / 600 * 1e3:.2f} ms")
