"""Model-based value expansion: MVE (Feinberg et al. 2018) and STEVE (Buckman et al. 2018) as one more
target rule beside :mod:`algorithms.backups`, on DDPG's actor, critics and replay.

From a replayed transition (s_t, a_t, r_t, s_{t+1}, d_t) the model (:mod:`algorithms.model`) imagines
H steps from the *real* s_{t+1} under a policy π (``expansion_actor``: the target actor μ', default, or the
online μ, as STEVE's reference code): ŝ_1 = s_{t+1}, â_k = π(ŝ_k), ŝ_{k+1} = f(ŝ_k, â_k), with predicted
rewards r̂_k and continuation probabilities p_k = 1 − σ(ℓ̂_k).
The candidates, h = 0..H (STEVE Eq. 3 / MVE Eq. 2), are::

    alive_1 = 1 − d_t,   alive_{k+1} = alive_k · p_k                     (soft, cumulative continuation)
    T^h = r_t + Σ_{k=1..h} γ^k alive_k r̂_k + γ^{h+1} alive_{h+1} Q'(ŝ_{h+1}, μ'(ŝ_{h+1}))

so T^0 = r_t + γ (1 − d_t) Q'(s_{t+1}, μ'(s_{t+1})) is DDPG's 1-step target, and a real termination at t
zeroes every imagined term. The rules:

    mve    member i's dynamics with its own reward (M diagonal combinations), bootstrap Q' as the learner's
           (one target critic; the clipped min with 2); candidates averaged over members; target =
           mean_h T^h (``mve_target=mean``, default) or T^H (``last``).
    steve  every (dynamics i × reward j × target critic c) combination: M·M·C samples of each T^h;
           w_h = 1/(var_h + ε) normalised over h (ε = ``steve_eps``); target = Σ_h w_h mean_h (STEVE Eq. 5).

One network per member predicts Δs, reward and termination, so "reward model j" is member j's reward
head evaluated on dynamics member i's imagined states and actions (each imagined state is fed to all M
members: M² rows per step, the cost of STEVE's M×M pairs). The continuation p_k of pair (i, j) comes from
member j's termination head on trajectory i (``steve_termination='reward'``, default) or from member i's
on its own trajectory ('dynamics', as STEVE's paper and reference code, where the transition model
predicts termination). ``docs/explanation/departures.md`` lists where the defaults depart from the
reference code and why.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from algorithms.backups import BackupRule
from algorithms.buffer import Windows
from algorithms.config import Config
from algorithms.learner import ActorCritic, UpdateStats, to_tensor
from algorithms.model import WorldModel
from algorithms.tasks import check_rules

STEVE_EPS = 1e-6
"""The default ε in STEVE's weights 1/(var + ε) (``Config.steve_eps``): with one member of each ensemble
every var is 0, so the weights are uniform over horizons (a fixed-weight mixture)."""


@dataclass
class Rollout:
    """An imagined rollout of horizon H from B real next states (Md dynamics, Mr reward members).

    states [H+1, Md, B, O]: ŝ_1..ŝ_{H+1} (ŝ_1 = s_{t+1} repeated); actions [H+1, Md, B, A] = π(ŝ_k);
    rewards, cont [H, Mr, Md, B]: r̂_k and p_k for k = 1..H, reward member j at [k, j, i, b] on dynamics
    member i's trajectory (``cross`` False: Mr = 1 and member i's own reward sits at [k, 0, i, b]).
    """

    states: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    cont: torch.Tensor


@torch.no_grad()
def imagine(model, actor, s1_BO: torch.Tensor, horizon: int, cross: bool, termination: str = "reward"
            ) -> Rollout:
    """Roll ``model`` (an :class:`~algorithms.model.EnsembleModel`) H steps from ``s1_BO`` under ``actor``
    ([N, O] -> [N, A]). ``cross``: every member's reward on every member's trajectory; ``termination``
    ('reward' or 'dynamics', module docstring): whose termination head gives the pair's continuation."""
    own = termination == "dynamics"
    M, (B, O) = model.members, s1_BO.shape
    states, actions, rewards, cont = [s1_BO.expand(M, B, O)], [], [], []
    for k in range(horizon + 1):
        s = states[-1]
        if k == 0:  # the real s_{t+1}: one action for all members
            a = actor(s1_BO).expand(M, B, -1)
        else:
            a = actor(s.reshape(M * B, O)).reshape(M, B, -1)
        actions.append(a)
        if k == horizon:
            break
        if k == 0 or not cross:  # member i on its own (k = 0: the shared real state) rows
            nxt, r, logit = model.predict(s[0] if k == 0 else s, a[0] if k == 0 else a)  # [M, B, ·]
            r_, c_ = (r[:, None], logit[:, None]) if cross else (r[None], logit[None])     # [Mr, Md, B]
            if cross:  # k = 0: member j's reward at [j, i]; its own termination at [j, i] ('reward') or i's
                r_, c_ = r_.expand(M, M, B), (logit[None] if own else c_).expand(M, M, B)
        else:  # every member j on every trajectory i: [Mj, Mi·B]
            nxt_all, r, logit = model.predict(s.reshape(M * B, O), a.reshape(M * B, -1))
            nxt = nxt_all.reshape(M, M, B, O).diagonal(dim1=0, dim2=1).permute(2, 0, 1)  # member i on i
            r_, c_ = r.reshape(M, M, B), logit.reshape(M, M, B)                          # [j, i, B]
            if own:  # member i's termination on its own trajectory, for every reward member j
                c_ = c_.diagonal(dim1=0, dim2=1).T[None].expand(M, M, B)
        states.append(nxt)
        rewards.append(r_)
        cont.append(torch.sigmoid(-c_))
    empty = s1_BO.new_zeros(0, 1, M, B)
    return Rollout(torch.stack(states), torch.stack(actions),
                   torch.stack(rewards) if rewards else empty, torch.stack(cont) if cont else empty)


