"""The policy's file formats: a trained selector as the bytes the Rust runtime loads
(safetensors: the actor's weights, the ``VecNormalize`` statistics and the metadata in
``__metadata__``, as ``core/quadgait/src/policy.rs`` documents) and as one ONNX graph
(normalisation in float64, as SB3 → actor → ``logits``), with torch's and the graph's logits for
a check. ``python -m training.export`` (``quadgait export``) writes them and checks them against
torch."""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.errors import PolicyError
from policies.loader import Policy

FORMAT = "quadgait-mlp-policy/1"
"""The safetensors metadata's ``format`` (``quadgait::policy::POLICY_FORMAT``)."""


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

    meta = policy.meta
    _, _, epsilon, clip = normaliser(policy)
    return {
        "format": FORMAT,
        "observation_layout_version": str(policy.layout_version),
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


def npy_bytes(array: NDArray[Any]) -> bytes:
    """``array`` as the bytes of a ``.npy`` file."""
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    return buffer.getvalue()
