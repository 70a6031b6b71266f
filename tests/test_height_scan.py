"""The height scan (``envs.height_scan``) and the controller's perceived map
(``quadgait::height_map``), on the real simulator: the scan hits the terrain, the map fused from
it converges to the exact one where it has been seen, a gap's hidden bottom stays unknown, and a
robot planning on it walks. The scan's Rust rays (``envs._core.RayCaster``) against
``mujoco.mj_multiRay``, the reference, on every terrain kind."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import mujoco
import numpy as np
import pytest
from numpy.typing import NDArray

from envs import _core
from envs.batch import BatchSim, batch_course
from envs.controller import make_controller
from envs.errors import ConfigError, NonFiniteError, ShapeError
from envs.gait_env import GaitEnvConfig, GaitVecEnv
from envs.height_scan import HeightScanner, ScanConfig, _multi_ray, map_scan
from envs.robot_model import build_model
from envs.scene import place_robot
from envs.sim import NOMINAL_HEIGHT, Sim, quat_from_euler
from envs.terrain import (
    SEGMENT_KINDS,
    Course,
    FlatSegment,
    GapsSegment,
    InclineSegment,
    StairsSegment,
    Terrain,
    course_from_difficulty,
)


def _walk_and_scan(sim: Sim, ground: Terrain, xs: np.ndarray, scans_per_stop: int = 3) -> None:
    """Moves the robot (kinematically, in the home pose) to each x of ``xs`` and scans there."""
    for x in xs:
        place_robot(sim.model, sim.data, ground, float(x))
        for _ in range(scans_per_stop):
            sim.perceive()


def _grid(x0: float, x1: float, y: float = 0.45, step: float = 0.013) -> np.ndarray:
    xs = np.arange(x0, x1, step)
    ys = np.arange(-y, y, step)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)


def test_a_noise_free_scan_lies_on_the_terrain() -> None:
    ground = Course((InclineSegment(length=3.0, slope_deg=15.0, roughness=0.02),), seed=3).build()
    model = build_model(ground)
    data = mujoco.MjData(model)
    place_robot(model, data, ground, 0.8)
    scanner = HeightScanner(model, ScanConfig(range_sigma=0.0, dropout=0.0))
    hits = scanner.scan(data, np.random.default_rng(0))
    assert hits.shape == (scanner.num_rays, 3)
    seen = ~np.isnan(hits[:, 0])
    assert seen.mean() > 0.99
    err = hits[seen, 2] - ground.height(hits[seen, :2], outside="clamp")
    assert np.abs(err).max() < 1e-6
    # On level ground: 0.5 m behind the hind feet to 1.2 m past the front feet, ±0.6 m.
    flat = Course((FlatSegment(4.0),)).build()
    flat_model = build_model(flat)
    flat_data = mujoco.MjData(flat_model)
    place_robot(flat_model, flat_data, flat, 0.5)
    level = HeightScanner(flat_model, ScanConfig(range_sigma=0.0, dropout=0.0))
    cover = level.scan(flat_data, np.random.default_rng(0))
    assert not np.isnan(cover).any()
    assert cover[:, 0].min() < 0.5 - 0.33 - 0.5 and cover[:, 0].max() > 0.5 + 0.27 + 1.2
    assert np.abs(cover[:, 1]).max() > 0.58
    # Noise and dropout as configured.
    noisy = HeightScanner(model, ScanConfig(range_sigma=0.02, dropout=0.3))
    hits = noisy.scan(data, np.random.default_rng(1))
    assert 0.25 < np.isnan(hits[:, 0]).mean() < 0.35
    seen = ~np.isnan(hits[:, 0])
    err = hits[seen, 2] - ground.height(hits[seen, :2], outside="clamp")
    assert 0.005 < np.std(err) < 0.03


def test_the_perceived_map_converges_on_flat_ground() -> None:
    ground = Course((FlatSegment(4.0),)).build()
    sim = Sim(ground, map="perceived", scan=ScanConfig(range_sigma=0.02, dropout=0.05))
    assert sim.controller.perceived
    _walk_and_scan(sim, ground, np.arange(0.0, 1.0, 0.1))
    points = _grid(-0.5, 2.0)
    heights, known = sim.controller.map_query(points)
    assert known.mean() > 0.95, known.mean()
    err = np.abs(heights[known] - ground.height(points[known], outside="clamp"))
    # The noise is σ = 2 cm along each ray; a vertex seen by a few rays averages them. Far
    # ahead a vertex may have been hit once: the worst is a few σ·sin(elevation).
    assert err.max() < 0.05, err.max()
    assert np.percentile(err, 95) < 0.015
    assert np.median(err) < 0.006
    # Never scanned: unknown (at the prior, the start pose's ground).
    far = np.array([[3.5, 0.0]])
    h, k = sim.controller.map_query(far)
    assert not k[0] and h[0] == 0.0


def test_the_perceived_map_converges_on_stairs() -> None:
    stairs = StairsSegment(rise=0.15, run=0.35, num_steps=3)
    ground = Course((stairs,), end_pad=2.0).build()
    sim = Sim(ground, map="perceived", scan=ScanConfig(range_sigma=0.02, dropout=0.05))
    _walk_and_scan(sim, ground, np.arange(0.0, 2.4, 0.1))
    points = _grid(0.5, 3.2)
    # The treads, not the riser lines: a map triangle across a riser interpolates the step.
    cx, hx = ground.box_centers[:, 0], ground.box_half_sizes[:, 0]
    faces = np.concatenate([cx - hx, cx + hx])
    off_edge = np.min(np.abs(points[:, :1] - faces[None, :]), axis=1) > 0.03
    heights, known = sim.controller.map_query(points)
    seen = known & off_edge
    assert seen.sum() > 0.9 * off_edge.sum()
    exact = ground.height(points, outside="clamp")
    assert exact.max() - exact.min() > 0.4  # the flight is in the checked region
    err = np.abs(heights[seen] - exact[seen])
    assert err.max() < 0.06, err.max()
    assert np.percentile(err, 95) < 0.02
    assert np.median(err) < 0.008


def test_a_gap_bottom_behind_its_edge_stays_unknown() -> None:
    gap = GapsSegment(gap_width=0.3, num_gaps=1, spacing=1.5, depth=1.0)
    ground = Course((gap,)).build()
    model_x = Course().run_up + gap.spacing  # the gap's near edge
    sim = Sim(ground, map="perceived", scan=ScanConfig(range_sigma=0.0, dropout=0.0))
    # The robot stands with its front feet 0.5–0.9 m before the edge, scanning.
    _walk_and_scan(sim, ground, np.array([model_x - 1.15, model_x - 0.95]), scans_per_stop=5)
    inside = _grid(model_x + 0.04, model_x + 0.26, y=0.4)
    assert (ground.height(inside, outside="clamp") < -0.9).all()
    _, known = sim.controller.map_query(inside)
    assert not known.any(), f"{known.sum()} of {len(known)} gap-bottom points known"
    # The ground before the gap, in the dense part of the scan, is known and right.
    before = _grid(model_x - 0.6, model_x - 0.3, y=0.4)
    heights, known = sim.controller.map_query(before)
    assert known.mean() > 0.95
    assert np.abs(heights[known]).max() < 1e-3


def test_a_trot_on_the_perceived_map_walks_two_metres() -> None:
    ground = Course((FlatSegment(4.0),)).build()
    sim = Sim(ground, gait="trot", map="perceived", scan_seed=4)
    fell = sim.run(5.0, (0.5, 0.0, 0.0, NOMINAL_HEIGHT))
    assert not fell
    assert sim.data.qpos[0] > 2.0
    # The startup scans before the first step, then one at every 0.2 s of the 5 s.
    assert sim.scans == ScanConfig().startup_scans + 24


def test_map_options_out_of_range_are_refused_by_name() -> None:
    with pytest.raises(ConfigError, match=r"ScanConfig\.range_sigma"):
        ScanConfig(range_sigma=0.3)
    with pytest.raises(ConfigError, match=r"ScanConfig\.dropout"):
        ScanConfig(dropout=0.95)
    with pytest.raises(ConfigError, match=r"ScanConfig\.rate_hz"):
        ScanConfig(rate_hz=0.0)
    with pytest.raises(ConfigError, match=r"ScanConfig\.startup_scans"):
        ScanConfig(startup_scans=0)
    with pytest.raises(ConfigError, match="map_noise"):
        map_scan("perceived", 0.5, 0.0, 0.0)
    with pytest.raises(ConfigError, match="map_drift"):
        map_scan("perceived", 0.02, 0.0, float("nan"))
    with pytest.raises(ConfigError, match=r"GaitEnvConfig\.map_dropout"):
        GaitEnvConfig(map="perceived", map_dropout=1.0)
    with pytest.raises(ConfigError, match="map"):
        GaitEnvConfig(map="guessed")
    ground = Course((FlatSegment(2.0),)).build()
    model = build_model(ground)
    with pytest.raises(ConfigError, match=r"perceived_map\.resolution"):
        make_controller(model, ground, map="perceived", map_resolution=0.5)
    with pytest.raises(ConfigError, match=r"perceived_map\.measurement_sigma"):
        make_controller(model, ground, map="perceived", map_sigma=0.0)
    with pytest.raises(ConfigError, match="map"):
        make_controller(model, ground, map="guessed")
    with pytest.raises(ConfigError, match="needs a terrain"):
        make_controller(model, None, map="perceived")
    with pytest.raises(ConfigError, match="needs a ground"):
        Sim(None, map="perceived")


def test_perceive_checks_its_points() -> None:
    ground = Course((FlatSegment(2.0),)).build()
    model = build_model(ground)
    controller = make_controller(model, ground, map="perceived")
    with pytest.raises(ShapeError, match=r"expected shape \(N, 3\)"):
        controller.perceive(np.zeros((4, 2)))
    with pytest.raises(NonFiniteError):
        controller.perceive(np.array([[0.5, 0.0, np.inf]]))
    with pytest.raises(ShapeError, match="origin"):
        controller.perceive(np.array([[0.5, 0.0, 0.1]]), np.zeros(2))
    with pytest.raises(NonFiniteError, match="origin"):
        controller.perceive(np.array([[0.5, 0.0, 0.1]]), np.array([0.0, np.nan, 1.0]))
    controller.perceive(np.array([[0.5, 0.0, 0.1], [np.nan, np.nan, np.nan]]))
    # One hit makes the corners of its cell known (its two triangles), nothing a cell away.
    _, known = controller.map_query(np.array([[0.5, 0.0], [0.55, 0.0], [0.9, 0.0]]))
    assert known.tolist() == [True, False, False]
    exact = make_controller(model, ground)
    with pytest.raises(ConfigError, match="perceived_map"):
        exact.perceive(np.zeros((1, 3)))
    assert exact.map_query(np.array([[0.5, 0.0]]))[1].all()


def test_the_batch_scans_within_a_long_decision_period() -> None:
    scan = ScanConfig(rate_hz=10.0)
    sim = BatchSim(2, map="perceived", scan=scan, scan_seed=1)
    assert sim.scans == 2 * scan.startup_scans  # each robot at its reset
    sim.step(round(0.25 / sim.dt))  # a 0.25 s decision: scans at 0.1 s and 0.2 s within it
    assert sim.scans == 2 * scan.startup_scans + 2 * 2
    assert sim.ok.all()
    with pytest.raises(ShapeError):
        sim.controller.perceive(0, np.zeros((3, 4)))
    with pytest.raises(ShapeError, match="origin"):
        sim.controller.perceive(0, np.zeros((3, 3)), np.zeros(4))
    exact = BatchSim(1)
    with pytest.raises(ConfigError):
        exact.perceive(0)


def test_the_foothold_arm_runs_on_the_perceived_map() -> None:
    from training.arms import resolve

    arm = resolve("footholds:map=perceived", "mixed")
    config = dataclasses.replace(GaitEnvConfig(), **arm.overrides(), map_dropout=0.05)
    env = GaitVecEnv(2, config, seed=3)
    assert env.sim.scan_config is not None and env.sim.scan_config.dropout == 0.05
    env.reset()
    before = env.sim.scans
    _, _, dones, _ = env.step(np.zeros(2, dtype=np.int64))
    assert env.sim.scans >= before + 2  # every robot at least once per decision
    assert not dones.any()
    env.close()


def test_the_fusion_matches_its_numpy_twin() -> None:
    """Hits on isolated vertices (more than two cells apart, so no splat or fill reaches
    another): each vertex's estimate is the scalar Kalman filter of its hits, which with one
    noise σ and no elapsed time is their mean."""
    ground = Course((FlatSegment(2.0),)).build()
    model = build_model(ground)
    controller = make_controller(model, ground, map="perceived", map_sigma=0.02)
    rng = np.random.default_rng(5)
    vertices = np.array([[0.2, -0.3], [0.6, 0.1], [1.0, 0.4], [1.4, -0.2]])
    hits = np.concatenate(
        [np.column_stack((np.repeat(v[None], 4, 0), rng.normal(0.1, 0.02, 4))) for v in vertices]
    )
    order = rng.permutation(len(hits))
    for i in order:
        controller.perceive(hits[i : i + 1])

    def kalman(zs: np.ndarray, r: float = 0.02**2) -> float:
        h, p = zs[0], r
        for z in zs[1:]:
            h, p = (r * h + p * z) / (r + p), r * p / (r + p)
        return float(h)

    heights, _ = controller.map_query(vertices)
    for k in range(len(vertices)):
        zs = hits[order][np.all(hits[order][:, :2] == vertices[k], axis=1), 2]
        assert heights[k] == pytest.approx(kalman(zs), abs=1e-9)
        assert heights[k] == pytest.approx(zs.mean(), abs=1e-9)


def test_the_perception_benchmark_runs(tmp_path: Path) -> None:
    from training import bench_perception

    out = tmp_path / "perception.json"
    assert bench_perception.main(["--seconds", "0.4", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    # The startup scans, then one at 0.2 s of the 0.4 s.
    assert result["scans"] == ScanConfig().startup_scans + 1 and result["rays_per_scan"] > 2000
    assert result["scan"]["median_ms"] > 0 and result["fusion"]["median_ms"] > 0


def test_scans_fused_with_a_frame_offset_shift_the_map_by_it() -> None:
    # A plane, so that the map shifted by any offset is the same plane shifted.
    ground = Course(
        (InclineSegment(length=3.0, slope_deg=15.0, roughness=0.0),), run_up=0.5
    ).build()
    scan = ScanConfig(range_sigma=0.0, dropout=0.0)
    offset = np.array([-0.06, 0.04, 0.03])
    maps = []
    for frame_offset in (None, offset):
        sim = Sim(ground, map="perceived", scan=scan, scan_seed=4, x0=1.0)
        sim.perceive_due(0, frame_offset)  # the startup scans
        assert sim.scans == scan.startup_scans
        sim.perceive_due(1, frame_offset)  # not due: one every 1 / rate_hz
        assert sim.scans == scan.startup_scans
        maps.append(sim.controller)
    plain, shifted = maps
    points = _grid(0.7, 1.7, y=0.3)  # on the incline (from x = 0.5), shifted or not
    h0, k0 = plain.map_query(points)
    h1, k1 = shifted.map_query(points + offset[:2])
    both = k0 & k1
    assert both.mean() > 0.9
    # Within the fusion's splat over a vertex and its neighbours: a fraction of a 2 cm cell's
    # rise on the slope.
    assert np.abs(h1[both] - h0[both] - offset[2]).max() < 6e-3
    # Read at the same world point, the shifted map is off by the offset's height change along
    # the slope: 3 cm up and tan 15° of 6 cm further up the incline, 4.6 cm in all (an offset
    # dropped would read 0 here and 4.6 cm less above; one applied in height only, 1.6 cm less
    # here and above).
    h_same, k_same = shifted.map_query(points)
    seen = k0 & k_same
    dz = offset[2] - np.tan(np.radians(15.0)) * offset[0]
    assert np.abs(h_same[seen] - h0[seen] - dz).max() < 6e-3
    # The normals of the map the controller plans on are the plane's, wherever it was seen.
    h, n = shifted.map_height_and_normal(points + offset[:2])
    assert h.shape == (len(points),) and n.shape == (len(points), 3)
    np.testing.assert_allclose(h, h1)
    up = np.array([-np.sin(np.radians(15.0)), 0.0, np.cos(np.radians(15.0))])
    assert np.abs(n[both] @ up - 1.0).max() < 1e-3


def test_a_frame_offset_and_the_map_query_check_their_inputs() -> None:
    ground = Course((FlatSegment(2.0),)).build()
    sim = Sim(ground, map="perceived")
    with pytest.raises(ShapeError, match="frame_offset"):
        sim.perceive(np.zeros(2))
    with pytest.raises(NonFiniteError, match="frame_offset"):
        sim.perceive(np.array([0.0, np.nan, 0.0]))
    assert sim.scans == 0
    with pytest.raises(ShapeError):
        sim.controller.map_height_and_normal(np.zeros((3, 3)))
    with pytest.raises(NonFiniteError):
        sim.controller.map_height_and_normal(np.array([[0.1, np.inf]]))
    exact = Sim(ground)
    with pytest.raises(ConfigError, match="exact map"):
        exact.perceive(np.zeros(3))
    exact.perceive_due(0)  # nothing to scan on the exact map: no error


# ---- the Rust rays against mj_multiRay ------------------------------------------------------


def _courses(levels: tuple[float, ...]) -> list[tuple[str, Terrain]]:
    """Every terrain kind at ``levels`` (inclines and stairs both ways) and a mixed course."""
    out = []
    for kind in SEGMENT_KINDS:
        for level in levels:
            out.append((f"{kind}@{level:g}", course_from_difficulty(kind, level, seed=1).build()))
            if kind in ("incline", "stairs"):
                down = course_from_difficulty(kind, level, seed=1, descending=True).build()
                out.append((f"{kind}-down@{level:g}", down))
    out.append(("mixed", batch_course(levels[-1], 2)))
    return out


def _parity(
    ground: Terrain, poses: int, rays: int | None, rng: np.random.Generator
) -> tuple[int, int, NDArray[np.float64]]:
    """Scans' rays (the pattern, or ``rays`` of it at random) from ``poses`` random poses over
    ``ground`` (along it, across it, yawed, tilted), cast by both backends: rays, hit/miss
    disagreements, and |distance difference| [m] of the rays both hit."""
    model = build_model(ground)
    data = mujoco.MjData(model)
    scanner = HeightScanner(model, ScanConfig(backend="rust"))
    assert scanner.caster is not None
    total, disagree, errors = 0, 0, []
    for _ in range(poses):
        place_robot(model, data, ground, float(rng.uniform(ground.x_min + 0.5, ground.x_max - 0.5)))
        data.qpos[1] = rng.uniform(-1.0, 1.0)
        roll, pitch = rng.normal(0.0, 0.2, 2)
        data.qpos[3:7] = quat_from_euler(roll, pitch, rng.uniform(-np.pi, np.pi))
        mujoco.mj_forward(model, data)
        origin, vec = scanner.rays(data, rng)
        if rays is not None:
            vec = vec[rng.choice(len(vec), rays, replace=False)]
        rust = scanner.caster.cast(origin, vec, 3.0)
        geomid = np.zeros(len(vec), dtype=np.int32)
        dist = np.zeros(len(vec))
        _multi_ray(model, data, origin, vec, geomid, dist, len(vec), 3.0)
        mj = np.where((geomid < 0) | (dist > 3.0), -1.0, dist)
        hit_rust, hit_mj = rust >= 0.0, mj >= 0.0
        total += len(vec)
        disagree += int(np.count_nonzero(hit_rust != hit_mj))
        both = hit_rust & hit_mj
        errors.append(np.abs(rust[both] - mj[both]))
    return total, disagree, np.concatenate(errors)


def _check_parity(levels: tuple[float, ...], poses: int, rays: int | None) -> None:
    rng = np.random.default_rng(7)
    for name, ground in _courses(levels):
        total, disagree, err = _parity(ground, poses, rays, rng)
        assert disagree == 0, f"{name}: {disagree} of {total} rays hit with one backend only"
        assert err.size > 0.5 * total, f"{name}: {err.size} of {total} rays hit"
        # Every intersection is computed as MuJoCo computes it: the same distances to the bit
        # here (x86-64, no fused multiply-add in either), and the 1e-6 m on ≥ 99.9 %.
        assert np.mean(err <= 1e-6) >= 0.999, f"{name}: {np.percentile(err, [50, 99.9, 100])}"
        assert err.max() < 1e-9, f"{name}: worst {err.max():.3g} m"


def test_the_rust_rays_match_mj_multi_ray_on_every_terrain_kind() -> None:
    """A few hundred rays per terrain kind (flat, sine, inclines up and down, stairs up and
    down, rocks, gaps, stepping stones, mixed), from random poses."""
    _check_parity((0.3, 0.8), poses=2, rays=150)


@pytest.mark.slow
def test_the_rust_rays_match_mj_multi_ray_everywhere() -> None:
    """Whole scans from many poses over every terrain kind at five levels."""
    _check_parity((0.0, 0.25, 0.5, 0.75, 1.0), poses=8, rays=None)


def test_the_backends_give_the_same_scans_and_maps() -> None:
    ground = Course((StairsSegment(rise=0.15, run=0.35, num_steps=3),), end_pad=2.0).build()
    maps = []
    for backend in ("rust", "mujoco"):
        scan = ScanConfig(range_sigma=0.02, dropout=0.05, backend=backend)
        sim = Sim(ground, map="perceived", scan=scan, scan_seed=3)
        _walk_and_scan(sim, ground, np.arange(0.0, 1.5, 0.25), scans_per_stop=2)
        maps.append(sim.controller.map_query(_grid(0.0, 3.0)))
    (h_rust, k_rust), (h_mj, k_mj) = maps
    np.testing.assert_array_equal(k_rust, k_mj)
    np.testing.assert_allclose(h_rust, h_mj, rtol=0.0, atol=1e-9)
    with pytest.raises(ConfigError, match=r"ScanConfig\.backend"):
        ScanConfig(backend="optix")
    assert ScanConfig().backend == "rust"


def test_the_batch_scans_every_robot_at_once_as_one_by_one() -> None:
    """``BatchSim.perceive_all`` (the rays of all robots cast in one call, the fusions in
    another) gives each robot the map that scanning and fusing them in turn gives."""
    sims = [BatchSim(3, map="perceived", scan_seed=5) for _ in range(2)]
    for sim in sims:
        for i in range(3):
            sim.reset(i, batch_course(0.5, 10 + i), x0=float(i))
    sims[0].perceive_all()
    for i in range(3):
        sims[1].perceive(i)
    xy = np.stack([_grid(i - 0.5, i + 2.0, y=0.5, step=0.02) for i in range(3)])
    np.testing.assert_array_equal(
        sims[0].controller.ground_heights(xy), sims[1].controller.ground_heights(xy)
    )
    assert sims[0].scans == sims[1].scans
    with pytest.raises(ShapeError, match="points"):
        sims[0].controller.perceive_all(np.zeros((2, 10, 3)))
    with pytest.raises(NonFiniteError, match="origins"):
        sims[0].controller.perceive_all(np.zeros((3, 10, 3)), np.full((3, 3), np.nan))
    with pytest.raises(ConfigError):
        BatchSim(1).controller.perceive_all(np.zeros((1, 10, 3)))


def test_the_ray_caster_refuses_what_it_cannot_cast() -> None:
    ground = Course((FlatSegment(2.0),)).build()
    caster = HeightScanner(build_model(ground)).caster
    assert caster is not None and caster.num_boxes == 0
    down = np.array([[0.0, 0.0, -1.0], [0.3, 0.0, -1.0]])
    d = caster.cast(np.array([0.5, 0.0, 1.0]), down, 3.0)
    # In units of each direction's length, as mj_multiRay's.
    assert d == pytest.approx([1.0, 1.0], abs=1e-12)
    assert caster.cast(np.array([0.5, 0.0, 1.0]), down, 0.5).tolist() == [-1.0, -1.0]
    with pytest.raises(ShapeError, match=r"directions: expected shape \(N, 3\)"):
        caster.cast(np.zeros(3), np.zeros((2, 2)), 3.0)
    with pytest.raises(NonFiniteError, match=r"ray\.origin"):
        caster.cast(np.array([0.0, np.nan, 1.0]), down, 3.0)
    with pytest.raises(ConfigError, match=r"ray\.max_range"):
        caster.cast(np.zeros(3), down, 0.0)
    with pytest.raises(ShapeError, match="origins"):
        _core.cast_rays([caster], np.zeros((2, 3)), np.zeros((2, 2, 3)), 3.0)
    with pytest.raises(ShapeError, match="together"):
        _core.RayCaster(box_pos=np.zeros((1, 3)))
    with pytest.raises(ConfigError, match="box_size"):
        _core.RayCaster(box_pos=np.zeros((1, 3)), box_mat=np.eye(3).reshape(1, 9),
                        box_size=np.array([[0.1, 0.0, 0.1]]))  # fmt: skip
    # A plane is no terrain the caster holds: MuJoCo's own rays still cast on it.
    plane = build_model(None)
    with pytest.raises(ConfigError, match="backend='mujoco'"):
        HeightScanner(plane)
    assert HeightScanner(plane, ScanConfig(backend="mujoco")).caster is None
