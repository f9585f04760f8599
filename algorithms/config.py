"""The one typed configuration of a run (STYLE principle 4).

Every field has a docstring (the string literal under it, shown by ``bench list config``)
and can be overridden by name: ``bench run --set n=5 batch_size=256``. The algorithm
presets in :mod:`algorithms.registry` are ``dataclasses.replace`` calls on the defaults
below, so the difference between two algorithms is the fields they change.

Defaults follow the paper (Meng, Gorbet, Kulić 2020) and its reference code (DESIGN §2).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import math
import typing
from dataclasses import dataclass

INT64_MAX = 2**63 - 1
"""The largest integer a config field may hold: the run database stores them as 64-bit integers."""


class ConfigError(ValueError):
    """A bad ``--set`` override or an inconsistent configuration (one-line message)."""


@dataclass
class Config:
    # --- which algorithm (the remedy axes of DESIGN §2) --------------------------------
    algo: str = "ddpg"
    """Registry id this configuration was built from (informational)."""
    policy: str = "deterministic"
    """Policy family: 'deterministic' (DDPG/TD3, Gaussian exploration noise) or 'gaussian' (SAC)."""
    critics: int = 1
    """Number of critics N (one batched ensemble); the bootstrap reduces the N target critics by
    `critic_target` (with 2 and 'min': TD3's clipped minimum)."""
    n: int = 1
    """Step size n of the k-step backup (paper Eq. n-step bootstrapped target); 1 = DDPG's 1-step."""
    mixture: str = "fixed"
    """Backup rule over k = 1..n: 'fixed' (only k = n, MDDPG), 'avg', 'min', 'avg1' (mean over 2..n)
    (paper Eq. mixed multi-step, MMDDPG)."""
    target_smoothing: bool = False
    """TD3 target policy smoothing: add clipped Gaussian noise to the target action."""
    target_noise: float = 0.2
    """Std of the target smoothing noise (actions in [-1, 1])."""
    target_noise_clip: float = 0.5
    """Clip of the target smoothing noise."""
    policy_delay: int = 1
    """Actor and target networks are updated once every `policy_delay` critic updates (TD3: 2)."""
    alpha: float = 0.2
    """SAC entropy temperature (initial value when `autotune_alpha`)."""
    autotune_alpha: bool = True
    """SAC: learn the temperature towards `target_entropy` (Haarnoja et al. 2018b)."""
    target_entropy: float = -1.0
    """SAC target entropy per action dimension (target = target_entropy * act_dim)."""
    target_entropy_rule: str = "per-dim"
    """How SAC's target entropy H̄ follows from `target_entropy`: 'per-dim' (H̄ = target_entropy × act_dim),
    'total' (H̄ = target_entropy) or 'mbpo' (MBPO's per-task table, as REDQ's reference code: Hopper −1,
    HalfCheetah −3, Walker2d −3, Ant −4, Humanoid −2; PyBullet tasks map to the same family, e.g.
    HopperBulletEnv-v0 → Hopper; resolved from the env id when the learner is built, any other env is an
    error; algorithms/tasks.py)."""
    cross_truncation: bool = False
    """Reproduction only: let k-step windows run through time limits into the next episode,
    as the paper's reference code does (DESIGN §1). Off by default."""
    # --- model-based expansion (MVE, STEVE; algorithms/model.py, algorithms/expansion.py) ------
    expansion: str = "none"
    """Target from imagined rollouts of a learned model: 'none' (replayed backups only), 'mve' (Feinberg
    et al. 2018) or 'steve' (Buckman et al. 2018, inverse-variance weights over horizons)."""
    horizon: int = 3
    """Rollout horizon H of the expansion: candidates T^0..T^H (T^0 is the 1-step target)."""
    model_members: int = 4
    """Members M of the model ensemble (each predicts Δs, reward and a termination logit)."""
    mve_target: str = "mean"
    """MVE's target: 'mean' of the candidates T^0..T^H (default, as STEVE's mve_mean baseline) or 'last'
    (the H-step target T^H, MVE's TD-k target at the real state)."""
    expansion_actor: str = "target"
    """The policy that picks the imagined actions â_k and the bootstrap actions of model rollouts: 'target'
    (μ', as DDPG's 1-step target) or 'online' (μ, as STEVE's reference code, which keeps no target actor)."""
    steve_termination: str = "reward"
    """Whose termination head gives the continuation p_k of STEVE's pair (dynamics i, reward j): 'reward'
    (member j, on trajectory i's states) or 'dynamics' (member i on its own trajectory, as STEVE's paper
    and reference code, where termination belongs to the transition model)."""
    steve_eps: float = 1e-6
    """ε in STEVE's weights 1/(var_h + ε) (the reference code: 1e-8)."""
    critic_target: str = "min"
    """How the bootstrap reduces the N target critics: 'min' (over all; TD3, SAC), 'subset-min' (over
    `target_subset` of them, drawn afresh each update from the learner's own RNG; REDQ), 'mean', or
    'truncated' (quantile critics: pool the N × `quantiles` target atoms, drop the largest
    `drop_quantiles` · N; TQC)."""
    target_subset: int = 2
    """REDQ's M: the size of the random subset of target critics the 'subset-min' target takes the min over."""
    quantiles: int = 0
    """Quantile outputs per critic (TQC: 25, trained with the quantile Huber loss); 0 = scalar critics
    (squared TD error). Needs critic_target 'truncated'."""
    drop_quantiles: int = 2
    """TQC's d: target atoms dropped per critic (the d · N largest of the pooled N × `quantiles`)."""
    drop_quantiles_rule: str = "fixed"
    """'fixed': TQC's d is `drop_quantiles`; 'tqc-paper': d from the TQC authors' per-task table (Hopper 5,
    HalfCheetah 0, Walker2d, Ant, Humanoid 2), resolved from the env id like target_entropy_rule 'mbpo'."""
    actor_critic_reduction: str = "auto"
    """The Q the actor ascends: 'first' (Q_1), 'min' or 'mean' over the N critics (quantile critics:
    each one's mean over quantiles); 'auto' = the policy's own rule (deterministic: 'first', gaussian:
    'min'). REDQ and TQC: 'mean'."""
    sync_every: int = 0
    """Move the target networks every this many critic updates; 0 = together with the actor (every
    `policy_delay`, TD3's rule). REDQ: 1 (every update, while the actor steps every 20)."""
    actor_step_first: bool = False
    """Take the actor (and temperature) step on the critics as they were *before* this update's critic step,
    as REDQ's reference code does; False: after it (TD3, SAC, sb3-contrib's TQC)."""
    # --- networks and optimisation -------------------------------------------------------
    hidden: tuple[int, ...] = (300, 300)
    """Hidden layer sizes of actor and critic MLPs (ReLU)."""
    critic_hidden: tuple[int, ...] = ()
    """Hidden layer sizes of the critics when they differ from the actor's; () = `hidden` (TQC's reference
    code: critics 512-512-512, actor 256-256)."""
    actor_lr: float = 1e-3
    """Adam step size of the actor."""
    critic_lr: float = 1e-3
    """Adam step size of the critic(s)."""
    alpha_lr: float = 3e-4
    """Adam step size of SAC's log-temperature."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 0.005
    """Polyak step of the target networks (paper Eq. target update): θ⁻ ← (1-τ)θ⁻ + τθ."""
    batch_size: int = 100
    """Mini-batch size B."""
    buffer_size: int = 1_000_000
    """Replay capacity (transitions)."""
    model_hidden: tuple[int, ...] = (200, 200)
    """Hidden layer sizes of the model ensemble's members (ReLU); expansion only."""
    model_lr: float = 1e-3
    """Adam step size of the model ensemble."""
    model_batch_size: int = 100
    """Transitions per member in one model update (each member draws its own: a bootstrap)."""
    model_updates_per_step: float = 1.0
    """Model updates per environment step (in the trainer's update blocks, before the critic updates)."""
    model_warmup: int = 1_000
    """Model updates before model-based targets are used; until then the learner's 1-step target."""
    # --- the training loop ---------------------------------------------------------------
    total_steps: int = 1_000_000
    """Environment steps of the run."""
    start_steps: int = 10_000
    """Steps with uniformly random actions before the policy acts."""
    update_after: int = 1_000
    """No gradient update before this many environment steps."""
    update_every: int = 50
    """Updates are done in blocks: every `update_every` steps, `update_every * updates_per_step` updates."""
    updates_per_step: float = 1.0
    """Gradient updates per environment step."""
    act_noise: float = 0.1
    """Std of the Gaussian exploration noise of deterministic policies (actions in [-1, 1])."""
    eval_every: int = 5_000
    """Evaluate every this many environment steps (and at the end)."""
    eval_episodes: int = 10
    """Deterministic evaluation episodes, on a separate env instance."""
    max_episode_steps: int = 0
    """Episode time limit; 0 keeps the env's registered limit."""
    diag_n: int = 5
    """Largest k of the diagnostic k-step backups recorded for every learner."""
    diag_every: int = 1_000
    """Compute the diagnostic backups on one batch every this many updates (0 = never)."""
    seed: int = 0
    """Seed of numpy, torch and the environments."""
    # --- instruments (bench/measure/instruments.py, compute.py); never change learning results ---
    instrument_every: int = 1
    """Run the online-expansion and Monte-Carlo-bias instruments at every k-th evaluation
    (and the last); 0 = off. Average Q and the diagnostic backups are always recorded."""
    instrument_reservoir: int = 32
    """Replayed transitions (with simulator snapshots) kept for the online vs offline expansion."""
    instrument_bias_states: int = 10
    """States of the replayed evaluation episode at which Q(s, μ(s)) is compared with the MC return."""
    # --- the harness's guards --------------------------------------------------------------
    q_bound: float = 1e6
    """A run whose average |Q(s, a)| over the batches since the last evaluation exceeds this is stopped
    and marked `diverged` (an overestimation blow-up is a finding, not a crash); 0 = no bound."""

    def validate(self) -> Config:
        """Raise :class:`ConfigError` for values no learner accepts; return self."""
        self._check_numbers()
        checks = [
            (self.policy in ("deterministic", "gaussian"), "policy must be 'deterministic' or 'gaussian'"),
            (self.critics >= 1, "critics must be >= 1"),
            (self.critic_target in CRITIC_TARGETS, f"critic_target must be one of {', '.join(CRITIC_TARGETS)}"),
            (self.critic_target != "subset-min" or 1 <= self.target_subset <= self.critics,
             "critic_target 'subset-min' needs 1 <= target_subset <= critics"),
            (self.quantiles >= 0 and self.drop_quantiles >= 0, "quantiles and drop_quantiles must be >= 0"),
            ((self.quantiles > 0) == (self.critic_target == "truncated"),
             "quantile critics (quantiles >= 1) go with critic_target 'truncated', and only they"),
            (self.quantiles == 0 or self.drop_quantiles < self.quantiles,
             "drop_quantiles must be < quantiles (at least one target atom per critic is kept)"),
            (self.actor_critic_reduction in ACTOR_REDUCTIONS,
             f"actor_critic_reduction must be one of {', '.join(ACTOR_REDUCTIONS)}"),
            (self.sync_every >= 0, "sync_every must be >= 0 (0 = with the actor)"),
            (self.n >= 1, "n must be >= 1"),
            (self.mixture in MIXTURES, f"mixture must be one of {', '.join(MIXTURES)}"),
            (not (self.mixture == "avg1" and self.n < 2), "mixture 'avg1' needs n >= 2"),
            (self.policy_delay >= 1, "policy_delay must be >= 1"),
            (0.0 < self.gamma <= 1.0, "gamma must be in (0, 1]"),
            (0.0 < self.tau <= 1.0, "tau must be in (0, 1]"),
            (self.batch_size >= 1, "batch_size must be >= 1"),
            (self.buffer_size >= 1, "buffer_size must be >= 1"),
            (self.total_steps >= 1, "total_steps must be >= 1"),
            (self.eval_every >= 1, "eval_every must be >= 1"),
            (self.eval_episodes >= 1, "eval_episodes must be >= 1"),
            (self.update_every >= 1, "update_every must be >= 1"),
            (self.updates_per_step > 0, "updates_per_step must be > 0"),
            (len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden), "hidden must list positive sizes"),
            (self.diag_n >= 1, "diag_n must be >= 1"),
            (min(self.actor_lr, self.critic_lr, self.alpha_lr) > 0, "learning rates must be > 0"),
            (min(self.act_noise, self.target_noise, self.target_noise_clip) >= 0, "noise scales must be >= 0"),
            (min(self.start_steps, self.update_after, self.max_episode_steps, self.diag_every) >= 0,
             "start_steps, update_after, max_episode_steps and diag_every must be >= 0"),
            (self.alpha > 0, "alpha must be > 0"),
            (self.q_bound >= 0, "q_bound must be >= 0 (0 = no bound)"),
            (min(self.instrument_every, self.instrument_reservoir, self.instrument_bias_states) >= 0,
             "instrument_* fields must be >= 0"),
            (self.expansion in EXPANSIONS, f"expansion must be one of {', '.join(EXPANSIONS)}"),
            (self.expansion == "none" or (self.n == 1 and self.mixture == "fixed"),
             "model-based expansion replaces the replayed backup: it needs n=1 and mixture=fixed"),
            (self.expansion == "none" or self.policy == "deterministic",
             "model-based expansion is built on the deterministic (DDPG) policy"),
            (self.horizon >= 0 and self.model_members >= 1, "horizon must be >= 0 and model_members >= 1"),
            (self.mve_target in ("mean", "last"), "mve_target must be 'mean' or 'last'"),
            (len(self.model_hidden) >= 1 and all(h >= 1 for h in self.model_hidden),
             "model_hidden must list positive sizes"),
            (self.model_lr > 0 and self.model_batch_size >= 1, "model_lr and model_batch_size must be > 0"),
            (min(self.model_updates_per_step, self.model_warmup) >= 0,
             "model_updates_per_step and model_warmup must be >= 0"),
            (self.expansion == "none" or (self.critic_target == "min" and self.quantiles == 0),
             ("model-based expansion bootstraps from the critics' min: it takes neither quantile critics nor "
              "another critic_target")),
            (self.expansion != "steve" or self.critics >= 2,
             ("steve needs critics >= 2 (its target-critic ensemble: with one critic T^0 has no variance and "
              "takes all the weight)")),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        self._check_learning_happens()
        return self

    def _check_numbers(self) -> None:
        """Every float field finite (no field means anything by inf or nan: a bound that is off is 0) and every
        integer field within a 64-bit integer (what the run database stores; beyond it no run could fit)."""
        hints = typing.get_type_hints(Config)
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), hints[f.name]
            if kind is float and not math.isfinite(value):
                raise ConfigError(f"{f.name} must be a finite number, got {value}")
            numbers = value if typing.get_origin(kind) is tuple else (value,) if kind is int else ()
            if any(isinstance(v, int) and not -INT64_MAX - 1 <= v <= INT64_MAX for v in numbers):
                shown = f"{value:.3g}" if isinstance(value, int) else value
                raise ConfigError(f"{f.name}={shown} is out of range (a 64-bit integer: at most {INT64_MAX:,})")

    def _check_learning_happens(self) -> None:
        """Reject schedules that would train with no gradient step (or no actor step) and say so."""
        per_block = self.update_every * self.updates_per_step
        if per_block < 1 or abs(per_block - round(per_block)) > 1e-9:
            raise ConfigError(
                f"update_every × updates_per_step = {self.update_every} × {self.updates_per_step:g} = "
                f"{per_block:g} updates per block; it must be a whole number >= 1 "
                f"(e.g. update_every={max(2, self.update_every)} with updates_per_step=0.5)")
        if self.expansion != "none":
            model_block = self.update_every * self.model_updates_per_step
            if model_block < 1 or abs(model_block - round(model_block)) > 1e-9:
                raise ConfigError(
                    f"update_every × model_updates_per_step = {self.update_every} × {self.model_updates_per_step:g}"
                    f" = {model_block:g} model updates per block; it must be a whole number >= 1")
        first = max(self.update_after, 1)
        blocks = self.total_steps // self.update_every - (first - 1) // self.update_every
        if blocks < 1:
            raise ConfigError(
                f"no gradient update would run: updates start at step {self.update_after} and come every "
                f"{self.update_every} steps, but the run has only {self.total_steps} steps "
                "(lower update_after or raise total_steps)")
        if blocks * round(per_block) < self.policy_delay:
            raise ConfigError(
                f"the actor would never be updated: {blocks * round(per_block)} critic update(s) in the run, "
                f"policy_delay={self.policy_delay}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Config:
        known = {f.name for f in dataclasses.fields(cls)}
        d = {k: v for k, v in d.items() if k in known}
        for key in ("hidden", "model_hidden", "critic_hidden"):  # JSON gives lists; the fields are tuples
            if key in d:
                d[key] = tuple(d[key])
        return cls(**d)


MIXTURES = ("fixed", "avg", "min", "avg1")
EXPANSIONS = ("none", "mve", "steve")
CRITIC_TARGETS = ("min", "subset-min", "mean", "truncated")
ACTOR_REDUCTIONS = ("auto", "first", "min", "mean")

CONFIG_SCHEMA = 2
"""Version of the config's meaning; part of every run id (:func:`bench.run.grid.run_id_for`). Bump it when
a field's default or meaning changes, so a new config can never inherit an old finished run's id."""

REMEDY_FIELDS = ("policy", "critics", "n", "mixture", "target_smoothing", "target_noise", "target_noise_clip",
                 "policy_delay", "alpha", "autotune_alpha", "target_entropy", "cross_truncation",
                 "expansion", "horizon", "model_members", "mve_target",
                 "critic_target", "target_subset", "quantiles", "drop_quantiles", "actor_critic_reduction",
                 "sync_every", "target_entropy_rule", "drop_quantiles_rule", "actor_step_first", "expansion_actor",
                 "steve_termination", "steve_eps")
"""The remedy axes (DESIGN §2): an algorithm's name (:func:`algorithms.registry.name_for`) describes all of
them; every other field is a setting that runs compared in one leaderboard row must share."""

OBSERVATION_FIELDS = ("diag_n", "diag_every", "instrument_every", "instrument_reservoir", "instrument_bias_states")
"""Fields that only change what is *measured*, never what is learned (tested: same seed, same learning
metrics); runs that differ only in them are compared in one leaderboard row."""


def field_docs() -> dict[str, str]:
    """Field name -> its docstring (parsed from this module's source)."""
    tree = ast.parse(inspect.getsource(Config))
    body = tree.body[0].body
    docs = {}
    for stmt, nxt in itertools.pairwise(body):
        if isinstance(stmt, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[stmt.target.id] = " ".join(str(nxt.value.value).split())
    return docs


def _coerce(name: str, text: str, annotation) -> object:
    """Parse ``text`` as the type of field ``name``; raise ConfigError naming the expected type."""
    try:
        if annotation is bool:
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if annotation is int:
            return int(float(text)) if float(text).is_integer() else int(text)
        if annotation is float:
            return float(text)
        if annotation is str:
            return text
        if typing.get_origin(annotation) is tuple:
            return tuple(int(x) for x in text.replace("x", ",").split(",") if x.strip())
    except ValueError:
        pass
    kind = getattr(annotation, "__name__", str(annotation))
    raise ConfigError(f"--set {name}={text!r}: expected {kind}")


def apply_overrides(cfg: Config, overrides: dict[str, str] | list[str]) -> Config:
    """Return a copy of ``cfg`` with ``key=value`` overrides applied (typed, validated).

    ``overrides`` is a list of "key=value" strings or a dict of key -> string value.
    """
    if isinstance(overrides, list):
        pairs = {}
        for item in overrides:
            if "=" not in item:
                raise ConfigError(f"--set expects key=value, got {item!r}")
            key, value = item.split("=", 1)
            pairs[key.strip()] = value.strip()
        overrides = pairs
    hints = typing.get_type_hints(Config)
    names = [f.name for f in dataclasses.fields(Config)]
    changes = {}
    for key, value in overrides.items():
        if key not in hints:
            raise ConfigError(f"--set: unknown key {key!r} (valid: {', '.join(names)})")
        changes[key] = value if not isinstance(value, str) else _coerce(key, value, hints[key])
    return dataclasses.replace(cfg, **changes).validate()


__all__ = ["ACTOR_REDUCTIONS", "CONFIG_SCHEMA", "CRITIC_TARGETS", "EXPANSIONS", "MIXTURES", "OBSERVATION_FIELDS", "REMEDY_FIELDS", "Config", "ConfigError", "apply_overrides", "field_docs"]
