"""Algorithm registry: ids of DESIGN §2 -> typed configs (presets are compositions of remedies).

Each preset is the DDPG default plus the fields it changes, so MMDDPG reads as a diff::

    ddpg              Config()                                     1 critic, 1-step backup
    mddpg-<n>         ddpg  + n=<n>                                 k-step backup (paper Eq. n-step)
    mmddpg-<n>-<mix>  ddpg  + n=<n>, mixture=<mix>                  mixture over k=1..n (paper Eq. mixed)
    td3               ddpg  + critics=2, target_smoothing, policy_delay=2
    sac               ddpg  + policy='gaussian', critics=2, lr 3e-4
    redq              sac   + critics=10, critic_target='subset-min' (M=2), actor on the mean,
                              updates_per_step=20, policy_delay=20, sync_every=1       (Chen et al. 2021)
    tqc               sac   + critics=5, quantiles=25, critic_target='truncated' (d=2), actor on the mean
                                                                                     (Kuznetsov et al. 2020)
    <base>-<n>[-mix]  the same backup remedy on td3, sac, redq or tqc (td3-5, sac-8-avg, redq-5-avg)
    <id>+<field>=<v>  any other change of a remedy axis (``ddpg+critics=2``): :func:`name_for`

A run is always named by its config (:func:`name_for`): ``--algos ddpg --set n=3 mixture=avg`` runs
``mmddpg-3-avg``, and a change that makes no named preset shows in the name.

Model-based expansion (:mod:`algorithms.expansion`) is DDPG + a learned model + one target rule::

    mve          ddpg  + expansion=mve, horizon=3, model_members=1          (Feinberg et al. 2018)
    steve        ddpg  + expansion=steve, critics=2, horizon=3, model_members=2   (Buckman et al. 2018)
    mve-paper    mve / steve with the reference code's sizes: MVE one model, STEVE 4 members and 4 target
    steve-paper  critics (4×4×4 candidates per horizon), hidden 128, model 8 layers of 512, batch 512,
                 10k model updates before model targets, 4 updates (policy and model) per env step

``mve``/``steve`` are CPU-sized (README, "Model-based expansion"); their ids take remedy changes like
the others (``steve+horizon=5``). The -paper presets also take the reference code's target rules:
rollouts under the online actor (``expansion_actor='online'``, valuerl.py ``build_Q_expansion_graph``:
the code keeps no target actor), and for STEVE the continuation from the dynamics member
(``steve_termination='dynamics'``, worldmodel.py ``transition``: the done predictor is indexed with the
transition ensemble) and ε = 1e-8 (valuerl.py: ``1./(target_variances + 1e-8)``).

``redq``/``tqc`` keep the project's protocol (300-300 networks, batch 100, 10k random steps, α from 0.2,
blocks of 50 updates). ``redq-paper`` and ``tqc-paper`` are their authors' protocols, each value from the
reference code (a *per-task* value is a rule, resolved from the env id: :mod:`algorithms.tasks`)::

    redq-paper   redq + hidden 256-256, batch 256, start_steps 5000, update_after 5000, update_every 1
                 (20 updates and one actor step per env step), alpha 1.0, target_entropy_rule 'mbpo',
                 actor_step_first
    tqc-paper    tqc  + hidden 256-256 (actor), critic_hidden 512-512-512, batch 256, start_steps 0,
                 update_after 256, update_every 1, alpha 1.0, drop_quantiles_rule 'tqc-paper'

REDQ, watchernyu/REDQ @ 7b5d1bf: ``REDQSACAgent.__init__`` and ``redq_sac`` defaults (redq/algos/redq_sac.py,
experiments/train_redq_sac.py): hidden_sizes=(256, 256), batch_size=256, lr=3e-4 (all networks and α),
gamma=0.99, polyak=0.995, start_steps=5000, delay_update_steps='auto' (= start_steps), utd_ratio=20,
num_Q=10, num_min=2, policy_update_delay=20, target_entropy='mbpo' (redq/algos/core.py
``mbpo_target_entropy_dict``, a total, not per dimension); ``log_alpha = torch.zeros(1)`` (α starts at
1.0); ``train``: the policy loss is formed and stepped after the critic loss's backward and before the
critic optimiser steps, i.e. on the critics before their update; targets are moved after every update.

TQC, SamsungLabs/tqc_pytorch @ 65114eb (the authors' PyTorch code): main.py arguments n_nets=5,
n_quantiles=25, top_quantiles_to_drop_per_net=2 with the README's per-task table, batch_size=256,
discount=0.99, tau=0.005, training from ``t >= batch_size`` with the actor acting from the first step
(no random phase); tqc/structures.py: critics ``Mlp(…, [512, 512, 512], …)``, actor ``[256, 256]``;
tqc/trainer.py: Adam lr 3e-4 for actor, critics and α, ``log_alpha = torch.zeros((1,))``, target entropy
−dim(A), one actor step and one target move per update. sb3-contrib @ 0ca7fdd (sb3_contrib/tqc/tqc.py)
and SBX @ 9bdc9c1 (sbx/tqc/tqc.py) agree on lr, batch, τ, γ, 25 quantiles, d = 2, α from 1.0 ('auto'),
−dim(A) and the actor on the updated critics' mean; their defaults differ in n_critics=2, 256-256 critics
and learning_starts=100 (random actions until then), so ``tqc-paper`` follows the authors' code.
``docs/explanation/departures.md`` lists what still differs from the reference code.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass

from algorithms.config import MIXTURES, REMEDY_FIELDS, Config, ConfigError, _coerce


class UnknownAlgorithm(ValueError):
    """A malformed or unknown algorithm id (one-line message listing the valid forms)."""


VALID_FORMS = (
    "ddpg, mddpg-<n>, mmddpg-<n>-{avg,min,avg1}, td3, sac, redq, tqc, ddpg-<n>[-mix], td3-<n>[-mix], "
    "sac-<n>[-mix], redq-<n>[-mix], tqc-<n>[-mix], mve, steve, mve-paper, steve-paper, "
    "redq-paper[-<n>[-mix]], tqc-paper[-<n>[-mix]], "
    "any of these + <remedy field>=<value> (e.g. ddpg+critics=2), or a set (paper, all); "
    "n >= 1 (avg1 needs n >= 2)"
)
MODEL_BASED = ("mve", "steve", "mve-paper", "steve-paper")
"""Ids of the model-based expansion presets (no n or mixture in the id: they use the 1-step window)."""
REFERENCE_PROTOCOLS = ("redq-paper", "tqc-paper")
"""Model-free presets at their authors' protocols (they take per-task values: an env of a known family)."""

