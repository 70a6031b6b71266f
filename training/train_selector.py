"""Trains the learned gait selector: ``sb3_contrib.MaskablePPO`` on the batched gait-selection
environment of one benchmark family or a mixture of them (``family = "paper+mixed"``: the
environments split evenly, each part on its family's courses, reward and controller,
:mod:`envs.mixture_env`), with the scheduler's action masks and a running observation
normaliser (``VecNormalize``).

``quadgait train --config configs/selector/NAME.toml [--seed S] [--set KEY=VALUE …]
[--resume] --out RUN_DIR`` (also ``python -m training.train_selector``). With ``--seeds S1 S2 …``
each seed is a run folder ``RUN_DIR/seed-S`` and a trial of :mod:`envs.executor`: one after the
other here, or one Ray task per seed with ``--ray`` / ``--ray-address`` (each task asks for
``--task-cpus`` CPUs, and its torch and Rust threads are limited to them).

One TOML file holds every setting (:class:`TrainConfig`; an unknown field or a value out of
range is a ``ConfigError`` naming it); ``--seed`` and ``--set section.key=value`` override
fields. The run folder gets:

- ``config.json``: the settings as run (file plus overrides), and ``run.json``: the git commit,
  the observation layout (names, in order), the gaits, the decision period and the profile;
- ``checkpoint/``: ``model.zip``, ``vecnormalize.pkl`` and ``state.json`` (decisions done), each
  written to a temporary name and renamed, every ``checkpoint_every`` decisions; ``--resume``
  continues from it (the config and commit must match the folder's);
- ``learning_curve.csv``: per rollout, decisions, mean return of the episodes finished in it,
  their success rate, and the validation mean return when one ran;
- ``warm_start.json``: with ``warm_start``, the cloning's accuracy on the demonstrations
  before and after;
- ``best/`` and ``policy/``: the policy (``policies.loader`` format, normaliser included) with
  the best validation return and the final one; ``tb/``: TensorBoard logs when TensorBoard is
  installed (``tensorboard --logdir RUN_DIR``).

Validation runs on each family's TRAINING split from course index :data:`VALIDATION_OFFSET` on
(courses training never reaches): evaluation seeds choose nothing. Its score is the mean over
the families of each one's mean return; ``patience`` stops a run once that many validations in a
row found no new best (the plateau). Each seed trains on its own course stream
(:func:`course_stream`).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import shutil
import tempfile
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from envs.errors import ConfigError
from envs.families import family
from envs.files import write_json
from envs.gait_env import GaitVecEnv, check_mpc_backend, make_config, observation_doc
from envs.profiles import PROFILES
from envs.provenance import COMPARED, git_commit, versions, write_result

VALIDATION_OFFSET = 500_000
"""Training-split course indices from here on validate; training starts at 0 and never gets
this far."""
GAITS: tuple[str, ...] = ("trot", "bound")
COURSE_STREAM_STRIDE = 20_000
"""Training courses per seed's stream: seed ``s`` trains on course indices from
:func:`course_stream` on (a run of a million decisions draws under 20 000 courses)."""
ENV_FIELDS: tuple[str, ...] = ("min_dwell_s", "w_switch")
"""``GaitEnvConfig`` fields a config's ``[env]`` table may set for training (the switch
semantics and the switch's price; the controller and the rest are the family's)."""


def course_stream(seed: int) -> int:
    """The first training course index of seed ``seed``: seeds 0–24 get disjoint streams below
    :data:`VALIDATION_OFFSET` (seed 25 shares seed 0's)."""
    return (seed % (VALIDATION_OFFSET // COURSE_STREAM_STRIDE)) * COURSE_STREAM_STRIDE


@dataclass(frozen=True)
class PpoConfig:
    """MaskablePPO's hyper-parameters (SB3's names)."""

    learning_rate: float = 3e-4
    n_steps: int = 64
    """Decisions per environment per rollout."""
    batch_size: int = 256
    n_epochs: int = 5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    net_arch: tuple[int, ...] = (64, 64)


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a training run (the TOML file's fields)."""

    family: str = "mixed"
    """A benchmark family, or several joined by ``+`` (a mixture: ``paper+mixed``)."""
    profile: str = "fast"
    """The simulation profile trained on; evaluation runs the default one."""
    mpc_backend: str = "condensed"
    """The MPC's QP solver while training (``condensed``: the fast one, within 0.2 N of
    clarabel's forces); validation and evaluation run clarabel."""
    num_envs: int = 16
    budget_decisions: int = 200_000
    checkpoint_every: int = 20_000
    validate_every: int = 10_000
    validate_episodes: int = 64
    """Validation courses per family."""
    patience: int = 0
    """Validations in a row without a new best after which the run stops (0: to the budget)."""
    seed: int = 0
    normalize_reward: bool = False
    env: dict[str, float] = field(default_factory=dict)
    """Training environment overrides (:data:`ENV_FIELDS`), e.g. ``{min_dwell_s = 0.5}``."""
    warm_start: str = ""
    """Demonstrations (``.npz`` of :mod:`training.warm_start`) the policy is cloned from before
    PPO starts; empty: none."""
    warm_start_epochs: int = 20
    torch_threads: int = 1
    """torch's intra-op threads for the policy's passes and updates (0: torch's default, one per
    core). One: the policy is a 64 × 64 MLP, and a second torch thread competes with the physics
    for the cores; on 2 cores the v2 recipe trained at 178 decisions/s with one, 109 with two
    (``python -m training.bench_training --set torch_threads=1`` against ``=0``, one run each).
    A setting of speed, not of the result: a run may resume under another."""
    ppo: PpoConfig = field(default_factory=PpoConfig)

    @property
    def families(self) -> tuple[str, ...]:
        """The families trained on (one, or a mixture's)."""
        return tuple(self.family.split("+"))

    def __post_init__(self) -> None:
        for name in self.families:
            family(name)
            if name == "heldout":
                raise ConfigError("the held-out family is never trained on")
        if len(set(self.families)) != len(self.families):
            raise ConfigError(f"family lists a family twice: {self.family!r}")
        if len(self.families) > self.num_envs:
            raise ConfigError(f"num_envs must be at least one per family, got {self.num_envs}")
        for key, value in self.env.items():
            if key not in ENV_FIELDS:
                raise ConfigError(f"env.{key} cannot be set (settable: {', '.join(ENV_FIELDS)})")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"env.{key} must be a number, got {value!r}")
        if self.profile not in PROFILES:
            raise ConfigError(f"profile must be one of {', '.join(PROFILES)}, got {self.profile!r}")
        check_mpc_backend(self.mpc_backend)
        checks = {
            "num_envs": (self.num_envs, 1, 1024),
            "budget_decisions": (self.budget_decisions, 1, 10**9),
            "checkpoint_every": (self.checkpoint_every, 1, 10**9),
            "validate_every": (self.validate_every, 1, 10**9),
            "validate_episodes": (self.validate_episodes, 1, 10_000),
            "patience": (self.patience, 0, 10**6),
            "warm_start_epochs": (self.warm_start_epochs, 0, 10_000),
            "torch_threads": (self.torch_threads, 0, 1024),
            "seed": (self.seed, 0, 2**31 - 1),
            "ppo.n_steps": (self.ppo.n_steps, 2, 100_000),
            "ppo.batch_size": (self.ppo.batch_size, 2, 10**7),
            "ppo.n_epochs": (self.ppo.n_epochs, 1, 1000),
        }
        for name, (count, lo, hi) in checks.items():
            if not (isinstance(count, int) and lo <= count <= hi):
                raise ConfigError(f"{name} must be an integer in [{lo}, {hi}], got {count!r}")
        unit: dict[str, tuple[float, float, float]] = {
            "ppo.learning_rate": (self.ppo.learning_rate, 0.0, 1.0),
            "ppo.gamma": (self.ppo.gamma, 0.0, 1.0),
            "ppo.gae_lambda": (self.ppo.gae_lambda, 0.0, 1.0),
            "ppo.clip_range": (self.ppo.clip_range, 0.0, 1.0),
            "ppo.ent_coef": (self.ppo.ent_coef, 0.0, 1.0),
            "ppo.vf_coef": (self.ppo.vf_coef, 0.0, 10.0),
        }
        for name, (value, low, high) in unit.items():
            if not (isinstance(value, (int, float)) and low <= value <= high and value == value):
                raise ConfigError(f"{name} must be a number in [{low}, {high}], got {value!r}")
        if not self.ppo.net_arch or any(not (1 <= w <= 4096) for w in self.ppo.net_arch):
            raise ConfigError(
                f"ppo.net_arch must be 1–4096 units per layer, got {self.ppo.net_arch}"
            )


def _build(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(f"unknown config field {prefix}{unknown[0]} (fields: {', '.join(names)})")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key == "ppo":
            if not isinstance(value, dict):
                raise ConfigError("ppo must be a table")
            kwargs[key] = _build(PpoConfig, value, "ppo.")
        elif key == "env":
            if not isinstance(value, dict):
                raise ConfigError("env must be a table")
            kwargs[key] = dict(value)
        elif key == "net_arch":
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as e:
        raise ConfigError(f"bad config: {e}") from None


def load_config(
    path: Path | None, overrides: Sequence[str] = (), seed: int | None = None
) -> TrainConfig:
    """The config of ``path`` (None: the defaults) with ``overrides`` (``key=value``,
    ``ppo.key=value``; values parsed as TOML) and ``seed``."""
    data: dict[str, Any] = {}
    if path is not None and path.suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ConfigError(f"config {path} cannot be read: {e}") from None
    elif path is not None:
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"no config file {path}") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config {path} is not valid TOML: {e}") from None
    for item in overrides:
        key, eq, text = item.partition("=")
        if not eq:
            raise ConfigError(f"--set takes KEY=VALUE, got {item!r}")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        section, _, leaf = key.strip().rpartition(".")
        target = data.setdefault(section, {}) if section else data
        target[leaf] = value
    if seed is not None:
        data["seed"] = seed
    config: TrainConfig = _build(TrainConfig, data)
    return config


def config_dict(config: TrainConfig) -> dict[str, Any]:
    """The config as JSON-ready data."""
    d = dataclasses.asdict(config)
    d["ppo"]["net_arch"] = list(config.ppo.net_arch)
    return d


def _atomic_dir_write(target: Path, write: Any) -> None:
    """Calls ``write(tmp_dir)`` then renames the folder over ``target``."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
    os.chmod(tmp, 0o755)  # mkdtemp's 0700 would hide the run from the user's group
    try:
        write(tmp)
        old = target.with_name(f".{target.name}.old")
        if target.exists():
            os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def normalizer_stats(venv: Any) -> dict[str, Any]:
    """The VecNormalize observation statistics in the policy folder's format."""
    return {
        "mean": venv.obs_rms.mean.tolist(),
        "var": venv.obs_rms.var.tolist(),
        "epsilon": float(venv.epsilon),
        "clip_obs": float(venv.clip_obs),
    }


class Trainer:
    """One training run in ``out`` (module docstring)."""

    def __init__(
        self, config: TrainConfig, out: Path, *, resume: bool = False, accept_commit: bool = False
    ) -> None:
        self.config = config
        self.accept_commit = accept_commit
        self.out = out
        self.env_configs = {
            name: make_config(
                config.profile,
                family=name,
                gaits=GAITS,
                split="train",
                mpc_backend=config.mpc_backend,
                **config.env,
            )
            for name in config.families
        }
        self.env_config = self.env_configs[config.families[0]]
        """The first family's: what the saved policy records (every part has its layout)."""
        self.meta = {
            "git_commit": git_commit(),
            "obs_names": observation_doc(self.env_config),
            "gaits": list(GAITS),
            "decision_s": self.env_config.decision_s,
            "profile": config.profile,
            "family": config.family,
        }
        self._check_folder(resume)

    def _check_folder(self, resume: bool) -> None:
        cfg_path = self.out / "config.json"
        if resume:
            if not cfg_path.exists():
                raise ConfigError(f"--resume: {self.out} holds no run (no config.json)")
            old = json.loads(cfg_path.read_text())
            new = config_dict(self.config)
            # The budget may grow (a resumed run can be extended); threads change no result.
            for key in ("budget_decisions", "torch_threads"):
                old.pop(key, None)
                new.pop(key, None)
            if old != new:
                diff = sorted(k for k in old if old.get(k) != new.get(k))
                raise ConfigError(
                    f"--resume: {self.out} was run with another config (differs in "
                    f"{', '.join(diff) or 'fields'})"
                )
            run = json.loads((self.out / "run.json").read_text())
            if run["obs_names"] != self.meta["obs_names"] or run["gaits"] != self.meta["gaits"]:
                raise ConfigError(f"--resume: {self.out} has another observation layout or gaits")
            commit = str(self.meta["git_commit"])
            if str(run["git_commit"]).split("+")[0] != commit.split("+")[0]:
                if not self.accept_commit:
                    raise ConfigError(
                        f"--resume: {self.out} was run at commit {run['git_commit']}, this "
                        f"checkout is {commit} (--accept-commit resumes it anyway, recording both)"
                    )
                # Recorded, so a result trained across code changes says so.
                run.setdefault("resumed_at_commits", []).append(commit)
                write_json(self.out / "run.json", run)
            now = versions()
            if any(run.get("versions", {}).get(k) != now[k] for k in COMPARED):
                # Recorded too: a run resumed under other library versions says so.
                run.setdefault("resumed_with_versions", []).append(now)
                write_json(self.out / "run.json", run)
            state = self.out / "checkpoint" / "state.json"
            if not state.exists():
                raise ConfigError(f"--resume: {self.out} has no checkpoint yet")
            try:
                json.loads(state.read_text())
            except json.JSONDecodeError as e:
                raise ConfigError(f"--resume: checkpoint state {state} is corrupt: {e}") from None
        elif self.out.exists() and any(self.out.iterdir()):
            raise ConfigError(f"{self.out} is not empty: use --resume or another --out")

    def _make_base(self, next_courses: Sequence[int] | None = None) -> Any:
        """The training environments: each family's part on its course stream, from
        ``next_courses`` (a checkpoint's) or the seed's stream start."""
        from envs.mixture_env import MixtureVecEnv, split_envs

        names = self.config.families
        start = course_stream(self.config.seed)
        nexts = list(next_courses) if next_courses is not None else [start] * len(names)
        if len(nexts) != len(names):
            raise ConfigError(
                f"checkpoint has {len(nexts)} course streams, the config {len(names)} families"
            )
        sizes = split_envs(self.config.num_envs, len(names))
        parts = [
            GaitVecEnv(n, self.env_configs[name], seed=k)
            for name, n, k in zip(names, sizes, nexts, strict=True)
        ]
        return parts[0] if len(parts) == 1 else MixtureVecEnv(parts)

    def _make_env(self) -> Any:
        from stable_baselines3.common.vec_env import VecNormalize

        env = self._make_base()
        return VecNormalize(
            env,
            norm_obs=True,
            norm_reward=self.config.normalize_reward,
            gamma=self.config.ppo.gamma,
        )

    def run(self) -> Path:
        """Trains to the budget; returns the final policy folder."""
        import torch
        from sb3_contrib import MaskablePPO
        from stable_baselines3.common.vec_env import VecNormalize

        cfg = self.config
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        self.out.mkdir(parents=True, exist_ok=True)
        ckpt = self.out / "checkpoint"
        done = 0
        if (ckpt / "state.json").exists():
            state = json.loads((ckpt / "state.json").read_text())
            done = int(state["decisions"])
            nexts = state["next_course"]
            base = self._make_base(nexts if isinstance(nexts, list) else [int(nexts)])
            self.flat = int(state.get("validations_without_best", 0))
            try:
                venv = VecNormalize.load(str(ckpt / "vecnormalize.pkl"), base)
                model = MaskablePPO.load(ckpt / "model.zip", env=venv, device="cpu")
            except Exception as e:  # zipfile, pickle, torch: anything on a corrupt file
                raise ConfigError(
                    f"checkpoint in {ckpt} cannot be loaded: {type(e).__name__}: {e}"
                ) from None
            best = state.get("best_validation")
            self.best = -np.inf if best is None else float(best)
        else:
            write_json(self.out / "config.json", config_dict(cfg))
            write_result(self.out / "run.json", self.meta)
            venv = self._make_env()
            tb = None
            try:
                import tensorboard  # noqa: F401

                tb = str(self.out / "tb")
            except ImportError:
                pass
            model = self.new_model(venv, tensorboard_log=tb)
            self.best = -np.inf
            self.flat = 0
            if cfg.warm_start:
                from training import warm_start

                data = warm_start.load(Path(cfg.warm_start), self.env_config.obs_size)
                stats = warm_start.behaviour_clone(
                    model, venv, data, epochs=cfg.warm_start_epochs, seed=cfg.seed
                )
                write_json(self.out / "warm_start.json", {"path": cfg.warm_start, **stats})
        self.curve = self.out / "learning_curve.csv"
        callback = _Callback(self, done)
        remaining = cfg.budget_decisions - done
        final = self.out / "policy"
        if cfg.patience and self.flat >= cfg.patience:
            # It stopped at its plateau before: a resume (``make train-selector`` again) must not
            # train past it (its checkpoint and policies stay as they are).
            print(f"{self.out} stopped at its plateau ({done} decisions): nothing to resume")
            if not (final / "policy.json").exists():
                self.save_policy(model, venv, final)
            return final
        if remaining > 0:
            model.learn(
                remaining,
                callback=callback,
                reset_num_timesteps=done == 0,
                progress_bar=_has_progress_bar(),
                tb_log_name="ppo",
            )
        self.checkpoint(model, venv, model.num_timesteps)
        self.save_policy(model, venv, final)
        return final

    def new_model(self, venv: Any, tensorboard_log: str | None = None) -> Any:
        """A fresh ``MaskablePPO`` on ``venv`` with the config's hyper-parameters and seed."""
        from sb3_contrib import MaskablePPO

        ppo = dataclasses.asdict(self.config.ppo)
        arch = list(ppo.pop("net_arch"))
        return MaskablePPO(
            "MlpPolicy",
            venv,
            seed=self.config.seed,
            device="cpu",
            tensorboard_log=tensorboard_log,
            policy_kwargs={"net_arch": arch},
            verbose=0,
            **ppo,
        )

    def save_policy(self, model: Any, venv: Any, folder: Path) -> None:
        from policies.loader import save_policy

        def write(tmp: Path) -> None:
            save_policy(
                model,
                self.env_config,
                tmp,
                profile=self.config.profile,
                normalizer=normalizer_stats(venv),
                extra={"git_commit": self.meta["git_commit"], "config": config_dict(self.config)},
            )

        _atomic_dir_write(folder, write)

    def checkpoint(self, model: Any, venv: Any, decisions: int) -> None:
        base = venv.venv
        nexts = base.next_courses if hasattr(base, "next_courses") else [int(base._next_index)]

        def write(tmp: Path) -> None:
            model.save(tmp / "model.zip")
            venv.save(str(tmp / "vecnormalize.pkl"))
            state = {
                "decisions": int(decisions),
                "next_course": nexts,
                "best_validation": self.best if np.isfinite(self.best) else None,
                "validations_without_best": self.flat,
                "time": time.time(),
            }
            (tmp / "state.json").write_text(json.dumps(state) + "\n")

        _atomic_dir_write(self.out / "checkpoint", write)

    def validate(self, model: Any, venv: Any) -> dict[str, float]:
        """Per family, the mean return over its validation courses (deterministic policy)."""
        from training.arms import Arm
        from training.evaluate import evaluate

        policy_obs = venv.normalize_obs

        def act(obs: Any, masks: Any) -> Any:
            action, _ = model.predict(policy_obs(obs), action_masks=masks, deterministic=True)
            return np.asarray(action, dtype=np.int64)

        # Scored on the benchmark's reward (no training switch price), with the run's dwell.
        semantics = {k: v for k, v in self.config.env.items() if k != "w_switch"}
        start = self.env_config.start_gait
        scores = {}
        for name in self.config.families:
            eps = evaluate(
                Arm("validation", "policy", env_overrides=semantics, start_gait=start),
                name,
                self.config.validate_episodes,
                seed_offset=VALIDATION_OFFSET,
                profile=self.config.profile,
                split="train",
                num_envs=min(self.config.num_envs, self.config.validate_episodes),
                progress=False,
                policy=act,
            )
            scores[name] = float(np.mean([e.ret for e in eps]))
        return scores


def _has_progress_bar() -> bool:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        return False
    return True


def _callback_base() -> type:
    from stable_baselines3.common.callbacks import BaseCallback

    return BaseCallback


class _Callback(_callback_base()):  # type: ignore[misc]
    """Learning curve, checkpoints and validation at rollout ends."""

    def __init__(self, trainer: Trainer, start: int) -> None:
        super().__init__()
        self.trainer = trainer
        self.last_ckpt = start
        self.last_val = start
        self.returns: list[float] = []
        self.successes: list[bool] = []
        self.stop = False

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self.returns.append(float(info["episode"]["r"]))
                self.successes.append(bool(info.get("reached_goal", False)))
        return not self.stop

    def _on_training_start(self) -> None:
        # The starting policy is validated too: a warm start's cloned policy may be the best
        # checkpoint, and PPO's first updates must beat it to replace it.
        if self.last_val == 0 and not self.trainer.curve.exists():
            self._record(0, self._validate(0))

    def _validate(self, n: int) -> float:
        """Validates the policy now; keeps it in ``best/`` if it is the best yet."""
        t = self.trainer
        self.last_val = n
        scores = t.validate(self.model, self.model.get_env())
        val = float(np.mean(list(scores.values())))
        if val > t.best:
            t.best, t.flat = val, 0
            t.save_policy(self.model, self.model.get_env(), t.out / "best")
        else:
            t.flat += 1
        self.logger.record("validation/return_mean", val)
        for name, score in scores.items():
            self.logger.record(f"validation/{name}", score)
        if t.config.patience and t.flat >= t.config.patience:
            self.stop = True  # the plateau: _on_step ends the run at the next step
        return val

    def _on_rollout_end(self) -> None:
        t = self.trainer
        n = int(self.model.num_timesteps)
        val = None
        if n - self.last_val >= t.config.validate_every:
            val = self._validate(n)
        self._record(n, val)
        if n - self.last_ckpt >= t.config.checkpoint_every:
            self.last_ckpt = n
            t.checkpoint(self.model, self.model.get_env(), n)

    def _record(self, n: int, val: float | None) -> None:
        """One row of the learning curve: the episodes since the last row, the validation."""
        t = self.trainer
        new = not t.curve.exists()
        with t.curve.open("a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(
                    [
                        "decisions",
                        "episodes",
                        "return_mean",
                        "success_rate",
                        "validation_return_mean",
                    ]
                )
            w.writerow(
                [
                    n,
                    len(self.returns),
                    f"{np.mean(self.returns):.4f}" if self.returns else "",
                    f"{np.mean(self.successes):.4f}" if self.successes else "",
                    "" if val is None else f"{val:.4f}",
                ]
            )
        self.returns, self.successes = [], []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=None, help="TOML file of settings")
    parser.add_argument("--seed", type=int, default=None, help="overrides the config's seed")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field (ppo.learning_rate=1e-4); repeatable",
    )
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="one run per seed: OUT/seed-S"
    )
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument(
        "--accept-commit",
        action="store_true",
        help="with --resume: continue a run begun at another commit (recorded in run.json)",
    )
    parser.add_argument("--out", type=Path, required=True, help="run folder")
    parser.add_argument(
        "--task-cpus", type=int, default=2, help="CPUs per seed's Ray task (with --seeds)"
    )
    from envs.executor import add_executor_arguments

    add_executor_arguments(parser, workers=False)


