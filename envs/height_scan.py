"""A simulated height scan: rays cast from a sensor on the torso to a pattern of ground points
around and ahead of the robot, with a depth sensor's noise.

The rays are cast in Rust against the terrain's own geoms (``envs._core.RayCaster``,
``quadgait::raycast``: the heightfield's triangles and the boxes, walked cell by cell along each
ray's shadow), or with ``mujoco.mj_multiRay`` (:attr:`ScanConfig.backend`). The Rust caster
computes every intersection as MuJoCo does, and ``tests/test_height_scan.py`` checks that the
two give the same hits to the bit on every terrain kind; MuJoCo stays the reference.

What the controller's perceived map (``quadgait::height_map``, ``map="perceived"``) is built
from. The sensor sits on a mast above the torso: one origin stands for the several depth cameras
a Spot-class robot carries around its body (front pair, sides, rear), which together see the
ground all around it, including under and behind the feet, where one forward head camera would
not. Seen from 0.35 m above the torso the rays reach level ground 2 m ahead at about 22° below
the horizon, so a deep gap's bottom beyond its near edge stays hidden, as it would for the real
cameras. The rays pass through the robot's own geoms (only geom group 0, the terrain, is hit:
``envs.robot_model`` puts the robot's visual geoms in group 2 and its collision geoms in 3).

Sensor model, defaults from the *Intel RealSense Product Family D400 Series Datasheet*, its depth
quality specification table (the D435's figures, measured at 2 m, 80 % of the field of view):
RMS error (spatial noise) ≤ 2 % of the distance, i.e. 0.02 m at the 1 m or so to the ground in
front of the feet (:attr:`ScanConfig.range_sigma`, along the ray), and fill rate ≥ 99 %, i.e.
1 % of the rays return nothing (:attr:`ScanConfig.dropout`). The sensor's pose relative to the
torso, which the robot's state estimate carries, may drift: a random walk of position
[m/√s] and attitude [rad/√s] applied to every point of a scan (:attr:`ScanConfig.drift_position`,
:attr:`ScanConfig.drift_rotation`; off by default, a state estimator's property rather than the
camera's).

The rays are a fresh random subsample of the sensor's pixels at every scan (each target
jittered within its cell of the pattern): a fixed pattern on a 2 cm map would leave the same
vertices unseen scan after scan while the robot stands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from envs import _core
from envs.errors import ConfigError, ShapeError

TERRAIN_GEOM_GROUPS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
"""The geom groups a ray may hit: group 0, the terrain's heightfield and boxes (the robot's geoms
are in groups 2 and 3, ``envs.robot_model``)."""

BACKENDS: tuple[str, ...] = ("rust", "mujoco")
"""What casts a scan's rays (:attr:`ScanConfig.backend`)."""

NOMINAL_TORSO_HEIGHT = 0.46
"""Torso height above the ground the pattern's ray directions are aimed for [m]
(``envs.sim.NOMINAL_HEIGHT``); a ray continues until it hits, so this only shapes the pattern."""


def _check(name: str, value: float, lo: float, hi: float, unit: str) -> None:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ConfigError(f"ScanConfig.{name} must be in [{lo:g}, {hi:g}] {unit}, got {value}")


