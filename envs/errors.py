"""The project's exception hierarchy: every error quadgait raises on purpose derives from
:class:`QuadgaitError`, so callers can catch the project's errors without catching bugs.

The native module (``envs._core``) raises these same classes: it imports them from here, so there
is exactly one definition of each.
"""

from __future__ import annotations


class QuadgaitError(Exception):
    """Base class of every error quadgait raises on purpose."""


class ShapeError(QuadgaitError, ValueError):
    """An array has the wrong shape; the message names the expected and the received shape."""


class NonFiniteError(QuadgaitError, ValueError):
    """An input holds NaN or infinity; the message names the array and the first bad index."""


class ConfigError(QuadgaitError, ValueError):
    """A configuration value is invalid; the message names the field and the allowed range."""


class UnreachableError(QuadgaitError, ValueError):
    """An inverse-kinematics target lies outside the leg's workspace.

    Attributes:
        leg: leg name (``"FL"``, ``"FR"``, ``"HL"`` or ``"HR"``) or index, where known.
        target: the requested foot position [m], body frame.
        reach: the reachable range of hip-pitch-axis-to-foot distances ``(min, max)`` [m].
    """

    def __init__(
        self,
        message: str,
        *,
        leg: str | int | None = None,
        target: tuple[float, float, float] | None = None,
        reach: tuple[float, float] | None = None,
    ) -> None:
        super().__init__(message)
        self.leg = leg
        self.target = target
        self.reach = reach


GL_HELP = (
    "offscreen rendering needs an OpenGL backend: set MUJOCO_GL=egl (Debian: apt-get install "
    "libegl1 libegl-mesa0 libgl1-mesa-dri) or MUJOCO_GL=osmesa (apt-get install libosmesa6)"
)
"""What to install or set when no GL backend works (quoted by :class:`RenderError`)."""


class RenderError(QuadgaitError, RuntimeError):
    """Offscreen rendering is unavailable (no usable GL backend) or failed."""


class NativeError(QuadgaitError, RuntimeError):
    """The native core failed in a way no more specific class describes (a bug: please report)."""


class PolicyError(QuadgaitError, ValueError):
    """A policy file is missing, corrupt, of another format, or does not match the environment
    it is used in (observation layout, gait list); the message names the problem."""


__all__ = [
    "GL_HELP",
    "ConfigError",
    "NativeError",
    "NonFiniteError",
    "PolicyError",
    "QuadgaitError",
    "RenderError",
    "ShapeError",
    "UnreachableError",
]
