"""Training throughput: decisions per second of MaskablePPO on a family's environment, against
the environment stepped alone with the same batch and masked random actions, back to back in
one run. Their ratio is how much of training is SB3's own work (rollout bookkeeping, the
policy's forward passes, the gradient updates) rather than simulation.

``python -m training.bench_training [--family mixed] [--decisions 8192]`` prints JSON.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.gait_env import GaitVecEnv, make_config
from envs.provenance import emit_result
from training.train_selector import GAITS, load_config


def measure(family_name: str, decisions: int, profile: str = "fast") -> dict[str, Any]:
    """Both rates (module docstring)."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import VecNormalize

    cfg = load_config(None, [f'family="{family_name}"', f'profile="{profile}"'])
    env_cfg = make_config(profile, family=family_name, gaits=GAITS, split="train")
    env = GaitVecEnv(cfg.num_envs, env_cfg)
    rng = np.random.default_rng(0)
    steps = max(1, decisions // cfg.num_envs)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        masks = env.action_masks()
        actions = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
        env.step(actions)
    env_s = time.perf_counter() - start
    venv = VecNormalize(GaitVecEnv(cfg.num_envs, env_cfg), norm_reward=False)
    ppo = cfg.ppo
    model = MaskablePPO(
        "MlpPolicy",
        venv,
        learning_rate=ppo.learning_rate,
        n_steps=ppo.n_steps,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        seed=0,
        device="cpu",
        policy_kwargs={"net_arch": list(ppo.net_arch)},
    )
    start = time.perf_counter()
    model.learn(steps * cfg.num_envs)
    train_s = time.perf_counter() - start
    env_rate = steps * cfg.num_envs / env_s
    train_rate = model.num_timesteps / train_s
    return {
        "family": family_name,
        "profile": profile,
        "num_envs": cfg.num_envs,
        "decisions": steps * cfg.num_envs,
        "env_only_decisions_per_s": env_rate,
        "training_decisions_per_s": train_rate,
        "sb3_share_of_training_time": 1.0 - train_rate / env_rate,
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m training.bench_training", description=__doc__)
    parser.add_argument("--family", default="mixed")
    parser.add_argument("--decisions", type=int, default=8192)
    parser.add_argument("--profile", default="fast")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    result = measure(args.family, args.decisions, args.profile)
    return emit_result(result, args.out)


if __name__ == "__main__":
    main()
