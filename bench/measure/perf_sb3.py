"""SB3 side of ``bench perf``: one Stable-Baselines3 run timed after its random start phase.

Run as its own process (``python -m bench.measure.perf_sb3 '<json job>'``) with one torch thread, like
the overbench side; prints one JSON line ``{"steps_per_s": …}``. Hyperparameters are aligned with
overbench's presets (DESIGN §2), not SB3's defaults: MLPs 300-300 (SB3 DDPG/TD3 default 400-300,
SAC 256-256), batch 100 (SB3 256 or 100), Adam 1e-3 (SAC 3e-4, entropy coefficient learned with the
same step size, target entropy −dim A), γ 0.99, τ 0.005, Gaussian action noise 0.1 (DDPG/TD3),
TD3 target noise 0.2 clipped at 0.5 and policy delay 2, one update per env step (train_freq 1,
gradient_steps 1), learning_starts = the warm-up, a 1e6 replay buffer; ``n_steps`` > 1 uses SB3's
``NStepReplayBuffer``.
"""

from __future__ import annotations

import json
import sys
import time


def sb3_model(algo: str, env, n_steps: int, warmup: int, seed: int):
    """The aligned SB3 model (see the module docstring) for ``algo`` in {'ddpg', 'td3', 'sac'}."""
    import numpy as np
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    act_dim = env.action_space.shape[0]
    common = {"buffer_size": 1_000_000, "learning_starts": warmup, "batch_size": 100, "tau": 0.005, "gamma": 0.99,
                  "train_freq": 1, "gradient_steps": 1, "n_steps": n_steps, "policy_kwargs": {"net_arch": [300, 300]},
                  "seed": seed, "verbose": 0, "device": "cpu"}
    if algo == "sac":
        return SAC("MlpPolicy", env, learning_rate=3e-4, ent_coef="auto", target_entropy=-float(act_dim), **common)
    noise = NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim))
    if algo == "td3":
        return TD3("MlpPolicy", env, learning_rate=1e-3, action_noise=noise, policy_delay=2,
                   target_policy_noise=0.2, target_noise_clip=0.5, **common)
    return DDPG("MlpPolicy", env, learning_rate=1e-3, action_noise=noise, **common)


def sb3_steps_per_s(algo: str, env_id: str, steps: int, warmup: int, n_steps: int = 1, seed: int = 0) -> float:
    """Env steps per second of SB3 ``algo`` over ``steps`` steps after ``warmup`` random steps."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

    from suites import make_env

    torch.set_num_threads(1)
    env = make_env(env_id, seed=seed)
    model = sb3_model(algo, env, n_steps, warmup, seed)
    # a logger with no outputs: SB3's default one creates a dated log folder in the temp directory per run
    model.set_logger(Logger(folder=None, output_formats=[]))
    marks: dict[int, float] = {}

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps in (warmup, warmup + steps):
                marks[self.num_timesteps] = time.perf_counter()
            return True

    model.learn(total_timesteps=warmup + steps, callback=Clock())
    env.close()
    return steps / (marks[warmup + steps] - marks[warmup])


if __name__ == "__main__":
    job = json.loads(sys.argv[1])
    print(json.dumps({"steps_per_s": sb3_steps_per_s(**job)}))
