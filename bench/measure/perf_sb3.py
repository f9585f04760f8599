"""SB3 side of ``bench perf``: one Stable-Baselines3 run timed after its random start phase.

Run as its own process (``python -m bench.measure.perf_sb3 '<json job>'``) with one torch thread, like
the overbench side; prints one JSON line ``{"steps_per_s": …, "cores": …}``. Its clock,
:func:`timed_learn`, times SBX's models too (:mod:`bench.measure.perf_sbx`). Hyperparameters are aligned with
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


def timed_learn(model, start: int, steps: int, on_window=None) -> dict:
    """Run ``model.learn`` (SB3's API, so SBX's models too) for ``start + steps`` env steps and time the last
    ``steps``: ``{"steps_per_s", "cores"}`` (``cores``: this process's CPU time ÷ wall time in that window).

    The clock is an SB3 callback after every env step; an update block ends after the step that closes it,
    so the window holds ``steps / train_freq`` blocks. ``on_window(True/False)`` is called when the window
    opens and closes. SB3's default logger (a dated folder per run in the temp directory) is replaced by one
    with no outputs."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    marks: dict[int, tuple[float, float]] = {}

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps in (start, start + steps):
                marks[self.num_timesteps] = (time.perf_counter(), time.process_time())
                if on_window is not None:
                    on_window(self.num_timesteps == start)
            return True

    model.learn(total_timesteps=start + steps, callback=Clock())
    (w0, c0), (w1, c1) = marks[start], marks[start + steps]
    return {"steps_per_s": steps / (w1 - w0), "cores": (c1 - c0) / (w1 - w0)}


def sb3_steps_per_s(algo: str, env_id: str, steps: int, warmup: int, n_steps: int = 1, seed: int = 0) -> dict:
    """``{"steps_per_s", "cores"}`` of SB3 ``algo`` over ``steps`` env steps after ``warmup`` random steps."""
    import torch

    from suites import make_env

    torch.set_num_threads(1)
    env = make_env(env_id, seed=seed)
    model = sb3_model(algo, env, n_steps, warmup, seed)
    try:
        return timed_learn(model, warmup, steps)
    finally:
        env.close()


if __name__ == "__main__":
    print(json.dumps(sb3_steps_per_s(**json.loads(sys.argv[1]))))
