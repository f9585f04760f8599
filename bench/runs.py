"""Runs: the grid (suite × algorithms × seeds), run ids, and executing one run in a worker.

A run is identified by a deterministic id built from its algorithm, env, seed and a hash of its
full config, so re-running the same command finds the same runs: finished ones are skipped,
unfinished ones continue from their last checkpoint (``results/runs/<run-id>/checkpoint.pt``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import socket
import subprocess
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path

from algorithms.config import Config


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
    """``<algo>__<env>__s<seed>__<hash>``; the hash covers the config fields that differ from
    the defaults, so adding a new field (with a default) keeps existing run ids."""
    defaults = Config().to_dict()
    changed = {k: v for k, v in config.items() if k not in defaults or _norm(v) != _norm(defaults[k])}
    digest = hashlib.sha1(json.dumps(changed, sort_keys=True, default=str).encode()).hexdigest()[:8]
    return f"{algo}__{env}__s{seed}__{digest}"


def _norm(value):
    return list(value) if isinstance(value, tuple) else value


def make_grid(algos: list[tuple[str, Config]], envs: list[str], seeds: list[int],
              suite: str | None = None) -> list[RunSpec]:
    """Expand algorithms × envs × seeds into :class:`RunSpec` s (env-major, seeds innermost).

    A run named twice (``--envs A,A``, ``--algos ddpg,ddpg-1``) appears once.
    """
    specs: dict[str, RunSpec] = {}
    for env in envs:
        for algo, base in algos:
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
    root = Path(__file__).resolve().parent.parent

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


# -- checkpoints -------------------------------------------------------------------------------
def run_dir(results_dir: str | Path, run_id: str) -> Path:
    return Path(results_dir) / "runs" / run_id


def usable_checkpoint(state: dict | None, spec: RunSpec, store) -> dict | None:
    """``state`` if it belongs to this run in this database, else None (the run starts afresh).

    A checkpoint at step S > 0 is used only when its config equals the run's and the database
    holds the evaluation row at S (a checkpoint left beside a new or different database would
    otherwise skip the evaluations up to S).
    """
    if state is None:
        return None

    def canonical(cfg: dict | None) -> str:
        return json.dumps(cfg, sort_keys=True, default=str)  # tuples and lists alike

    step = int(state.get("counters", {}).get("step", 0))
    if canonical(state.get("cfg")) != canonical(spec.config):
        return None  # another run's checkpoint
    if step > 0 and step not in store.metric_steps(spec.run_id):
        return None  # its evaluations are not in this database
    return state


def save_checkpoint(path: Path, state: dict) -> None:
    """Write atomically: a temp file in the same directory, then ``os.replace``."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".ckpt-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: Path) -> dict | None:
    import torch

    if not path.exists():
        return None
    return torch.load(path, map_location="cpu", weights_only=False)


# -- executing one run (inside a worker process) -------------------------------------------------
def execute(spec: RunSpec, db_url: str, results_dir: str, events=None) -> str:
    """Train one run to completion (or resume it); return its final status.

    ``events`` is an optional queue receiving ``(run_id, kind, step, total, last_return)``
    tuples for the live view. Exceptions are caught: the run is marked ``failed`` (or
    ``diverged``) with the message and step, and the grid goes on.
    """
    import torch

    from algorithms.trainer import Diverged, Trainer
    from bench.compute import ComputeInstrument
    from bench.instruments import InstrumentConfig, OverestimationInstrument
    from bench.storage import Store

    torch.set_num_threads(1)
    store = Store(db_url)
    cfg = Config.from_dict(spec.config)
    ckpt_path = run_dir(results_dir, spec.run_id) / "checkpoint.pt"

    def emit(kind: str, step: int, ret: float | None = None) -> None:
        if events is not None:
            events.put((spec.run_id, kind, step, cfg.total_steps, ret))

    trainer = None
    instrument = OverestimationInstrument(InstrumentConfig(  # overestimation columns in every metrics row
        expansion=cfg.instrument_every > 0, bias=cfg.instrument_every > 0, every=max(cfg.instrument_every, 1),
        reservoir_size=cfg.instrument_reservoir, bias_states=cfg.instrument_bias_states))
    compute = ComputeInstrument()  # propagations, FLOPs and phase timings (run_stats + metrics columns)
    try:
        store.mark_running(spec.run_id, host=socket.gethostname(), versions=package_versions())
        trainer = Trainer(cfg, spec.env, hooks=(instrument, compute))
        state = usable_checkpoint(load_checkpoint(ckpt_path), spec, store)
        if state is not None:
            trainer.load_state_dict(state)
        start_step = trainer.step
        compute.attach(trainer)  # counts from here: a resumed run's stats cover its last segment
        store.truncate_metrics(spec.run_id, after_step=trainer.step)
        store.set_step(spec.run_id, trainer.step)
        emit("start", trainer.step)

        def on_eval(step: int, row: dict) -> None:
            store.log_metrics(spec.run_id, step, row)
            save_checkpoint(ckpt_path, trainer.state_dict())
            store.set_step(spec.run_id, step)
            emit("eval", step, row["eval_return"])

        trainer.train(on_eval=on_eval, on_progress=lambda step, ret: emit("progress", step, ret))
        if trainer.step > start_step:  # a run resumed at its last step keeps the stats it has
            store.log_run_stats(spec.run_id, compute.totals())
        store.mark_done(spec.run_id)
        emit("done", trainer.step)
        return "done"
    except Diverged as exc:
        store.mark_failed(spec.run_id, str(exc), status="diverged", step=exc.step)
        emit("diverged", exc.step)
        return "diverged"
    except Exception as exc:  # noqa: BLE001 - isolate the failure to this run
        step = trainer.step if trainer is not None else 0
        message = f"{type(exc).__name__}: {exc}"
        store.mark_failed(spec.run_id, message + "\n" + traceback.format_exc(limit=8), step=step)
        emit("failed", step)
        return "failed"
    finally:
        instrument.close()
        if trainer is not None:
            trainer.close()
