"""Perception benchmark: the cost of one height scan (``envs.height_scan``) and of fusing it into
the controller's perceived map (``Controller.perceive``, ``quadgait::height_map``), for each
ray-casting backend in one run, measured while the robot trots on a batch course.

The backends (``ScanConfig.backend``): ``rust``, the terrain's heightfield and boxes walked
along each ray (``envs._core.RayCaster``), and ``mujoco``, ``mj_multiRay``.

Protocol: the robot trots at 0.5 m/s on a seeded mixed batch course (28 m × 4 m, the grid of
:func:`envs.batch.batch_course`, boxes included) with ``map="perceived"``; every scan of the
run (5 Hz by default) is timed, and so is its fusion. The same run without a map (the exact
one, once for both backends) gives the closed loop's cost without perception. Reported, per
backend: medians and 90th percentiles [ms], rays and hits per scan, the cost per ray [µs], and
the wall time per simulated second of both runs. ``--batch N`` also times N robots in one
:class:`envs.batch.BatchSim` for a simulated second, exact map against perceived (every
robot's rays cast in one parallel call with the ``rust`` backend, each robot's in turn with
``mujoco``; the fusions in one parallel call).

The JSON's top-level ``scan``, ``fusion``, ``wall_s_per_sim_s`` and ``batch`` are the first
backend's (``--backends``, default ``rust,mujoco``); ``backends`` holds each one's.

Run: ``quadgait bench perception`` (or ``python -m training.bench_perception``; ``--out F``
writes the JSON). Timings on shared machines are noisy: compare medians from the same run only.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.batch import BatchSim, batch_course
from envs.errors import ConfigError
from envs.height_scan import BACKENDS, ScanConfig
from envs.provenance import emit_result
from envs.sim import NOMINAL_HEIGHT, Sim


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90))}


def exact_wall(seconds: float, level: float, seed: int) -> tuple[float, float]:
    """The closed loop without perception: wall time [s] of a ``seconds`` trot on the exact map
    and the seconds simulated."""
    exact = Sim(batch_course(level, seed), gait="trot")
    command = (0.5, 0.0, 0.0, NOMINAL_HEIGHT)
    start = time.perf_counter()
    for _ in range(round(seconds / 0.002)):
        if exact.step(command):
            break
    return time.perf_counter() - start, exact.steps * exact.dt


def run(
    seconds: float,
    level: float,
    seed: int,
    scan: ScanConfig,
    exact: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Times the scans and fusions of a ``seconds`` trot (see the module docstring); ``exact``
    is :func:`exact_wall`'s result when already measured."""
    ground = batch_course(level, seed)
    command = (0.5, 0.0, 0.0, NOMINAL_HEIGHT)
    steps = round(seconds / 0.002)
    exact_s, exact_simulated = exact or exact_wall(seconds, level, seed)

    sim = Sim(ground, gait="trot", map="perceived", scan=scan, scan_seed=seed)
    assert sim.scanner is not None
    start = time.perf_counter()
    for _ in range(steps):
        if sim.step(command):
            break
    perceived_wall = time.perf_counter() - start
    scan_times = [t[0] for t in sim.perception_times]
    fuse_times = [t[1] for t in sim.perception_times]
    hits = [t[2] for t in sim.perception_times]
    scanner = sim.scanner
    simulated = sim.steps * sim.dt
    scan_stats = _stats(scan_times)
    return {
        "course": f"batch_course({level:g}, {seed})",
        "backend": scan.backend,
        "seconds_simulated": simulated,
        "scans": len(scan_times),
        "rays_per_scan": scanner.num_rays,
        "hits_per_scan_median": float(np.median(hits)),
        "scan": scan_stats,
        "scan_us_per_ray": 1e3 * scan_stats["median_ms"] / scanner.num_rays,
        "fusion": _stats(fuse_times),
        "wall_s_per_sim_s": {
            "exact": exact_s / max(exact_simulated, 1e-9),
            "perceived": perceived_wall / max(simulated, 1e-9),
        },
        "scan_config": {
            "range_sigma": scan.range_sigma,
            "dropout": scan.dropout,
            "rate_hz": scan.rate_hz,
            "backend": scan.backend,
        },
        "python": sys.version.split()[0],
        "machine": platform.machine(),
    }


def _batch_wall(num_envs: int, seconds: float, level: float, scan: ScanConfig | None) -> float:
    """Wall time per simulated second of ``num_envs`` robots in one BatchSim, on the exact map
    (``scan`` None) or perceived."""
    sim = BatchSim(num_envs) if scan is None else BatchSim(num_envs, map="perceived", scan=scan)
    for i in range(num_envs):
        sim.reset(i, batch_course(level, i))
    sim.commands[:, 0] = 0.5
    sim.step(round(0.25 / sim.dt))  # get going
    steps = round(seconds / sim.dt)
    start = time.perf_counter()
    sim.step(steps)
    return (time.perf_counter() - start) / (steps * sim.dt)


def run_batch(
    num_envs: int,
    seconds: float,
    level: float,
    scan: ScanConfig,
    exact: float | None = None,
) -> dict[str, Any]:
    """Wall time per simulated second of ``num_envs`` robots in one :class:`BatchSim` (each on
    its own seeded course, trotting at 0.5 m/s), exact map against perceived; ``exact`` is the
    exact map's figure when already measured."""
    return {
        "num_envs": num_envs,
        "backend": scan.backend,
        "exact_wall_s_per_sim_s": (
            exact if exact is not None else _batch_wall(num_envs, seconds, level, None)
        ),
        "perceived_wall_s_per_sim_s": _batch_wall(num_envs, seconds, level, scan),
    }


def _backends(text: str) -> list[str]:
    names = [b.strip() for b in text.split(",") if b.strip()]
    bad = [b for b in names if b not in BACKENDS]
    if not names or bad:
        raise ConfigError(
            f"--backends must name some of {', '.join(BACKENDS)} (comma-separated), got {text!r}"
        )
    return list(dict.fromkeys(names))


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the benchmark and prints (and with ``--out`` writes) its JSON."""
    parser = argparse.ArgumentParser(
        prog="quadgait bench perception", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated seconds (4)")
    parser.add_argument("--level", type=float, default=0.5, help="course difficulty (0.5)")
    parser.add_argument("--seed", type=int, default=0, help="course and scan seed (0)")
    parser.add_argument(
        "--batch", type=int, default=0, help="also time N robots in one BatchSim (0: off)"
    )
    parser.add_argument(
        "--backends",
        default=",".join(BACKENDS),
        help=f"ray-casting backends to time, comma-separated ({','.join(BACKENDS)}); the first "
        "fills the JSON's top-level figures",
    )
    parser.add_argument("--out", type=Path, default=None, help="write the JSON here")
    args = parser.parse_args(argv)
    backends = _backends(args.backends)
    exact = exact_wall(args.seconds, args.level, args.seed)
    batch_seconds = min(args.seconds, 1.0)
    batch_exact = _batch_wall(args.batch, batch_seconds, args.level, None) if args.batch else None
    per_backend: dict[str, dict[str, Any]] = {}
    for backend in backends:
        scan = dataclasses.replace(ScanConfig(), backend=backend)
        one = run(args.seconds, args.level, args.seed, scan, exact)
        if args.batch:
            one["batch"] = run_batch(args.batch, batch_seconds, args.level, scan, batch_exact)
        per_backend[backend] = one
    result = {**per_backend[backends[0]], "backends": per_backend}
    emit_result(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
