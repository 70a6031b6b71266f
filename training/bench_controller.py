"""Closed-loop real-time factor: simulated seconds per wall-clock second of one simulation, with
the Rust controller and without it, in the same run.

``quadgait bench controller [--seconds S] [--gait G] [--terrain T] [--repeats R] [--out PATH]``
prints a JSON object; medians over the repeats, and their ratio.

Without the controller the robot stands under the project's joint PD (``joint_pd``, numpy), so
both cases simulate a robot on its feet and the physics costs the same per step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import mujoco

from envs.controller import GAITS, make_controller
from envs.robot_model import HOME_JOINT_POS, build_model, joint_pd
from envs.scenarios.common import write_text_atomic
from envs.scene import TERRAIN_NAMES, make_terrain, place_robot
from envs.terrain import Terrain


def _physics_only(model: mujoco.MjModel, ground: Terrain | None, steps: int) -> float:
    data = mujoco.MjData(model)
    place_robot(model, data, ground)
    start = time.perf_counter()
    for _ in range(steps):
        data.ctrl[:] = joint_pd(data, HOME_JOINT_POS)
        mujoco.mj_step(model, data)
    return time.perf_counter() - start


def _closed_loop(
    model: mujoco.MjModel, ground: Terrain | None, steps: int, gait: str, speed: float
) -> tuple[float, float]:
    data = mujoco.MjData(model)
    place_robot(model, data, ground)
    controller = make_controller(model, ground, gait=gait)
    command = (speed, 0.0, 0.0, 0.46)
    controller_time = 0.0
    start = time.perf_counter()
    for _ in range(steps):
        t0 = time.perf_counter()
        data.ctrl[:] = controller.step(data.qpos, data.qvel, command)
        controller_time += time.perf_counter() - t0
        mujoco.mj_step(model, data)
    return time.perf_counter() - start, controller_time


def main(argv: list[str] | None = None) -> int:
    """Runs the benchmark and prints (and optionally writes) its JSON."""
    parser = argparse.ArgumentParser(prog="quadgait bench controller", description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per case")
    parser.add_argument("--gait", default="trot", choices=GAITS)
    parser.add_argument("--speed", type=float, default=0.5, help="forward command [m/s]")
    parser.add_argument(
        "--terrain", default="flat", choices=("plane", *TERRAIN_NAMES), help="plane or a preset"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)

    ground = None if args.terrain in ("plane", "flat") else make_terrain(args.terrain)
    model = build_model(ground)
    steps = round(args.seconds / model.opt.timestep)
    physics, closed, control = [], [], []
    for _ in range(args.repeats):  # interleaved, so drift in machine load hits both alike
        physics.append(_physics_only(model, ground, steps))
        wall, ctrl = _closed_loop(model, ground, steps, args.gait, args.speed)
        closed.append(wall)
        control.append(ctrl)
    sim_seconds = steps * model.opt.timestep
    rtf_physics = sim_seconds / statistics.median(physics)
    rtf_closed = sim_seconds / statistics.median(closed)
    result = {
        "terrain": "plane" if ground is None else args.terrain,
        "gait": args.gait,
        "sim_seconds": sim_seconds,
        "repeats": args.repeats,
        "physics_only_realtime_factor": rtf_physics,
        "closed_loop_realtime_factor": rtf_closed,
        "ratio_closed_over_physics": rtf_closed / rtf_physics,
        "controller_us_per_step_median": 1e6 * statistics.median(control) / steps,
        "physics_us_per_step_median": 1e6 * statistics.median(physics) / steps,
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