_MVE = Config(algo="mve", expansion="mve", horizon=3, model_members=1)
_STEVE = Config(algo="steve", expansion="steve", critics=2, horizon=3, model_members=2)
_REFERENCE_RULES = {"expansion_actor": "online"}
_PAPER_SIZES = {"hidden": (128, 128), "model_members": 4, "model_hidden": (512,) * 7, "batch_size": 512,
                "model_batch_size": 512, "model_warmup": 10_000, "updates_per_step": 4.0,
                "model_updates_per_step": 4.0}
"""The reference code's sizes (tensorflow/models research/steve, config/core/*.json): policy and Q MLPs
of 128, a transition net of 8 layers of 512, batch 512, 10k model pre-training updates, 4 updates per frame;
ensembles of 4 (config/core/bayesian.json, which only STEVE's configs include: MVE has one model)."""

BASES: dict[str, Config] = {
    "ddpg": Config(algo="ddpg"),
    "td3": Config(algo="td3", critics=2, target_smoothing=True, policy_delay=2),
    "sac": Config(algo="sac", policy="gaussian", critics=2, actor_lr=3e-4, critic_lr=3e-4),
    "mve": _MVE,
    "steve": _STEVE,
    "mve-paper": dataclasses.replace(_MVE, algo="mve-paper", **{**_PAPER_SIZES, "model_members": 1},
                                     **_REFERENCE_RULES),
    "steve-paper": dataclasses.replace(_STEVE, algo="steve-paper", critics=4, **_PAPER_SIZES, **_REFERENCE_RULES,
                                       steve_termination="dynamics", steve_eps=1e-8),
    # REDQ (Chen et al., ICLR 2021; watchernyu/REDQ): N=10, M=2, G=20, one actor step per env step,
    # targets moved every update, actor on the mean of all N
    "redq": Config(algo="redq", policy="gaussian", critics=10, critic_target="subset-min", target_subset=2,
                   actor_critic_reduction="mean", policy_delay=20, sync_every=1, updates_per_step=20.0,
                   actor_lr=3e-4, critic_lr=3e-4),
    # TQC (Kuznetsov et al., ICML 2020; sb3-contrib): N=5 critics of 25 quantiles, d=2 dropped per critic
    "tqc": Config(algo="tqc", policy="gaussian", critics=5, critic_target="truncated", quantiles=25,
                  drop_quantiles=2, actor_critic_reduction="mean", actor_lr=3e-4, critic_lr=3e-4),
}
PAPER_SETTINGS: dict[str, dict] = {
    "mve-paper": _PAPER_SIZES, "steve-paper": _PAPER_SIZES,
    "redq-paper": {"hidden": (256, 256), "batch_size": 256, "start_steps": 5_000, "update_after": 5_000,
                   "update_every": 1},
    "tqc-paper": {"hidden": (256, 256), "critic_hidden": (512, 512, 512), "batch_size": 256, "start_steps": 0,
                  "update_after": 256, "update_every": 1},
}
"""The settings (fields outside REMEDY_FIELDS) of each -paper preset: a config is named after a -paper
preset only when it has them (module docstring: the reference code each value comes from)."""
BASES["redq-paper"] = dataclasses.replace(BASES["redq"], algo="redq-paper", alpha=1.0, target_entropy_rule="mbpo",
                                          actor_step_first=True, **PAPER_SETTINGS["redq-paper"])
