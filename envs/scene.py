"""A robot on a terrain, ready to simulate or render: building the terrain by name, placing the
robot on it, and rendering it."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from envs import terrain as terrain_lib
from envs.errors import ConfigError
from envs.render import default_camera, offscreen, write_png
from envs.robot_model import HOME_BASE_HEIGHT, MassModel, build_model

TERRAIN_NAMES: tuple[str, ...] = tuple(
    sorted(set(terrain_lib.PRESET_NAMES) | set(terrain_lib.SEGMENT_KINDS))
)
"""Names accepted by :func:`make_terrain`: the presets and the single-segment kinds."""


def make_terrain(
    name: str, *, seed: int = 0, difficulty: float | None = None
) -> terrain_lib.Terrain:
    """The terrain called ``name``: a preset course, or with ``difficulty`` ∈ [0, 1] a one-segment
    course of segment kind ``name`` at that level.

    Raises:
        ConfigError: unknown name or difficulty out of range.
    """
    if difficulty is None:
        if name not in terrain_lib.PRESET_NAMES:
            raise ConfigError(
                f"terrain must be one of {', '.join(terrain_lib.PRESET_NAMES)} (or a segment kind "
                f"with a difficulty), got {name!r}"
            )
        return terrain_lib.preset_course(name, seed=seed).build()
    return terrain_lib.course_from_difficulty(name, difficulty, seed).build()


def place_robot(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    ground: terrain_lib.Terrain | None,
    x: float = 0.0,
) -> None:
    """Resets ``data`` to the home keyframe with the torso at ``(x, 0)`` and the feet on the
    ground: the torso sits ``HOME_BASE_HEIGHT`` above the highest ground under the four feet."""
    key = model.key("home").id
    mujoco.mj_resetDataKeyframe(model, data, key)
    data.qpos[0] = x
    # Home-pose feet sit at x ≈ +0.27 / −0.33 and y = ±0.166 from the torso.
    feet_xy = np.array([[0.27, 0.166], [0.27, -0.166], [-0.33, 0.166], [-0.33, -0.166]])
    feet_xy[:, 0] += x
    floor = 0.0 if ground is None else float(ground.height(feet_xy, outside="clamp").max())
    data.qpos[2] = floor + HOME_BASE_HEIGHT
    mujoco.mj_forward(model, data)


def render_robot_on_terrain(
    out: str | Path,
    *,
    terrain_name: str = "paper",
    difficulty: float | None = None,
    seed: int = 0,
    mass_model: MassModel = "published",
    width: int = 1280,
    height: int = 720,
    x: float = 0.0,
) -> Path:
    """Renders the robot in its home pose on a terrain, offscreen, and writes a PNG to ``out``.

    Raises:
        ConfigError: unknown terrain or parameters; RenderError: no GL backend.
    """
    ground = make_terrain(terrain_name, seed=seed, difficulty=difficulty)
    model = build_model(ground, mass_model=mass_model)
    data = mujoco.MjData(model)
    place_robot(model, data, ground, x)
    camera = _course_camera(data)
    with offscreen(model, width, height) as frames:
        return write_png(out, frames.rgb(data, camera))


def _course_camera(data: mujoco.MjData) -> mujoco.MjvCamera:
    """A wide view of the robot and the 3 m of course ahead of it."""
    camera = default_camera(data)
    camera.lookat[0] += 1.5
    camera.distance = 5.0
    camera.azimuth = 120.0
    camera.elevation = -22.0
    return camera
