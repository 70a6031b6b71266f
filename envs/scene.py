"""A robot on a terrain, ready to simulate or render: placing it, holding it under a joint PD,
and the demo that renders every terrain type and a short simulation.
"""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from envs import terrain as terrain_lib
from envs.errors import ConfigError
from envs.render import default_camera, offscreen, write_mp4, write_png
from envs.robot_model import HOME_BASE_HEIGHT, HOME_JOINT_POS, MassModel, build_model, joint_pd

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


def demo(out: Path, *, seed: int = 0, seconds: float = 3.0) -> list[Path]:
    """The demo: a PNG of the robot on each terrain preset, then ``seconds`` of the robot
    standing under a joint PD on the paper's course (MP4, a PNG plot of the torso height and a
    JSON summary). Returns the written paths."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name in tqdm(terrain_lib.PRESET_NAMES, desc="rendering terrains", unit="terrain"):
        written.append(
            render_robot_on_terrain(out / f"terrain_{name}.png", terrain_name=name, seed=seed)
        )
    written.extend(_stand_on_course(out, seed=seed, seconds=seconds))
    return written


def _stand_on_course(out: Path, *, seed: int, seconds: float) -> list[Path]:
    ground = make_terrain("paper", seed=seed)
    model = build_model(ground)
    data = mujoco.MjData(model)
    place_robot(model, data, ground)
    fps = 30.0
    steps = round(seconds / model.opt.timestep)
    frame_every = max(1, round(1.0 / (fps * model.opt.timestep)))
    times, heights, frames = [], [], []
    with offscreen(model, 640, 360) as renderer:
        for step in tqdm(range(steps), desc="simulating", unit="step", mininterval=0.5):
            data.ctrl[:] = joint_pd(data, HOME_JOINT_POS)
            mujoco.mj_step(model, data)
            times.append(data.time)
            heights.append(float(data.qpos[2]))
            if step % frame_every == 0:
                frames.append(renderer.rgb(data))
    video = write_mp4(out / "stand_paper_course.mp4", frames, fps)
    plot = _plot_height(out / "stand_paper_course_height.png", np.array(times), np.array(heights))
    summary = out / "stand_paper_course.json"
    summary.write_text(
        json.dumps(
            {
                "terrain": "paper",
                "seed": seed,
                "duration_s": seconds,
                "timestep_s": model.opt.timestep,
                "initial_height_m": heights[0],
                "final_height_m": heights[-1],
                "max_height_change_m": float(np.abs(np.array(heights) - heights[0]).max()),
            },
            indent=2,
        )
        + "\n"
    )
    return [video, plot, summary]


def _plot_height(path: Path, t: NDArray[np.float64], z: NDArray[np.float64]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
    ax.plot(t, z, lw=1.5)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("torso height z [m]")
    ax.set_title("Standing under joint PD on the paper's course")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