BASES["tqc-paper"] = dataclasses.replace(BASES["tqc"], algo="tqc-paper", alpha=1.0, drop_quantiles_rule="tqc-paper",
                                         **PAPER_SETTINGS["tqc-paper"])

FAMILY_NAMES = {"ddpg": "DDPG", "td3": "TD3", "sac": "SAC", "redq": "REDQ", "tqc": "TQC", "mve": "MVE",
                "steve": "STEVE", "mve-paper": "MVE", "steve-paper": "STEVE", "redq-paper": "REDQ",
                "tqc-paper": "TQC"}

SETS: dict[str, tuple[str, ...]] = {
    "paper": ("mmddpg-8-avg", "ddpg", "td3", "sac", "mve", "steve"),
}
SETS["all"] = SETS["paper"] + ("mddpg-3", "mddpg-5", "mmddpg-8-min", "mmddpg-8-avg1", "redq", "tqc")

_ID = re.compile(r"^(?P<base>m{0,2}ddpg|td3|sac|redq(?:-paper)?|tqc(?:-paper)?)(?:-(?P<n>\d+)(?:-(?P<mix>[a-z0-9]+))?)?$")


@dataclass(frozen=True)
class AlgoSpec:
    """A parsed registry id."""

    id: str
    base: str
    n: int
    mixture: str
    extra: tuple[tuple[str, object], ...] = ()
    """Remedy fields changed beyond the base preset (``ddpg+critics=2``), sorted by field name."""

    def config(self) -> Config:
        """The preset's full typed config (every field overridable later with ``--set``)."""
        cfg = dataclasses.replace(BASES[self.base], algo=self.id, n=self.n, mixture=self.mixture,
                                  **dict(self.extra))
        return cfg.validate()

    @property
    def family(self) -> str:
        return FAMILY_NAMES[self.base]

    @property
    def backup_text(self) -> str:
        if self.base in MODEL_BASED:
            cfg = self.config()
            return f"model expansion H={cfg.horizon}"
        if self.mixture == "fixed":
            return "1-step" if self.n == 1 else f"{self.n}-step"
        return f"{self.mixture} of k={'2' if self.mixture == 'avg1' else '1'}..{self.n}"

    def describe(self) -> str:
        """One line in the paper's vocabulary."""
        if self.extra:
            plain = dataclasses.replace(self, extra=())
            changes = ", ".join(f"{k}={_text(v)}" for k, v in self.extra)
            return f"{plain.describe()}; changed: {changes}"
        if self.base in MODEL_BASED:
            cfg = self.config()
            if cfg.expansion == "mve":
                rule = "mean of T^0..T^H" if cfg.mve_target == "mean" else "H-step target T^H"
                text = f"MVE: {rule} from imagined rollouts, {cfg.model_members} models (Feinberg et al. 2018)"
            else:
                text = (f"STEVE: inverse-variance mix of T^0..T^H over {cfg.model_members}x{cfg.model_members}"
                        f"x{cfg.critics} models x critics (Buckman et al. 2018)")
            return text + (", reference sizes" if self.base.endswith("-paper") else "")
        if self.base == "ddpg":
            if self.n == 1 and self.mixture == "fixed":
                return "DDPG: 1-step target, one critic (Lillicrap et al. 2016)"
            if self.mixture == "fixed":
                return f"MDDPG({self.n}): {self.n}-step bootstrapped target (paper Eq. n-step)"
            return f"MMDDPG({self.n}-{self.mixture.replace('avg1', 'avg-1')}): mixed multi-step target (paper Eq. mixed)"
        base = {"td3": "TD3: twin critics, clipped min, target smoothing, delayed actor (Fujimoto et al. 2018)",
                "sac": "SAC: squashed Gaussian policy, entropy bonus, twin critics (Haarnoja et al. 2018)",
                "redq": "REDQ: SAC with 10 critics, min over a random 2 per update, 20 updates per step "
                        "(Chen et al. 2021)",
                "tqc": "TQC: SAC with 5 critics of 25 quantiles, the top 2 per critic dropped from the "
                       "pooled target (Kuznetsov et al. 2020)",
                "redq-paper": "REDQ at its reference code's protocol: 256-256, batch 256, 5k random steps, "
                              "alpha from 1, MBPO's target entropy per task (Chen et al. 2021)",
                "tqc-paper": "TQC at its authors' protocol: critics 512x3, actor 256-256, batch 256, alpha from 1, "
                             "d per task (Kuznetsov et al. 2020)"}[self.base]
        if self.n == 1 and self.mixture == "fixed":
            return base
        return f"{base.split(':')[0]} with a {self.backup_text} backup"


