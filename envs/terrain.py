"""Seeded terrain courses for MuJoCo: heightfields plus boxes, and batched height/normal queries.

A :class:`Course` chains terrain segments along world +x; :meth:`Course.build` turns it into a
:class:`Terrain`: a height grid (MuJoCo heightfield) plus axis-aligned boxes where a heightfield
cannot carry the shape (sharp stair edges, gap walls, stepping stones). A :class:`Terrain` writes
itself as MJCF fragments (:meth:`Terrain.mjcf_asset`, :meth:`Terrain.mjcf_worldbody`) and answers
height and surface-normal queries that match MuJoCo's collision surface.

Course layout (world frame, metres): the robot spawns at the origin. Flat ground at height 0
covers ``x ∈ [-back_pad, run_up]`` (``back_pad ≥ 1.5``); the first segment starts at
``x = run_up``; each segment starts at the height where the previous one ended (an incline or a
flight of stairs leaves a plateau); a flat ``end_pad`` follows the last segment. The course spans
``y ∈ [-width/2, width/2]`` (rounded up to whole grid cells). Beyond the extent there is no
ground at all: MuJoCo has nothing to collide with there.

How MuJoCo 4 maps a heightfield to the world (checked against mujoco 4.0.1 by compiling models
and casting rays with ``mj_ray``, and by colliding small spheres; see ``tests/test_terrain.py``):

- ``<hfield size="rx ry ez base">``: the grid spans ``[-rx, rx] × [-ry, ry]`` in the geom frame;
  vertex (row r, column c) of ``mjModel.hfield_data`` lies at
  ``x = -rx + 2·rx·c/(ncol-1)``, ``y = -ry + 2·ry·r/(nrow-1)``; row 0 is the −y edge.
- The ``elevation`` attribute lists rows top-to-bottom (row 0 is the +y edge, like an image), so
  the compiled data is the XML rows reversed.
- The compiler normalises elevation data to [0, 1] (subtract the minimum, divide by the range if it
  is not 0) and stores it as float32. The surface is at ``z = geom_pos_z + ez·data`` and a base box
  reaches ``base`` further down. ``ez`` and ``base`` must be positive. Data written into
  ``mjModel.hfield_data`` at run time is used as it is, without normalisation.
- Each cell is split into two triangles along the diagonal from vertex (r, c) to (r+1, c+1), i.e.
  from its (−x, −y) corner to its (+x, +y) corner. Ray casts and collisions (a union of triangular
  prisms) use the same split.

So :class:`Terrain` puts the hfield geom at ``z ≈ min(heights)`` (shifted by under one float32
step so that height 0 is exact), sets ``ez = max - min``, and stores its heights already rounded
to what MuJoCo will hold (``base + ez·float32(normalised)``). The queries then interpolate on
those same triangles, and a vertical ray from above hits the queried height to float64 rounding
(≈1e-14 m in the tests). The compiled ``hfield_data`` equals :attr:`Terrain.hfield_data` bit
for bit.

How sharp edges are made. A heightfield cannot represent a vertical step: any jump becomes a
ramp one cell wide. Segments with edges (stairs, gaps, stepping stones) therefore cover their
whole footprint with boxes, including a flat landing of at least 0.2 m (≥ 2 cells) at each end.
Inside the footprint, apart from the first and last cell, the heightfield drops to a floor below
every box top. The ramp from the surrounding ground down to that floor then lies entirely under
the landing boxes, and every edge the robot can touch is a box edge. In gaps and between stepping
stones, that floor is the visible bottom. One exception: where a box segment directly follows or
precedes sloped ground, the heightfield cell that straddles the junction rounds the slope change,
as every slope change on a heightfield does. There it can rise above the landing box top by at
most ``resolution·|slope|/4`` (5.8 mm at 30° with 4 cm cells). The queries include it, as MuJoCo
does. A flat segment in between avoids it.

Precision: MuJoCo stores the grid as float32, so the surface has steps of about
``6e-8 × (max - min height)``: about 1e-7 m for a 1.5 m height range, and about 3e-6 in facet
normals at 4 cm cells. Height 0 (the spawn pad) is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from envs.errors import ConfigError, NonFiniteError, ShapeError

FloatArray = NDArray[np.float64]

DEFAULT_RESOLUTION = 0.04
"""Default grid spacing [m].

Why 4 cm: features much smaller than the 3.6 cm foot radius do not affect a sphere foot. Also,
every cell under a foot's bounding box is a candidate contact, so a sphere-hfield collision
costs roughly (foot diameter / spacing)² prism tests. On mujoco 4.0.1 (2-core machine, four
0.036 m feet on rough ground) a 2 cm grid gave 62–120 contacts and 125–330 µs per step; 4 cm gave
about 23 contacts and 57–87 µs per step, the same as 5 cm. 4 cm still resolves the roughness
lattice (≥ 5 cm), sine wavelengths (≥ 0.3 m) and rocks (≥ 8 cm across). Sharp edges are boxes
anyway (see the module docstring).
"""

MIN_LANDING = 0.2
"""Smallest flat landing [m] at each end of a box-covered segment: 2 cells of the coarsest grid."""

_MAX_RESOLUTION = 0.1  # MIN_LANDING must span ≥ 2 cells: the hfield ramp hides under the landing.
_MAX_VERTICES = 4_000_000  # beyond this the inline MJCF text (~11 B per vertex) gets unwieldy
_FLOOR_DROP = 0.05  # hfield floor under stairs sits this far below the lowest tread [m]
_BOX_OVERLAP = 0.05  # boxes reach this far below the hfield floor, so no crack shows [m]
_SEGMENT_STREAM = 0  # SeedSequence spawn_key prefix of the per-segment substreams
_COURSE_STREAM = 1  # spawn_key prefix of the stream random_course draws its layout from


# --------------------------------------------------------------------------------------------
# Validation helpers


def _check_range(owner: object, name: str, value: float, lo: float, hi: float) -> float:
    """Return ``value`` as float if it is a finite real number in ``[lo, hi]``, else raise."""
    qual = f"{type(owner).__name__}.{name}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{qual} must be a number in [{lo:g}, {hi:g}], got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ConfigError(f"{qual} must be in [{lo:g}, {hi:g}], got {v:g}")
    return v


def _check_int(owner: object, name: str, value: int, lo: int, hi: int) -> int:
    """Return ``value`` if it is an integer in ``[lo, hi]``, else raise ConfigError."""
    qual = f"{type(owner).__name__}.{name}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{qual} must be an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= int(value) <= hi:
        raise ConfigError(f"{qual} must be in [{lo}, {hi}], got {int(value)}")
    return int(value)


def _set_float(obj: object, name: str, lo: float, hi: float) -> None:
    """Validate a float field of a frozen dataclass in place, storing it as a Python float."""
    object.__setattr__(obj, name, _check_range(obj, name, getattr(obj, name), lo, hi))


def _set_int(obj: object, name: str, lo: int, hi: int) -> None:
    """Validate an int field of a frozen dataclass in place."""
    object.__setattr__(obj, name, _check_int(obj, name, getattr(obj, name), lo, hi))


def _smoothstep(t: FloatArray) -> FloatArray:
    """C¹ ramp from 0 to 1 on ``t ∈ [0, 1]`` (clipped outside)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _end_window(u: FloatArray, length: float, ramp: float) -> FloatArray:
    """Weight (n,) that rises 0→1 over ``ramp`` at both ends of ``[0, length]``: keeps a segment's
    relief at 0 where it meets its neighbours, so heights stay continuous along the course."""
    return _smoothstep(u / ramp) * _smoothstep((length - u) / ramp)


