"""Tests of the robot model (envs/robot_model.py) against spot_facts.md, and a smoke run of the
physics benchmark (training/bench_physics.py).

The expected numbers are typed in here from spot_facts.md (§1.2, §1.3, §2, §3, §5) rather than
imported from the module, so a wrong constant in the module fails a test.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from envs.errors import ConfigError, QuadgaitError
from envs.robot_model import (
    FALL_GEOM_NAMES,
    HOME_JOINT_POS,
    JOINT_NAMES,
    SENSOR_NAMES,
    TORQUE_LIMITS,
    TORSO_BOX_SIZE,
    SimOptions,
    build_mjcf,
    build_model,
    joint_pd,
    sensor_slice,
    sensor_slices,
    total_mass,
)

LEGS = ("FL", "FR", "HL", "HR")

# spot_facts §2, per leg (hx, hy, kn) as (lower, upper) [rad].
RANGES = {
    "FL": ((-0.785398, 0.785398), (-0.898845, 2.29511), (-2.7929, -0.254402)),
    "FR": ((-0.785398, 0.785398), (-0.898845, 2.24363), (-2.7929, -0.255648)),
    "HL": ((-0.785398, 0.785398), (-0.898845, 2.29511), (-2.7929, -0.247067)),
    "HR": ((-0.785398, 0.785398), (-0.898845, 2.29511), (-2.7929, -0.248282)),
}
HIP_POS = {
    "FL": (0.29785, 0.055, 0.0),
    "FR": (0.29785, -0.055, 0.0),
    "HL": (-0.29785, 0.055, 0.0),
    "HR": (-0.29785, -0.055, 0.0),
}


class FlatHField:
    """A minimal TerrainLike: a flat 11 × 11 heightfield named "terrain"."""

    def mjcf_asset(self) -> str:
        return '<hfield name="t_hf" nrow="11" ncol="11" size="5 5 0.1 0.5"/>'

    def mjcf_worldbody(self) -> str:
        return (
            '<geom name="terrain" type="hfield" hfield="t_hf" contype="1" conaffinity="1"/>'
            '<geom name="terrain_box_0" type="box" pos="3 0 0.05" size="0.2 0.2 0.05" '
            'contype="1" conaffinity="1"/>'
        )


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return build_model()


def _id(m: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    assert i >= 0, f"missing {obj.name} {name!r}"
    return int(i)


# --- structure ------------------------------------------------------------------------------


@pytest.mark.parametrize("mass_model", ["published", "urdf"])
def test_compiles_with_expected_dimensions(mass_model: str) -> None:
    m = build_model(mass_model=mass_model)  # type: ignore[arg-type]
    assert (m.nq, m.nv, m.nu) == (19, 18, 12)
    assert m.nkey == 1 and mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_KEY, 0) == "home"


def test_compiles_with_terrain_object() -> None:
    m = build_model(FlatHField())
    assert (m.nq, m.nv, m.nu) == (19, 18, 12)
    terrain = _id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    assert m.geom_type[terrain] == mujoco.mjtGeom.mjGEOM_HFIELD
    _id(m, mujoco.mjtObj.mjOBJ_GEOM, "terrain_box_0")
    # The feet rest on the heightfield in the home pose, as on the plane.
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    foot_geoms = {_id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in LEGS}
    touching = {int(g) for pair in d.contact.geom[: d.ncon] for g in pair} & foot_geoms
    assert touching == foot_geoms


def test_default_plane_terrain(model: mujoco.MjModel) -> None:
    g = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE
    assert model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 1
    assert model.geom_condim[g] == 3 and model.geom_friction[g][0] == pytest.approx(1.0)
    assert model.geom_pos[g][2] == 0.0


def test_names_and_qpos_order(model: mujoco.MjModel) -> None:
    body = _id(model, mujoco.mjtObj.mjOBJ_BODY, "body")
    root = _id(model, mujoco.mjtObj.mjOBJ_JOINT, "root")
    assert model.jnt_type[root] == mujoco.mjtJoint.mjJNT_FREE and model.jnt_bodyid[root] == body
    assert model.jnt_qposadr[root] == 0
    expected = [f"{leg}_{j}" for leg in LEGS for j in ("hx", "hy", "kn")]
    assert list(JOINT_NAMES) == expected
    for i, name in enumerate(expected):
        j = _id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert model.jnt_qposadr[j] == 7 + i and model.jnt_dofadr[j] == 6 + i
        a = _id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        assert a == i and model.actuator_trnid[a][0] == j
    for leg in LEGS:
        for part in ("hip", "uleg", "lleg"):
            _id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_{part}")
        _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot")
    _id(model, mujoco.mjtObj.mjOBJ_SITE, "imu")


def test_kinematic_tree_matches_spot_facts(model: mujoco.MjModel) -> None:
    body = _id(model, mujoco.mjtObj.mjOBJ_BODY, "body")
    imu = _id(model, mujoco.mjtObj.mjOBJ_SITE, "imu")
    assert model.site_bodyid[imu] == body and np.allclose(model.site_pos[imu], 0.0)
    for leg in LEGS:
        side = 1.0 if leg.endswith("L") else -1.0
        hip = _id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_hip")
        uleg = _id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_uleg")
        lleg = _id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_lleg")
        assert model.body_parentid[hip] == body
        assert model.body_parentid[uleg] == hip and model.body_parentid[lleg] == uleg
        np.testing.assert_allclose(model.body_pos[hip], HIP_POS[leg], atol=1e-9)
        np.testing.assert_allclose(model.body_pos[uleg], (0, side * 0.1108, 0), atol=1e-9)
        np.testing.assert_allclose(model.body_pos[lleg], (0.025, 0, -0.32), atol=1e-9)
        for body_id in (hip, uleg, lleg):
            np.testing.assert_allclose(model.body_quat[body_id], (1, 0, 0, 0))
        for j, axis in zip(("hx", "hy", "kn"), ((1, 0, 0), (0, 1, 0), (0, 1, 0)), strict=True):
            jid = _id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}")
            np.testing.assert_allclose(model.jnt_axis[jid], axis)  # right legs not mirrored
            np.testing.assert_allclose(model.jnt_pos[jid], 0.0)
        foot = _id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
        site = _id(model, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot")
        assert model.geom_bodyid[foot] == lleg and model.site_bodyid[site] == lleg
        assert model.geom_type[foot] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert model.geom_size[foot][0] == pytest.approx(0.036)
        np.testing.assert_allclose(model.geom_pos[foot], (0, 0, -0.3365), atol=1e-9)
        np.testing.assert_allclose(model.site_pos[site], (0, 0, -0.3365), atol=1e-9)


def test_joint_ranges_match_spot_facts(model: mujoco.MjModel) -> None:
    for leg in LEGS:
        for j, (lo, hi) in zip(("hx", "hy", "kn"), RANGES[leg], strict=True):
            jid = _id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}")
            assert model.jnt_limited[jid]
            np.testing.assert_allclose(model.jnt_range[jid], (lo, hi), atol=1e-9)


def test_actuators_are_sdk_torque_limited_motors(model: mujoco.MjModel) -> None:
    limits = np.tile([44.9, 44.9, 113.2], 4)
    np.testing.assert_array_equal(TORQUE_LIMITS, limits)
    assert model.nu == 12
    for a in range(model.nu):
        assert model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
        assert model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE  # motor: no servo
        assert model.actuator_gear[a][0] == 1.0
        assert model.actuator_ctrllimited[a] and model.actuator_forcelimited[a]
        np.testing.assert_allclose(model.actuator_ctrlrange[a], (-limits[a], limits[a]))
        np.testing.assert_allclose(model.actuator_forcerange[a], (-limits[a], limits[a]))
    # An over-limit command is clipped to the limit.
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    d.ctrl[:] = 1e4
    mujoco.mj_forward(model, d)
    np.testing.assert_allclose(d.actuator_force, limits)


# --- mass -----------------------------------------------------------------------------------


def test_total_mass_published_and_urdf() -> None:
    assert total_mass(build_model(mass_model="published")) == pytest.approx(32.5, abs=0.01)
    assert total_mass(build_model(mass_model="urdf")) == pytest.approx(50.34, abs=0.01)


def test_published_mass_scales_links_and_uses_box_torso() -> None:
    pub, urdf = build_model(mass_model="published"), build_model(mass_model="urdf")
    s = 32.5 / 50.34
    for leg in LEGS:
        for part, mass in (("hip", 1.68), ("uleg", 2.34), ("lleg", 0.35)):
            b = _id(pub, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_{part}")
            assert urdf.body_mass[b] == pytest.approx(mass)
            assert pub.body_mass[b] == pytest.approx(s * mass)
            np.testing.assert_allclose(pub.body_inertia[b], s * urdf.body_inertia[b], rtol=1e-6)
    b = _id(pub, mujoco.mjtObj.mjOBJ_BODY, "body")
    np.testing.assert_allclose(urdf.body_inertia[b], [0.13144] * 3, rtol=1e-6)
    m_t = s * 32.86
    a, w, h = TORSO_BOX_SIZE
    box = m_t / 12 * np.array([w * w + h * h, a * a + h * h, a * a + w * w])
    assert pub.body_mass[b] == pytest.approx(m_t)
    np.testing.assert_allclose(np.sort(pub.body_inertia[b]), np.sort(box), rtol=1e-6)
    # Realistic: pitch and yaw inertia an order of magnitude above roll (spot_facts §1.3(b)).
    assert pub.body_inertia[b][1] > 8 * pub.body_inertia[b][0]


# --- collision ------------------------------------------------------------------------------


def _collides(m: mujoco.MjModel, g1: int, g2: int) -> bool:
    return bool(
        (m.geom_contype[g1] & m.geom_conaffinity[g2])
        or (m.geom_contype[g2] & m.geom_conaffinity[g1])
    )


def test_robot_collides_with_terrain_only(model: mujoco.MjModel) -> None:
    terrain = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    robot = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    colliding = [g for g in robot if _collides(model, g, terrain)]
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in colliding}
    assert {f"{leg}_foot" for leg in LEGS} <= names
    assert set(FALL_GEOM_NAMES) <= names and "torso" in names
    assert all(not _collides(model, a, b) for a in robot for b in robot)


def test_torso_contact_is_detected(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    d.qpos[2] = 0.05  # torso box (half-height 0.08) pushed into the ground
    mujoco.mj_forward(model, d)
    torso = _id(model, mujoco.mjtObj.mjOBJ_GEOM, "torso")
    assert torso in d.contact.geom[: d.ncon]


def test_foot_contact_settings(model: mujoco.MjModel) -> None:
    opts = SimOptions()
    for leg in LEGS:
        g = _id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
        assert model.geom_priority[g] == 1
        assert model.geom_condim[g] == opts.foot_condim
        np.testing.assert_allclose(model.geom_friction[g], opts.foot_friction)
        np.testing.assert_allclose(model.geom_solref[g], opts.foot_solref)
        np.testing.assert_allclose(model.geom_solimp[g][:3], opts.foot_solimp)


# --- options --------------------------------------------------------------------------------


def test_options_are_applied() -> None:
    o = SimOptions(
        timestep=0.004,
        integrator="Euler",
        cone="pyramidal",
        impratio=1.0,
        iterations=7,
        ls_iterations=9,
        foot_condim=6,
        foot_solref=(0.01, 1.0),
        joint_armature=0.05,
        joint_damping=0.5,
    )
    m = build_model(options=o)
    assert m.opt.timestep == 0.004
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert (m.opt.iterations, m.opt.ls_iterations) == (7, 9)
    assert m.geom_condim[_id(m, mujoco.mjtObj.mjOBJ_GEOM, "FL_foot")] == 6
    np.testing.assert_allclose(m.dof_armature[6:], 0.05)
    np.testing.assert_allclose(m.dof_damping[6:], 0.5)
    np.testing.assert_allclose(m.dof_armature[:6], 0.0)  # the free joint has none


def test_defaults_are_the_measured_choice() -> None:
    o = SimOptions()
    assert (o.timestep, o.integrator, o.cone) == (0.002, "implicitfast", "elliptic")
    assert (o.impratio, o.iterations, o.ls_iterations, o.foot_condim) == (100.0, 100, 50, 3)
    m = build_model()
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC


# --- sensors --------------------------------------------------------------------------------


def test_sensor_layout(model: mujoco.MjModel) -> None:
    slices = sensor_slices(model)
    assert list(slices) == list(SENSOR_NAMES)
    dims = {"imu_quat": 4, "imu_gyro": 3, "imu_accel": 3}
    dims |= {f"{leg}_foot_pos": 3 for leg in LEGS} | {f"{leg}_foot_force": 4 for leg in LEGS}
    dims |= {"fall_torso": 1} | {f"fall_{leg}_knee": 1 for leg in LEGS}
    assert {k: s.stop - s.start for k, s in slices.items()} == dims
    assert sum(dims.values()) == model.nsensordata
    assert sensor_slice(model, "FR_foot_force") == slices["FR_foot_force"]
    with pytest.raises(ConfigError, match="sensor name"):
        sensor_slice(model, "nope")


# joint_pd's Kp 400 / Kd 8 rather than 300 / 5: with 300 / 5 the published-mass robot sags
# 15.5 mm and dips 19.8 mm while landing, within the 2 cm bound by only 0.2 mm (a test that would
# flip on noise); 400 / 8 sags 11.4 mm and dips 13.7 mm.
def _pd(m: mujoco.MjModel, d: mujoco.MjData, q_des: np.ndarray) -> None:
    d.ctrl[:] = joint_pd(d, q_des)


def test_home_keyframe_feet_just_touch(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    np.testing.assert_allclose(d.qpos[7:], np.tile([0.0, 1.04, -1.8], 4))
    np.testing.assert_array_equal(HOME_JOINT_POS, np.tile([0.0, 1.04, -1.8], 4))
    np.testing.assert_allclose(d.qpos[3:7], (1, 0, 0, 0))
    assert np.all(d.ctrl == 0.0)
    mujoco.mj_forward(model, d)
    for leg in LEGS:
        sole = d.site(f"{leg}_foot").xpos[2] - 0.036
        assert -1.5e-3 <= sole <= 0.0, f"{leg} sole at {sole * 1e3:.2f} mm"
    assert d.qpos[2] == pytest.approx(0.4635, abs=1.5e-3)


def test_standing_under_joint_pd_holds_height_for_5_s(model: mujoco.MjModel) -> None:
    d = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, d, 0)
    z0 = d.qpos[2]
    slices = sensor_slices(model)
    n = round(5.0 / model.opt.timestep)
    z = np.empty(n)
    up_z = np.empty(n)
    for i in range(n):
        _pd(model, d, HOME_JOINT_POS)
        mujoco.mj_step(model, d)
        z[i] = d.qpos[2]
        up_z[i] = d.xmat[1][8]  # world z of the body z axis
    assert np.all(np.abs(z - z0) < 0.02), f"height range {z.min():.4f}..{z.max():.4f}, z0 {z0}"
    tilt = math.degrees(math.acos(min(1.0, up_z.min())))
    assert tilt < 3.0, f"torso tipped by {tilt:.2f}°"
    assert np.linalg.norm(d.qpos[:2]) < 0.03  # no walking off
    # Sensors agree with the state: all feet loaded, the ground carries the weight.
    forces = np.array([d.sensordata[slices[f"{leg}_foot_force"]] for leg in LEGS])
    assert np.all(forces[:, 0] >= 1)  # each foot has a contact
    weight = total_mass(model) * 9.81
    assert -forces[:, 3].sum() == pytest.approx(weight, rel=0.02)  # fz < 0: foot pushes down
    acc = d.sensordata[slices["imu_accel"]]
    assert acc[2] == pytest.approx(9.81, abs=0.2)
    quat = d.sensordata[slices["imu_quat"]]
    np.testing.assert_allclose(abs(quat[0]), 1.0, atol=1e-3)
    np.testing.assert_allclose(d.sensordata[slices["FL_foot_pos"]], d.site("FL_foot").xpos)


# --- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("timestep", 0.0),
        ("timestep", -0.002),
        ("timestep", 0.05),
        ("timestep", float("nan")),
        ("timestep", "0.002"),
        ("integrator", "euler"),
        ("cone", "circular"),
        ("impratio", 0.5),
        ("solver", "LBFGS"),
        ("iterations", 0),
        ("iterations", 2.5),
        ("iterations", True),
        ("ls_iterations", -1),
        ("tolerance", -1e-9),
        ("foot_condim", 1),
        ("foot_friction", (0.8, 0.02)),
        ("foot_friction", (0.0, 0.02, 0.0001)),
        ("foot_solref", (0.001, 1.0)),  # timeconst below 2·dt
        ("foot_solref", (0.01, 0.0)),
        ("foot_solimp", (0.95, 0.9, 0.001)),  # dmin > dmax
        ("foot_solimp", (0.9, 1.0, 0.001)),
        ("joint_armature", -0.01),
        ("joint_damping", 100.0),
    ],
)
def test_invalid_sim_options_raise_config_error(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field) as info:
        SimOptions(**{field: value})  # type: ignore[arg-type]
    assert isinstance(info.value, QuadgaitError)


def test_invalid_mass_model_and_terrain_raise_config_error() -> None:
    with pytest.raises(ConfigError, match="mass_model"):
        build_mjcf(mass_model="heavy")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="terrain"):
        build_mjcf(object())  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="options"):
        build_mjcf(options={"timestep": 0.002})  # type: ignore[arg-type]


def test_terrain_that_does_not_compile_raises_config_error() -> None:
    class Broken(FlatHField):
        def mjcf_worldbody(self) -> str:
            return '<geom name="terrain" type="hfield" hfield="missing"/>'

    with pytest.raises(ConfigError, match="terrain"):
        build_model(Broken())


def test_sim_options_are_frozen() -> None:
    o = SimOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.timestep = 0.004  # type: ignore[misc]


# --- benchmark smoke test -------------------------------------------------------------------


def test_bench_physics_smoke(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from training import bench_physics

    out = tmp_path / "bench.json"
    argv = ["--quick", "--candidates", "base", "--repeats", "1", "--timing-steps", "20"]
    assert bench_physics.main([*argv, "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    rows = {(r["candidate"], r["terrain"]): r for r in payload["results"]}
    assert set(rows) == {(c, t) for c in ("ref", "base") for t in ("flat", "hfield")}
    for r in rows.values():
        assert r["us_per_step"] > 0 and math.isfinite(r["crouch_pos_err_mm"])
        assert not r["stand_unstable"]
    assert rows[("ref", "flat")]["crouch_pos_err_mm"] == 0.0
    assert "| candidate |" in capsys.readouterr().out
    assert bench_physics.main(["--candidates", "nope"]) == 2


def test_fall_sensors_count_torso_and_knee_contacts(model: mujoco.MjModel) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    slices = sensor_slices(model)
    assert data.sensordata[slices["fall_torso"]][0] == 0
    # Torso on the ground: lowered until its box touches the plane.
    data.qpos[2] = 0.05
    mujoco.mj_forward(model, data)
    assert data.sensordata[slices["fall_torso"]][0] > 0
