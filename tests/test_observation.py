"""The selector observation built in Rust (``quadgait::observation`` through
``BatchController.observe``): its layout and docs, and the same numbers as the Python builder the
shipped policies were trained with (kept here as the reference)."""

from __future__ import annotations

import math
from collections import deque
from typing import Any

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
    config = make_config("fast", family="mixed", episode_s=3.0, observation_version=1)
    env = GaitVecEnv(3, config, nthread=1, seed=7)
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
    assert observation_table(2) in envs.gait_env.__doc__
    assert _core.OBSERVATION_LAYOUT_VERSION == 2
    config = make_config()
    names = observation_doc(config)
    assert config.observation_version == 2
    assert len(names) == config.obs_size == 22 + 2 * len(config.gaits) + 66
    assert names[12:17] == [
        "gait_trot",
        "gait_bound",
        "pending_trot",
        "pending_bound",
        "switch_pending",
    ]
    assert names[-1] == "bin5_seen"
    old = make_config(observation_version=1)  # the shipped policies' layout, still built
    names = observation_doc(old)
    assert len(names) == old.obs_size == 20 + len(old.gaits) + len(old.strip)
    assert names[12:14] == ["gait_trot", "gait_bound"]
    assert names[-1] == "terrain_ahead_2.00m"
    with pytest.raises(ConfigError, match="observation_version"):
        make_config(observation_version=3)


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


def _observed(terrain: Any) -> dict[str, float]:
    """The version-2 observation of a robot standing at x = 0 on ``terrain`` (exact map)."""
    env = GaitVecEnv(1, make_config(level=0.0), nthread=1)
    env.sim.reset(0, terrain, gait="trot")
    return dict(zip(observation_doc(env.config), env._observe_one(0).tolist(), strict=True))


def test_the_perceptive_summary_reads_a_riser_a_slope_and_rocks() -> None:
    from envs.terrain import Course, InclineSegment, RocksSegment, StairsSegment

    def course(segment: Any) -> Any:
        return Course((segment,), seed=0, run_up=1.0, end_pad=3.0).build()

    # Stairs of 17 cm rises on 30 cm treads from x = 1.5 m: every bin from 1 m ahead shows one
    # riser of the stair's rise (to 1 mm), the flat ground before it none.
    stairs = _observed(course(StairsSegment(rise=0.17, run=0.30, num_steps=6)))
    assert stairs["bin0_riser"] == stairs["bin1_riser"] == 0.0
    for b in (2, 3, 4, 5):
        for line in ("", "left_", "right_"):
            assert stairs[f"bin{b}_{line}riser"] == pytest.approx(0.17, abs=1e-3)
    # A 20° incline from x = 1 m: its slope to 0.1°, no roughness beyond 1 mm.
    ramp = _observed(course(InclineSegment(length=4.0, slope_deg=20.0, roughness=0.0)))
    for b in (2, 3, 4, 5):
        assert math.degrees(ramp[f"bin{b}_slope"]) == pytest.approx(20.0, abs=0.1)
        assert ramp[f"bin{b}_rough"] < 1e-3
        assert ramp[f"bin{b}_riser"] < 0.02  # 5 cm of a 20° slope: 1.8 cm
    # Rocks up to 15 cm: rough (≥ 1 cm RMS about the fit on some line of every rocky bin), where
    # the slope alone would not tell them from a ramp.
    rocks = _observed(course(RocksSegment(length=4.0, density=6.0, max_height=0.15)))
    for b in (2, 3, 4, 5):
        assert max(rocks[f"bin{b}_{line}rough"] for line in ("", "left_", "right_")) >= 0.01
    assert rocks["bin0_rough"] == 0.0
    # The exact map has seen everything.
    assert all(stairs[f"bin{b}_seen"] == 1.0 for b in range(6))


def test_version_two_shows_the_pending_switch_and_times_it_from_the_decision() -> None:
    env = GaitVecEnv(1, make_config(level=0.0, start_gait="bound"), nthread=1)
    names = observation_doc(env.config)
    bound, trot = env.config.gaits.index("bound"), env.config.gaits.index("trot")
    first = dict(zip(names, env._observe_one(0).tolist(), strict=True))
    assert first["tracked_vx"] == 0.0 and first["switch_pending"] == 0.0  # from rest
    obs, _, _, _ = env.step(np.array([bound]))
    o = dict(zip(names, obs[0].tolist(), strict=True))
    # The command the controller tracks (ramping up), not the 1 m/s asked for.
    assert 0.0 < o["tracked_vx"] < env.sim.commands[0, 0] == 1.0
    # A queued switch shows as pending with its target.
    env.sim.controller.request_gait(0, "trot")
    env._episodes[0].target = "trot"
    o = dict(zip(names, env._observe_one(0).tolist(), strict=True))
    assert o["switch_pending"] == 1.0 and o["pending_trot"] == 1.0 and o["pending_bound"] == 0.0
    # The time since a switch counts from the decision that asked for it.
    env._episodes[0].target = "bound"
    env.sim.controller.request_gait(0, "bound")  # cancelled again
    obs, _, _, infos = env.step(np.array([trot]))  # this decision asks
    assert infos[0]["switch_requested"]
    times = []
    for _ in range(2):
        times.append(dict(zip(names, obs[0].tolist(), strict=True))["time_since_switch_decision"])
        obs, _, _, _ = env.step(np.array([trot]))
    assert times == pytest.approx([0.25, 0.5], abs=1e-6)
