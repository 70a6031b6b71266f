"""A trained gait-selection policy as a folder, and how it is loaded and checked.

The folder holds (``python -m training.export`` adds the last two):

- ``policy.json``: ``format`` (:data:`FORMAT`), ``algorithm`` (``MaskablePPO``), ``obs_names``
  (the observation layout, in order), ``gaits`` (the action set, in order), ``decision_s``,
  ``profile``, ``family`` and ``start_gait``;
- ``model.zip``: the SB3 model;
- ``vecnormalize.json`` (optional): the observation normaliser's ``mean``, ``var``,
  ``epsilon`` and ``clip_obs``;
- ``NAME.safetensors``: the actor and normaliser for the Rust runtime
  (``quadgait::policy::MlpPolicy``), loaded by :func:`load_rust_policy`;
- ``NAME.onnx``: the same policy as one ONNX graph, for other tools.

:func:`load_policy` checks every file and raises :class:`~envs.errors.PolicyError` naming what is
wrong; :meth:`Policy.check` refuses an environment whose observation layout or gaits differ from
the policy's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.errors import PolicyError
from envs.files import write_json
from envs.gait_env import GaitEnvConfig, observation_doc

FORMAT = "quadgait-policy/1"
REQUIRED = ("format", "algorithm", "obs_names", "gaits", "decision_s", "profile", "start_gait")


@dataclass
class Policy:
    """A loaded policy: its metadata, model and normaliser."""

    path: Path
    meta: dict[str, Any]
    model: Any
    obs_mean: NDArray[np.float64] | None = None
    obs_var: NDArray[np.float64] | None = None
    epsilon: float = 1e-8
    clip_obs: float = 10.0

    @property
    def gaits(self) -> tuple[str, ...]:
        return tuple(self.meta["gaits"])

    @property
    def start_gait(self) -> str:
        return str(self.meta["start_gait"])

    @property
    def layout_version(self) -> int:
        """The observation layout it was trained on (a policy written before layouts were
        versioned in ``policy.json``: 1)."""
        return int(self.meta.get("observation_layout_version", 1))

    def check(self, config: GaitEnvConfig) -> None:
        """PolicyError unless ``config``'s observation layout, gaits and decision period are
        the policy's."""
        names = observation_doc(config)
        if list(self.meta["obs_names"]) != names:
            raise PolicyError(
                f"policy {self.path} observes {len(self.meta['obs_names'])} values, the "
                f"environment {len(names)} (layouts differ: policy {self.meta['obs_names'][:3]}…, "
                f"environment {names[:3]}…)"
            )
        if self.gaits != tuple(config.gaits):
            raise PolicyError(
                f"policy {self.path} selects among {list(self.gaits)}, the environment among "
                f"{list(config.gaits)}"
            )
        _check_decision_period(self.path, float(self.meta["decision_s"]), config)

    def normalize(self, obs: NDArray[np.float32]) -> NDArray[np.float32]:
        """The observation as the policy was trained on it."""
        if self.obs_mean is None or self.obs_var is None:
            return obs
        z = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def act(self, obs: NDArray[np.float32], masks: NDArray[np.bool_]) -> NDArray[np.int64]:
        """Deterministic actions for a batch of observations under the action masks."""
        if not np.all(np.isfinite(obs)):
            raise PolicyError("observation holds NaN or infinity")
        action, _ = self.model.predict(self.normalize(obs), action_masks=masks, deterministic=True)
        return np.asarray(action, dtype=np.int64).reshape(len(obs))


def _check_decision_period(path: Path, decision_s: float, config: GaitEnvConfig) -> None:
    # Within 5 %: the fast profile decides every 0.24 s (a whole number of 4 ms steps), the
    # default one every 0.25 s, and a policy trained on one is evaluated on the other.
    if not math.isclose(decision_s, config.decision_s, rel_tol=0.05):
        raise PolicyError(
            f"policy {path} decides every {decision_s} s, the environment every "
            f"{config.decision_s} s"
        )


@dataclass
class RustPolicy:
    """An exported policy (``NAME.safetensors``) run by the Rust runtime
    (``envs._core.MlpPolicy``), with :class:`Policy`'s interface."""

    path: Path
    native: Any

    @property
    def meta(self) -> dict[str, str]:
        return dict(self.native.metadata)

    @property
    def gaits(self) -> tuple[str, ...]:
        return tuple(self.native.gaits)

    @property
    def start_gait(self) -> str:
        return str(self.meta["start_gait"])

    @property
    def layout_version(self) -> int:
        """The observation layout it was trained on."""
        return int(self.meta["observation_layout_version"])

    def check(self, config: GaitEnvConfig) -> None:
        """PolicyError unless ``config``'s observation layout (checked in Rust, with its
        version), gaits and decision period are the policy's."""
        self.native.check_layout(list(config.gaits), list(config.strip), config.observation_version)
        _check_decision_period(self.path, float(self.meta["decision_s"]), config)

    def act(self, obs: NDArray[np.float32], masks: NDArray[np.bool_]) -> NDArray[np.int64]:
        """Deterministic actions for a batch of observations under the action masks, decided
        in Rust."""
        actions: NDArray[np.int64] = self.native.decide(
            np.asarray(obs, dtype=np.float64), np.asarray(masks, dtype=bool)
        )
        return actions