def _value_noise(
    u: FloatArray,
    v: FloatArray,
    size_u: float,
    size_v: float,
    scale: float,
    rng: np.random.Generator,
) -> FloatArray:
    """Smooth seeded noise in ``[-1, 1]``, shape (len(v), len(u)).

    Uniform random values on a square lattice of spacing ``scale`` [m] covering
    ``[0, size_u] × [0, size_v]``, blended with smoothstep-weighted bilinear interpolation (C¹).
    The lattice, and so the random draws, depend only on the sizes and ``scale``, not on where the
    grid samples it: the same seed gives the same ground at every resolution.
    """
    nu = math.ceil(size_u / scale) + 2
    nv = math.ceil(size_v / scale) + 2
    nodes = rng.uniform(-1.0, 1.0, size=(nv, nu))
    fu = np.clip(u / scale, 0.0, nu - 1.000001)
    fv = np.clip(v / scale, 0.0, nv - 1.000001)
    iu = np.floor(fu).astype(np.intp)
    iv = np.floor(fv).astype(np.intp)
    tu = _smoothstep(fu - iu)[None, :]
    tv = _smoothstep(fv - iv)[:, None]
    n00 = nodes[iv[:, None], iu[None, :]]
    n01 = nodes[iv[:, None], iu[None, :] + 1]
    n10 = nodes[iv[:, None] + 1, iu[None, :]]
    n11 = nodes[iv[:, None] + 1, iu[None, :] + 1]
    bottom = n00 + tu * (n01 - n00)
    top = n10 + tu * (n11 - n10)
    out: FloatArray = bottom + tv * (top - bottom)
    return out


# --------------------------------------------------------------------------------------------
# Segments


@dataclass(frozen=True)
class _Context:
    """What a segment needs to fill its part of the grid (world frame, metres)."""

    x0: float  # segment start
    z0: float  # ground height where the segment starts
    u: FloatArray  # (n,) x - x0 of the grid columns inside [x0, x0 + length)
    y: FloatArray  # (nrow,) y of the grid rows
    y_min: float
    y_max: float
    dx: float  # grid spacing
    rng: np.random.Generator  # this segment's own substream


@dataclass(frozen=True)
class _Piece:
    """A realized segment: heights (nrow, n) [m] for its columns, boxes, and its end height."""

    heights: FloatArray
    z_end: float
    box_lo: tuple[tuple[float, float, float], ...] = ()  # (x, y, z) minimum corners
    box_hi: tuple[tuple[float, float, float], ...] = ()  # (x, y, z) maximum corners


def _floor_with_landings(ctx: _Context, length: float, floor: float, z_end: float) -> FloatArray:
    """Heights of a box-covered segment: ``floor`` except the first and last cell, which meet the
    neighbouring ground (``z0`` at the start, ``z_end`` at the end). The landing boxes (≥ 2 cells
    long) hide the one-cell ramps between those columns and the floor."""
    col = np.full(ctx.u.shape, floor)
    col[ctx.u < ctx.dx * (1.0 - 1e-9)] = ctx.z0
    col[ctx.u > length - ctx.dx * (1.0 - 1e-9)] = z_end
    return np.broadcast_to(col, (ctx.y.size, ctx.u.size)).copy()


@dataclass(frozen=True)
class FlatSegment:
    """Level ground.

    Attributes:
        length: extent along +x [m], in [0.1, 100]; default 2.0.
    """

    length: float = 2.0
    kind: ClassVar[str] = "flat"

    def __post_init__(self) -> None:
        _set_float(self, "length", 0.1, 100.0)

    def _realize(self, ctx: _Context) -> _Piece:
        return _Piece(np.full((ctx.y.size, ctx.u.size), ctx.z0), ctx.z0)


@dataclass(frozen=True)
class SineSegment:
    """Smooth uneven ground: a sum of sines in x and y, level on average.

    ``h = z0 + w(u)·(amplitude/2)·(sin(2π u/λ + φx) + sin(2π (y - y_min)/λ + φy))``, where
    ``u = x - x0``, the phases φ come from the segment's seed, and ``w`` ramps from 0 to 1 over
    ``min(λ/2, length/4)`` at both ends so the segment joins its neighbours without a step. Heights
    therefore stay within ``z0 ± amplitude``, and reach it where both sines peak.

    Attributes:
        length: extent along +x [m], in [0.5, 100]; default 4.0.
        amplitude: peak deviation from z0 [m], in [0, 0.25] and at most ``wavelength/π`` (a
            steepest slope of 45° along each axis); default 0.05.
        wavelength: period λ of both sines [m], in [0.3, 10]; default 1.0.
    """

    length: float = 4.0
    amplitude: float = 0.05
    wavelength: float = 1.0
    kind: ClassVar[str] = "sine"

    def __post_init__(self) -> None:
        _set_float(self, "length", 0.5, 100.0)
        _set_float(self, "wavelength", 0.3, 10.0)
        _set_float(self, "amplitude", 0.0, min(0.25, self.wavelength / math.pi))

    def _realize(self, ctx: _Context) -> _Piece:
        phase_x, phase_y = ctx.rng.uniform(0.0, 2.0 * math.pi, size=2)
        k = 2.0 * math.pi / self.wavelength
        ramp = min(self.wavelength / 2.0, self.length / 4.0)
        w = _end_window(ctx.u, self.length, ramp)
        relief = (
            0.5
            * self.amplitude
            * (
                np.sin(k * ctx.u + phase_x)[None, :]
                + np.sin(k * (ctx.y - ctx.y_min) + phase_y)[:, None]
            )
        )
        return _Piece(ctx.z0 + w[None, :] * relief, ctx.z0)


@dataclass(frozen=True)
class InclineSegment:
    """A plane rising (or, for a negative slope, falling) along +x, with seeded roughness.

    ``h = z0 + tan(slope)·u + w(u)·roughness·noise(u, y)``, where ``noise`` is smooth value noise
    in [-1, 1] on a lattice of spacing ``roughness_scale``, and ``w`` fades it in and out over
    ``min(0.25, length/4)`` m at the ends. The segment ends at ``z0 + length·tan(slope)`` and the
    next segment carries on from that height (a plateau when the next segment is flat).

    Attributes:
        length: horizontal extent along +x [m], in [0.5, 100]; default 4.0.
        slope_deg: slope [deg], in [-30, 30] (Spot's published limit is ±30°); negative is
            downhill; default 20.0.
        roughness: peak amplitude of the noise [m], in [0, 0.1]; default 0.02.
        roughness_scale: lattice spacing of the noise [m], in [0.05, 2], and at least two grid cells
            (checked when the course is built); default 0.1.
    """

    length: float = 4.0
    slope_deg: float = 20.0
    roughness: float = 0.02
    roughness_scale: float = 0.1
    kind: ClassVar[str] = "incline"

    def __post_init__(self) -> None:
        _set_float(self, "length", 0.5, 100.0)
        _set_float(self, "slope_deg", -30.0, 30.0)
        _set_float(self, "roughness", 0.0, 0.1)
        _set_float(self, "roughness_scale", 0.05, 2.0)

    @property
    def rise(self) -> float:
        """Height gained over the segment [m] (negative downhill)."""
        return self.length * math.tan(math.radians(self.slope_deg))

    def _realize(self, ctx: _Context) -> _Piece:
        noise = _value_noise(
            ctx.u,
            ctx.y - ctx.y_min,
            self.length,
            ctx.y_max - ctx.y_min,
            self.roughness_scale,
            ctx.rng,
        )
        w = _end_window(ctx.u, self.length, min(0.25, self.length / 4.0))
        grade = math.tan(math.radians(self.slope_deg))
        h = ctx.z0 + grade * ctx.u[None, :] + self.roughness * w[None, :] * noise
        return _Piece(h, ctx.z0 + self.rise)


