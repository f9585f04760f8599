"""What ``bench profile`` measures of one algorithm: :class:`ProfileResult` (its compute totals, the paper's
Table II entry and the matmul peak) and the quantities derived from the totals (network calls per update,
the time of one training step).

(Importing this module does not import torch, so ``bench --help`` stays fast.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

PHASE_COLUMNS = ("env_step", "action_selection", "window_sampling", "target_computation", "critic_update",
                 "actor_update", "target_sync", "model_training", "imagined_rollout", "evaluation")


@dataclass
class ProfileResult:
    """The measurements of one algorithm (``totals`` is :meth:`ComputeInstrument.totals`)."""

    algo: str
    paper: tuple[int, int] | None
    totals: dict[str, float]
    peak_flops: float
    """Single-core float32 matmul FLOP/s measured in the same command."""
    config: dict = field(default_factory=dict)

    @property
    def fp(self) -> float:
        return self.totals["fp_per_critic_update"]

    @property
    def bp(self) -> float:
        return self.totals["bp_per_critic_update"]

    @property
    def flops_per_s(self) -> float:
        ms = self.totals["ms_per_update"]
        return self.totals["flops_per_update"] / (ms / 1e3) if ms else 0.0

    @property
    def peak_fraction(self) -> float:
        return self.flops_per_s / self.peak_flops if self.peak_flops else 0.0

    def phases(self) -> dict[str, float]:
        """Mean ms per call of every phase that ran."""
        return {p: self.totals[f"ms_{p}"] for p in PHASE_COLUMNS if f"ms_{p}" in self.totals}

    def to_json(self) -> dict:
        t = self.totals
        actor_share = t["actor_updates"] / t["critic_updates"] if t["critic_updates"] else 0.0
        return {
            "algo": self.algo,
            "fp": self.fp,
            "bp": self.bp,
            "total": self.fp + self.bp,
            "paper": None if self.paper is None else {"fp": self.paper[0], "bp": self.paper[1],
                                                      "total": sum(self.paper)},
            "network_calls": {"fp": t["fp_calls_per_critic_update"], "bp": t["bp_calls_per_critic_update"],
                              "all": all_calls_per_update(t)},
            "flops_per_update": {"critic": t["flops_critic_fwd"] + t["flops_critic_bwd"],
                                 "actor": (t["flops_actor_fwd"] + t["flops_actor_bwd"]) * actor_share,
                                 "model": t["flops_model_fwd"] + t["flops_model_bwd"],
                                 "total": t["flops_per_update"]},
            "ms_per_update": t["ms_per_update"],
            "phases": self.phases(),
            "peak_fraction": self.peak_fraction,
        }


def all_calls_per_update(t: dict[str, float]) -> float:
    """Every network call (forward and backward) of one update: critic phases + actor phase share."""
    share = t["actor_updates"] / t["critic_updates"] if t["critic_updates"] else 0.0
    total = 0.0
    for name, value in t.items():
        if not name.startswith("calls_"):
            continue
        phase = name[len("calls_"):]
        if phase.startswith(("target_computation_", "critic_update_", "model_training_", "imagined_rollout_")):
            total += value
        elif phase.startswith("actor_update_"):
            total += value * share
    return total


def training_step_ms(t: dict[str, float], updates_per_step: float = 1.0) -> float:
    """ms of one env step with its G updates: env step + action selection + window sampling (one call
    per step, for all G) + model training (one call per update block = per env step in a profile run)
    + G × update (which contains the imagined rollout of model-based expansion)."""
    once = sum(t.get(f"ms_{p}", 0.0) for p in ("env_step", "action_selection", "window_sampling",
                                                "model_training"))
    return once + updates_per_step * t.get("ms_update", 0.0)
