"""SBX side of ``bench perf --against sbx``: one Stable Baselines Jax run, in SBX's own virtual environment.

SBX (PyPI ``sbx-rl``) is Stable-Baselines3 with JAX learners: its updates are jit-compiled and a block of
``gradient_steps`` updates runs as one compiled loop. It needs JAX, flax and optax beside SB3 and torch,
so it lives in a virtual environment of its own (:func:`ensure_venv`), created by ``bench perf`` on first
use from the package index pip is set up with, outside the repository (default
``$XDG_CACHE_HOME/overbench/sbx-venv``, i.e. ``~/.cache/overbench/sbx-venv``). The packages both sides use
(torch, numpy, gymnasium, pybullet, pybullet_envs_gymnasium, stable-baselines3) are pinned to the versions
of the environment ``bench`` runs in, so both sides step the same simulator; the env comes from the same
:func:`suites.make_env` (``suites`` and this module are put on the child's ``PYTHONPATH``, nothing else of
overbench).

A measurement runs as ``<venv>/bin/python -m bench.measure.perf_sbx '<json job>'`` with JAX on the CPU and
on one thread (:func:`child_environ`: ``JAX_PLATFORMS=cpu``, ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false
intra_op_parallelism_threads=1``, one torch/BLAS thread) and prints one JSON line ``{"steps_per_s": …}``.
The hyperparameters come from overbench's preset (:func:`preset_hparams`, in ``bench``'s process) and are
mapped to SBX's constructor arguments by :func:`sbx_kwargs`. The first :data:`JIT_STEPS` steps after the
random warm-up are not timed: JAX compiles the policy and the update loop there (each distinct update-block
signature once: TD3's policy-delay phase at ``train_freq=1`` gives two); the child counts the XLA compilations
that still happen inside the timed window (``compiles_in_window``, expected 0).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

SBX_PACKAGES = ("sbx-rl", "jax[cpu]")
"""What the SBX environment gets beyond :data:`SHARED`."""
SHARED = ("torch", "numpy", "gymnasium", "pybullet", "pybullet_envs_gymnasium", "stable-baselines3")
"""Installed at the exact versions of ``bench``'s own environment (torch first, on its own, as the Makefile does)."""
JIT_STEPS = 100
"""Env steps after the warm-up that are run but not timed (JIT compilation): two update blocks at
``train_freq=50``, a hundred at ``train_freq=1``."""
XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
STAMP = ".overbench-sbx"
"""File in the venv holding the requirements it was made with; a different list re-installs."""
IMPORT_CHECK = "import sbx, jax, flax, optax, torch, stable_baselines3, pybullet_envs_gymnasium"


class PeerUnavailable(RuntimeError):
    """The peer's environment could not be created or used (one-line message)."""


# -- the virtual environment (in bench's process) ---------------------------------------------------
def default_venv() -> Path:
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "overbench" / "sbx-venv"


def requirements(version=None) -> list[str]:
    """pip requirement strings: :data:`SHARED` pinned to this environment's versions, then :data:`SBX_PACKAGES`.

    ``version(name) -> str`` (default :func:`importlib.metadata.version`); torch's local tag (``+cpu``) is
    dropped, so pip picks the build this machine's pip is set up with."""
    if version is None:
        from importlib.metadata import version
    pins = [f"{name}=={version(name).split('+')[0]}" for name in SHARED]
    return [*pins, *SBX_PACKAGES]


def venv_python(venv: Path) -> Path:
    return Path(venv) / "bin" / "python"


def venv_ready(venv: Path, reqs: list[str]) -> bool:
    stamp = Path(venv) / STAMP
    return venv_python(venv).exists() and stamp.exists() and stamp.read_text().split("\n") == reqs


