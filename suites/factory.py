"""Env ids and the env factory: validate an id once, build quiet, seeded envs (DESIGN §3)."""

from __future__ import annotations

import difflib
import sys
from typing import Any

import gymnasium as gym
import numpy as np

from suites.quiet import disable_mujoco_log_file, import_quietly, quiet_fds
from suites.registry import SUITES

BULLET_MODULE = "pybullet_envs_gymnasium"
"""Importing this module registers the ``*BulletEnv-v0`` ids."""


class UnknownEnv(ValueError):
    """An env id that is not registered, cannot be built, or has no `Box` action space (one-line message)."""


_INFO: dict[str, dict[str, Any]] = {}
"""env id -> `env_info` row, filled by the one build that `resolve_env_id` does per id and process."""


def _registered(env_id: str) -> bool:
    return env_id in gym.registry


def _close_matches(env_id: str) -> list[str]:
    by_lower = {name.lower(): name for name in gym.registry}
    return [by_lower[m] for m in difflib.get_close_matches(env_id.lower(), list(by_lower), n=3, cutoff=0.6)]


def _uses_mujoco(env_id: str) -> bool:
    entry_point = gym.spec(env_id).entry_point
    where = entry_point if isinstance(entry_point, str) else getattr(entry_point, "__module__", "")
    return "mujoco" in (where or "")


def _build(env_id: str, **kwargs: Any) -> gym.Env:
    """`gym.make` with the simulators' start-up output silenced and MuJoCo's log file off."""
    if _uses_mujoco(env_id):
        disable_mujoco_log_file()  # before compiling: compile warnings go to the log file too
    with quiet_fds():
        env = gym.make(env_id, **kwargs)
    if "mujoco" in sys.modules:
        disable_mujoco_log_file()
    return env


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def resolve_env_id(env_id: str) -> str:
    """Check that `env_id` is a registered gymnasium id with a `Box` action space; return it.

    Ids that look like PyBullet ones (or are simply not found) trigger a quiet import of
    ``pybullet_envs_gymnasium`` first. ``"module:EnvId"`` imports ``module`` and returns ``"EnvId"``.
    The env is built once per id and process to inspect its spaces (the result feeds `env_info`).
    Raises `UnknownEnv` with a one-line message.
    """
    env_id = env_id.strip()
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        try:
            import_quietly(module)
        except ImportError as exc:
            raise UnknownEnv(f"cannot import {module!r} for env {env_id!r}: {_one_line(exc)}") from None
    if env_id in _INFO:
        return env_id
    if "bullet" in env_id.lower() or not _registered(env_id):
        try:
            import_quietly(BULLET_MODULE)
        except ImportError:
            pass  # without pybullet the Bullet ids are simply unknown
    if not _registered(env_id):
        matches = _close_matches(env_id)
        hint = f"; did you mean {', '.join(matches)}?" if matches else ""
        raise UnknownEnv(f"env {env_id!r} is not registered in gymnasium{hint}")
    try:
        env = _build(env_id)
    except Exception as exc:  # noqa: BLE001 -- any env's constructor: old versions, missing dependencies, ...
        raise UnknownEnv(f"env {env_id!r} is registered but cannot be built: {_one_line(exc)}") from None
    try:
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise UnknownEnv(
                f"env {env_id!r} has a {type(space).__name__} action space; overbench needs a continuous (Box) one"
            )
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise UnknownEnv(f"env {env_id!r} has an unbounded action space; overbench scales actions from "
                             "[-1, 1] to finite Box bounds")
        _INFO[env_id] = {
            "env_id": env_id,
            "obs_dim": int(gym.spaces.flatdim(env.observation_space)),
            "act_dim": int(np.prod(space.shape)),
            "action_low": np.asarray(space.low, dtype=np.float64).ravel().tolist(),
            "action_high": np.asarray(space.high, dtype=np.float64).ravel().tolist(),
            "max_episode_steps": gym.spec(env_id).max_episode_steps,
        }
    finally:
        with quiet_fds():
            env.close()
    return env_id


def env_info(env_id: str) -> dict[str, Any]:
    """Shapes and limits of `env_id`: env_id, obs_dim, act_dim, action_low/high (lists), max_episode_steps.

    ``max_episode_steps`` is the registered time limit (None if the spec has none).
    """
    env_id = resolve_env_id(env_id)
    info = _INFO[env_id]
    return {**info, "action_low": list(info["action_low"]), "action_high": list(info["action_high"])}


def describe_suites() -> list[dict[str, Any]]:
    """One row per (suite, env): suite, env_id, obs_dim, act_dim, max_episode_steps (`bench list suites`)."""
    rows = []
    for suite in SUITES.values():
        for env_id in suite.env_ids:
            info = env_info(env_id)
            rows.append(
                {
                    "suite": suite.name,
                    "env_id": env_id,
                    "obs_dim": info["obs_dim"],
                    "act_dim": info["act_dim"],
                    "max_episode_steps": info["max_episode_steps"],
                }
            )
    return rows


class FactoryWrapper(gym.Wrapper):
    """Outermost wrapper added by `make_env`.

    It silences the first `reset` (where PyBullet connects to its physics server and prints) and
    remembers the latest observation, which `suites.snapshot` stores so `restore` can return it.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.last_obs: Any = None
        self._first_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if self._first_reset:
            with quiet_fds():
                obs, info = self.env.reset(seed=seed, options=options)
            self._first_reset = False
        else:
            obs, info = self.env.reset(seed=seed, options=options)
        self.last_obs = obs
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.last_obs = obs
        return obs, reward, terminated, truncated, info

    def close(self):
        with quiet_fds():
            super().close()


def make_env(env_id: str, seed: int | None = None, max_episode_steps: int | None = None) -> gym.Env:
    """Build `env_id` with its registered time limit (or `max_episode_steps`), quietly.

    With a `seed`, the action and observation spaces are seeded; the env's own RNG is seeded by the
    caller's first ``env.reset(seed=...)``, as gymnasium intends. The result is wrapped in
    `FactoryWrapper` (quiet first reset, last observation for snapshots).
    """
    env_id = resolve_env_id(env_id)
    kwargs: dict[str, Any] = {}
    if max_episode_steps is not None:
        if max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
        kwargs["max_episode_steps"] = int(max_episode_steps)
    env = FactoryWrapper(_build(env_id, **kwargs))
    if seed is not None:
        env.action_space.seed(seed)
        env.observation_space.seed(seed)
    return env