@dataclass(frozen=True)
class StairsSegment:
    """A flight of stairs made of full-width boxes with sharp edges.

    Layout along +x from the segment start x0: a landing at z0, then ``num_steps`` treads
    ``run`` long, the k-th (k = 1..n) at ``z0 ± k·rise``, then an exit landing at the final
    height. The first riser stands at ``x0 + landing``. The course carries on from
    ``z0 ± num_steps·rise``.

    Attributes:
        rise: height of each step [m], in [0.02, 0.30] (Spot's published max step is 0.30;
            US code stairs are 0.178); default 0.17.
        run: tread depth [m], in [0.15, 2.0] (US code stairs: 0.254–0.279); default 0.30.
        num_steps: number of risers, in [1, 50]; default 5.
        direction: ``"up"`` or ``"down"`` (along +x); default ``"up"``.
        landing: flat length before the first and after the last riser [m], in [0.2, 5];
            default 0.5.
    """

    rise: float = 0.17
    run: float = 0.30
    num_steps: int = 5
    direction: Literal["up", "down"] = "up"
    landing: float = 0.5
    kind: ClassVar[str] = "stairs"

    def __post_init__(self) -> None:
        _set_float(self, "rise", 0.02, 0.30)
        _set_float(self, "run", 0.15, 2.0)
        _set_int(self, "num_steps", 1, 50)
        _set_float(self, "landing", MIN_LANDING, 5.0)
        if self.direction not in ("up", "down"):
            raise ConfigError(
                f"StairsSegment.direction must be 'up' or 'down', got {self.direction!r}"
            )

    @property
    def length(self) -> float:
        """Extent along +x [m]: two landings plus ``num_steps`` treads."""
        return 2.0 * self.landing + self.num_steps * self.run

    @property
    def total_rise(self) -> float:
        """Height change over the segment [m] (negative for stairs down)."""
        sign = 1.0 if self.direction == "up" else -1.0
        return sign * self.num_steps * self.rise

    def _realize(self, ctx: _Context) -> _Piece:
        sign = 1.0 if self.direction == "up" else -1.0
        z_end = ctx.z0 + self.total_rise
        floor = min(ctx.z0, z_end) - _FLOOR_DROP
        bottom = floor - _BOX_OVERLAP
        lo: list[tuple[float, float, float]] = []
        hi: list[tuple[float, float, float]] = []
        # Landing box, then one box per tread; the last tread runs on to the segment's end.
        edges = [0.0, *(self.landing + k * self.run for k in range(self.num_steps)), self.length]
        for k in range(self.num_steps + 1):
            top = ctx.z0 + sign * k * self.rise
            lo.append((ctx.x0 + edges[k], ctx.y_min, bottom))
            hi.append((ctx.x0 + edges[k + 1], ctx.y_max, top))
        h = _floor_with_landings(ctx, self.length, floor, z_end)
        return _Piece(h, z_end, tuple(lo), tuple(hi))


