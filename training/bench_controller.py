"""Closed-loop real-time factor: simulated seconds per wall-clock second of one simulation, with
the Rust controller and without it, in the same run.

``quadgait bench controller [--seconds S] [--gait G] [--terrain T | --course KIND:LEVEL]
[--foothold-search R] [--repeats R] [--out PATH]`` prints a JSON object; medians over the
repeats, and their ratio.

The controller's time on the terrain (its foothold search, the swing apexes over obstacles and
the look for a gap ahead; ``last_output()["terrain_s"]``, timed inside the Rust step) is
reported per control step (median and 95th percentile over every step of every repeat) and as a
share of the closed-loop step (controller and physics). ``--course gaps:0.5`` runs the
per-gait map's course of that kind and level (``envs.terrain.course_from_difficulty``, seed 0),
with the terrain-aware reference; a run that falls stops there, and the JSON says so.

Without the controller the robot stands under the project's joint PD (``joint_pd``, numpy), so
both cases simulate a robot on its feet and the physics costs the same per step.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco

from envs.controller import GAITS, make_controller
from envs.errors import ConfigError
from envs.provenance import emit_result
from envs.robot_model import FALL_GEOM_NAMES, HOME_JOINT_POS, build_model, joint_pd
from envs.scene import TERRAIN_NAMES, make_terrain, place_robot
from envs.sim import fallen
from envs.terrain import Terrain, course_from_difficulty


def _physics_only(model: mujoco.MjModel, ground: Terrain | None, steps: int) -> float:
    data = mujoco.MjData(model)
    place_robot(model, data, ground)
    start = time.perf_counter()
    for _ in range(steps):
        data.ctrl[:] = joint_pd(data, HOME_JOINT_POS)
        mujoco.mj_step(model, data)
    return time.perf_counter() - start


@dataclass
class _ClosedLoop:
    wall_s: float
    controller_s: float
    terrain_s: list[float]
    fell: bool


def _closed_loop(
    model: mujoco.MjModel,
    ground: Terrain | None,
    steps: int,
    gait: str,
    speed: float,
    controller_kwargs: dict[str, Any],
) -> _ClosedLoop:
    data = mujoco.MjData(model)
    place_robot(model, data, ground)
    controller = make_controller(model, ground, gait=gait, **controller_kwargs)
    command = (speed, 0.0, 0.0, 0.46)
    controller_time = 0.0
    terrain = []
    fall_geoms = {model.geom(name).id for name in FALL_GEOM_NAMES}
    fell = False
    wall = 0.0
    for k in range(steps):
        t0 = time.perf_counter()
        data.ctrl[:] = controller.step(data.qpos, data.qvel, command)
        t1 = time.perf_counter()
        mujoco.mj_step(model, data)
        wall += time.perf_counter() - t0
        controller_time += t1 - t0
        # Read out and checked outside the timed step: the readout builds a dict of arrays,
        # which a closed loop does not need.
        terrain.append(float(controller.last_output()["terrain_s"]))
        if k % 50 == 0 and fallen(model, data, fall_geoms):
            fell = True
            break
    return _ClosedLoop(wall, controller_time, terrain, fell)


def main(argv: list[str] | None = None) -> int:
    """Runs the benchmark and prints (and optionally writes) its JSON."""
    parser = argparse.ArgumentParser(prog="quadgait bench controller", description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    parser.add_argument("--gait", default="trot", choices=GAITS)
    parser.add_argument("--speed", type=float, default=0.5, help="forward command [m/s]")
    parser.add_argument(
        "--terrain", default="flat", choices=("plane", *TERRAIN_NAMES), help="plane or a preset"
    )
    parser.add_argument(
        "--course",
        default=None,
        metavar="KIND:LEVEL",
        help="a per-gait map course instead of --terrain, e.g. gaps:0.5",
    )
    parser.add_argument(
        "--foothold-search",
        type=float,
        default=0.0,
        help="radius [m] of the controller's foothold search (default 0: off)",
    )
    parser.add_argument("--friction-faces", type=int, choices=(4, 8), default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)

    kwargs: dict[str, Any] = {
        "foothold_search": args.foothold_search,
        "friction_faces": args.friction_faces,
    }
    if args.course is not None:
        kind, _, level = args.course.partition(":")
        try:
            ground: Terrain | None = course_from_difficulty(kind, float(level or "nan")).build()
        except (ValueError, ConfigError) as exc:
            parser.error(f"--course must be KIND:LEVEL (e.g. gaps:0.5): {exc}")
        kwargs["reference"] = "terrain_aware"
        terrain_name = args.course
    else:
        ground = None if args.terrain in ("plane", "flat") else make_terrain(args.terrain)
        terrain_name = "plane" if ground is None else args.terrain
    model = build_model(ground)
    steps = round(args.seconds / model.opt.timestep)
    physics, runs = [], []
    for _ in range(args.repeats):  # interleaved, so drift in machine load hits both alike
        physics.append(_physics_only(model, ground, steps))
        runs.append(_closed_loop(model, ground, steps, args.gait, args.speed, kwargs))
    # Per step of the closed loop: a fallen run stopped early, so divide by its own steps.
    closed = [r.wall_s / len(r.terrain_s) for r in runs]
    control = [r.controller_s / len(r.terrain_s) for r in runs]
    terrain = sorted(t for r in runs for t in r.terrain_s)
    dt = model.opt.timestep
    physics_step = statistics.median(physics) / steps
    result = {
        "terrain": terrain_name,
        "gait": args.gait,
        "foothold_search_m": args.foothold_search,
        "sim_seconds": steps * dt,
        "repeats": args.repeats,
        "fell": any(r.fell for r in runs),
        "physics_only_realtime_factor": dt / physics_step,
        "closed_loop_realtime_factor": dt / statistics.median(closed),
        "ratio_closed_over_physics": physics_step / statistics.median(closed),
        "controller_us_per_step_median": 1e6 * statistics.median(control),
        "physics_us_per_step_median": 1e6 * physics_step,
        "terrain_us_per_step_median": 1e6 * statistics.median(terrain),
        "terrain_us_per_step_p95": 1e6 * terrain[int(0.95 * (len(terrain) - 1))],
        "terrain_share_of_closed_loop_step": statistics.median(
            sum(r.terrain_s) / r.wall_s for r in runs
        ),
    }
    emit_result(result, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
