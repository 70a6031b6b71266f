"""One robot simulated closed loop: the MuJoCo model on a terrain, the Rust controller, an optional
external push on the torso, and a log of what happened. The scenarios (``app.scenarios``) are
built on it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from envs import LEG_NAMES
from envs.controller import MAPS, make_controller
from envs.errors import ConfigError, NonFiniteError, ShapeError
from envs.height_scan import HeightScanner, ScanConfig, fusion_settings
from envs.robot_model import (
    DEFAULT_OPTIONS,
    FALL_GEOM_NAMES,
    MassModel,
    SimOptions,
    build_model,
    sensor_slices,
)
from envs.scene import place_robot
from envs.terrain import Terrain

NOMINAL_HEIGHT = 0.46
"""Commanded torso height above the ground [m] (the home pose)."""
FALL_TILT_DEG = 60.0
"""A torso tipped further than this from upright has fallen [deg]."""


def fallen(model: mujoco.MjModel, data: mujoco.MjData, fall_geoms: set[int]) -> bool:
    """Torso or knee touching the ground, or the torso tipped past :data:`FALL_TILT_DEG`."""
    for i in range(data.ncon):
        c = data.contact[i]
        if c.geom1 in fall_geoms or c.geom2 in fall_geoms:
            return True
    up_z = 1.0 - 2.0 * (data.qpos[4] ** 2 + data.qpos[5] ** 2)  # R[2, 2] from the quaternion
    return bool(up_z < math.cos(math.radians(FALL_TILT_DEG)))


def euler(quat: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4) wxyz quaternions → (N, 3) roll, pitch, yaw [rad] (ZYX)."""
    w, x, y, z = np.atleast_2d(quat).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.column_stack((roll, pitch, yaw))


