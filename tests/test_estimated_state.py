"""The batch run as on a robot (``BatchSim(state="estimated")``): each controller reads noisy
sensors and the state estimator's torso position and velocity, inside the Rust ``advance``;
the observation, the rules and the steering read the same; the deployment arms
(``NAME@deployed``) plan on the perceived map with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.typing import NDArray

from envs.batch import BatchSim, flat_course
from envs.errors import ConfigError, NonFiniteError, ShapeError
from envs.gait_env import GaitEnvConfig, GaitVecEnv
from envs.sensors import COLUMN_SIGMAS, NOISE_COLUMNS, noise_rows


def _trot(sim: BatchSim, seconds: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Trots every robot on flat ground; returns the simulator's state its controllers read at
    the last step (the one before it)."""
    for i in range(sim.num_envs):
        sim.reset(i, flat_course())
    sim.commands[:, 0] = 0.5
    sim.step(round(seconds / sim.dt) - 1)
    before = sim.qpos.copy(), sim.qvel.copy()
    sim.step(1)
    return before


def test_the_estimate_tracks_the_trot_and_the_simulator_stays_the_truth() -> None:
    sim = BatchSim(2, state="estimated", sensor_noise=0.0)
    qpos, qvel = _trot(sim, 3.0)
    assert sim.ok.all() and not sim.tallies()["fallen"].any()
    assert (sim.qpos[:, 0] > 1.0).all()  # it walked on the estimate
    error = np.linalg.norm(sim.read_qpos[:, :3] - qpos[:, :3], axis=1)
    assert (error < 0.05).all(), error
    assert (error > 0.0).all()  # an estimate, not the simulator's position
    # Exact sensors: everything but the torso's position and velocity is the simulator's.
    np.testing.assert_array_equal(sim.read_qpos[:, 3:], qpos[:, 3:])
    np.testing.assert_array_equal(sim.read_qvel[:, 3:], qvel[:, 3:])
    read, _, com = sim.reads()
    np.testing.assert_allclose(com - sim.com(), read[:, :3] - sim.qpos[:, :3], atol=1e-15)


def test_sensor_noise_reaches_the_readings_at_its_level_and_is_seeded() -> None:
    runs = []
    for seed in (4, 4, 5):
        sim = BatchSim(1, state="estimated", sensor_noise=1.0, noise_seed=seed)
        qpos, _ = _trot(sim, 0.5)
        runs.append(sim.read_qpos.copy())
        joint_error = sim.read_qpos[0, 7:] - qpos[0, 7:]
        # 1 mrad encoders: off, and not by much.
        assert 0.0 < np.abs(joint_error).max() < 0.01
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    rows = noise_rows([np.random.default_rng(0)], 20_000, 2.0)
    assert rows.shape == (1, 20_000, NOISE_COLUMNS)
    np.testing.assert_allclose(rows[0].std(axis=0), 2.0 * COLUMN_SIGMAS, rtol=0.05)
    assert not noise_rows([np.random.default_rng(0)], 3, 0.0).any()


def test_bad_state_options_and_noise_are_refused() -> None:
    with pytest.raises(ConfigError, match="state"):
        BatchSim(1, state="believed")
    with pytest.raises(ConfigError, match="sensor_noise"):
        BatchSim(1, state="estimated", sensor_noise=-1.0)
    with pytest.raises(ConfigError, match="state"):
        GaitEnvConfig(state="believed")
    exact = BatchSim(1)
    with pytest.raises(ConfigError, match="estimate_state"):
        exact.controller.read_state()
    args = (exact.commands, exact.qpos, exact.qvel, exact.ctrl, exact.sensordata)
    with pytest.raises(ShapeError, match="estimate_state"):
        exact.controller.advance(1, *args, exact._com, exact.time, np.zeros((1, 1, 36)))
    sim = BatchSim(1, state="estimated")
    args = (sim.commands, sim.qpos, sim.qvel, sim.ctrl, sim.sensordata, sim._com, sim.time)
    with pytest.raises(ShapeError, match="noise"):
        sim.controller.advance(2, *args, np.zeros((1, 1, NOISE_COLUMNS)))
    nan = np.zeros((1, 1, NOISE_COLUMNS))
    nan[0, 0, 5] = np.nan
    with pytest.raises(NonFiniteError, match="noise"):
        sim.controller.advance(1, *args, nan)
    assert sim.ok.all()  # nothing stepped, nothing lost


def test_a_deployed_arm_plans_on_the_perceived_map_and_reads_the_estimate() -> None:
    from training.arms import DEPLOYMENT, resolve

    arm = resolve("slope_rule@deployed", "paper")
    assert arm.name == "slope_rule@deployed" and arm.kind == "slope_rule"
    assert arm.overrides() == {**resolve("slope_rule", "paper").overrides(), **DEPLOYMENT}
    with pytest.raises(ConfigError, match="ceiling"):
        resolve("hindsight@deployed", "paper")
    with pytest.raises(ConfigError, match="perceived map already"):
        resolve("footholds:map=perceived@deployed", "paper")
    config = dataclasses.replace(GaitEnvConfig(family="paper"), **arm.overrides())
    env = GaitVecEnv(2, config, seed=3)
    obs = env.reset()
    assert env.sim.estimated and env.sim.scan_config is not None
    for _ in range(4):
        obs, _, dones, _ = env.step(np.ones(2, dtype=np.int64))
    assert np.isfinite(obs).all() and not dones.any()
    assert (env.sim.frame_offsets() != 0.0).any()  # its map and its pose: the estimate's
    env.close()


def test_the_contact_sensors_must_be_four_columns_within_the_readings() -> None:
    from envs import _core
    from envs.controller import link_inertials

    sim = BatchSim(1, state="estimated")
    inertials = link_inertials(sim.models[0])
    options = {"estimate_state": True, "accel_sensor": 0}
    with pytest.raises(ShapeError, match="contact_sensors must name 4 columns"):
        _core.BatchController(*inertials, 1, **options, contact_sensors=[0, 1, 2])
    far = _core.BatchController(*inertials, 1, **options, contact_sensors=[10_000] * 4)
    with pytest.raises(ShapeError, match="contact sensor columns"):
        far.attach(0, sim.models[0], sim.datas[0], sim.torso)
