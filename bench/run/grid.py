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
    tensorboard: str | None = None
    """A folder for live TensorBoard scalars (``bench run --tensorboard``; not part of the run's identity)."""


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
