"""``quadgait run``: one robot, one gait, one velocity command, on a terrain; writes metrics and
plots (and optionally a video) of the run.
"""

from __future__ import annotations

import math
from contextlib import ExitStack
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from envs import LEG_NAMES
from envs.controller import GAIT_SPEEDS, make_controller
from envs.controller_defaults import DEFAULT_FOOTHOLD_SEARCH_M, DEFAULT_FRICTION_FACES
from envs.errors import ConfigError
from envs.files import savefig_atomic
from envs.gait_env import GaitEnvConfig, make_config
from envs.provenance import write_result
from envs.robot_model import (
    DEFAULT_OPTIONS,
    FALL_GEOM_NAMES,
    MassModel,
    build_model,
    sensor_slices,
)
from envs.scene import make_terrain, place_robot
from envs.sim import NOMINAL_HEIGHT, fallen
from envs.sim import euler as euler_angles

VIDEO_FPS = 25.0
"""Frame rate of ``run.mp4`` (real time)."""


@dataclass(frozen=True)
class RunSpec:
    """One scripted run (every field is a ``quadgait run`` option)."""

    gait: str = "trot"
    """Gait name: stand, walk, trot, pace, bound, pronk, gallop."""
    speed: float = 0.5
    """Forward velocity command [m/s]."""
    lateral: float = 0.0
    """Lateral velocity command [m/s] (+ left)."""
    yaw_rate: float = 0.0
    """Yaw-rate command [rad/s]."""
    terrain: str = "flat"
    """Terrain preset (or segment kind with ``difficulty``)."""
    difficulty: float | None = None
    """Difficulty in [0, 1] for a segment-kind terrain."""
    duration: float = 10.0
    """Simulated time [s]."""
    seed: int = 0
    """Terrain seed."""
    mpc_hz: float = 30.0
    """MPC rate [Hz]."""
    horizon: int = 10
    """MPC horizon [steps]."""
    video: bool = False
    """Also write an MP4 rendered offscreen."""
    mass_model: MassModel = "published"
    """Robot mass model: published (32.5 kg) or urdf (50.34 kg)."""
    reference: str = "terrain_height"
    """Torso reference model (``envs.controller.REFERENCE_MODELS``)."""
    friction_faces: int = DEFAULT_FRICTION_FACES
    """Faces of the MPC's friction pyramid (4: square, 8: octagon)."""
    foothold_search: float = DEFAULT_FOOTHOLD_SEARCH_M
    """Radius of the foothold search [m] (0: off)."""
    swing_feedforward: bool = True
    """The swing feed-forward (``make_controller``)."""
    reach_for_ground: bool = True
    """The late-touchdown reach (``make_controller``)."""
    selector: str | None = None
    """An exported policy (``NAME.safetensors``) run inside the Rust controller: it chooses the
    gait every decision period and each gait runs at its nominal speed (``gait`` and ``speed``
    are then ignored), with the controller, physics and rates of the policy's family and
    profile (:func:`policy_setup`)."""

    def __post_init__(self) -> None:
        if not (0.0 < self.duration <= 600.0):
            raise ConfigError(f"duration must be in (0, 600] s, got {self.duration}")


def policy_setup(path: Path) -> tuple[Any, GaitEnvConfig]:
    """The exported policy at ``path`` (checked in Rust) and the environment configuration it
    was trained under (its family's controller and reward, its profile's rates)."""
    from policies.loader import load_rust_policy

    policy = load_rust_policy(path)
    meta = policy.meta
    family = meta.get("family")
    config = make_config(
        meta.get("profile", "default"),
        family=None if family in (None, "None") else family,
        gaits=policy.gaits,
        start_gait=policy.start_gait,
        observation_version=policy.layout_version,
    )
    policy.check(config)
    return policy, config


