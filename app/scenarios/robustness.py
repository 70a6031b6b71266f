"""``robustness``: how far the controller holds off its nominal model, one perturbation at a time
and then all together.

Protocol (one trial): a course of a benchmark family (``paper``: 5 m flat, a 15–30° inclined
uneven stretch, 5 m flat; ``mixed``: three segments of sine, incline, stairs and rocks), seeded,
walked by one arm, a gait at its nominal speed (trot 0.5 m/s, bound 1 m/s), the paper's stall
timer (``stall_timer``: bound, switching to trot when the progress over T falls below ε, with the
benchmark's tuned T, ε and grace period, :data:`STALL_TIMER`; it reads the position the
controller reads, so the estimate under ``estimated_state``) or the shipped learned selector
(``policies.SHIPPED_NAME``, :data:`SHIPPED_POLICY`, run by the controller itself every decision
period on the observation of the state it reads, as ``quadgait run --selector`` does), by the
benchmark's controller (terrain-aware reference, octagonal friction pyramid, 8 cm foothold
search), steering back to the course's centre line. The controller is built from the nominal
model; the perturbation changes the simulated robot after that, so the controller does not know
it:

- ``mass`` (every link's mass and inertia scaled), ``payload`` (10 kg 10 cm ahead of the
  torso's centre of mass), ``com_offset`` (the torso's centre of mass moved along x [m]),
  ``inertia`` (the torso's inertia scaled);
- ``friction``: the feet's sliding friction μ (the MPC assumes its own μ = 0.6; with
  ``--friction-estimate`` the controller lowers it when loaded stance feet slide, cells reported
  apart);
- ``motor``: every actuator's torque scaled (weaker motors); ``joint_damping`` [N·m·s/rad] and
  ``joint_friction`` [N·m] added to every leg joint;
- ``sensor_noise``: Gaussian noise on what the controller reads, times :data:`NOISE_SIGMAS`
  (an IMU-grade attitude and gyro, joint encoders, a velocity estimate);
  ``velocity_bias``: the estimated forward velocity off by this much [m/s];
- ``estimated_state``: the controller reads the torso position and velocity of a Kalman
  filter (``envs._core.StateEstimator``: accelerometer prediction, leg kinematics and
  stance-leg odometry, the gait's planned contacts as stance flags) instead of MuJoCo's; the
  filter and the controller read the IMU's attitude and rate, the accelerometer (the torso's
  ``imu_accel`` sensor) and the joint encoders with the sensor noise of this level (0: exact
  sensors); a stance leg whose odometry is off the predicted velocity by more than
  ``--slip-speed`` (:data:`SLIP_SPEED`) is left out of the update;
- ``latency_ms``: the torque applied is the one computed from the state this long ago; the
  controller is told the nominal delay and predicts the state forward by it
  (``latency_compensation_s``) unless the trial turns that off;
- ``pushes``: a horizontal push of this many newtons for 0.1 s in a random direction every
  2–4 s;
- ``all``: :data:`ALL_TOGETHER`, every perturbation at once.

The controller plans on the course itself unless ``--map perceived`` (a map fused from a
simulated height scan, ``envs.height_scan``, with ``--map-noise``, ``--map-dropout``,
``--map-drift``). Under ``estimated_state`` the scans are fused where the estimate puts the
robot (each hit shifted by the estimate's position error, ``Sim.perceive``'s
``frame_offset``), and the filter's ground is that map's: the controller's map and its
position then drift together, as a robot's own map does, where the exact map stays in the
world's frame however far the estimate drifts from it.

Success: the centre of mass reaches the course's goal without a fall within the family's time
limit. The summary gives each cell's success rate (10 seeds by default) and, per perturbation,
the levels where it is below 90 %.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from app.scenarios.common import STEER_EVERY, run_sweep, steer_yaw_rate
from envs import _core
from envs.controller import GAIT_SPEEDS
from envs.controller_options import add_map_arguments
from envs.errors import ConfigError, QuadgaitError
from envs.executor import rate, spec_from_args
from envs.families import family
from envs.files import pyplot, save_figure
from envs.height_scan import map_scan
from envs.robot_model import FOOT_RADIUS, SimOptions
from envs.sensors import NOISE_SIGMAS, SLIP_SPEED
from envs.sim import NOMINAL_HEIGHT, Sim, fallen
from policies import SHIPPED_DIR, SHIPPED_NAME

COURSES: tuple[str, ...] = ("paper", "mixed")
GAITS: tuple[str, ...] = ("trot", "bound")
ARMS: tuple[str, ...] = (*GAITS, "stall_timer", SHIPPED_NAME)
"""What walks a course: a fixed gait, the stall timer or the shipped policy choosing the gait."""
SHIPPED_POLICY = SHIPPED_DIR / f"{SHIPPED_NAME}.safetensors"
"""The shipped policy arm's file (exported for the Rust runtime)."""
STALL_TIMER: dict[str, float] = {"window_s": 0.5, "epsilon_m": 0.1, "grace_s": 1.0}
"""The stall timer's settings: the selector benchmark's tuned values for both ``paper`` and
``mixed`` (``reports/selector/tuned.json``, tuned on training seeds; a test keeps them equal)."""
DECISION_S = 0.25
"""How often the stall timer decides [s] (the benchmark's decision period)."""
PERTURBATIONS: dict[str, tuple[float, ...]] = {
    "nominal": (0.0,),
    "mass": (0.8, 1.2),
    "payload": (10.0,),
    "com_offset": (-0.03, 0.03),
    "inertia": (0.7, 1.3),
    "friction": (0.4, 0.5, 0.6, 0.8, 1.2),
    "motor": (0.8,),
    "joint_damping": (0.5, 2.0),
    "joint_friction": (0.5, 2.0),
    "sensor_noise": (1.0, 2.0),
    "velocity_bias": (0.1, 0.2),
    "estimated_state": (0.0, 1.0),
    "latency_ms": (0.0, 5.0, 10.0, 20.0),
    "pushes": (100.0,),
    "all": (1.0,),
}
"""Each perturbation's levels, mildest first."""
ALL_TOGETHER: dict[str, float] = {
    "mass": 1.2,
    "com_offset": 0.03,
    "inertia": 1.3,
    "friction": 0.6,
    "motor": 0.8,
    "joint_damping": 0.5,
    "joint_friction": 0.5,
    "sensor_noise": 1.0,
    "velocity_bias": 0.1,
    "latency_ms": 10.0,
    "pushes": 100.0,
}
"""The ``all`` cell: a moderate level of every perturbation at once."""
PAYLOAD_OFFSET_M = 0.10
PUSH_DURATION_S = 0.1
SUCCESS_TARGET = 0.9
Cell = tuple[str, str, str, float, bool, str, bool]
"""A summary cell: course, gait, perturbation, level, latency compensation, map."""


