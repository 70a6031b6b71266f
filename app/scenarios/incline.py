"""``incline``: trot up and down inclined uneven terrain, with and without the terrain-aware
reference.

Protocol (one trial): 2 m flat, 4 m of incline at ±slope with 2 cm seeded roughness, 2 m flat.
Trot at 0.5 m/s, steered back to the course's centre line (``--no-steer``: straight ahead), for
up to 30 s with the MPC friction coefficient 0.7 (the simulated feet have 0.8; 30° needs
tan 30° = 0.58). ``terrain_aware``: the reference height follows the terrain
under each reference point and the body's pitch and roll follow the plane under the hips;
``terrain_height``: the same height, level attitude. Both put each foot's friction cone along
the terrain normal under it. ``terrain_aware`` also searches each foothold on the terrain map
(``--foothold-search``, radius 0.08 m: the flattest, edge-free spot near the heuristic's
foothold, ``foothold_search.rs``). Success: no fall and the CoM reaches 0.5 m past the incline's
end. The MPC uses the octagonal friction pyramid inscribed in the cone (``--friction-faces 8``;
the square one's corners reach √2 μ, more friction than the ground gives, and at 30° its plans
slip: 0 of 20 climbs). ``--trot-duty``, ``--mu`` (the MPC's friction coefficient) and
``--foot-friction`` (the simulated feet's) vary the protocol for the 30° studies in the README.
``--map perceived`` plans on a map fused from a simulated height scan (``envs.height_scan``;
``--map-noise``, ``--map-dropout``, ``--map-drift``) instead of on the course itself;
``--with-exact`` runs the same trials on the exact map too, for a paired comparison.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.scenarios.common import STEER_EVERY, run_sweep, steer_yaw_rate
from envs.controller_options import add_ablation_arguments, add_terrain_controller_arguments
from envs.executor import rate, spec_from_args
from envs.files import pyplot, save_figure
from envs.height_scan import map_scan
from envs.robot_model import SimOptions
from envs.sim import NOMINAL_HEIGHT, Sim
from envs.terrain import Course, FlatSegment, InclineSegment, Terrain

REFERENCES = ("terrain_aware", "terrain_height")
SPEED = 0.5
TIME_LIMIT_S = 30.0
MU = 0.7
"""The MPC's friction coefficient."""
FOOT_FRICTION = 0.8
"""The simulated feet's sliding friction (``SimOptions.foot_friction``'s default)."""
TROT_DUTY = 0.6
"""The trot's duty factor (the gait table's)."""
FOOTHOLD_SEARCH = 0.08
"""Radius of the ``terrain_aware`` reference's foothold search [m]."""


@dataclass(frozen=True)
class InclineTrial:
    """One run over the incline."""

    slope_deg: float
    reference: str
    seed: int
    friction_faces: int = 8
    trot_duty: float = TROT_DUTY
    mu: float = MU
    foot_friction: float = FOOT_FRICTION
    foothold_search: float = FOOTHOLD_SEARCH
    """Radius of the foothold search [m]; it applies to the ``terrain_aware`` reference only."""
    swing_feedforward: bool = True
    reach_for_ground: bool = True
    map: str = "exact"
    """What the controller plans on: ``exact`` (the course) or ``perceived`` (a height scan's
    map, :mod:`envs.height_scan`, scan noise seeded by the trial's seed)."""
    map_noise: float = 0.02
    map_dropout: float = 0.01
    map_drift: float = 0.0
    steer: bool = True
    """Steer back to the course's centre line (``steer_yaw_rate``, as the benchmark and the
    robustness scenario do); without it a straight command drifts sideways, and on the 4 m
    wide course 3 of the 4 losses of the 30° perceived-map study were at its side edge."""


def course(slope_deg: float, seed: int) -> Terrain:
    """2 m flat, 4 m incline (negative: downhill), 2 m flat."""
    return Course(
        (
            FlatSegment(2.0),
            InclineSegment(length=4.0, slope_deg=slope_deg, roughness=0.02),
            FlatSegment(2.0),
        ),
        seed=seed,
        run_up=0.0,
        name=f"incline_{slope_deg:g}deg",
    ).build()


