"""Saving and restoring an env's full simulation state, e.g. to roll out Monte-Carlo returns from a state.

`snapshot(env)` captures everything the next `env.step` depends on; `restore(env, snap)` puts it back
and returns the observation the agent saw at that point, so that stepping the same actions afterwards
reproduces the same observations and rewards bit for bit. What is captured, by kind of env:

- MuJoCo (unwrapped has ``model``/``data``): a full copy of ``MjData`` (`mujoco.mj_copyData` back on
  restore). Beyond qpos/qvel/act/time this keeps the solver warm start and the derived quantities of
  the last forward pass (``xpos``, ``cfrc_ext``, ...) that some envs read at the start of `step`
  (Ant's position before the step comes from ``xpos``). About 0.5 MB per snapshot for Ant.
- PyBullet (unwrapped has ``_p``, a bullet client): ``saveState()``/``restoreState()`` in the physics
  server (freed again when the snapshot is garbage-collected), plus the robot's Python-side state.
- Python envs whose unwrapped env has a ``state`` attribute (Pendulum, MountainCar, ...).

In every case the plain-data attributes (numbers, strings, numpy arrays, tuples/lists of those) of
the unwrapped env, and of its ``robot`` for Bullet envs, are copied: that covers e.g. Bullet's reward
``potential`` and ``feet_contact`` (part of the next observation), Pendulum's ``last_u``. The unwrapped
env's RNG state and every wrapper's ``_elapsed_steps`` (TimeLimit) are copied too.

Limits: wrapper state other than the time limit (running normalisation statistics, episode
statistics, ...) is not captured; a snapshot only restores into the env (and physics connection /
model) it was taken from; envs of other kinds (e.g. Box2D) give None.
"""

from __future__ import annotations

import contextlib
import copy
import sys
import weakref
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from suites.factory import FactoryWrapper

_SKIP_ATTRS = frozenset({"physicsClientId", "ownsPhysicsClient", "stateId"})
"""Bullet bookkeeping that identifies the connection; checked instead of restored."""


@dataclass(eq=False)
class Snapshot:
    """Opaque state of one env; pass it back to `restore` (any number of times)."""

    kind: str
    """"mujoco", "bullet" or "python"."""
    obs: Any
    """The observation the agent saw last (returned by `restore`)."""
    attrs: dict[int, dict[str, Any]]
    """Plain-data attributes per object: 0 the unwrapped env, 1 its Bullet robot."""
    rng_state: dict[str, Any] | None
    elapsed_steps: list[int | None]
    """`_elapsed_steps` of each wrapper, outermost first (None where a wrapper has none)."""
    sim: Any = None
    """MjData copy (mujoco), physics-server state id (bullet), or None."""
    owner: Any = None
    """The MjModel or bullet client the snapshot belongs to."""
    _finalizer: Any = field(default=None, repr=False)


def _is_plain(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes, np.generic)):
        return True
    if isinstance(value, np.ndarray):
        # A view of foreign memory (e.g. of an MjData buffer) belongs to the simulator state.
        foreign_view = value.base is not None and not isinstance(value.base, np.ndarray)
        return value.dtype != object and not foreign_view
    if isinstance(value, (tuple, list)):
        return all(_is_plain(v) for v in value)
    return False


def _plain_attrs(obj: Any) -> dict[str, Any]:
    return {k: copy.deepcopy(v) for k, v in vars(obj).items() if k not in _SKIP_ATTRS and _is_plain(v)}


def _set_attrs(obj: Any, attrs: dict[str, Any]) -> None:
    # Fresh copies, never in place: an env may have handed the current array out as an observation
    # (MountainCarContinuous returns ``self.state`` itself).
    for k, v in attrs.items():
        setattr(obj, k, copy.deepcopy(v))


def _wrappers(env: gym.Env) -> list[gym.Env]:
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    return chain