def load_rust_policy(path: Path) -> RustPolicy:
    """The exported policy file ``path`` (``NAME.safetensors``), read and checked in Rust
    (PolicyError naming the problem)."""
    from envs import _core

    return RustPolicy(path, _core.MlpPolicy(str(path)))


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise PolicyError(f"policy file missing: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise PolicyError(f"policy file {path} is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise PolicyError(f"policy file {path} must hold a JSON object")
    return data


_LOADED: dict[tuple[object, ...], Policy] = {}
"""Policies loaded, by folder and file versions: resolving an arm and running it read the
model once."""


def _version(folder: Path) -> tuple[object, ...]:
    stats: list[tuple[int, int] | None] = []
    for name in ("policy.json", "model.zip", "vecnormalize.json"):
        try:
            st = (folder / name).stat()
            stats.append((st.st_mtime_ns, st.st_size))
        except OSError:
            stats.append(None)
    return (str(folder.resolve()), *stats)


def load_policy(path: Path) -> Policy:
    """The policy in folder ``path`` (or the folder of ``path/policy.json``), checked; loaded
    once per version of its files."""
    folder = path.parent if path.name == "policy.json" else path
    if not folder.is_dir():
        raise PolicyError(f"no policy folder at {folder}")
    key = _version(folder)
    if key not in _LOADED:
        _LOADED[key] = _load(folder)
    return _LOADED[key]


def _load(folder: Path) -> Policy:
    meta = _read_json(folder / "policy.json")
    missing = [k for k in REQUIRED if k not in meta]
    if missing:
        raise PolicyError(f"policy {folder}/policy.json lacks {', '.join(missing)}")
    if meta["format"] != FORMAT:
        raise PolicyError(f"policy {folder} has format {meta['format']!r}, expected {FORMAT!r}")
    if meta["algorithm"] != "MaskablePPO":
        raise PolicyError(f"policy {folder}: unknown algorithm {meta['algorithm']!r}")
    model_path = folder / "model.zip"
    if not model_path.is_file():
        raise PolicyError(f"policy file missing: {model_path}")
    from sb3_contrib import MaskablePPO

    try:
        model = MaskablePPO.load(model_path, device="cpu")
    except Exception as e:  # SB3 raises anything from zipfile, pickle or torch on a bad file
        raise PolicyError(
            f"policy model {model_path} cannot be loaded: {type(e).__name__}: {e}"
        ) from None
    n_obs = int(np.prod(model.observation_space.shape or (0,)))
    n_actions = int(getattr(model.action_space, "n", 0))
    if n_obs != len(meta["obs_names"]):
        raise PolicyError(
            f"policy {folder}: the model observes {n_obs} values, policy.json names "
            f"{len(meta['obs_names'])}"
        )
    if n_actions != len(meta["gaits"]):
        raise PolicyError(
            f"policy {folder}: the model has {n_actions} actions, policy.json names "
            f"{len(meta['gaits'])} gaits"
        )
    policy = Policy(folder, meta, model)
    norm = folder / "vecnormalize.json"
    if norm.exists():
        stats = _read_json(norm)
        try:
            policy.obs_mean = np.asarray(stats["mean"], dtype=np.float64)
            policy.obs_var = np.asarray(stats["var"], dtype=np.float64)
            policy.epsilon = float(stats["epsilon"])
            policy.clip_obs = float(stats["clip_obs"])
        except (KeyError, TypeError, ValueError) as e:
            raise PolicyError(f"normaliser {norm} is malformed: {e}") from None
        if policy.obs_mean.shape != (n_obs,) or policy.obs_var.shape != (n_obs,):
            raise PolicyError(f"normaliser {norm} has the wrong size for {n_obs} observations")
    return policy


def save_policy(
    model: Any,
    config: GaitEnvConfig,
    folder: Path,
    *,
    profile: str,
    normalizer: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Writes ``model`` (an SB3 ``MaskablePPO``) and its metadata for ``config`` into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    model.save(folder / "model.zip")
    meta = {
        "format": FORMAT,
        "algorithm": "MaskablePPO",
        "obs_names": observation_doc(config),
        "gaits": list(config.gaits),
        "observation_layout_version": config.observation_version,
        "decision_s": config.decision_s,
        "profile": profile,
        "family": config.family,
        "start_gait": config.start_gait,
        **(extra or {}),
    }
    write_json(folder / "policy.json", meta)
    if normalizer is not None:
        write_json(folder / "vecnormalize.json", normalizer)
    return folder
