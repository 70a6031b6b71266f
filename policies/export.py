"""``python -m policies.export RUN_DIR --out policies/NAME`` (also ``quadgait export``): a trained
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
import hashlib
import json
import logging
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.errors import PolicyError, QuadgaitError
from envs.files import write_bytes_atomic
from envs.provenance import write_result
from policies.loader import Policy, load_policy, load_rust_policy

FORMAT = "quadgait-mlp-policy/1"
"""The safetensors metadata's ``format`` (``quadgait::policy::POLICY_FORMAT``)."""
SOURCE_FILES = ("policy.json", "model.zip", "vecnormalize.json", "config.json", "run.json")
"""The policy folder's files copied to ``--out``; also README, evaluation and curve if present."""
OPTIONAL_FILES = ("README.md", "evaluation.json", "learning_curve.csv")
SAMPLE_ROWS = 256
"""Recorded observations kept beside the exported files (32 kB for 32 entries)."""
TOLERANCE = 1e-5
"""Largest logit difference from torch accepted."""


def source_folder(run_dir: Path) -> Path:
    """The policy folder of ``run_dir``: itself, or its ``policy/``."""
    if (run_dir / "policy.json").is_file():
        return run_dir
    if (run_dir / "policy" / "policy.json").is_file():
        return run_dir / "policy"
    raise PolicyError(f"{run_dir} is neither a policy folder nor a run folder with policy/")


def actor(policy: Policy) -> tuple[list[Any], Any, str]:
    """The torch actor of ``policy``: its hidden ``Linear`` layers, the logits layer and the
    activation name (PolicyError for an architecture the Rust runtime does not run)."""
    import torch

    net = policy.model.policy
    modules = list(net.mlp_extractor.policy_net)
    linears = [m for m in modules if isinstance(m, torch.nn.Linear)]
    activations = {type(m) for m in modules if not isinstance(m, torch.nn.Linear)}
    names = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}
    if len(activations) > 1 or not activations <= set(names):
        raise PolicyError(
            f"policy {policy.path}: the actor's activations "
            f"{sorted(a.__name__ for a in activations)} are not one of tanh, relu"
        )
    if len(modules) != 2 * len(linears):
        raise PolicyError(f"policy {policy.path}: the actor is not Linear/activation pairs")
    activation = names[next(iter(activations))] if activations else "tanh"
    return linears, net.action_net, activation


def normaliser(policy: Policy) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
    """(mean, var, epsilon, clip): the policy's, or the identity when it has none."""
    n = len(policy.meta["obs_names"])
    if policy.obs_mean is None or policy.obs_var is None:
        return np.zeros(n), np.ones(n), 0.0, float(np.finfo(np.float32).max)
    return policy.obs_mean, policy.obs_var, policy.epsilon, policy.clip_obs


def config_hash(meta: dict[str, Any]) -> str:
    """sha256 of the training configuration (canonical JSON), or of the metadata without one."""
    config = meta.get("config", meta)
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def metadata(policy: Policy, activation: str, hidden: int) -> dict[str, str]:
    """The string metadata of both exported files."""
    from envs import _core

    meta = policy.meta
    _, _, epsilon, clip = normaliser(policy)
    return {
        "format": FORMAT,
        "observation_layout_version": str(_core.OBSERVATION_LAYOUT_VERSION),
        "obs_names": json.dumps(list(meta["obs_names"])),
        "gaits": json.dumps(list(meta["gaits"])),
        "activation": activation,
        "hidden_layers": str(hidden),
        "epsilon": repr(float(epsilon)),
        "clip_obs": repr(float(clip)),
        "decision_s": repr(float(meta["decision_s"])),
        "profile": str(meta["profile"]),
        "family": str(meta.get("family")),
        "start_gait": str(meta["start_gait"]),
        "config_hash": config_hash(meta),
        "git_commit": str(meta.get("git_commit", "unknown")),
    }


