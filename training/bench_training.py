"""Training throughput of a real training config: decisions per second of MaskablePPO on the
config's environments (a mixture's too), against those environments stepped alone with the same
batch and masked random actions, back to back in one run. Their ratio is how much of training
is SB3's own work; the time inside the gradient updates (``MaskablePPO.train``) is measured
apart, so the rest of SB3's share is the rollout's bookkeeping and forward passes.

``python -m training.bench_training [--config configs/selector/mixture.toml] [--decisions
4096] [--set KEY=VALUE …] [--out FILE]`` prints JSON (validation is not timed: it is an
evaluation, as fast as the environment alone).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.provenance import emit_result
from training.train_selector import Trainer, config_dict, load_config

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "selector" / "mixture.toml"


def measure(config: Path, decisions: int, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Both rates and the update time (module docstring)."""
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    cfg = load_config(config, overrides)
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp) / "run")
    env = trainer._make_base()
    rollout = cfg.ppo.n_steps * cfg.num_envs
    rollouts = max(1, round(decisions / rollout))
    steps = rollouts * cfg.ppo.n_steps
    rng = np.random.default_rng(0)
    env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        masks = env.action_masks()
        env.step(np.array([rng.choice(np.flatnonzero(m)) for m in masks]))
    env_s = time.perf_counter() - start
    model = trainer.new_model(VecNormalize(trainer._make_base(), norm_reward=False))
    updates = [0.0]
    train = model.train

    def timed_train() -> None:
        began = time.perf_counter()
        train()
        updates[0] += time.perf_counter() - began

    model.train = timed_train
    start = time.perf_counter()
    model.learn(steps * cfg.num_envs)
    train_s = time.perf_counter() - start
    env_rate = steps * cfg.num_envs / env_s
    train_rate = model.num_timesteps / train_s
    return {
        "config": str(config),
        "torch_threads": torch.get_num_threads(),
        "settings": config_dict(cfg),
        "decisions": steps * cfg.num_envs,
        "env_only_decisions_per_s": env_rate,
        "training_decisions_per_s": train_rate,
        "sb3_share_of_training_time": 1.0 - train_rate / env_rate,
        "update_share_of_training_time": updates[0] / train_s,
        "update_s": updates[0],
        "training_s": train_s,
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m training.bench_training", description=__doc__)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--decisions", type=int, default=4096, help="rounded to whole rollouts")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    return emit_result(measure(args.config, args.decisions, args.set), args.out)


if __name__ == "__main__":
    main()
