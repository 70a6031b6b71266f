"""The selector observation built in Rust (``quadgait::observation`` through
``BatchController.observe``): its layout and docs, and the same numbers as the Python builder the
shipped policies were trained with (kept here as the reference)."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

import envs.gait_env
from envs import _core
from envs.errors import ConfigError, ShapeError
from envs.gait_env import GaitVecEnv, make_config, observation_doc, observation_table

WINDOWS = (0.5, 1.0, 2.0)


class ReferenceObserver:
    """The observation as ``GaitVecEnv`` built it in Python before the Rust builder (layout
    version 1), step for step: the reference the Rust builder must reproduce."""

    def __init__(self, env: GaitVecEnv) -> None:
        self.env = env
        n = env.num_envs
        self.hist: list[deque[tuple[float, float]]] = [deque(maxlen=64) for _ in range(n)]
        self.last_switch = [0.0] * n
        self.fallbacks = [0.0] * n
        self.switches = [0.0] * n

    def reset(self, i: int) -> None:
        sim = self.env.sim
        self.hist[i].clear()
        self.hist[i].append((float(sim.time[i]), float(sim.com()[i, 0])))
        self.last_switch[i] = float(sim.time[i])
        self.fallbacks[i] = self.switches[i] = 0.0

    def observe(self, i: int) -> np.ndarray:
        env, sim = self.env, self.env.sim
        cfg = env.config
        status = sim.controller.status()
        q, qd = sim.qpos[i], sim.qvel[i]
        w, x, y, z = q[3:7]
        roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        c, s = math.cos(yaw), math.sin(yaw)
        reach = np.concatenate(([0.0], cfg.strip))
        points = np.zeros((env.num_envs, len(reach), 2))
        points[i] = np.column_stack((q[0] + c * reach, q[1] + s * reach))
        ground = sim.controller.ground_heights(points)[i]
        gait = status["gait"][i]
        phase = float(status["phase"][i])
        now, com_x = float(sim.time[i]), float(sim.com()[i, 0])
        if now > self.hist[i][-1][0] + 1e-9:
            self.hist[i].append((now, com_x))
        progress = []
        for window in WINDOWS:
            past = [xv for tv, xv in self.hist[i] if tv <= now - window + 1e-9]
            progress.append(com_x - past[-1] if past else 0.0)
        fallbacks = float(status["mpc_fallbacks"][i])
        new_fallbacks, self.fallbacks[i] = fallbacks - self.fallbacks[i], fallbacks
        cost = float(status["mpc_cost"][i])
        obs = [
            c * qd[0] + s * qd[1],
            -s * qd[0] + c * qd[1],
            qd[2],
            *qd[3:6],
            roll,
            pitch,
            q[2] - ground[0],
            *sim.commands[i, :3],
            *[1.0 if g == gait else 0.0 for g in cfg.gaits],
            math.sin(2 * math.pi * phase),
            math.cos(2 * math.pi * phase),
            min(5.0, now - self.last_switch[i]),
            *progress,
            new_fallbacks,
            math.log1p(max(0.0, cost)),
            *(ground[1:] - ground[0]),
        ]
        switches = float(status["gait_switches"][i])
        if switches > self.switches[i]:
            self.last_switch[i] = now
        self.switches[i] = switches
        return np.asarray(obs, dtype=np.float32)


def test_the_rust_builder_reproduces_the_python_reference_through_switches_and_resets() -> None:
    env = GaitVecEnv(3, make_config("fast", family="mixed", episode_s=3.0), nthread=1, seed=7)
    ref = ReferenceObserver(env)
    for i in range(env.num_envs):
        ref.reset(i)
    first = env._observe()
    np.testing.assert_array_equal(first, np.stack([ref.observe(i) for i in range(3)]))
    rng = np.random.default_rng(1)
    resets = switches = 0
    for _ in range(30):
        obs, _, dones, _ = env.step(rng.integers(0, 2, size=3))
        for i in range(3):
            # A finished episode's robot is already on its next course: the reference sees the
            # new episode's first observation (the terminal one was built before the reset).
            if dones[i]:
                resets += 1
                ref.reset(i)
            np.testing.assert_array_equal(obs[i], ref.observe(i))
        switches = int(env.sim.controller.status()["gait_switches"].sum())
    assert resets >= 3, "episodes of 3 s end within 30 decisions"
    assert switches > 0


def test_the_docstring_table_is_the_rust_layout() -> None:
    assert envs.gait_env.__doc__ is not None
    assert observation_table() in envs.gait_env.__doc__
    config = make_config()
    names = observation_doc(config)
    assert len(names) == config.obs_size == 20 + len(config.gaits) + len(config.strip)
    assert names[12:14] == ["gait_trot", "gait_bound"]
    assert names[-1] == "terrain_ahead_2.00m"
    assert _core.OBSERVATION_LAYOUT_VERSION == 1


def test_bad_layouts_and_calls_are_typed_errors() -> None:
    with pytest.raises(ConfigError, match="gait"):
        _core.observation_names(["trot"], [0.5])
    with pytest.raises(ConfigError, match="canter"):
        _core.observation_names(["trot", "canter"], [0.5])
    with pytest.raises(ConfigError, match="strip"):
        _core.observation_names(["trot", "bound"], [9.0])
    env = GaitVecEnv(2, make_config(), nthread=1)
    sim = env.sim
    with pytest.raises(ShapeError, match="qpos"):
        sim.controller.observe(sim.qpos[:1], sim.qvel, sim.com(), sim.time, sim.commands)
    with pytest.raises(ShapeError, match="out of range"):
        sim.controller.observe(sim.qpos, sim.qvel, sim.com(), sim.time, sim.commands, [5])
