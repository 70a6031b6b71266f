"""The controller's view of the robot and the terrain agrees with MuJoCo's and Python's."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from envs import _core
from envs.controller import link_inertials
from envs.errors import ConfigError, ShapeError
from envs.robot_model import build_model
from envs.terrain import preset_course


def mujoco_composite(model: mujoco.MjModel, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, CoM and inertia about the CoM of the whole robot from MuJoCo (base at identity)."""
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    data.qpos[7:] = q
    mujoco.mj_forward(model, data)
    root = model.body("body").id
    com = data.subtree_com[root].copy()
    inertia = np.zeros((3, 3))
    for b in range(1, model.nbody):
        r = data.ximat[b].reshape(3, 3)
        d = data.xipos[b] - com
        m = model.body_mass[b]
        inertia += r @ np.diag(model.body_inertia[b]) @ r.T + m * (
            d @ d * np.eye(3) - np.outer(d, d)
        )
    return float(model.body_subtreemass[root]), com, inertia


@pytest.mark.parametrize("mass_model", ["published", "urdf"])
def test_composite_body_matches_mujoco(mass_model: str) -> None:
    model = build_model(mass_model=mass_model)  # type: ignore[arg-type]
    masses, coms, inertias = link_inertials(model)
    ranges = _core.joint_ranges()
    rng = np.random.default_rng(3)
    for q in [np.tile([0.0, 1.04, -1.8], 4), *rng.uniform(ranges[:, 0], ranges[:, 1], (20, 12))]:
        mass, com, inertia = _core.composite_body(masses, coms, inertias, q)
        mass_mj, com_mj, inertia_mj = mujoco_composite(model, q)
        assert mass == pytest.approx(mass_mj, abs=1e-9)
        np.testing.assert_allclose(com, com_mj, atol=1e-9)
        np.testing.assert_allclose(inertia, inertia_mj, atol=1e-9)


def test_published_home_inertia_is_realistic() -> None:
    masses, coms, inertias = link_inertials(build_model())
    _, _, inertia = _core.composite_body(masses, coms, inertias, np.tile([0.0, 1.04, -1.8], 4))
    # Pitch and yaw inertia far above roll, as for a long body (not the isotropic placeholder).
    assert inertia[1, 1] > 4 * inertia[0, 0]
    assert inertia[2, 2] > 4 * inertia[0, 0]


@pytest.mark.parametrize("preset", ["paper", "stairs", "stepping_stones", "sine"])
def test_rust_terrain_map_matches_python_queries(preset: str) -> None:
    terrain = preset_course(preset, seed=5).build()
    rng = np.random.default_rng(0)
    xy = np.column_stack(
        (
            rng.uniform(terrain.x_min, terrain.x_max, 2000),
            rng.uniform(terrain.y_min, terrain.y_max, 2000),
        )
    )
    z_py, n_py = terrain.height_and_normal(xy)
    z_rs, n_rs = _core.terrain_height_and_normal(
        np.ascontiguousarray(terrain.heights),
        (terrain.x_min, terrain.y_min),
        (terrain.dx, terrain.dy),
        np.ascontiguousarray(terrain.box_centers, dtype=np.float64).reshape(-1, 3),
        np.ascontiguousarray(terrain.box_half_sizes, dtype=np.float64).reshape(-1, 3),
        xy,
    )
    np.testing.assert_allclose(z_rs, z_py, atol=1e-12)
    np.testing.assert_allclose(n_rs, n_py, atol=1e-12)


def test_bad_link_inertials_are_typed_errors() -> None:
    masses, coms, inertias = link_inertials(build_model())
    with pytest.raises(ShapeError, match=r"link_masses: expected shape \(13\)"):
        _core.composite_body(masses[:12], coms, inertias, np.zeros(12))
    bad = masses.copy()
    bad[4] = -1.0
    with pytest.raises(ConfigError, match="FR_hip"):
        _core.composite_body(bad, coms, inertias, np.zeros(12))
