"""Tests of envs.terrain: determinism, requested geometry, agreement with MuJoCo, input errors."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np
import pytest

from envs.errors import ConfigError, NonFiniteError, QuadgaitError, ShapeError
from envs.terrain import (
    PRESET_NAMES,
    SEGMENT_KINDS,
    Course,
    FlatSegment,
    GapsSegment,
    InclineSegment,
    RocksSegment,
    SineSegment,
    StairsSegment,
    SteppingStonesSegment,
    Terrain,
    course_from_difficulty,
    preset_course,
    random_course,
    segment_from_difficulty,
)

RAY_TOL = 1e-6  # [m] the brief's bound; the observed agreement is ~1e-14 m


# ---- helpers ---------------------------------------------------------------------------------


def compile_terrain(
    terrain: Terrain, *, inline: bool = True
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A minimal MuJoCo model holding only the terrain fragments."""
    xml = (
        f"<mujoco><asset>{terrain.mjcf_asset(inline=inline)}</asset>"
        f"<worldbody>{terrain.mjcf_worldbody()}</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def ray_down(
    model: mujoco.MjModel, data: mujoco.MjData, xy: np.ndarray, z_top: float
) -> tuple[np.ndarray, np.ndarray]:
    """Heights (N,) and normals (N, 3) where vertical rays from z_top first hit a geom."""
    heights = np.empty(len(xy))
    normals = np.empty((len(xy), 3))
    geom = np.zeros(1, dtype=np.int32)
    down = np.array([0.0, 0.0, -1.0])
    for i, (x, y) in enumerate(xy):
        n = np.zeros(3)
        dist = mujoco.mj_ray(model, data, np.array([x, y, z_top]), down, None, 1, -1, geom, n)
        assert dist >= 0.0, f"ray at ({x}, {y}) missed the terrain"
        heights[i] = z_top - dist
        normals[i] = n
    return heights, normals


def random_points(terrain: Terrain, n: int, seed: int = 0, margin: float = 1e-3) -> np.ndarray:
    x0, x1, y0, y1 = terrain.extent
    rng = np.random.default_rng(seed)
    return rng.uniform([x0 + margin, y0 + margin], [x1 - margin, y1 - margin], size=(n, 2))


def box_tops_naive(terrain: Terrain, xy: np.ndarray) -> np.ndarray:
    """Slow twin of the box part of the query: highest covering box top, -inf where none."""
    out = np.full(len(xy), -np.inf)
    for c, s in zip(terrain.box_centers, terrain.box_half_sizes, strict=True):
        cover = (np.abs(xy[:, 0] - c[0]) <= s[0]) & (np.abs(xy[:, 1] - c[1]) <= s[1])
        out[cover] = np.maximum(out[cover], c[2] + s[2])
    return out


def profile(terrain: Terrain, x0: float, x1: float, y: float, step: float) -> tuple:
    xs = np.arange(x0, x1, step)
    return xs, terrain.height(np.column_stack((xs, np.full_like(xs, y))))


def one_segment(seg: object, seed: int = 0, **kw: object) -> Terrain:
    return Course(segments=(seg,), seed=seed, **kw).build()  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def presets() -> dict[str, Terrain]:
    return {name: preset_course(name, seed=7).build() for name in PRESET_NAMES}


# ---- determinism -----------------------------------------------------------------------------


def _fingerprint(t: Terrain) -> tuple[bytes, bytes, bytes]:
    return t.heights.tobytes(), t.box_centers.tobytes(), t.box_half_sizes.tobytes()


@pytest.mark.parametrize("name", ["paper", "sine", "rocks", "stepping_stones", "mixed"])
def test_same_seed_same_bytes_and_different_seed_differs(name: str) -> None:
    a = preset_course(name, seed=11).build()
    b = preset_course(name, seed=11).build()
    c = preset_course(name, seed=12).build()
    assert _fingerprint(a) == _fingerprint(b)
    assert a.mjcf_asset() == b.mjcf_asset() and a.mjcf_worldbody() == b.mjcf_worldbody()
    assert _fingerprint(a) != _fingerprint(c)


def test_random_course_is_deterministic_and_seed_dependent() -> None:
    a, b = random_course(0.6, seed=3, length=25.0), random_course(0.6, seed=3, length=25.0)
    assert a == b
    assert _fingerprint(a.build()) == _fingerprint(b.build())
    others = [random_course(0.6, seed=s, length=25.0) for s in (4, 5, 6)]
    assert any(o.segments != a.segments for o in others)
    assert sum(s.length for s in a.segments) >= 25.0


