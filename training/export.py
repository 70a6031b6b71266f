"""``python -m training.export RUN_DIR --out policies/NAME`` (also ``quadgait export``): a trained
selector as files the Rust runtime and other tools load, checked against torch.

``RUN_DIR`` is a training run folder (its ``policy/``) or a policy folder (``policy.json``,
``model.zip``, ``vecnormalize.json``). Into ``--out`` (a policy folder; the source's files are
copied there when it is another folder) go:

- ``NAME.safetensors``: the actor's weights and the ``VecNormalize`` statistics, with the
  metadata in ``__metadata__`` (``core/quadgait/src/policy.rs`` documents the layout), what
  ``quadgait::policy::MlpPolicy`` loads;
- ``NAME.onnx``: the same policy as one ONNX graph, normalisation (in float64, as SB3) → actor →
  ``logits``, input ``obs`` [batch, n] float32, output ``logits`` [batch, K], with the same
  metadata in ``metadata_props``, checked by ``onnx.checker``;
- ``NAME.sample_obs.npy`` and ``NAME.sample_logits.npy``: the first :data:`SAMPLE_ROWS` recorded
  observations and torch's logits for them, which the Rust tests and the example
  ``policy_decide`` check the Rust runtime against without Python;
- ``export.json``: the parity check. Observations recorded from episodes of the policy's family
  (training courses, the fast profile, ``--check-observations`` of them; the policy deciding)
  go through torch, the Rust runtime and the ONNX graph (``onnx.reference``): the largest logit
  difference of each against torch, and how many decisions differ (under the action masks;
  target 0). Then ``--parity-episodes`` evaluation courses (default profile) are run twice, once
  decided by torch and once by the Rust runtime: every episode's outcome, switch trace and
  return must be the same.

A check that fails (logits beyond ``--tolerance`` or any decision differing) exits with status 2
after writing ``export.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.errors import QuadgaitError
from envs.files import write_bytes_atomic
from envs.provenance import write_result
from policies.export import (
    npy_bytes,
    onnx_bytes,
    onnx_logits,
    safetensors_bytes,
    source_folder,
    torch_logits,
)
from policies.loader import Policy, load_policy, load_rust_policy
from training.evaluate import evaluate, resolve_arms

SOURCE_FILES = ("policy.json", "model.zip", "vecnormalize.json", "config.json", "run.json")
"""The policy folder's files copied to ``--out``; also README, evaluation and curve if present."""
OPTIONAL_FILES = ("README.md", "evaluation.json", "learning_curve.csv")
SAMPLE_ROWS = 256
"""Recorded observations kept beside the exported files (32 kB for 32 entries)."""
TOLERANCE = 1e-5
"""Largest logit difference from torch accepted."""


def record(
    policy: Policy, rust: Any, count: int, *, profile: str, progress: bool
) -> tuple[NDArray[np.float32], NDArray[np.bool_], int]:
    """``count`` observations and their action masks from training courses of the policy's
    family, the torch policy deciding; and the decisions the Rust runtime made differently."""
    from tqdm import tqdm

    from envs.gait_env import GaitVecEnv, make_config

    family = policy.meta.get("family") or "mixed"
    config = make_config(
        profile,
        family=family,
        gaits=policy.gaits,
        start_gait=policy.start_gait,
        split="train",
        observation_version=policy.layout_version,
    )
    env = GaitVecEnv(min(16, count), config, seed=0)
    observations: list[NDArray[np.float32]] = []
    masks_seen: list[NDArray[np.bool_]] = []
    differ = 0
    obs = np.asarray(env.reset(), dtype=np.float32)
    with tqdm(total=count, desc="recording observations", unit="obs", disable=not progress) as bar:
        while sum(len(o) for o in observations) < count:
            masks = env.action_masks()
            actions = policy.act(obs, masks)
            differ += int(np.sum(rust.act(obs, masks) != actions))
            observations.append(obs.copy())
            masks_seen.append(masks)
            bar.update(len(obs))
            step_obs, _, _, _ = env.step(actions)
            obs = np.asarray(step_obs, dtype=np.float32)
    env.close()
    return (
        np.concatenate(observations)[:count],
        np.concatenate(masks_seen)[:count],
        differ,
    )