def _kind(unwrapped: Any) -> str | None:
    mujoco = sys.modules.get("mujoco")  # an env holding MjData has imported it
    if mujoco is not None and isinstance(getattr(unwrapped, "data", None), mujoco.MjData) \
            and isinstance(getattr(unwrapped, "model", None), mujoco.MjModel):
        return "mujoco"
    client = getattr(unwrapped, "_p", None)
    if client is not None and hasattr(client, "saveState") and hasattr(unwrapped, "robot"):
        return "bullet"
    if hasattr(unwrapped, "state"):
        return "python"
    return None


def _last_obs(env: gym.Env, unwrapped: Any) -> Any:
    for wrapper in _wrappers(env):
        if isinstance(wrapper, FactoryWrapper):
            if wrapper.last_obs is None:
                raise RuntimeError("snapshot() needs an env that has been reset")
            return copy.deepcopy(wrapper.last_obs)
    if hasattr(unwrapped, "_get_obs"):  # env not built by make_env: MuJoCo / Pendulum can recompute it
        return copy.deepcopy(unwrapped._get_obs())
    return None


def _remove_bullet_state(client: Any, state_id: int) -> None:
    import pybullet

    with contextlib.suppress(pybullet.error):  # connection already closed: the server freed its states
        client.removeState(state_id)


def snapshot(env: gym.Env) -> Snapshot | None:
    """Capture `env`'s state (see the module docstring); None if this kind of env cannot be captured."""
    unwrapped = env.unwrapped
    kind = _kind(unwrapped)
    if kind is None:
        return None
    obs = _last_obs(env, unwrapped)
    if obs is None:
        return None
    attrs = {0: _plain_attrs(unwrapped)}
    if kind == "python":
        try:
            attrs[0]["state"] = copy.deepcopy(unwrapped.state)
        except (TypeError, copy.Error):  # e.g. holds a simulator handle that cannot be copied
            return None
    rng = getattr(unwrapped, "_np_random", None)
    snap = Snapshot(
        kind=kind,
        obs=obs,
        attrs=attrs,
        rng_state=copy.deepcopy(rng.bit_generator.state) if rng is not None else None,
        elapsed_steps=[getattr(w, "_elapsed_steps", None) for w in _wrappers(env)],
    )
    if kind == "mujoco":
        snap.sim, snap.owner = copy.copy(unwrapped.data), unwrapped.model
    elif kind == "bullet":
        client = unwrapped._p
        attrs[1] = _plain_attrs(unwrapped.robot)
        snap.sim, snap.owner = client.saveState(), client
        snap._finalizer = weakref.finalize(snap, _remove_bullet_state, client, snap.sim)
        snap._finalizer.atexit = False
    return snap


def restore(env: gym.Env, snap: Snapshot) -> Any:
    """Put `env` back into the state captured by `snapshot(env)`; return the observation at that point."""
    unwrapped = env.unwrapped
    if _kind(unwrapped) != snap.kind:
        raise ValueError(f"cannot restore a {snap.kind} snapshot into {unwrapped!r}")
    wrappers = _wrappers(env)
    if len(wrappers) != len(snap.elapsed_steps):
        raise ValueError("snapshot was taken from an env with a different wrapper stack")
    if snap.kind == "mujoco":
        import mujoco

        if unwrapped.model is not snap.owner:
            raise ValueError("snapshot belongs to a different MuJoCo model")
        mujoco.mj_copyData(unwrapped.data, unwrapped.model, snap.sim)
    elif snap.kind == "bullet":
        if unwrapped._p is not snap.owner:  # close() + reset() reconnects with a new client
            raise ValueError("snapshot belongs to a different PyBullet connection")
        unwrapped._p.restoreState(snap.sim)
        _set_attrs(unwrapped.robot, snap.attrs[1])
    _set_attrs(unwrapped, snap.attrs[0])
    if snap.rng_state is not None and getattr(unwrapped, "_np_random", None) is not None:
        unwrapped._np_random.bit_generator.state = copy.deepcopy(snap.rng_state)
    for wrapper, steps in zip(wrappers, snap.elapsed_steps):
        if steps is not None:
            wrapper._elapsed_steps = steps
        if isinstance(wrapper, FactoryWrapper):
            wrapper.last_obs = copy.deepcopy(snap.obs)
    return copy.deepcopy(snap.obs)