def candidates(r0_B: torch.Tensor, alive1_B: torch.Tensor, rewards_HRDB: torch.Tensor,
               cont_HRDB: torch.Tensor, q_next_KCDB: torch.Tensor, gamma: float) -> torch.Tensor:
    """Candidates T^h [H+1, R, D, C, B] (module docstring) from r_t [B], alive_1 = 1 − d_t [B], imagined
    rewards and continuations [H, R, D, B] and bootstrap values Q'_c(ŝ_{h+1}) [H+1, C, D, B]."""
    H = rewards_HRDB.shape[0]
    R = max(rewards_HRDB.shape[1], 1) if H else 1
    D, B = q_next_KCDB.shape[2], r0_B.shape[0]
    alive = [alive1_B.expand(R, D, B)]
    for k in range(H):
        alive.append(alive[-1] * cont_HRDB[k])
    alive_KRDB = torch.stack(alive)                                            # alive_1..alive_{H+1}
    disc = gamma ** torch.arange(H + 1, dtype=r0_B.dtype)                      # γ^0..γ^H
    imagined = disc[1:, None, None, None] * alive_KRDB[:-1] * rewards_HRDB     # γ^k alive_k r̂_k, k = 1..H
    g_KRDB = r0_B + torch.cat([torch.zeros_like(alive_KRDB[:1]), imagined.cumsum(0)])
    boot = (gamma * disc)[:, None, None, None] * alive_KRDB                    # γ^{h+1} alive_{h+1}
    return g_KRDB[:, :, :, None] + boot[:, :, :, None] * q_next_KCDB.permute(0, 2, 1, 3)[:, None]


def steve_combine(cand_KSB: torch.Tensor, eps: float = STEVE_EPS) -> tuple[torch.Tensor, torch.Tensor]:
    """STEVE's target from candidates [H+1, S, B] (S samples per horizon): (target [B], weights [H+1, B]);
    w_h = (1/(var_h + ε)) / Σ_h' 1/(var_h' + ε), target = Σ_h w_h mean_h (population variance)."""
    mean, var = cand_KSB.mean(1), cand_KSB.var(1, correction=0)
    w = 1.0 / (var + eps)
    w = w / w.sum(0)
    return (w * mean).sum(0), w


