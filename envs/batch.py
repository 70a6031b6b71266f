"""N robots simulated side by side, each on its own course: one parallel call of
``envs._core.BatchController.advance`` runs every robot's control steps and MuJoCo steps for a
whole decision period.

How the physics is stepped, and why: each robot has its own ``MjModel`` and ``MjData``, and
``advance`` calls MuJoCo's ``mj_step`` (by its C address) after each control step, one robot per
task on the controller's threads. Stepping the physics with ``mujoco.batch.Batch`` instead, and
the controller between its steps, handed the work between two thread pools twice per physics
step and left one pool idle or spinning while the other ran: 57 closed-loop simulated seconds
per second against 65 this way, same settings and session (``quadgait bench env --profile fast
--mpc-tolerance 1e-5``).
``mujoco.batch.Batch`` still measures physics alone (:meth:`BatchSim.physics_batch`).

Per-robot courses: MuJoCo's batch cannot give each simulation its own heightfield data through
per-simulation model fields (``hfield_data`` is not among ``mujoco.batch.MODEL_FIELDS``), so
each robot gets its own ``MjModel``. They share MjData's layout (so one batch can step them all
for the physics-only figure): every course has the same grid (the same extent, width and
resolution: :func:`batch_course` pads each course to :data:`COURSE_X_MAX`) and the same number
of box geoms (:data:`BOX_POOL`; unused boxes are parked under the ground). A model is compiled
without the elevation text (``inline=False``) and the heights are copied in after, which keeps
a reset to tens of milliseconds (``quadgait bench env`` reports it).
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import mujoco
import mujoco.batch
import numpy as np
from numpy.typing import NDArray

from envs import LEG_NAMES, _core
from envs.controller import MAPS, link_inertials
from envs.errors import ConfigError
from envs.height_scan import HeightScanner, ScanConfig, cast_all, fusion_settings
from envs.robot_model import (
    DEFAULT_OPTIONS,
    FALL_GEOM_NAMES,
    HOME_BASE_HEIGHT,
    SimOptions,
    build_model,
    sensor_slices,
)
from envs.sensors import SLIP_SPEED, check_state, noise_rows
from envs.sim import FALL_TILT_DEG
from envs.terrain import Course, FlatSegment, Terrain, random_course

COURSE_X_MAX = 28.0
"""Every batch course ends here [m] (its segments take at least 18 m of it)."""
COURSE_SEGMENT_LENGTH = 18.0
"""Length of segments (and connectors) drawn for a course [m]."""
BOX_POOL = 160
"""Box geoms in every batch model (the most a course of 18 m has drawn is 132)."""
EVAL_SEED_OFFSET = 1_000_000
"""Evaluation course seeds start here; training seeds lie below it (disjoint by construction)."""


def course_seed(split: str, index: int) -> int:
    """The course seed of episode ``index`` of ``split`` ('train' or 'eval')."""
    if not 0 <= index < EVAL_SEED_OFFSET:
        raise ConfigError(f"index must be in [0, {EVAL_SEED_OFFSET}), got {index}")
    if split == "train":
        return index
    if split == "eval":
        return EVAL_SEED_OFFSET + index
    raise ConfigError(f"split must be 'train' or 'eval', got {split!r}")


def batch_course(level: float, seed: int, kinds: Sequence[str] | None = None) -> Terrain:
    """A seeded mixed course at difficulty ``level``, padded to end at :data:`COURSE_X_MAX`."""
    course = (
        random_course(level, seed, COURSE_SEGMENT_LENGTH)
        if kinds is None
        else random_course(level, seed, COURSE_SEGMENT_LENGTH, kinds=kinds)
    )
    used = course.run_up + sum(s.length for s in course.segments)
    course = dataclasses.replace(course, end_pad=COURSE_X_MAX - used)
    return course.build()


def flat_course() -> Terrain:
    """Level ground of the batch grid (for benchmarks)."""
    run_up, end_pad = Course().run_up, 1.0
    flat = FlatSegment(COURSE_X_MAX - run_up - end_pad)
    return Course(segments=(flat,), end_pad=end_pad, name="flat").build()


class _PooledTerrain:
    """A terrain as MJCF fragments with exactly :data:`BOX_POOL` boxes and no inline heights."""

    def __init__(self, terrain: Terrain) -> None:
        if len(terrain.box_centers) > BOX_POOL:
            raise ConfigError(
                f"course has {len(terrain.box_centers)} boxes, more than BOX_POOL = {BOX_POOL}"
            )
        self.terrain = terrain

    def mjcf_asset(self) -> str:
        return self.terrain.mjcf_asset(inline=False)

    def mjcf_worldbody(self) -> str:
        body = self.terrain.mjcf_worldbody()
        parked = [
            f'<geom name="terrain_box_{i}" type="box" pos="0 0 -20" size="0.01 0.01 0.01" '
            'contype="1" conaffinity="1" rgba="0 0 0 0"/>'
            for i in range(len(self.terrain.box_centers), BOX_POOL)
        ]
        return "\n".join([body, *parked])


@functools.cache
def _mj_step_address() -> int:
    """The C address of ``mj_step`` in the MuJoCo library the ``mujoco`` module loaded."""
    library = next(Path(mujoco.__file__).parent.glob("libmujoco.so*"), None) or next(
        Path(mujoco.__file__).parent.glob("*mujoco*.dylib"), None
    )
    if library is None:
        raise ConfigError(f"no MuJoCo library found beside {mujoco.__file__}")
    address = ctypes.cast(ctypes.CDLL(str(library)).mj_step, ctypes.c_void_p).value
    if not address:
        raise ConfigError(f"mj_step not found in {library}")
    return int(address)


def batch_model(terrain: Terrain, options: SimOptions = DEFAULT_OPTIONS) -> mujoco.MjModel:
    """The robot on ``terrain`` with the batch layout (box pool, heights copied in)."""
    model = build_model(_PooledTerrain(terrain), options=options)
    terrain.write_hfield(model)
    return model


class BatchSim:
    """``num_envs`` robots, each on its own course, under one batched controller.

    Each robot has its own ``MjModel`` and ``MjData``; ``envs._core.BatchController.advance``
    steps them, every physics step a control step then ``mj_step``, one robot per parallel
    task. The (N, ·) arrays :attr:`qpos`, :attr:`qvel`, :attr:`ctrl`, :attr:`sensordata` and
    :attr:`time` are the batch's state as numpy sees it: a write to ``qpos``, ``qvel`` or
    ``ctrl`` takes effect at the next step, and every step refreshes them.

    Args:
        num_envs: N ≥ 1.
        nthread: threads of :meth:`physics_batch` (0: every core); the controller's own steps
            run on every core.
        options: physics options; their timestep is also the controller's step.
        map: what the controllers plan on: ``"exact"`` (each robot's course) or ``"perceived"``
            (maps built from height scans, :mod:`envs.height_scan`): each robot is scanned at
            its reset (``scan.startup_scans`` times) and then every ``1 / scan.rate_hz`` s;
            :meth:`step` splits its steps at the scans, so a decision period longer than the
            scan period is scanned within.
        scan: the sensor model (None: :class:`ScanConfig`'s defaults).
        scan_seed: seeds the scans' noise (robot i draws from its own child stream).
        state: what the controllers read: ``"exact"`` (the simulator's state) or
            ``"estimated"`` (as on a robot: the IMU and encoders with ``sensor_noise`` times
            :data:`envs.sensors.NOISE_SIGMAS`, drawn from ``noise_seed``'s streams, and the
            torso's position and velocity from the state estimator, ``envs._core``'s
            ``BatchController(estimate_state=True)``, its stance flags the planned feet whose
            contact sensors read touch). The observation, the rules and the
            steering read it too (:meth:`reads`); the rewards and the falls are the
            simulator's. On a perceived map the scans land in the estimate's frame.
        controller_kwargs: passed to ``envs._core.BatchController`` (``mpc_hz``, ``reference``,
            ``stagger``…).
    """

    def __init__(
        self,
        num_envs: int,
        *,
        nthread: int = 0,
        options: SimOptions = DEFAULT_OPTIONS,
        map: str = "exact",
        scan: ScanConfig | None = None,
        scan_seed: int = 0,
        state: str = "exact",
        sensor_noise: float = 1.0,
        noise_seed: int = 0,
        **controller_kwargs: Any,
    ) -> None:
        if num_envs < 1:
            raise ConfigError(f"num_envs must be ≥ 1, got {num_envs}")
        if map not in MAPS:
            raise ConfigError(f"map must be one of {', '.join(MAPS)}, got {map!r}")
        check_state(state, sensor_noise)
        self.estimated = state == "estimated"
        self.sensor_noise = float(sensor_noise)
        self.noise_rngs = [
            np.random.default_rng(s)
            for s in np.random.SeedSequence([noise_seed, 31]).spawn(num_envs)
        ]
        self.scan_config: ScanConfig | None = None
        if map == "perceived":
            self.scan_config = scan or ScanConfig()
            controller_kwargs = {
                "map": map,
                **fusion_settings(self.scan_config),
                **controller_kwargs,
            }
        self.scanners: list[HeightScanner | None] = [None] * num_envs
        self.scans = 0
        """Scans fused so far, all robots together."""
        self.scan_rngs = [
            np.random.default_rng(s) for s in np.random.SeedSequence(scan_seed).spawn(num_envs)
        ]
        self.num_envs = num_envs
        self.nthread = nthread
        self.options = options
        self.terrains: list[Terrain] = [flat_course() for _ in range(num_envs)]
        self.models: list[mujoco.MjModel] = [batch_model(t, options) for t in self.terrains]
        self.datas: list[mujoco.MjData] = [mujoco.MjData(m) for m in self.models]
        template = self.models[0]
        self.dt = float(template.opt.timestep)
        self.qpos = np.zeros((num_envs, template.nq))
        self.qvel = np.zeros((num_envs, template.nv))
        self.ctrl = np.zeros((num_envs, template.nu))
        self.sensordata = np.zeros((num_envs, template.nsensordata))
        self.time = np.zeros(num_envs)
        self._com = np.zeros((num_envs, 3))
        slices = sensor_slices(template)
        self._fall_columns = [slices[f"fall_{g}"].start for g in FALL_GEOM_NAMES]
        self.torso = template.body("body").id
        self.key = template.key("home").id
        masses, coms, inertias = link_inertials(template)
        self.mass = float(np.sum(template.body_mass))
        if self.estimated:
            controller_kwargs = {
                "estimate_state": True,
                "accel_sensor": slices["imu_accel"].start,
                "slip_speed": SLIP_SPEED,
                "contact_sensors": [slices[f"{leg}_foot_force"].start for leg in LEG_NAMES],
                **controller_kwargs,
            }
        self.controller = _core.BatchController(
            masses,
            coms,
            inertias,
            num_envs,
            sim_dt=self.dt,
            fall_sensors=self._fall_columns,
            fall_tilt_deg=FALL_TILT_DEG,
            **controller_kwargs,
        )
        self.read_qpos = self.qpos.copy()
        self.read_qvel = self.qvel.copy()
        self.controller.set_mj_step(_mj_step_address())
        self.commands = np.zeros((num_envs, 4))
        self.commands[:, 3] = 0.46
        self.ok = np.ones(num_envs, dtype=bool)
        self.scan_every = (
            max(1, round(1.0 / (self.scan_config.rate_hz * self.dt)))
            if self.scan_config is not None
            else 0
        )
        self._until_scan = self.scan_every
        for i in range(num_envs):
            self.reset(i, self.terrains[i])

    def reset(self, i: int, terrain: Terrain, gait: str = "trot", x0: float = 0.0) -> None:
        """Puts robot ``i`` on ``terrain`` at ``(x0, 0)`` in the home pose with a fresh
        controller."""
        if terrain is not self.terrains[i]:
            self.terrains[i] = terrain
            self.models[i] = batch_model(terrain, self.options)
            self.datas[i] = mujoco.MjData(self.models[i])
        model, data = self.models[i], self.datas[i]
        mujoco.mj_resetDataKeyframe(model, data, self.key)
        feet_x = np.array([0.27, 0.27, -0.33, -0.33]) + x0
        feet = np.column_stack((feet_x, [0.166, -0.166, 0.166, -0.166]))
        floor = float(terrain.height(feet, outside="clamp").max())
        data.qpos[0] = x0
        data.qpos[2] = floor + HOME_BASE_HEIGHT
        mujoco.mj_forward(model, data)
        self.controller.attach(i, model, data, self.torso)
        self.qpos[i], self.qvel[i], self.ctrl[i] = data.qpos, data.qvel, data.ctrl
        self.sensordata[i], self.time[i] = data.sensordata, data.time
        self._com[i] = data.subtree_com[self.torso]
        # The estimator starts from the known pose at rest.
        self.read_qpos[i], self.read_qvel[i] = data.qpos, data.qvel
        t = terrain
        self.controller.reset(
            i,
            np.ascontiguousarray(t.heights),
            (t.x_min, t.y_min),
            (t.dx, t.dy),
            np.ascontiguousarray(t.box_centers, dtype=np.float64).reshape(-1, 3),
            np.ascontiguousarray(t.box_half_sizes, dtype=np.float64).reshape(-1, 3),
            gait=gait,
            map_prior_height=float(terrain.height(data.qpos[None, :2], outside="clamp")[0]),
        )
        self.ok[i] = True
        if self.scan_config is not None:
            # A fresh scanner: this model, and the drift of a new episode starting at zero.
            self.scanners[i] = HeightScanner(model, self.scan_config)
            for _ in range(self.scan_config.startup_scans):
                self.perceive(i)

    def perceive(self, i: int) -> None:
        """Scans robot ``i`` now and fuses the scan into its controller's perceived map."""
        scanner = self.scanners[i]
        if scanner is None:
            raise ConfigError("this BatchSim plans on the exact map (map='exact'): nothing to scan")
        points = scanner.scan(self.datas[i], self.scan_rngs[i])
        origin = scanner.last_origin
        offset = self.frame_offsets()[i]
        # The hits land where the robot believes it is: its map and its estimate share a frame.
        points += offset  # NaN rows (no return) stay NaN
        self.controller.perceive(i, points, None if origin is None else origin + offset)
        self.scans += 1

    def perceive_all(self) -> None:
        """Scans every robot now and fuses each scan into its controller's perceived map, as
        :meth:`perceive` for each robot in turn gives (each robot draws from its own stream),
        with the rays of all robots cast in one parallel call (``ScanConfig.backend="rust"``)
        and the fusions in another."""
        scanners = [s for s in self.scanners if s is not None]
        if len(scanners) != self.num_envs:
            raise ConfigError("this BatchSim plans on the exact map (map='exact'): nothing to scan")
        rngs = self.scan_rngs
        rays = [s.rays(d, rng) for s, d, rng in zip(scanners, self.datas, rngs, strict=True)]
        dists = cast_all(scanners, self.datas, rays)
        points = np.empty((self.num_envs, scanners[0].num_rays, 3))
        origins = np.empty((self.num_envs, 3))
        for i, (s, (o, v), dist) in enumerate(zip(scanners, rays, dists, strict=True)):
            points[i] = s.hits(o, v, dist, rngs[i])
            origins[i] = o if s.last_origin is None else s.last_origin
        offsets = self.frame_offsets()
        points += offsets[:, None, :]
        origins += offsets
        self.controller.perceive_all(points, origins)
        self.scans += self.num_envs

    def step(self, steps: int = 1) -> NDArray[np.bool_]:
        """``steps`` physics steps of every robot under :attr:`commands` (each a controller
        step, then ``mj_step``); returns ``ok`` (N,): False for a robot whose controller has
        failed (its torques are zero). The controller also tallies each robot's work and
        falls (:meth:`tallies`). With a perceived map, every robot is scanned each
        ``scan_every`` steps, the steps split there (``advance`` runs in Rust and cannot call
        the scanner)."""
        if self.scan_config is None:
            return self._advance(steps)
        stepped = 0
        while stepped < steps:
            if self._until_scan <= 0:
                self.perceive_all()
                self._until_scan = self.scan_every
            k = min(self._until_scan, steps - stepped)
            self._advance(k)
            stepped += k
            self._until_scan -= k
        return self.ok

    def _advance(self, steps: int) -> NDArray[np.bool_]:
        noise = noise_rows(self.noise_rngs, steps, self.sensor_noise) if self.estimated else None
        self.ok = self.controller.advance(
            steps,
            self.commands,
            self.qpos,
            self.qvel,
            self.ctrl,
            self.sensordata,
            self._com,
            self.time,
            noise,
        )
        if self.estimated and steps > 0:
            self.read_qpos, self.read_qvel = self.controller.read_state()
        return self.ok

    def frame_offsets(self) -> NDArray[np.float64]:
        """(N, 3) each robot's believed torso position minus its true one [m]: zeros on the
        simulator's state."""
        if not self.estimated:
            return np.zeros((self.num_envs, 3))
        offsets: NDArray[np.float64] = self.read_qpos[:, :3] - self.qpos[:, :3]
        return offsets

    def reads(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """What the robots know of themselves: ``qpos`` (N, 19), ``qvel`` (N, 18) and the
        centres of mass (N, 3) as their controllers read them (``state="estimated"``: the
        measured state at the last control step, one physics step before the simulator's, the
        centre of mass moved with the estimate's error; else the simulator's)."""
        if not self.estimated:
            return self.qpos, self.qvel, self._com
        return self.read_qpos, self.read_qvel, self._com + self.frame_offsets()

    def physics_batch(self) -> mujoco.batch.Batch:
        """A ``mujoco.batch.Batch`` over the same models, in the robots' current states (for
        physics-only measurements)."""
        batch = mujoco.batch.Batch(self.models[0], self.num_envs, nthread=self.nthread)
        batch.set_models(self.models)
        batch.bind("qpos")[:] = self.qpos
        batch.bind("qvel")[:] = self.qvel
        batch.bind("ctrl")[:] = self.ctrl
        return batch

    def tallies(self) -> dict[str, NDArray[Any]]:
        """Per robot since its reset, tallied by the controller at every :meth:`step`:
        ``fallen`` (latched: a fall sensor reading contact, the torso tipped past
        :data:`envs.sim.FALL_TILT_DEG`, or a failed controller),
        ``positive_work_j`` [J] and ``torque_sq_s`` [N²·m²·s] (work stops counting at a fall)."""
        return self.controller.tallies()

    def com(self) -> NDArray[np.float64]:
        """(N, 3) whole-robot centres of mass [m, world]."""
        return self._com