def test_segment_substreams_do_not_depend_on_other_segments() -> None:
    # The first segment makes a different number of random draws in the two courses (its rock
    # count differs); the second segment's rocks must not notice.
    rocks = RocksSegment(length=3.0, density=3.0)
    t1 = Course(segments=(RocksSegment(density=1.0), rocks), seed=5).build()
    t2 = Course(segments=(RocksSegment(density=2.0, max_height=0.2), rocks), seed=5).build()
    s1, s2 = t1.spans[1], t2.spans[1]
    assert s1.x_start == s2.x_start
    cols = (np.arange(t1.ncol) * t1.dx + t1.x_min > s1.x_start) & (
        np.arange(t1.ncol) * t1.dx + t1.x_min < s1.x_end
    )
    # The rocks come out the same (the quantisation grid differs with the height range).
    np.testing.assert_allclose(t1.heights[:, cols], t2.heights[:, cols], atol=1e-7)
    assert t1.heights[:, cols].max() > 0.01  # there are rocks to compare


def test_noise_does_not_depend_on_resolution() -> None:
    seg = InclineSegment(length=3.0, slope_deg=10.0, roughness=0.04, roughness_scale=0.12)
    coarse = one_segment(seg, seed=2, resolution=0.04)
    fine = one_segment(seg, seed=2, resolution=0.02)
    # Compare at the coarse vertices of the segment (they are also fine vertices).
    xs = coarse.x_min + np.arange(coarse.ncol) * coarse.dx
    ys = coarse.y_min + np.arange(coarse.nrow) * coarse.dy
    cols = (xs >= coarse.spans[0].x_start) & (xs <= coarse.spans[0].x_end)
    gx, gy = np.meshgrid(xs[cols], ys)
    on_fine = fine.height(np.column_stack((gx.ravel(), gy.ravel()))).reshape(gx.shape)
    np.testing.assert_allclose(on_fine, coarse.heights[:, cols], atol=1e-6)
    assert np.ptp(on_fine - 0.1763 * (gx - 1.0)) > 0.04  # the noise is really there


# ---- requested geometry ----------------------------------------------------------------------


@pytest.mark.parametrize("slope", [-25.0, 10.0, 20.0, 30.0])
def test_incline_slope_roughness_and_plateau(slope: float) -> None:
    seg = InclineSegment(length=4.0, slope_deg=slope, roughness=0.03)
    t = one_segment(seg, seed=1)
    span = t.spans[0]
    xs = t.x_min + np.arange(t.ncol) * t.dx
    ys = t.y_min + np.arange(t.nrow) * t.dy
    cols = (xs >= span.x_start) & (xs <= span.x_end)
    gx, gy = np.meshgrid(xs[cols], ys)
    z = t.heights[:, cols]
    a = np.column_stack((gx.ravel(), gy.ravel(), np.ones(gx.size)))
    coef, *_ = np.linalg.lstsq(a, z.ravel(), rcond=None)
    assert math.degrees(math.atan(coef[0])) == pytest.approx(slope, abs=0.5)
    assert abs(coef[1]) < 0.01
    plane = span.z_start + math.tan(math.radians(slope)) * (gx - span.x_start)
    dev = np.abs(z - plane)
    assert dev.max() <= seg.roughness + 1e-6
    assert dev.max() >= 0.5 * seg.roughness
    assert span.z_end == pytest.approx(4.0 * math.tan(math.radians(slope)))
    plateau = t.height(np.array([[span.x_end + 0.3, 0.0], [t.x_max - 0.1, 1.5]]))
    np.testing.assert_allclose(plateau, span.z_end, atol=1e-6)
    normals = t.normal(np.array([[span.x_end + 0.3, 0.0]]))
    np.testing.assert_allclose(normals, [[0.0, 0.0, 1.0]], atol=1e-6)


