"""What every scenario shares: running trials in parallel with a progress bar, writing
``metrics.json`` atomically, smoothing, and plot setup."""

from __future__ import annotations

import argparse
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
) -> dict[str, Any]:
    """Runs scenario ``name``'s trials on ``executor`` (:mod:`envs.executor`), writes
    ``out/metrics.json`` (the summary, every trial less its plotting ``trace``, and the failed
    trials with their errors) and the plots; returns the summary. A trial that raised is left
    out of the summary and listed in ``failed_trials``; if every trial failed, nothing is
    written and the first error is raised. ``previous`` trials (of an earlier run, kept) are
    summarized, plotted and written with the new ones."""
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
    payload = {"scenario": name, "summary": summary, "trials": slim}
    payload["failed_trials"] = [{k: v for k, v in f.items() if k != "traceback"} for f in failures]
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


def rate(values: Sequence[bool]) -> float:
    """Fraction true (nan for none)."""
    return float(np.mean(values)) if len(values) else math.nan


def add_ablation_arguments(parser: argparse.ArgumentParser) -> None:
    """``--no-swing-feedforward`` and ``--no-reach``: run without the swing feed-forward or the
    late-touchdown reach (``make_controller``'s ``swing_feedforward`` / ``reach_for_ground``),
    to measure what each gives."""
    parser.add_argument(
        "--no-swing-feedforward",
        action="store_true",
        help="swing PD without the trajectory-acceleration feed-forward",
    )
    parser.add_argument(
        "--no-reach",
        action="store_true",
        help="stance legs apply the plan's force even before their foot is down",
    )


def add_terrain_controller_arguments(
    parser: argparse.ArgumentParser, *, friction_faces: int, foothold_search: float
) -> None:
    """``--friction-faces`` (the MPC's friction pyramid: 4, the square, or 8, the octagon
    inscribed in the cone) and ``--foothold-search`` (the radius of the controller's foothold
    search [m], 0: off), with the caller's defaults; and the map the controller plans on:
    ``--map`` (``exact``, the simulated terrain, the default; ``perceived``, built from a height
    scan, :mod:`envs.height_scan`) with the scan's ``--map-noise`` (range σ [m]),
    ``--map-dropout`` (fraction of rays without a return) and ``--map-drift`` (random walk of
    the sensor's position [m/√s]); ``envs.height_scan.map_scan`` reads them."""
    shape = {4: "the square", 8: "the octagon inscribed in the cone"}[friction_faces]
    parser.add_argument(
        "--friction-faces",
        type=int,
        choices=(4, 8),
        default=friction_faces,
        help=f"faces of the MPC's friction pyramid (default {friction_faces}: {shape})",
    )
    parser.add_argument(
        "--foothold-search",
        type=float,
        default=foothold_search,
        help=f"radius [m] of the controller's foothold search (default {foothold_search:g}; 0: "
        "off)",
    )
    add_map_arguments(parser)


def add_map_arguments(parser: argparse.ArgumentParser) -> None:
    """``--map`` (``exact``: the simulated terrain, the default; ``perceived``: a map fused from
    a height scan, :mod:`envs.height_scan`) and the scan's ``--map-noise``, ``--map-dropout``
    and ``--map-drift``, for a scenario that keeps its own controller settings
    (``robustness``); ``envs.height_scan.map_scan`` reads them."""
    # Imported here: this module is imported by the command line before MuJoCo has been loaded
    # (and its GL backend checked), and the scan needs MuJoCo.
    from envs.controller import MAPS
    from envs.height_scan import ScanConfig

    defaults = ScanConfig()
    parser.add_argument(
        "--map",
        choices=MAPS,
        default="exact",
        help="what the controller plans on: the simulated terrain (exact, the default) or a map "
        "fused from a simulated height scan (perceived)",
    )
    parser.add_argument(
        "--map-noise",
        type=float,
        default=defaults.range_sigma,
        help=f"height scan range noise σ [m] (default {defaults.range_sigma:g}: the RealSense "
        "D400 datasheet's RMS error at 1 m)",
    )
    parser.add_argument(
        "--map-dropout",
        type=float,
        default=defaults.dropout,
        help=f"fraction of the scan's rays without a return (default {defaults.dropout:g}: the "
        "datasheet's fill rate)",
    )
    parser.add_argument(
        "--map-drift",
        type=float,
        default=defaults.drift_position,
        help="random walk of the scanner's position [m/√s] (default 0: none)",
    )