def parse(algo_id: str) -> AlgoSpec:
    """Parse one id (case-insensitive) into an :class:`AlgoSpec`; raise :class:`UnknownAlgorithm`.

    ``<id>+<field>=<value>…`` changes remedy fields of the preset; the spec's ``id`` is then the name
    of the resulting config (:func:`name_for`: ``ddpg+critics=2+target_smoothing=true+policy_delay=2``
    is ``td3``).
    """
    text, *changes = algo_id.strip().lower().split("+")
    text = text.strip()
    m = _ID.match(text)
    if text in MODEL_BASED:
        base, n_text, mix = text, None, None
    elif not m:
        raise UnknownAlgorithm(f"unknown algorithm {algo_id!r}; valid forms: {VALID_FORMS}")
    else:
        base, n_text, mix = m["base"], m["n"], m["mix"]
    if base in ("mddpg", "mmddpg"):
        if n_text is None or (base == "mmddpg") != (mix is not None):
            raise UnknownAlgorithm(f"malformed algorithm {algo_id!r}; valid forms: {VALID_FORMS}")
        base = "ddpg"
    n = int(n_text) if n_text is not None else 1
    if mix is not None and mix not in ("avg", "min", "avg1"):
        raise UnknownAlgorithm(f"unknown mixture {mix!r} in {algo_id!r} (valid: avg, min, avg1); "
                               f"valid forms: {VALID_FORMS}")
    mix = mix or "fixed"
    if n < 1 or (mix == "avg1" and n < 2):
        raise UnknownAlgorithm(f"malformed algorithm {algo_id!r}; valid forms: {VALID_FORMS}")
    spec = AlgoSpec(id=canonical_id(base, n, mix), base=base, n=n, mixture=mix)
    if not changes:
        return spec
    extra = dict(_remedy_change(item, algo_id) for item in changes)
    if "n" in extra or "mixture" in extra:
        raise UnknownAlgorithm(f"{algo_id!r}: spell n and the mixture in the id itself (e.g. mmddpg-3-avg)")
    try:
        cfg = dataclasses.replace(spec.config(), **extra).validate()
    except ConfigError as exc:
        raise UnknownAlgorithm(f"{algo_id!r}: {exc}") from None
    base = _closest_base(cfg)
    return AlgoSpec(id=name_for(cfg), base=base, n=n, mixture=mix, extra=_changed(cfg, base))