@dataclass(frozen=True)
class ScanConfig:
    """The height scan's sensor model and ray pattern (every field checked on construction).

    The pattern lies in the robot's yaw frame (x forward, y left, origin under the torso): from
    ``behind`` to ``ahead`` along x and ``±lateral`` along y, at ``near_spacing`` up to
    ``near_until`` ahead and ``far_spacing`` beyond. The feet stand at x ≈ -0.33 … +0.27, so the
    defaults cover 0.5 m behind the hind feet, 1.7 m ahead of the front feet, and the ground
    under the feet at 3 cm, 5 cm further ahead: 2 648 rays. Each scan jitters every ray within
    its cell, so within a few scans every vertex of the 2 cm map near the feet has been hit and
    a 5 cm gap's edge is placed to a vertex. Denser patterns cost in proportion
    (``python -m training.bench_perception`` gives the cost per ray of both backends).
    """

    backend: str = "rust"
    """What casts the rays: ``"rust"`` (``envs._core.RayCaster``, the terrain's heightfield
    and boxes walked along each ray; a model whose terrain has other geoms, a plane or a mesh,
    is refused) or ``"mujoco"`` (``mujoco.mj_multiRay``, the reference). The two give the same
    distances (``tests/test_height_scan.py``)."""

    range_sigma: float = 0.02
    """Range noise along each ray, standard deviation [m], in [0, 0.2] (datasheet RMS error)."""
    dropout: float = 0.01
    """Fraction of the rays that return nothing, in [0, 0.9] (datasheet fill rate)."""
    drift_position: float = 0.0
    """Random walk of the sensor's position offset [m/√s], in [0, 0.1]."""
    drift_rotation: float = 0.0
    """Random walk of the sensor's attitude offset [rad/√s], in [0, 0.1]."""
    max_range: float = 3.0
    """Rays longer than this return nothing [m], in [0.3, 20]."""
    rate_hz: float = 5.0
    """Scans per second [Hz], in [1, 100]. The camera gives 30–90 frames/s; 5 Hz, a scan every
    0.2 s, keeps the scans' cost (``quadgait bench perception``) to a fraction of a simulated
    second, and at the bound's 1 m/s the robot moves 0.2 m between scans, a sixth of what each
    scan sees ahead of the feet."""
    startup_scans: int = 4
    """Scans taken standing, before the first step, in [1, 20]. One scan leaves about a third
    of the 2 cm map's triangles with an unseen corner (rays 3 cm apart); the foothold search
    counts unseen ground as unsafe, and a trot whose first footholds all had to move (trot, gaps
    at 0.25, seeds 5 and 6) sank onto its knees within 0.4 s. Each jittered scan fills in the
    rest, as a robot looks around before it walks."""
    mount: tuple[float, float, float] = (0.0, 0.0, 0.35)
    """The sensor's origin in the torso frame [m] (a mast above the torso's centre)."""
    behind: float = 0.85
    """How far behind the torso the pattern starts [m], in [0, 3]."""
    ahead: float = 2.0
    """How far ahead of the torso the pattern ends [m], in [0.3, 5]. The rays are aimed at the
    level ground under the torso, so on ground that rises ahead they meet it much nearer: up the
    0.75 stairs (20 cm risers) a pattern ending 1.6 m ahead saw only 0.6 m up the treads, and the
    stair under the front feet's next step was still unseen at lift-off (the bound up them, 20
    seeds each: 19 + 15 climbs of seeds 0–19 and 20–39 with 1.6 m, 20 + 19 with 2 m)."""
    lateral: float = 0.6
    """Half-width of the pattern [m], in [0.1, 2]."""
    near_until: float = 0.65
    """The pattern is dense up to this far ahead [m], in [-3, 5]."""
    near_spacing: float = 0.03
    """Ray spacing of the dense part [m], in [0.005, 0.2]."""
    far_spacing: float = 0.05
    """Ray spacing beyond ``near_until`` [m], in [0.005, 0.2]."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(
                f"ScanConfig.backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}"
            )
        _check("range_sigma", self.range_sigma, 0.0, 0.2, "m")
        _check("dropout", self.dropout, 0.0, 0.9, "")
        _check("drift_position", self.drift_position, 0.0, 0.1, "m/√s")
        _check("drift_rotation", self.drift_rotation, 0.0, 0.1, "rad/√s")
        _check("max_range", self.max_range, 0.3, 20.0, "m")
        _check("rate_hz", self.rate_hz, 1.0, 100.0, "Hz")
        if (
            isinstance(self.startup_scans, bool)
            or not isinstance(self.startup_scans, int)
            or not 1 <= self.startup_scans <= 20
        ):
            raise ConfigError(
                "ScanConfig.startup_scans must be an integer in [1, 20], "
                f"got {self.startup_scans!r}"
            )
        _check("behind", self.behind, 0.0, 3.0, "m")
        _check("ahead", self.ahead, 0.3, 5.0, "m")
        _check("lateral", self.lateral, 0.1, 2.0, "m")
        _check("near_until", self.near_until, -3.0, 5.0, "m")
        _check("near_spacing", self.near_spacing, 0.005, 0.2, "m")
        _check("far_spacing", self.far_spacing, 0.005, 0.2, "m")
        if len(self.mount) != 3:
            raise ConfigError(f"ScanConfig.mount must be (x, y, z) [m], got {self.mount!r}")
        for v in self.mount:
            _check("mount", float(v), -1.0, 1.0, "m")

    def pattern(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The pattern's cell centres (K, 2) [m, yaw frame] and each cell's size (K,) [m]."""
        parts = []
        sizes = []
        for x0, x1, step in (
            (-self.behind, min(self.near_until, self.ahead), self.near_spacing),
            (max(self.near_until, -self.behind), self.ahead, self.far_spacing),
        ):
            if x1 <= x0:
                continue
            xs = np.arange(x0 + step / 2, x1, step)
            ys = np.arange(-self.lateral + step / 2, self.lateral, step)
            grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
            parts.append(grid)
            sizes.append(np.full(len(grid), step))
        return np.concatenate(parts), np.concatenate(sizes)