def ensure_venv(venv: Path | None = None, log=lambda msg: None, reqs: list[str] | None = None) -> Path:
    """The SBX environment's python, created (or brought to ``reqs``) first where needed; minutes the first time.

    Raises :class:`PeerUnavailable` (one line: the failing step and pip's last line) when it cannot be made."""
    import subprocess

    venv = Path(venv or default_venv())
    reqs = requirements() if reqs is None else reqs
    if venv_ready(venv, reqs):
        return venv_python(venv)

    def step(what: str, cmd: list[str]) -> None:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            tail = (out.stderr.strip() or out.stdout.strip()).splitlines()[-1:] or ["(no output)"]
            raise PeerUnavailable(f"cannot create the SBX environment in {venv}: {what} failed: {tail[0]}")

    log(f"creating the SBX environment in {venv} (once; a few minutes): {' '.join(reqs)}")
    (venv / STAMP).unlink(missing_ok=True)
    if not venv_python(venv).exists():
        step("python -m venv", [sys.executable, "-m", "venv", str(venv)])
    pip = [str(venv_python(venv)), "-m", "pip", "install", "--disable-pip-version-check", "-q"]
    step("pip install torch", [*pip, reqs[0]])  # torch alone first: nothing else picks its build
    step("pip install", [*pip, *reqs])
    step("the import check", [str(venv_python(venv)), "-c", IMPORT_CHECK])
    (venv / STAMP).write_text("\n".join(reqs))
    return venv_python(venv)


def child_environ(pythonpath: str) -> dict[str, str]:
    """The SBX child's environment: JAX on the CPU, one thread for XLA, torch and BLAS; ``pythonpath`` only."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return {**env, "PYTHONPATH": pythonpath, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": XLA_FLAGS, "OMP_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "TF_CPP_MIN_LOG_LEVEL": "2"}


def run_sbx_child(python: Path, job: dict) -> dict:
    """Run one job in the SBX environment (a fresh process); its JSON answer.

    Only the ``bench`` and ``suites`` packages are visible to it (symlinked into a temporary folder on its
    ``PYTHONPATH``), so none of ``bench``'s own environment shadows the SBX one."""
    import subprocess
    import tempfile

    import bench
    import suites
    from bench.measure.perf import pin_to_one_core

    with tempfile.TemporaryDirectory(prefix="overbench-sbx-") as tmp:
        for pkg in (bench, suites):
            src = Path(pkg.__file__).resolve().parent
            os.symlink(src, Path(tmp) / src.name)
        out = subprocess.run([str(python), "-m", "bench.measure.perf_sbx", json.dumps(job)], capture_output=True,
                             text=True, env=child_environ(tmp), cwd=tmp, check=False, preexec_fn=pin_to_one_core())
    if out.returncode != 0:
        raise RuntimeError(f"sbx {job.get('algo')}: exit {out.returncode}: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- hyperparameters ----------------------------------------------------------------------------------
HPARAMS = ("hidden", "actor_lr", "critic_lr", "gamma", "tau", "batch_size", "buffer_size", "act_noise",
           "target_noise", "target_noise_clip", "policy_delay", "alpha", "target_entropy", "critics",
           "quantiles", "drop_quantiles")
"""The :class:`~algorithms.config.Config` fields SBX's constructors take a counterpart of."""


def preset_hparams(algo: str) -> dict:
    """The fields of :data:`HPARAMS` of overbench preset ``algo`` (JSON-ready; run in ``bench``'s process)."""
    from algorithms.registry import parse

    cfg = parse(algo).config()
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in ((k, getattr(cfg, k)) for k in HPARAMS)}