@pytest.mark.parametrize("slope", [-30.0, 7.5, 20.0])
def test_normal_tilts_by_the_slope(slope: float) -> None:
    t = one_segment(InclineSegment(length=4.0, slope_deg=slope, roughness=0.0))
    span = t.spans[0]
    rng = np.random.default_rng(0)
    xy = rng.uniform([span.x_start + 0.2, -1.5], [span.x_end - 0.2, 1.5], size=(200, 2))
    n = t.normal(xy)
    # Tolerances: the float32 grid quantises a 4 cm facet's slope to a few 1e-6.
    tilt = np.degrees(np.arccos(n[:, 2]))
    np.testing.assert_allclose(tilt, abs(slope), atol=1e-3)
    np.testing.assert_allclose(n[:, 0], -math.sin(math.radians(slope)), atol=2e-5)
    np.testing.assert_allclose(n[:, 1], 0.0, atol=2e-5)


@pytest.mark.parametrize("direction", ["up", "down"])
def test_stairs_rise_run_and_sharp_edges(direction: Literal["up", "down"]) -> None:
    seg = StairsSegment(rise=0.18, run=0.27, num_steps=4, direction=direction, landing=0.4)
    t = one_segment(seg)
    span = t.spans[0]
    step = 1e-3
    xs, z = profile(t, span.x_start - 0.2, span.x_end + 0.2, 0.3, step)
    sign = 1.0 if direction == "up" else -1.0
    # Every sample sits exactly on one of the tread levels: no ramps, the edges are sharp.
    levels = sign * seg.rise * np.arange(seg.num_steps + 1)
    assert np.abs(z[:, None] - levels[None, :]).min(axis=1).max() < 1e-9
    jumps = np.flatnonzero(np.abs(np.diff(z)) > seg.rise / 2)
    assert len(jumps) == seg.num_steps
    np.testing.assert_allclose(np.diff(z)[jumps], sign * seg.rise, atol=1e-9)
    riser_x = xs[jumps]
    np.testing.assert_allclose(np.diff(riser_x), seg.run, atol=2 * step)
    assert riser_x[0] == pytest.approx(span.x_start + seg.landing, abs=2 * step)
    assert span.z_end == pytest.approx(sign * seg.num_steps * seg.rise)
    assert t.height(np.array([[span.x_end + 0.5, 0.0]]))[0] == pytest.approx(span.z_end)


def test_points_on_a_box_edge_get_the_higher_box() -> None:
    # Binary-exact numbers so the riser lies exactly at x = 1.5 and x = 1.75.
    t = one_segment(StairsSegment(rise=0.125, run=0.25, num_steps=2, landing=0.5))
    h, n = t.height_and_normal(np.array([[1.5, 0.0], [1.75, 1.0], [1.5 - 1e-12, 0.0]]))
    np.testing.assert_array_equal(h, [0.125, 0.25, 0.0])
    np.testing.assert_array_equal(n[:, 2], 1.0)


def test_sine_amplitude() -> None:
    seg = SineSegment(length=6.0, amplitude=0.08, wavelength=1.2)
    t = one_segment(seg, seed=4)
    span = t.spans[0]
    xs = t.x_min + np.arange(t.ncol) * t.dx
    inner = (xs >= span.x_start + seg.wavelength / 2) & (xs <= span.x_end - seg.wavelength / 2)
    z = t.heights[:, inner]
    assert np.abs(z).max() <= seg.amplitude + 1e-9
    assert (z.max() - z.min()) / 2 == pytest.approx(seg.amplitude, rel=0.03)
    assert abs(z.mean()) < 0.1 * seg.amplitude


def test_rocks_heights_and_density() -> None:
    seg = RocksSegment(length=4.0, density=3.0, max_height=0.15, max_radius=0.2)
    t = one_segment(seg, seed=9)
    span = t.spans[0]
    assert 0.3 * seg.max_height <= t.heights.max() <= seg.max_height + 1e-9
    assert t.heights.min() == 0.0
    # Rocks stay inside the segment, so its ends meet the flat ground at 0.
    ends = np.array([[span.x_start, y] for y in (-1.0, 0.0, 1.0)] + [[span.x_end, 0.5]])
    np.testing.assert_allclose(t.height(ends), 0.0, atol=1e-9)
    bumpy = (t.heights > 1e-3).mean()
    assert 0.05 < bumpy < 0.9