@dataclass(frozen=True)
class RobustnessTrial:
    """One course walked under one perturbation."""

    course: str
    gait: str
    perturbation: str
    level: float
    seed: int
    latency_compensation: bool = True
    """Whether the controller is told the trial's latency and predicts the state forward by it."""
    map: str = "exact"
    """What the controller plans on: ``exact`` (the course) or ``perceived`` (a height scan's
    map, :mod:`envs.height_scan`, scan noise seeded by the trial's seed; under
    ``estimated_state`` fused in the estimate's frame, :meth:`envs.sim.Sim.perceive`)."""
    map_noise: float = 0.02
    map_dropout: float = 0.01
    map_drift: float = 0.0
    slip_speed: float = SLIP_SPEED
    """``estimated_state``'s slip rejection [m/s] (``StateEstimator``'s ``slip_speed``; 0:
    off): a stance leg whose odometry disagrees with the predicted velocity by more is left out
    of the filter's update."""
    friction_estimate: bool = False
    """Whether the controller lowers the μ it plans with when loaded stance feet slide
    (``make_controller``'s ``friction_estimate``, ``quadgait::friction``)."""


def settings(p: RobustnessTrial) -> dict[str, float]:
    """The perturbations in force in trial ``p`` (name → level)."""
    if p.perturbation == "all":
        return dict(ALL_TOGETHER)
    if p.perturbation == "nominal":
        return {}
    return {p.perturbation: p.level}


