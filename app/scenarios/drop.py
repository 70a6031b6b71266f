"""``drop``: released in the air, land in landing mode and stand.

Protocol (one trial): the robot in its standing pose is placed with its lowest foot H above flat
ground (H from 20 to 120 cm), level or tilted ±15° in roll or pitch (plus a seeded jitter of up
to 2° on each angle and up to 0.1 m/s of horizontal velocity), and released with the controller
in landing mode: every leg held ready under its hip, each a stance leg (MPC forces, extra joint
damping) from its touchdown. Success: no fall (torso or knee on the ground, or tipped past 60°)
and, 3 s after release, standing: torso within 5 cm of the standing height and within 5° of
level. Peak torque ratio: the largest requested |τ| / limit over the trial; peak impact: the
largest total vertical ground reaction force over the body weight.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from app.scenarios.common import run_sweep
from envs import LEG_NAMES
from envs.executor import rate, spec_from_args
from envs.files import pyplot, save_figure
from envs.sim import NOMINAL_HEIGHT, Sim, quat_from_euler

ORIENTATIONS: dict[str, tuple[float, float]] = {
    "level": (0.0, 0.0),
    "roll+15": (15.0, 0.0),
    "roll-15": (-15.0, 0.0),
    "pitch+15": (0.0, 15.0),
    "pitch-15": (0.0, -15.0),
}
"""Name → (roll, pitch) at release [deg]."""
SETTLE_S = 3.0


@dataclass(frozen=True)
class DropTrial:
    """One drop."""

    height_m: float
    orientation: str
    seed: int
    landing: bool = True


def trial(p: DropTrial) -> dict[str, Any]:
    """Runs one drop; returns its metrics."""
    rng = np.random.default_rng([p.seed, 11])
    roll, pitch = ORIENTATIONS[p.orientation]
    roll += float(rng.uniform(-2.0, 2.0))
    pitch += float(rng.uniform(-2.0, 2.0))
    sim = Sim(None, gait="stand")
    data = sim.data
    data.qpos[3:7] = quat_from_euler(math.radians(roll), math.radians(pitch), 0.0)
    mujoco.mj_forward(sim.model, data)
    radius = float(sim.model.geom(f"{LEG_NAMES[0]}_foot").size[0])
    lowest = min(float(data.geom(f"{leg}_foot").xpos[2]) for leg in LEG_NAMES) - radius
    data.qpos[2] += p.height_m - lowest
    data.qvel[:2] = rng.uniform(-0.1, 0.1, size=2)
    mujoco.mj_forward(sim.model, data)
    if p.landing:
        sim.controller.start_landing()
    command = (0.0, 0.0, 0.0, NOMINAL_HEIGHT)
    fell = sim.run(SETTLE_S, command)
    a = sim.log.arrays()
    tilt = float(np.degrees(np.abs(a["euler"][-1, :2]).max()))
    height_err = abs(float(a["qpos"][-1, 2]) - NOMINAL_HEIGHT)
    standing = (not fell) and height_err <= 0.05 and tilt <= 5.0
    return {
        **asdict(p),
        "release_roll_deg": roll,
        "release_pitch_deg": pitch,
        "fell": fell,
        "success": standing,
        "final_height_error_m": height_err,
        "final_tilt_deg": tilt,
        "lowest_torso_m": float(a["qpos"][:, 2].min()),
        "peak_torque_ratio": float(sim.controller.stats()["max_torque_ratio"]),
        "peak_impact_body_weights": sim.peak_contact_force / sim.weight,
        "mpc_fallbacks": int(sim.controller.stats()["mpc_fallbacks"]),
    }


def grid(args: argparse.Namespace) -> list[DropTrial]:
    """Every trial of the sweep the options ask for."""
    return [
        DropTrial(round(float(h), 3), o, seed)
        for h in args.heights
        for o in args.orientations
        for seed in range(args.seeds)
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario's options."""
    parser.add_argument(
        "--heights",
        nargs="+",
        type=float,
        default=[0.1 * k for k in range(2, 13)],
        help="release heights, lowest foot to ground [m] (default 0.2 … 1.2)",
    )
    parser.add_argument(
        "--orientations", nargs="+", choices=list(ORIENTATIONS), default=list(ORIENTATIONS)
    )
    parser.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Success rate, peak torque ratio and impact per height (all orientations) and per cell."""
    heights = sorted({t["height_m"] for t in trials})
    per_height = []
    for h in heights:
        ts = [t for t in trials if t["height_m"] == h]
        per_height.append(
            {
                "height_m": h,
                "trials": len(ts),
                "success_rate": rate([t["success"] for t in ts]),
                "success_rate_level": rate(
                    [t["success"] for t in ts if t["orientation"] == "level"]
                ),
                "peak_torque_ratio_median": float(np.median([t["peak_torque_ratio"] for t in ts])),
                "peak_impact_body_weights_median": float(
                    np.median([t["peak_impact_body_weights"] for t in ts])
                ),
            }
        )
    survived = [c["height_m"] for c in per_height if c["success_rate"] >= 0.9]
    at_100 = [c for c in per_height if abs(c["height_m"] - 1.0) < 1e-9]
    return {
        "per_height": per_height,
        "highest_survived_90pct_m": max(survived) if survived else 0.0,
        "target_100cm_90pct_met": bool(at_100) and at_100[0]["success_rate"] >= 0.9,
    }


def plot(trials: list[dict[str, Any]], out: Path) -> list[Path]:
    """``success_vs_height.png``: success rate, peak torque ratio and peak impact vs height."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.6))
    heights = sorted({t["height_m"] for t in trials})
    for o in ORIENTATIONS:
        sel = [t for t in trials if t["orientation"] == o]
        if not sel:
            continue
        hs = [h for h in heights if any(t["height_m"] == h for t in sel)]
        axes[0].plot(
            [100 * h for h in hs],
            [rate([t["success"] for t in sel if t["height_m"] == h]) for h in hs],
            "o-",
            label=o,
        )
        axes[1].plot(
            [100 * h for h in hs],
            [np.median([t["peak_torque_ratio"] for t in sel if t["height_m"] == h]) for h in hs],
            "o-",
            label=o,
        )
        axes[2].plot(
            [100 * h for h in hs],
            [
                np.median([t["peak_impact_body_weights"] for t in sel if t["height_m"] == h])
                for h in hs
            ],
            "o-",
            label=o,
        )
    for ax, label in zip(
        axes,
        ["success rate", "peak |τ| / limit (median)", "peak impact [body weights] (median)"],
        strict=True,
    ):
        ax.axvline(80, color="grey", ls=":", lw=1)
        ax.set_xlabel("release height, feet to ground [cm]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=8)
    return [save_figure(fig, out / "success_vs_height.png")]


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs the sweep; writes ``metrics.json`` and the plots into ``args.out``."""
    return run_sweep(
        "drop", trial, grid(args), summarize, plot, Path(args.out), spec_from_args(args)
    )