class ModelBasedActorCritic(ActorCritic):
    """DDPG's learner with a :class:`~algorithms.model.WorldModel` and the expansion target above.

    Two methods more than :class:`ActorCritic`, each a phase of the compute instrument:
    ``train_model(buffer, steps)`` (the trainer calls it once per update block) and ``imagine(obs)`` (the
    rollout, run at the start of :meth:`update`; the target computation then only evaluates Q').
    """

    def __init__(self, cfg: Config, obs_dim: int, act_dim: int):
        check_rules(cfg)  # expansion_actor, steve_termination, steve_eps
        super().__init__(cfg, obs_dim, act_dim)
        self.world = WorldModel(cfg, obs_dim, act_dim)
        self.model = self.world.net
        self.expansion = BackupRule(cfg.horizon + 1, "avg")  # labels T^h as the (h+1)-step backup in stats
        self._rollout: Rollout | None = None

    def train_model(self, buffer, steps: int) -> dict[str, float]:
        return self.world.train_block(buffer, steps)

    def imagine(self, next_obs_BO: torch.Tensor) -> Rollout:
        actor = self.policy.target_action if self.cfg.expansion_actor == "target" else self.policy.act
        return imagine(self.model, actor, next_obs_BO, self.cfg.horizon, cross=self.cfg.expansion == "steve",
                       termination=self.cfg.steve_termination)

    def update(self, batch: Windows) -> UpdateStats:
        use_model = self.world.ready and self.cfg.horizon > 0
        self._rollout = self.imagine(to_tensor(batch.next_obs[:, 0])) if use_model else None
        self.backup = self.expansion if use_model else BackupRule(1)
        stats = super().update(batch)
        stats.extra = {"model_targets": float(use_model)}
        if use_model and self.cfg.expansion == "steve":
            stats.extra["steve_w0"] = float(self._w0)
        self._rollout = None
        return stats

    @torch.no_grad()
    def compute_targets(self, batch: Windows) -> tuple[torch.Tensor, torch.Tensor]:
        """(candidate means [B, H+1] (or the 1-step backup [B, 1] before the model is ready), target [B])."""
        roll = self._rollout
        if roll is None:
            q_hat = self.backups(batch, (1,))
            return q_hat, q_hat[:, 0]
        gamma = self.cfg.gamma
        K, M, B, O = roll.states.shape
        obs, act = roll.states[1:].reshape(-1, O), roll.actions[1:].reshape(-1, roll.actions.shape[-1])
        obs = torch.cat([roll.states[0, 0], obs])  # ŝ_1 is shared by all members: evaluate it once
        act = torch.cat([roll.actions[0, 0], act])
        if self.cfg.expansion == "steve":
            q = self.critics.target(obs, act)                                    # [C, B + H·M·B]
        else:
            q = self.critics.bootstrap(obs, act)[None]                           # [1, B + H·M·B]
        C = q.shape[0]
        q_KCDB = torch.cat([q[:, :B].expand(1, M, C, B).permute(0, 2, 1, 3),
                            q[:, B:].reshape(C, K - 1, M, B).permute(1, 0, 2, 3)])
        alive1 = to_tensor(batch.discount[:, 0]) / gamma
        cand = candidates(to_tensor(batch.returns[:, 0]), alive1, roll.rewards, roll.cont, q_KCDB, gamma)
        cand_KSB = cand.reshape(K, -1, B)
        means_BK = cand_KSB.mean(1).T
        if self.cfg.expansion == "steve":
            target, w = steve_combine(cand_KSB, self.cfg.steve_eps)
            self._w0 = w[0].mean()
            return means_BK, target
        return means_BK, (means_BK[:, -1] if self.cfg.mve_target == "last" else means_BK.mean(1))

    def state_dict(self) -> dict:
        return {**super().state_dict(), "model": self.world.state_dict()}

    def load_state_dict(self, d: dict) -> None:
        super().load_state_dict(d)
        self.world.load_state_dict(d["model"])

