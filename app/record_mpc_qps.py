"""Records the MPC problems (QP inputs) of closed-loop runs, for replay through the MPC backends.

Runs the controller (clarabel, the reference backend) in MuJoCo on the scenarios whose QPs
differ most: trot, bound and pace on flat ground at several speeds and turn rates, pushes while
trotting, 30° up- and downhill on the incline course (8-face pyramid), and drops onto flat
ground with landing. Every MPC solve's inputs (state, reference, feet, schedule, normals, mass,
inertia, and the horizon, step, friction and pyramid) are written in the ``quadgait::mpc::record``
format (``core/quadgait/src/mpc/record.rs``): the header ``envs._core.MPC_RECORD_MAGIC`` and
little-endian f32 records, about 1.2 kB each at N = 10.

``--sample N`` also writes every k-th record to ``--sample-out`` so that N remain (the sample
checked in for the default ``cargo test``; the whole set is replayed by the ignored test
``recorded_qps_full_set``, ``QUADGAIT_RECORDED_QPS=<file> cargo test -- --ignored``).

Run: ``python app/record_mpc_qps.py --out /tmp/recorded_qps.bin``
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import mujoco
import numpy as np

from app.scenarios.incline import course as incline_course
from envs import _core
from envs.files import write_bytes_atomic
from envs.robot_model import LEG_NAMES
from envs.sim import Sim, quat_from_euler

NOMINAL_HEIGHT = 0.46
"""Commanded torso height [m] (the scenarios')."""


@dataclass(frozen=True)
class Args:
    """Command-line options."""

    out: Path = Path("recorded_qps.bin")
    """Where the whole set goes."""
    sample: int = 0
    """Records in the sample file (0: no sample)."""
    sample_out: Path = Path("core/quadgait/tests/data/recorded_qps_sample.bin")
    """Where the sample goes."""
    scale: float = 1.0
    """Factor on every run's duration (e.g. 0.1 for a smoke test)."""


def _run(sim: Sim, seconds: float, command: Callable[[float], tuple[float, ...]]) -> bytes:
    """Steps ``sim`` for ``seconds`` (stopping at a fall) with ``command(t)``; the records."""
    sim.controller.record_mpc_problems(True)
    for step in range(round(seconds / sim.dt)):
        cmd = command(step * sim.dt)
        if sim.step((cmd[0], cmd[1], cmd[2], cmd[3])):
            break
    return sim.controller.take_mpc_records()


def _flat(gait: str, vx: float, vy: float, yaw_rate: float, seconds: float) -> bytes:
    sim = Sim(None, gait=gait)
    return _run(
        sim,
        seconds,
        lambda t: (vx * min(1.0, t), vy * min(1.0, t), yaw_rate if t > 2.0 else 0.0, 0.46),
    )


def _push(direction: tuple[float, float], force_n: float, seconds: float) -> bytes:
    sim = Sim(None, gait="trot", track_position=True)
    sim.controller.record_mpc_problems(True)
    command = (0.5, 0.0, 0.0, NOMINAL_HEIGHT)
    t_push, duration = 1.5, 0.2
    for step in range(round(seconds / sim.dt)):
        t = step * sim.dt
        push = None
        if t_push <= t < t_push + duration:
            push = (force_n * direction[0], force_n * direction[1], 0.0)
        if sim.step(command, push):
            break
    return sim.controller.take_mpc_records()


def _incline(slope_deg: float, seed: int, seconds: float) -> bytes:
    sim = Sim(
        incline_course(slope_deg, seed),
        gait="trot",
        friction_faces=8,
        reference="terrain_aware",
        foothold_search=0.08,
    )
    return _run(sim, seconds, lambda t: (0.4, 0.0, 0.0, NOMINAL_HEIGHT))


def _drop(height_m: float, roll_deg: float, pitch_deg: float, seconds: float) -> bytes:
    sim = Sim(None, gait="stand")
    data = sim.data
    data.qpos[3:7] = quat_from_euler(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
    mujoco.mj_forward(sim.model, data)
    radius = float(sim.model.geom(f"{LEG_NAMES[0]}_foot").size[0])
    lowest = min(float(data.geom(f"{leg}_foot").xpos[2]) for leg in LEG_NAMES) - radius
    data.qpos[2] += height_m - lowest
    mujoco.mj_forward(sim.model, data)
    sim.controller.start_landing()
    return _run(sim, seconds, lambda t: (0.0, 0.0, 0.0, NOMINAL_HEIGHT))


def runs(scale: float) -> list[tuple[str, Callable[[], bytes]]]:
    """The runs, each a name and a function returning its records."""
    s = scale
    out: list[tuple[str, Callable[[], bytes]]] = []
    for vx, vy, yaw in [(0.3, 0.0, 0.0), (0.5, 0.3, 0.0), (0.8, 0.1, 0.3), (1.2, 0.0, -0.3)]:
        out.append((f"trot {vx} m/s", partial(_flat, "trot", vx, vy, yaw, 25 * s)))
    for vx in [0.5, 1.0]:
        out.append((f"bound {vx} m/s", partial(_flat, "bound", vx, 0.0, 0.0, 25 * s)))
    for vx in [0.3, 0.6]:
        out.append((f"pace {vx} m/s", partial(_flat, "pace", vx, 0.0, 0.1, 25 * s)))
    directions = {"+y": (0.0, 1.0), "-y": (0.0, -1.0), "+x": (1.0, 0.0), "-x": (-1.0, 0.0)}
    for name, direction in directions.items():
        for force in [150.0, 300.0]:
            out.append((f"push {name} {force:g} N", partial(_push, direction, force, 8 * s)))
    for slope in [30.0, -30.0]:
        for seed in [0, 1]:
            out.append(
                (f"incline {slope:g} deg seed {seed}", partial(_incline, slope, seed, 20 * s))
            )
    for height, roll, pitch in [(0.3, 0.0, 0.0), (0.5, 10.0, 0.0), (0.4, 0.0, -10.0)]:
        name = f"drop {height} m roll {roll:g} pitch {pitch:g}"
        out.append((name, partial(_drop, height, roll, pitch, 4 * s)))
    return out


def split_records(data: bytes) -> list[bytes]:
    """``data`` (records only) as one bytes object per record."""
    values = np.frombuffer(data, dtype="<f4")
    out, at = [], 0
    while at < len(values):
        length = 40 + 26 * round(float(values[at]))
        out.append(data[4 * at : 4 * (at + length)])
        at += length
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--sample", type=int, default=Args.sample)
    parser.add_argument("--sample-out", type=Path, default=Args.sample_out)
    parser.add_argument("--scale", type=float, default=Args.scale)
    ns = parser.parse_args(argv)
    args = Args(ns.out, ns.sample, ns.sample_out, ns.scale)
    records: list[bytes] = []
    for name, run in runs(args.scale):
        chunk = split_records(run())
        records.extend(chunk)
        print(f"{name}: {len(chunk)} QPs")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, _core.MPC_RECORD_MAGIC + b"".join(records))
    print(f"{len(records)} QPs -> {args.out} ({args.out.stat().st_size / 1e6:.1f} MB)")
    if args.sample > 0:
        step = max(1, len(records) // args.sample)
        sample = records[::step][: args.sample]
        args.sample_out.parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(args.sample_out, _core.MPC_RECORD_MAGIC + b"".join(sample))
        size = args.sample_out.stat().st_size / 1e6
        print(f"{len(sample)} QPs -> {args.sample_out} ({size:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
