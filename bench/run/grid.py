"""The grid (suite × algorithms × seeds), run ids, and the provenance every run records.

A run is identified by a deterministic id built from its algorithm, env, seed and a hash of its
full config, so re-running the same command finds the same runs: finished ones are skipped,
unfinished ones continue from their last checkpoint (:mod:`bench.run.worker`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import subprocess
from dataclasses import dataclass
from pathlib import Path

from algorithms.config import CONFIG_SCHEMA, Config
from algorithms.tasks import check_task


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid: what a worker needs to execute (and resume) a run."""

    run_id: str
    algo: str
    env: str
    seed: int
    config: dict
    suite: str | None = None


def run_id_for(algo: str, env: str, seed: int, config: dict) -> str:
    """``<algo>__<env>__s<seed>__<hash>``; the hash covers the *full* config and
    :data:`~algorithms.config.CONFIG_SCHEMA`, so a changed default (with a bumped schema) or any changed
    field gives a new id, never an old finished run's."""
    payload = {"schema": CONFIG_SCHEMA, "config": config}
    digest = hashlib.sha1(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:8]
    return f"{algo}__{env}__s{seed}__{digest}"


def make_grid(algos: list[tuple[str, Config]], envs: list[str], seeds: list[int],
              suite: str | None = None) -> list[RunSpec]:
    """Expand algorithms × envs × seeds into :class:`RunSpec` s (env-major, seeds innermost).

    A run named twice (``--envs A,A``, ``--algos ddpg,ddpg-1``) appears once.
    """
    specs: dict[str, RunSpec] = {}
    for env in envs:
        for algo, base in algos:
            check_task(base, env)  # a per-task rule (redq-paper, tqc-paper) needs an env of a listed family
            for seed in seeds:
                cfg = dataclasses.replace(base, seed=seed).to_dict()
                run_id = run_id_for(algo, env, seed, cfg)
                specs.setdefault(run_id, RunSpec(run_id, algo, env, seed, cfg, suite))
    return list(specs.values())


def package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version(), "machine": machine_description()}
    for name in ("overbench", "torch", "numpy", "gymnasium", "pybullet", "mujoco", "stable-baselines3"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    commit = source_commit()
    if commit:
        out["commit"] = commit
    return out


def source_commit() -> str | None:
    """The git commit of this source tree (``-dirty`` with uncommitted source changes); None outside git."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=5, check=False)

    try:
        sha = git("rev-parse", "--short", "HEAD")
        if sha.returncode != 0:
            return None
        dirty = git("status", "--porcelain", "--untracked-files=no", "--",
                    "algorithms", "bench", "suites", "pyproject.toml").stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return sha.stdout.strip() + ("-dirty" if dirty else "")


def machine_description() -> str:
    """e.g. 'x86_64, 2 cores, Intel(R) Xeon(R) ...' (CPU model from /proc/cpuinfo where present)."""
    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), model)
    except OSError:
        pass
    return ", ".join(x for x in (platform.machine(), f"{os.cpu_count()} cores", model) if x)




def same_runs_by_config(specs: list[RunSpec], rows: list[dict]) -> list[RunSpec]:
    """``specs`` with each one that the database already holds under another id (same name, env, seed and
    config, e.g. from an older id scheme) replaced by that stored run, so it is skipped when finished and
    resumed, not started again, when not."""
    def key(algo: str, env: str, seed: int, config: dict) -> str:
        full = Config.from_dict(config).to_dict()  # fields added since (with their defaults) compare equal
        return json.dumps([algo, env, int(seed), {k: v for k, v in full.items() if k != "algo"}],
                          sort_keys=True, default=str)

    stored: dict[str, dict] = {}
    rank = {"done": 0, "diverged": 1}
    for row in sorted(rows, key=lambda r: rank.get(r["status"], 2)):
        stored.setdefault(key(row["config"].get("algo", row["algo"]), row["env"], row["seed"], row["config"]), row)
    ids = {r["id"] for r in rows}
    out = []
    for spec in specs:
        row = stored.get(key(spec.algo, spec.env, spec.seed, spec.config))
        if spec.run_id not in ids and row is not None:
            spec = dataclasses.replace(spec, run_id=row["id"])
        out.append(spec)
    return out


# -- resources ---------------------------------------------------------------------------------------
GIB = 2**30
PROCESS_BYTES = int(0.5 * GIB)
"""What one worker process needs besides its replay buffer (torch, the simulator, networks): a rough floor."""


def replay_bytes(config: dict, obs_dim: int, act_dim: int) -> int:
    """Bytes of a run's replay buffer: each observation, action, reward (float32) and 2 flags once, +5%."""
    capacity = min(int(config["buffer_size"]), int(config["total_steps"]))
    return int(capacity * (4 * obs_dim + 4 * act_dim + 4 + 2) * 1.05)


def check_resources(specs: list[RunSpec], workers: int, disk_root: str | Path) -> None:
    """Raise ``MemoryError``/``OSError`` with the estimate when the grid cannot fit (before any run starts).

    Memory: the ``workers`` largest runs at once (buffer + :data:`PROCESS_BYTES` each) against
    ``MemAvailable``. Disk: one checkpoint per run (≈ its buffer) plus the previous generation of the
    runs in flight, against the free space where checkpoints go.
    """
    import shutil

    import suites

    if not specs:
        return
    need = []
    for s in specs:
        info = suites.env_info(s.env)
        need.append((replay_bytes(s.config, info["obs_dim"], info["act_dim"]), s))
    need.sort(key=lambda x: -x[0])
    at_once = need[:max(1, workers)]
    memory = sum(b for b, _ in at_once) + PROCESS_BYTES * len(at_once)
    available = _mem_available()
    biggest, spec = need[0]
    capacity = min(int(spec.config["buffer_size"]), int(spec.config["total_steps"]))
    if available is not None and memory > available:
        raise MemoryError(
            f"replay of {capacity:.3g} × {spec.env} needs {biggest / GIB:.1f} GiB per run; {len(at_once)} run(s) at "
            f"once need {memory / GIB:.1f} GiB with their processes, {available / GIB:.1f} GiB free "
            "(lower --workers or buffer_size)")
    root = Path(disk_root).absolute()
    existing = next(q for q in (root, *root.parents) if q.exists())
    disk = sum(b for b, _ in need) + sum(b for b, _ in at_once)
    free = shutil.disk_usage(existing).free
    if disk > free:
        raise OSError(f"checkpoints of {len(specs)} run(s) need {disk / GIB:.1f} GiB on {existing} "
                      f"({free / GIB:.1f} GiB free; the largest, {capacity:.3g} × {spec.env}, "
                      f"{biggest / GIB:.1f} GiB)")


def _mem_available() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None