def safetensors_bytes(policy: Policy) -> bytes:
    """The ``NAME.safetensors`` file of ``policy``."""
    from safetensors.numpy import save

    linears, logits, activation = actor(policy)
    mean, var, _, _ = normaliser(policy)
    tensors: dict[str, NDArray[Any]] = {
        "normalizer.mean": np.ascontiguousarray(mean, dtype=np.float64),
        "normalizer.var": np.ascontiguousarray(var, dtype=np.float64),
    }

    def put(prefix: str, layer: Any) -> None:
        tensors[f"{prefix}.weight"] = layer.weight.detach().cpu().numpy().astype(np.float32)
        tensors[f"{prefix}.bias"] = layer.bias.detach().cpu().numpy().astype(np.float32)

    for i, layer in enumerate(linears):
        put(f"actor.hidden.{i}", layer)
    put("actor.logits", logits)
    return bytes(save(tensors, metadata=metadata(policy, activation, len(linears))))


def torch_logits(policy: Policy, obs: NDArray[np.float32]) -> NDArray[np.float32]:
    """The torch actor's raw logits (N, K) for observations ``obs`` (N, n), normalised as SB3
    normalises them."""
    import torch

    net = policy.model.policy
    with torch.no_grad():
        x = torch.as_tensor(policy.normalize(obs), dtype=torch.float32)
        latent = net.mlp_extractor.forward_actor(net.extract_features(x, net.pi_features_extractor))
        out: NDArray[np.float32] = net.action_net(latent).numpy()
    return out


def onnx_bytes(policy: Policy) -> bytes:
    """The ``NAME.onnx`` file of ``policy``: normalisation (float64) → actor → logits, a dynamic
    batch, checked by ``onnx.checker``."""
    import copy

    import onnx
    import torch

    linears, logits, activation = actor(policy)
    mean, var, epsilon, clip = normaliser(policy)
    hidden = copy.deepcopy(policy.model.policy.mlp_extractor.policy_net).cpu().float()
    head = copy.deepcopy(logits).cpu().float()

    class Exported(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float64))
            self.register_buffer("scale", torch.as_tensor(np.sqrt(var + epsilon)))
            self.clip = float(clip)
            self.hidden = hidden
            self.head = head

        def forward(self, obs: Any) -> Any:
            z = ((obs.double() - self.mean) / self.scale).clamp(-self.clip, self.clip)
            return self.head(self.hidden(z.float()))

    module = Exported().eval()
    # The exporter warns about torchvision operators it skips: none are used here.
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    n = len(policy.meta["obs_names"])
    example = torch.zeros((2, n), dtype=torch.float32)
    batch = torch.export.Dim("batch")
    program = torch.onnx.export(
        module,
        (example,),
        input_names=["obs"],
        output_names=["logits"],
        dynamic_shapes={"obs": {0: batch}},
        dynamo=True,
        verbose=False,
    )
    assert program is not None
    model = program.model_proto
    del model.metadata_props[:]
    for key, value in metadata(policy, activation, len(linears)).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model, full_check=True)
    return bytes(model.SerializeToString())


def onnx_logits(data: bytes, obs: NDArray[np.float32]) -> NDArray[np.float32]:
    """Logits of the ONNX graph ``data`` for ``obs``, by ``onnx.reference`` (no runtime)."""
    import onnx
    from onnx.reference import ReferenceEvaluator

    evaluator = ReferenceEvaluator(onnx.load_from_string(data))
    outputs: Any = evaluator.run(None, {"obs": np.asarray(obs, dtype=np.float32)})
    return np.asarray(outputs[0], dtype=np.float32)


def record(
    policy: Policy, rust: Any, count: int, *, profile: str, progress: bool
) -> tuple[NDArray[np.float32], NDArray[np.bool_], int]:
    """``count`` observations and their action masks from training courses of the policy's
    family, the torch policy deciding; and the decisions the Rust runtime made differently."""
    from tqdm import tqdm

    from envs.gait_env import GaitVecEnv, make_config

    family = policy.meta.get("family") or "mixed"
    config = make_config(
        profile, family=family, gaits=policy.gaits, start_gait=policy.start_gait, split="train"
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
    from training.evaluate import evaluate, resolve_arms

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


def npy_bytes(array: NDArray[Any]) -> bytes:
    """``array`` as the bytes of a ``.npy`` file."""
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()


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
    raise SystemExit(main())
