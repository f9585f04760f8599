"""Suites and the env factory: ids, quiet construction, no stray files, seeding, snapshots."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import suites
from suites import SUITES, UnknownEnv, UnknownSuite

REPO = Path(__file__).resolve().parents[1]
SNAPSHOT_ENVS = ["HopperBulletEnv-v0", "Hopper-v5", "Pendulum-v1"]


def _actions(env: gym.Env, n: int, seed: int) -> list[np.ndarray]:
    space = env.action_space
    rng = np.random.default_rng(seed)
    return [rng.uniform(space.low, space.high).astype(space.dtype) for _ in range(n)]


# ---------------------------------------------------------------- registry and ids


def test_suites_hold_the_design_ids():
    assert set(SUITES) == {"pybullet", "mujoco", "classic"}
    assert SUITES["pybullet"].env_ids == (
        "AntBulletEnv-v0", "HalfCheetahBulletEnv-v0", "HopperBulletEnv-v0", "Walker2DBulletEnv-v0"
    )
    assert suites.get_suite("MuJoCo") is SUITES["mujoco"]


def test_every_suite_id_resolves_and_is_described():
    for suite in SUITES.values():
        for env_id in suite.env_ids:
            assert suites.resolve_env_id(env_id) == env_id
    rows = suites.describe_suites()
    assert len(rows) == sum(len(s.env_ids) for s in SUITES.values())
    hopper = next(r for r in rows if r["env_id"] == "HopperBulletEnv-v0")
    assert hopper == {"suite": "pybullet", "env_id": "HopperBulletEnv-v0", "obs_dim": 15, "act_dim": 3,
                      "max_episode_steps": 1000}


def test_env_info():
    info = suites.env_info("Hopper-v5")
    assert (info["obs_dim"], info["act_dim"], info["max_episode_steps"]) == (11, 3, 1000)
    assert info["action_low"] == [-1.0] * 3 and info["action_high"] == [1.0] * 3
    assert suites.env_info("Pendulum-v1")["action_high"] == [2.0]


def test_unknown_suite_message():
    with pytest.raises(UnknownSuite) as err:
        suites.get_suite("atari")
    msg = str(err.value)
    assert "\n" not in msg and "'atari'" in msg and "pybullet, mujoco, classic" in msg
    assert isinstance(err.value, ValueError)


def test_unknown_env_suggests_close_matches():
    with pytest.raises(UnknownEnv) as err:
        suites.resolve_env_id("hoper-v5")
    msg = str(err.value)
    assert "\n" not in msg and "not registered" in msg and "Hopper-v5" in msg
    with pytest.raises(UnknownEnv, match="HopperBulletEnv-v0"):
        suites.resolve_env_id("HoperBulletEnv-v0")


def test_discrete_action_env_is_rejected():
    with pytest.raises(UnknownEnv) as err:
        suites.make_env("CartPole-v1")
    msg = str(err.value)
    assert "\n" not in msg and "Discrete" in msg and "Box" in msg


def test_module_prefixed_id():
    assert suites.resolve_env_id("pybullet_envs_gymnasium:HopperBulletEnv-v0") == "HopperBulletEnv-v0"


# ---------------------------------------------------------------- building: quiet, no stray files


@pytest.mark.parametrize("env_id", ["HopperBulletEnv-v0", "Hopper-v5"])
def test_build_and_step_is_quiet_and_leaves_no_files(env_id, tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    capfd.readouterr()
    env = suites.make_env(env_id, seed=0)
    obs, _ = env.reset(seed=0)
    assert capfd.readouterr().out == ""
    for action in _actions(env, 20, seed=0):
        obs, reward, terminated, truncated, _ = env.step(action)
        assert obs.shape == env.observation_space.shape and np.isfinite(reward)
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    assert list(tmp_path.iterdir()) == []


def test_mujoco_warning_writes_no_log_file(tmp_path, monkeypatch):
    import mujoco

    monkeypatch.chdir(tmp_path)
    env = suites.make_env("Hopper-v5", seed=0)
    env.reset(seed=0)
    data = env.unwrapped.data
    data.qpos[:] = np.nan  # provokes "Nan, Inf or huge value in QPOS"
    mujoco.mj_step(env.unwrapped.model, data)
    assert data.warning[mujoco.mjtWarning.mjWARN_BADQPOS].number > 0
    env.close()
    assert list(tmp_path.iterdir()) == []


_RESOLVE_ONLY = "import suites; suites.describe_suites()"
_RUN = textwrap.dedent("""
    import suites
    env = suites.make_env("HopperBulletEnv-v0", seed=0)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    env.close()
