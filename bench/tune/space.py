"""The search space of a study: the step size n, the mixture rule, and any other config field.

Every trial suggests ``n`` (an int in ``--n LO:HI``) and ``mix`` (one of ``--mix``: ``fixed`` = the
single n-step backup of MDDPG(n), or a mixture over k = 1..n of MMDDPG(n-mix), paper Eq. mixed), plus one
parameter per ``--space`` item. :meth:`Space.suggest` turns a trial's parameters into config fields.

At n = 1 every rule is the 1-step backup (a mixture over k = 1..1 is Q̂(1); avg1, the mean over k = 2..n,
is undefined there and falls back to it too), so a trial with n = 1 runs the base algorithm whatever its
``mix``; its effective mixture (``fixed``) is what names its runs.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

from algorithms.config import MIXTURES, Config, ConfigError, _coerce, apply_overrides


class BadTuneInput(ValueError):
    """An unusable ``bench tune`` argument (one line; the CLI exits with 2)."""


FAMILIES = {"ddpg": "ddpg", "mddpg": "ddpg", "mmddpg": "ddpg", "td3": "td3", "sac": "sac", "redq": "redq", "tqc": "tqc"}
"""``--algo`` -> the base preset that takes the backup axis (``mddpg``/``mmddpg`` are DDPG's)."""

RESERVED = {"n": "--n", "mixture": "--mix", "algo": "--algo", "seed": "--seeds", "total_steps": "--steps"}
"""Fields a ``--space`` item may not name (they have their own flags)."""


def parse_family(text: str) -> str:
    family = FAMILIES.get(text.strip().lower())
    if family is None:
        raise BadTuneInput(f"unknown --algo {text!r}: a family that takes the backup axis is one of "
                           f"{', '.join(FAMILIES)}")
    return family


def parse_n(text: str) -> tuple[int, int]:
    """``"LO:HI"`` (or one ``"K"``) -> ``(LO, HI)`` with 1 <= LO <= HI."""
    parts = text.split(":")
    try:
        if len(parts) not in (1, 2):
            raise ValueError
        low, high = (int(parts[0]), int(parts[-1]))
    except ValueError:
        raise BadTuneInput(f"--n {text!r}: expected LO:HI with integers, e.g. --n 1:16") from None
    if low < 1:
        raise BadTuneInput(f"--n {text!r}: the step size n must be >= 1")
    if low > high:
        raise BadTuneInput(f"--n {text!r}: LO must not exceed HI")
    return low, high


def parse_mix(text: str, n_high: int) -> tuple[str, ...]:
    mixes = tuple(dict.fromkeys(m.strip().lower() for m in text.split(",") if m.strip()))
    unknown = [m for m in mixes if m not in MIXTURES]
    if unknown or not mixes:
        raise BadTuneInput(f"unknown mixture rule {','.join(unknown) or text!r} in --mix "
                           f"(valid: {', '.join(MIXTURES)})")
    if "avg1" in mixes and n_high < 2:
        raise BadTuneInput("--mix avg1 (the mean over k = 2..n) needs --n with HI >= 2")
    return mixes


@dataclass(frozen=True)
class Param:
    """One ``--space`` item: a range (``int``/``float``, optionally log-scaled) or a list of choices."""

    name: str
    kind: str  # "int", "float" or "choice"
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple = ()

    def suggest(self, trial):
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        return trial.suggest_categorical(self.name, list(self.choices))

    def grid_values(self) -> list:
        if self.kind == "choice":
            return list(self.choices)
        if self.kind == "int" and not self.log:
            return list(range(int(self.low), int(self.high) + 1))
        raise BadTuneInput(f"--sampler grid needs a finite list for --space {self.name}: give a,b,c values")

    def text(self) -> str:
        if self.kind == "choice":
            return f"{self.name}={','.join(str(c) for c in self.choices)}"
        return f"{self.name}={_num(self.low)}:{_num(self.high)}" + (":log" if self.log else "")


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else format(x, "g")


def parse_param(item: str, base: Config) -> Param:
    """``key=low:high[:log]`` or ``key=a,b,c``; the key must be a config field other than :data:`RESERVED`."""
    key, eq, value = item.partition("=")
    key, value = key.strip(), value.strip()
    hints = typing.get_type_hints(Config)
    if not eq or not value:
        raise BadTuneInput(f"--space {item!r}: expected key=low:high[:log] or key=a,b,c")
    if key in RESERVED:
        raise BadTuneInput(f"--space {key}: use {RESERVED[key]} for it")
    if key not in hints:
        raise BadTuneInput(f"--space: unknown config field {key!r} (bench list config shows them)")

    def check(text: str):
        try:
            return getattr(apply_overrides(base, {key: text}), key)
        except ConfigError as exc:
            raise BadTuneInput(f"--space {item!r}: {exc}") from None

    kind = hints[key]
    if ":" in value and kind in (int, float):
        parts = value.split(":")
        log = len(parts) == 3 and parts[2].strip().lower() == "log"
        if len(parts) not in (2, 3) or (len(parts) == 3 and not log):
            raise BadTuneInput(f"--space {item!r}: expected key=low:high or key=low:high:log")
        low, high = check(parts[0]), check(parts[1])
        if low >= high or (log and low <= 0):
            raise BadTuneInput(f"--space {item!r}: need low < high (and low > 0 with log)")
        return Param(key, "int" if kind is int else "float", float(low), float(high), log)
    if ":" in value:
        raise BadTuneInput(f"--space {item!r}: {key} takes a list of values (key=a,b,c), not a range")
    texts = [v.strip() for v in value.split(",") if v.strip()]
    choices = []
    for text in dict.fromkeys(texts):
        typed = check(text)
        choices.append(typed if isinstance(typed, (bool, int, float, str)) else text)  # tuples stay as text
    return Param(key, "choice", choices=tuple(choices))


@dataclass(frozen=True)
class Space:
    """n in ``[n_low, n_high]``, ``mix`` in ``mixtures``, and the ``params`` of ``--space``."""

    n_low: int
    n_high: int
    mixtures: tuple[str, ...]
    params: tuple[Param, ...] = ()

    @classmethod
    def parse(cls, n: str, mix: str, space: list[str], base: Config) -> Space:
        low, high = parse_n(n)
        params = {}
        for item in space:
            p = parse_param(item, base)
            params[p.name] = p
        return cls(low, high, parse_mix(mix, high), tuple(params.values()))

    def suggest(self, trial) -> dict:
        """The trial's config fields: ``n``, its effective ``mixture`` and every ``--space`` field."""
        n = trial.suggest_int("n", self.n_low, self.n_high)
        mix = trial.suggest_categorical("mix", list(self.mixtures))
        fields = {"n": n, "mixture": effective_mixture(n, mix)}
        for p in self.params:
            fields[p.name] = p.suggest(trial)
        return fields

    def grid(self) -> dict[str, list]:
        """The search space of ``--sampler grid`` (every combination)."""
        out = {"n": list(range(self.n_low, self.n_high + 1)), "mix": list(self.mixtures)}
        for p in self.params:
            out[p.name] = p.grid_values()
        return out

    def grid_size(self) -> int:
        return math.prod(len(v) for v in self.grid().values())

    def to_dict(self) -> dict:
        return {"n": f"{self.n_low}:{self.n_high}", "mix": ",".join(self.mixtures),
                "space": [p.text() for p in self.params]}


def effective_mixture(n: int, mix: str) -> str:
    """At n = 1 every rule is the 1-step backup (``fixed``)."""
    return "fixed" if n == 1 else mix


def field_values(fields: dict) -> dict:
    """Config fields with choices given as text (``hidden=256x256``) turned into typed values."""
    hints = typing.get_type_hints(Config)
    return {k: _coerce(k, v, hints[k]) if isinstance(v, str) and hints[k] is not str else v
            for k, v in fields.items()}


def trial_config(base: Config, fields: dict) -> Config:
    """``base`` with a trial's fields applied and validated (raises :class:`BadTuneInput`)."""
    try:
        return dataclasses.replace(base, **field_values(fields)).validate()
    except ConfigError as exc:
        raise BadTuneInput(f"trial config {fields}: {exc}") from None
