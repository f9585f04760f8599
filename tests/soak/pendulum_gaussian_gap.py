"""Learning-gap soak (not a test: pytest collects only ``test_*.py``): overbench's Gaussian-policy learners
(sac, tqc) against Stable-Baselines3 SAC / sb3-contrib TQC on Pendulum-v1, many seeds, matched settings.

    nice -n 19 .venv/bin/python tests/soak/pendulum_gaussian_gap.py run --sides ob-sac,sb3-sac --seeds 0-19
    .venv/bin/python tests/soak/pendulum_gaussian_gap.py report

One process runs the (side, seed) jobs one after the other (one torch thread) and appends one JSON line per
job to ``<out>/runs.jsonl``; a job already there is skipped, so an interrupted run continues.

Both sides, matched: MLPs 300-300 (actor [μ | log σ] heads, log σ clamped to [−20, 2]), Adam 3e-4 for actor,
critics and log α, α₀ = 0.2 learned towards H̄ = −dim A (SB3: ``ent_coef='auto_0.2'``), γ 0.99, τ 0.005,
batch 100, replay 1e6, 1,000 uniformly random steps then one update per env step (SB3: ``learning_starts``
1000, ``train_freq`` 1, ``gradient_steps`` 1), 10,000 env steps. TQC: 5 critics × 25 quantiles, 2 per critic
dropped, actor on the mean (overbench's preset; sb3-contrib with ``n_critics=5``).

Every ``--probe-every`` steps a probe on 1,000 states drawn from the side's own buffer (own numpy stream, torch's
RNG forked: learning is not moved) logs α, entropy −mean log π(ã|s), mean log σ, mean Q(s, a) of the stored
actions and mean Q(s, ã) with ã ~ π (mean over critics, quantile critics: over quantiles), and the mean of
the last 5 training-episode returns. At the end both sides are scored by the same function: 10 deterministic
episodes (tanh μ) on a fresh env whose first reset is seeded with 10,000 + seed.

``--variant init=K`` rebuilds the overbench learner after the trainer is set up, with torch seeded K (same
warm-up buffer, other network init and torch sampling stream); ``--variant act=K`` reseeds the trainer's
acting stream (another warm-up buffer, same init).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np
import torch

SETTINGS = {"total_steps": 10_000, "warmup": 1_000, "batch": 100, "lr": 3e-4, "alpha0": 0.2, "hidden": [300, 300],
            "tau": 0.005, "gamma": 0.99, "buffer": 1_000_000, "tqc_critics": 5, "tqc_quantiles": 25, "tqc_drop": 2}
SIDES = ("ob-sac", "sb3-sac", "ob-tqc", "sb3-tqc")
PROBE_STATES = 1_000
OUT = ["/tmp/h4"]


def evaluate(act, seed: int, episodes: int = 10) -> dict:
    """``episodes`` episodes with ``act(obs [O]) -> env action``: mean return, each return, and each episode's
    final angle from upright |θ| (rad; a deterministic policy held away from the top ends far from 0)."""
    from suites import make_env

    env = make_env("Pendulum-v1", seed=seed)
    returns, angles = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + seed if ep == 0 else None)
        done, total = False, 0.0
        while not done:
            obs, r, term, trunc, _ = env.step(act(obs))
            total += float(r)
            done = term or trunc
        returns.append(total)
        angles.append(abs(float(np.arctan2(obs[1], obs[0]))))
    env.close()
    return {"mean": float(np.mean(returns)), "returns": returns, "final_angle": angles}


def probe_stats(obs_BO: np.ndarray, act_BA: np.ndarray, sample, q_of, alpha: float) -> dict:
    """α, entropy, mean log σ, Q of stored and of sampled actions on one probe batch (torch's RNG forked)."""
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        torch.manual_seed(12345)
        o, a = torch.from_numpy(obs_BO), torch.from_numpy(act_BA)
        a_pi, logp, log_std = sample(o)
        return {"alpha": alpha, "entropy": -float(logp.mean()), "log_std": float(log_std.mean()),
                "q_data": float(q_of(o, a).mean()), "q_pi": float(q_of(o, a_pi).mean())}


def run_overbench(algo: str, seed: int, probe_every: int, variant: str | None) -> dict:
    from algorithms.config import apply_overrides
    from algorithms.fastmlp import squashed_gaussian_forward
    from algorithms.networks import LOG_STD_MAX, LOG_STD_MIN
    from algorithms.registry import parse
    from algorithms.trainer import Trainer, make_learner

    S = SETTINGS
    sets = [f"total_steps={S['total_steps']}", f"start_steps={S['warmup']}", f"update_after={S['warmup']}",
            "update_every=1", "updates_per_step=1", f"batch_size={S['batch']}", f"buffer_size={S['buffer']}",
            f"actor_lr={S['lr']}", f"critic_lr={S['lr']}", f"alpha_lr={S['lr']}", f"alpha={S['alpha0']}",
            "hidden=300,300", f"tau={S['tau']}", f"gamma={S['gamma']}", f"eval_every={S['total_steps']}",
            "eval_episodes=10", "diag_every=0", "instrument_every=0", f"seed={seed}"]
    if algo == "tqc":
        sets += [f"critics={S['tqc_critics']}", f"quantiles={S['tqc_quantiles']}", f"drop_quantiles={S['tqc_drop']}"]
    cfg = apply_overrides(parse(algo).config(), sets)
    trainer = Trainer(cfg, "Pendulum-v1")
    if variant:
        kind, value = variant.split("=")
        if kind == "init":
            torch.manual_seed(int(value))
            trainer.learner = make_learner(cfg, trainer.buffer.obs_dim, trainer.buffer.act_dim)
        elif kind == "act":
            trainer.rng = np.random.default_rng(int(value))
        else:
            raise SystemExit(f"unknown variant {variant!r} (init=K or act=K)")
    learner, probe_rng, log = trainer.learner, np.random.default_rng([seed, 99]), []
    A = trainer.buffer.act_dim

    def sample(o):
        out = learner.policy.actor.net.run(o)[0]
        a, logp, _ = squashed_gaussian_forward(out, torch.randn(len(o), A), LOG_STD_MIN, LOG_STD_MAX)
        return a, logp, out[:, A:].clamp(LOG_STD_MIN, LOG_STD_MAX)

    def q_of(o, a):
        return learner.critics(o, a).mean(0)

    class Probe:
        def on_step(self, tr, *transition):
            step = tr.step + 1
            if step % probe_every:
                return
            w = tr.buffer.windows(probe_rng.integers(0, len(tr.buffer), PROBE_STATES), 1, cfg.gamma)
            row = {"step": step, **probe_stats(w.obs, w.action, sample, q_of, float(learner.policy.alpha)),
                   "train_return": float(np.mean(tr.train_returns[-5:])) if tr.train_returns else None}
            if step == S["warmup"]:
                row["warmup_hash"] = hashlib.sha1(tr.buffer.windows(np.arange(step - 1), 1, 0.99).action
                                                  .tobytes()).hexdigest()[:12]
            log.append(row)

    trainer.hooks.append(Probe())
    trainer._step_hooks.append(trainer.hooks[-1])
    rows = trainer.train()
    det = evaluate(lambda o: trainer.scaler.to_env(learner.act(o)), seed)
    noise = np.random.default_rng([seed, 77])
    sto = evaluate(lambda o: trainer.scaler.to_env(learner.explore(o, noise)), seed)
    trainer.close()
    save_model(learner.policy.actor.state_dict() | {f"critics.{k}": v for k, v in learner.critics.state_dict().items()},
               algo, seed, variant)
    return {"final": det["mean"], "eval": det, "stochastic": sto, "own_eval": rows[-1]["eval_return"], "log": log}


def run_sb3(algo: str, seed: int, probe_every: int) -> dict:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

    from suites import make_env

    S = SETTINGS
    env = make_env("Pendulum-v1", seed=seed)
    common = dict(learning_rate=S["lr"], buffer_size=S["buffer"], learning_starts=S["warmup"], batch_size=S["batch"],
                  tau=S["tau"], gamma=S["gamma"], train_freq=1, gradient_steps=1, ent_coef=f"auto_{S['alpha0']}",
                  target_entropy=-float(env.action_space.shape[0]), seed=seed, device="cpu", verbose=0)
    if algo == "tqc":
        from sb3_contrib import TQC

        model = TQC("MlpPolicy", env, top_quantiles_to_drop_per_net=S["tqc_drop"], **common,
                    policy_kwargs={"net_arch": S["hidden"], "n_critics": S["tqc_critics"],
                                   "n_quantiles": S["tqc_quantiles"]})
    else:
        model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": S["hidden"]}, **common)
    model.set_logger(Logger(folder=None, output_formats=[]))
    probe_rng, log = np.random.default_rng([seed, 99]), []

    def sample(o):
        mean, log_std, _ = model.actor.get_action_dist_params(o)
        a, logp = model.actor.action_dist.log_prob_from_params(mean, log_std)
        return a, logp, log_std

    def q_of(o, a):
        q = model.critic(o, a)
        return torch.cat(q, dim=1).mean(1) if isinstance(q, tuple) else q.mean(dim=(1, 2))

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            step = self.num_timesteps
            if step % probe_every == 0:
                buf = model.replay_buffer
                idx = probe_rng.integers(0, buf.size(), PROBE_STATES)
                eps = [e["r"] for e in model.ep_info_buffer][-5:]
                row = {"step": step, **probe_stats(buf.observations[idx, 0], buf.actions[idx, 0], sample, q_of,
                                                   float(model.log_ent_coef.detach().exp())),
                       "train_return": float(np.mean(eps)) if eps else None}
                log.append(row)
            return True

    model.learn(total_timesteps=S["total_steps"], callback=Probe())
    det = evaluate(lambda o: model.predict(o, deterministic=True)[0], seed)
    sto = evaluate(lambda o: model.predict(o, deterministic=False)[0], seed)  # torch's stream: learning is over
    env.close()
    save_model(model.policy.state_dict(), f"sb3{algo}", seed, None)
    return {"final": det["mean"], "eval": det, "stochastic": sto, "log": log}


def save_model(state: dict, name: str, seed: int, variant: str | None) -> None:
    """The final networks to ``<out>/models/`` (for looking at a failing seed afterwards)."""
    folder = os.path.join(OUT[0], "models")
    os.makedirs(folder, exist_ok=True)
    torch.save(state, os.path.join(folder, f"{name}-{seed}{'-' + variant if variant else ''}.pt"))


def seeds_of(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def load(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def cmd_run(args) -> None:
    torch.set_num_threads(1)
    OUT[0] = args.out
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "runs.jsonl")
    done = {(r["side"], r["seed"], r.get("variant")) for r in load(path)}
    for seed in seeds_of(args.seeds):  # seed-major: an interrupted run leaves both sides at the same seeds
        for side in args.sides.split(","):
            if (side, seed, args.variant) in done:
                continue
            lib, algo = side.split("-")
            c0, t0 = time.process_time(), time.perf_counter()
            res = run_overbench(algo, seed, args.probe_every, args.variant) if lib == "ob" else \
                run_sb3(algo, seed, args.probe_every)
            res.update(side=side, seed=seed, variant=args.variant, cpu_s=time.process_time() - c0,
                       wall_s=time.perf_counter() - t0, settings=SETTINGS)
            with open(path, "a") as f:
                f.write(json.dumps(res) + "\n")
            last = res["log"][-1]
            print(f"{side:8s} seed {seed:2d} {args.variant or '':8s} final {res['final']:8.1f}"
                  f"  stochastic {res['stochastic']['mean']:8.1f}  alpha {last['alpha']:.4f}"
                  f"  entropy {last['entropy']:6.2f}  q_pi {last['q_pi']:8.1f}  cpu {res['cpu_s']:.0f}s", flush=True)


def cmd_report(args) -> None:
    from scipy.stats import mannwhitneyu

    runs = [r for r in load(os.path.join(args.out, "runs.jsonl")) if r.get("variant") is None]
    by = {}
    for r in runs:
        by.setdefault(r["side"], {})[r["seed"]] = r["final"]
    print(f"{'side':8s} {'seeds':>5s} {'mean':>8s} {'median':>8s} {'min':>8s} {'< -300':>6s} {'stoch.':>8s}"
          f" {'bad ep.':>7s} {'cpu s/run':>9s}")
    for side in SIDES:
        if side in by:
            mine = [r for r in runs if r["side"] == side]
            v = np.array(list(by[side].values()))
            sto = np.mean([r["stochastic"]["mean"] for r in mine])
            bad = sum(sum(x < -1000 for x in r["eval"]["returns"]) for r in mine)
            print(f"{side:8s} {len(v):5d} {v.mean():8.1f} {np.median(v):8.1f} {v.min():8.1f} {(v < -300).sum():6d}"
                  f" {sto:8.1f} {bad:3d}/{10 * len(mine):<3d} {np.mean([r['cpu_s'] for r in mine]):9.0f}")
    print("(final: 10 deterministic episodes; < -300: seeds below -300; stoch.: mean of 10 episodes sampling from π;"
          " bad ep.: deterministic episodes below -1000, of all)")
    rng = np.random.default_rng(0)
    for ob, peer in (("ob-sac", "sb3-sac"), ("ob-tqc", "sb3-tqc")):
        if ob not in by or peer not in by:
            continue
        a, b = np.array(list(by[ob].values())), np.array(list(by[peer].values()))
        boot = [rng.choice(a, len(a)).mean() - rng.choice(b, len(b)).mean() for _ in range(10_000)]
        lo, hi = np.percentile(boot, [2.5, 97.5])
        p = mannwhitneyu(a, b, alternative="two-sided").pvalue
        print(f"{ob} - {peer}: mean difference {a.mean() - b.mean():.1f}, 95% bootstrap CI [{lo:.1f}, {hi:.1f}];"
              f" Mann-Whitney U two-sided p = {p:.3f}")
    print("\nper seed (final return):")
    sides = [s for s in SIDES if s in by]
    print("seed " + " ".join(f"{s:>8s}" for s in sides))
    for seed in sorted({s for d in by.values() for s in d}):
        print(f"{seed:4d} " + " ".join(f"{by[s].get(seed, float('nan')):8.1f}" for s in sides))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--sides", default="ob-sac,sb3-sac")
    r.add_argument("--seeds", default="0-19")
    r.add_argument("--probe-every", type=int, default=1000)
    r.add_argument("--variant", default=None)
    r.add_argument("--out", default="/tmp/h4")
    q = sub.add_parser("report")
    q.add_argument("--out", default="/tmp/h4")
    args = p.parse_args(argv)
    bad = [s for s in getattr(args, "sides", "").split(",") if s and s not in SIDES]
    if bad:
        print(f"unknown side(s) {', '.join(bad)} (valid: {', '.join(SIDES)})", file=sys.stderr)
        raise SystemExit(2)
    cmd_run(args) if args.cmd == "run" else cmd_report(args)


if __name__ == "__main__":
    main()