def test_gaps_widths_and_depth() -> None:
    seg = GapsSegment(gap_width=0.3, num_gaps=3, spacing=0.6, depth=0.8)
    t = one_segment(seg)
    span = t.spans[0]
    step = 1e-3
    xs, z = profile(t, span.x_start - 0.1, span.x_end + 0.1, -0.7, step)
    assert set(np.round(z, 9)) == {0.0, -0.8}
    in_gap = z < -0.4
    edges = np.flatnonzero(np.diff(in_gap.astype(int)))
    assert len(edges) == 2 * seg.num_gaps
    widths = xs[edges[1::2]] - xs[edges[0::2]]
    np.testing.assert_allclose(widths, seg.gap_width, atol=2 * step)
    assert xs[edges[0]] == pytest.approx(span.x_start + seg.spacing, abs=2 * step)


def test_stepping_stones_layout() -> None:
    seg = SteppingStonesSegment(
        field_length=2.0, stone_size=0.3, spacing=0.5, jitter=0.05, height_jitter=0.04, depth=1.2
    )
    t = one_segment(seg, seed=3)
    stones_c, stones_h = t.box_centers[1:-1], t.box_half_sizes[1:-1]
    nx, ny = 4, 8  # floor((2.0 - 0.3)/0.5) + 1, floor((4.0 - 0.3)/0.5) + 1
    assert len(stones_c) == nx * ny
    np.testing.assert_allclose(stones_h[:, :2], 0.15)
    tops = stones_c[:, 2] + stones_h[:, 2]
    assert np.abs(tops).max() <= seg.height_jitter + 1e-12
    assert np.unique(np.round(tops, 12)).size > 1  # heights are jittered
    np.testing.assert_allclose(t.height(stones_c[:, :2]), tops, atol=1e-12)
    # Well away from every stone, the ground is the deep gap.
    span = t.spans[0]
    rng = np.random.default_rng(0)
    xy = rng.uniform(
        [span.x_start + seg.landing + 0.01, -1.9], [span.x_end - seg.landing - 0.01, 1.9], (2000, 2)
    )
    free = np.isinf(box_tops_naive(t, xy))
    assert free.sum() > 100
    np.testing.assert_allclose(t.height(xy[free]), -seg.depth, atol=1e-6)


def test_heights_are_continuous_across_segment_boundaries() -> None:
    segs = (
        SineSegment(length=3.0, amplitude=0.1, wavelength=1.0),
        InclineSegment(length=3.0, slope_deg=-15.0, roughness=0.05),
        RocksSegment(length=3.0, density=4.0, max_height=0.2),
        InclineSegment(length=3.0, slope_deg=25.0, roughness=0.05),
    )
    t = Course(segments=segs, seed=8, resolution=0.01).build()
    ys = np.linspace(-1.9, 1.9, 39)
    for span in t.spans:
        for x in (span.x_start, span.x_end):
            left = t.height(np.column_stack((np.full_like(ys, x - 0.01), ys)))
            right = t.height(np.column_stack((np.full_like(ys, x + 0.01), ys)))
            # One 1 cm cell either side: only the slope may change the height, never a step.
            assert np.abs(left - right).max() < 0.02 * (1 + math.tan(math.radians(25)))


# ---- agreement with MuJoCo -------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "sine", "rocks", "stairs", "gaps", "stepping_stones"])
def test_queries_match_mujoco_rays(name: str, presets: dict[str, Terrain]) -> None:
    t = presets[name]
    model, data = compile_terrain(t)
    hid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain")
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    assert hid >= 0 and gid >= 0
    assert np.array_equal(model.hfield_data.reshape(t.nrow, t.ncol), t.hfield_data)
    np.testing.assert_array_equal(model.hfield_size[hid], t.hfield_size())
    np.testing.assert_array_equal(model.geom_pos[gid], t.hfield_pos)
    for i in range(t.num_boxes):
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"terrain_box_{i}") >= 0
    xy = random_points(t, 300, seed=1)
    if t.num_boxes:
        # Also sweep across every box edge along a foot track.
        xs = np.arange(t.x_min + 0.01, t.x_max - 0.01, 0.0037)
        xy = np.vstack((xy, np.column_stack((xs, np.full_like(xs, 0.17)))))
    h, n = t.height_and_normal(xy)
    z_top = float(h.max()) + 1.0
    ray_h, ray_n = ray_down(model, data, xy, z_top)
    np.testing.assert_allclose(h, ray_h, atol=RAY_TOL, rtol=0)
    np.testing.assert_allclose(n, ray_n, atol=RAY_TOL, rtol=0)
    np.testing.assert_allclose(t.height(xy), h, atol=0, rtol=0)
    np.testing.assert_allclose(t.normal(xy), n, atol=0, rtol=0)


