"""Kill soak (issue 17): SIGKILL a 2-worker `bench run` grid at random moments, many times, then check that
the same command finishes every run with continuous metric rows and whole compute stats.

    python -m tests.soak.kill_soak --kills 20 [--seed 0] [--out /tmp/soak]

Not part of `make test` (it takes minutes); its last line is a one-line summary:
``kills=K runs=R finished=F rows_checked=N mismatches=M``.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import sqlalchemy as sa

ROOT = Path(__file__).resolve().parents[2]


def bench_cmd(out: Path, seeds: int, steps: int) -> list[str]:
    return [sys.executable, "-m", "bench.cli", "run", "--envs", "Pendulum-v1", "--algos", "ddpg,td3", "--seeds",
            str(seeds), "--workers", "2", "--no-progress", "--no-leaderboard", "--steps", str(steps),
            "--eval-every", "250", "--out", str(out), "--set", "start_steps=100", "update_after=100",
            "eval_episodes=1", "batch_size=32", "hidden=64,64"]


def wait_group_gone(pgid: int, timeout: float = 30.0) -> None:
    """Until no live process is left in process group ``pgid`` (a killed worker's claim looks live while its
    pid exists, and the next command would skip its run as held)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = False
        for entry in Path("/proc").iterdir():
            try:
                state, _, group = (entry / "stat").read_text().rsplit(")", 1)[1].split()[:3]
            except (OSError, ValueError, IndexError):
                continue
            alive |= entry.name.isdigit() and int(group) == pgid and state != "Z"
        if not alive:
            return
        time.sleep(0.1)
    raise RuntimeError(f"processes of the killed group {pgid} still exist {timeout:.0f} s after SIGKILL")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--out", default="/tmp/overbench-soak")
    args = p.parse_args()
    out = Path(args.out)
    if (out / "overbench.db").exists():
        (out / "overbench.db").unlink()
    rng = random.Random(args.seed)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = bench_cmd(out, args.seeds, args.steps)
    kills = attempts = 0
    t0 = time.time()
    while kills < args.kills:
        attempts += 1
        proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        time.sleep(rng.uniform(1.5, 8.0))
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            kills += 1
        proc.wait()
        wait_group_gone(proc.pid)
        if attempts > 4 * args.kills:
            break
    final = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    sys.path.insert(0, str(ROOT))
    from bench.run.storage import Store, metrics_table

    store = Store(f"sqlite:///{out / 'overbench.db'}")
    expected = list(range(250, args.steps + 1, 250))
    stats = store.run_stats_frame().set_index("run_id") if store.run_stats_frame().shape[0] else None
    runs = store.runs()
    finished = sum(r["status"] == "done" for r in runs)
    rows = mismatches = 0
    m = metrics_table
    with store.engine.connect() as conn:
        for r in runs:
            steps = [int(s) for s in conn.execute(sa.select(m.c.step).where(
                m.c.run_id == r["id"], m.c.name == "eval_return").order_by(m.c.step)).scalars()]
            rows += len(steps)
            mismatches += steps != expected
            if stats is None or r["id"] not in stats.index or stats.loc[r["id"], "env_steps"] != args.steps:
                mismatches += 1
            mismatches += bool(list((out / "runs" / r["id"]).glob(".ckpt-*.tmp")))
    events = len(store.events())
    print(f"final command exit code {final.returncode}; {events} run event(s) reported (restarts, stale files); "
          f"wall {time.time() - t0:.0f} s")
    print(f"kills={kills} runs={len(runs)} finished={finished} rows_checked={rows} mismatches={mismatches}")
    return 0 if mismatches == 0 and finished == len(runs) and final.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
