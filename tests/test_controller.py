"""The Rust MPC controller in closed loop with MuJoCo: short seeded runs (the long acceptance
runs are marked slow) and its handling of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from app.run import RunSpec, run
from envs import _core
from envs.controller import make_controller
from envs.errors import ConfigError, NonFiniteError, QuadgaitError, ShapeError
from envs.kinematics import torque_limits
from envs.robot_model import build_model
from envs.scene import place_robot


@pytest.fixture(scope="module")
def flat_model() -> mujoco.MjModel:
    return build_model()


def test_stand_holds_height_and_attitude(tmp_path: Path) -> None:
    metrics = run(RunSpec(gait="stand", speed=0.0, duration=4.0), tmp_path)
    assert not metrics["fell"]
    assert metrics["max_abs_roll_deg"] < 1.0 and metrics["max_abs_pitch_deg"] < 1.0
    assert metrics["distance_m"] < 0.02
    assert metrics["mpc_fallbacks"] == 0
    assert metrics["max_torque_ratio"] <= 1.0
    for name in ("metrics.json", "pose.png", "forces.png", "gait.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "metrics.json").read_text())["fell"] is False


def test_trot_tracks_the_commanded_speed(tmp_path: Path) -> None:
    metrics = run(RunSpec(gait="trot", speed=0.5, duration=6.0), tmp_path)
    assert not metrics["fell"]
    assert metrics["mean_speed_mps"] == pytest.approx(0.5, rel=0.1)
    assert metrics["max_abs_roll_deg"] < 10 and metrics["max_abs_pitch_deg"] < 10
    assert metrics["mpc_solves"] > 150 and metrics["mpc_fallbacks"] == 0


def test_torques_are_finite_and_within_the_sdk_limits(flat_model: mujoco.MjModel) -> None:
    data = mujoco.MjData(flat_model)
    place_robot(flat_model, data, None)
    controller = make_controller(flat_model, gait="trot")
    for _ in range(1000):
        tau = controller.step(data.qpos, data.qvel, (0.8, 0.0, 0.0, 0.46))
        assert np.all(np.isfinite(tau))
        limits = torque_limits(data.qpos[7:])
        assert np.all(np.abs(tau) <= limits + 1e-9)
        data.ctrl[:] = tau
        mujoco.mj_step(flat_model, data)


def test_standing_height_error_below_a_centimetre(flat_model: mujoco.MjModel) -> None:
    data = mujoco.MjData(flat_model)
    place_robot(flat_model, data, None)
    controller = make_controller(flat_model, gait="stand")
    heights = []
    for step in range(2500):
        data.ctrl[:] = controller.step(data.qpos, data.qvel)
        mujoco.mj_step(flat_model, data)
        if step > 500:
            heights.append(data.qpos[2])
    assert np.abs(np.array(heights) - 0.46).max() < 0.01


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_state_is_a_typed_error(flat_model: mujoco.MjModel, bad: float) -> None:
    data = mujoco.MjData(flat_model)
    place_robot(flat_model, data, None)
    controller = make_controller(flat_model)
    qpos = data.qpos.copy()
    qpos[9] = bad
    with pytest.raises(NonFiniteError, match=r"qpos\[9\]"):
        controller.step(qpos, data.qvel)
    qvel = data.qvel.copy()
    qvel[0] = bad
    with pytest.raises(NonFiniteError, match=r"qvel\[0\]"):
        controller.step(data.qpos, qvel)
    # The controller is still usable after refusing the bad state.
    assert np.all(np.isfinite(controller.step(data.qpos, data.qvel)))


def test_wrong_shapes_are_shape_errors(flat_model: mujoco.MjModel) -> None:
    data = mujoco.MjData(flat_model)
    controller = make_controller(flat_model)
    with pytest.raises(ShapeError, match=r"qpos: expected shape \(19\), got \(18\)"):
        controller.step(data.qpos[:18], data.qvel)
    with pytest.raises(ShapeError, match=r"qvel: expected shape \(18\)"):
        controller.step(data.qpos, np.zeros(19))


def test_invalid_configuration_names_the_field(flat_model: mujoco.MjModel) -> None:
    with pytest.raises(ConfigError, match="mu"):
        make_controller(flat_model, mu=-0.5)
    with pytest.raises(ConfigError, match="horizon"):
        make_controller(flat_model, horizon=0)
    with pytest.raises(ConfigError, match=r"gait.*trot"):
        make_controller(flat_model, gait="moonwalk")
    with pytest.raises(ConfigError, match="mpc_hz"):
        make_controller(flat_model, mpc_hz=0.0)
    with pytest.raises(ConfigError, match="friction_faces"):
        make_controller(flat_model, friction_faces=6)
    with pytest.raises(ConfigError, match="trot_duty"):
        make_controller(flat_model, trot_duty=0.4)
    with pytest.raises(ConfigError, match="tolerance"):
        make_controller(flat_model, mpc_tolerance=0.5)
    with pytest.raises(ConfigError, match=r"foothold_search\.radius"):
        make_controller(flat_model, foothold_search=0.5)
    with pytest.raises(ConfigError, match=r"foothold_search\.radius"):
        make_controller(flat_model, foothold_search=float("nan"))
    controller = make_controller(flat_model)
    data = mujoco.MjData(flat_model)
    place_robot(flat_model, data, None)
    with pytest.raises(ConfigError, match=r"command\.vx"):
        controller.step(data.qpos, data.qvel, (9.0, 0.0, 0.0, 0.46))
    with pytest.raises(QuadgaitError):
        controller.request_gait("hop")


def test_condensed_backend_trots_like_clarabel(flat_model: mujoco.MjModel) -> None:
    """The same 2 s trot under each MPC backend: no fallbacks of either kind, and torso paths
    within a few millimetres (the plans agree to a fraction of a newton)."""
    with pytest.raises(ConfigError, match="mpc_backend"):
        make_controller(flat_model, mpc_backend="qpoases")
    paths = {}
    for backend in _core.MPC_BACKENDS:
        controller = make_controller(flat_model, gait="trot", mpc_backend=backend)
        assert controller.mpc_backend == backend
        data = mujoco.MjData(flat_model)
        place_robot(flat_model, data, None)
        controller.record_mpc_problems(True)
        path = []
        for _ in range(1000):
            data.ctrl[:] = controller.step(data.qpos, data.qvel, (0.5, 0.0, 0.0, 0.46))
            mujoco.mj_step(flat_model, data)
            path.append(data.qpos[:3].copy())
        stats = controller.stats()
        assert stats["mpc_fallbacks"] == 0 and stats["mpc_backend_fallbacks"] == 0
        records = controller.take_mpc_records()
        # One record per solve: 40 + 26 N f32 numbers, N = 10.
        assert len(records) == stats["mpc_solves"] * 4 * (40 + 26 * 10)
        assert controller.take_mpc_records() == b""
        paths[backend] = np.array(path)
    drift = np.abs(paths["condensed"] - paths["clarabel"]).max()
    assert drift < 0.01, drift


def test_gait_request_switches_while_moving(flat_model: mujoco.MjModel) -> None:
    data = mujoco.MjData(flat_model)
    place_robot(flat_model, data, None)
    controller = make_controller(flat_model, gait="stand")
    controller.request_gait("trot")
    for _ in range(400):
        data.ctrl[:] = controller.step(data.qpos, data.qvel, (0.3, 0.0, 0.0, 0.46))
        mujoco.mj_step(flat_model, data)
    assert controller.gait == "trot"
    assert _core.Controller is type(controller)


ACCEPTANCE = [
    ("stand", 0.0, 0.0, "flat", None, 30.0, 10.0),
    ("trot", 0.5, 0.0, "flat", None, 30.0, 20.0),
    ("trot", 1.0, 0.0, "flat", None, 30.0, 20.0),
    ("trot", 1.5, 0.0, "flat", None, 30.0, 20.0),
    ("trot", 0.5, 0.0, "sine", 0.8, 30.0, 20.0),
    ("trot", 0.5, 0.5, "flat", None, 30.0, 20.0),
    ("trot", 0.5, 0.0, "flat", None, 20.0, 20.0),
    ("walk", 0.5, 0.0, "flat", None, 30.0, 20.0),
    ("bound", 1.0, 0.0, "flat", None, 30.0, 20.0),
    ("bound", 2.0, 0.0, "flat", None, 30.0, 20.0),
    ("pace", 0.5, 0.0, "flat", None, 30.0, 20.0),
    ("pronk", 0.5, 0.0, "flat", None, 30.0, 20.0),
]


# The whole matrix takes about 30 s on 2 cores, so it runs by default.
@pytest.mark.parametrize(
    ("gait", "speed", "yaw_rate", "terrain", "difficulty", "mpc_hz", "duration"), ACCEPTANCE
)
def test_acceptance_runs(
    tmp_path: Path,
    gait: str,
    speed: float,
    yaw_rate: float,
    terrain: str,
    difficulty: float | None,
    mpc_hz: float,
    duration: float,
) -> None:
    spec = RunSpec(
        gait=gait,
        speed=speed,
        yaw_rate=yaw_rate,
        terrain=terrain,
        difficulty=difficulty,
        mpc_hz=mpc_hz,
        duration=duration,
    )
    metrics = run(spec, tmp_path)
    assert not metrics["fell"], metrics
    assert metrics["mpc_fallbacks"] == 0
    if speed > 0 and terrain == "flat":
        assert metrics["mean_speed_mps"] == pytest.approx(speed, rel=0.1)
    if yaw_rate:
        assert metrics["mean_yaw_rate_radps"] == pytest.approx(yaw_rate, rel=0.15)


def test_the_terrain_aware_options_run_from_the_command_line(tmp_path: Path) -> None:
    """``quadgait run --reference terrain_aware --friction-faces 8 --foothold-search R``, and
    the ablation switches, reach the controller. On flat ground the search moves no foothold by
    more than its 1 cm re-search step, so the run stays within a few centimetres of the plain
    one."""
    from app.cli import main as cli_main

    common = ["run", "--gait", "trot", "--speed", "0.5", "--duration", "1.0"]
    aware = [
        *common,
        "--reference",
        "terrain_aware",
        "--friction-faces",
        "8",
        "--foothold-search",
        "0.08",
        "--out",
        str(tmp_path / "aware"),
    ]
    assert cli_main(aware) == 0
    searched = json.loads((tmp_path / "aware" / "metrics.json").read_text())
    assert not searched["fell"] and searched["spec"]["foothold_search"] == 0.08
    assert searched["versions"]["mujoco"] and searched["versions"]["rustc"].startswith("rustc ")
    plain = [*aware[:-4], "--foothold-search", "0", "--out", str(tmp_path / "plain")]
    assert cli_main(plain) == 0
    unsearched = json.loads((tmp_path / "plain" / "metrics.json").read_text())
    assert searched["distance_m"] != unsearched["distance_m"]  # the search did run
    assert abs(searched["distance_m"] - unsearched["distance_m"]) < 0.03
    off = [*common, "--no-swing-feedforward", "--no-reach", "--out", str(tmp_path / "off")]
    assert cli_main(off) == 0
    spec = json.loads((tmp_path / "off" / "metrics.json").read_text())["spec"]
    assert not spec["swing_feedforward"] and not spec["reach_for_ground"]
