"""The Spot-class robot as a MuJoCo model, written by this project from ``spot_facts.md``.

Everything here is built from primitive geoms (box, capsule, sphere); no meshes. The numbers
(anchor offsets, axes, ranges, masses, inertias) are those of ``spot_facts.md`` §1–§3, which
trace them to Boston Dynamics' public URDF (via mujoco_menagerie) and the Spot SDK.

Conventions: legs FL, FR, HL, HR; joints per leg hx (abduction, axis x), hy (hip pitch, axis y),
kn (knee, axis y), the same positive axes on both sides (right legs are not mirrored). qpos is
``[base pos (3, world), base quat (4, wxyz, body→world), FL_hx, FL_hy, FL_kn, FR_hx, …, HR_kn]``
(nq = 19), qvel ``[base lin vel (3, world), base ang vel (3, body), 12 joint rates]`` (nv = 18),
ctrl the 12 joint torques [N·m] in joint order (nu = 12). SI units throughout.

Geoms: visual geoms (group 2) never collide. Collision geoms (group 3): the foot spheres, the
torso box ``torso``, and per lower leg a knee capsule ``{LEG}_knee`` and a shin capsule
``{LEG}_shin`` (so a shin cannot pass through a step edge); the upper legs have none, since they
only reach the ground after the torso or a knee has (a fall: :data:`FALL_GEOM_NAMES`).
Collision filtering: the terrain has ``contype = conaffinity = 1``; every robot geom that collides
has ``contype = 0, conaffinity = 1``, so the robot touches the terrain but never itself (no
self-collision pairs to test, and no torso/upper-leg exclusions needed).

The ``home`` keyframe stands the robot on flat ground at z = 0; on other terrain, lift the base by
the ground height under the feet before stepping.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, Literal, Protocol, runtime_checkable

import mujoco
import numpy as np
from numpy.typing import NDArray

from envs import LEG_NAMES
from envs.errors import ConfigError

__all__ = [
    "DEFAULT_OPTIONS",
    "FALL_GEOM_NAMES",
    "FOOT_RADIUS",
    "HOME_BASE_HEIGHT",
    "HOME_JOINT_POS",
    "JOINT_NAMES",
    "JOINT_RANGES",
    "LEG_NAMES",
    "MASS_SCALE_PUBLISHED",
    "SENSOR_NAMES",
    "STAND_KD",
    "STAND_KP",
    "TORQUE_LIMITS",
    "TORSO_BOX_SIZE",
    "MassModel",
    "SimOptions",
    "TerrainLike",
    "build_mjcf",
    "build_model",
    "joint_pd",
    "sensor_slice",
    "sensor_slices",
    "total_mass",
]

MassModel = Literal["published", "urdf"]
Integrator = Literal["Euler", "implicitfast", "implicit", "RK4", "discrete"]
Cone = Literal["pyramidal", "elliptic"]
Solver = Literal["Newton", "CG", "PGS"]

# --------------------------------------------------------------------------------------------
# Geometry and kinematics (spot_facts §1.2), positions in the parent body frame [m].
# --------------------------------------------------------------------------------------------

JOINT_SUFFIXES: Final = ("hx", "hy", "kn")
JOINT_NAMES: Final[tuple[str, ...]] = tuple(
    f"{leg}_{j}" for leg in LEG_NAMES for j in JOINT_SUFFIXES
)
"""The 12 joint (and actuator) names in qpos/ctrl order: FL_hx, FL_hy, FL_kn, FR_hx, …, HR_kn."""

_HIP_POS: Final = {
    "FL": (0.29785, 0.055, 0.0),
    "FR": (0.29785, -0.055, 0.0),
    "HL": (-0.29785, 0.055, 0.0),
    "HR": (-0.29785, -0.055, 0.0),
}
_ULEG_Y: Final = 0.1108  # hy axis offset from the hx axis, + left, − right
_LLEG_POS: Final = (0.025, 0.0, -0.32)  # knee axis in the upper-leg frame
FOOT_POS: Final = (0.0, 0.0, -0.3365)
"""Foot-sphere centre in the lower-leg frame [m]."""
FOOT_RADIUS: Final = 0.036
"""Foot-sphere radius [m]."""

TORSO_BOX_SIZE: Final = (0.85, 0.20, 0.16)
"""Torso box (length x, width y, height z) [m] for collision, visuals and the published-mass
inertia. These are the extents of mujoco_playground's torso collision geometry (two x-cylinders of
radius 0.08 and half-length 0.425 at y = ±0.02: 0.85 × 0.20 × 0.16), the only torso dimensions in
spot_facts; they agree with the caution in spot_facts §1.3(b)."""

# Joint ranges [rad] (spot_facts §2), per leg (hx, hy, kn) as (lower, upper).
_RANGES: Final = {
    "FL": ((-0.785398, 0.785398), (-0.898845, 2.29511), (-2.7929, -0.254402)),
    "FR": ((-0.785398, 0.785398), (-0.898845, 2.24363), (-2.7929, -0.255648)),
    "HL": ((-0.785398, 0.785398), (-0.898845, 2.29511), (-2.7929, -0.247067)),
    "HR": ((-0.785398, 0.785398), (-0.898845, 2.29511), (-2.7929, -0.248282)),
}


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


JOINT_RANGES: Final[NDArray[np.float64]] = _readonly(
    np.array([r for leg in LEG_NAMES for r in _RANGES[leg]], dtype=np.float64)
)
"""Joint ranges, shape (12, 2): (lower, upper) [rad] per joint in JOINT_NAMES order."""

HOME_JOINT_POS: Final[NDArray[np.float64]] = _readonly(np.tile([0.0, 1.04, -1.8], 4))
"""Home joint angles, shape (12,) [rad]: (hx, hy, kn) = (0, 1.04, −1.8) on every leg (§5)."""

TORQUE_LIMITS: Final[NDArray[np.float64]] = _readonly(np.tile([44.9, 44.9, 113.2], 4))
"""Joint torque limits, shape (12,) [N·m] (SDK): hips 44.9, knees 113.2 (the peak of the
knee-angle-dependent limit; the angle-dependent curve is the controller's job)."""

# With (0, 1.04, −1.8) the sole sits 0.46346 m below the torso origin (spot_facts §5). The
# static foot penetration under the default contact and the published weight is 0.56 mm
# (training/bench_physics.py), so 0.4629 puts the feet at their loaded depth on flat ground.
HOME_BASE_HEIGHT: Final = 0.4629
"""Torso-origin height [m] of the ``home`` keyframe on flat ground at z = 0."""

# --------------------------------------------------------------------------------------------
# Masses and inertias (spot_facts §1.3): URDF values, link frames. Inertia given as the diagonal
# in the link frame (the source's principal axes rotated in, so no off-diagonals).
# --------------------------------------------------------------------------------------------

_URDF_TOTAL_MASS: Final = 50.34
_PUBLISHED_TOTAL_MASS: Final = 32.5
MASS_SCALE_PUBLISHED: Final = _PUBLISHED_TOTAL_MASS / _URDF_TOTAL_MASS
"""Uniform factor (≈ 0.6456) taking the URDF link masses and inertias to the published 32.5 kg."""

_TORSO_MASS: Final = 32.86
_TORSO_COM: Final = (0.0063944, -9.81216e-05, 0.000911379)
_TORSO_URDF_INERTIA: Final = (0.13144, 0.13144, 0.13144)  # isotropic placeholder in the URDF
_HIP_MASS: Final = 1.68
_HIP_COM: Final = {
    "FL": (-0.00537435, 0.0128418, 9.87523e-05),
    "FR": (-0.00537435, -0.0128418, -9.87523e-05),
    "HL": (0.00537435, 0.0128418, -9.87523e-05),
    "HR": (0.00537435, -0.0128418, 9.87523e-05),
}
_HIP_INERTIA: Final = (0.00211474, 0.00181296, 0.00226544)
_ULEG_MASS: Final = 2.34
_ULEG_COM_XZ: Final = (0.00514237, -0.121009)
_ULEG_COM_Y: Final = 0.00243237  # − on left legs, + on right legs
_ULEG_INERTIA: Final = (0.0275596, 0.0273549, 0.00284815)
_LLEG_MASS: Final = 0.35
_LLEG_COM: Final = (0.00225794, 4.6076e-05, -0.180082)
_LLEG_INERTIA: Final = (0.00399902, 0.00405032, 0.00014934)


def _box_inertia(mass: float, size: tuple[float, float, float]) -> tuple[float, float, float]:
    """Principal inertia [kg·m²] of a uniform box of full extents ``size`` [m]."""
    a, b, c = size
    return (
        mass * (b * b + c * c) / 12.0,
        mass * (a * a + c * c) / 12.0,
        mass * (a * a + b * b) / 12.0,
    )


# --------------------------------------------------------------------------------------------
# Sensors.
# --------------------------------------------------------------------------------------------

SENSOR_NAMES: Final[tuple[str, ...]] = (
    "imu_quat",
    "imu_gyro",
    "imu_accel",
    *(f"{leg}_foot_pos" for leg in LEG_NAMES),
    *(f"{leg}_foot_force" for leg in LEG_NAMES),
    "fall_torso",
    *(f"fall_{leg}_knee" for leg in LEG_NAMES),
)
"""Sensor names in sensordata order. Layouts (see :func:`sensor_slices` for the indices):

- ``imu_quat`` (4): torso orientation, quaternion wxyz, body→world (``framequat`` on site imu).
- ``imu_gyro`` (3): torso angular velocity [rad/s], body frame.
- ``imu_accel`` (3): proper acceleration [m/s²] at the torso origin, body frame (+9.81 z at rest).
- ``{LEG}_foot_pos`` (3): foot-sphere centre [m], world frame.
- ``{LEG}_foot_force`` (4): ``[n, fx, fy, fz]``: n = number of foot contacts (0 ⇒ no contact),
  then the net force the foot exerts on the terrain [N], world frame (MuJoCo ``contact`` sensor,
  ``reduce="netforce"``): fz < 0 while the foot pushes down, so the ground reaction on the robot
  is ``−f``.
- ``fall_{GEOM}`` (1) for each of :data:`FALL_GEOM_NAMES`: the number of that geom's contacts
  (0 unless the robot has fallen): fall detection from sensor data alone, as a batch of
  simulations needs it.
"""

FALL_GEOM_NAMES: Final[tuple[str, ...]] = ("torso", *(f"{leg}_knee" for leg in LEG_NAMES))
"""Collision geoms whose contact with the terrain means the robot has fallen (torso, knees)."""


# --------------------------------------------------------------------------------------------
# Options.
# --------------------------------------------------------------------------------------------


def _check_real(field: str, value: object, lo: float, hi: float, *, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(
            f"SimOptions.{field} must be a real number in {_range(lo, hi, lo_open)}, got {value!r}"
        )
    v = float(value)
    if not math.isfinite(v) or v > hi or v < lo or (lo_open and v == lo):
        raise ConfigError(f"SimOptions.{field} must be in {_range(lo, hi, lo_open)}, got {value!r}")
    return v


def _check_int(field: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ConfigError(f"SimOptions.{field} must be an integer in [{lo}, {hi}], got {value!r}")


def _check_choice(field: str, value: object, allowed: tuple[object, ...]) -> None:
    if isinstance(value, bool) or value not in allowed:
        raise ConfigError(f"SimOptions.{field} must be one of {allowed}, got {value!r}")


def _range(lo: float, hi: float, lo_open: bool) -> str:
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"


def _check_tuple(field: str, value: object, n: int) -> tuple[object, ...]:
    if not isinstance(value, tuple) or len(value) != n:
        raise ConfigError(f"SimOptions.{field} must be a tuple of {n} numbers, got {value!r}")
    return value


@dataclass(frozen=True)
class SimOptions:
    """Physics options of the robot model (MJCF ``<option>`` plus the foot contact and joint
    properties that the solver settings interact with).

    The defaults were chosen by measurement (``training/bench_physics.py``, table and reasoning
    in ``envs/assets/SIM_OPTIONS.md``): fidelity first (against a dt 1 ms, fully converged
    reference), cost second.
    """

    timestep: float = 0.002
    """Physics step [s], in (0, 0.01]. Every controller substep is one physics step."""
    integrator: Integrator = "implicitfast"
    """MuJoCo integrator: one of "Euler", "implicitfast", "implicit", "RK4", "discrete"."""
    cone: Cone = "elliptic"
    """Friction cone: "pyramidal" or "elliptic"."""
    impratio: float = 100.0
    """Friction-to-normal impedance ratio, in [1, 1000]; > 1 makes friction "harder" than the
    normal force, which is what stops the slow creep of a loaded foot (elliptic cones only)."""
    solver: Solver = "Newton"
    """Constraint solver: "Newton", "CG" or "PGS"."""
    iterations: int = 100
    """Maximum main-solver iterations per step, in [1, 1000]. Newton usually stops after 1–2 on
    tolerance; a tight cap (≤ 10) truncates the solve in impacts and diverges with elliptic
    cones (measured), so the cap is a safety bound, not a cost knob."""
    ls_iterations: int = 50
    """Maximum line-search iterations per solver iteration, in [1, 1000]; elliptic cones need
    more than 20 (measured)."""
    tolerance: float = 1e-8
    """Solver early-exit tolerance, in [0, 1e-2]."""
    foot_condim: Literal[3, 4, 6] = 3
    """Foot contact dimensionality: 3 (sliding friction), 4 (+ torsional), 6 (+ rolling). 3: a
    rubber ball foot pivots freely about its contact point, which rolling friction (condim 6)
    would resist; 6 also costs ~30 % more per step (measured)."""
    foot_friction: tuple[float, float, float] = (0.8, 0.02, 0.0001)
    """Foot friction (sliding μ, torsional [m], rolling [m]): μ 0.8, rubber on ground (as
    menagerie); torsion and rolling act only with condim 4 / 6. The foot has contact priority 1,
    so its friction, condim, solref and solimp win over the terrain's (a terrain geom that needs
    its own values uses priority ≥ 2). μ in (0, 5], the others in [0, 1]."""
    foot_solref: tuple[float, float] = (0.008, 1.0)
    """Foot contact (timeconst [s], dampratio), critically damped. 8 ms is the stiffest time
    constant that is still resolvable at dt 4 ms, so the contact does not silently change with
    dt; it gives 0.56 mm static and ~7.6 mm peak penetration landing from 0.3 m (4 ms: 0.2 /
    4.7 mm; MuJoCo's default 20 ms: 2.4 / 19 mm). timeconst must be ≥ 2·timestep (MuJoCo would
    silently raise it otherwise), dampratio in (0, 10]."""
    foot_solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    """Foot contact impedance (dmin, dmax, width [m]), MuJoCo's default: full impedance after
    1 mm. (menagerie's (0.015, 1, 0.036) lets the loaded feet sink 14–17 mm.) 0 < dmin ≤ dmax
    < 1, width in (0, 0.1]."""
    joint_armature: float = 0.02
    """Reflected rotor inertia added to every leg joint [kg·m²], in [0, 1]. Spot's rotor
    inertia is not published; a motor of this size (0.88–1.5 N·m peak) has ~1e-5 kg·m², which
    at the 51:1 hip gear reflects to ~0.026 (and 0.004–0.06 over the knee's 20–75:1 range), so
    0.02 is a conservative round value. It also triples the lightest joint's (knee, published
    mass) effective inertia from ~0.010 to ~0.030, which raises the explicit-PD stability bound
    Kd ≲ 2·I_eff/dt from ~10 to ~30 N·m·s/rad at dt 2 ms (spot_facts §9)."""
    joint_damping: float = 0.2
    """Passive viscous damping of every leg joint [N·m·s/rad], in [0, 10]: gearbox and
    ball-screw losses (not published, so kept small: 0.2 is < 5 % of a swing-leg PD's Kd). The
    controller's own Kd is explicit and bounded as above; this term is integrated implicitly by
    MuJoCo (Euler and implicitfast alike), so it adds no stability constraint of its own."""

    def __post_init__(self) -> None:
        _check_real("timestep", self.timestep, 0.0, 0.01, lo_open=True)
        _check_choice(
            "integrator", self.integrator, ("Euler", "implicitfast", "implicit", "RK4", "discrete")
        )
        _check_choice("cone", self.cone, ("pyramidal", "elliptic"))
        _check_real("impratio", self.impratio, 1.0, 1000.0)
        _check_choice("solver", self.solver, ("Newton", "CG", "PGS"))
        _check_int("iterations", self.iterations, 1, 1000)
        _check_int("ls_iterations", self.ls_iterations, 1, 1000)
        _check_real("tolerance", self.tolerance, 0.0, 1e-2)
        _check_choice("foot_condim", self.foot_condim, (3, 4, 6))
        mu, tors, roll = _check_tuple("foot_friction", self.foot_friction, 3)
        _check_real("foot_friction[0]", mu, 0.0, 5.0, lo_open=True)
        _check_real("foot_friction[1]", tors, 0.0, 1.0)
        _check_real("foot_friction[2]", roll, 0.0, 1.0)
        tc, dr = _check_tuple("foot_solref", self.foot_solref, 2)
        tc_v = _check_real("foot_solref[0]", tc, 0.0, 1.0, lo_open=True)
        if tc_v < 2.0 * self.timestep:
            raise ConfigError(
                f"SimOptions.foot_solref[0] (timeconst) must be >= 2*timestep = "
                f"{2.0 * self.timestep:g} s, got {tc!r}"
            )
        _check_real("foot_solref[1]", dr, 0.0, 10.0, lo_open=True)
        dmin, dmax, width = _check_tuple("foot_solimp", self.foot_solimp, 3)
        dmin_v = _check_real("foot_solimp[0]", dmin, 0.0, 0.9999, lo_open=True)
        dmax_v = _check_real("foot_solimp[1]", dmax, 0.0, 0.9999, lo_open=True)
        if dmin_v > dmax_v:
            raise ConfigError(
                f"SimOptions.foot_solimp[0] (dmin) must be <= dmax = {dmax_v:g}, got {dmin!r}"
            )
        _check_real("foot_solimp[2]", width, 0.0, 0.1, lo_open=True)
        _check_real("joint_armature", self.joint_armature, 0.0, 1.0)
        _check_real("joint_damping", self.joint_damping, 0.0, 10.0)


DEFAULT_OPTIONS: Final = SimOptions()
"""The measured default options (a frozen value, safe to share)."""


@runtime_checkable
class TerrainLike(Protocol):
    """Anything that can put a terrain into the robot's MJCF.

    The terrain's main geom is named ``terrain`` (boxes ``terrain_box_<i>``); its geoms should
    have ``contype = conaffinity = 1`` and be in geom group 0, so the robot collides with them.
    """

    def mjcf_asset(self) -> str:
        """XML fragment spliced into ``<asset>`` (e.g. an ``<hfield>``); may be empty."""
        ...

    def mjcf_worldbody(self) -> str:
        """XML fragment spliced into ``<worldbody>`` (the terrain geoms)."""
        ...


# --------------------------------------------------------------------------------------------
# MJCF writer.
# --------------------------------------------------------------------------------------------


def _f(*values: float) -> str:
    """Space-separated numbers, at most 9 significant digits (MJCF attribute value)."""
    return " ".join(f"{v:.9g}" for v in values)


_FLAT_TERRAIN_ASSET: Final = (
    '<texture name="flat_grid" type="2d" builtin="checker" rgb1="0.32 0.36 0.40" '
    'rgb2="0.24 0.27 0.30" width="256" height="256" mark="edge" markrgb="0.5 0.5 0.5"/>\n'
    '<material name="flat_grid" texture="flat_grid" texrepeat="1 1" texuniform="true"/>'
)
_FLAT_TERRAIN_WORLDBODY: Final = (
    '<geom name="terrain" type="plane" size="0 0 0.05" material="flat_grid" '
    'contype="1" conaffinity="1" condim="3" friction="1 0.005 0.0001" group="0"/>'
)


def _inertial(
    mass: float, com: tuple[float, float, float], diag: tuple[float, float, float]
) -> str:
    return f'<inertial pos="{_f(*com)}" mass="{mass:.9g}" diaginertia="{_f(*diag)}"/>'


def _scaled(k: float, v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (k * v[0], k * v[1], k * v[2])


def _leg_xml(leg: str, scale: float) -> str:
    side = 1.0 if leg.endswith("L") else -1.0
    (hx_lo, hx_hi), (hy_lo, hy_hi), (kn_lo, kn_hi) = _RANGES[leg]
    hip_i = _scaled(scale, _HIP_INERTIA)
    uleg_i = _scaled(scale, _ULEG_INERTIA)
    lleg_i = _scaled(scale, _LLEG_INERTIA)
    uleg_com = (_ULEG_COM_XZ[0], -side * _ULEG_COM_Y, _ULEG_COM_XZ[1])
    y = side * _ULEG_Y
    return f"""
<body name="{leg}_hip" pos="{_f(*_HIP_POS[leg])}">
  {_inertial(scale * _HIP_MASS, _HIP_COM[leg], hip_i)}
  <joint name="{leg}_hx" axis="1 0 0" range="{_f(hx_lo, hx_hi)}"/>
  <geom class="visual" type="capsule" size="0.045" fromto="0 0 0 0 {_f(0.8 * y)} 0"/>
  <body name="{leg}_uleg" pos="0 {_f(y)} 0">
    {_inertial(scale * _ULEG_MASS, uleg_com, uleg_i)}
    <joint name="{leg}_hy" axis="0 1 0" range="{_f(hy_lo, hy_hi)}"/>
    <geom class="visual" type="capsule" size="0.035" fromto="0 0 0 {_f(*_LLEG_POS)}"/>
    <body name="{leg}_lleg" pos="{_f(*_LLEG_POS)}">
      {_inertial(scale * _LLEG_MASS, _LLEG_COM, lleg_i)}
      <joint name="{leg}_kn" axis="0 1 0" range="{_f(kn_lo, kn_hi)}"/>
      <geom class="visual" type="capsule" size="0.02" fromto="0 0 0 0.02 0 -0.30"/>
      <geom name="{leg}_knee" class="collision" type="capsule" size="0.02"
            fromto="0 0 0.03 0.025 0 -0.13"/>
      <geom name="{leg}_shin" class="collision" type="capsule" size="0.015"
            fromto="0.03 0 -0.15 0.02 0 -0.30"/>
      <geom name="{leg}_foot" class="foot" pos="{_f(*FOOT_POS)}"/>
      <geom class="visual" type="sphere" size="{_f(FOOT_RADIUS)}" pos="{_f(*FOOT_POS)}"
            rgba="0.1 0.1 0.1 1"/>
      <site name="{leg}_foot" pos="{_f(*FOOT_POS)}" size="{_f(FOOT_RADIUS)}" group="4"/>
    </body>
  </body>
</body>"""


def build_mjcf(
    terrain: TerrainLike | None = None,
    *,
    mass_model: MassModel = "published",
    options: SimOptions = DEFAULT_OPTIONS,
) -> str:
    """The robot (and terrain) as an MJCF document.

    Args:
        terrain: supplies the ``<asset>`` and ``<worldbody>`` fragments of the terrain; ``None``
            gives a flat plane named ``terrain`` at z = 0 (friction 1, condim 3).
        mass_model: ``"published"``: 32.5 kg total, every URDF link mass and inertia scaled by
            32.5/50.34 and the torso's isotropic placeholder inertia replaced by that of a uniform
            box of :data:`TORSO_BOX_SIZE`; ``"urdf"``: the URDF values as published (50.34 kg).
        options: physics options (default: ``SimOptions()``, the measured defaults).

    Returns:
        The MJCF XML text (no external files referenced unless the terrain references some).

    Raises:
        ConfigError: unknown ``mass_model``, or a ``terrain`` without the two fragment methods.
    """
    opts = options
    if not isinstance(opts, SimOptions):
        raise ConfigError(f"options must be a SimOptions, got {type(opts).__name__}")
    if mass_model == "published":
        scale = MASS_SCALE_PUBLISHED
        torso_mass = scale * _TORSO_MASS
        torso_inertia = _box_inertia(torso_mass, TORSO_BOX_SIZE)
    elif mass_model == "urdf":
        scale = 1.0
        torso_mass = _TORSO_MASS
        torso_inertia = _TORSO_URDF_INERTIA
    else:
        raise ConfigError(f"mass_model must be one of ('published', 'urdf'), got {mass_model!r}")

    if terrain is None:
        terrain_asset, terrain_body = _FLAT_TERRAIN_ASSET, _FLAT_TERRAIN_WORLDBODY
    elif isinstance(terrain, TerrainLike):
        terrain_asset, terrain_body = terrain.mjcf_asset(), terrain.mjcf_worldbody()
    else:
        raise ConfigError(
            f"terrain must provide mjcf_asset() and mjcf_worldbody() (TerrainLike) or be None, "
            f"got {type(terrain).__name__}"
        )

    lx, ly, lz = TORSO_BOX_SIZE
    legs = "".join(_leg_xml(leg, scale) for leg in LEG_NAMES)
    actuators = "\n".join(
        f'  <motor name="{j}" joint="{j}" gear="1" ctrllimited="true" ctrlrange="{_f(-t, t)}" '
        f'forcelimited="true" forcerange="{_f(-t, t)}"/>'
        for j, t in zip(JOINT_NAMES, TORQUE_LIMITS, strict=True)
    )
    foot_sensors = "\n".join(
        f'  <framepos name="{leg}_foot_pos" objtype="site" objname="{leg}_foot"/>'
        for leg in LEG_NAMES
    )
    # netforce: one synthetic contact carrying the sum over all of the foot's contacts (a
    # sphere on a heightfield makes 2–3), world frame; "found" counts the matched contacts.
    force_sensors = "\n".join(
        f'  <contact name="{leg}_foot_force" geom1="{leg}_foot" num="1" data="found force" '
        f'reduce="netforce"/>'
        for leg in LEG_NAMES
    )
    fall_sensors = "\n".join(
        f'  <contact name="fall_{geom}" geom1="{geom}" num="1" data="found"/>'
        for geom in FALL_GEOM_NAMES
    )
    home_qpos = _f(0.0, 0.0, HOME_BASE_HEIGHT, 1.0, 0.0, 0.0, 0.0, *HOME_JOINT_POS)
    mu, tors, roll = opts.foot_friction
    # Non-foot collision geoms: default contact parameters, so the terrain's friction (max rule)
    # applies; they only touch the ground in falls or when a shin clips a step edge.
    return f"""<mujoco model="quadgait_spot">
<compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
<option timestep="{opts.timestep:.9g}" integrator="{opts.integrator}" cone="{opts.cone}"
        impratio="{opts.impratio:.9g}" solver="{opts.solver}" iterations="{opts.iterations}"
        ls_iterations="{opts.ls_iterations}" tolerance="{opts.tolerance:.9g}"/>
<visual>
  <global offwidth="1280" offheight="720"/>
</visual>
<default>
  <joint armature="{opts.joint_armature:.9g}" damping="{opts.joint_damping:.9g}"/>
  <default class="visual">
    <geom contype="0" conaffinity="0" group="2" rgba="0.95 0.77 0.06 1"/>
  </default>
  <default class="collision">
    <geom contype="0" conaffinity="1" condim="3" group="3" rgba="0.6 0.2 0.2 0.5"/>
  </default>
  <default class="foot">
    <geom type="sphere" size="{FOOT_RADIUS:.9g}" contype="0" conaffinity="1" group="3"
          priority="1" condim="{opts.foot_condim}" friction="{_f(mu, tors, roll)}"
          solref="{_f(*opts.foot_solref)}" solimp="{_f(*opts.foot_solimp)}"
          rgba="0.1 0.1 0.1 1"/>
  </default>
</default>
<asset>
  <texture name="sky" type="skybox" builtin="gradient" rgb1="0.62 0.75 0.9" rgb2="0.12 0.16 0.24"
           width="512" height="512"/>
{terrain_asset}
</asset>
<worldbody>
<light name="sun" pos="0 0 4" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7"/>
{terrain_body}
<body name="body" pos="0 0 {HOME_BASE_HEIGHT:.9g}">
  <freejoint name="root"/>
  {_inertial(torso_mass, _TORSO_COM, torso_inertia)}
  <camera name="track" mode="trackcom" pos="0 -2.5 0.6" xyaxes="1 0 0 0 0.25 1"/>
  <site name="imu" pos="0 0 0" size="0.01" group="4"/>
  <geom name="torso_visual" class="visual" type="box" pos="{_f(*_TORSO_COM)}"
        size="{_f(lx / 2, ly / 2, lz / 2)}"/>
  <geom name="torso" class="collision" type="box" pos="{_f(*_TORSO_COM)}"
        size="{_f(lx / 2, ly / 2, lz / 2)}"/>
{legs}
</body>
</worldbody>
<actuator>
{actuators}
</actuator>
<sensor>
  <framequat name="imu_quat" objtype="site" objname="imu"/>
  <gyro name="imu_gyro" site="imu"/>
  <accelerometer name="imu_accel" site="imu"/>
{foot_sensors}
{force_sensors}
{fall_sensors}
</sensor>
<keyframe>
  <key name="home" qpos="{home_qpos}" qvel="{_f(*([0.0] * 18))}" ctrl="{_f(*([0.0] * 12))}"/>
</keyframe>
</mujoco>
"""


def build_model(
    terrain: TerrainLike | None = None,
    *,
    mass_model: MassModel = "published",
    options: SimOptions = DEFAULT_OPTIONS,
) -> mujoco.MjModel:
    """Compile :func:`build_mjcf` (same arguments) into a ``mujoco.MjModel``.

    Raises:
        ConfigError: invalid arguments, or terrain fragments that do not compile.
    """
    xml = build_mjcf(terrain, mass_model=mass_model, options=options)
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as e:
        if terrain is None:
            raise  # the robot alone must always compile: a bug here, not a config error
        raise ConfigError(f"terrain: MJCF fragments failed to compile: {e}") from e


STAND_KP: Final = 400.0
"""Joint stiffness [N·m/rad] of :func:`joint_pd` by default: holds the published-mass robot at home
with about 1 cm of sag (300 sags 1.6 cm and dips 2 cm on landing)."""
STAND_KD: Final = 8.0
"""Joint damping [N·m·s/rad] of :func:`joint_pd` by default (well under the explicit-PD stability
bound at dt 2 ms with the model's armature)."""


def joint_pd(
    data: mujoco.MjData,
    q_target: NDArray[np.float64],
    kp: float = STAND_KP,
    kd: float = STAND_KD,
) -> NDArray[np.float64]:
    """A simple joint-space PD toward ``q_target`` (12,) [rad], clipped to :data:`TORQUE_LIMITS`.

    Returns the 12 torques [N·m] in actuator order; it is what holds the robot up before the
    controller exists and what the tests and benchmarks stand the robot with.
    """
    tau: NDArray[np.float64] = kp * (q_target - data.qpos[7:19]) - kd * data.qvel[6:18]
    return np.clip(tau, -TORQUE_LIMITS, TORQUE_LIMITS, out=tau)


def total_mass(model: mujoco.MjModel) -> float:
    """Total mass of all bodies [kg]."""
    return float(np.sum(model.body_mass))


def sensor_slice(model: mujoco.MjModel, name: str) -> slice:
    """The slice of ``MjData.sensordata`` holding sensor ``name``.

    Raises:
        ConfigError: no sensor of that name (the message lists the known ones).
    """
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if sid < 0:
        raise ConfigError(
            f"sensor name must be one of {sorted(sensor_slices(model))}, got {name!r}"
        )
    adr = int(model.sensor_adr[sid])
    return slice(adr, adr + int(model.sensor_dim[sid]))


def sensor_slices(model: mujoco.MjModel) -> Mapping[str, slice]:
    """Every named sensor's slice of ``MjData.sensordata`` (``name → slice``), in model order."""
    out: dict[str, slice] = {}
    for sid in range(model.nsensor):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SENSOR, sid)
        if name:
            adr = int(model.sensor_adr[sid])
            out[name] = slice(adr, adr + int(model.sensor_dim[sid]))
    return out