def map_scan(
    map: str, noise: float, dropout: float, drift: float, *, owner: str = ""
) -> ScanConfig | None:
    """The sensor of the map options a user gives (``--map``, ``--map-noise``,
    ``--map-dropout``, ``--map-drift``, or ``GaitEnvConfig``'s ``map*`` fields): None for
    ``map="exact"``, else the default :class:`ScanConfig` with range noise ``noise`` [m],
    ``dropout`` and position drift ``drift`` [m/√s].

    Raises:
        ConfigError: naming the option (prefixed by ``owner``) and its range.
    """
    prefix = f"{owner}." if owner else ""
    if map not in ("exact", "perceived"):
        raise ConfigError(f"{prefix}map must be 'exact' or 'perceived', got {map!r}")
    for name, value, hi, unit in (
        ("map_noise", noise, 0.2, "m"),
        ("map_dropout", dropout, 0.9, ""),
        ("map_drift", drift, 0.1, "m/√s"),
    ):
        if not (math.isfinite(value) and 0.0 <= value <= hi):
            raise ConfigError(f"{prefix}{name} must be in [0, {hi:g}] {unit}, got {value}")
    if map == "exact":
        return None
    return ScanConfig(range_sigma=noise, dropout=dropout, drift_position=drift)


def fusion_settings(scan: ScanConfig) -> dict[str, float]:
    """The perceived map's fusion settings matching ``scan`` (``make_controller``'s
    ``map_sigma`` and ``map_process_noise``): the fusion assumes the sensor's range noise (at
    least 5 mm, so that noise-free hits still average a riser's hits with the treads'), and lets
    the map walk at the sensor's drift (at least 0.003 m/√s, so that early estimates keep giving
    way to later, closer views)."""
    return {
        "map_sigma": max(scan.range_sigma, 0.005),
        "map_process_noise": max(scan.drift_position, 0.003),
    }


