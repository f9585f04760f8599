"""A/B benchmark (not a test): ``learner.update`` and ``learner.explore`` of an older checkout vs this tree.

    git worktree add /tmp/before <commit>
    .venv/bin/python tests/soak/ab_update.py /tmp/before ddpg,td3,sac,mmddpg-8-avg 3

Each measurement is a fresh child process (one torch thread, subnormals flushed) importing the code of one
side; repetitions are interleaved and the median is shown, so load on a shared machine hits both sides.
"""
import json
import os
import statistics
import subprocess
import sys

CHILD = r'''
import sys, time, json, numpy as np, torch
torch.set_num_threads(1); torch.set_flush_denormal(True)
from algorithms.registry import parse
from algorithms.learner import ActorCritic
from algorithms.buffer import ReplayBuffer
algo = sys.argv[1]; cfg = parse(algo).config(); O, A = 26, 6
torch.manual_seed(0); L = ActorCritic(cfg, O, A)
buf = ReplayBuffer(30000, O, A, seed=0); rng = np.random.default_rng(0)
o = rng.standard_normal(O).astype(np.float32)
for i in range(5000):
    o2 = rng.standard_normal(O).astype(np.float32); term, trunc = i % 997 == 0, i % 1000 == 999
    buf.add(o, rng.uniform(-1, 1, A).astype(np.float32), float(rng.standard_normal()), o2, term, trunc)
    o = rng.standard_normal(O).astype(np.float32) if (term or trunc) else o2
bs = [buf.sample(cfg.batch_size, cfg.n, cfg.gamma) for _ in range(60)]
for b in bs[:20]: L.update(b)
t = time.perf_counter()
for i in range(200): L.update(bs[i % 60])
upd = (time.perf_counter() - t) / 200
ob = bs[0].obs[0]; r = np.random.default_rng(0)
for _ in range(200): L.explore(ob, r)
t = time.perf_counter()
for _ in range(2000): L.explore(ob, r)
act = (time.perf_counter() - t) / 2000
print(json.dumps({"update_ms": upd * 1e3, "explore_ms": act * 1e3}))
'''
old = sys.argv[1]; algos = sys.argv[2].split(","); reps = int(sys.argv[3])
res = {(a, side): [] for a in algos for side in ("before", "after")}
for rep in range(reps):
    for a in algos:
        for side, path in (("before", old), ("after", os.getcwd())):
            env = dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1")
            out = subprocess.run([sys.executable, "-c", CHILD, a], capture_output=True, text=True, env=env, cwd=path,
                                 check=True)
            res[(a, side)].append(json.loads(out.stdout.strip().splitlines()[-1]))
load = os.getloadavg()[0]
for a in algos:
    b = {k: statistics.median(r[k] for r in res[(a, "before")]) for k in ("update_ms", "explore_ms")}
    n = {k: statistics.median(r[k] for r in res[(a, "after")]) for k in ("update_ms", "explore_ms")}
    print(f"{a:14s} update {b['update_ms']:.2f} -> {n['update_ms']:.2f} ms ({b['update_ms']/n['update_ms']:.2f}x)   "
          f"explore {b['explore_ms']*1e3:.0f} -> {n['explore_ms']*1e3:.0f} us ({b['explore_ms']/n['explore_ms']:.2f}x)")
print("load average at the end:", load)
