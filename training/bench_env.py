"""``quadgait bench env``: throughput of the batched gait-selection environment.

In one run, on one batch of ``--num-envs`` robots on the same kind of course:

- physics only: ``mujoco.batch.Batch.step`` over the same models, with the robots held
  standing by a vectorised joint PD in numpy (no controller);
- closed loop: the robots trotting under the Rust ``BatchController``, 50 physics steps per
  ``BatchSim.step`` call (each robot's control steps and ``mj_step`` in one native task), until
  ``--seconds`` have passed or a robot has fallen (nothing resets it here; the JSON says which);
- the environment: ``GaitVecEnv.step`` with a fixed action, which adds observations, rewards
  and resets.

``--profile`` (``envs/profiles.py``, each field overridable by its own flag) sets the physics
step, impratio and MPC settings of all three.

``--mpc-backend`` picks the MPC's QP solver of the closed loop (and of the environment once
``GaitEnvConfig`` has the field); the closed loop reports the per-solve wall time measured inside
the batch (median and p95).

Prints JSON: steps/s of each (robot-steps: one robot advanced one physics step), their ratio,
decisions/s, and simulated seconds per wall-clock second; with ``--stagger both`` the closed loop
is run with the MPC solves of the robots synchronized and staggered.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.batch import BatchSim, batch_course
from envs.profiles import DEFAULT_PROFILE, Profile, add_profile_arguments, profile_from_args
from envs.provenance import emit_result
from envs.robot_model import STAND_KD, STAND_KP, TORQUE_LIMITS


def _closed_loop(sim: BatchSim, seconds: float) -> tuple[float, int, bool]:
    """Steps ``sim`` for ``seconds`` of wall time, or until a robot falls: robots are not reset
    here, and a fallen one (walked off its course's end, say) would go on solving the MPC on
    a tumbling torso, QPs no walking robot poses (most end in the condensed backend's
    iteration limit and clarabel). Returns the wall time, the steps and whether one fell."""
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        sim.step(50)
        steps += 50
        if sim.tallies()["fallen"].any():
            return time.perf_counter() - start, steps, True
    return time.perf_counter() - start, steps, False


@dataclass(frozen=True)
class Setting:
    """What one benchmark run measures (the command line's options)."""

    num_envs: int = 16
    seconds: float = 10.0
    level: float = 0.0
    nthread: int = 0
    profile: Profile = DEFAULT_PROFILE
    mpc_backend: str = "condensed"


def measure(setting: Setting, stagger: bool) -> dict[str, Any]:
    """One batch's physics-only and closed-loop rates."""
    num_envs, seconds = setting.num_envs, setting.seconds
    sim = BatchSim(
        num_envs,
        nthread=setting.nthread,
        options=setting.profile.sim_options(),
        stagger=stagger,
        reference="terrain_aware",
        mpc_backend=setting.mpc_backend,
        **setting.profile.controller_kwargs(),
    )
    reset_s = []
    for i in range(num_envs):
        terrain = batch_course(setting.level, 1000 + i)
        start = time.perf_counter()
        sim.reset(i, terrain)
        reset_s.append(time.perf_counter() - start)
    sim.commands[:, 0] = 0.5
    # Warm-up: the first MPC solves build the solvers.
    for _ in range(20):
        sim.step()
    solved_before = [len(sim.controller.solve_times(i)) for i in range(num_envs)]
    wall, steps, fell = _closed_loop(sim, seconds)
    closed = steps * num_envs / wall
    solve_s = np.concatenate(
        [sim.controller.solve_times(i)[solved_before[i] :] for i in range(num_envs)]
    )
    status = sim.controller.status()

    # Physics only: the same robots back at the start of their courses, held standing by a
    # vectorised joint PD (a few µs per batch step, no controller).
    for i in range(num_envs):
        sim.reset(i, sim.terrains[i])
    batch = sim.physics_batch()
    qpos, qvel, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    q_home = np.array(qpos[:, 7:19], copy=True)
    start = time.perf_counter()
    phys_steps = 0
    while time.perf_counter() - start < seconds:
        for _ in range(50):
            tau = STAND_KP * (q_home - qpos[:, 7:19]) - STAND_KD * qvel[:, 6:18]
            ctrl[:] = np.clip(tau, -TORQUE_LIMITS, TORQUE_LIMITS)
            batch.step()
        phys_steps += 50
    physics = phys_steps * num_envs / (time.perf_counter() - start)
    return {
        "physics_only_steps_per_s": physics,
        "closed_loop_steps_per_s": closed,
        "ratio": closed / physics,
        "closed_loop_sim_s_per_wall_s": closed * sim.dt,
        "reset_ms_median": 1e3 * float(np.median(reset_s)),
        "closed_loop_stopped_on_fall": fell,
        "closed_loop_wall_s": wall,
        "mpc_backend": setting.mpc_backend,
        "mpc_solve_us_median": 1e6 * float(np.median(solve_s)) if len(solve_s) else None,
        "mpc_solve_us_p95": 1e6 * float(np.percentile(solve_s, 95)) if len(solve_s) else None,
        "mpc_solves_timed": len(solve_s),
        "mpc_fallbacks": int(np.nansum(status["mpc_fallbacks"])),
        "mpc_backend_fallbacks": int(np.nansum(status["mpc_backend_fallbacks"])),
    }


def measure_env(setting: Setting) -> dict[str, Any]:
    """The full environment's decisions/s with a fixed action (trot)."""
    from envs.gait_env import GaitVecEnv, make_config

    num_envs, seconds = setting.num_envs, setting.seconds
    config = make_config(
        level=setting.level,
        **dataclasses.asdict(setting.profile),
        mpc_backend=setting.mpc_backend,
    )
    env = GaitVecEnv(num_envs, config, nthread=setting.nthread)
    env.reset()
    actions = np.zeros(num_envs, dtype=np.int64)
    env.step(actions)
    decisions = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        env.step(actions)
        decisions += num_envs
    wall = time.perf_counter() - start
    env.close()
    return {
        "decisions_per_s": decisions / wall,
        "env_sim_s_per_wall_s": decisions * env.config.decision_s / wall,
        "mpc_backend": config.mpc_backend,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (``quadgait bench env``)."""
    parser = argparse.ArgumentParser(
        prog="quadgait bench env",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    parser.add_argument("--seconds", type=float, default=10.0, help="wall time per measurement")
    parser.add_argument("--level", type=float, default=0.0, help="course difficulty in [0, 1]")
    parser.add_argument("--nthread", type=int, default=0, help="physics threads (0: all cores)")
    add_profile_arguments(parser)
    parser.add_argument(
        "--stagger",
        choices=("on", "off", "both"),
        default="both",
        help="MPC solves staggered across robots, synchronized, or both measured",
    )
    parser.add_argument(
        "--mpc-backend",
        choices=("clarabel", "condensed"),
        default="condensed",
        help="the MPC's QP solver (envs._core.MPC_BACKENDS): clarabel (sparse, the reference) or "
        "condensed (dense interior point on the condensed QP, clarabel as its fallback)",
    )
    parser.add_argument(
        "--skip-env",
        action="store_true",
        help="measure only physics and the closed loop, not GaitVecEnv",
    )
    args = parser.parse_args(argv)
    profile = profile_from_args(parser, args)
    setting = Setting(
        args.num_envs, args.seconds, args.level, args.nthread, profile, args.mpc_backend
    )
    out: dict[str, Any] = asdict(setting)
    modes = {"on": [True], "off": [False], "both": [False, True]}[args.stagger]
    for stagger in modes:
        key = "staggered" if stagger else "synchronized"
        out[key] = measure(setting, stagger)
    if not args.skip_env:
        out["env"] = measure_env(setting)
    emit_result(out, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