def test_boxes_are_never_buried_by_the_heightfield(presets: dict[str, Terrain]) -> None:
    for name in ("stairs", "gaps", "stepping_stones", "mixed"):
        t = presets[name]
        xy = random_points(t, 4000, seed=2)
        top = box_tops_naive(t, xy)
        covered = np.isfinite(top)
        assert covered.any()
        np.testing.assert_array_equal(t.height(xy[covered]), top[covered])
        np.testing.assert_array_equal(
            t.normal(xy[covered]), np.tile([0.0, 0.0, 1.0], (covered.sum(), 1))
        )


def test_junction_of_slope_and_box_segment_is_bounded() -> None:
    # Downhill straight onto stairs: the hfield cell across the junction rounds the slope change
    # and may rise above the landing box, by at most resolution·tan(slope)/4.
    slope = 30.0
    # 2.02 m puts the junction in the middle of a cell, where the lip is largest.
    segs = (InclineSegment(length=2.02, slope_deg=-slope, roughness=0.0), StairsSegment())
    t = Course(segments=segs).build()
    x0 = t.spans[1].x_start
    xs = np.linspace(x0, x0 + StairsSegment().landing - 0.01, 500)
    z = t.height(np.column_stack((xs, np.full_like(xs, 0.3))))
    lip = z - t.spans[1].z_start
    bound = t.dx * math.tan(math.radians(slope)) / 4
    assert lip.min() >= -1e-6
    assert 0.5 * bound < lip.max() <= bound + 1e-6
    assert (lip > 1e-6).sum() <= math.ceil(len(xs) * t.dx / (xs[-1] - xs[0]))  # within one cell


def test_runtime_data_path_matches_inline() -> None:
    t = preset_course("rocks", seed=2).build()
    model, data = compile_terrain(t, inline=False)
    t.write_hfield(model)
    assert np.array_equal(model.hfield_data.reshape(t.nrow, t.ncol), t.hfield_data)
    xy = random_points(t, 100, seed=3)
    ray_h, _ = ray_down(model, data, xy, 2.0)
    np.testing.assert_allclose(t.height(xy), ray_h, atol=RAY_TOL, rtol=0)
    with pytest.raises(ConfigError, match="no hfield named"):
        t.write_hfield(model, name="nope")
    other = preset_course("flat").build()
    with pytest.raises(ConfigError, match="nrow, ncol"):
        other.write_hfield(model)


def test_mujoco_triangulation_matches_our_interpolation() -> None:
    # A tiny random grid: the two triangle splits differ by centimetres at cell centres, so this
    # fails loudly if the diagonal or the row order were wrong.
    rng = np.random.default_rng(0)
    t = Terrain(heights=rng.uniform(-0.3, 0.5, (5, 7)), x_min=-0.7, y_min=0.4, dx=0.3, dy=0.2)
    model, data = compile_terrain(t)
    xy = random_points(t, 400, seed=5, margin=1e-6)
    ray_h, ray_n = ray_down(model, data, xy, 2.0)
    h, n = t.height_and_normal(xy)
    np.testing.assert_allclose(h, ray_h, atol=RAY_TOL, rtol=0)
    np.testing.assert_allclose(n, ray_n, atol=RAY_TOL, rtol=0)
    # Vertices sit where the grid says (row 0 at y_min).
    r, c = np.meshgrid(np.arange(t.nrow), np.arange(t.ncol), indexing="ij")
    vx = np.clip(t.x_min + c.ravel() * t.dx, t.x_min + 1e-9, t.x_max - 1e-9)
    vy = np.clip(t.y_min + r.ravel() * t.dy, t.y_min + 1e-9, t.y_max - 1e-9)
    vh, _ = ray_down(model, data, np.column_stack((vx, vy)), 2.0)
    np.testing.assert_allclose(vh, t.heights.ravel(), atol=1e-6)


