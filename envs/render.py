"""Offscreen rendering of a simulation to PNG images and MP4 videos.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported; ``envs/__init__.py``
defaults it to ``egl`` before anything imports mujoco. EGL works headless, on Mesa's software
rasterizer where there is no GPU; set ``MUJOCO_GL=osmesa`` to use OSMesa instead. Where no backend
works, :class:`RenderError` says what to install.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from envs.errors import GL_HELP, RenderError


def _use_requested_backend() -> None:
    """Points MuJoCo's renderer at the backend ``MUJOCO_GL`` names.

    MuJoCo reads ``MUJOCO_GL`` once, when first imported. A script that imports mujoco before
    quadgait gets GLFW, which needs a display; since quadgait set ``MUJOCO_GL=egl`` (or the user
    did), switch the renderer's context class to the backend asked for.
    """
    from mujoco.rendering.classic import gl_context

    wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
    current = getattr(gl_context, "GLContext", None)
    module = getattr(current, "__module__", "")
    if wanted == "egl" and not module.startswith("mujoco.egl"):
        from mujoco.egl import GLContext as EglContext

        gl_context.GLContext = EglContext
    elif wanted == "osmesa" and not module.startswith("mujoco.osmesa"):
        from mujoco.osmesa import GLContext as OsmesaContext

        gl_context.GLContext = OsmesaContext


def _open_renderer(model: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    try:
        _use_requested_backend()
        return mujoco.Renderer(model, height=height, width=width)
    except ValueError as exc:
        # MuJoCo refuses frames larger than the model's offscreen buffer: a usage error.
        raise RenderError(f"cannot render {width}×{height}: {exc}") from exc
    except Exception as exc:  # the GL stack raises many unrelated types (ImportError, GLError…)
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        raise RenderError(f"no usable GL backend (MUJOCO_GL={backend}): {exc}; {GL_HELP}") from exc


def default_camera(data: mujoco.MjData, body: str = "body") -> mujoco.MjvCamera:
    """A free camera looking at ``body`` from the front-left, 2.6 m away, 20° above."""
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = data.body(body).xpos
    camera.distance = 2.6
    camera.azimuth = 135.0
    camera.elevation = -20.0
    return camera


def _load_triton_first() -> None:
    """Imports triton (torch's compiler backend) if it is installed and not yet loaded.

    Measured: a process that has opened a Mesa EGL context segfaults when triton's native
    library is loaded afterwards, which torch does lazily (building an SB3 PPO model after
    rendering an environment frame crashed in ``triton/knobs.py``). Loaded first, both work.
    """
    import importlib.util
    import sys

    if "triton" not in sys.modules and importlib.util.find_spec("triton") is not None:
        import triton  # type: ignore[import-untyped]  # noqa: F401


@contextmanager
def offscreen(
    model: mujoco.MjModel, width: int = 960, height: int = 540, *, shadows: bool = True
) -> Iterator[Frames]:
    """Opens an offscreen renderer for ``model``; yields a :class:`Frames` and closes it after.

    ``shadows=False`` renders about three times faster on a software rasterizer (videos).

    Raises:
        RenderError: no GL backend, or a frame larger than the model's offscreen buffer.
    """
    _load_triton_first()
    renderer = _open_renderer(model, width, height)
    if not shadows:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    try:
        yield Frames(renderer)
    finally:
        renderer.close()


class Frames:
    """Renders RGB frames of an ``MjData`` (see :func:`offscreen`)."""

    def __init__(self, renderer: mujoco.Renderer) -> None:
        self._renderer = renderer

    def rgb(self, data: mujoco.MjData, camera: mujoco.MjvCamera | None = None) -> NDArray[np.uint8]:
        """One frame, shape (height, width, 3), uint8, from ``camera`` (default: following the
        torso)."""
        self._renderer.update_scene(data, camera=camera or default_camera(data))
        frame: NDArray[np.uint8] = self._renderer.render()
        return frame


def write_png(path: str | Path, image: NDArray[np.uint8]) -> Path:
    """Writes an RGB image (H, W, 3) uint8 as PNG, creating parent folders."""
    import imageio.v3 as iio

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(out, image)
    return out


def write_mp4(path: str | Path, frames: list[NDArray[np.uint8]], fps: float) -> Path:
    """Writes RGB frames (each (H, W, 3) uint8) as an H.264 MP4 at ``fps`` frames per second."""
    import imageio.v2 as iio2

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer: Any = iio2.get_writer(out, fps=fps, codec="libx264", macro_block_size=8)
    with writer:
        for frame in frames:
            writer.append_data(frame)
    return out