def perturb_model(model: mujoco.MjModel, torso: int, s: dict[str, float]) -> None:
    """Applies the model errors of ``s`` to ``model`` (after the controller was built)."""
    if "mass" in s:
        model.body_mass[1:] *= s["mass"]
        model.body_inertia[1:] *= s["mass"]
    if "payload" in s:
        m, extra = float(model.body_mass[torso]), s["payload"]
        shift = extra * PAYLOAD_OFFSET_M / (m + extra)  # the torso's CoM moves towards it
        model.body_ipos[torso, 0] += shift
        model.body_mass[torso] = m + extra
        # Parallel axes, the payload a point: about y and z it adds m d² (both parts' offsets).
        arm = m * shift**2 + extra * (PAYLOAD_OFFSET_M - shift) ** 2
        model.body_inertia[torso, 1:] += arm
    if "com_offset" in s:
        model.body_ipos[torso, 0] += s["com_offset"]
    if "inertia" in s:
        model.body_inertia[torso] *= s["inertia"]
    if "motor" in s:
        model.actuator_gear[:, 0] *= s["motor"]
    if "joint_damping" in s:
        model.dof_damping[6:] += s["joint_damping"]
    if "joint_friction" in s:
        model.dof_frictionloss[6:] += s["joint_friction"]
    if "mass" in s or "payload" in s:
        update_subtree_masses(model)


def update_subtree_masses(model: mujoco.MjModel) -> None:
    """Recomputes ``body_subtreemass`` from ``body_mass``.

    MuJoCo derives it when the model is compiled and does not update it when ``body_mass`` is
    written, and ``data.subtree_com`` (the goal test) divides by it: with every mass scaled by
    0.8 and the old subtree mass, the robot's centre of mass read 0.8 of its true x, so the
    trot under mass −20 % walked past the goal and off the course's end (a "fall" at 11.07 m
    of 12.5, measured: the torso at 13.85 m). The rest of the physics does not read it.
    """
    subtree = model.body_mass.copy()
    for body in range(model.nbody - 1, 0, -1):  # a parent's index is below its children's
        subtree[model.body_parentid[body]] += subtree[body]
    model.body_subtreemass[:] = subtree


