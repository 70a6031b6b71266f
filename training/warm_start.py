"""The warm start of the learned selector: behaviour cloning on the hindsight oracle's decisions,
then PPO (``warm_start`` in a training config).

Demonstrations (``python -m training.warm_start --families paper mixed --courses 64 --out
runs/warm_start/hindsight.npz``): on TRAINING courses from :data:`DEMO_OFFSET` on (beyond every
seed's course stream and below the validation courses), the hindsight oracle's best plan per
course (:mod:`training.hindsight`), run again with every decision recorded: the observation
the policy would see, the gait the plan asks for and the action mask. The episodes are
deterministic, so the rerun is the episode the oracle chose. Written atomically as one ``.npz``.

Cloning (:func:`behaviour_clone`): the observation normaliser starts from the demonstrations'
statistics, then the policy's action head is fitted by cross-entropy (masked actions excluded)
for a few epochs; the value head is left to PPO. Where the plan cannot be followed (a masked
gait), the decision is dropped.
"""

from __future__ import annotations

import argparse
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.errors import ConfigError
from envs.files import write_bytes_atomic
from training.arms import plan_arm, resolve

DEMO_OFFSET = 400_000
"""First training-split course index of the demonstrations: past the streams seeds 0–19 draw
(:func:`training.train_selector.course_stream`), below the validation courses (500 000)."""


def collect(
    families: Sequence[str], courses: int, *, offset: int = DEMO_OFFSET, profile: str = "default"
) -> dict[str, NDArray[Any]]:
    """The hindsight oracle's decisions on ``courses`` training courses of each family."""
    from training.evaluate import evaluate

    obs: list[NDArray[np.float32]] = []
    actions: list[int] = []
    masks: list[NDArray[np.bool_]] = []
    fams: list[str] = []
    indices: list[int] = []
    returns: list[float] = []
    for name in families:
        oracle = resolve("hindsight", name)
        best = evaluate(oracle, name, courses, seed_offset=offset, split="train", profile=profile)
        by_plan: dict[str, list[int]] = {}
        for e in best:
            by_plan.setdefault(str(e.plan), []).append(e.index)
            returns.append(e.ret)
        flat = str(oracle.params["flat_gait"])
        for plan, ks in by_plan.items():
            arm = (
                plan_arm(tuple(plan.removeprefix("plan:").split(",")), flat)
                if plan.startswith("plan:")
                else resolve(plan, name)
            )

            def keep(k: int, o: NDArray[np.float32], a: int, m: NDArray[np.bool_]) -> None:
                obs.append(np.array(o, dtype=np.float32))
                actions.append(a)
                masks.append(np.array(m, dtype=bool))
                fams.append(name)  # noqa: B023 (called before the loop moves on)
                indices.append(k)

            evaluate(arm, name, len(ks), split="train", profile=profile, indices=ks, record=keep)
    if not obs:
        raise ConfigError("no demonstrations recorded (no courses?)")
    return {
        "obs": np.stack(obs),
        "actions": np.array(actions, dtype=np.int64),
        "masks": np.stack(masks),
        "family": np.array(fams),
        "index": np.array(indices, dtype=np.int64),
        "oracle_return_mean": np.array(float(np.mean(returns))),
    }


def save(data: dict[str, NDArray[Any]], path: Path) -> None:
    """Writes the demonstrations to ``path`` (``.npz``) atomically."""
    buffer = io.BytesIO()
    arrays: dict[str, Any] = dict(data)
    np.savez_compressed(buffer, **arrays)
    write_bytes_atomic(path, buffer.getvalue())


def load(path: Path, obs_size: int) -> dict[str, NDArray[Any]]:
    """The demonstrations of ``path``, checked against the policy's observation size."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise ConfigError(f"warm start {path} cannot be read: {e}") from None
    missing = {"obs", "actions", "masks"} - set(data)
    if missing:
        raise ConfigError(f"warm start {path} lacks {', '.join(sorted(missing))}")
    if data["obs"].ndim != 2 or data["obs"].shape[1] != obs_size:
        raise ConfigError(
            f"warm start {path} has observations of shape {data['obs'].shape}, the policy "
            f"observes {obs_size} entries (another layout?)"
        )
    if not np.all(np.isfinite(data["obs"])):
        raise ConfigError(f"warm start {path} holds non-finite observations")
    return data


def behaviour_clone(
    model: Any, venv: Any, data: dict[str, NDArray[Any]], *, epochs: int, seed: int = 0
) -> dict[str, float]:
    """Fits ``model``'s policy (an SB3 ``MaskablePPO``) to the demonstrations; ``venv`` (its
    ``VecNormalize``) starts from their observation statistics. Returns the accuracy on them
    before and after and the decisions used."""
    import torch

    allowed = data["masks"][np.arange(len(data["actions"])), data["actions"]]
    obs, actions, masks = data["obs"][allowed], data["actions"][allowed], data["masks"][allowed]
    rms = venv.obs_rms
    rms.mean = obs.mean(axis=0).astype(np.float64)
    rms.var = obs.var(axis=0).astype(np.float64)
    rms.count = float(len(obs))
    x = torch.as_tensor(venv.normalize_obs(obs), dtype=torch.float32)
    y = torch.as_tensor(actions)
    m = torch.as_tensor(masks)
    policy = model.policy

    def accuracy() -> float:
        with torch.no_grad():
            dist = policy.get_distribution(x, action_masks=m.numpy())
            return float((dist.distribution.probs.argmax(dim=1) == y).float().mean())

    before = accuracy()
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(seed)
    batch = 256
    policy.set_training_mode(True)
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        for start in range(0, len(x), batch):
            picks = order[start : start + batch]
            dist = policy.get_distribution(x[picks], action_masks=m[picks].numpy())
            loss = -dist.log_prob(y[picks]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    policy.set_training_mode(False)
    return {"accuracy_before": before, "accuracy_after": accuracy(), "decisions": float(len(x))}


def main(argv: Sequence[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m training.warm_start", description=__doc__)
    parser.add_argument("--families", nargs="+", default=["paper", "mixed"])
    parser.add_argument("--courses", type=int, default=64, help="training courses per family")
    parser.add_argument("--offset", type=int, default=DEMO_OFFSET, help="first course index")
    parser.add_argument("--profile", default="default")
    parser.add_argument("--out", type=Path, required=True, help="the .npz to write")
    args = parser.parse_args(argv)
    if "heldout" in args.families:
        parser.error("the held-out family is never trained on")
    data = collect(args.families, args.courses, offset=args.offset, profile=args.profile)
    save(data, args.out)
    summary = {
        "decisions": len(data["actions"]),
        "trot_share": float(np.mean(data["actions"] == 0)),
        "oracle_return_mean": float(data["oracle_return_mean"]),
    }
    print(f"wrote {args.out}: {json.dumps(summary)}")
    return Path(args.out)


if __name__ == "__main__":
    main()
