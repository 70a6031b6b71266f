"""Property tests of the native entry points (hypothesis): random shapes, dtypes, NaN/inf and
huge values end in a typed error (``QuadgaitError``) or a valid result, never a crash, a bare
``TypeError`` or a NaN torque. ``QUADGAIT_FUZZ_EXAMPLES`` sets the cases per property (a few
dozen in the default run; ``make fuzz`` runs thousands)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs import _core
from envs.batch import BatchSim
from envs.controller import make_controller
from envs.errors import QuadgaitError
from envs.gait_env import GaitEnvConfig
from envs.robot_model import build_model

EXAMPLES = int(os.environ.get("QUADGAIT_FUZZ_EXAMPLES", "40"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=EXAMPLES <= 100,  # the default run is reproducible; `make fuzz` explores
)

SPECIAL = [np.nan, np.inf, -np.inf, 1e7, -1e7, 1e300, 0.0]


@st.composite
def arrays(draw: Any, sizes: tuple[int, ...]) -> Any:
    """An array-like near the expected shape: the right one, one off, an extra axis, a
    transposed column, a list, another dtype, with special values sprinkled in."""
    shape = list(draw(st.sampled_from([sizes, (*sizes, 1), (1, *sizes), sizes[:-1] or (0,)])))
    if draw(st.booleans()) and shape:
        shape[-1] = max(0, shape[-1] + draw(st.sampled_from([-1, 1])))
    values = np.asarray(draw(st.lists(st.floats(-10, 10), min_size=1, max_size=1))[0])
    data = np.full(shape, values, dtype=np.float64) + np.linspace(0, 1, int(np.prod(shape)))[
        : int(np.prod(shape))
    ].reshape(shape)
    if data.size and draw(st.booleans()):
        data.flat[draw(st.integers(0, data.size - 1))] = draw(st.sampled_from(SPECIAL))
    kind = draw(st.sampled_from(["f64", "f32", "int", "list", "str"]))
    if kind == "f32":
        with np.errstate(over="ignore"):  # 1e300 becomes inf in float32: one more bad value
            return data.astype(np.float32)
    if kind == "int":
        return np.nan_to_num(data, posinf=0, neginf=0).astype(np.int64)
    if kind == "list":
        return data.tolist()
    if kind == "str":
        return "not an array"
    return data


@pytest.fixture(scope="module")
def controller() -> Any:
    return make_controller(build_model(None))


@FUZZ
@given(qpos=arrays((19,)), qvel=arrays((18,)), speed=st.sampled_from([0.5, -3.0, 1e7, np.nan]))
def test_controller_step_ends_in_torques_or_a_typed_error(
    controller: Any, qpos: Any, qvel: Any, speed: float
) -> None:
    try:
        tau = controller.step(qpos, qvel, (speed, 0.0, 0.0, 0.46))
    except QuadgaitError:
        return
    assert tau.shape == (12,) and np.all(np.isfinite(tau))


@FUZZ
@given(
    quat=arrays((4,)),
    accel=arrays((3,)),
    q=arrays((12,)),
    ground=arrays((4,)),
    dt=st.sampled_from([0.002, 0.0, -1.0, 1e7, np.nan]),
    slip_speed=st.sampled_from([None, 0.1]),
)
def test_state_estimator_step_ends_in_a_finite_estimate_or_a_typed_error(
    quat: Any, accel: Any, q: Any, ground: Any, dt: float, slip_speed: float | None
) -> None:
    home = np.tile([0.0, 1.04, -1.8], 4)
    est = _core.StateEstimator(
        np.zeros(3),
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        np.zeros(3),
        home,
        np.zeros(12),
        [True] * 4,
        np.zeros(4),
        slip_speed=slip_speed,
    )
    try:
        est.step(quat, np.zeros(3), accel, q, np.zeros(12), [True, False, True, False], ground, dt)
    except QuadgaitError:
        return
    assert np.all(np.isfinite(est.position)) and np.all(np.isfinite(est.velocity))
    assert np.all(np.isfinite(est.feet))


@pytest.fixture(scope="module")
def batch() -> BatchSim:
    sim = BatchSim(2, nthread=1)
    sim.controller.set_observation(["trot", "bound"], [0.5, 1.0])
    return sim


@FUZZ
@given(qpos=arrays((2, 19)), qvel=arrays((2, 18)), commands=arrays((2, 4)))
def test_the_batch_steps_and_observes_or_raises_a_typed_error(
    batch: BatchSim, qpos: Any, qvel: Any, commands: Any
) -> None:
    try:
        tau, ok = batch.controller.step(qpos, qvel, commands)
        assert ok.shape == (2,)
        assert tau.shape == (2, 12) and np.all(np.isfinite(tau))
    except QuadgaitError:
        pass
    try:
        obs = batch.controller.observe(qpos, qvel, batch.com(), batch.time, commands)
        assert obs.shape == (2, 24) and np.all(np.isfinite(obs))
    except QuadgaitError:
        pass
    for i in range(2):  # a robot a bad state stopped comes back on its reset
        batch.reset(i, batch.terrains[i])


@FUZZ
@given(q=arrays((3, 12)), p=arrays((3, 4, 3)), points=arrays((2, 3, 2)), xy=arrays((3, 2)))
def test_kinematics_and_terrain_queries_end_in_values_or_typed_errors(
    batch: BatchSim, controller: Any, q: Any, p: Any, points: Any, xy: Any
) -> None:
    for call in (
        lambda: _core.forward_kinematics(q),
        lambda: _core.foot_jacobians(q),
        lambda: _core.inverse_kinematics(p),
        lambda: batch.controller.ground_heights(points),
        lambda: controller.map_height_and_normal(xy)[1],
    ):
        try:
            out = call()
        except QuadgaitError:
            continue
        assert isinstance(out, np.ndarray)


@FUZZ
@given(
    gaits=st.lists(st.sampled_from(["trot", "bound", "pace", "canter", ""]), max_size=4),
    strip=st.lists(st.sampled_from([0.2, 1.0, 0.0, -1.0, 6.0, np.nan]), max_size=3),
    decision_s=st.sampled_from([0.25, 0.0, -1.0, 0.001, np.nan, 1e9]),
    w_fall=st.sampled_from([10.0, -1.0, np.inf, np.nan]),
)
def test_environment_configs_are_valid_or_refused_by_name(
    gaits: list[str], strip: list[float], decision_s: float, w_fall: float
) -> None:
    try:
        GaitEnvConfig(gaits=tuple(gaits), strip=tuple(strip), decision_s=decision_s, w_fall=w_fall)
    except QuadgaitError as e:
        assert str(e)