@dataclass(frozen=True)
class RocksSegment:
    """Level ground strewn with seeded rounded rocks (on the heightfield).

    Each rock is a half-ellipsoid ``h·sqrt(1 - (r/R)²)`` with radius R uniform in
    ``[0.5, 1]·max_radius`` and height h uniform in ``[0.3, 1]·max_height``. Overlapping rocks
    merge (the higher one wins). Rock centres are kept R away from the segment's ends, so it joins
    its neighbours at z0.

    Attributes:
        length: extent along +x [m], in [0.5, 100] and at least ``2·max_radius``; default 4.0.
        density: rocks per square metre of ground, in [0, 20]; the count is
            ``round(density·length·width)``; default 2.0.
        max_height: tallest rock [m], in [0, 0.30]; default 0.10.
        max_radius: largest rock footprint radius [m], in [0.08, 0.6]; default 0.25.
    """

    length: float = 4.0
    density: float = 2.0
    max_height: float = 0.10
    max_radius: float = 0.25
    kind: ClassVar[str] = "rocks"

    def __post_init__(self) -> None:
        _set_float(self, "max_radius", 0.08, 0.6)
        _set_float(self, "length", max(0.5, 2.0 * self.max_radius), 100.0)
        _set_float(self, "density", 0.0, 20.0)
        _set_float(self, "max_height", 0.0, 0.30)

    def _realize(self, ctx: _Context) -> _Piece:
        h = np.full((ctx.y.size, ctx.u.size), ctx.z0)
        count = round(self.density * self.length * (ctx.y_max - ctx.y_min))
        radius = ctx.rng.uniform(0.5, 1.0, size=count) * self.max_radius
        height = ctx.rng.uniform(0.3, 1.0, size=count) * self.max_height
        cu = radius + ctx.rng.uniform(0.0, 1.0, size=count) * (self.length - 2.0 * radius)
        cy = ctx.rng.uniform(ctx.y_min, ctx.y_max, size=count)
        for r, hr, u0, y0 in zip(radius, height, cu, cy, strict=True):
            cols = np.flatnonzero(np.abs(ctx.u - u0) <= r)
            rows = np.flatnonzero(np.abs(ctx.y - y0) <= r)
            if cols.size == 0 or rows.size == 0:
                continue
            rho2 = ((ctx.u[cols] - u0)[None, :] ** 2 + (ctx.y[rows] - y0)[:, None] ** 2) / r**2
            bump = ctx.z0 + hr * np.sqrt(np.clip(1.0 - rho2, 0.0, None))
            block = h[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
            np.maximum(block, bump, out=block)
        return _Piece(h, ctx.z0)


@dataclass(frozen=True)
class GapsSegment:
    """Level ground cut by full-width gaps (trenches) with sharp box edges.

    Layout along +x: ``spacing`` of solid ground, then ``num_gaps`` times (gap, ``spacing`` of
    solid ground). The gap bottom (the heightfield floor) lies ``depth`` below the ground; the
    solid parts are boxes.

    Attributes:
        gap_width: width of each gap along x [m], in [0.02, 1.5]; default 0.25.
        num_gaps: number of gaps, in [1, 50]; default 3.
        spacing: solid ground between gaps and at both ends [m], in [0.3, 5]; default 0.8.
        depth: depth of the gaps [m], in [0.1, 3] (deeper than Spot's 0.65 m leg means a foot that
            misses finds no ground); default 1.0.
    """

    gap_width: float = 0.25
    num_gaps: int = 3
    spacing: float = 0.8
    depth: float = 1.0
    kind: ClassVar[str] = "gaps"

    def __post_init__(self) -> None:
        _set_float(self, "gap_width", 0.02, 1.5)
        _set_int(self, "num_gaps", 1, 50)
        _set_float(self, "spacing", 0.3, 5.0)
        _set_float(self, "depth", 0.1, 3.0)

    @property
    def length(self) -> float:
        """Extent along +x [m]."""
        return (self.num_gaps + 1) * self.spacing + self.num_gaps * self.gap_width

    def _realize(self, ctx: _Context) -> _Piece:
        floor = ctx.z0 - self.depth
        lo: list[tuple[float, float, float]] = []
        hi: list[tuple[float, float, float]] = []
        pitch = self.spacing + self.gap_width
        for i in range(self.num_gaps + 1):
            xa = ctx.x0 + i * pitch
            lo.append((xa, ctx.y_min, floor - _BOX_OVERLAP))
            hi.append((xa + self.spacing, ctx.y_max, ctx.z0))
        h = _floor_with_landings(ctx, self.length, floor, ctx.z0)
        return _Piece(h, ctx.z0, tuple(lo), tuple(hi))


@dataclass(frozen=True)
class SteppingStonesSegment:
    """Square stepping stones (boxes) over a deep gap, between two solid landings.

    Stones sit on a square lattice of pitch ``spacing`` centred in the field
    ``[x0 + landing, x0 + landing + field_length] × [y_min, y_max]``. Each centre is jittered by
    uniform ±``jitter`` in x and y (then clipped so the stone stays inside the field), and each top
    by uniform ±``height_jitter`` around z0.

    Attributes:
        field_length: length of the stone field along x [m], in [0.5, 50] and at least
            ``stone_size``; default 3.0.
        stone_size: side of each square stone top [m], in [0.1, 1]; default 0.35.
        spacing: centre-to-centre pitch [m], in [stone_size, 2]; default 0.5.
        jitter: horizontal jitter of the centres [m], in [0, 0.25]; jittered stones may touch or
            overlap; default 0.04.
        height_jitter: vertical jitter of the tops [m], in [0, 0.1]; default 0.0.
        depth: depth of the gap between the stones [m], in [0.1, 3]; default 1.0.
        landing: solid ground before and after the field [m], in [0.2, 5]; default 0.5.
    """

    field_length: float = 3.0
    stone_size: float = 0.35
    spacing: float = 0.5
    jitter: float = 0.04
    height_jitter: float = 0.0
    depth: float = 1.0
    landing: float = 0.5
    kind: ClassVar[str] = "stepping_stones"

    def __post_init__(self) -> None:
        _set_float(self, "stone_size", 0.1, 1.0)
        _set_float(self, "spacing", self.stone_size, 2.0)
        _set_float(self, "field_length", max(0.5, self.stone_size), 50.0)
        _set_float(self, "jitter", 0.0, 0.25)
        _set_float(self, "height_jitter", 0.0, 0.1)
        _set_float(self, "depth", 0.1, 3.0)
        _set_float(self, "landing", MIN_LANDING, 5.0)

    @property
    def length(self) -> float:
        """Extent along +x [m]: both landings plus the stone field."""
        return 2.0 * self.landing + self.field_length

    def _realize(self, ctx: _Context) -> _Piece:
        floor = ctx.z0 - self.depth
        bottom = floor - _BOX_OVERLAP
        half = 0.5 * self.stone_size
        xa = ctx.x0 + self.landing
        xb = xa + self.field_length
        width = ctx.y_max - ctx.y_min
        nx = math.floor((self.field_length - self.stone_size) / self.spacing + 1e-9) + 1
        ny = max(1, math.floor((width - self.stone_size) / self.spacing + 1e-9) + 1)
        xs = xa + 0.5 * (self.field_length - (nx - 1) * self.spacing) + self.spacing * np.arange(nx)
        ys = ctx.y_min + 0.5 * (width - (ny - 1) * self.spacing) + self.spacing * np.arange(ny)
        # Draw every jitter even when its amplitude is 0, so changing one amplitude leaves the
        # other draws (and so the rest of the layout) unchanged.
        jx = ctx.rng.uniform(-1.0, 1.0, size=(ny, nx)) * self.jitter
        jy = ctx.rng.uniform(-1.0, 1.0, size=(ny, nx)) * self.jitter
        jz = ctx.rng.uniform(-1.0, 1.0, size=(ny, nx)) * self.height_jitter
        cx = np.clip(xs[None, :] + jx, xa + half, xb - half)
        cy = np.clip(ys[:, None] + jy, ctx.y_min + half, max(ctx.y_min + half, ctx.y_max - half))
        cz = ctx.z0 + jz
        lo: list[tuple[float, float, float]] = [(ctx.x0, ctx.y_min, bottom)]
        hi: list[tuple[float, float, float]] = [(xa, ctx.y_max, ctx.z0)]
        for x, y, z in zip(cx.ravel(), cy.ravel(), cz.ravel(), strict=True):
            lo.append((float(x) - half, max(ctx.y_min, float(y) - half), bottom))
            hi.append((float(x) + half, min(ctx.y_max, float(y) + half), float(z)))
        lo.append((xb, ctx.y_min, bottom))
        hi.append((ctx.x0 + self.length, ctx.y_max, ctx.z0))
        h = _floor_with_landings(ctx, self.length, floor, ctx.z0)
        return _Piece(h, ctx.z0, tuple(lo), tuple(hi))


Segment = (
    FlatSegment
    | SineSegment
    | InclineSegment
    | StairsSegment
    | RocksSegment
    | GapsSegment
    | SteppingStonesSegment
)
"""Any terrain segment."""

_SEGMENT_TYPES = (
    FlatSegment,
    SineSegment,
    InclineSegment,
    StairsSegment,
    RocksSegment,
    GapsSegment,
    SteppingStonesSegment,
)

SEGMENT_KINDS: tuple[str, ...] = tuple(t.kind for t in _SEGMENT_TYPES)
"""Names of the segment types: ``flat, sine, incline, stairs, rocks, gaps, stepping_stones``."""


# --------------------------------------------------------------------------------------------
# Terrain


@dataclass(frozen=True)
class SegmentSpan:
    """Where a course segment ended up in the world (metres, world frame).

    Attributes:
        index: position of the segment in :attr:`Course.segments`.
        kind: the segment type's name (one of :data:`SEGMENT_KINDS`).
        x_start: x where the segment starts.
        x_end: x where it ends (the next segment starts there).
        z_start: ground height at ``x_start``.
        z_end: ground height at ``x_end``.
    """

    index: int
    kind: str
    x_start: float
    x_end: float
    z_start: float
    z_end: float


def _as_points(xy: ArrayLike, name: str = "xy") -> FloatArray:
    """``xy`` as a float64 (N, 2) array; ShapeError or NonFiniteError otherwise."""
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ShapeError(f"{name} must have shape (N, 2), got {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        raise NonFiniteError(f"{name}[{i}, {j}] is {arr[i, j]}: every coordinate must be finite")
    return arr


def _fmt(v: float) -> str:
    """A float as MJCF text that parses back to the same double."""
    return repr(float(v))


def _fmt3(v: Sequence[float] | FloatArray) -> str:
    return " ".join(_fmt(float(c)) for c in v)


@dataclass(frozen=True, eq=False)
class Terrain:
    """A heightfield plus axis-aligned boxes, in the world frame (metres); immutable.

    ``heights[r, c]`` is the ground height at ``(x_min + c·dx, y_min + r·dy)``. Rows run along +y,
    as in ``mjModel.hfield_data``. On construction the heights are rounded to what MuJoCo will
    store (float32 data normalised over ``[min, max]``), so :attr:`heights` is exactly MuJoCo's
    surface. All arrays are read-only copies.

    Attributes:
        heights: (nrow, ncol) float64 vertex heights [m], world frame; nrow, ncol ≥ 2.
        x_min: x of column 0 [m].
        y_min: y of row 0 [m].
        dx: column spacing [m], > 0.
        dy: row spacing [m], > 0.
        box_centers: (K, 3) box centres [m], world frame.
        box_half_sizes: (K, 3) box half-sizes [m], all > 0; boxes are axis-aligned.
        spans: where each course segment lies (empty for a terrain not built from a course).
        name: a label (the preset's name, or empty).
    """

    heights: FloatArray
    x_min: float
    y_min: float
    dx: float
    dy: float
    box_centers: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    box_half_sizes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    spans: tuple[SegmentSpan, ...] = ()
    name: str = ""
    _data: NDArray[np.float32] = field(init=False, repr=False)
    _z_base: float = field(init=False, repr=False)
    _z_scale: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        h = np.array(self.heights, dtype=np.float64)
        if h.ndim != 2 or h.shape[0] < 2 or h.shape[1] < 2:
            raise ShapeError(
                f"Terrain.heights must have shape (nrow, ncol) with both ≥ 2, got {h.shape}"
            )
        if not np.isfinite(h).all():
            i, j = (int(k) for k in np.argwhere(~np.isfinite(h))[0])
            raise NonFiniteError(f"Terrain.heights[{i}, {j}] is {h[i, j]}: heights must be finite")
        for name in ("x_min", "y_min"):
            _set_float(self, name, -1e6, 1e6)
        for name in ("dx", "dy"):
            _set_float(self, name, 1e-4, 100.0)
        centers = np.array(self.box_centers, dtype=np.float64)
        halves = np.array(self.box_half_sizes, dtype=np.float64)
        if centers.size == 0 and halves.size == 0:
            centers, halves = np.zeros((0, 3)), np.zeros((0, 3))
        if centers.ndim != 2 or centers.shape[1] != 3:
            raise ShapeError(f"Terrain.box_centers must have shape (K, 3), got {centers.shape}")
        if halves.shape != centers.shape:
            raise ShapeError(
                f"Terrain.box_half_sizes must have shape {centers.shape} like box_centers, "
                f"got {halves.shape}"
            )
        if not (np.isfinite(centers).all() and np.isfinite(halves).all()):
            raise NonFiniteError("Terrain.box_centers and box_half_sizes must be finite")
        if (halves <= 0.0).any():
            raise ConfigError("Terrain.box_half_sizes must all be > 0")
        # MuJoCo keeps normalised float32 data and scales it by ez at z = geom pos; hold exactly
        # that surface so queries and collisions agree.
        lo, hi = float(h.min()), float(h.max())
        base, scale = lo, hi - lo
        if scale == 0.0:
            scale = 1.0  # MuJoCo requires ez > 0; the data is all 0 then
            data = np.zeros(h.shape, dtype=np.float32)
        else:
            if lo < 0.0 < hi:
                # Shift the base by under one float32 step so that height 0 (the spawn pad) is
                # exactly representable: base + scale·q0 == 0 in float64.
                base = -(scale * float(np.float32(-lo / scale)))
            data = np.clip((h - base) / scale, 0.0, 1.0).astype(np.float32)
            # The compiler re-normalises inline data to [0, 1]: pin the extremes so that is a no-op.
            data.flat[int(np.argmin(h))] = 0.0
            data.flat[int(np.argmax(h))] = 1.0
        quantized = base + scale * data.astype(np.float64)
        lo = base
        for arr in (quantized, data, centers, halves):
            arr.flags.writeable = False
        object.__setattr__(self, "heights", quantized)
        object.__setattr__(self, "box_centers", centers)
        object.__setattr__(self, "box_half_sizes", halves)
        object.__setattr__(self, "spans", tuple(self.spans))
        object.__setattr__(self, "_data", data)
        object.__setattr__(self, "_z_base", lo)
        object.__setattr__(self, "_z_scale", scale)

    # ---- geometry ---------------------------------------------------------------------------

    @property
    def nrow(self) -> int:
        """Number of grid rows (along y)."""
        return int(self.heights.shape[0])

    @property
    def ncol(self) -> int:
        """Number of grid columns (along x)."""
        return int(self.heights.shape[1])

    @property
    def x_max(self) -> float:
        """x of the last column [m]."""
        return self.x_min + (self.ncol - 1) * self.dx

    @property
    def y_max(self) -> float:
        """y of the last row [m]."""
        return self.y_min + (self.nrow - 1) * self.dy

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` [m], world frame: where the heightfield is defined."""
        return (self.x_min, self.x_max, self.y_min, self.y_max)

    @property
    def num_boxes(self) -> int:
        """Number of box geoms K."""
        return int(self.box_centers.shape[0])

    @property
    def hfield_data(self) -> NDArray[np.float32]:
        """(nrow, ncol) float32 normalised elevation in [0, 1], in ``mjModel.hfield_data`` order."""
        return self._data

    @property
    def hfield_pos(self) -> tuple[float, float, float]:
        """World position of the hfield geom [m]: the grid centre, at the lowest height."""
        return (
            self.x_min + 0.5 * (self.ncol - 1) * self.dx,
            self.y_min + 0.5 * (self.nrow - 1) * self.dy,
            self._z_base,
        )

    def hfield_size(self, base_depth: float = 0.5) -> tuple[float, float, float, float]:
        """MuJoCo hfield ``size`` = (radius_x, radius_y, elevation_z, base_z) [m]."""
        _check_range(self, "base_depth", base_depth, 1e-3, 100.0)
        return (
            0.5 * (self.ncol - 1) * self.dx,
            0.5 * (self.nrow - 1) * self.dy,
            self._z_scale,
            float(base_depth),
        )

    # ---- MJCF -------------------------------------------------------------------------------

    def mjcf_asset(
        self, *, name: str = "terrain", inline: bool = True, base_depth: float = 0.5
    ) -> str:
        """The ``<hfield>`` element to put inside ``<asset>``.

        Args:
            name: the hfield asset's name.
            inline: write the elevation data into the XML. If False, only ``nrow``/``ncol`` are
                written, the compiler fills the data with zeros, and you must call
                :meth:`write_hfield` on the compiled model. That is faster for large grids.
            base_depth: thickness of MuJoCo's solid base under the lowest point [m], > 0.
        """
        rx, ry, ez, base = self.hfield_size(base_depth)
        attrs = (
            f'name="{name}" nrow="{self.nrow}" ncol="{self.ncol}" '
            f'size="{_fmt(rx)} {_fmt(ry)} {_fmt(ez)} {_fmt(base)}"'
        )
        if not inline:
            return f"<hfield {attrs}/>"
        # The XML lists rows top (+y) first. Nine significant digits round-trip float32, and 0 and
        # 1 are present, so the compiler's re-normalisation leaves the data unchanged.
        text = " ".join(np.char.mod("%.9g", self.hfield_data[::-1].ravel()).tolist())
        return f'<hfield {attrs} elevation="{text}"/>'

    def mjcf_worldbody(
        self,
        *,
        name: str = "terrain",
        hfield: str = "terrain",
        friction: float | tuple[float, float, float] = 1.0,
        condim: int = 3,
        contype: int = 1,
        conaffinity: int = 1,
        priority: int = 0,
        rgba: tuple[float, float, float, float] = (0.45, 0.5, 0.42, 1.0),
        box_rgba: tuple[float, float, float, float] = (0.6, 0.56, 0.5, 1.0),
        material: str | None = None,
    ) -> str:
        """The terrain geoms to put inside ``<worldbody>``: the hfield and the boxes.

        The hfield geom is named ``name``; the boxes are named ``f"{name}_box_{i}"``
        (``terrain_box_0`` …). Every geom gets the same contact attributes. Keep the alpha of the
        colours above 0: ``mj_ray`` skips invisible geoms.

        Args:
            name: name of the hfield geom and prefix of the box names.
            hfield: name of the hfield asset (as given to :meth:`mjcf_asset`).
            friction: sliding friction, or (sliding, torsional, rolling).
            condim: contact dimensionality (1, 3, 4 or 6).
            contype: collision type bits.
            conaffinity: collision affinity bits.
            priority: contact priority; the geom with higher priority sets the contact parameters.
            rgba: colour of the hfield.
            box_rgba: colour of the boxes.
            material: material asset for all terrain geoms, or None.
        """
        fric = _fmt(friction) if isinstance(friction, (int, float)) else _fmt3(friction)
        common = (
            f'contype="{contype}" conaffinity="{conaffinity}" condim="{condim}" '
            f'friction="{fric}" priority="{priority}"'
        )
        if material is not None:
            common += f' material="{material}"'
        lines = [
            f'<geom name="{name}" type="hfield" hfield="{hfield}" pos="{_fmt3(self.hfield_pos)}" '
            f'{common} rgba="{_fmt3(rgba)}"/>'
        ]
        for i, (c, s) in enumerate(zip(self.box_centers, self.box_half_sizes, strict=True)):
            lines.append(
                f'<geom name="{name}_box_{i}" type="box" pos="{_fmt3(c)}" size="{_fmt3(s)}" '
                f'{common} rgba="{_fmt3(box_rgba)}"/>'
            )
        return "\n".join(lines)

    def mjcf_model(self, *, model_name: str = "terrain") -> str:
        """A complete minimal ``<mujoco>`` document holding just this terrain (tests, previews)."""
        return (
            f'<mujoco model="{model_name}">\n<asset>\n{self.mjcf_asset()}\n</asset>\n'
            f"<worldbody>\n{self.mjcf_worldbody()}\n</worldbody>\n</mujoco>\n"
        )

    def write_hfield(self, model: object, *, name: str = "terrain") -> None:
        """Copy the elevation data into a compiled ``mujoco.MjModel`` (for ``inline=False``).

        Raises:
            ConfigError: the model has no hfield ``name``, or its nrow/ncol differ from this
                terrain's.
        """
        import mujoco  # lazily: the generator itself needs no MuJoCo

        if not isinstance(model, mujoco.MjModel):
            raise ConfigError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, name)
        if hid < 0:
            raise ConfigError(f"model has no hfield named {name!r}")
        shape = (int(model.hfield_nrow[hid]), int(model.hfield_ncol[hid]))
        if shape != (self.nrow, self.ncol):
            raise ConfigError(
                f"hfield {name!r} has (nrow, ncol) = {shape}, expected {(self.nrow, self.ncol)}"
            )
        adr = int(model.hfield_adr[hid])
        model.hfield_data[adr : adr + self.nrow * self.ncol] = self.hfield_data.ravel()

    # ---- queries ----------------------------------------------------------------------------

    def contains(self, xy: ArrayLike) -> NDArray[np.bool_]:
        """(N,) True where a point of ``xy`` (N, 2) [m, world] lies in :attr:`extent` (edges in)."""
        p = _as_points(xy)
        return (
            (p[:, 0] >= self.x_min)
            & (p[:, 0] <= self.x_max)
            & (p[:, 1] >= self.y_min)
            & (p[:, 1] <= self.y_max)
        )

    def _prepare(self, xy: ArrayLike, outside: Literal["raise", "clamp"]) -> FloatArray:
        p = _as_points(xy)
        if outside == "clamp":
            return np.column_stack(
                (np.clip(p[:, 0], self.x_min, self.x_max), np.clip(p[:, 1], self.y_min, self.y_max))
            )
        if outside != "raise":
            raise ConfigError(f"outside must be 'raise' or 'clamp', got {outside!r}")
        out = ~self.contains(p)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise ConfigError(
                f"xy[{i}] = ({p[i, 0]:g}, {p[i, 1]:g}) lies outside the terrain extent "
                f"x ∈ [{self.x_min:g}, {self.x_max:g}], y ∈ [{self.y_min:g}, {self.y_max:g}] "
                f"({int(out.sum())} of {len(p)} points outside); pass outside='clamp' to use the "
                "nearest point of the extent"
            )
        return p

    def _hfield(self, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Heightfield surface at points (N, 2) inside the extent: height (N,), dz/dx, dz/dy."""
        h = self.heights
        u = (p[:, 0] - self.x_min) / self.dx
        v = (p[:, 1] - self.y_min) / self.dy
        c = np.clip(np.floor(u).astype(np.intp), 0, self.ncol - 2)
        r = np.clip(np.floor(v).astype(np.intp), 0, self.nrow - 2)
        fu = u - c
        fv = v - r
        h00, h01 = h[r, c], h[r, c + 1]
        h10, h11 = h[r + 1, c], h[r + 1, c + 1]
        # MuJoCo's split: diagonal from (r, c) to (r+1, c+1). fu ≥ fv is the triangle
        # (r,c)-(r,c+1)-(r+1,c+1), else (r,c)-(r+1,c+1)-(r+1,c).
        lower = fu >= fv
        sx = np.where(lower, h01 - h00, h11 - h10)
        sy = np.where(lower, h11 - h01, h10 - h00)
        z = h00 + fu * sx + fv * sy
        return z, sx / self.dx, sy / self.dy

    def _box_tops(self, p: FloatArray) -> FloatArray:
        """(N,) highest top of the boxes covering each point (edges included), -inf if none."""
        out = np.full(p.shape[0], -np.inf)
        k = self.num_boxes
        if k == 0 or p.shape[0] == 0:
            return out
        c, s = self.box_centers, self.box_half_sizes
        tops = c[:, 2] + s[:, 2]
        chunk = max(1, 1_000_000 // k)  # bounds the (chunk, K) temporaries
        for a in range(0, p.shape[0], chunk):
            q = p[a : a + chunk]
            cover = (np.abs(q[:, None, 0] - c[None, :, 0]) <= s[None, :, 0]) & (
                np.abs(q[:, None, 1] - c[None, :, 1]) <= s[None, :, 1]
            )
            out[a : a + chunk] = np.where(cover, tops[None, :], -np.inf).max(axis=1)
        return out

    def height_and_normal(
        self, xy: ArrayLike, *, outside: Literal["raise", "clamp"] = "raise"
    ) -> tuple[FloatArray, FloatArray]:
        """Ground height and unit surface normal at points, matching MuJoCo's collision surface.

        The ground is the highest of the heightfield (interpolated on MuJoCo's triangles) and the
        tops of the boxes covering the point. On a box top the normal is +z. On a triangle shared
        edge or a box edge, the normal is that of the surface that wins (the ``fu ≥ fv`` triangle
        on a cell diagonal, the box on a coplanar box edge).

        Args:
            xy: (N, 2) points [m], world frame.
            outside: what to do with points outside :attr:`extent`. ``"raise"`` (default) raises
                ConfigError naming the first such point and the extent. ``"clamp"`` answers for the
                nearest point of the extent, which is the edge value. Note that MuJoCo has no
                ground out there at all.

        Returns:
            heights (N,) [m], world frame; normals (N, 3), world frame, unit length, z > 0.

        Raises:
            ShapeError: ``xy`` is not (N, 2).
            NonFiniteError: ``xy`` holds NaN or ±inf.
            ConfigError: a point is outside the extent and ``outside="raise"``.
        """
        p = self._prepare(xy, outside)
        z, gx, gy = self._hfield(p)
        top = self._box_tops(p)
        on_box = top >= z
        z = np.where(on_box, top, z)
        gx = np.where(on_box, 0.0, gx)
        gy = np.where(on_box, 0.0, gy)
        n = np.column_stack((-gx, -gy, np.ones_like(gx)))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return z, n

    def height(self, xy: ArrayLike, *, outside: Literal["raise", "clamp"] = "raise") -> FloatArray:
        """(N,) ground height [m, world] at points ``xy`` (N, 2) [m, world]; see
        :meth:`height_and_normal` for the surface, edge rules and errors."""
        p = self._prepare(xy, outside)
        return np.maximum(self._hfield(p)[0], self._box_tops(p))

    def normal(self, xy: ArrayLike, *, outside: Literal["raise", "clamp"] = "raise") -> FloatArray:
        """(N, 3) unit surface normals (world frame, z > 0) at points ``xy`` (N, 2) [m, world];
        see :meth:`height_and_normal`."""
        return self.height_and_normal(xy, outside=outside)[1]

    # ---- preview ----------------------------------------------------------------------------

    def save_preview(self, path: str | Path, *, dpi: int = 100) -> Path:
        """Write a PNG preview: a top-down height map (boxes included) and height profiles along
        y = 0 and along a foot track (y = 0.17 m), with segment starts marked.

        Draws on matplotlib's Agg canvas directly (no pyplot, no change to the global backend).
        """
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        step = max(self.dx, self.dy, (self.x_max - self.x_min) / 1500.0)
        xs = np.arange(self.x_min, self.x_max, step)
        ys = np.arange(self.y_min, self.y_max, step)
        gx, gy = np.meshgrid(xs, ys)
        z = self.height(np.column_stack((gx.ravel(), gy.ravel()))).reshape(gx.shape)
        length = self.x_max - self.x_min
        fig = Figure(figsize=(min(24.0, 3.0 + 0.6 * length), 6.0), layout="constrained")
        FigureCanvasAgg(fig)
        ax_map, ax_prof = fig.subplots(2, 1, sharex=True)
        im = ax_map.imshow(
            z,
            origin="lower",
            extent=(self.x_min, self.x_max, self.y_min, self.y_max),
            cmap="terrain",
            aspect="auto",
            interpolation="nearest",
        )
        fig.colorbar(im, ax=ax_map, label="height [m]")
        ax_map.set_ylabel("y [m]")
        ax_map.set_title(self.name or "terrain")
        for y_line in (0.0, 0.17):
            y_line = min(max(y_line, self.y_min), self.y_max)
            prof = self.height(np.column_stack((xs, np.full_like(xs, y_line))))
            ax_prof.plot(xs, prof, lw=1.0, label=f"y = {y_line:g} m")
        ax_prof.legend(loc="upper left", fontsize="small")
        ax_prof.set_xlabel("x [m]")
        ax_prof.set_ylabel("height [m]")
        for s in self.spans:
            ax_prof.axvline(s.x_start, color="0.7", lw=0.5)
        out = Path(path)
        from envs.files import savefig_atomic

        savefig_atomic(fig, Path(out), dpi=dpi)
        return out


# --------------------------------------------------------------------------------------------
# Courses


@dataclass(frozen=True)
class Course:
    """Terrain segments chained along world +x, and how to grid them; :meth:`build` makes the
    :class:`Terrain`.

    Attributes:
        segments: the segments in order along +x; any sequence, stored as a tuple.
        seed: non-negative integer. Segment i draws from its own substream
            ``SeedSequence(seed, spawn_key=(0, i))``, so its random layout depends only on the seed,
            its index and its own parameters (and the course width and its x position), never on
            the other segments or any global state. Default 0.
        width: course width along y [m], centred on y = 0, in [1, 50]; rounded up to a whole
            number of cells on each side; default 4.0.
        resolution: grid spacing [m], in [0.01, 0.1]; default :data:`DEFAULT_RESOLUTION`.
        back_pad: flat ground at height 0 behind the origin [m], in [1.5, 20]; default 1.5.
        run_up: flat ground at height 0 ahead of the origin, before the first segment [m], in
            [0, 20]; ``run_up`` plus the length of any leading flat segments must be ≥ 0.5 m, so
            the robot (feet at x ≈ -0.33 … +0.27) always spawns on flat ground; default 1.0.
        end_pad: flat ground after the last segment [m], in [0.5, 20]; default 1.5.
        name: a label carried into :attr:`Terrain.name`.
    """

    segments: Sequence[Segment] = ()
    seed: int = 0
    width: float = 4.0
    resolution: float = DEFAULT_RESOLUTION
    back_pad: float = 1.5
    run_up: float = 1.0
    end_pad: float = 1.5
    name: str = ""

    def __post_init__(self) -> None:
        raw: object = self.segments
        if isinstance(raw, (str, bytes)) or not isinstance(raw, Sequence):
            raise ConfigError(
                f"Course.segments must be a sequence of segments, got {type(raw).__name__}"
            )
        segs = tuple(raw)
        for i, s in enumerate(segs):
            if not isinstance(s, _SEGMENT_TYPES):
                raise ConfigError(
                    f"Course.segments[{i}] must be one of "
                    f"{', '.join(t.__name__ for t in _SEGMENT_TYPES)}, got {type(s).__name__}"
                )
        object.__setattr__(self, "segments", segs)
        _set_int(self, "seed", 0, 2**63 - 1)
        _set_float(self, "width", 1.0, 50.0)
        _set_float(self, "resolution", 0.01, _MAX_RESOLUTION)
        _set_float(self, "back_pad", 1.5, 20.0)
        _set_float(self, "run_up", 0.0, 20.0)
        _set_float(self, "end_pad", 0.5, 20.0)
        lead = self.run_up
        for s in segs:
            if not isinstance(s, FlatSegment):
                break
            lead += s.length
        if segs and lead < 0.5:
            raise ConfigError(
                f"Course.run_up plus the leading flat segments must give ≥ 0.5 m of flat ground "
                f"ahead of the origin (the robot's feet reach x ≈ +0.3 m), got {lead:g} m"
            )
        for i, s in enumerate(segs):
            if isinstance(s, InclineSegment) and s.roughness_scale < 2.0 * self.resolution:
                raise ConfigError(
                    f"Course.segments[{i}]: InclineSegment.roughness_scale must be ≥ 2·resolution "
                    f"= {2.0 * self.resolution:g} m (in [{2.0 * self.resolution:g}, 2]), "
                    f"got {s.roughness_scale:g}"
                )

    @property
    def length(self) -> float:
        """x where the end pad ends [m] (run-up, segments and end pad; back pad not included)."""
        return self.run_up + sum(s.length for s in self.segments) + self.end_pad

    def build(self) -> Terrain:
        """Generate the terrain. The result depends only on this course's fields: the same course
        gives the same heights and boxes byte for byte."""
        dx = self.resolution
        i0 = -math.ceil(self.back_pad / dx - 1e-9)
        i1 = math.ceil(self.length / dx - 1e-9)
        half_cells = math.ceil(0.5 * self.width / dx - 1e-9)
        ncol = i1 - i0 + 1
        nrow = 2 * half_cells + 1
        if nrow * ncol > _MAX_VERTICES:
            raise ConfigError(
                f"Course.resolution {dx:g} m gives a {nrow}×{ncol} grid (> {_MAX_VERTICES} "
                "vertices): use a coarser resolution or a shorter/narrower course"
            )
        xs = np.arange(i0, i1 + 1, dtype=np.float64) * dx
        ys = np.arange(-half_cells, half_cells + 1, dtype=np.float64) * dx
        y_min, y_max = float(ys[0]), float(ys[-1])
        heights = np.zeros((nrow, ncol))
        box_lo: list[tuple[float, float, float]] = []
        box_hi: list[tuple[float, float, float]] = []
        spans: list[SegmentSpan] = []
        x0, z0 = self.run_up, 0.0
        for i, seg in enumerate(self.segments):
            x1 = x0 + seg.length
            cols = np.flatnonzero((xs >= x0 - 1e-9) & (xs < x1 - 1e-9))
            rng = np.random.default_rng(
                np.random.SeedSequence(self.seed, spawn_key=(_SEGMENT_STREAM, i))
            )
            ctx = _Context(x0, z0, xs[cols] - x0, ys, y_min, y_max, dx, rng)
            piece = seg._realize(ctx)
            heights[:, cols] = piece.heights
            box_lo.extend(piece.box_lo)
            box_hi.extend(piece.box_hi)
            spans.append(SegmentSpan(i, seg.kind, x0, x1, z0, piece.z_end))
            x0, z0 = x1, piece.z_end
        heights[:, xs >= x0 - 1e-9] = z0
        lo = np.array(box_lo, dtype=np.float64).reshape(-1, 3)
        hi = np.array(box_hi, dtype=np.float64).reshape(-1, 3)
        return Terrain(
            heights=heights,
            x_min=float(xs[0]),
            y_min=y_min,
            dx=dx,
            dy=dx,
            box_centers=0.5 * (lo + hi),
            box_half_sizes=0.5 * (hi - lo),
            spans=tuple(spans),
            name=self.name,
        )


# --------------------------------------------------------------------------------------------
# Difficulty levels and presets


def segment_from_difficulty(kind: str, level: float, *, descending: bool = False) -> Segment:
    """A segment of type ``kind`` whose parameters grow with ``level`` ∈ [0, 1] (linear in level):

    ========================  ==================================================================
    kind                      parameters at level 0 → level 1
    ========================  ==================================================================
    ``flat``                  length 2 m
    ``sine``                  length 4 m, amplitude 0.02 → 0.12 m, wavelength 2.0 → 1.0 m
    ``incline``               length 4 m, slope 0 → 30°, roughness 0.005 → 0.04 m
    ``stairs``                5 steps, rise 0.04 → 0.25 m, run 0.40 → 0.26 m
    ``rocks``                 length 4 m, density 0.5 → 3 /m², max height 0.03 → 0.20 m
    ``gaps``                  3 gaps, width 0.05 → 0.40 m, spacing 1.0 → 0.6 m, depth 1 m
    ``stepping_stones``       3 m field, stones 0.60 → 0.25 m, gap between stones 0.05 → 0.30 m,
                              jitter 0 → 0.05 m, height jitter 0 → 0.05 m
    ========================  ==================================================================

    Args:
        kind: one of :data:`SEGMENT_KINDS`.
        level: difficulty in [0, 1].
        descending: inclines go downhill and stairs go down (other kinds ignore it).

    Raises:
        ConfigError: unknown ``kind`` or ``level`` outside [0, 1].
    """
    if not isinstance(kind, str) or kind not in SEGMENT_KINDS:
        raise ConfigError(f"kind must be one of {', '.join(SEGMENT_KINDS)}, got {kind!r}")
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0.0 <= level <= 1.0:
        raise ConfigError(f"level must be in [0, 1], got {level!r}")
    t = float(level)
    if kind == "flat":
        return FlatSegment(2.0)
    if kind == "sine":
        return SineSegment(length=4.0, amplitude=0.02 + 0.10 * t, wavelength=2.0 - 1.0 * t)
    if kind == "incline":
        slope = 30.0 * t
        return InclineSegment(
            length=4.0, slope_deg=-slope if descending else slope, roughness=0.005 + 0.035 * t
        )
    if kind == "stairs":
        return StairsSegment(
            rise=0.04 + 0.21 * t,
            run=0.40 - 0.14 * t,
            num_steps=5,
            direction="down" if descending else "up",
        )
    if kind == "rocks":
        return RocksSegment(length=4.0, density=0.5 + 2.5 * t, max_height=0.03 + 0.17 * t)
    if kind == "gaps":
        return GapsSegment(gap_width=0.05 + 0.35 * t, num_gaps=3, spacing=1.0 - 0.4 * t, depth=1.0)
    size = 0.60 - 0.35 * t
    return SteppingStonesSegment(
        field_length=3.0,
        stone_size=size,
        spacing=size + 0.05 + 0.25 * t,
        jitter=0.05 * t,
        height_jitter=0.05 * t,
    )


def course_from_difficulty(
    kind: str,
    level: float,
    seed: int = 0,
    *,
    descending: bool = False,
    width: float = 4.0,
    resolution: float = DEFAULT_RESOLUTION,
) -> Course:
    """A course with one segment from :func:`segment_from_difficulty` after the default run-up,
    followed by the default end pad."""
    seg = segment_from_difficulty(kind, level, descending=descending)
    return Course(
        segments=(seg,),
        seed=seed,
        width=width,
        resolution=resolution,
        name=f"{kind}@{float(level):g}",
    )


def random_course(
    level: float,
    seed: int,
    length: float = 20.0,
    *,
    kinds: Sequence[str] = SEGMENT_KINDS[1:],
    connector: float = 1.0,
    width: float = 4.0,
    resolution: float = DEFAULT_RESOLUTION,
) -> Course:
    """A course mixing segment types at difficulty ``level``, at least ``length`` m of segments.

    Segment kinds are drawn uniformly from ``kinds`` with the course's layout substream
    ``SeedSequence(seed, spawn_key=(1,))``, which is separate from the segments' own substreams.
    Consecutive segments are separated by ``connector`` m of flat ground, so each obstacle is met
    from level ground. Inclines and stairs go down whenever the course is above height 0 and up
    otherwise, which keeps the course near height 0.

    Raises:
        ConfigError: ``level``, ``length``, ``connector`` or ``kinds`` invalid.
    """
    if isinstance(length, bool) or not isinstance(length, (int, float)) or not 1.0 <= length <= 500:
        raise ConfigError(f"length must be in [1, 500] m, got {length!r}")
    if isinstance(connector, bool) or not isinstance(connector, (int, float)):
        raise ConfigError(f"connector must be in [0, 10] m, got {connector!r}")
    if not 0.0 <= connector <= 10.0:
        raise ConfigError(f"connector must be in [0, 10] m, got {connector!r}")
    kinds = tuple(kinds)
    if not kinds or any(k not in SEGMENT_KINDS for k in kinds):
        raise ConfigError(f"kinds must be a non-empty subset of {SEGMENT_KINDS}, got {kinds!r}")
    segment_from_difficulty(kinds[0], level)  # validates level before anything is drawn
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_COURSE_STREAM,)))
    segs: list[Segment] = []
    total, z = 0.0, 0.0
    while total < length:
        if segs and connector >= 0.1:
            segs.append(FlatSegment(connector))
            total += connector
        kind = kinds[int(rng.integers(len(kinds)))]
        seg = segment_from_difficulty(kind, level, descending=z > 1e-9)
        segs.append(seg)
        total += seg.length
        if isinstance(seg, InclineSegment):
            z += seg.rise
        elif isinstance(seg, StairsSegment):
            z += seg.total_rise
    return Course(
        segments=tuple(segs),
        seed=int(seed),
        width=width,
        resolution=resolution,
        name=f"random@{float(level):g}",
    )


def _preset_segments(name: str) -> tuple[tuple[Segment, ...], float]:
    """(segments, run_up) of a named preset."""
    if name == "flat":
        return (FlatSegment(10.0),), 1.0
    if name == "paper":
        # Saraf et al. 2021: bound on flat ground, climb an inclined uneven surface of 20°.
        return (
            FlatSegment(5.0),
            InclineSegment(length=4.0, slope_deg=20.0, roughness=0.02),
            FlatSegment(5.0),
        ), 0.0
    if name == "sine":
        return (SineSegment(length=6.0, amplitude=0.06, wavelength=1.5),), 1.0
    if name == "incline":
        return (InclineSegment(length=4.0, slope_deg=15.0), FlatSegment(2.0)), 1.0
    if name == "stairs":
        # US code stairs (BD's spec for Spot): 7 in rise, 11 in run; up, a landing, then down.
        up = StairsSegment(rise=0.178, run=0.28, num_steps=6, direction="up")
        return (
            up,
            FlatSegment(1.5),
            StairsSegment(rise=0.178, run=0.28, num_steps=6, direction="down"),
        ), 1.0
    if name == "rocks":
        return (RocksSegment(length=6.0),), 1.0
    if name == "gaps":
        return (GapsSegment(),), 1.0
    if name == "stepping_stones":
        return (SteppingStonesSegment(),), 1.0
    if name == "mixed":
        kinds = ("sine", "incline", "rocks", "stairs", "gaps", "stepping_stones")
        segs: list[Segment] = []
        for k in kinds:
            segs += [segment_from_difficulty(k, 0.5), FlatSegment(1.0)]
        segs += [segment_from_difficulty("incline", 0.5, descending=True), FlatSegment(1.0)]
        segs.append(segment_from_difficulty("stairs", 0.5, descending=True))
        return tuple(segs), 1.0
    raise ConfigError(f"preset must be one of {', '.join(PRESET_NAMES)}, got {name!r}")


PRESET_NAMES: tuple[str, ...] = (
    "flat",
    "paper",
    "sine",
    "incline",
    "stairs",
    "rocks",
    "gaps",
    "stepping_stones",
    "mixed",
)
"""Names accepted by :func:`preset_course`."""


def preset_course(
    name: str,
    *,
    seed: int = 0,
    width: float = 4.0,
    resolution: float = DEFAULT_RESOLUTION,
) -> Course:
    """A named course.

    - ``flat``: 10 m of level ground after the run-up.
    - ``paper``: the paper's scenario: 5 m flat (starting at the origin, no extra run-up), 4 m of
      20° incline with 2 cm roughness, 5 m flat plateau at 1.456 m.
    - ``sine``: 6 m of sine-wave ground, amplitude 6 cm, wavelength 1.5 m.
    - ``incline``: a smooth 15° incline, 4 m, then a 2 m plateau.
    - ``stairs``: six US-code steps up (0.178 m rise, 0.28 m run), a 1.5 m landing, six down.
    - ``rocks``, ``gaps``, ``stepping_stones``: the segment defaults.
    - ``mixed``: one of each non-flat kind at level 0.5 separated by 1 m flats, then down again.

    Raises:
        ConfigError: unknown name (the message lists :data:`PRESET_NAMES`).
    """
    segs, run_up = _preset_segments(name)
    return Course(
        segments=segs, seed=seed, width=width, resolution=resolution, run_up=run_up, name=name
    )


__all__ = [
    "DEFAULT_RESOLUTION",
    "MIN_LANDING",
    "PRESET_NAMES",
    "SEGMENT_KINDS",
    "Course",
    "FlatSegment",
    "GapsSegment",
    "InclineSegment",
    "RocksSegment",
    "Segment",
    "SegmentSpan",
    "SineSegment",
    "StairsSegment",
    "SteppingStonesSegment",
    "Terrain",
    "course_from_difficulty",
    "preset_course",
    "random_course",
    "segment_from_difficulty",
]