def measured(
    data: mujoco.MjData, s: dict[str, float], rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The state the controller reads: the simulator's, with the sensor errors of ``s``."""
    qpos, qvel = data.qpos.copy(), data.qvel.copy()
    k = s.get("sensor_noise", 0.0) or s.get("estimated_state", 0.0)
    if k:
        axis = rng.normal(0.0, k * NOISE_SIGMAS["attitude_rad"], 3)
        angle = float(np.linalg.norm(axis))
        turn = np.zeros(4)
        mujoco.mju_axisAngle2Quat(turn, axis / max(angle, 1e-12), angle)
        mujoco.mju_mulQuat(qpos[3:7], qpos[3:7].copy(), turn)
        qpos[7:] += rng.normal(0.0, k * NOISE_SIGMAS["joint_rad"], 12)
        qvel[:3] += rng.normal(0.0, k * NOISE_SIGMAS["velocity_mps"], 3)
        qvel[3:6] += rng.normal(0.0, k * NOISE_SIGMAS["gyro_radps"], 3)
        qvel[6:] += rng.normal(0.0, k * NOISE_SIGMAS["joint_velocity_radps"], 12)
    if "velocity_bias" in s:
        yaw = math.atan2(
            2 * (qpos[3] * qpos[6] + qpos[4] * qpos[5]), 1 - 2 * (qpos[5] ** 2 + qpos[6] ** 2)
        )
        qvel[0] += s["velocity_bias"] * math.cos(yaw)
        qvel[1] += s["velocity_bias"] * math.sin(yaw)
    return qpos, qvel


class EstimatedBase:
    """The torso position and velocity the controller reads under ``estimated_state``: a
    :class:`envs._core.StateEstimator` fed, each step, the noisy IMU (attitude, rate and the
    ``imu_accel`` sensor) and encoders, the contacts the controller planned and the ground height
    under the estimated feet. Errors against MuJoCo's state are accumulated for the metrics.

    The ground comes from the map the controller plans on when that is a perceived one (fused
    in the estimate's frame, ``Sim.perceive``'s ``frame_offset``): the estimate and the map
    then share one frame, as on a robot whose only ground is the one it has seen. On the
    exact map it is the course itself (the same grid the controller plans on). ``slip_speed``
    is the filter's slip rejection [m/s] (``StateEstimator``'s; None: off)."""

    def __init__(
        self,
        sim: Sim,
        noise: float,
        rng: np.random.Generator,
        slip_speed: float | None = None,
    ) -> None:
        if sim.ground is None:
            raise ConfigError("estimated_state needs the course's terrain (got flat ground None)")
        self.sim, self.noise, self.rng = sim, noise, rng
        self.slip_speed = slip_speed
        self.ground = sim.ground
        self.perceived = sim.controller.perceived
        self.accel = sim.sensors["imu_accel"]
        self.estimator: _core.StateEstimator | None = None
        self.sq_position = self.sq_velocity = 0.0
        self.max_position = 0.0
        self.steps = 0

    def _accel(self) -> NDArray[np.float64]:
        # After mj_step, sensordata holds the acceleration the step integrated (computed at
        # its start), which is the one that carried the state from the last estimate to now.
        accel = np.array(self.sim.data.sensordata[self.accel], dtype=np.float64)
        if self.noise:
            accel += self.rng.normal(0.0, self.noise * NOISE_SIGMAS["accel_mps2"], 3)
        return accel

    def read(
        self, qpos: NDArray[np.float64], qvel: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``qpos``/``qvel`` as measured, with the torso position and velocity estimated."""
        data = self.sim.data
        contact = [bool(c) for c in self.sim.controller.last_output()["contact"]]
        readings = (qpos[3:7], qvel[3:6], self._accel(), qpos[7:], qvel[6:], contact)
        if self.estimator is None:
            # Started from the known pose at rest (the constructor reads no contacts or ground).
            self.estimator = _core.StateEstimator(
                data.qpos[:3], *readings, np.zeros(4), slip_speed=self.slip_speed
            )
        else:
            # A stance foot's centre sits one radius from the ground along its normal: r / n_z
            # above the ground under it.
            feet_xy = np.ascontiguousarray(self.estimator.feet[:, :2])
            if self.perceived:
                h, n = self.sim.controller.map_height_and_normal(feet_xy)
            else:
                h, n = self.ground.height_and_normal(feet_xy, outside="clamp")
            ground_z = h + FOOT_RADIUS / n[:, 2]
            self.estimator.step(*readings, ground_z, self.sim.dt, ground_normal=n)
        qpos, qvel = qpos.copy(), qvel.copy()
        qpos[:3] = self.estimator.position
        qvel[:3] = self.estimator.velocity
        dp = float(np.linalg.norm(qpos[:3] - data.qpos[:3]))
        self.sq_position += dp**2
        self.sq_velocity += float(np.sum((qvel[:3] - data.qvel[:3]) ** 2))
        self.max_position = max(self.max_position, dp)
        self.steps += 1
        return qpos, qvel

    def metrics(self) -> dict[str, float]:
        """RMS position [m] and velocity [m/s] error over the run, and the largest position
        error [m]."""
        n = max(self.steps, 1)
        return {
            "position_rmse_m": math.sqrt(self.sq_position / n),
            "velocity_rmse_mps": math.sqrt(self.sq_velocity / n),
            "position_error_max_m": self.max_position,
        }


def trial(p: RobustnessTrial) -> dict[str, Any]:
    """Runs one trial; returns its metrics."""
    s = settings(p)
    fam = family(p.course)
    ground = fam.course(p.seed)[0].build()
    defaults = SimOptions()
    mu = s.get("friction", defaults.foot_friction[0])
    latency_s = s.get("latency_ms", 0.0) / 1000.0
    timer = (
        _core.StallTimer(
            STALL_TIMER["window_s"], STALL_TIMER["epsilon_m"], grace_s=STALL_TIMER["grace_s"]
        )
        if p.gait == "stall_timer"
        else None
    )
    policy_config = None
    if p.gait == SHIPPED_NAME:
        from app.run import policy_setup

        _, policy_config = policy_setup(SHIPPED_POLICY)
    gait = (
        timer.gait
        if timer is not None
        else policy_config.start_gait
        if policy_config is not None
        else p.gait
    )
    sim = Sim(
        ground,
        gait=gait,
        reference="terrain_aware",
        friction_faces=8,
        foothold_search=0.08,
        options=SimOptions(foot_friction=(mu, *defaults.foot_friction[1:])),
        log_every=10**9,
        latency_compensation_s=latency_s if p.latency_compensation else 0.0,
        friction_estimate=p.friction_estimate,
        map=p.map,
        scan=map_scan(p.map, p.map_noise, p.map_dropout, p.map_drift),
        scan_seed=p.seed,
    )
    if policy_config is not None:
        sim.controller.set_policy(
            SHIPPED_POLICY,
            list(policy_config.strip),
            policy_config.decision_s,
            [GAIT_SPEEDS[g] for g in policy_config.gaits],
        )
    perturb_model(sim.model, sim.torso, s)
    model, data = sim.model, sim.data
    rng = np.random.default_rng([p.seed, 29])
    delay = round(latency_s / sim.dt)
    estimated = (
        EstimatedBase(
            sim, s["estimated_state"], np.random.default_rng([p.seed, 31]), p.slip_speed or None
        )
        if "estimated_state" in s
        else None
    )
    pending: deque[NDArray[np.float64]] = deque()
    speed = GAIT_SPEEDS[gait]
    every = round(DECISION_S / sim.dt)
    episode_s: Any = fam.env_fields()["episode_s"]
    limit_s = float(episode_s)
    push_at = float(rng.uniform(2.0, 4.0))
    push_until, push_force = -1.0, np.zeros(3)
    yaw_rate = 0.0
    fell = reached = failed = False
    for step in range(round(limit_s / sim.dt)):
        t = float(data.time)
        if step % STEER_EVERY == 0:
            yaw_rate = steer_yaw_rate(data.qpos)
        if "pushes" in s and t >= push_at:
            heading = rng.uniform(0.0, 2.0 * math.pi)
            push_force = s["pushes"] * np.array([math.cos(heading), math.sin(heading), 0.0])
            push_until, push_at = t + PUSH_DURATION_S, t + float(rng.uniform(2.0, 4.0))
        data.xfrc_applied[sim.torso, :3] = push_force if t < push_until else 0.0
        qpos, qvel = measured(data, s, rng)
        try:
            if estimated is not None:
                qpos, qvel = estimated.read(qpos, qvel)
            # The scans land where the controller believes the robot is (its estimate's error
            # added), so that its map and its position share a frame.
            sim.perceive_due(step, qpos[:3] - data.qpos[:3] if estimated is not None else None)
            if timer is not None and step % every == 0:
                choice = timer.update(t, float(qpos[0]))
                if choice != gait:
                    sim.controller.request_gait(choice)
                    gait, speed = choice, GAIT_SPEEDS[choice]
            tau = sim.controller.step(qpos, qvel, (speed, 0.0, yaw_rate, NOMINAL_HEIGHT))
        except QuadgaitError:
            failed = True  # the controller refused the state: the robot is lost
            break
        pending.append(tau)
        # The torque computed `delay` steps ago; until there is one, the oldest computed.
        data.ctrl[:] = pending.popleft() if len(pending) > delay else pending[0]
        mujoco.mj_step(model, data)
        if fallen(model, data, sim.fall_geoms):
            fell = True
            break
        if data.subtree_com[sim.torso][0] >= fam.goal_x:
            reached = True
            break
    return {
        **asdict(p),
        "success": reached and not fell and not failed,
        "fell": fell or failed,
        "time_s": float(data.time),
        "x_reached_m": float(data.subtree_com[sim.torso][0]),
        "goal_x_m": fam.goal_x,
        "stall_fired_s": None if timer is None or timer.fired_at is None else timer.fired_at,
        "policy_decisions": sim.controller.decisions if policy_config is not None else None,
        **(estimated.metrics() if estimated is not None else {}),
    }


def grid(args: argparse.Namespace) -> list[RobustnessTrial]:
    """Every course, gait, perturbation level and seed."""
    levels = getattr(args, "levels", None)
    compensate = not getattr(args, "no_latency_compensation", False)
    first = getattr(args, "first_seed", 0)
    m = getattr(args, "map", "exact")
    noise = getattr(args, "map_noise", RobustnessTrial.map_noise)
    dropout = getattr(args, "map_dropout", RobustnessTrial.map_dropout)
    drift = getattr(args, "map_drift", RobustnessTrial.map_drift)
    map_scan(m, noise, dropout, drift)  # a ConfigError naming a bad option before any trial
    slip = getattr(args, "slip_speed", SLIP_SPEED)
    if not (math.isfinite(slip) and (slip == 0.0 or 1e-6 <= slip <= 1e3)):
        raise ConfigError(f"--slip-speed must be 0 (off) or in [1e-6, 1e3] m/s, got {slip}")
    estimate = getattr(args, "friction_estimate", False)
    return [
        RobustnessTrial(
            course, gait, name, level, seed, compensate, m, noise, dropout, drift, slip, estimate
        )
        for course in args.courses
        for gait in args.gaits
        for name in args.perturbations
        for level in PERTURBATIONS[name]
        if levels is None or any(math.isclose(level, v) for v in levels)
        for seed in range(first, first + args.seeds)
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario's options."""
    parser.add_argument("--courses", nargs="+", choices=COURSES, default=list(COURSES))
    parser.add_argument(
        "--gaits",
        nargs="+",
        choices=ARMS,
        default=list(GAITS),
        help=f"arms: fixed gaits, stall_timer (the paper's rule) or {SHIPPED_NAME} (the "
        "shipped policy); the default runs the gaits",
    )
    parser.add_argument(
        "--perturbations", nargs="+", choices=list(PERTURBATIONS), default=list(PERTURBATIONS)
    )
    parser.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")
    parser.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="the cells' seeds are FIRST_SEED … FIRST_SEED + SEEDS - 1 (default 0; a held-out "
        "set, e.g. 10 with --seeds 10, confirms what was chosen on seeds 0–9)",
    )
    parser.add_argument(
        "--levels",
        nargs="+",
        type=float,
        default=None,
        help="run only these levels of the chosen perturbations (default: all of them)",
    )
    parser.add_argument(
        "--update",
        action="store_true",
        help="rerun only the selected cells in OUT/metrics.json and keep its other trials",
    )
    parser.add_argument(
        "--no-latency-compensation",
        action="store_true",
        help="do not tell the controller the latency (it then acts on the delayed state as is)",
    )
    add_map_arguments(parser)
    parser.add_argument(
        "--slip-speed",
        type=float,
        default=SLIP_SPEED,
        help="estimated_state: drop a stance leg from the filter's update when its odometry "
        f"differs from the predicted velocity by more than this [m/s] (default {SLIP_SPEED:g}; "
        "0: off)",
    )
    parser.add_argument(
        "--friction-estimate",
        action="store_true",
        help="the controller lowers the μ it plans with when loaded stance feet slide (its "
        "cells are reported apart, marked 'friction estimate')",
    )


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Success per cell; per course, gait and perturbation the levels below 90 % (a cell on the
    perceived map is named with `` (perceived map)``)."""
    cells: dict[Cell, list[dict[str, Any]]] = {}
    for t in trials:
        cells.setdefault(cell(t), []).append(t)
    names = list(PERTURBATIONS)

    def order(key: Cell) -> tuple[Any, ...]:
        # The grid's order (course, gait, perturbation, level), whatever order the trials
        # came in (an --update appends its cells); uncompensated cells after the others, the
        # perceived map's after the exact one's, the friction estimate's after those without.
        course, gait, name, level, compensated, m, estimate = key
        rank = names.index(name) if name in names else len(names)
        return (
            not compensated,
            m != "exact",
            estimate,
            COURSES.index(course),
            ARMS.index(gait),
            rank,
            level,
        )

    table: list[dict[str, Any]] = []
    for key in sorted(cells, key=order):
        ts = cells[key]
        c, g, name, level, compensated, m, estimate = key
        row: dict[str, Any] = {
            "course": c,
            "gait": g,
            "perturbation": name,
            "level": level,
            "latency_compensation": compensated,
            "map": m,
            "friction_estimate": estimate,
            "trials": len(ts),
            "success_rate": rate([t["success"] for t in ts]),
            "fall_rate": rate([t["fell"] for t in ts]),
        }
        for metric in ("position_rmse_m", "velocity_rmse_mps", "position_error_max_m"):
            values = [t[metric] for t in ts if metric in t]
            if values:
                row[f"{metric}_mean"] = float(np.mean(values))
        table.append(row)
    below: dict[str, list[float]] = {}
    for row in table:
        if row["success_rate"] < SUCCESS_TARGET:
            name = f"{row['course']}/{row['gait']}/{row['perturbation']}"
            if not row["latency_compensation"]:
                name += " (uncompensated)"
            if row["map"] != "exact":
                name += f" ({row['map']} map)"
            if row["friction_estimate"]:
                name += " (friction estimate)"
            below.setdefault(name, []).append(row["level"])
    return {"cells": table, "below_90": below, "target": SUCCESS_TARGET}


def plot(trials: list[dict[str, Any]], out: Path) -> list[Path]:
    """``robustness.png``: success per perturbation level (rows) and course × gait (columns)."""
    summary = summarize(trials)
    # Cells run without latency compensation (a comparison) are left out of the picture; a
    # perceived map's cells are columns of their own.
    summary["cells"] = [c for c in summary["cells"] if c["latency_compensation"]]
    columns = sorted(
        {(c["course"], c["gait"], c["map"], c["friction_estimate"]) for c in summary["cells"]}
    )
    rows = [(name, level) for name, levels in PERTURBATIONS.items() for level in levels]
    rows = [r for r in rows if any((c["perturbation"], c["level"]) == r for c in summary["cells"])]
    grid_values = np.full((len(rows), len(columns)), np.nan)
    for c in summary["cells"]:
        i = rows.index((c["perturbation"], c["level"]))
        j = columns.index((c["course"], c["gait"], c["map"], c["friction_estimate"]))
        grid_values[i, j] = c["success_rate"]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(2.0 + 1.6 * len(columns), 1.0 + 0.32 * len(rows)))
    image = ax.imshow(grid_values, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    for i in range(len(rows)):
        for j in range(len(columns)):
            if math.isfinite(grid_values[i, j]):
                ax.text(
                    j, i, f"{100 * grid_values[i, j]:.0f}", ha="center", va="center", fontsize=7
                )
    ax.set_xticks(
        range(len(columns)),
        [
            f"{c}\n{g}" + ("" if m == "exact" else f"\n{m} map") + ("\nμ estimate" if e else "")
            for c, g, m, e in columns
        ],
    )
    ax.set_yticks(range(len(rows)), [f"{n} {lv:g}" for n, lv in rows], fontsize=7)
    ax.set_title("success rate [%] under one perturbation at a time")
    fig.colorbar(image, ax=ax, fraction=0.05)
    return [save_figure(fig, out / "robustness.png")]


def cell(t: dict[str, Any]) -> Cell:
    """The cell a trial record belongs to (course, gait, perturbation, level, compensation,
    map, friction estimate; records from before the map option are on the exact map, those
    from before the friction estimate without it)."""
    compensated = bool(t.get("latency_compensation", True))
    m = str(t.get("map", "exact"))
    estimate = bool(t.get("friction_estimate", False))
    return (t["course"], t["gait"], t["perturbation"], float(t["level"]), compensated, m, estimate)


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs the grid; writes ``metrics.json`` and ``robustness.png`` into ``args.out``. With
    ``args.update``, the trials of an existing ``metrics.json`` in cells outside the grid are
    kept, and those of the grid's cells replaced."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = grid(args)
    if not params:
        raise ConfigError("no trials selected (check --perturbations, --levels and --seeds)")
    previous: list[dict[str, Any]] = []
    previous_versions: list[dict[str, Any] | None] = []
    if getattr(args, "update", False):
        path = out / "metrics.json"
        if not path.exists():
            raise ConfigError(f"--update: {path} does not exist (run without --update first)")
        rerun = {cell(asdict(p)) for p in params}
        old = json.loads(path.read_text())
        previous = [t for t in old["trials"] if cell(t) not in rerun]
        previous_versions = [old.get("versions"), *old.get("kept_trials_versions", [])]
    return run_sweep(
        "robustness", trial, params, summarize, plot, out, spec_from_args(args), previous,
        previous_versions,
    )  # fmt: skip