""")


@pytest.mark.parametrize(("code", "quiet"), [(_RESOLVE_ONLY, "1"), (_RUN, "1"), (_RUN, "0")])
def test_fresh_process_import_and_connect_are_silent(code, quiet, tmp_path):
    """In a fresh process pybullet is imported for the first time, and C stdio is fully buffered into
    the pipe: text left in its buffer would come out at exit (`_RESOLVE_ONLY` never connects)."""
    env = {**os.environ, "OVERBENCH_QUIET": quiet, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    if quiet == "1":
        assert proc.stdout == ""
        assert "pybullet build time" not in proc.stderr and "argv[0]" not in proc.stderr
    else:
        assert "pybullet build time" in proc.stdout + proc.stderr and "argv[0]" in proc.stdout
    assert list(tmp_path.iterdir()) == []


def test_quiet_fds_swallows_fd_output_and_replays_it_on_error(capfd, monkeypatch):
    with suites.quiet_fds():
        os.write(1, b"hidden out\n")
        os.write(2, b"hidden err\n")
    os.write(1, b"visible\n")
    captured = capfd.readouterr()
    assert captured.out == "visible\n" and captured.err == ""
    with pytest.raises(RuntimeError), suites.quiet_fds():
        os.write(2, b"why it failed\n")
        raise RuntimeError("boom")
    assert "why it failed" in capfd.readouterr().err
    monkeypatch.setenv("OVERBENCH_QUIET", "0")
    with suites.quiet_fds():
        os.write(1, b"shown\n")
    assert capfd.readouterr().out == "shown\n"


def test_max_episode_steps_override():
    env = suites.make_env("Pendulum-v1", seed=0, max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(a)[3] for a in _actions(env, 5, seed=0)]
    assert flags == [False] * 4 + [True]
    with pytest.raises(ValueError):
        suites.make_env("Pendulum-v1", max_episode_steps=0)


# ---------------------------------------------------------------- seeding and snapshots


@pytest.mark.parametrize("env_id", SNAPSHOT_ENVS)
def test_same_seed_same_first_observation(env_id):
    envs = [suites.make_env(env_id, seed=s) for s in (0, 0, 1)]
    first = [env.reset(seed=s)[0] for env, s in zip(envs, (0, 0, 1))]
    assert np.array_equal(first[0], first[1])
    assert not np.array_equal(first[0], first[2])
    assert np.array_equal(envs[0].action_space.sample(), envs[1].action_space.sample())
    for env in envs:
        env.close()


@pytest.mark.parametrize("env_id", SNAPSHOT_ENVS)
def test_restore_reproduces_the_rollout(env_id):
    env = suites.make_env(env_id, seed=0, max_episode_steps=25)
    obs, _ = env.reset(seed=0)
    for action in _actions(env, 10, seed=1):
        obs, *_ = env.step(action)
    snap = suites.snapshot(env)
    assert snap is not None
    actions = _actions(env, 15, seed=2)  # the last one hits the 25-step time limit
    reference = [env.step(a) for a in actions]
    assert reference[-1][3]  # truncated
    for _ in range(2):  # a snapshot can be restored more than once
        assert np.array_equal(suites.restore(env, snap), obs)
        replay = [env.step(a) for a in actions]
        for (o1, r1, te1, tr1, _), (o2, r2, te2, tr2, _) in zip(reference, replay):
            assert np.array_equal(o1, o2) and r1 == r2 and (te1, tr1) == (te2, tr2)
    env.close()


def test_bullet_snapshot_outliving_its_env_is_freed_quietly(capfd):
    env = suites.make_env("HopperBulletEnv-v0", seed=0)
    env.reset(seed=0)
    kept, dropped = suites.snapshot(env), suites.snapshot(env)
    del dropped  # frees its physics-server state while connected
    gc.collect()
    env.close()
    del kept  # connection gone: nothing left to free, and no error
    gc.collect()
    assert capfd.readouterr().err == ""


def test_snapshot_of_unsupported_env_is_none():
    class Opaque(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.zeros(1, np.float32), 0.0, False, False, {}

    env = suites.FactoryWrapper(Opaque())
    env.reset(seed=0)
    assert suites.snapshot(env) is None
