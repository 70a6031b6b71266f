"""Leg kinematics of the Spot-class robot, computed by the Rust core (``envs._core``).

Thin conveniences over the native functions: they accept any float-convertible array, and a
single configuration as well as a batch. Shapes: joint angles ``(N, 12)`` or ``(12,)`` [rad],
legs FL, FR, HL, HR × (hx, hy, kn); foot positions ``(N, 4, 3)`` or ``(4, 3)`` [m], body frame
(foot-sphere centres); Jacobians ``(N, 4, 3, 3)`` or ``(4, 3, 3)`` [m/rad].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from envs import _core
from envs.errors import ShapeError

FloatArray = NDArray[np.float64]


def _as_float(name: str, value: ArrayLike) -> FloatArray:
    try:
        return np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: expected a float array, got {type(value).__name__}") from exc


def _batched(name: str, value: ArrayLike, item_shape: tuple[int, ...]) -> tuple[FloatArray, bool]:
    """Returns ``value`` as a batch and whether it was a single item."""
    array = _as_float(name, value)
    if array.shape == item_shape:
        return array[None], True
    if array.ndim == len(item_shape) + 1 and array.shape[1:] == item_shape:
        return array, False
    want = ", ".join(str(d) for d in item_shape)
    raise ShapeError(f"{name}: expected shape (N, {want}) or ({want}), got {array.shape}")


def forward_kinematics(q: ArrayLike) -> FloatArray:
    """Foot-centre positions [m], body frame, ``(N, 4, 3)``, for joint angles ``(N, 12)``."""
    batch, single = _batched("q", q, (12,))
    out = _core.forward_kinematics(batch)
    return out[0] if single else out


def foot_jacobians(q: ArrayLike) -> FloatArray:
    """Foot Jacobians ``∂p_foot_body/∂q_leg`` [m/rad], ``(N, 4, 3, 3)``, for ``q`` ``(N, 12)``."""
    batch, single = _batched("q", q, (12,))
    out = _core.foot_jacobians(batch)
    return out[0] if single else out


def inverse_kinematics(p_foot_body: ArrayLike) -> FloatArray:
    """Joint angles [rad] ``(N, 12)`` that put the feet at ``p_foot_body`` ``(N, 4, 3)`` [m].

    Raises:
        UnreachableError: a target lies outside its leg's workspace (carries ``leg``,
            ``target`` and ``reach``).
    """
    batch, single = _batched("p_foot_body", p_foot_body, (4, 3))
    out = _core.inverse_kinematics(batch)
    return out[0] if single else out


def torque_limits(q: ArrayLike) -> FloatArray:
    """Joint torque limits [N·m] ``(N, 12)`` at joint angles ``q`` ``(N, 12)`` (knee by angle)."""
    batch, single = _batched("q", q, (12,))
    out = _core.torque_limits(batch)
    return out[0] if single else out


__all__ = ["foot_jacobians", "forward_kinematics", "inverse_kinematics", "torque_limits"]