def _remedy_change(item: str, algo_id: str) -> tuple[str, object]:
    key, eq, value = item.partition("=")
    key = key.strip()
    if not eq or key not in REMEDY_FIELDS:
        raise UnknownAlgorithm(f"{algo_id!r}: {item!r} is not <remedy field>=<value> "
                               f"(remedy fields: {', '.join(REMEDY_FIELDS)})")
    try:
        return key, _coerce(key, value.strip(), typing.get_type_hints(Config)[key])
    except ConfigError as exc:
        raise UnknownAlgorithm(f"{algo_id!r}: {exc}") from None


def _text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return format(value, "g")
    return str(value)


def _relevant(cfg: Config) -> set[str]:
    """The remedy fields that change what ``cfg`` learns: entropy fields only for the Gaussian policy,
    smoothing noise only with target smoothing (an ``alpha`` on DDPG is not a different algorithm)."""
    fields = set(REMEDY_FIELDS)
    if cfg.expansion == "none":
        fields -= {"horizon", "model_members", "mve_target"}
    elif cfg.expansion != "mve":
        fields -= {"mve_target"}
    if cfg.policy != "gaussian":
        fields -= {"alpha", "autotune_alpha", "target_entropy", "target_entropy_rule"}
    elif cfg.target_entropy_rule == "mbpo":
        fields -= {"target_entropy"}
    if cfg.expansion != "steve":
        fields -= {"steve_termination", "steve_eps"}
    if cfg.expansion == "none":
        fields -= {"expansion_actor"}
    if not cfg.target_smoothing:
        fields -= {"target_noise", "target_noise_clip"}
    if cfg.critic_target != "subset-min":
        fields -= {"target_subset"}
    if cfg.critic_target != "truncated":
        fields -= {"drop_quantiles", "drop_quantiles_rule"}
    elif cfg.drop_quantiles_rule == "tqc-paper":
        fields -= {"drop_quantiles"}
    return fields


def _changed(cfg: Config, base: str) -> tuple[tuple[str, object], ...]:
    """Remedy fields (other than n and the mixture, which the id spells) where ``cfg`` differs from ``base``."""
    preset = BASES[base]
    return tuple((f, getattr(cfg, f)) for f in sorted(_relevant(cfg))
                 if f not in ("n", "mixture") and getattr(cfg, f) != getattr(preset, f))


