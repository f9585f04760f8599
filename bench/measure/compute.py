"""Compute accounting: propagations, FLOPs and wall-clock per phase, as an instrument around the learner.

``ComputeInstrument`` is a :class:`~algorithms.trainer.Trainer` hook (STYLE principle 5: counting and
timing live outside the learner)::

    inst = ComputeInstrument()
    trainer = Trainer(cfg, env_id, hooks=(inst,))
    inst.attach(trainer)        # wraps bound methods on the instances, registers module hooks
    trainer.train(...)          # each evaluation row gains ms_per_env_step, flops_per_env_step, ms_per_update
    inst.totals()               # flat {name: float} for ``Store.log_run_stats`` (per-update averages + totals)
    inst.detach()               # restores the instances exactly

**Phases** (wall-clock with ``time.perf_counter_ns``): each is a method of an object the trainer holds,
replaced on the *instance* by a timing wrapper (the class is never touched):

    env_step            trainer.env.step                  action_selection  trainer.learner.explore
    window_sampling     trainer.buffer.sample             update            trainer.learner.update (all four below)
    target_computation  learner.compute_targets           critic_update     learner.critic_step
    actor_update        learner.actor_step                target_sync       learner.sync_targets
    evaluation          trainer.evaluate
    loop_env_step       trainer.env_step (action + env.step + buffer insert + step hooks)
    loop_updates        trainer.update_block (sampling + updates + diagnostics + update hooks)
    model_training      learner.train_model   (model-based learners, if the method exists; once per update block)
    imagined_rollout    learner.imagine       (model-based learners, if the method exists; inside ``update``,
                                               before ``target_computation``, which then evaluates Q′ only)

**Propagations** in the paper's sense (Table II): one *logical* propagation is one network evaluated on
one mini-batch of B rows, so a batched call on K·B rows (``kstep_backups``) counts K logical forward
propagations in one network *call*. A forward hook on every top-level network (critics, target critics,
actor, target actor, ``learner.model`` if any) adds ``rows / B`` logical FPs and one call to
``(phase, network group)`` (the learner's no-autograd ``run`` fires the same hooks). A backward
propagation is counted when the learner's hand-written ``backprop`` of a network (critics, actor) runs
— one per network it goes through — or, on the autograd path, when the gradient reaches a hook on a
network's output tensor. The paper's columns are

    FP = logical target-critic forwards in target_computation  (DDPG 1, TD3 2, MDDPG(n) 1, MMDDPG(n) n)
    BP = logical backward passes through the critics in critic_update   (DDPG 1, TD3 2, MMDDPG 1)

per critic update; every other count (Q(s, a) forwards, target-actor forwards, the actor update's
propagations through actor and critics) is reported alongside.

**FLOPs** are measured with ``torch.utils.flop_counter`` (matmul-class ops; element-wise ops and the
optimiser step count zero), split into forward and backward by whether the autograd engine is running
the op. Only one call in every ``flop_every`` of each phase runs under the counter (the first one
included); such sampled calls are left out of the phase's mean time, so the counter's own overhead
does not inflate the timings. FLOP counts are shape-determined, so a sample stands for every call.
"""

from __future__ import annotations

import itertools
import time
from collections import defaultdict
from collections.abc import Callable
from contextlib import nullcontext
from typing import TYPE_CHECKING

import torch

from bench.measure.flops import SplitFlopCounter, count_flops  # noqa: F401 (count_flops: perf.py imports it here)

PHASES = ("env_step", "action_selection", "window_sampling", "update", "target_computation",
          "critic_update", "actor_update", "target_sync", "model_training", "imagined_rollout",
          "evaluation", "loop_env_step", "loop_updates")
"""Every phase the instrument can time (``update`` contains the four learner phases; ``loop_env_step``
and ``loop_updates`` are the trainer's whole ``env_step`` and ``update_block``)."""
TRAINING_PHASES = ("loop_env_step", "loop_updates")
"""Their sum is the training time behind ``ms_per_env_step`` (evaluation and checkpoints excluded)."""
PARENT = {"env_step": "loop_env_step", "action_selection": "loop_env_step"}
"""These phases count only when called by the trainer's own env step (not, e.g., by another
instrument's rollouts in the training env at an evaluation)."""