def main(argv: Sequence[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(
        prog="python -m training.train_selector", description=__doc__.split("\n\n")[0]
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    return train(args)


def train(args: argparse.Namespace) -> Path:
    """One run (``--seed``), or one per seed (``--seeds``, on the executor); returns the
    (first) run's policy folder."""
    if getattr(args, "seeds", None):
        return train_seeds(args)[0]
    path = args.config
    if args.resume and path is None:
        path = args.out / "config.json"  # the run's own settings
    config = load_config(path, args.set, args.seed)
    trainer = Trainer(config, args.out, resume=args.resume, accept_commit=args.accept_commit)
    return trainer.run()


@dataclass(frozen=True)
class SeedJob:
    """One seed's run, as a trial of :mod:`envs.executor` (absolute paths: a Ray worker's
    working folder is not the driver's)."""

    config: Path | None
    overrides: tuple[str, ...]
    seed: int
    out: Path
    resume: bool
    threads: int
    accept_commit: bool = False


def train_seed(job: SeedJob) -> dict[str, Any]:
    """Trains one seed with its threads limited to ``job.threads``; returns its record."""
    import torch

    os.environ.setdefault("RAYON_NUM_THREADS", str(job.threads))  # the batch's thread pool
    torch.set_num_threads(job.threads)  # a config's torch_threads, if set, narrows it
    path = job.config
    if job.resume and path is None:
        path = job.out / "config.json"
    config = load_config(path, list(job.overrides), job.seed)
    started = time.perf_counter()
    policy = Trainer(config, job.out, resume=job.resume, accept_commit=job.accept_commit).run()
    return {"seed": job.seed, "policy": str(policy), "wall_s": time.perf_counter() - started}


def train_seeds(args: argparse.Namespace) -> list[Path]:
    """Every ``--seeds`` run, into ``OUT/seed-S``; the results table (seed, policy folder, wall
    time, or the error) is written to ``OUT/seeds.json``."""
    from envs.executor import run_trials, spec_from_args, split_failed

    if args.seed is not None:
        raise ConfigError("give --seed or --seeds, not both")
    if args.task_cpus < 1:
        raise ConfigError(f"--task-cpus must be ≥ 1, got {args.task_cpus}")
    out = Path(args.out).resolve()
    config = None if args.config is None else Path(args.config).resolve()
    jobs = [
        SeedJob(
            config,
            tuple(args.set),
            s,
            out / f"seed-{s}",
            args.resume,
            args.task_cpus,
            args.accept_commit,
        )
        for s in args.seeds
    ]
    spec = spec_from_args(args)
    # Locally the seeds run one after the other: forking a process that holds torch is unsafe,
    # and each run already uses every core.
    executor = dataclasses.replace(spec, workers=1, task_cpus=float(args.task_cpus))
    records = run_trials(train_seed, jobs, executor=executor, desc="seeds")
    write_json(out / "seeds.json", {"runs": records})
    done, failures = split_failed(records)
    for f in failures:
        print(f"seed {args.seeds[f['trial_index']]} failed: {f['error_type']}: {f['error']}")
    if not done:
        raise ConfigError(f"every seed failed; see {out / 'seeds.json'}")
    return [Path(r["policy"]) for r in done]


if __name__ == "__main__":
    main()