def _closest_base(cfg: Config) -> str:
    """The preset whose remedy fields differ least from ``cfg``; ties go to the preset whose other fields
    (e.g. SAC's step sizes) ``cfg`` shares, then to the order ddpg, td3, sac. Only presets with ``cfg``'s
    expansion take part (a model-based config is named after mve or steve)."""
    def other_diffs(b: str) -> int:
        preset = BASES[b]
        return sum(getattr(cfg, f.name) != getattr(preset, f.name) for f in dataclasses.fields(Config)
                   if f.name not in REMEDY_FIELDS and f.name != "algo")

    def candidate(b: str) -> bool:
        """Only presets of the config's expansion; a -paper preset only for configs with its reference sizes."""
        if BASES[b].expansion != cfg.expansion:
            return False
        return not b.endswith("-paper") or all(getattr(cfg, k) == v for k, v in PAPER_SETTINGS[b].items()
                                               if k not in REMEDY_FIELDS)

    return min(filter(candidate, BASES),
               key=lambda b: (len(_changed(cfg, b)), other_diffs(b), list(BASES).index(b)))


def name_for(cfg: Config) -> str:
    """The id that describes every remedy axis of ``cfg`` (DESIGN §2: runs are named by it).

    The base is the preset whose remedy fields differ least from ``cfg`` (ties: ddpg, td3, sac); n
    and the mixture go into the id (:func:`canonical_id`); any other remedy field that differs from
    the base is appended as ``+field=value`` (sorted). So a ``--set`` that turns a preset into
    another named preset gets that preset's name, and one that makes no named preset shows the change.
    """
    if cfg.mixture not in MIXTURES:
        raise ConfigError(f"mixture must be one of {', '.join(MIXTURES)}")
    base = _closest_base(cfg)
    return canonical_id(base, cfg.n, cfg.mixture) + "".join(
        f"+{k}={_text(v)}" for k, v in _changed(cfg, base))


def canonical_id(base: str, n: int, mixture: str) -> str:
    """One spelling per algorithm (``ddpg-5`` -> ``mddpg-5``, ``mmddpg-08-avg`` -> ``mmddpg-8-avg``),
    so equal configs get equal run ids."""
    if base in MODEL_BASED:
        return base
    if base == "ddpg":
        if mixture != "fixed":
            return f"mmddpg-{n}-{mixture}"
        return "ddpg" if n == 1 else f"mddpg-{n}"
    if mixture != "fixed":
        return f"{base}-{n}-{mixture}"
    return base if n == 1 else f"{base}-{n}"


def _target_text(cfg: Config) -> str:
    """The critic-set axis in words: how the bootstrap reduces the target critics."""
    if cfg.critic_target == "subset-min":
        return f"min of {cfg.target_subset} random"
    if cfg.critic_target == "truncated":
        d = "d" if cfg.drop_quantiles_rule == "tqc-paper" else cfg.drop_quantiles
        return f"{cfg.quantiles} quantiles, top {d}/critic dropped"
    return "single" if cfg.critics == 1 else cfg.critic_target


def expand(names: str | list[str]) -> list[AlgoSpec]:
    """Expand a comma-separated list of ids and sets into specs (deduplicated, in order)."""
    items = names.split(",") if isinstance(names, str) else list(names)
    out: dict[str, AlgoSpec] = {}
    for item in (i.strip().lower() for i in items if i.strip()):
        members = SETS.get(item, (item,))
        for member in members:
            spec = parse(member)
            out.setdefault(spec.id, spec)
    if not out:
        raise UnknownAlgorithm(f"no algorithm given; valid forms: {VALID_FORMS}")
    return list(out.values())


def listing() -> list[dict]:
    """Rows for ``bench list algos``: the named presets and sets."""
    rows = []
    for algo_id in ("ddpg", "mddpg-3", "mddpg-5", "mmddpg-8-avg", "mmddpg-8-min", "mmddpg-8-avg1",
                    "td3", "td3-5", "td3-8-avg", "sac", "sac-8-avg", "redq", "redq-5-avg", "tqc", "tqc-8-avg",
                    *REFERENCE_PROTOCOLS, *MODEL_BASED):
        spec = parse(algo_id)
        cfg = spec.config()
        rows.append({"id": spec.id, "family": spec.family, "critics": cfg.critics, "target": _target_text(cfg),
                     "backup": spec.backup_text, "description": spec.describe()})
    return rows
