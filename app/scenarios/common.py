"""What every scenario shares: running trials in parallel with a progress bar, writing
``metrics.json`` atomically, smoothing, and plot setup."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from envs.errors import NativeError
from envs.executor import ExecutorSpec, run_trials, split_failed
from envs.provenance import write_result

T = TypeVar("T")

STEER_EVERY = 25
"""Physics steps between two steering commands of a scenario that steers back to the course's
centre line (50 ms at the 2 ms step)."""


def steer_yaw_rate(qpos: NDArray[np.float64]) -> float:
    """The yaw-rate command [rad/s] that steers the robot of ``qpos`` (nq,) back to the course's
    centre line (:func:`envs.gait_env.centerline_yaw_rate`, as the benchmark steers)."""
    # Imported here: the CLI imports this module before it checks MUJOCO_GL, and the
    # environment imports MuJoCo.
    from envs.gait_env import centerline_yaw_rate

    return float(centerline_yaw_rate(qpos[None, :])[0])


def run_sweep(
    name: str,
    trial: Callable[[T], dict[str, Any]],
    params: Sequence[T],
    summarize: Callable[[list[dict[str, Any]]], dict[str, Any]],
    plot: Callable[[list[dict[str, Any]], Path], list[Path]],
    out: Path,
    executor: ExecutorSpec | int | None,
    previous: Sequence[dict[str, Any]] = (),
    previous_versions: Sequence[dict[str, Any] | None] = (),
) -> dict[str, Any]:
    """Runs scenario ``name``'s trials on ``executor`` (:mod:`envs.executor`), writes
    ``out/metrics.json`` (the summary, every trial less its plotting ``trace``, and the failed
    trials with their errors) and the plots; returns the summary. A trial that raised is left
    out of the summary and listed in ``failed_trials``; if every trial failed, nothing is
    written and the first error is raised. ``previous`` trials (of an earlier run, kept) are
    summarized, plotted and written with the new ones; ``previous_versions``, the ``versions``
    of the runs that made them, are written as ``kept_trials_versions`` beside this run's
    stamp, so a report can say its rows come from more than one commit."""
    records = run_trials(trial, params, executor=executor, desc=name)
    trials, failures = split_failed(records)
    for f in failures:
        print(
            f"{name}: trial {f['trial_index']} failed: {f['error_type']}: {f['error']}",
            file=sys.stderr,
        )
    if not trials:
        first = failures[0]
        raise NativeError(
            f"{name}: every trial failed; the first: {first['error_type']}: {first['error']}"
        )
    trials = [*previous, *trials]
    summary = summarize(trials)
    slim = [{k: v for k, v in t.items() if k != "trace"} for t in trials]
    payload: dict[str, Any] = {"scenario": name, "summary": summary, "trials": slim}
    payload["failed_trials"] = [{k: v for k, v in f.items() if k != "traceback"} for f in failures]
    if previous:
        payload["kept_trials_versions"] = list(previous_versions)
    write_result(out / "metrics.json", payload)
    plot(trials, out)
    return summary


def centered_mean(t: NDArray[np.float64], x: NDArray[np.float64], window: float) -> NDArray[Any]:
    """The mean of ``x`` (shape (N,) or (N, k)) over ``[t − window/2, t + window/2]`` at each
    sample."""
    if len(t) == 0:
        return x.astype(float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    half = max(0, round(window / (2 * dt)))
    kernel = np.ones(2 * half + 1)
    x2 = x.reshape(len(t), -1).astype(float)
    out = np.empty_like(x2)
    counts = np.convolve(np.ones(len(t)), kernel, mode="same")
    for j in range(x2.shape[1]):
        out[:, j] = np.convolve(x2[:, j], kernel, mode="same") / counts
    return out.reshape(x.shape)


def settle_time(t: NDArray[np.float64], ok: NDArray[np.bool_], t_from: float) -> float:
    """The first time ≥ ``t_from`` after which ``ok`` holds to the end, minus ``t_from``;
    ``inf`` when it never does (or fails at the last sample)."""
    after = t >= t_from
    if not after.any() or not ok[after][-1]:
        return math.inf
    bad = np.flatnonzero(after & ~ok)
    if len(bad) == 0:
        return 0.0
    return float(t[bad[-1] + 1] - t_from) if bad[-1] + 1 < len(t) else math.inf