def test_normals_match_finite_differences(presets: dict[str, Terrain]) -> None:
    eps = 1e-6
    for name in ("paper", "sine", "rocks", "stepping_stones"):
        t = presets[name]
        xy = random_points(t, 600, seed=4)
        # Keep points whose ±eps stencil stays on one triangle and off box edges.
        u = (xy[:, 0] - t.x_min) / t.dx
        v = (xy[:, 1] - t.y_min) / t.dy
        fu, fv = u - np.floor(u), v - np.floor(v)
        margin = np.minimum.reduce([fu, 1 - fu, fv, 1 - fv, np.abs(fu - fv)])
        ok = margin * min(t.dx, t.dy) > 10 * eps
        for c, s in zip(t.box_centers, t.box_half_sizes, strict=True):
            ok &= np.abs(np.abs(xy[:, 0] - c[0]) - s[0]) > 10 * eps
            ok &= np.abs(np.abs(xy[:, 1] - c[1]) - s[1]) > 10 * eps
        p = xy[ok]
        assert len(p) > 300
        ex, ey = np.array([eps, 0.0]), np.array([0.0, eps])
        gx = (t.height(p + ex) - t.height(p - ex)) / (2 * eps)
        gy = (t.height(p + ey) - t.height(p - ey)) / (2 * eps)
        expect = np.column_stack((-gx, -gy, np.ones_like(gx)))
        expect /= np.linalg.norm(expect, axis=1, keepdims=True)
        n = t.normal(p)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
        assert (n[:, 2] > 0).all()
        np.testing.assert_allclose(n, expect, atol=1e-6)


# ---- presets and difficulty ------------------------------------------------------------------


def test_paper_preset(presets: dict[str, Terrain]) -> None:
    t = presets["paper"]
    model, data = compile_terrain(t)
    assert model.ngeom == 1 + t.num_boxes
    h, n = t.height_and_normal(np.array([[0.0, 0.0]]))
    assert h[0] == 0.0
    np.testing.assert_array_equal(n[0], [0.0, 0.0, 1.0])
    gx, gy = np.meshgrid(np.linspace(-1.5, 4.99, 60), np.linspace(-1.0, 1.0, 11))
    pad = np.column_stack((gx.ravel(), gy.ravel()))
    np.testing.assert_array_equal(t.height(pad), 0.0)
    ray_h, _ = ray_down(model, data, np.array([[0.0, 0.0], [-1.4, 0.3]]), 3.0)
    np.testing.assert_allclose(ray_h, 0.0, atol=1e-12)
    assert t.x_min <= -1.5
    assert [s.kind for s in t.spans] == ["flat", "incline", "flat"]
    incline = t.spans[1]
    assert (incline.x_start, incline.x_end) == (5.0, 9.0)
    assert incline.z_end == pytest.approx(4.0 * math.tan(math.radians(20.0)))
    assert t.spans[2].x_end == 14.0
    assert t.height(np.array([[13.0, 0.0]]))[0] == pytest.approx(incline.z_end, abs=1e-6)


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_every_preset_spawns_on_flat_ground_at_zero(name: str, presets: dict[str, Terrain]) -> None:
    t = presets[name]
    gx, gy = np.meshgrid(np.linspace(-1.5, 0.5, 21), np.linspace(-0.5, 0.5, 5))
    h, n = t.height_and_normal(np.column_stack((gx.ravel(), gy.ravel())))
    np.testing.assert_array_equal(h, 0.0)
    np.testing.assert_array_equal(n[:, 2], 1.0)
    assert t.name == name


@pytest.mark.parametrize("kind", SEGMENT_KINDS)
def test_difficulty_levels_build_and_compile(kind: str) -> None:
    for level in (0.0, 1.0):
        for descending in (False, True):
            course = course_from_difficulty(kind, level, seed=1, descending=descending)
            t = course.build()
            assert t.height(np.array([[0.0, 0.0]]))[0] == 0.0
    compile_terrain(course_from_difficulty(kind, 1.0, seed=1).build())


def test_difficulty_is_monotonic() -> None:
    easy = {k: segment_from_difficulty(k, 0.0) for k in SEGMENT_KINDS}
    hard = {k: segment_from_difficulty(k, 1.0) for k in SEGMENT_KINDS}
    assert isinstance(easy["stairs"], StairsSegment) and isinstance(hard["stairs"], StairsSegment)
    assert easy["stairs"].rise < hard["stairs"].rise <= 0.30
    assert isinstance(easy["incline"], InclineSegment) and isinstance(
        hard["incline"], InclineSegment
    )
    assert easy["incline"].slope_deg == 0.0 and hard["incline"].slope_deg == 30.0
    assert isinstance(hard["gaps"], GapsSegment) and isinstance(easy["gaps"], GapsSegment)
    assert easy["gaps"].gap_width < hard["gaps"].gap_width
    assert isinstance(hard["rocks"], RocksSegment) and isinstance(easy["rocks"], RocksSegment)
    assert easy["rocks"].max_height < hard["rocks"].max_height
    down = segment_from_difficulty("incline", 0.5, descending=True)
    assert isinstance(down, InclineSegment) and down.slope_deg < 0