def trial(p: InclineTrial) -> dict[str, Any]:
    """Runs one trial; returns its metrics."""
    defaults = SimOptions()
    options = SimOptions(foot_friction=(p.foot_friction, *defaults.foot_friction[1:]))
    sim = Sim(
        course(p.slope_deg, p.seed),
        gait="trot",
        reference=p.reference,
        mu=p.mu,
        friction_faces=p.friction_faces,
        trot_duty=p.trot_duty,
        foothold_search=p.foothold_search if p.reference == "terrain_aware" else 0.0,
        swing_feedforward=p.swing_feedforward,
        reach_for_ground=p.reach_for_ground,
        options=options,
        map=p.map,
        scan=map_scan(p.map, p.map_noise, p.map_dropout, p.map_drift),
        scan_seed=p.seed,
    )
    goal_x = 6.5
    fell = reached = False
    command = (SPEED, 0.0, 0.0, NOMINAL_HEIGHT)
    for step in range(round(TIME_LIMIT_S / sim.dt)):
        if p.steer and step % STEER_EVERY == 0:
            command = (SPEED, 0.0, steer_yaw_rate(sim.data.qpos), NOMINAL_HEIGHT)
        if sim.step(command):
            fell = True
            break
        if sim.data.subtree_com[sim.torso][0] >= goal_x:
            reached = True
            break
    a = sim.log.arrays()
    on_slope = (a["com"][:, 0] > 2.5) & (a["com"][:, 0] < 5.5)
    pitch = np.degrees(a["euler"][:, 1])
    slope_pitch = -p.slope_deg
    stats = sim.controller.stats()
    return {
        **asdict(p),
        "success": reached and not fell,
        "fell": fell,
        "x_reached_m": float(a["com"][:, 0].max()) if len(a["t"]) else 0.0,
        "mean_pitch_on_slope_deg": float(pitch[on_slope].mean()) if on_slope.any() else math.nan,
        "pitch_minus_slope_rms_deg": float(np.sqrt(np.mean((pitch[on_slope] - slope_pitch) ** 2)))
        if on_slope.any()
        else math.nan,
        "max_abs_roll_deg": float(np.degrees(np.abs(a["euler"][:, 0]).max()))
        if len(a["t"])
        else math.nan,
        "max_torque_ratio": float(stats["max_torque_ratio"]),
        "mpc_fallbacks": int(stats["mpc_fallbacks"]),
    }