def quat_from_euler(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """ZYX Euler angles [rad] → wxyz quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


@dataclass
class Log:
    """Samples every ``Sim.log_every`` steps."""

    t: list[float] = field(default_factory=list)
    qpos: list[NDArray[np.float64]] = field(default_factory=list)
    qvel: list[NDArray[np.float64]] = field(default_factory=list)
    gait: list[str] = field(default_factory=list)
    margin: list[float] = field(default_factory=list)
    contact_force: list[float] = field(default_factory=list)
    setpoint: list[tuple[float, float, float]] = field(default_factory=list)
    com: list[NDArray[np.float64]] = field(default_factory=list)

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The log as arrays (``euler`` added: roll, pitch, yaw [rad])."""
        qpos = np.array(self.qpos).reshape(-1, 19)
        return {
            "t": np.array(self.t),
            "qpos": qpos,
            "qvel": np.array(self.qvel).reshape(-1, 18),
            "euler": euler(qpos[:, 3:7]) if len(qpos) else np.zeros((0, 3)),
            "gait": np.array(self.gait),
            "margin": np.array(self.margin),
            "contact_force": np.array(self.contact_force),
            "setpoint": np.array(self.setpoint).reshape(-1, 3),
            "com": np.array(self.com).reshape(-1, 3),
        }


class Sim:
    """The robot on ``ground`` (None: an unbounded plane) under the Rust controller.

    ``lift`` raises the torso above the standing pose [m] (feet ``lift`` above the ground), and
    ``roll_deg``/``pitch_deg`` tilt it, for drops. ``options`` are the physics options (its
    timestep is also the controller's). Controller keyword arguments go to
    :func:`envs.controller.make_controller`.

    ``map="perceived"`` makes the controller plan on a map built from height scans
    (:mod:`envs.height_scan`, sensor model ``scan``, default :class:`ScanConfig`) instead of on
    ``ground`` itself: ``scan.startup_scans`` scans before the first step, then one every
    ``1 / scan.rate_hz`` s, drawn from the sim's own generator seeded by ``scan_seed``. It needs
    a ``ground`` (its extent bounds the map).
    """

    def __init__(
        self,
        ground: Terrain | None,
        *,
        gait: str = "trot",
        x0: float = 0.0,
        lift: float = 0.0,
        roll_deg: float = 0.0,
        pitch_deg: float = 0.0,
        mass_model: MassModel = "published",
        options: SimOptions = DEFAULT_OPTIONS,
        log_every: int = 5,
        map: str = "exact",
        scan: ScanConfig | None = None,
        scan_seed: int = 0,
        **controller_kwargs: Any,
    ) -> None:
        if map not in MAPS:
            raise ConfigError(f"map must be one of {', '.join(MAPS)}, got {map!r}")
        self.ground = ground
        self.model = build_model(ground, mass_model=mass_model, options=options)
        self.data = mujoco.MjData(self.model)
        place_robot(self.model, self.data, ground, x0)
        if lift or roll_deg or pitch_deg:
            self.data.qpos[2] += lift
            self.data.qpos[3:7] = quat_from_euler(
                math.radians(roll_deg), math.radians(pitch_deg), 0.0
            )
            mujoco.mj_forward(self.model, self.data)
        self.scanner: HeightScanner | None = None
        self.scan_rng = np.random.default_rng(scan_seed)
        if map == "perceived":
            if ground is None:
                raise ConfigError(
                    "map='perceived' needs a ground terrain: its extent bounds the perceived map"
                )
            self.scanner = HeightScanner(self.model, scan)
            base_xy = self.data.qpos[None, :2]
            controller_kwargs = {
                **fusion_settings(self.scanner.config),
                "map_prior_height": float(ground.height(base_xy, outside="clamp")[0]),
                **controller_kwargs,
            }
        self.controller = make_controller(
            self.model, ground, gait=gait, map=map, **controller_kwargs
        )
        self.sensors = sensor_slices(self.model)
        self.fall_geoms = {self.model.geom(name).id for name in FALL_GEOM_NAMES}
        self.torso = self.model.body("body").id
        self.dt = float(self.model.opt.timestep)
        self.log_every = log_every
        self.log = Log()
        self.steps = 0
        self.fell = False
        self.peak_contact_force = 0.0
        self.weight = float(self.model.body_subtreemass[self.torso]) * 9.81
        self.scan_every = (
            max(1, round(1.0 / (self.scanner.config.rate_hz * self.dt)))
            if self.scanner is not None
            else 0
        )
        self.scans = 0
        self.perception_times: list[tuple[float, float, int]] = []
        """Per scan: its wall time and its fusion's [s], and its hits (for benchmarks)."""

    def perceive(self, frame_offset: NDArray[np.float64] | None = None) -> None:
        """One height scan fused into the controller's perceived map.

        The scan measures the ground relative to the sensor, so a robot places its hits at its
        *believed* pose: ``frame_offset`` (3,) [m] is the believed torso position minus the true
        one (a state estimate's error), and every hit is shifted by it before fusion. The map
        then lives in the estimate's frame, as a real robot's does, and a drift of the estimate
        moves the map with it instead of setting the two apart. None (or zeros): the true
        frame.

        Raises:
            ConfigError: the Sim plans on the exact map.
            ShapeError: ``frame_offset`` is not (3,). NonFiniteError: it is not finite.
        """
        if self.scanner is None:
            raise ConfigError("this Sim plans on the exact map (map='exact'): nothing to scan")
        offset = None
        if frame_offset is not None:
            offset = np.asarray(frame_offset, dtype=np.float64)
            if offset.shape != (3,):
                raise ShapeError(f"frame_offset must be (3,) [m], got shape {offset.shape}")
            if not np.isfinite(offset).all():
                raise NonFiniteError(f"frame_offset must be finite, got {offset}")
        t0 = time.perf_counter()
        points = self.scanner.scan(self.data, self.scan_rng)
        origin = self.scanner.last_origin
        if offset is not None:
            points += offset  # NaN rows (no return) stay NaN
            if origin is not None:
                origin = origin + offset  # the rays start at the believed sensor too
        t1 = time.perf_counter()
        self.controller.perceive(points, origin)
        t2 = time.perf_counter()
        self.scans += 1
        hits = int(np.count_nonzero(~np.isnan(points[:, 0])))
        self.perception_times.append((t1 - t0, t2 - t1, hits))

    def perceive_due(self, step: int, frame_offset: NDArray[np.float64] | None = None) -> None:
        """The scans due before control step ``step`` (0 first), each fused as by
        :meth:`perceive` with ``frame_offset``: ``scan.startup_scans`` before the first step,
        then one every ``1 / scan.rate_hz`` s; none on the exact map. :meth:`step` calls it;
        a loop that steps the controller itself (``app.scenarios.robustness``) calls it with
        its own step count."""
        if self.scanner is None or step % self.scan_every:
            return
        for _ in range(self.scanner.config.startup_scans if step == 0 else 1):
            self.perceive(frame_offset)

    def foot_contact_force(self) -> float:
        """Vertical ground reaction force on all four feet now [N] (the sensor gives the force
        the foot exerts on the ground)."""
        return float(
            -sum(self.data.sensordata[self.sensors[f"{leg}_foot_force"]][3] for leg in LEG_NAMES)
        )

    def step(
        self,
        command: tuple[float, float, float, float],
        push_world: tuple[float, float, float] | None = None,
    ) -> bool:
        """One physics step under ``command`` (vx, vy, yaw rate, height) with an optional force
        on the torso's centre of mass [N, world frame]; returns whether the robot has fallen."""
        data = self.data
        data.xfrc_applied[self.torso, :3] = push_world if push_world is not None else 0.0
        self.perceive_due(self.steps)
        data.ctrl[:] = self.controller.step(data.qpos, data.qvel, command)
        mujoco.mj_step(self.model, data)
        self.steps += 1
        force = self.foot_contact_force()
        self.peak_contact_force = max(self.peak_contact_force, force)
        if self.steps % self.log_every == 0:
            last = self.controller.last_output()
            log = self.log
            log.t.append(float(data.time))
            log.qpos.append(data.qpos.copy())
            log.qvel.append(data.qvel.copy())
            log.gait.append(self.controller.gait)
            margin = last["support_margin"]
            log.margin.append(math.nan if margin is None else float(margin))
            log.contact_force.append(force)
            log.setpoint.append(self.controller.setpoint() or (math.nan, math.nan, math.nan))
            log.com.append(data.subtree_com[self.torso].copy())
        self.fell = fallen(self.model, data, self.fall_geoms)
        return self.fell

    def run(self, seconds: float, command: tuple[float, float, float, float]) -> bool:
        """Steps ``seconds`` under ``command``; stops early on a fall. Returns whether it fell."""
        return any(self.step(command) for _ in range(round(seconds / self.dt)))
