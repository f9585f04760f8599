"""Named suites: fixed lists of gymnasium ids that `bench run --suite S` expands to (DESIGN §3)."""

from __future__ import annotations

from dataclasses import dataclass


class UnknownSuite(ValueError):
    """A suite name that is not in `SUITES`; the message is one line and lists the valid names."""


@dataclass(frozen=True)
class Suite:
    """A named, ordered list of gymnasium environment ids."""

    name: str
    """Registry key, e.g. ``"pybullet"``."""
    env_ids: tuple[str, ...]
    """Gymnasium ids, each with a `Box` action space."""
    description: str
    """One line for `bench list suites`."""


SUITES: dict[str, Suite] = {
    suite.name: suite
    for suite in (
        Suite(
            name="pybullet",
            env_ids=("AntBulletEnv-v0", "HalfCheetahBulletEnv-v0", "HopperBulletEnv-v0", "Walker2DBulletEnv-v0"),
            description="PyBullet locomotion (pybullet_envs_gymnasium), the paper's benchmarks",
        ),
        Suite(
            name="mujoco",
            env_ids=("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"),
            description="MuJoCo locomotion (gymnasium v5)",
        ),
        Suite(
            name="classic",
            env_ids=("Pendulum-v1", "MountainCarContinuous-v0", "InvertedPendulum-v5"),
            description="small continuous-control tasks for fast checks",
        ),
    )
}


def get_suite(name: str) -> Suite:
    """Return the suite called `name` (case-insensitive); raise `UnknownSuite` otherwise."""
    suite = SUITES.get(name.strip().lower())
    if suite is None:
        raise UnknownSuite(f"unknown suite {name!r}; valid suites: {', '.join(SUITES)}")
    return suite
