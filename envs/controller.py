"""The Rust locomotion controller (``envs._core.Controller``) set up from a MuJoCo model and a
terrain: the model supplies the link inertials, the terrain its height grid and boxes, so the
controller plans on exactly what the physics simulates (``map="exact"``), or on the map it
builds from height scans over the terrain's extent (``map="perceived"``).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from envs import LEG_NAMES, _core
from envs.controller_defaults import DEFAULT_FOOTHOLD_SEARCH_M, DEFAULT_FRICTION_FACES
from envs.errors import ConfigError
from envs.terrain import Terrain

LINK_BODIES: tuple[str, ...] = (
    "body",
    *(f"{leg}_{link}" for leg in LEG_NAMES for link in ("hip", "uleg", "lleg")),
)
"""The 13 bodies whose inertials the controller needs, in its order."""

GAITS: tuple[str, ...] = ("stand", "walk", "trot", "pace", "bound", "pronk", "gallop")
"""Gait names the controller accepts."""

GAIT_SPEEDS: dict[str, float] = {
    "stand": 0.0,
    "walk": 0.3,
    "trot": 0.5,
    "pace": 0.5,
    "bound": 1.0,
    "pronk": 0.5,
    "gallop": 1.5,
}
"""Nominal forward speed of each gait [m/s]: the pace it is run at (the paper bounds for
high speed and trots at a medium pace). The environment, the transition scenario and the
per-gait map all run gaits at these speeds."""

MAPS: tuple[str, ...] = ("exact", "perceived")
"""What a controller can plan on: the simulated terrain itself, or a map from height scans."""

REFERENCE_MODELS: tuple[str, ...] = ("constant", "ramp", "sine", "terrain_height", "terrain_aware")
"""Torso reference models the controller accepts (see ``quadgait::reference``)."""


def link_inertials(
    model: mujoco.MjModel,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Masses (13,) [kg], centres of mass (13, 3) [m, link frame] and inertias about them
    (13, 3, 3) [kg·m², link axes] of :data:`LINK_BODIES`, read from ``model``.

    MuJoCo stores each body's inertia as principal moments in the frame ``body_iquat``; this
    rotates them back to the link frame: I = R diag(I_p) Rᵀ.
    """
    masses = np.zeros(13)
    coms = np.zeros((13, 3))
    inertias = np.zeros((13, 3, 3))
    rot = np.zeros(9)
    for i, name in enumerate(LINK_BODIES):
        body = model.body(name)
        masses[i] = body.mass[0]
        coms[i] = body.ipos
        mujoco.mju_quat2Mat(rot, body.iquat)
        r = rot.reshape(3, 3)
        inertias[i] = r @ np.diag(body.inertia) @ r.T
    return masses, coms, inertias


