"""quadgait environments: the Spot-class robot model, terrains and courses in MuJoCo, and the
Python side of the Rust controller (``envs._core``).

Conventions (everywhere in the project): legs in the order FL, FR, HL, HR; world frame z up;
body frame x forward, y left, z up; SI units (m, s, kg, N, N·m, rad).
"""

import os

# MuJoCo chooses its OpenGL backend when first imported. EGL renders offscreen without a display
# (on Mesa's software rasterizer where there is no GPU); a user's own MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")

from envs.errors import (
    ConfigError,
    NativeError,
    NonFiniteError,
    QuadgaitError,
    RenderError,
    ShapeError,
    UnreachableError,
)

LEG_NAMES: tuple[str, str, str, str] = ("FL", "FR", "HL", "HR")
"""Leg order used by every array in the project."""

__all__ = [
    "LEG_NAMES",
    "ConfigError",
    "NativeError",
    "NonFiniteError",
    "QuadgaitError",
    "RenderError",
    "ShapeError",
    "UnreachableError",
]
