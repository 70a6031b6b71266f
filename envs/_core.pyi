"""Type stubs of the native module ``envs._core`` (Rust, pyo3). Checked by mypy.stubtest."""

import numpy as np
from numpy.typing import NDArray

__version__: str

def forward_kinematics(q: NDArray[np.float64]) -> NDArray[np.float64]: ...
def foot_jacobians(q: NDArray[np.float64]) -> NDArray[np.float64]: ...
def inverse_kinematics(p_foot_body: NDArray[np.float64]) -> NDArray[np.float64]: ...
def torque_limits(q: NDArray[np.float64]) -> NDArray[np.float64]: ...
def knee_torque_limit(q_knee: NDArray[np.float64]) -> NDArray[np.float64]: ...
def joint_ranges() -> NDArray[np.float64]: ...
def geometry() -> dict[str, float | tuple[float, float]]: ...

__all__ = [
    "__version__",
    "foot_jacobians",
    "forward_kinematics",
    "geometry",
    "inverse_kinematics",
    "joint_ranges",
    "knee_torque_limit",
    "torque_limits",
]
