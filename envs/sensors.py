"""The robot's own sensors as a controller reads them: the noise of the IMU and the encoders
(:data:`NOISE_SIGMAS`, one level), the state estimator's slip rejection (:data:`SLIP_SPEED`),
and the per-step noise rows the batch's estimated state takes (:func:`noise_rows`, the columns of
``quadgait::measured::NOISE_COLUMNS``). The robustness scenario and the benchmark's deployment
rows read the same numbers."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from envs.errors import ConfigError

STATES: tuple[str, ...] = ("exact", "estimated")
"""What a controller can read of its robot: the simulator's state, or noisy sensors with the
torso's position and velocity from the state estimator (``envs.batch.BatchSim``'s ``state``)."""
NOISE_SIGMAS: dict[str, float] = {
    "attitude_rad": math.radians(0.5),
    "gyro_radps": 0.02,
    "velocity_mps": 0.05,
    "joint_rad": 0.001,
    "joint_velocity_radps": 0.05,
    "accel_mps2": 0.05,
}
"""Standard deviations of the sensor noise at level 1: attitude about 0.5° (an IMU's fused
attitude), angular rate 0.02 rad/s, base velocity 0.05 m/s (a leg-odometry estimate), joint
angle 1 mrad, joint rate 0.05 rad/s (encoders, differentiated), accelerometer 0.05 m/s² (a
MEMS IMU's white noise over the 250 Hz band of a 2 ms step)."""
SLIP_SPEED = 0.1
"""``estimated_state``'s slip rejection threshold [m/s] (``--slip-speed``). The robustness
scenario's stance flags are the gait's planned contacts (the batch's also need the foot's contact
sensor, ``quadgait::measured::sensed_contact``), so a leg planned down but still in the air, or
sliding on the incline, reports the odometry of a moving foot; a leg more than this off the
accelerometer's predicted velocity is left out of the update. Measured on ``paper`` (trot, exact
map, levels 0 and 1): chosen on seeds 0–9, where it climbs 10 / 10 at both (0.05 m/s: 7 / 7, 0.2
m/s: 9 / 9, off: 0 / 0, velocity RMSE 0.09–0.11 m/s off, 0.003–0.005 m/s at 0.1); the held-out
seeds 10–19, 10 / 10 at both (off: 1 / 0), and 20–29, 8 / 10 at both (nominal: 10 / 10)."""
NOISE_COLUMNS = 36
"""Columns of one step's noise row (``quadgait::measured::NOISE_COLUMNS``)."""
COLUMN_SIGMAS: NDArray[np.float64] = np.repeat(
    [
        NOISE_SIGMAS["attitude_rad"],
        NOISE_SIGMAS["joint_rad"],
        NOISE_SIGMAS["velocity_mps"],
        NOISE_SIGMAS["gyro_radps"],
        NOISE_SIGMAS["joint_velocity_radps"],
        NOISE_SIGMAS["accel_mps2"],
    ],
    [3, 12, 3, 3, 12, 3],
)
"""Each column's standard deviation at level 1: attitude (a rotation vector, body frame),
joint angles, torso velocity, body rates, joint rates, accelerometer."""


def check_state(state: str, sensor_noise: float) -> None:
    """ConfigError unless ``state`` is one of :data:`STATES` and ``sensor_noise`` (the level,
    times :data:`NOISE_SIGMAS`) is in [0, 10]."""
    if state not in STATES:
        raise ConfigError(f"state must be one of {', '.join(STATES)}, got {state!r}")
    if not (math.isfinite(sensor_noise) and 0.0 <= sensor_noise <= 10.0):
        raise ConfigError(f"sensor_noise must be in [0, 10], got {sensor_noise}")


def noise_rows(
    rngs: Sequence[np.random.Generator], steps: int, level: float
) -> NDArray[np.float64]:
    """(N, steps, 36) sensor noise at ``level`` (times :data:`NOISE_SIGMAS`), robot i's rows from
    ``rngs[i]``; zeros at level 0 (exact sensors, the streams untouched)."""
    if level == 0.0:
        return np.zeros((len(rngs), steps, NOISE_COLUMNS))
    return np.stack(
        [rng.standard_normal((steps, NOISE_COLUMNS)) * (level * COLUMN_SIGMAS) for rng in rngs]
    )