CRITIC_PHASES = ("target_computation", "critic_update")
MODEL_PHASES = ("model_training", "imagined_rollout")
FLOP_PHASES = (*CRITIC_PHASES, "actor_update", *MODEL_PHASES, "action_selection")
"""Phases whose calls are sampled under the FLOP counter."""

if TYPE_CHECKING:
    import pandas as pd

GROUPS = ("critic", "target_critic", "actor", "target_actor", "model")


class ComputeInstrument:
    """Counts propagations and FLOPs and times the phases of a :class:`Trainer` (see module doc).

    Args:
        flop_every: run one call in every ``flop_every`` of each FLOP phase under the FLOP counter.
    """

    def __init__(self, flop_every: int = 500):
        if flop_every < 1:
            raise ValueError("flop_every must be >= 1")
        self.flop_every = flop_every
        self.trainer = None
        self._acting_flops = 0  # FLOPs of one numpy action (set on attach)
        self._restore: list[tuple[object, str]] = []
        self._handles: list = []
        self._group_of: dict[int, str] = {}
        self._phase: str | None = None
        self._sampled_update = False
        self._critic_sampled = False
        self._counting = False
        self._in_backprop = False
        self.reset()

    # -- state ------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Zero every counter (the wall clock restarts too)."""
        self.calls: dict[str, int] = defaultdict(int)            # phase -> calls
        self.ns: dict[str, int] = defaultdict(int)               # phase -> ns over unsampled calls
        self.timed: dict[str, int] = defaultdict(int)            # phase -> unsampled calls
        self.ns_all: dict[str, int] = defaultdict(int)           # phase -> ns over all calls
        self.props: dict[tuple[str, str, str], list[float]] = defaultdict(lambda: [0.0, 0])
        """(phase, group, 'fwd'|'bwd') -> [logical propagations, network calls]."""
        self.flops: dict[tuple[str, str], int] = defaultdict(int)  # (phase, 'fwd'|'bwd') -> FLOPs
        self.flop_samples: dict[str, int] = defaultdict(int)       # phase -> sampled calls
        self._t0 = time.perf_counter_ns()
        self._steps0 = self.trainer.step if self.trainer is not None else 0

    def state_dict(self) -> dict:
        """The counters so far (a checkpoint keeps them, so a resumed run's stats cover every segment)."""
        steps = (self.trainer.step - self._steps0) if self.trainer is not None else 0
        return {"calls": dict(self.calls), "ns": dict(self.ns), "timed": dict(self.timed),
                "ns_all": dict(self.ns_all), "props": {k: list(v) for k, v in self.props.items()},
                "flops": dict(self.flops), "flop_samples": dict(self.flop_samples),
                "wall_ns": time.perf_counter_ns() - self._t0, "steps": steps}

    def load_state_dict(self, d: dict) -> None:
        """Continue counting from ``d`` (call after :meth:`attach`, with the trainer at its resumed step)."""
        for name in ("calls", "ns", "timed", "ns_all", "flops", "flop_samples"):
            getattr(self, name).update(d[name])
        for key, value in d["props"].items():
            self.props[tuple(key)] = list(value)
        self._t0 = time.perf_counter_ns() - int(d["wall_ns"])
        self._steps0 = (self.trainer.step if self.trainer is not None else 0) - int(d["steps"])

    # -- attaching ----------------------------------------------------------------------------------
    def attach(self, trainer) -> ComputeInstrument:
        """Wrap the trainer's phases and hook its networks; counters start from zero."""
        if self.trainer is not None:
            raise RuntimeError("ComputeInstrument is already attached")
        self.trainer = trainer
        learner = trainer.learner
        self._wrap(trainer.env, "step", "env_step")
        self._wrap(trainer.buffer, "sample", "window_sampling")
        self._wrap(trainer, "evaluate", "evaluation")
        self._wrap(trainer, "env_step", "loop_env_step")
        self._wrap(trainer, "update_block", "loop_updates")
        self._wrap(learner, "explore", "action_selection")
        # acting on one observation runs in numpy (algorithms.fastmlp.mlp_act), which the torch FLOP counter
        # cannot see: its products are counted from the actor's layer sizes, 2·in·out per layer (what the
        # counter gives the same MLP in torch, tests/test_compute.py)
        sizes = getattr(getattr(getattr(learner.policy, "actor", None), "net", None), "sizes", None)
        self._acting_flops = 2 * sum(a * b for a, b in itertools.pairwise(sizes)) if sizes else 0
        self._wrap(learner, "update", "update")
        self._wrap(learner, "compute_targets", "target_computation")
        self._wrap(learner, "critic_step", "critic_update")
        self._wrap(learner, "actor_step", "actor_update")
        self._wrap(learner, "sync_targets", "target_sync")
        self._wrap(learner, "train_model", "model_training", optional=True)
        self._wrap(learner, "imagine", "imagined_rollout", optional=True)
        nets = {"critic": list(learner.critics.nets), "target_critic": list(learner.critics.targets),
                "actor": [getattr(learner.policy, "actor", None)],
                "target_actor": [getattr(learner.policy, "actor_target", None)],
                "model": [getattr(learner, "model", None)]}
        for group, modules in nets.items():
            for module in modules:
                if isinstance(module, torch.nn.Module):
                    self._group_of[id(module)] = group
                    self._handles.append(module.register_forward_hook(self._on_forward))
        backprops = {"critic": learner.critics.nets, "actor": getattr(learner.policy, "actor", None),
                     "model": getattr(learner, "model", None)}
        for group, net in backprops.items():
            if callable(getattr(net, "backprop", None)):
                net.backprop = self._counted_backprop(net.backprop, group)
                self._restore.append((net, "backprop"))
        self.reset()
        return self

    def detach(self) -> None:
        """Remove every wrapper and hook (the instances are as before ``attach``)."""
        for obj, name in reversed(self._restore):
            delattr(obj, name)
        for handle in self._handles:
            handle.remove()
        self._restore, self._handles, self._group_of = [], [], {}
        self.trainer = None

    def _wrap(self, obj: object, name: str, phase: str, optional: bool = False) -> None:
        if name in vars(obj):
            raise RuntimeError(f"{type(obj).__name__}.{name} is already wrapped on this instance")
        original = getattr(obj, name, None)
        if original is None:
            if optional:
                return
            raise AttributeError(f"{type(obj).__name__} has no {name!r} to instrument")
        setattr(obj, name, self._timed(original, phase))
        self._restore.append((obj, name))

    def _timed(self, fn: Callable, phase: str) -> Callable:
        flop_phase = phase in FLOP_PHASES

        def timed(*args, **kwargs):
            outer = self._phase
            if phase in PARENT and outer != PARENT[phase]:
                return fn(*args, **kwargs)
            self._phase = phase
            if phase == "update":
                self._sampled_update = False
            sample = flop_phase and self._sample(phase)
            counter = SplitFlopCounter(lambda: self._in_backprop) if sample else nullcontext()
            self._counting = self._counting or sample
            t = time.perf_counter_ns()
            try:
                with counter:
                    return fn(*args, **kwargs)
            finally:
                dt = time.perf_counter_ns() - t
                self._phase = outer
                if sample:
                    self._counting = False
                self.calls[phase] += 1
                self.ns_all[phase] += dt
                if sample:
                    self.flops[(phase, "fwd")] += counter.forward + (self._acting_flops if phase == "action_selection"
                                                                     else 0)
                    self.flops[(phase, "bwd")] += counter.backward
                    self.flop_samples[phase] += 1
                    self._sampled_update = self._sampled_update or outer == "update"
                elif not (phase == "update" and self._sampled_update):
                    self.ns[phase] += dt
                    self.timed[phase] += 1

        timed.__wrapped__ = fn
        return timed

    def _sample(self, phase: str) -> bool:
        """Whether this call of ``phase`` runs under the FLOP counter (never nested)."""
        if self._counting:
            return False
        if phase == "critic_update":  # same update as the target computation: both sampled or neither
            return self._critic_sampled
        sample = self.calls[phase] % self.flop_every == 0
        if phase == "target_computation":
            self._critic_sampled = sample
        return sample

    # -- network hooks ------------------------------------------------------------------------------
    def _on_forward(self, module, args, output) -> None:
        phase = self._phase
        if phase is None or phase in TRAINING_PHASES:  # e.g. the trainer's diagnostic backups
            return
        group = self._group_of[id(module)]
        batch = self.trainer.cfg.batch_size
        x = args[0] if args else None
        # rows of one member: x [B, in], or x [M, B, in] for the model ensemble (one call = M members on B rows)
        rows = (x.shape[-2] if x.dim() > 2 else x.shape[0]) if isinstance(x, torch.Tensor) and x.dim() > 1 else 1
        logical = rows / batch
        cell = self.props[(phase, group, "fwd")]
        cell[0] += logical
        cell[1] += 1
        out = output[0] if isinstance(output, tuple) else output
        if isinstance(out, torch.Tensor) and out.requires_grad:
            def on_grad(_grad, key=(phase, group, "bwd"), logical=logical):
                c = self.props[key]
                c[0] += logical
                c[1] += 1
            out.register_hook(on_grad)

    def _counted_backprop(self, fn: Callable, group: str) -> Callable:
        """A network's hand-written ``backprop(tape, g, …)`` (no autograd): one backward propagation per
        network it goes through (``tape.x`` [C, B, in] for C ensemble members, or [B, in]), and its
        FLOPs count as backward."""
        def counted(tape, *args, **kwargs):
            phase = self._phase
            if phase is not None and phase not in TRAINING_PHASES:
                x = tape.x
                # per network, except the model: one call = all M members on B rows (as its forwards count)
                members = x.shape[0] if x.dim() == 3 and group != "model" else 1
                cell = self.props[(phase, group, "bwd")]
                cell[0] += members * x.shape[-2] / self.trainer.cfg.batch_size
                cell[1] += members
            outer, self._in_backprop = self._in_backprop, True
            try:
                return fn(tape, *args, **kwargs)
            finally:
                self._in_backprop = outer

        counted.__wrapped__ = fn
        return counted

    # -- trainer hooks ------------------------------------------------------------------------------
    def on_eval(self, trainer, row: dict) -> dict:
        """Per-evaluation columns (cumulative since ``attach``; see :meth:`totals`)."""
        t = self.totals()
        return {k: t[k] for k in ("ms_per_env_step", "flops_per_env_step", "ms_per_update")}

    # -- results ------------------------------------------------------------------------------------
    def per_call(self, phase: str, group: str, kind: str, per: str = "target_computation") -> tuple[float, float]:
        """(logical propagations, network calls) of ``group``/``kind`` in ``phase``, per call of ``per``."""
        n = self.calls.get(per, 0)
        logical, calls = self.props.get((phase, group, kind), (0.0, 0))
        return (logical / n, calls / n) if n else (0.0, 0.0)

    def flops_per_call(self, phase: str, kind: str | None = None) -> float:
        """Mean FLOPs of one call of ``phase`` (``kind`` 'fwd', 'bwd' or both), from the sampled calls."""
        n = self.flop_samples.get(phase, 0)
        if not n:
            return 0.0
        kinds = ("fwd", "bwd") if kind is None else (kind,)
        return sum(self.flops.get((phase, k), 0) for k in kinds) / n

    def ms_per_call(self, phase: str) -> float:
        n = self.timed.get(phase, 0)
        return self.ns.get(phase, 0) / n / 1e6 if n else 0.0

    def sampling_cost_s(self) -> float:
        """Extra seconds the sampled calls took over unsampled ones (the FLOP counter's own cost,
        :class:`bench.measure.flops._CountingMode` keeps torch's one-time import of ``torch._dynamo``, ~1.5 s,
        out of it; on a torch without the wrapper it falls back to torch's own mode, import included)."""
        extra = 0
        for phase in FLOP_PHASES:
            sampled = self.calls.get(phase, 0) - self.timed.get(phase, 0)
            if sampled:
                mean = self.ns[phase] / self.timed[phase] if self.timed.get(phase) else 0
                extra += self.ns_all[phase] - self.ns[phase] - sampled * mean
        return extra / 1e9

    def totals(self) -> dict[str, float]:
        """Flat per-run stats: per-update averages, per-call phase times and run totals.

        Names: ``fp_per_critic_update`` / ``bp_per_critic_update`` (the paper's Table II columns),
        ``fp_calls_per_critic_update`` / ``bp_calls_per_critic_update`` (actual network calls),
        ``prop_<phase>_<group>_<fwd|bwd>`` and ``calls_<phase>_<group>_<fwd|bwd>`` (every count, per
        critic update for the critic phases, per actor update for ``actor_update``),
        ``flops_<critic|actor|model|explore>_<fwd|bwd>`` (per critic update / actor update / model
        call / action selection), ``flops_per_update``, ``flops_per_env_step``, ``ms_<phase>`` (mean
        per unsampled call), ``total_s_<phase>``, ``n_<phase>`` (calls), ``ms_per_update``,
        ``ms_per_env_step`` (training time, i.e. the trainer's ``env_step`` + ``update_block``, per env
        step: evaluation and checkpoints excluded), ``wall_ms_per_env_step`` (everything since attach),
        ``env_steps``, ``critic_updates``, ``actor_updates``, ``total_flops``, ``wall_s``,
        ``flop_samples`` and ``flop_sampling_s`` (what the sampling cost, see :meth:`sampling_cost_s`).
        """
        out: dict[str, float] = {}
        critic_updates = self.calls.get("target_computation", 0)
        actor_updates = self.calls.get("actor_update", 0)
        steps = (self.trainer.step - self._steps0) if self.trainer is not None else 0
        wall_s = (time.perf_counter_ns() - self._t0) / 1e9
        out["fp_per_critic_update"], out["fp_calls_per_critic_update"] = self.per_call(
            "target_computation", "target_critic", "fwd")
        out["bp_per_critic_update"], out["bp_calls_per_critic_update"] = self.per_call(
            "critic_update", "critic", "bwd")
        for (phase, group, kind) in sorted(self.props):
            per = "actor_update" if phase == "actor_update" else (
                "target_computation" if phase in CRITIC_PHASES else phase)
            logical, calls = self.per_call(phase, group, kind, per=per)
            out[f"prop_{phase}_{group}_{kind}"] = logical
            out[f"calls_{phase}_{group}_{kind}"] = calls
        for kind in ("fwd", "bwd"):
            out[f"flops_critic_{kind}"] = sum(self.flops_per_call(p, kind) for p in CRITIC_PHASES)
            out[f"flops_actor_{kind}"] = self.flops_per_call("actor_update", kind)
            out[f"flops_model_{kind}"] = sum(self.flops_per_call(p, kind) * self.calls.get(p, 0)
                                             for p in MODEL_PHASES) / max(critic_updates, 1)
        out["flops_explore"] = self.flops_per_call("action_selection")
        critic = out["flops_critic_fwd"] + out["flops_critic_bwd"]
        actor = out["flops_actor_fwd"] + out["flops_actor_bwd"]
        model = out["flops_model_fwd"] + out["flops_model_bwd"]
        total_flops = (critic * critic_updates + actor * actor_updates + model * critic_updates
                       + out["flops_explore"] * self.calls.get("action_selection", 0))
        out["flops_per_update"] = (critic + model + actor * actor_updates / critic_updates
                                   if critic_updates else 0.0)
        out["flops_per_env_step"] = total_flops / steps if steps else 0.0
        out["total_flops"] = float(total_flops)
        for phase in PHASES:
            if self.calls.get(phase):
                out[f"ms_{phase}"] = self.ms_per_call(phase)
                out[f"total_s_{phase}"] = self.ns_all[phase] / 1e9
                out[f"n_{phase}"] = float(self.calls[phase])
        out["ms_per_update"] = self.ms_per_call("update")
        training_ns = sum(self.ns_all.get(p, 0) for p in TRAINING_PHASES)
        out["ms_per_env_step"] = training_ns / 1e6 / steps if steps else 0.0
        out["wall_ms_per_env_step"] = wall_s * 1e3 / steps if steps else 0.0
        out["env_steps"] = float(steps)
        out["critic_updates"] = float(critic_updates)
        out["actor_updates"] = float(actor_updates)
        out["flop_samples"] = float(sum(self.flop_samples.values()))
        out["flop_sampling_s"] = self.sampling_cost_s()
        out["wall_s"] = wall_s
        return out


def compute_columns(store, run_ids=None) -> pd.DataFrame:
    """Leaderboard compute columns: ``env, algo, flops_per_env_step, ms_per_env_step`` (means over the
    ``run_stats`` of ``run_ids``, default all runs), one row per (env, algo) with stats, sorted."""
    import pandas as pd

    cols = ["env", "algo", "flops_per_env_step", "ms_per_env_step"]
    frame = store.run_stats_frame(run_ids=run_ids)
    if frame.empty or not {"flops_per_env_step", "ms_per_env_step"} & set(frame.columns):
        return pd.DataFrame(columns=cols)
    for c in cols[2:]:
        if c not in frame.columns:
            frame[c] = float("nan")
    grouped = frame.groupby(["env", "algo"], sort=True)[cols[2:]].mean().reset_index()
    return grouped.dropna(subset=cols[2:], how="all").reset_index(drop=True)[cols]
