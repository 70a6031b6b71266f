"""The state estimator (``envs._core.StateEstimator``) in closed loop with the real controller
and MuJoCo, its typed errors, and the controller's latency compensation."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
import pytest

from app.scenarios.robustness import EstimatedBase, measured
from envs import _core
from envs.controller import make_controller
from envs.errors import ConfigError, NonFiniteError, ShapeError
from envs.robot_model import build_model
from envs.sim import NOMINAL_HEIGHT, Sim
from envs.terrain import preset_course


def _standing() -> dict[str, Any]:
    q = np.tile([0.0, 1.04, -1.8], 4)
    return {
        "p0": np.array([0.0, 0.0, 0.5]),
        "quat_world_body": np.array([1.0, 0.0, 0.0, 0.0]),
        "gyro_body": np.zeros(3),
        "accel_body": np.array([0.0, 0.0, 9.81]),
        "q": q,
        "qd": np.zeros(12),
        "contact": [True] * 4,
        "ground_z": np.zeros(4),
    }


def test_the_estimator_keeps_a_trot_walking_on_flat_ground_with_a_bounded_error() -> None:
    """6 s of trot at 0.5 m/s on the controller's own reading of the estimator (noisy IMU and
    encoders at the robustness scenario's level 1, MuJoCo's accelerometer, planned contacts):
    no fall, and the estimate stays close to MuJoCo's state. Measured: velocity RMSE
    0.011 m/s, largest position error 13 mm (the bounds: about 2×)."""
    ground = preset_course("flat").build()
    sim = Sim(ground, gait="trot", log_every=10**9)
    base = EstimatedBase(sim, 1.0, np.random.default_rng(1))
    rng, noise = np.random.default_rng(0), {"estimated_state": 1.0}
    for _ in range(round(6.0 / sim.dt)):
        qpos, qvel = base.read(*measured(sim.data, noise, rng))
        tau = sim.controller.step(qpos, qvel, (0.5, 0.0, 0.0, NOMINAL_HEIGHT))
        assert np.all(np.isfinite(tau))
        sim.data.ctrl[:] = tau
        mujoco.mj_step(sim.model, sim.data)
    metrics = base.metrics()
    assert sim.data.qpos[0] > 2.0, "walked on"
    assert sim.data.qpos[2] > 0.35, "did not fall"
    # Without the rolling feet in the odometry the velocity was 0.04 m/s off.
    assert metrics["velocity_rmse_mps"] < 0.02, metrics
    assert metrics["position_error_max_m"] < 0.03, metrics


def test_a_standing_estimate_stays_put_and_its_properties_have_their_shapes() -> None:
    r = _standing()
    est = _core.StateEstimator(**r)
    for _ in range(100):
        est.step(
            r["quat_world_body"],
            r["gyro_body"],
            r["accel_body"],
            r["q"],
            r["qd"],
            [True] * 4,
            est.feet[:, 2].copy(),
            0.002,
        )
    assert est.position.shape == (3,) and est.velocity.shape == (3,)
    assert est.feet.shape == (4, 3)
    assert np.abs(est.velocity).max() < 1e-6
    assert np.allclose(est.position, [0.0, 0.0, 0.5], atol=1e-6)


def test_bad_estimator_inputs_raise_typed_errors_and_leave_the_estimate() -> None:
    r = _standing()
    with pytest.raises(ShapeError, match=r"q: expected shape \(12\), got \(11\)"):
        _core.StateEstimator(**{**r, "q": np.zeros(11)})
    with pytest.raises(ShapeError):
        _core.StateEstimator(**{**r, "q": np.zeros((12, 1))})
    with pytest.raises(ShapeError, match="contact"):
        _core.StateEstimator(**{**r, "contact": [True] * 3})
    with pytest.raises(NonFiniteError, match=r"gyro_body\[1\]"):
        _core.StateEstimator(**{**r, "gyro_body": np.array([0.0, math.nan, 0.0])})
    with pytest.raises(ConfigError, match="velocity_sigma"):
        _core.StateEstimator(**r, velocity_sigma=0.0)
    with pytest.raises(ConfigError, match="slip_speed"):
        _core.StateEstimator(**r, slip_speed=0.0)
    est = _core.StateEstimator(**r)
    before = est.position.copy()
    args = [r[k] for k in ("quat_world_body", "gyro_body", "accel_body", "q", "qd")]
    with pytest.raises(NonFiniteError, match="accel_body"):
        est.step(
            *args[:2], np.array([0.0, 0.0, math.inf]), *args[3:], [True] * 4, np.zeros(4), 0.002
        )
    with pytest.raises(ConfigError, match="dt"):
        est.step(*args, [True] * 4, np.zeros(4), 0.0)
    with pytest.raises(ConfigError, match="quat_world_body"):
        est.step(np.zeros(4), *args[1:], [True] * 4, np.zeros(4), 0.002)
    with pytest.raises(ShapeError, match="ground_normal"):
        est.step(*args, [True] * 4, np.zeros(4), 0.002, ground_normal=np.ones((3, 3)))
    with pytest.raises(ConfigError, match="ground_normal"):
        est.step(*args, [True] * 4, np.zeros(4), 0.002, ground_normal=np.zeros((4, 3)))
    assert np.array_equal(est.position, before)


def test_latency_compensation_is_validated() -> None:
    model = build_model()
    for bad in (-0.001, 0.06, math.nan):
        with pytest.raises(ConfigError, match="latency_compensation_s"):
            make_controller(model, latency_compensation_s=bad)


def test_on_a_perceived_map_the_estimate_stands_on_the_controllers_map(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """On a perceived map the filter's ground is the controller's map (in the estimate's
    frame), never the course: a map raised by 3 cm raises the estimate with it."""
    ground = preset_course("flat").build()
    sim = Sim(ground, gait="trot", log_every=10**9, map="perceived")
    lift = np.array([0.0, 0.0, 0.03])
    sim.perceive_due(0, lift)  # the startup scans, placed 3 cm up
    base = EstimatedBase(sim, 0.0, np.random.default_rng(1))

    def exact_ground(*_: Any, **__: Any) -> None:
        raise AssertionError("the estimator read the course, not the controller's map")

    monkeypatch.setattr(type(ground), "height_and_normal", exact_ground)
    rng = np.random.default_rng(0)
    for _ in range(200):  # 0.4 s standing
        qpos, qvel = base.read(*measured(sim.data, {}, rng))
        sim.data.ctrl[:] = sim.controller.step(qpos, qvel, (0.0, 0.0, 0.0, NOMINAL_HEIGHT))
        mujoco.mj_step(sim.model, sim.data)
    assert base.estimator is not None
    error = base.estimator.position - sim.data.qpos[:3]
    assert abs(error[2] - lift[2]) < 0.01, error
