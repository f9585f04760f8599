"""Per-task values of the reference protocols, resolved from the env id when the trainer builds the learner.

Two presets take a value from a per-task table of their authors (``algorithms.registry``: ``redq-paper``,
``tqc-paper``). The config holds the *rule* (a typed field, saved with the run); the value follows from
the rule and the run's env id, both stored in the run's row:

    target_entropy_rule='mbpo'        H̄ (total, not per action dimension) from MBPO's table, which REDQ's
                                      reference code uses (watchernyu/REDQ, redq/algos/core.py
                                      ``mbpo_target_entropy_dict``): Hopper −1, HalfCheetah −3, Walker2d −3,
                                      Ant −4, Humanoid −2
    drop_quantiles_rule='tqc-paper'   TQC's d, atoms dropped per critic, from the authors' table
                                      (SamsungLabs/tqc_pytorch README): Hopper 5, HalfCheetah 0, Walker2d 2,
                                      Ant 2, Humanoid 2

An env id maps to its task family by name: the version suffix and PyBullet's ``BulletEnv`` are dropped and
case is ignored, so ``Hopper-v5`` and ``HopperBulletEnv-v0`` are both Hopper and ``Walker2DBulletEnv-v0`` is
Walker2d. The tables were made for the MuJoCo tasks; overbench uses them for the PyBullet tasks of the same
family as they are. An env of no listed family is an error (:class:`~algorithms.config.ConfigError`, one
line listing the families), raised before any run starts (:func:`check_task`, called by the grid) and again
when a learner is built (:func:`for_task`). There is no fallback.
"""

from __future__ import annotations

import dataclasses
import re

from algorithms.config import Config, ConfigError

FAMILIES = ("Ant", "HalfCheetah", "Hopper", "Humanoid", "Walker2d")
MBPO_TARGET_ENTROPY = {"Hopper": -1.0, "HalfCheetah": -3.0, "Walker2d": -3.0, "Ant": -4.0, "Humanoid": -2.0}
"""MBPO's target entropies (total over the action dimensions), as REDQ's reference code uses them."""
TQC_DROP_PER_NET = {"Hopper": 5, "HalfCheetah": 0, "Walker2d": 2, "Ant": 2, "Humanoid": 2}
"""The TQC authors' atoms dropped per critic (the README of SamsungLabs/tqc_pytorch)."""

RULES = {"target_entropy_rule": ("per-dim", "total", "mbpo"), "drop_quantiles_rule": ("fixed", "tqc-paper"),
         "expansion_actor": ("target", "online"), "steve_termination": ("reward", "dynamics")}
"""The values each rule field of the reference presets may take (:func:`check_rules`)."""


def task_family(env_id: str) -> str | None:
    """The task family of ``env_id`` (one of :data:`FAMILIES`), or None."""
    name = re.sub(r"-v\d+$", "", env_id.split("/")[-1])
    name = re.sub(r"bulletenv$", "", name.lower())
    return next((f for f in FAMILIES if f.lower() == name), None)


def _family(cfg: Config, env_id: str | None, field: str) -> str:
    family = task_family(env_id) if env_id else None
    if family is None:
        where = f"env {env_id!r}" if env_id else "no env"
        raise ConfigError(f"{field}={getattr(cfg, field)!r} takes a per-task value, but {where} is of no listed "
                          f"task family (valid: {', '.join(FAMILIES)}; e.g. Hopper-v5, HopperBulletEnv-v0)")
    return family


def check_rules(cfg: Config) -> None:
    """Raise :class:`ConfigError` (one line, the valid values listed) for an unknown value of a rule field."""
    for field, allowed in RULES.items():
        if getattr(cfg, field) not in allowed:
            raise ConfigError(f"{field} must be one of {', '.join(allowed)}, got {getattr(cfg, field)!r}")
    if not cfg.steve_eps > 0:  # the weights are 1/(var + eps): a single-member variance of 0 needs eps > 0
        raise ConfigError(f"steve_eps must be > 0, got {cfg.steve_eps}")


def check_task(cfg: Config, env_id: str) -> None:
    """Raise :class:`ConfigError` when ``cfg`` has an unknown rule value or needs a per-task value that
    ``env_id`` has not; nothing else (the grid calls it before any run starts)."""
    for_task(cfg, env_id)


def for_task(cfg: Config, env_id: str | None) -> Config:
    """``cfg`` with its per-task rules resolved for ``env_id``: 'mbpo' becomes 'total' with the table's H̄ in
    ``target_entropy``, 'tqc-paper' becomes 'fixed' with the table's d in ``drop_quantiles``. A config
    without such rules is returned as it is (any env, or none)."""
    check_rules(cfg)
    changes: dict[str, object] = {}
    if cfg.policy == "gaussian" and cfg.target_entropy_rule == "mbpo":
        changes.update(target_entropy_rule="total",
                       target_entropy=MBPO_TARGET_ENTROPY[_family(cfg, env_id, "target_entropy_rule")])
    if cfg.quantiles and cfg.drop_quantiles_rule == "tqc-paper":
        d = TQC_DROP_PER_NET[_family(cfg, env_id, "drop_quantiles_rule")]
        if d >= cfg.quantiles:
            raise ConfigError(f"drop_quantiles_rule='tqc-paper' gives d={d} for {env_id}, but quantiles="
                              f"{cfg.quantiles} (d must be < quantiles)")
        changes.update(drop_quantiles_rule="fixed", drop_quantiles=d)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def target_entropy_of(cfg: Config, act_dim: int) -> float:
    """SAC's target entropy H̄ for a learner of ``act_dim`` actions (``target_entropy_rule``)."""
    if cfg.target_entropy_rule == "per-dim":
        return cfg.target_entropy * act_dim
    if cfg.target_entropy_rule == "total":
        return cfg.target_entropy
    raise ConfigError(f"target_entropy_rule={cfg.target_entropy_rule!r} is resolved from the env id: build the "
                      "learner through algorithms.trainer (or algorithms.tasks.for_task(cfg, env_id))")


def drop_quantiles_of(cfg: Config) -> int:
    """TQC's d for a learner (``drop_quantiles_rule``; 0 for scalar critics, where it is unused)."""
    if cfg.quantiles == 0 or cfg.drop_quantiles_rule == "fixed":
        return cfg.drop_quantiles
    raise ConfigError(f"drop_quantiles_rule={cfg.drop_quantiles_rule!r} is resolved from the env id: build the "
                      "learner through algorithms.trainer (or algorithms.tasks.for_task(cfg, env_id))")