def test_random_course_stays_near_ground_level_and_compiles() -> None:
    course = random_course(1.0, seed=21, length=30.0)
    t = course.build()
    assert t.height(np.array([[0.0, 0.0]]))[0] == 0.0
    assert max(abs(s.z_end) for s in t.spans) < 3.0
    compile_terrain(t)


# ---- bad input -------------------------------------------------------------------------------


BAD_CONFIGS: list[tuple[Callable[[], object], str]] = [
    (lambda: InclineSegment(slope_deg=45.0), r"InclineSegment\.slope_deg must be in \[-30, 30\]"),
    (lambda: InclineSegment(slope_deg=float("nan")), r"InclineSegment\.slope_deg"),
    (lambda: InclineSegment(roughness=-0.01), r"InclineSegment\.roughness "),
    (lambda: FlatSegment(length=0.0), r"FlatSegment\.length"),
    (lambda: SineSegment(amplitude=0.2, wavelength=0.3), r"SineSegment\.amplitude"),
    (lambda: SineSegment(wavelength="1"), r"SineSegment\.wavelength"),  # type: ignore[arg-type]
    (lambda: StairsSegment(rise=0.5), r"StairsSegment\.rise must be in \[0.02, 0.3\]"),
    (lambda: StairsSegment(num_steps=2.5), r"StairsSegment\.num_steps"),  # type: ignore[arg-type]
    (lambda: StairsSegment(num_steps=True), r"StairsSegment\.num_steps"),
    (lambda: StairsSegment(direction="sideways"), r"StairsSegment\.direction"),  # type: ignore[arg-type]
    (lambda: StairsSegment(landing=0.1), r"StairsSegment\.landing"),
    (lambda: RocksSegment(density=-1.0), r"RocksSegment\.density"),
    (lambda: RocksSegment(length=0.5, max_radius=0.5), r"RocksSegment\.length"),
    (lambda: GapsSegment(depth=0.0), r"GapsSegment\.depth"),
    (lambda: GapsSegment(num_gaps=0), r"GapsSegment\.num_gaps"),
    (lambda: SteppingStonesSegment(stone_size=0.5, spacing=0.4), r"SteppingStonesSegment\.spacing"),
    (lambda: Course(resolution=0.5), r"Course\.resolution must be in \[0.01, 0.1\]"),
    (lambda: Course(width=0.5), r"Course\.width"),
    (lambda: Course(back_pad=1.0), r"Course\.back_pad"),
    (lambda: Course(end_pad=0.0), r"Course\.end_pad"),
    (lambda: Course(seed=-1), r"Course\.seed"),
    (lambda: Course(segments=(StairsSegment(),), run_up=0.2), r"Course\.run_up"),
    (lambda: Course(segments=("flat",)), r"Course\.segments\[0\]"),  # type: ignore[arg-type]
    (
        lambda: Course(segments=(InclineSegment(roughness_scale=0.05),), resolution=0.04),
        r"roughness_scale",
    ),
    (lambda: segment_from_difficulty("stairs", 1.5), r"level must be in \[0, 1\]"),
    (lambda: segment_from_difficulty("lava", 0.5), r"kind must be one of"),
    (lambda: preset_course("moon"), r"preset must be one of"),
    (lambda: random_course(0.5, seed=0, length=0.0), r"length must be in"),
    (lambda: random_course(0.5, seed=0, kinds=("lava",)), r"kinds"),
]


@pytest.mark.parametrize(("factory", "message"), BAD_CONFIGS)
def test_bad_config_raises_config_error_naming_the_field(
    factory: Callable[[], object], message: str
) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        factory()
    assert isinstance(info.value, QuadgaitError)