def run(spec: RunSpec, out: Path) -> dict[str, Any]:
    """Simulates ``spec`` and writes ``out/metrics.json``, ``out/pose.png``, ``out/forces.png``,
    ``out/gait.png`` (and ``out/run.mp4`` with ``spec.video``). Returns the metrics."""
    out.mkdir(parents=True, exist_ok=True)
    # Flat ground is an unbounded plane: a run at speed never walks off its end, and a plane
    # costs half a heightfield per step.
    flat = spec.terrain == "flat" and spec.difficulty is None
    ground = (
        None if flat else make_terrain(spec.terrain, seed=spec.seed, difficulty=spec.difficulty)
    )
    controller_kwargs: dict[str, Any] = {
        "gait": spec.gait,
        "mpc_hz": spec.mpc_hz,
        "horizon": spec.horizon,
        "reference": spec.reference,
        "friction_faces": spec.friction_faces,
        "foothold_search": spec.foothold_search,
        "swing_feedforward": spec.swing_feedforward,
        "reach_for_ground": spec.reach_for_ground,
    }
    options = DEFAULT_OPTIONS
    policy_config = None
    if spec.selector is not None:
        _, policy_config = policy_setup(Path(spec.selector))
        options = policy_config.sim_options()
        controller_kwargs = {**policy_config.controller_kwargs(), "gait": policy_config.start_gait}
    model = build_model(ground, mass_model=spec.mass_model, options=options)
    data = mujoco.MjData(model)
    place_robot(model, data, ground)
    controller = make_controller(model, ground, **controller_kwargs)
    if spec.selector is not None and policy_config is not None:
        controller.set_policy(
            spec.selector,
            list(policy_config.strip),
            policy_config.decision_s,
            [GAIT_SPEEDS[g] for g in policy_config.gaits],
        )
    sensors = sensor_slices(model)
    fall_geoms = {model.geom(name).id for name in FALL_GEOM_NAMES}
    dt = float(model.opt.timestep)
    steps = round(spec.duration / dt)
    log_every = 5
    command = (spec.speed, spec.lateral, spec.yaw_rate, NOMINAL_HEIGHT)
    t_log, qpos_log, qvel_log, force_cmd, force_meas, contact_plan, contact_meas = (
        [],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    gait_log: list[str] = []
    frames: list[NDArray[np.uint8]] = []
    frame_every = round(1 / (VIDEO_FPS * dt))
    fell = False
    reached_end = False
    # A course ends: stop a metre before its last edge (beyond it there is no ground).
    x_end = math.inf if ground is None else ground.x_max - 1.0
    with ExitStack() as stack:
        renderer = None
        if spec.video:
            from envs.render import offscreen

            renderer = stack.enter_context(offscreen(model, 640, 360, shadows=False))
        for step in tqdm(
            range(steps),
            desc=f"{spec.gait} {spec.speed:g} m/s"
            if spec.selector is None
            else f"policy {Path(spec.selector).stem}",
            unit="step",
            mininterval=1.0,
        ):
            data.ctrl[:] = controller.step(data.qpos, data.qvel, command)
            mujoco.mj_step(model, data)
            if step % log_every == 0:
                last = controller.last_output()
                t_log.append(data.time)
                qpos_log.append(data.qpos.copy())
                qvel_log.append(data.qvel.copy())
                force_cmd.append(np.asarray(last["forces"]).copy())
                contact_plan.append(list(last["contact"]))
                meas = [data.sensordata[sensors[f"{leg}_foot_force"]] for leg in LEG_NAMES]
                force_meas.append([-m[1:4] for m in meas])  # sensor: foot on ground
                contact_meas.append([m[0] > 0 for m in meas])
                gait_log.append(controller.gait)
            if renderer is not None and step % frame_every == 0:
                frames.append(renderer.rgb(data))
            if fallen(model, data, fall_geoms):
                fell = True
                break
            if data.qpos[0] >= x_end:
                reached_end = True
                break
    t = np.array(t_log)
    qpos = np.array(qpos_log)
    qvel = np.array(qvel_log)
    metrics = _metrics(spec, controller.stats(), t, qpos, qvel, fell, data.time)
    metrics["reached_end"] = reached_end
    if spec.selector is not None:
        gaits = np.array(gait_log)
        metrics["selector"] = {
            "policy": spec.selector,
            "decisions": controller.decisions,
            "gait_switches": int(np.sum(gaits[1:] != gaits[:-1])) if len(gaits) > 1 else 0,
            "time_share": {g: float(np.mean(gaits == g)) for g in sorted(set(gait_log))},
            "x_reached_m": float(qpos[-1, 0]) if len(qpos) else 0.0,
        }
    write_result(out / "metrics.json", metrics)
    _plots(
        out,
        t,
        qpos,
        np.array(force_cmd),
        np.array(force_meas),
        np.array(contact_plan),
        np.array(contact_meas),
    )
    if frames:
        from envs.render import write_mp4

        write_mp4(out / "run.mp4", frames, VIDEO_FPS)
    return metrics


def _metrics(
    spec: RunSpec,
    stats: dict[str, Any],
    t: NDArray[np.float64],
    qpos: NDArray[np.float64],
    qvel: NDArray[np.float64],
    fell: bool,
    sim_time: float,
) -> dict[str, Any]:
    euler = euler_angles(qpos[:, 3:7])
    xy = qpos[:, :2]
    distance = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0
    # Speed error after the 1 s command ramp, in the heading frame.
    yaw = euler[:, 2]
    v_fwd = np.cos(yaw) * qvel[:, 0] + np.sin(yaw) * qvel[:, 1]
    v_lat = -np.sin(yaw) * qvel[:, 0] + np.cos(yaw) * qvel[:, 1]
    settle = t >= min(1.5, 0.5 * sim_time)
    err = np.hypot(v_fwd - spec.speed, v_lat - spec.lateral)[settle]
    # Mean speed in the heading frame once the command ramp is over: on a turn it is the speed
    # along the arc, not the chord.
    mean_speed = (
        float(np.hypot(v_fwd[settle].mean(), v_lat[settle].mean())) if settle.any() else 0.0
    )
    yaw_rate = np.gradient(np.unwrap(yaw), t) if len(t) > 2 else np.zeros_like(t)
    solve_us = np.asarray(stats["solve_times_s"]) * 1e6
    return {
        "spec": asdict(spec),
        "fell": fell,
        "duration_s": float(sim_time),
        "distance_m": distance,
        "mean_speed_mps": mean_speed,
        "mean_yaw_rate_radps": float(yaw_rate[settle].mean()) if settle.any() else 0.0,
        "speed_error_rms_mps": float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
        "max_abs_roll_deg": float(np.degrees(np.abs(euler[:, 0]).max())),
        "max_abs_pitch_deg": float(np.degrees(np.abs(euler[:, 1]).max())),
        "mpc_solves": int(stats["mpc_solves"]),
        "mpc_fallbacks": int(stats["mpc_fallbacks"]),
        "mpc_solve_us_median": float(np.median(solve_us)) if solve_us.size else float("nan"),
        "mpc_solve_us_p95": float(np.percentile(solve_us, 95)) if solve_us.size else float("nan"),
        "mpc_iterations_mean": (
            float(np.mean(stats["solve_iterations"])) if solve_us.size else float("nan")
        ),
        "mpc_solver_builds": int(stats["mpc_solver_builds"]),
        "max_torque_ratio": float(stats["max_torque_ratio"]),
    }


def _plots(
    out: Path,
    t: NDArray[np.float64],
    qpos: NDArray[np.float64],
    force_cmd: NDArray[np.float64],
    force_meas: NDArray[np.float64],
    contact_plan: NDArray[np.bool_],
    contact_meas: NDArray[np.bool_],
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    euler = np.degrees(euler_angles(qpos[:, 3:7]))
    fig, axes = plt.subplots(2, 3, figsize=(12, 5.5), dpi=100, sharex=True)
    for ax, y, label in zip(
        axes.flat,
        [qpos[:, 0], qpos[:, 1], qpos[:, 2], euler[:, 0], euler[:, 1], euler[:, 2]],
        ["x [m]", "y [m]", "z [m]", "roll [°]", "pitch [°]", "yaw [°]"],
        strict=True,
    ):
        ax.plot(t, y, lw=1.2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Torso pose")
    fig.tight_layout()
    savefig_atomic(fig, out / "pose.png")
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(10, 7), dpi=100, sharex=True)
    for i, (ax, leg) in enumerate(zip(axes, LEG_NAMES, strict=True)):
        ax.plot(t, force_cmd[:, i, 2], lw=1.0, label="MPC f_z")
        ax.plot(t, force_meas[:, i, 2], lw=0.8, alpha=0.7, label="measured f_z")
        ax.set_ylabel(f"{leg} [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle("Vertical ground reaction forces")
    fig.tight_layout()
    savefig_atomic(fig, out / "forces.png")
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 2.8), dpi=100)
    for i in range(len(LEG_NAMES)):
        row = 3 - i
        ax.fill_between(
            t,
            row - 0.4,
            row + 0.0,
            where=contact_plan[:, i],
            step="post",
            color="C0",
            label="planned stance" if i == 0 else None,
        )
        ax.fill_between(
            t,
            row + 0.0,
            row + 0.4,
            where=contact_meas[:, i],
            step="post",
            color="C2",
            label="measured contact" if i == 0 else None,
        )
    ax.set_yticks([3, 2, 1, 0], list(LEG_NAMES))
    ax.set_xlabel("time [s]")
    ax.set_title("Gait diagram")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    fig.tight_layout()
    savefig_atomic(fig, out / "gait.png")
    plt.close(fig)