def sbx_kwargs(algo: str, hp: dict, act_dim: int, update_every: int, n_steps: int, warmup: int,
               seed: int) -> tuple[str, dict]:
    """(SBX class name, constructor kwargs) for SBX ``algo`` in {'ddpg', 'td3', 'sac', 'tqc'} from overbench's
    hyperparameters ``hp`` (:func:`preset_hparams`). Pure: no SBX import; the Gaussian exploration noise is
    given as ``action_noise_std`` (built as SB3's ``NormalActionNoise`` by :func:`sbx_model`).

    ``update_every`` U: ``train_freq=U, gradient_steps=U`` (one update per env step, in blocks of U, as
    overbench's ``update_every``). SBX's learning_rate is the actor's (and, for SAC/TQC, the entropy
    coefficient's); qf_learning_rate the critics'. TQC in SBX has two critics, always.
    """
    kw = {"learning_rate": hp["actor_lr"], "qf_learning_rate": hp["critic_lr"], "buffer_size": hp["buffer_size"],
          "learning_starts": warmup, "batch_size": hp["batch_size"], "tau": hp["tau"], "gamma": hp["gamma"],
          "train_freq": update_every, "gradient_steps": update_every, "n_steps": n_steps,
          "policy_kwargs": {"net_arch": list(hp["hidden"])}, "seed": seed, "verbose": 0}
    if algo in ("ddpg", "td3"):
        kw["action_noise_std"] = hp["act_noise"]
        kw["policy_kwargs"]["n_critics"] = hp["critics"]
    if algo == "ddpg":  # SBX's DDPG sets policy_delay 1 and no target smoothing itself
        return "DDPG", kw
    if algo == "td3":
        return "TD3", {**kw, "policy_delay": hp["policy_delay"], "target_policy_noise": hp["target_noise"],
                       "target_noise_clip": hp["target_noise_clip"]}
    if algo not in ("sac", "tqc"):
        raise ValueError(f"no SBX counterpart for {algo!r} (ddpg, td3, sac, tqc)")
    kw.update(ent_coef=f"auto_{hp['alpha']:g}", target_entropy=float(hp["target_entropy"]) * act_dim,
              policy_delay=hp["policy_delay"])
    if algo == "sac":
        kw["policy_kwargs"]["n_critics"] = hp["critics"]
        return "SAC", kw
    if hp["critics"] != 2:
        raise ValueError(f"SBX's TQC has 2 critics; the overbench side must too (got {hp['critics']})")
    kw["policy_kwargs"]["n_quantiles"] = hp["quantiles"]
    return "TQC", {**kw, "top_quantiles_to_drop_per_net": hp["drop_quantiles"]}


# -- the child (in the SBX environment) ------------------------------------------------------------
def sbx_model(algo: str, env, hp: dict, update_every: int, n_steps: int, warmup: int, seed: int):
    """The SBX model of :func:`sbx_kwargs` on ``env``, on the CPU."""
    import numpy as np
    import sbx
    from stable_baselines3.common.noise import NormalActionNoise

    act_dim = int(np.prod(env.action_space.shape))
    name, kw = sbx_kwargs(algo, hp, act_dim, update_every, n_steps, warmup, seed)
    std = kw.pop("action_noise_std", None)
    if std is not None:
        kw["action_noise"] = NormalActionNoise(np.zeros(act_dim), std * np.ones(act_dim))
    return getattr(sbx, name)("MlpPolicy", env, device="cpu", **kw)


def sbx_steps_per_s(algo: str, env_id: str, steps: int, warmup: int, hp: dict, update_every: int = 1,
                    n_steps: int = 1, seed: int = 0) -> dict:
    """``{"steps_per_s", "cores", "compiles_in_window"}`` of SBX ``algo`` over ``steps`` env steps after
    ``warmup`` random ones and :data:`JIT_STEPS` untimed ones (``cores``: process CPU time ÷ wall time in the
    timed window)."""
    import jax
    import torch

    from bench.measure.perf_sb3 import timed_learn
    from suites import make_env

    torch.set_num_threads(1)
    if jax.default_backend() != "cpu":
        raise RuntimeError(f"JAX runs on {jax.default_backend()}, not the CPU")
    compiles = [0]
    window = [False]

    def on_event(event: str, *_args, **_kwargs) -> None:
        if window[0] and "backend_compile" in event:
            compiles[0] += 1

    jax.monitoring.register_event_duration_secs_listener(on_event)
    env = make_env(env_id, seed=seed)
    model = sbx_model(algo, env, hp, update_every, n_steps, warmup, seed)
    skip = -(-JIT_STEPS // update_every) * update_every  # a whole number of update blocks

    def mark(started: bool) -> None:
        window[0] = started

    result = timed_learn(model, warmup + skip, steps, on_window=mark)
    env.close()
    return {**result, "compiles_in_window": compiles[0]}


if __name__ == "__main__":
    print(json.dumps(sbx_steps_per_s(**json.loads(sys.argv[1]))))