def test_segments_are_frozen_and_valid_edge_values_pass() -> None:
    seg = InclineSegment(slope_deg=-30)
    assert seg.slope_deg == -30.0 and isinstance(seg.slope_deg, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        seg.slope_deg = 10.0  # type: ignore[misc]
    StairsSegment(rise=0.30, num_steps=1)
    Course(segments=[FlatSegment(0.5)], run_up=0.0)  # a list becomes a tuple
    assert isinstance(Course(segments=[FlatSegment()]).segments, tuple)


@pytest.mark.parametrize("shape", [(3,), (3, 3), (2, 2, 2), (0,), (1, 1)])
def test_wrong_query_shapes_raise_shape_error(
    shape: tuple[int, ...], presets: dict[str, Terrain]
) -> None:
    t = presets["flat"]
    for query in (t.height, t.normal, t.height_and_normal):
        with pytest.raises(ShapeError, match=r"\(N, 2\)") as info:
            query(np.zeros(shape))
        assert isinstance(info.value, QuadgaitError)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_queries_raise(bad: float, presets: dict[str, Terrain]) -> None:
    t = presets["flat"]
    xy = np.zeros((3, 2))
    xy[1, 0] = bad
    for query in (t.height, t.normal, t.height_and_normal):
        with pytest.raises(NonFiniteError, match=r"xy\[1, 0\]") as info:
            query(xy)
        assert isinstance(info.value, QuadgaitError)


def test_empty_query_is_fine(presets: dict[str, Terrain]) -> None:
    h, n = presets["stairs"].height_and_normal(np.zeros((0, 2)))
    assert h.shape == (0,) and n.shape == (0, 3)


def test_points_outside_the_extent(presets: dict[str, Terrain]) -> None:
    t = presets["stairs"]
    x0, x1, y0, y1 = t.extent
    outside = np.array([[0.0, 0.0], [x1 + 0.2, 0.5], [3.0, y0 - 1.0]])
    with pytest.raises(ConfigError, match=r"xy\[1\].*outside the terrain extent") as info:
        t.height(outside)
    assert "x ∈ [" in str(info.value)
    np.testing.assert_array_equal(t.contains(outside), [True, False, False])
    clamped = t.height(outside, outside="clamp")
    edge = t.height(np.array([[0.0, 0.0], [x1, 0.5], [3.0, y0]]))
    np.testing.assert_array_equal(clamped, edge)
    np.testing.assert_array_equal(t.normal(outside, outside="clamp")[1], [0.0, 0.0, 1.0])
    corners = np.array([[x0, y0], [x1, y1]])
    assert np.isfinite(t.height(corners)).all()  # the edges themselves are inside
    with pytest.raises(ConfigError, match="outside must be"):
        t.height(corners, outside="wrap")  # type: ignore[arg-type]


def test_terrain_validates_its_arrays() -> None:
    with pytest.raises(ShapeError, match="heights"):
        Terrain(heights=np.zeros(5), x_min=0.0, y_min=0.0, dx=0.1, dy=0.1)
    with pytest.raises(NonFiniteError, match="heights"):
        Terrain(heights=np.full((2, 2), np.nan), x_min=0.0, y_min=0.0, dx=0.1, dy=0.1)
    with pytest.raises(ShapeError, match="box_centers"):
        Terrain(
            np.zeros((2, 2)),
            0.0,
            0.0,
            0.1,
            0.1,
            box_centers=np.zeros((2, 2)),
            box_half_sizes=np.ones((2, 2)),
        )
    with pytest.raises(ConfigError, match=r"Terrain\.dx"):
        Terrain(heights=np.zeros((2, 2)), x_min=0.0, y_min=0.0, dx=0.0, dy=0.1)
    t = preset_course("gaps").build()
    assert not t.heights.flags.writeable and not t.box_centers.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        t.heights[0, 0] = 1.0


def test_flat_terrain_hfield_compiles() -> None:
    t = Terrain(heights=np.full((3, 4), 0.25), x_min=-1.0, y_min=-1.0, dx=0.5, dy=1.0)
    model, data = compile_terrain(t)
    h, _ = ray_down(model, data, np.array([[0.1, 0.2]]), 1.0)
    assert h[0] == pytest.approx(0.25, abs=1e-12)
    assert t.height(np.array([[0.1, 0.2]]))[0] == 0.25


def test_preview_writes_a_png(tmp_path: Path) -> None:
    out = preset_course("stairs").build().save_preview(tmp_path / "stairs.png", dpi=40)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