def make_controller(
    model: mujoco.MjModel,
    terrain: Terrain | None = None,
    *,
    gait: str = "trot",
    mpc_hz: float = 30.0,
    horizon: int = 10,
    mu: float = 0.6,
    swing_height: float = 0.10,
    q_weights: tuple[float, ...] | None = None,
    r_weight: float | None = None,
    reference: str = "terrain_height",
    reference_sine: tuple[float, float, float] = (0.0, 1.0, 0.0),
    track_position: bool = False,
    transition_min_margin: float = 0.02,
    transition_max_delay_s: float = 1.0,
    friction_faces: int = DEFAULT_FRICTION_FACES,
    mpc_tolerance: float = 1e-5,
    trot_duty: float = 0.6,
    foothold_search: float = DEFAULT_FOOTHOLD_SEARCH_M,
    swing_feedforward: bool = True,
    reach_for_ground: bool = True,
    mpc_backend: str = "condensed",
    latency_compensation_s: float = 0.0,
    friction_estimate: bool = False,
    map: str = "exact",
    map_resolution: float = 0.02,
    map_sigma: float = 0.02,
    map_process_noise: float = 0.003,
    map_prior_height: float = 0.0,
) -> _core.Controller:
    """A controller for ``model`` on ``terrain`` (None: flat ground at height 0).

    ``reference`` is the torso reference model (:data:`REFERENCE_MODELS`; ``sine`` takes
    ``reference_sine`` = (amplitude [m], wavelength [m], phase [rad]) along x);
    ``track_position`` makes the reference start from the set-point trajectory (so a push is
    undone) instead of the current pose; a gait switch waits until the CoM is
    ``transition_min_margin`` [m] inside the support polygon, for at most
    ``transition_max_delay_s``; ``friction_faces`` picks the MPC's friction pyramid (4: the
    square, 8: the octagon inscribed in the cone, for steep ground; see ``mpc/mod.rs``);
    ``mpc_tolerance`` is the MPC solver's (1e-4 is about 10 % faster, with plans within 1.4 N of
    a tight solve against 0.5 N at the default); ``trot_duty`` is the trot's duty factor;
    ``foothold_search`` [m] is the radius of the terrain-aware foothold search around the
    heuristic's foothold (0: off; see ``foothold_search.rs``); ``swing_feedforward`` and
    ``reach_for_ground`` switch off the swing feed-forward and the late-touchdown reach (both on
    by default; ``ControllerConfig`` in ``control.rs`` says why); ``mpc_backend`` is the MPC's QP
    solver (``"condensed"``, the default, an interior point on the condensed QP that falls back
    to clarabel when it does not converge, or ``"clarabel"``, the sparse reference; see
    ``mpc/mod.rs``); ``latency_compensation_s`` [s] is the known delay between the state the
    controller reads and its torque taking effect, which it predicts the state forward by (0:
    none). ``friction_estimate`` lowers the μ the MPC and the foothold search plan with, from
    ``mu`` down, when loaded stance feet slide (``quadgait::friction``; off by default). ``map``
    is what the controller plans on: ``"exact"`` (the default: ``terrain``'s grid
    and boxes, what the physics simulates) or ``"perceived"`` (a grid over ``terrain``'s extent,
    at most ``map_resolution`` [m] apart, built from the height scans given to the controller's
    ``perceive``, ``envs.height_scan``; each hit's height is fused with the noise ``map_sigma``
    [m] and the map may drift by ``map_process_noise`` [m/√s]; vertices not seen yet hold
    ``map_prior_height`` [m], the ground under the start pose; ``quadgait::height_map``).

    Raises:
        ConfigError: an invalid gait name or setting (the message names the field and range).
    """
    if map == "perceived" and terrain is None:
        raise ConfigError(
            "map='perceived' needs a terrain: its extent bounds the perceived map (for level "
            "ground, build a flat Course)"
        )
    masses, coms, inertias = link_inertials(model)
    heights = box_centers = box_half_sizes = None
    origin, spacing = (0.0, 0.0), (1.0, 1.0)
    if terrain is not None:
        heights = np.ascontiguousarray(terrain.heights)
        origin, spacing = (terrain.x_min, terrain.y_min), (terrain.dx, terrain.dy)
        box_centers = np.ascontiguousarray(terrain.box_centers, dtype=np.float64).reshape(-1, 3)
        box_half_sizes = np.ascontiguousarray(terrain.box_half_sizes, dtype=np.float64)
        box_half_sizes = box_half_sizes.reshape(-1, 3)
    return _core.Controller(
        masses,
        coms,
        inertias,
        heights,
        origin,
        spacing,
        box_centers,
        box_half_sizes,
        gait=gait,
        mpc_hz=mpc_hz,
        horizon=horizon,
        sim_dt=float(model.opt.timestep),
        mu=mu,
        swing_height=swing_height,
        q_weights=q_weights,
        r_weight=r_weight,
        reference=reference,
        reference_sine=reference_sine,
        track_position=track_position,
        transition_min_margin=transition_min_margin,
        transition_max_delay_s=transition_max_delay_s,
        friction_faces=friction_faces,
        mpc_tolerance=mpc_tolerance,
        trot_duty=trot_duty,
        foothold_search=foothold_search,
        swing_feedforward=swing_feedforward,
        reach_for_ground=reach_for_ground,
        mpc_backend=mpc_backend,
        latency_compensation_s=latency_compensation_s,
        friction_estimate=friction_estimate,
        map=map,
        map_resolution=map_resolution,
        map_sigma=map_sigma,
        map_process_noise=map_process_noise,
        map_prior_height=map_prior_height,
    )
