"""Leg kinematics of the Rust core against MuJoCo and against a slow numpy twin."""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np
import pytest

from envs import LEG_NAMES, QuadgaitError, _core
from envs.errors import NonFiniteError, ShapeError, UnreachableError
from envs.kinematics import (
    foot_jacobians,
    forward_kinematics,
    inverse_kinematics,
    torque_limits,
)
from envs.robot_model import build_model

RNG_SEED = 20261214


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def numpy_foot_position(leg: int, q_leg: np.ndarray) -> np.ndarray:
    """The slow twin of the Rust FK: the chain written as plain rotation matrices."""
    fore = 1.0 if leg < 2 else -1.0
    side = 1.0 if leg % 2 == 0 else -1.0
    hip = np.array([fore * 0.29785, side * 0.055, 0.0])
    r_hip = _rot_x(q_leg[0])
    r_thigh = r_hip @ _rot_y(q_leg[1])
    r_shank = r_thigh @ _rot_y(q_leg[2])
    return (
        hip
        + r_hip @ np.array([0.0, side * 0.1108, 0.0])
        + r_thigh @ np.array([0.025, 0.0, -0.32])
        + r_shank @ np.array([0.0, 0.0, -0.3365])
    )


def random_joint_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 12) joint angles drawn uniformly within the joint ranges."""
    ranges = _core.joint_ranges()
    return rng.uniform(ranges[:, 0], ranges[:, 1], size=(n, 12))


def foot_below_hip(q: np.ndarray) -> np.ndarray:
    """(n, 4) mask: the foot lies below the hip in the rolled hip frame (the IK's branch)."""
    p = forward_kinematics(q)
    hips = np.array([[0.29785, 0.055], [0.29785, -0.055], [-0.29785, 0.055], [-0.29785, -0.055]])
    r_y = p[:, :, 1] - hips[None, :, 1]
    r_z = p[:, :, 2]
    q_hx = q[:, 0::3]
    return np.asarray(-np.sin(q_hx) * r_y + np.cos(q_hx) * r_z < 0.0)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_model()


def test_fk_matches_mujoco_foot_positions(model: mujoco.MjModel) -> None:
    rng = np.random.default_rng(RNG_SEED)
    q = random_joint_angles(rng, 1500)
    p_rust = forward_kinematics(q)
    data = mujoco.MjData(model)
    foot_ids = [model.geom(f"{leg}_foot").id for leg in LEG_NAMES]
    worst = 0.0
    for i in range(len(q)):
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0  # identity base: the world frame is the body frame
        data.qpos[7:] = q[i]
        mujoco.mj_kinematics(model, data)
        p_mj = data.geom_xpos[foot_ids]
        worst = max(worst, float(np.abs(p_mj - p_rust[i]).max()))
    assert worst < 1e-9, f"FK differs from MuJoCo by {worst:.3g} m"


def test_fk_matches_numpy_twin() -> None:
    rng = np.random.default_rng(RNG_SEED + 1)
    q = random_joint_angles(rng, 200)
    p = forward_kinematics(q)
    for i in range(len(q)):
        for leg in range(4):
            twin = numpy_foot_position(leg, q[i, 3 * leg : 3 * leg + 3])
            np.testing.assert_allclose(p[i, leg], twin, atol=1e-12)


def test_jacobian_matches_mujoco_and_finite_differences(model: mujoco.MjModel) -> None:
    rng = np.random.default_rng(RNG_SEED + 2)
    q = random_joint_angles(rng, 300)
    jac = foot_jacobians(q)
    data = mujoco.MjData(model)
    jacp = np.zeros((3, model.nv))
    h = 1e-6
    for i in range(len(q)):
        data.qpos[:] = 0.0
        data.qpos[3] = 1.0
        data.qpos[7:] = q[i]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        for leg, name in enumerate(LEG_NAMES):
            geom = model.geom(f"{name}_foot")
            mujoco.mj_jacGeom(model, data, jacp, None, geom.id)
            dofs = slice(6 + 3 * leg, 9 + 3 * leg)
            np.testing.assert_allclose(jac[i, leg], jacp[:, dofs], atol=1e-9)
        for j in range(12):
            qp, qm = q[i].copy(), q[i].copy()
            qp[j] += h
            qm[j] -= h
            fd = (forward_kinematics(qp) - forward_kinematics(qm)) / (2 * h)
            leg = j // 3
            np.testing.assert_allclose(jac[i, leg, :, j % 3], fd[leg], atol=1e-8)


def test_ik_inverts_fk_for_reachable_configurations() -> None:
    rng = np.random.default_rng(RNG_SEED + 3)
    q = random_joint_angles(rng, 5000)
    keep = foot_below_hip(q).all(axis=1)
    q = q[keep]
    assert len(q) > 1000
    q_back = inverse_kinematics(forward_kinematics(q))
    assert np.abs(q_back - q).max() < 1e-9


def test_single_configuration_and_integer_input() -> None:
    home = np.tile([0.0, 1.04, -1.8], 4)
    p = forward_kinematics(home)
    assert p.shape == (4, 3)
    np.testing.assert_allclose(inverse_kinematics(p), home, atol=1e-12)
    assert forward_kinematics(np.zeros((2, 12), dtype=np.int64)).shape == (2, 4, 3)
    assert foot_jacobians(home).shape == (4, 3, 3)


def test_unreachable_target_is_a_typed_error_with_target_and_reach() -> None:
    home = np.tile([0.0, 1.04, -1.8], 4)
    p = forward_kinematics(np.stack([home, home]))
    p[1, 2, 2] = -1.5  # HL foot 1.5 m below the body: beyond the leg's 0.66 m reach
    with pytest.raises(UnreachableError) as info:
        inverse_kinematics(p)
    err = info.value
    assert isinstance(err, QuadgaitError)
    assert err.leg == "HL"
    assert err.target is not None and err.target[2] == -1.5
    assert err.reach is not None and err.reach[1] == pytest.approx(0.32098 + 0.3365, abs=1e-4)
    assert "batch index 1" in str(err) and "reach" in str(err)


@pytest.mark.parametrize(
    ("func", "bad_shape"),
    [
        (forward_kinematics, (3, 11)),
        (foot_jacobians, (2, 3, 12)),
        (torque_limits, (12, 1)),
        (inverse_kinematics, (2, 3, 3)),
    ],
)
def test_wrong_shapes_raise_shape_error_naming_the_expected_shape(
    func: Callable[[np.ndarray], np.ndarray], bad_shape: tuple[int, ...]
) -> None:
    with pytest.raises(ShapeError, match=r"expected shape \(N, "):
        func(np.zeros(bad_shape))


def test_native_functions_check_shapes_themselves() -> None:
    with pytest.raises(ShapeError, match=r"expected shape \(N, 12\), got \(4, 18\)"):
        _core.forward_kinematics(np.zeros((4, 18)))
    with pytest.raises(ShapeError, match=r"expected shape \(N, 4, 3\)"):
        _core.inverse_kinematics(np.zeros((1, 3, 4)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_raises_and_names_the_index(bad: float) -> None:
    q = np.zeros((3, 12))
    q[2, 7] = bad
    for func in (forward_kinematics, foot_jacobians, torque_limits):
        with pytest.raises(NonFiniteError, match=r"q\[2, 7\] must be finite"):
            func(q)
    p = np.full((1, 4, 3), -0.4)
    p[0, 3, 1] = bad
    with pytest.raises(NonFiniteError, match=r"p_foot_body\[0, 3, 1\]"):
        inverse_kinematics(p)


def test_torque_limits_follow_the_knee_table() -> None:
    q = np.tile([0.0, 1.0, -1.444], 4)
    limits = torque_limits(q)
    np.testing.assert_allclose(limits[0::3], 44.9)
    np.testing.assert_allclose(limits[1::3], 44.9)
    np.testing.assert_allclose(limits[2::3], 113.2)
    straight = torque_limits(np.tile([0.0, 1.0, -0.25], 4))
    assert np.all(straight[2::3] < 35.0)


def test_core_joint_ranges_equal_the_model(model: mujoco.MjModel) -> None:
    ranges = _core.joint_ranges()
    names = [f"{leg}_{j}" for leg in LEG_NAMES for j in ("hx", "hy", "kn")]
    for i, name in enumerate(names):
        np.testing.assert_allclose(model.joint(name).range, ranges[i], atol=1e-6)