def episode_parity(
    folder: Path, rust_file: Path, episodes: int, *, progress: bool
) -> dict[str, Any]:
    """The same evaluation courses decided by torch and by the Rust runtime: how many episodes'
    outcome, time, return, switches or switch trace differ (target 0)."""
    policy = load_policy(folder)
    family = policy.meta.get("family") or "mixed"
    runs = {}
    for spec in (str(folder), str(rust_file)):
        arms, act = resolve_arms(spec, [family], "default")
        runs[spec] = evaluate(
            arms[family], family, episodes, profile="default", policy=act, progress=progress
        )
    a, b = runs[str(folder)], runs[str(rust_file)]
    differ = [x.index for x, y in zip(a, b, strict=True) if x.record() != y.record()]
    return {
        "family": family,
        "profile": "default",
        "episodes": episodes,
        "episodes_differing": len(differ),
        "differing_indices": differ,
        "success_torch": float(np.mean([e.success for e in a])),
        "success_rust": float(np.mean([e.success for e in b])),
    }


def export(
    run_dir: Path,
    out: Path,
    *,
    check_observations: int = 10_000,
    parity_episodes: int = 20,
    tolerance: float = TOLERANCE,
    progress: bool = True,
) -> dict[str, Any]:
    """Writes ``out/NAME.safetensors``, ``out/NAME.onnx`` and ``out/export.json`` (module
    docstring); returns the check's record."""
    source = source_folder(run_dir)
    policy = load_policy(source)
    out.mkdir(parents=True, exist_ok=True)
    if source.resolve() != out.resolve():
        for name in SOURCE_FILES + OPTIONAL_FILES:
            if (source / name).is_file():
                shutil.copy2(source / name, out / name)
        policy = load_policy(out)
    name = out.name
    st_path, onnx_path = out / f"{name}.safetensors", out / f"{name}.onnx"
    write_bytes_atomic(st_path, safetensors_bytes(policy))
    graph = onnx_bytes(policy)
    write_bytes_atomic(onnx_path, graph)
    rust = load_rust_policy(st_path)

    started = time.perf_counter()
    obs, masks, decisions_differing = record(
        policy, rust, check_observations, profile="fast", progress=progress
    )
    reference = torch_logits(policy, obs)
    for suffix, rows in (("sample_obs", obs), ("sample_logits", reference)):
        write_bytes_atomic(out / f"{name}.{suffix}.npy", npy_bytes(rows[:SAMPLE_ROWS]))
    rust_logits = rust.native.logits(obs.astype(np.float64))
    graph_logits = onnx_logits(graph, obs)
    masked = np.where(masks, reference, -np.inf)
    onnx_masked = np.where(masks, graph_logits, -np.inf)
    result: dict[str, Any] = {
        "safetensors": st_path.name,
        "onnx": onnx_path.name,
        "observations": len(obs),
        "recorded_on": {"family": policy.meta.get("family"), "profile": "fast", "split": "train"},
        "tolerance": tolerance,
        "max_abs_logit_diff_rust": float(np.max(np.abs(rust_logits - reference))),
        "max_abs_logit_diff_onnx": float(np.max(np.abs(graph_logits - reference))),
        "decisions_differing_rust": decisions_differing,
        "decisions_differing_onnx": int(
            np.sum(np.argmax(onnx_masked, axis=1) != np.argmax(masked, axis=1))
        ),
        "check_s": 0.0,
    }
    if parity_episodes > 0:
        result["episode_parity"] = episode_parity(out, st_path, parity_episodes, progress=progress)
    result["check_s"] = time.perf_counter() - started
    result["passed"] = (
        result["max_abs_logit_diff_rust"] <= tolerance
        and result["max_abs_logit_diff_onnx"] <= tolerance
        and result["decisions_differing_rust"] == 0
        and result["decisions_differing_onnx"] == 0
        and result.get("episode_parity", {}).get("episodes_differing", 0) == 0
    )
    write_result(out / "export.json", result)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="quadgait export", description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path, help="a training run folder or a policy folder")
    parser.add_argument("--out", type=Path, required=True, help="the policy folder to write")
    parser.add_argument("--check-observations", type=int, default=10_000)
    parser.add_argument("--parity-episodes", type=int, default=20)
    parser.add_argument("--tolerance", type=float, default=TOLERANCE)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.check_observations < 1 or args.parity_episodes < 0:
        print("error: --check-observations must be ≥ 1, --parity-episodes ≥ 0", file=sys.stderr)
        return 2
    try:
        result = export(
            args.run_dir,
            args.out,
            check_observations=args.check_observations,
            parity_episodes=args.parity_episodes,
            tolerance=args.tolerance,
            progress=not args.no_progress,
        )
    except QuadgaitError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0 if result["passed"] else 2


if __name__ == "__main__":
    sys.exit(main())
