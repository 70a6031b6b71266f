"""Type stubs of the native module ``envs._core`` (Rust, pyo3). Checked by mypy.stubtest."""

import os
from collections.abc import Sequence
from typing import Any, final

import numpy as np
from numpy.typing import NDArray

__version__: str
RUSTC_VERSION: str
"""``rustc --version`` of the compiler that built this module."""
MPC_RECORD_MAGIC: bytes
MPC_BACKENDS: list[str]
OBSERVATION_LAYOUT_VERSION: int

def forward_kinematics(q: NDArray[np.float64]) -> NDArray[np.float64]: ...
def foot_jacobians(q: NDArray[np.float64]) -> NDArray[np.float64]: ...
def inverse_kinematics(p_foot_body: NDArray[np.float64]) -> NDArray[np.float64]: ...
def torque_limits(q: NDArray[np.float64]) -> NDArray[np.float64]: ...
def knee_torque_limit(q_knee: NDArray[np.float64]) -> NDArray[np.float64]: ...
def joint_ranges() -> NDArray[np.float64]: ...
def geometry() -> dict[str, float | tuple[float, float]]: ...
def composite_body(
    link_masses: NDArray[np.float64],
    link_coms: NDArray[np.float64],
    link_inertias: NDArray[np.float64],
    q: NDArray[np.float64],
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]: ...
def observation_names(
    gaits: Sequence[str], strip: Sequence[float], version: int = 1
) -> list[str]: ...
def observation_groups(version: int = 1) -> list[tuple[str, str, str, str]]: ...
def terrain_height_and_normal(
    heights: NDArray[np.float64],
    origin: tuple[float, float],
    spacing: tuple[float, float],
    box_centers: NDArray[np.float64],
    box_half_sizes: NDArray[np.float64],
    xy: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
def cast_rays(
    casters: Sequence[RayCaster],
    origins: NDArray[np.float64],
    directions: NDArray[np.float64],
    max_range: float,
) -> NDArray[np.float64]: ...

@final
class StateEstimator:
    def __new__(
        cls,
        p0: NDArray[np.float64],
        quat_world_body: NDArray[np.float64],
        gyro_body: NDArray[np.float64],
        accel_body: NDArray[np.float64],
        q: NDArray[np.float64],
        qd: NDArray[np.float64],
        contact: Sequence[bool],
        ground_z: NDArray[np.float64],
        *,
        ground_normal: NDArray[np.float64] | None = None,
        accel_sigma: float = 0.5,
        position_sigma: float = 0.01,
        stance_foot_sigma: float = 0.01,
        swing_foot_sigma: float = 10.0,
        kinematics_sigma: float = 0.01,
        velocity_sigma: float = 0.1,
        height_sigma: float = 0.01,
        slip_speed: float | None = None,
    ) -> StateEstimator: ...
    def step(
        self,
        quat_world_body: NDArray[np.float64],
        gyro_body: NDArray[np.float64],
        accel_body: NDArray[np.float64],
        q: NDArray[np.float64],
        qd: NDArray[np.float64],
        contact: Sequence[bool],
        ground_z: NDArray[np.float64],
        dt: float,
        *,
        ground_normal: NDArray[np.float64] | None = None,
    ) -> None: ...
    @property
    def position(self) -> NDArray[np.float64]: ...
    @property
    def velocity(self) -> NDArray[np.float64]: ...
    @property
    def feet(self) -> NDArray[np.float64]: ...

@final
class Controller:
    def __new__(
        cls,
        link_masses: NDArray[np.float64],
        link_coms: NDArray[np.float64],
        link_inertias: NDArray[np.float64],
        heights: NDArray[np.float64] | None = None,
        origin: tuple[float, float] = ...,
        spacing: tuple[float, float] = ...,
        box_centers: NDArray[np.float64] | None = None,
        box_half_sizes: NDArray[np.float64] | None = None,
        *,
        gait: str = "trot",
        mpc_hz: float = 30.0,
        horizon: int = 10,
        sim_dt: float = 0.002,
        mu: float = 0.6,
        swing_height: float = 0.1,
        q_weights: tuple[float, ...] | None = None,
        r_weight: float | None = None,
        reference: str = "terrain_height",
        reference_sine: tuple[float, float, float] = ...,
        track_position: bool = False,
        transition_min_margin: float = 0.02,
        transition_max_delay_s: float = 1.0,
        friction_faces: int = 4,
        mpc_tolerance: float = 1e-5,
        trot_duty: float = 0.6,
        foothold_search: float = 0.0,
        swing_feedforward: bool = True,
        reach_for_ground: bool = True,
        mpc_backend: str = "condensed",
        latency_compensation_s: float = 0.0,
        friction_estimate: bool = False,
        map: str = "exact",
        map_resolution: float = 0.02,
        map_sigma: float = 0.02,
        map_process_noise: float = 0.003,
        map_prior_height: float = 0.0,
    ) -> Controller: ...
    def step(
        self,
        qpos: NDArray[np.float64],
        qvel: NDArray[np.float64],
        command: tuple[float, float, float, float] = ...,
    ) -> NDArray[np.float64]: ...
    def request_gait(self, gait: str) -> None: ...
    def set_policy(
        self,
        path: str | os.PathLike[str],
        strip: Sequence[float],
        decision_s: float,
        gait_speeds: Sequence[float],
    ) -> None: ...
    @property
    def decisions(self) -> int: ...
    @property
    def mpc_backend(self) -> str: ...
    def record_mpc_problems(self, on: bool) -> None: ...
    def take_mpc_records(self) -> bytes: ...
    @property
    def gait(self) -> str: ...
    def stats(self) -> dict[str, Any]: ...
    def last_output(self) -> dict[str, Any]: ...
    def start_landing(self) -> None: ...
    @property
    def is_landing(self) -> bool: ...
    def setpoint(self) -> tuple[float, float, float] | None: ...
    def slope_ahead(self, distance: float = 0.6) -> float | None: ...
    def perceive(
        self, points: NDArray[np.float64], origin: NDArray[np.float64] | None = None
    ) -> None: ...
    def map_query(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]: ...
    def map_height_and_normal(
        self, points: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    @property
    def perceived(self) -> bool: ...

@final
class BatchController:
    def __new__(
        cls,
        link_masses: NDArray[np.float64],
        link_coms: NDArray[np.float64],
        link_inertias: NDArray[np.float64],
        num_envs: int,
        *,
        mpc_hz: float = 30.0,
        horizon: int = 10,
        sim_dt: float = 0.002,
        mu: float = 0.6,
        swing_height: float = 0.1,
        reference: str = "terrain_height",
        track_position: bool = False,
        stagger: bool = False,
        friction_faces: int = 4,
        mpc_tolerance: float = 1e-5,
        trot_duty: float = 0.6,
        foothold_search: float = 0.0,
        swing_feedforward: bool = True,
        reach_for_ground: bool = True,
        fall_sensors: list[int] | None = None,
        fall_tilt_deg: float = 60.0,
        mpc_backend: str = "condensed",
        map: str = "exact",
        map_resolution: float = 0.02,
        map_sigma: float = 0.02,
        map_process_noise: float = 0.003,
        estimate_state: bool = False,
        accel_sensor: int | None = None,
        slip_speed: float | None = None,
        contact_sensors: list[int] | None = None,
    ) -> BatchController: ...
    @property
    def num_envs(self) -> int: ...
    def reset(
        self,
        i: int,
        heights: NDArray[np.float64] | None = None,
        origin: tuple[float, float] = ...,
        spacing: tuple[float, float] = ...,
        box_centers: NDArray[np.float64] | None = None,
        box_half_sizes: NDArray[np.float64] | None = None,
        gait: str = "trot",
        map_prior_height: float = 0.0,
    ) -> None: ...
    def step(
        self,
        qpos: NDArray[np.float64],
        qvel: NDArray[np.float64],
        commands: NDArray[np.float64],
        sensordata: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]: ...
    def tallies(self) -> dict[str, NDArray[Any]]: ...
    def set_mj_step(self, address: int) -> None: ...
    def attach(self, i: int, model: Any, data: Any, torso: int) -> None: ...
    def advance(
        self,
        steps: int,
        commands: NDArray[np.float64],
        qpos: NDArray[np.float64],
        qvel: NDArray[np.float64],
        ctrl: NDArray[np.float64],
        sensordata: NDArray[np.float64],
        com: NDArray[np.float64],
        time: NDArray[np.float64],
        noise: NDArray[np.float64] | None = None,
    ) -> NDArray[np.bool_]: ...
    def read_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...
    def perceive(
        self, i: int, points: NDArray[np.float64], origin: NDArray[np.float64] | None = None
    ) -> None: ...
    def perceive_all(
        self, points: NDArray[np.float64], origins: NDArray[np.float64] | None = None
    ) -> None: ...
    def ground_heights(self, points: NDArray[np.float64]) -> NDArray[np.float64]: ...
    def set_observation(
        self, gaits: Sequence[str], strip: Sequence[float], version: int = 1
    ) -> None: ...
    @property
    def observation_names(self) -> list[str]: ...
    def observe(
        self,
        qpos: NDArray[np.float64],
        qvel: NDArray[np.float64],
        com: NDArray[np.float64],
        time: NDArray[np.float64],
        commands: NDArray[np.float64],
        indices: Sequence[int] | None = None,
    ) -> NDArray[np.float32]: ...
    def slope_ahead(self, distance: float = 0.6) -> NDArray[np.float64]: ...
    def failure(self, i: int) -> str | None: ...
    def request_gait(self, i: int, gait: str) -> None: ...
    def can_switch(self, i: int, gait: str) -> bool: ...
    def status(self) -> dict[str, Any]: ...
    def solve_times(self, i: int) -> NDArray[np.float64]: ...

@final
class RayCaster:
    def __new__(
        cls,
        *,
        hfield_data: NDArray[np.float32] | None = None,
        hfield_size: NDArray[np.float64] | None = None,
        hfield_pos: NDArray[np.float64] | None = None,
        hfield_mat: NDArray[np.float64] | None = None,
        box_pos: NDArray[np.float64] | None = None,
        box_mat: NDArray[np.float64] | None = None,
        box_size: NDArray[np.float64] | None = None,
    ) -> RayCaster: ...
    @property
    def num_boxes(self) -> int: ...
    def cast(
        self, origin: NDArray[np.float64], directions: NDArray[np.float64], max_range: float
    ) -> NDArray[np.float64]: ...

@final
class SlopeSelector:
    def __new__(
        cls,
        threshold_deg: float = 10.0,
        hysteresis_deg: float = 5.0,
        hold_s: float = 1.0,
        *,
        fast_gait: str = "bound",
        slow_gait: str = "trot",
    ) -> SlopeSelector: ...
    def update(self, t: float, slope_rad: float) -> str: ...
    @property
    def gait(self) -> str: ...

@final
class Selector:
    @staticmethod
    def fixed(gait: str) -> Selector: ...
    @staticmethod
    def stall_timer(
        window_s: float = 0.5,
        epsilon_m: float = 0.02,
        *,
        grace_s: float = 1.0,
        from_gait: str = "bound",
        to_gait: str = "trot",
    ) -> Selector: ...
    @staticmethod
    def slope_rule(
        threshold_deg: float = 10.0,
        hysteresis_deg: float = 5.0,
        hold_s: float = 1.0,
        *,
        fast_gait: str = "bound",
        slow_gait: str = "trot",
    ) -> Selector: ...
    @staticmethod
    def oracle(start_gait: str, plan: list[tuple[float, str]]) -> Selector: ...
    @staticmethod
    def policy(path: str | os.PathLike[str]) -> Selector: ...
    def decide(
        self,
        t: float,
        x: float,
        slope_ahead_rad: float = 0.0,
        observation: Sequence[float] | None = None,
        allowed: Sequence[bool] | None = None,
    ) -> str: ...
    def reset(self) -> None: ...
    @property
    def kind(self) -> str: ...

@final
class MlpPolicy:
    def __new__(cls, path: str | os.PathLike[str]) -> MlpPolicy: ...
    @staticmethod
    def from_bytes(data: bytes, source: str = "bytes") -> MlpPolicy: ...
    @property
    def gaits(self) -> list[str]: ...
    @property
    def obs_names(self) -> list[str]: ...
    @property
    def metadata(self) -> dict[str, str]: ...
    def check_layout(
        self, gaits: Sequence[str], strip: Sequence[float], version: int = 1
    ) -> None: ...
    def logits(self, obs: NDArray[np.float64]) -> NDArray[np.float32]: ...
    def decide(
        self, obs: NDArray[np.float64], masks: NDArray[np.bool_] | None = None
    ) -> NDArray[np.int64]: ...

@final
class StallTimer:
    def __new__(
        cls,
        window_s: float = 0.5,
        epsilon_m: float = 0.02,
        *,
        grace_s: float = 1.0,
        from_gait: str = "bound",
        to_gait: str = "trot",
    ) -> StallTimer: ...
    def update(self, t: float, progress: float) -> str: ...
    @property
    def gait(self) -> str: ...
    @property
    def fired_at(self) -> float | None: ...
    @property
    def window_s(self) -> float: ...
    @property
    def epsilon_m(self) -> float: ...
    def reset(self) -> None: ...

__all__ = [
    "MPC_BACKENDS",
    "MPC_RECORD_MAGIC",
    "OBSERVATION_LAYOUT_VERSION",
    "RUSTC_VERSION",
    "BatchController",
    "Controller",
    "MlpPolicy",
    "RayCaster",
    "Selector",
    "SlopeSelector",
    "StallTimer",
    "StateEstimator",
    "__version__",
    "cast_rays",
    "composite_body",
    "foot_jacobians",
    "forward_kinematics",
    "geometry",
    "inverse_kinematics",
    "joint_ranges",
    "knee_torque_limit",
    "observation_groups",
    "observation_names",
    "terrain_height_and_normal",
    "torque_limits",
]
