"""Benchmark suites and the env factory (DESIGN §3).

Public API::

    SUITES, Suite, get_suite(name)              # named lists of gymnasium ids
    resolve_env_id(env_id) -> str               # registered + Box action space, else UnknownEnv
    make_env(env_id, seed=None, max_episode_steps=None) -> gymnasium.Env
    env_info(env_id) -> dict, describe_suites() -> list[dict]
    snapshot(env) -> Snapshot | None, restore(env, snap) -> obs
    quiet_fds()                                 # silence C-level stdout/stderr meanwhile
"""

from suites.factory import FactoryWrapper, UnknownEnv, describe_suites, env_info, make_env, resolve_env_id
from suites.quiet import disable_mujoco_log_file, quiet_enabled, quiet_fds
from suites.registry import SUITES, Suite, UnknownSuite, get_suite
from suites.snapshot import Snapshot, restore, snapshot

__all__ = [
    "SUITES",
    "FactoryWrapper",
    "Snapshot",
    "Suite",
    "UnknownEnv",
    "UnknownSuite",
    "describe_suites",
    "disable_mujoco_log_file",
    "env_info",
    "get_suite",
    "make_env",
    "quiet_enabled",
    "quiet_fds",
    "resolve_env_id",
    "restore",
    "snapshot",
]