def grid(args: argparse.Namespace) -> list[InclineTrial]:
    """Every slope, up and down, both references, every seed; on the ``--map``, and with
    ``--with-exact`` also on the exact map (the same seeds: paired)."""
    slopes = sorted({s for v in args.slopes for s in (v, -v)}) if args.both_ways else args.slopes
    map_scan(args.map, args.map_noise, args.map_dropout, args.map_drift)  # refuse bad options
    maps = [args.map]
    if args.with_exact and args.map != "exact":
        maps = ["exact", args.map]
    return [
        InclineTrial(
            float(s),
            ref,
            seed,
            args.friction_faces,
            args.trot_duty,
            args.mu,
            args.foot_friction,
            args.foothold_search,
            not args.no_swing_feedforward,
            not args.no_reach,
            m,
            args.map_noise,
            args.map_dropout,
            args.map_drift,
            not getattr(args, "no_steer", False),
        )
        for m in maps
        for s in slopes
        for ref in args.references
        for seed in range(args.seeds)
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario's options."""
    parser.add_argument(
        "--slopes",
        nargs="+",
        type=float,
        default=[0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0],
        help="slopes [deg]; each is also run downhill unless --up-only",
    )
    parser.add_argument("--up-only", dest="both_ways", action="store_false")
    parser.add_argument("--references", nargs="+", choices=REFERENCES, default=list(REFERENCES))
    parser.add_argument("--seeds", type=int, default=5, help="seeds per cell (default 5)")
    add_terrain_controller_arguments(parser, friction_faces=8, foothold_search=FOOTHOLD_SEARCH)
    parser.add_argument(
        "--with-exact",
        action="store_true",
        help="with --map perceived, also run every trial on the exact map (paired baseline)",
    )
    parser.add_argument(
        "--trot-duty", type=float, default=TROT_DUTY, help=f"trot duty factor (default {TROT_DUTY})"
    )
    parser.add_argument(
        "--mu", type=float, default=MU, help=f"the MPC's friction coefficient (default {MU})"
    )
    parser.add_argument(
        "--foot-friction",
        type=float,
        default=FOOT_FRICTION,
        help=f"the simulated feet's sliding friction (default {FOOT_FRICTION})",
    )
    parser.add_argument(
        "--no-steer",
        action="store_true",
        help="walk straight ahead instead of steering back to the centre line (the protocol "
        "before the steering; the robot then drifts sideways)",
    )
    add_ablation_arguments(parser)


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Success rate per (map, slope, reference); the steepest slope climbed (and descended) in
    ≥ 90 % of trials per reference (on the exact map; ``steepest_perceived``: on the perceived
    one)."""
    cells = []
    maps = [m for m in ("exact", "perceived") if any(t.get("map", "exact") == m for t in trials)]
    for m, s in ((m, s) for m in maps for s in sorted({t["slope_deg"] for t in trials})):
        for ref in REFERENCES:
            ts = [
                t
                for t in trials
                if t["slope_deg"] == s and t["reference"] == ref and t.get("map", "exact") == m
            ]
            if ts:
                cells.append(
                    {
                        "map": m,
                        "slope_deg": s,
                        "reference": ref,
                        "trials": len(ts),
                        "success_rate": rate([t["success"] for t in ts]),
                        "mean_pitch_on_slope_deg": float(
                            np.nanmean([t["mean_pitch_on_slope_deg"] for t in ts])
                        ),
                    }
                )

    def steepest(m: str) -> dict[str, Any]:
        best: dict[str, Any] = {}
        for ref in REFERENCES:
            ok = [
                c["slope_deg"]
                for c in cells
                if c["map"] == m and c["reference"] == ref and c["success_rate"] >= 0.9
            ]
            up, down = [v for v in ok if v >= 0], [v for v in ok if v <= 0]
            best[ref] = {
                "steepest_up_90pct_deg": max(up) if up else None,
                "steepest_down_90pct_deg": min(down) if down else None,
            }
        return best

    summary: dict[str, Any] = {
        "cells": cells,
        "steepest": steepest("exact"),
        "target_30deg_up_met": any(
            c["map"] == "exact" and c["slope_deg"] == 30.0 and c["success_rate"] >= 0.9
            for c in cells
        ),
    }
    if "perceived" in maps:
        summary["steepest_perceived"] = steepest("perceived")
    return summary


def plot(trials: list[dict[str, Any]], out: Path) -> list[Path]:
    """``success_vs_slope.png``: success and body pitch on the slope vs slope per reference."""
    plt = pyplot()
    cells = summarize(trials)["cells"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for m, ref in ((m, ref) for m in ("exact", "perceived") for ref in REFERENCES):
        sel = [c for c in cells if c["reference"] == ref and c["map"] == m]
        if not sel:
            continue
        label = ref if m == "exact" else f"{ref}, perceived map"
        style = "o-" if m == "exact" else "s--"
        axes[0].plot(
            [c["slope_deg"] for c in sel], [c["success_rate"] for c in sel], style, label=label
        )
        axes[1].plot(
            [c["slope_deg"] for c in sel],
            [c["mean_pitch_on_slope_deg"] for c in sel],
            style,
            label=label,
        )
    axes[1].plot([-30, 30], [30, -30], color="grey", ls=":", lw=1, label="−slope")
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].set_ylabel("success rate")
    axes[1].set_ylabel("mean body pitch on the slope [°]")
    for ax in axes:
        ax.set_xlabel("slope [°] (negative: downhill)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return [save_figure(fig, out / "success_vs_slope.png")]


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs the sweep; writes ``metrics.json`` and the plots into ``args.out``."""
    return run_sweep(
        "incline", trial, grid(args), summarize, plot, Path(args.out), spec_from_args(args)
    )
