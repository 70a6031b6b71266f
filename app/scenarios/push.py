"""``push``: horizontal pushes on the torso while trotting at 0.5 m/s and while standing.

Protocol (one trial): settle 1.5 s plus a seeded 0–0.5 s (so pushes land at every gait phase),
push the torso's centre of mass with F newtons for Δt seconds from one of four directions (front
pushes backwards, i.e. the force points along −x; back along +x; left along −y; right along +y),
then 3 s more. The set-point trajectory is the command integrated from the start pose (the
controller tracks it). Success: no fall, and the position error and the attitude error (roll,
pitch, and yaw from the set-point yaw), each averaged over a gait period (0.5 s) to take out the
gait's own sway, are back within 5 cm and 2° and stay there to the end. Recovery time: from the
end of the push until then.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.scenarios.common import centered_mean, run_sweep, settle_time
from envs.executor import rate, spec_from_args
from envs.files import pyplot, save_figure
from envs.sim import NOMINAL_HEIGHT, Sim

DIRECTIONS: dict[str, tuple[float, float]] = {
    "front": (-1.0, 0.0),
    "back": (1.0, 0.0),
    "left": (0.0, -1.0),
    "right": (0.0, 1.0),
}
"""Where the push comes from → the unit force direction (world = heading frame at the start)."""
MODES: dict[str, tuple[str, float]] = {"trot": ("trot", 0.5), "stand": ("stand", 0.0)}
"""Mode → (gait, forward speed [m/s])."""
POSITION_TOL_M = 0.05
ATTITUDE_TOL_DEG = 2.0
SMOOTHING_S = 0.5
RECOVERY_S = 3.0


@dataclass(frozen=True)
class PushTrial:
    """One push."""

    mode: str
    direction: str
    force_n: float
    duration_s: float
    seed: int


def trial(p: PushTrial) -> dict[str, Any]:
    """Runs one push trial; returns its metrics."""
    gait, speed = MODES[p.mode]
    rng = np.random.default_rng([p.seed, 7])
    sim = Sim(None, gait=gait, track_position=True)
    command = (speed, 0.0, 0.0, NOMINAL_HEIGHT)
    t_push = 1.5 + float(rng.uniform(0.0, 0.5))
    fell = sim.run(t_push, command)
    ux, uy = DIRECTIONS[p.direction]
    for _ in range(round(p.duration_s / sim.dt)):
        if fell:
            break
        fell = sim.step(command, (p.force_n * ux, p.force_n * uy, 0.0))
    t_end = t_push + p.duration_s
    if not fell:
        fell = sim.run(RECOVERY_S, command)
    a = sim.log.arrays()
    err = centered_mean(a["t"], errors(a), SMOOTHING_S)
    ok = (err[:, 0] <= POSITION_TOL_M) & (err[:, 1] <= ATTITUDE_TOL_DEG)
    recovery = math.inf if fell else settle_time(a["t"], ok, t_end)
    after = a["t"] >= t_push
    return {
        **asdict(p),
        "impulse_ns": p.force_n * p.duration_s,
        "fell": fell,
        "success": (not fell) and math.isfinite(recovery),
        "recovery_s": recovery,
        "peak_position_error_m": float(errors(a)[after, 0].max()) if after.any() else math.nan,
        "peak_attitude_error_deg": float(errors(a)[after, 1].max()) if after.any() else math.nan,
        "max_torque_ratio": float(sim.controller.stats()["max_torque_ratio"]),
        "mpc_fallbacks": int(sim.controller.stats()["mpc_fallbacks"]),
    }


def errors(a: dict[str, Any]) -> Any:
    """(N, 2): CoM distance from the set-point [m], largest attitude error [deg]."""
    pos = np.hypot(a["com"][:, 0] - a["setpoint"][:, 0], a["com"][:, 1] - a["setpoint"][:, 1])
    yaw_err = np.angle(np.exp(1j * (a["euler"][:, 2] - a["setpoint"][:, 2])))
    att = np.degrees(np.max(np.abs(np.column_stack((a["euler"][:, :2], yaw_err))), axis=1))
    return np.column_stack((pos, att))


def grid(args: argparse.Namespace) -> list[PushTrial]:
    """Every trial of the sweep the options ask for."""
    return [
        PushTrial(mode, direction, float(force), float(duration), seed)
        for mode in args.modes
        for direction in args.directions
        for force in args.forces
        for duration in args.durations
        for seed in range(args.seeds)
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario's options."""
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    parser.add_argument(
        "--directions", nargs="+", choices=list(DIRECTIONS), default=list(DIRECTIONS)
    )
    parser.add_argument(
        "--forces",
        nargs="+",
        type=float,
        default=[50.0 * k for k in range(1, 9)],
        help="push magnitudes [N] (default 50 … 400 in 50 N steps)",
    )
    parser.add_argument(
        "--durations", nargs="+", type=float, default=[0.1, 0.2], help="push durations [s]"
    )
    parser.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Success rates per cell, the paper's 150 N / 0.1 s check, the largest impulse recovered
    in ≥ 90 % of trials per mode."""
    cells: dict[str, dict[str, Any]] = {}
    for t in trials:
        key = f"{t['mode']}/{t['direction']}/{t['force_n']:g}N/{t['duration_s']:g}s"
        cells.setdefault(key, {"trials": []})["trials"].append(t)
    table = []
    for key, cell in cells.items():
        ts = cell["trials"]
        rec = [t["recovery_s"] for t in ts if t["success"]]
        table.append(
            {
                "cell": key,
                "mode": ts[0]["mode"],
                "direction": ts[0]["direction"],
                "force_n": ts[0]["force_n"],
                "duration_s": ts[0]["duration_s"],
                "impulse_ns": ts[0]["impulse_ns"],
                "trials": len(ts),
                "success_rate": rate([t["success"] for t in ts]),
                "fall_rate": rate([t["fell"] for t in ts]),
                "recovery_s_median": float(np.median(rec)) if rec else math.nan,
            }
        )
    summary: dict[str, Any] = {"cells": table}
    for mode in sorted({t["mode"] for t in trials}):
        ours = [t for t in trials if t["mode"] == mode]
        paper = [t for t in ours if t["force_n"] == 150.0 and t["duration_s"] == 0.1]
        by_dir = {
            d: rate([t["success"] and t["recovery_s"] <= 1.5 for t in paper if t["direction"] == d])
            for d in sorted({t["direction"] for t in paper})
        }
        impulses = sorted({t["impulse_ns"] for t in ours})
        recovered = [
            i for i in impulses if rate([t["success"] for t in ours if t["impulse_ns"] == i]) >= 0.9
        ]
        summary[mode] = {
            "paper_150N_0.1s_recovered_within_1.5s_by_direction": by_dir,
            "paper_150N_0.1s_target_met": bool(by_dir) and min(by_dir.values()) >= 0.95,
            "largest_impulse_recovered_90pct_ns": max(recovered) if recovered else 0.0,
        }
    return summary


def plot(trials: list[dict[str, Any]], out: Path) -> list[Path]:
    """``success_vs_force.png``: success rate against F per direction (one panel per mode and
    Δt); ``pose_vs_force.png``: the torso pose during a front push on the trot for increasing F
    (the paper's Fig. 6)."""
    plt = pyplot()
    paths = []
    modes = sorted({t["mode"] for t in trials})
    durations = sorted({t["duration_s"] for t in trials})
    fig, axes = plt.subplots(
        len(modes),
        len(durations),
        figsize=(5 * len(durations), 3.4 * len(modes)),
        squeeze=False,
        sharey=True,
    )
    for i, mode in enumerate(modes):
        for j, dur in enumerate(durations):
            ax = axes[i][j]
            for d in DIRECTIONS:
                sel = [
                    t
                    for t in trials
                    if t["mode"] == mode and t["duration_s"] == dur and t["direction"] == d
                ]
                forces = sorted({t["force_n"] for t in sel})
                if not forces:
                    continue
                ax.plot(
                    forces,
                    [rate([t["success"] for t in sel if t["force_n"] == f]) for f in forces],
                    "o-",
                    label=d,
                )
            ax.axvline(150.0, color="grey", ls=":", lw=1)
            ax.set_title(f"{mode}, Δt = {dur:g} s")
            ax.set_xlabel("push force F [N]")
            ax.set_ylabel("success rate")
            ax.set_ylim(-0.05, 1.05)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    paths.append(save_figure(fig, out / "success_vs_force.png"))
    return [*paths, pose_plot(sorted({t["force_n"] for t in trials}), out)]


def pose_plot(forces: list[float], out: Path, mode: str = "trot") -> Path:
    """Torso position error, height and attitude against time for pushes of increasing F."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.4))
    gait, speed = MODES[mode]
    cmap = plt.get_cmap("viridis")
    for k, force in enumerate(forces):
        sim = Sim(None, gait=gait, track_position=True)
        command = (speed, 0.0, 0.0, NOMINAL_HEIGHT)
        fell = sim.run(1.5, command)
        for _ in range(round(0.1 / sim.dt)):
            fell = fell or sim.step(command, (-force, 0.0, 0.0))
        if not fell:
            sim.run(3.0, command)
        a = sim.log.arrays()
        color = cmap(k / max(1, len(forces) - 1))
        label = f"{force:g} N" + (" (fell)" if sim.fell else "")
        axes[0].plot(a["t"], a["com"][:, 0] - a["setpoint"][:, 0], color=color, label=label)
        axes[1].plot(a["t"], a["com"][:, 1] - a["setpoint"][:, 1], color=color)
        axes[2].plot(a["t"], a["qpos"][:, 2], color=color)
        axes[3].plot(a["t"], np.degrees(a["euler"][:, 1]), color=color)
    for ax, label in zip(
        axes, ["x − x_set [m]", "y − y_set [m]", "z [m]", "pitch [°]"], strict=True
    ):
        ax.axvspan(1.5, 1.6, color="red", alpha=0.15)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"Front push of 0.1 s at t = 1.5 s while {mode}ting at {speed:g} m/s"
        if mode == "trot"
        else "Front push of 0.1 s while standing"
    )
    return save_figure(fig, out / "pose_vs_force.png")


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs the sweep; writes ``metrics.json`` and the plots into ``args.out``."""
    return run_sweep(
        "push", trial, grid(args), summarize, plot, Path(args.out), spec_from_args(args)
    )