def _rotation(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation matrix of a rotation vector [rad] (Rodrigues)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot: NDArray[np.float64] = np.eye(3) + math.sin(angle) * kx
    rot += (1.0 - math.cos(angle)) * (kx @ kx)
    return rot


def _ray_visible(model: mujoco.MjModel, g: int) -> bool:
    """Whether ``mj_multiRay`` with :data:`TERRAIN_GEOM_GROUPS` (static geoms included, no body
    excluded) tests geom ``g``: in a terrain group, and not invisible (alpha 0, of its own colour
    or of its material's)."""
    group = min(max(int(model.geom_group[g]), 0), len(TERRAIN_GEOM_GROUPS) - 1)
    if not TERRAIN_GEOM_GROUPS[group]:
        return False
    mat = int(model.geom_matid[g])
    alpha = model.mat_rgba[mat, 3] if mat >= 0 else model.geom_rgba[g, 3]
    return bool(alpha != 0)


def ray_caster(model: mujoco.MjModel) -> _core.RayCaster:
    """The terrain geoms of ``model`` that a scan's rays may hit (those ``mj_multiRay`` tests
    with :data:`TERRAIN_GEOM_GROUPS`) as an ``envs._core.RayCaster``: the heightfield and the
    boxes, with the model's own numbers (float32 elevation, sizes) and the poses MuJoCo's
    kinematics gives them, so that its distances are ``mj_multiRay``'s.

    Raises:
        ConfigError: a terrain geom the caster cannot represent (a plane, a mesh, a second
            heightfield), or one on a moving body: use ``ScanConfig(backend="mujoco")``.
    """
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    hfield: int | None = None
    boxes: list[int] = []
    for g in range(model.ngeom):
        if not _ray_visible(model, g):
            continue
        name = model.geom(g).name or f"#{g}"
        if model.body_weldid[model.geom_bodyid[g]] != 0:
            raise ConfigError(
                f"ScanConfig.backend='rust' casts against static terrain only: geom {name!r} "
                "moves (use backend='mujoco')"
            )
        kind = int(model.geom_type[g])
        if kind == mujoco.mjtGeom.mjGEOM_BOX:
            boxes.append(g)
        elif kind == mujoco.mjtGeom.mjGEOM_HFIELD and hfield is None:
            hfield = g
        else:
            what = mujoco.mjtGeom(kind).name.removeprefix("mjGEOM_").lower()
            if kind == mujoco.mjtGeom.mjGEOM_HFIELD:
                what = "second heightfield"
            raise ConfigError(
                f"ScanConfig.backend='rust' casts against one heightfield and boxes: geom "
                f"{name!r} is a {what} (use backend='mujoco')"
            )
    ids = np.array(boxes, dtype=np.intp)
    boxes_kw = {
        "box_pos": data.geom_xpos[ids].copy(),
        "box_mat": data.geom_xmat[ids].copy(),
        "box_size": np.array(model.geom_size[ids], dtype=np.float64),
    }
    if hfield is None:
        return _core.RayCaster(**boxes_kw)
    h = int(model.geom_dataid[hfield])
    nrow, ncol = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
    adr = int(model.hfield_adr[h])
    return _core.RayCaster(
        hfield_data=model.hfield_data[adr : adr + nrow * ncol].reshape(nrow, ncol),
        hfield_size=np.array(model.hfield_size[h], dtype=np.float64),
        hfield_pos=data.geom_xpos[hfield].copy(),
        hfield_mat=data.geom_xmat[hfield].copy(),
        **boxes_kw,
    )


class HeightScanner:
    """The height scan of the robot in ``model`` (its torso body ``body``).

    Holds the sensor's drift state: make one per robot and episode. ``scan`` reads the geom
    poses of ``data`` as the last ``mj_forward`` or ``mj_step`` left them (the Rust backend
    reads the terrain's once, at construction: it is static).

    A scan is three steps, which :meth:`scan` runs in turn and ``envs.batch.BatchSim`` runs for
    every robot at once (the casts of all robots in one parallel call): :meth:`rays` (the drift
    and the jittered pattern), :meth:`distances` (the cast) and :meth:`hits` (range noise,
    dropout, drift). The random draws come in the same order either way.

    Raises:
        ConfigError: (backend ``"rust"``) terrain geoms the Rust caster cannot represent
            (:func:`ray_caster`).
    """

    def __init__(self, model: mujoco.MjModel, config: ScanConfig | None = None) -> None:
        self.model = model
        self.config = config or ScanConfig()
        self.torso = model.body("body").id
        self._cells, self._cell_size = self.config.pattern()
        self.num_rays = len(self._cells)
        self._drift_p = np.zeros(3)
        self._drift_r = np.zeros(3)
        self._last_time: float | None = None
        self._geomid = np.zeros(self.num_rays, dtype=np.int32)
        self._dist = np.zeros(self.num_rays)
        self._mount = np.array(self.config.mount, dtype=np.float64)
        self.caster: _core.RayCaster | None = (
            ray_caster(model) if self.config.backend == "rust" else None
        )
        """The terrain for the Rust backend (None with ``backend="mujoco"``)."""
        self.last_origin: NDArray[np.float64] | None = None
        """The sensor's origin at the last scan (3,) [m, world frame], as the sensor has it
        (with its drift): where every ray of that scan starts, for the free space the fusion
        clears along it."""

    def origin(self, data: mujoco.MjData) -> NDArray[np.float64]:
        """The sensor's origin (3,) [m, world frame], without drift."""
        r_world_body = data.xmat[self.torso].reshape(3, 3)
        return np.asarray(data.xpos[self.torso] + r_world_body @ self._mount, dtype=np.float64)

    def rays(
        self, data: mujoco.MjData, rng: np.random.Generator
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The first step of a scan: the drift walked on to now, and the rays, from the sensor's
        origin (3,) [m, world frame, without drift] along unit directions (K, 3) to this scan's
        jittered pattern."""
        cfg = self.config
        if data.xpos.shape[0] != self.model.nbody:
            raise ShapeError(
                f"data has {data.xpos.shape[0]} bodies, the scanner's model {self.model.nbody}"
            )
        # The drift walks on between scans, by the time since the last one.
        if self._last_time is not None and (cfg.drift_position or cfg.drift_rotation):
            dt = max(0.0, float(data.time) - self._last_time)
            self._drift_p += rng.normal(0.0, cfg.drift_position * math.sqrt(dt), 3)
            self._drift_r += rng.normal(0.0, cfg.drift_rotation * math.sqrt(dt), 3)
        self._last_time = float(data.time)
        origin = self.origin(data)
        base = data.xpos[self.torso]
        r = data.xmat[self.torso].reshape(3, 3)
        yaw = math.atan2(r[1, 0], r[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        cells = self._cells + rng.uniform(-0.5, 0.5, self._cells.shape) * self._cell_size[:, None]
        targets = np.empty((self.num_rays, 3))
        targets[:, 0] = base[0] + c * cells[:, 0] - s * cells[:, 1]
        targets[:, 1] = base[1] + s * cells[:, 0] + c * cells[:, 1]
        targets[:, 2] = base[2] - NOMINAL_TORSO_HEIGHT
        vec = targets - origin
        vec /= np.linalg.norm(vec, axis=1, keepdims=True)
        return origin, vec

    def distances(
        self, data: mujoco.MjData, origin: NDArray[np.float64], vec: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The second step: each ray's distance to the terrain (K,) [m], -1 for no hit within
        :attr:`ScanConfig.max_range`, cast by the configured backend."""
        if self.caster is not None:
            return self.caster.cast(origin, vec, self.config.max_range)
        _multi_ray(
            self.model,
            data,
            origin,
            vec,
            self._geomid,
            self._dist,
            self.num_rays,
            self.config.max_range,
        )
        return np.where(self._geomid < 0, -1.0, self._dist)

    def hits(
        self,
        origin: NDArray[np.float64],
        vec: NDArray[np.float64],
        dist: NDArray[np.float64],
        rng: np.random.Generator,
    ) -> NDArray[np.float64]:
        """The last step: the hits (K, 3) [m, world frame] of the rays ``origin`` + ``dist`` ·
        ``vec`` with the sensor model (range noise, dropout, drift), NaN rows for rays that
        returned nothing; sets :attr:`last_origin`."""
        cfg = self.config
        dist = np.array(dist, dtype=np.float64)
        missed = (dist < 0.0) | (dist > cfg.max_range)
        if cfg.range_sigma:
            dist += rng.normal(0.0, cfg.range_sigma, self.num_rays)
        if cfg.dropout:
            missed |= rng.random(self.num_rays) < cfg.dropout
        hits = origin + dist[:, None] * vec
        if self._drift_p.any() or self._drift_r.any():
            hits = origin + (hits - origin) @ _rotation(self._drift_r).T + self._drift_p
        self.last_origin = origin + self._drift_p
        hits[missed] = np.nan
        return hits

    def scan(self, data: mujoco.MjData, rng: np.random.Generator) -> NDArray[np.float64]:
        """One scan: ray hits (K, 3) [m, world frame], NaN rows for rays that returned nothing
        (no hit within :attr:`ScanConfig.max_range`, or dropped out). With every noise at 0 the
        hits lie exactly on the terrain's surface."""
        origin, vec = self.rays(data, rng)
        return self.hits(origin, vec, self.distances(data, origin, vec), rng)


def cast_all(
    scanners: list[HeightScanner],
    datas: list[mujoco.MjData],
    rays: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
) -> list[NDArray[np.float64]]:
    """The second step of every scanner's scan (:meth:`HeightScanner.distances`) for rays
    ``rays[i]`` = (origin, directions) of :meth:`HeightScanner.rays`: with the Rust backend
    and one pattern, every robot's rays in one parallel call (``envs._core.cast_rays``); else
    one scanner after the other."""
    casters = [s.caster for s in scanners if s.caster is not None]
    ranges = {s.config.max_range for s in scanners}
    counts = {s.num_rays for s in scanners}
    if scanners and len(casters) == len(scanners) and len(ranges) == 1 and len(counts) == 1:
        dist = _core.cast_rays(
            casters,
            np.stack([o for o, _ in rays]),
            np.stack([v for _, v in rays]),
            ranges.pop(),
        )
        return list(dist)
    return [s.distances(d, o, v) for s, d, (o, v) in zip(scanners, datas, rays, strict=True)]


def _multi_ray(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    origin: NDArray[np.float64],
    vec: NDArray[np.float64],
    geomid: NDArray[np.int32],
    dist: NDArray[np.float64],
    nray: int,
    cutoff: float,
) -> None:
    """``mujoco.mj_multiRay`` against the terrain's geom group only (static geoms included, no
    body excluded: the group already leaves the robot out), writing ``geomid`` and ``dist``
    (-1 for no hit). Recent MuJoCo releases take a ``normal`` output before ``nray``; older ones
    do not."""
    flat = np.ascontiguousarray(vec.reshape(-1))
    try:
        mujoco.mj_multiRay(
            model, data, origin, flat, TERRAIN_GEOM_GROUPS, 1, -1, geomid, dist, None, nray, cutoff
        )
    except TypeError:
        mujoco.mj_multiRay(
            model, data, origin, flat, TERRAIN_GEOM_GROUPS, 1, -1, geomid, dist, nray, cutoff
        )
