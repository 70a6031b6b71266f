"""Several gait-selection environments side by side as one ``VecEnv``: a training mixture of
benchmark families (``paper`` and ``mixed`` together), each part on its own family's courses,
reward, time limit and controller (:func:`envs.families.family_controller`), so a policy trained
on the mixture meets every family as the benchmark runs it.

The parts must share the observation layout and the gaits (one policy reads them all); the
mixture's environment ``j`` is part ``p``'s environment ``j - offset[p]``. A part steps its own
batch (its robots in parallel on the controller's threads), the parts one after the other.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv

from envs.errors import ConfigError
from envs.gait_env import GaitVecEnv, observation_doc


def split_envs(num_envs: int, parts: int) -> list[int]:
    """``num_envs`` split as evenly as possible over ``parts`` (the first parts get the extra
    ones)."""
    if not 1 <= parts <= num_envs:
        raise ConfigError(f"a mixture of {parts} parts needs 1 to {num_envs} parts")
    return [num_envs // parts + (p < num_envs % parts) for p in range(parts)]


class MixtureVecEnv(VecEnv):
    """The environments of ``parts`` (each a :class:`GaitVecEnv`) as one ``VecEnv``."""

    def __init__(self, parts: Sequence[GaitVecEnv]) -> None:
        if not parts:
            raise ConfigError("a mixture needs at least one part")
        first = parts[0]
        for p in parts[1:]:
            if observation_doc(p.config) != observation_doc(first.config):
                raise ConfigError(
                    f"mixture parts must share the observation layout: {p.config.family!r} "
                    f"differs from {first.config.family!r}"
                )
            if p.config.gaits != first.config.gaits:
                raise ConfigError("mixture parts must share the gaits")
        self.parts = list(parts)
        self.offsets = np.cumsum([0] + [p.num_envs for p in self.parts]).tolist()
        self.render_mode = None  # read by VecEnv.__init__
        super().__init__(self.offsets[-1], first.observation_space, first.action_space)

    @property
    def families(self) -> list[str | None]:
        """Each part's family."""
        return [p.config.family for p in self.parts]

    def _slice(self, p: int) -> slice:
        return slice(self.offsets[p], self.offsets[p + 1])

    def reset(self) -> NDArray[np.float32]:
        obs: NDArray[np.float32] = np.concatenate([part.reset() for part in self.parts])
        return obs

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Does not move the courses (:meth:`GaitVecEnv.seed`)."""
        return [None] * self.num_envs

    def step_async(self, actions: NDArray[Any]) -> None:
        actions = np.asarray(actions)
        if actions.shape not in ((self.num_envs,), (self.num_envs, 1)):
            raise ConfigError(f"actions must have shape ({self.num_envs},), got {actions.shape}")
        actions = actions.reshape(self.num_envs)
        for p, part in enumerate(self.parts):
            part.step_async(actions[self._slice(p)])

    def step_wait(
        self,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], list[dict[str, Any]]]:
        results = [part.step_wait() for part in self.parts]
        infos: list[dict[str, Any]] = []
        for p, (_, _, _, part_infos) in enumerate(results):
            for info in part_infos:
                info["family"] = self.parts[p].config.family
            infos.extend(part_infos)
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        return obs, rewards, dones, infos

    def close(self) -> None:
        for part in self.parts:
            part.close()

    def _locate(self, indices: Any) -> list[tuple[int, int]]:
        """``(part, index in part)`` of each mixture index."""
        if indices is None:
            indices = range(self.num_envs)
        elif isinstance(indices, int):
            indices = [indices]
        out = []
        for j in indices:
            p = int(np.searchsorted(self.offsets, j, side="right")) - 1
            if not 0 <= j < self.num_envs:
                raise ConfigError(f"environment index {j} out of range [0, {self.num_envs})")
            out.append((p, j - self.offsets[p]))
        return out

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.parts[p], attr_name) for p, _ in self._locate(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for p in {p for p, _ in self._locate(indices)}:
            setattr(self.parts[p], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        located = self._locate(indices)
        out: list[Any] = [None] * len(located)
        for p in range(len(self.parts)):
            mine = [k for k, (q, _) in enumerate(located) if q == p]
            if mine:
                answers = self.parts[p].env_method(
                    method_name, *method_args, indices=[located[k][1] for k in mine],
                    **method_kwargs,
                )  # fmt: skip
                for k, a in zip(mine, answers, strict=True):
                    out[k] = a
        return out

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        return [False for _ in self._locate(indices)]

    def action_masks(self) -> NDArray[np.bool_]:
        """(N, K) every environment's action mask."""
        return np.concatenate([part.action_masks() for part in self.parts])

    def get_images(self) -> Sequence[NDArray[np.uint8] | None]:
        return [img for part in self.parts for img in part.get_images()]

    @property
    def next_courses(self) -> list[int]:
        """Each part's next course index (what a checkpoint records to resume the streams)."""
        return [int(part._next_index) for part in self.parts]
