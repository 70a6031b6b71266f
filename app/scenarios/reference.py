"""``reference``: the paper's torso reference models (constant, ramp, sine; its Fig. 5) and ours
(terrain height, terrain-aware) on sine-uneven ground with the MPC at 20 Hz.

Protocol (one trial): the ``sine`` preset course (6 m of sine-uneven ground, 6 cm amplitude,
1.5 m wavelength, after a 1 m run-up), trot at 0.5 m/s on the set-point trajectory (the
controller tracks it) for 14 s with the MPC at 20 Hz. The sine model gets the sine fitted to the
course's centre line (amplitude, phase at the known wavelength). Reported per model: whether it
fell, the RMS and peak of the torso height error against the standing height above the ground
under the torso, the RMS position error against the set-point, and the final |y| and |yaw|.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.scenarios.common import run_sweep
from envs.executor import spec_from_args
from envs.files import pyplot, save_figure
from envs.scene import make_terrain
from envs.sim import NOMINAL_HEIGHT, Sim
from envs.terrain import Terrain

MODELS = ("constant", "ramp", "sine", "terrain_height", "terrain_aware")
WAVELENGTH_M = 1.5
SPEED = 0.5
DURATION_S = 14.0
MPC_HZ = 20.0


@dataclass(frozen=True)
class ReferenceTrial:
    """One run with one reference model."""

    model: str
    seed: int
    duration_s: float = DURATION_S


def fitted_sine(ground: Terrain) -> tuple[float, float, float]:
    """(amplitude, wavelength, phase) of the sine along x best fitting the centre line over the
    sine segment (its faded ends left out)."""
    span = next(s for s in ground.spans if s.kind == "sine")
    x = np.linspace(span.x_start + WAVELENGTH_M / 2, span.x_end - WAVELENGTH_M / 2, 2000)
    h = ground.height(np.column_stack((x, np.zeros_like(x))), outside="clamp")
    k = 2 * math.pi / WAVELENGTH_M
    basis = np.column_stack((np.sin(k * x), np.cos(k * x), np.ones_like(x)))
    (a, b, _), *_ = np.linalg.lstsq(basis, h, rcond=None)
    # a sin + b cos = A sin(kx + φ) with A = hypot(a, b), φ = atan2(b, a).
    return float(math.hypot(a, b)), WAVELENGTH_M, float(math.atan2(b, a))


def trial(p: ReferenceTrial) -> dict[str, Any]:
    """Runs one trial; returns its metrics and a trace for the figure."""
    ground = make_terrain("sine", seed=p.seed)
    sine = fitted_sine(ground)
    sim = Sim(
        ground,
        gait="trot",
        mpc_hz=MPC_HZ,
        reference=p.model,
        reference_sine=sine,
        track_position=True,
    )
    fell = sim.run(p.duration_s, (SPEED, 0.0, 0.0, NOMINAL_HEIGHT))
    a = sim.log.arrays()
    floor = ground.height(a["qpos"][:, :2], outside="clamp")
    z_err = a["qpos"][:, 2] - floor - NOMINAL_HEIGHT
    pos_err = np.hypot(a["com"][:, 0] - a["setpoint"][:, 0], a["com"][:, 1] - a["setpoint"][:, 1])
    settled = a["t"] >= 1.5
    return {
        **asdict(p),
        "sine_fit": sine,
        "fell": fell,
        "height_error_rms_m": float(np.sqrt(np.mean(z_err[settled] ** 2))),
        "height_error_peak_m": float(np.abs(z_err[settled]).max()),
        "position_error_rms_m": float(np.sqrt(np.mean(pos_err[settled] ** 2))),
        "final_abs_y_m": float(abs(a["com"][-1, 1])),
        "final_abs_yaw_deg": float(abs(np.degrees(a["euler"][-1, 2]))),
        "mpc_fallbacks": int(sim.controller.stats()["mpc_fallbacks"]),
        "trace": {
            "t": a["t"][::4].round(3).tolist(),
            "x_err": (a["com"][::4, 0] - a["setpoint"][::4, 0]).round(4).tolist(),
            "y": a["com"][::4, 1].round(4).tolist(),
            "z_err": z_err[::4].round(4).tolist(),
            "yaw_deg": np.degrees(a["euler"][::4, 2]).round(3).tolist(),
        },
    }


def grid(args: argparse.Namespace) -> list[ReferenceTrial]:
    """Every model at every seed."""
    return [
        ReferenceTrial(m, seed, args.duration) for m in args.models for seed in range(args.seeds)
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario's options."""
    parser.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    parser.add_argument("--seeds", type=int, default=3, help="course seeds (default 3)")
    parser.add_argument("--duration", type=float, default=DURATION_S, help="seconds per run")


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per model: falls and the medians of the errors over seeds."""
    per_model = []
    for m in MODELS:
        ts = [t for t in trials if t["model"] == m]
        if not ts:
            continue
        row: dict[str, Any] = {"model": m, "trials": len(ts), "falls": sum(t["fell"] for t in ts)}
        for key in (
            "height_error_rms_m",
            "height_error_peak_m",
            "position_error_rms_m",
            "final_abs_y_m",
            "final_abs_yaw_deg",
        ):
            row[key] = float(np.median([t[key] for t in ts]))
        per_model.append(row)
    return {"per_model": per_model}


def plot(trials: list[dict[str, Any]], out: Path) -> list[Path]:
    """``torso_vs_time.png``: x − x_set, y, z − z_set and yaw against time per model, seed 0
    (the paper's Fig. 5)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for k, m in enumerate(MODELS):
        sel = [t for t in trials if t["model"] == m]
        if not sel:
            continue
        tr = min(sel, key=lambda t: t["seed"])["trace"]
        for ax, key in zip(axes, ["x_err", "y", "z_err", "yaw_deg"], strict=True):
            ax.plot(tr["t"], tr[key], lw=1.0, color=f"C{k}", label=m)
    for ax, label in zip(
        axes, ["x − x_set [m]", "y [m]", "z − (ground + h) [m]", "yaw [°]"], strict=True
    ):
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "Trot at 0.5 m/s over sine-uneven ground, MPC at 20 Hz: torso against its set-point"
    )
    return [save_figure(fig, out / "torso_vs_time.png")]


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs the sweep; writes ``metrics.json`` and the plots into ``args.out``."""
    return run_sweep(
        "reference", trial, grid(args), summarize, plot, Path(args.out), spec_from_args(args)
    )
