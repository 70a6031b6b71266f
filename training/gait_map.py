"""The per-gait map: how a FIXED bound and a FIXED trot fare on each terrain segment type and
difficulty, measured as success rate and mean speed.

Why: a gait selector can only beat the best single gait where the gaits differ. Where the trot
is as fast as the bound, or the bound fails, there is nothing to select; where the bound succeeds
as often as the trot and is faster, switching to it pays. This map says which cells those are.

Protocol:

- gaits: bound at its nominal speed 1.0 m/s, trot at its nominal speed 0.5 m/s; command
  ``(speed, 0, 0, NOMINAL_HEIGHT)`` held for the whole run, no gait switches; the
  ``terrain_aware`` torso reference (the body follows the terrain height and the plane under the
  hips) for both; the controller's square friction pyramid and no foothold search unless
  ``--friction-faces 8`` / ``--foothold-search R`` (``reports/gait_map_terrain_aware`` has both);
  the controller plans on the course itself unless ``--map perceived`` (a map fused from a
  simulated height scan, ``envs.height_scan``, with ``--map-noise``, ``--map-dropout``,
  ``--map-drift``).
- kinds: every segment kind of :data:`envs.terrain.SEGMENT_KINDS` except ``flat`` (``--kinds``);
  difficulties 0.25, 0.5 and 0.75 (``--levels``); seeds 0 … S-1 (``--seeds``, default 3).
- one trial: the robot starts at rest at the origin of
  ``course_from_difficulty(kind, level, seed).build()`` (1 m flat run-up, the one segment, a
  1.5 m flat end pad). It succeeds when its CoM passes the end of the segment + 0.5 m without a
  fall. It fails when it falls (torso or knee on the ground, or tipped past 60°), or when the
  time limit ``3 × distance to goal / speed + 5 s`` runs out (stalled): three times what the
  commanded speed needs, plus time to get going.
- recorded per trial: success, fell, stalled, time [s] (simulated), mean speed along x
  (distance the CoM travelled along x / time, so a fall or a stall counts what was covered),
  the controller's ``max_torque_ratio`` (peak |torque| / limit) and MPC fallbacks.
- summary per (kind, level, gait): trials, success rate, mean speed (mean over trials), fall
  rate, stall rate. Per (kind, level): the better gait (higher success rate; a tie goes to the
  faster; ``neither`` when both never succeed, since a faster fall is no win) and whether the
  bound wins (success rate at least the trot's, faster, and above 0).

``python -m training.gait_map --out reports/gait_map`` writes ``metrics.json`` (summary and
trials), ``README.md`` (the table) and ``gait_map.png`` (success-rate heatmaps) into ``--out``.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.controller import GAIT_SPEEDS
from envs.controller_options import add_terrain_controller_arguments
from envs.executor import (
    add_executor_arguments,
    all_succeeded,
    default_workers,
    rate,
    run_trials,
    spec_from_args,
)
from envs.files import pyplot, savefig_atomic, write_text_atomic
from envs.height_scan import ScanConfig, map_scan
from envs.profiles import DEFAULT_PROFILE, Profile, add_profile_arguments, profile_from_args
from envs.provenance import describe_versions, versions, write_result
from envs.sim import NOMINAL_HEIGHT, Sim
from envs.terrain import SEGMENT_KINDS, Terrain, course_from_difficulty

GAITS: tuple[str, ...] = ("bound", "trot")
"""The gaits mapped, each at its nominal speed (``envs.controller.GAIT_SPEEDS``)."""
KINDS: tuple[str, ...] = tuple(k for k in SEGMENT_KINDS if k != "flat")
"""Segment kinds mapped: flat is left out, every gait manages it."""
LEVELS: tuple[float, ...] = (0.25, 0.5, 0.75)
REFERENCE = "terrain_aware"
GOAL_PAST_SEGMENT_M = 0.5
"""The goal lies this far past the segment's end, so the robot has to get fully off it [m]."""
TIME_FACTOR = 3.0
TIME_SLACK_S = 5.0


@dataclass(frozen=True)
class GaitMapTrial:
    """One run of one fixed gait over one segment (frozen: it is pickled to worker processes)."""

    kind: str
    level: float
    gait: str
    seed: int
    profile: Profile = DEFAULT_PROFILE
    friction_faces: int = 4
    """Faces of the MPC's friction pyramid (4: the controller's default square, 8: the octagon)."""
    foothold_search: float = 0.0
    """Radius of the controller's foothold search [m] (0: off, the default)."""
    map: str = "exact"
    """What the controller plans on: ``exact`` (the course) or ``perceived`` (a height scan's
    map, :mod:`envs.height_scan`)."""
    map_noise: float = 0.02
    """The height scan's range noise σ [m] (perceived map only)."""
    map_dropout: float = 0.01
    """Fraction of the scan's rays without a return."""
    map_drift: float = 0.0
    """Random walk of the scanner's position [m/√s]."""

    def scan(self) -> ScanConfig | None:
        """The height scan of a perceived map (None: the exact map)."""
        return map_scan(self.map, self.map_noise, self.map_dropout, self.map_drift)

    def describe_controller(self) -> str:
        """The friction pyramid, foothold search and map, in words."""
        search = (
            f"foothold search {self.foothold_search:g} m"
            if self.foothold_search
            else "no foothold search"
        )
        pyramid = "octagonal" if self.friction_faces == 8 else "square"
        text = f"{pyramid} friction pyramid, {search}"
        if self.map == "perceived":
            text += (
                f", perceived map (height scan: range σ {self.map_noise:g} m, "
                f"{100 * self.map_dropout:g} % dropout, drift {self.map_drift:g} m/√s)"
            )
        return text


def goal_x(ground: Terrain) -> float:
    """x the CoM must pass [m]: the end of the course's (single) non-flat segment plus
    :data:`GOAL_PAST_SEGMENT_M`."""
    spans = [s for s in ground.spans if s.kind != "flat"]
    if len(spans) != 1:
        raise ValueError(f"expected one non-flat segment, got {[s.kind for s in ground.spans]}")
    return spans[0].x_end + GOAL_PAST_SEGMENT_M


def time_limit_s(distance_m: float, speed_mps: float) -> float:
    """Simulated time allowed [s]: three times what the commanded speed needs, plus slack for
    starting from rest."""
    return TIME_FACTOR * distance_m / speed_mps + TIME_SLACK_S


def trial(p: GaitMapTrial) -> dict[str, Any]:
    """Runs one trial; returns its metrics (see the module docstring)."""
    wall0 = time.perf_counter()
    ground = course_from_difficulty(p.kind, p.level, p.seed).build()
    sim = Sim(
        ground,
        gait=p.gait,
        reference=REFERENCE,
        options=p.profile.sim_options(),
        friction_faces=p.friction_faces,
        foothold_search=p.foothold_search,
        map=p.map,
        scan=p.scan(),
        scan_seed=p.seed,
        **p.profile.controller_kwargs(),
    )
    speed = GAIT_SPEEDS[p.gait]
    command = (speed, 0.0, 0.0, NOMINAL_HEIGHT)
    com = sim.data.subtree_com[sim.torso]  # a view: it follows the simulation
    x_start = float(com[0])
    goal = goal_x(ground)
    limit = time_limit_s(goal - x_start, speed)
    fell = reached = False
    x_max = x_start
    for _ in range(round(limit / sim.dt)):
        if sim.step(command):
            fell = True
            break
        x_max = max(x_max, float(com[0]))
        if com[0] >= goal:
            reached = True
            break
    elapsed = float(sim.data.time)
    distance = float(com[0]) - x_start
    stats = sim.controller.stats()
    return {
        **asdict(p),
        "speed_command_mps": speed,
        "success": reached and not fell,
        "fell": fell,
        "stalled": not reached and not fell,
        "time_s": elapsed,
        "time_limit_s": limit,
        "goal_x_m": goal,
        "x_reached_m": x_max,
        "mean_speed_mps": distance / elapsed if elapsed > 0 else 0.0,
        "max_torque_ratio": float(stats["max_torque_ratio"]),
        "mpc_fallbacks": int(stats["mpc_fallbacks"]),
        "wall_s": time.perf_counter() - wall0,
    }


def grid(
    kinds: Sequence[str],
    levels: Sequence[float],
    seeds: int,
    profile: Profile = DEFAULT_PROFILE,
    friction_faces: int = 4,
    foothold_search: float = 0.0,
    map_options: tuple[str, float, float, float] = ("exact", 0.02, 0.01, 0.0),
) -> list[GaitMapTrial]:
    """Every kind, level, gait and seed (``map_options``: map, noise, dropout, drift)."""
    return [
        GaitMapTrial(
            kind, float(level), gait, seed, profile, friction_faces, foothold_search, *map_options
        )
        for kind in kinds
        for level in levels
        for gait in GAITS
        for seed in range(seeds)
    ]


def _mean(values: Sequence[float]) -> float:
    return float(np.mean(values)) if len(values) else math.nan


def better_gait(bound: dict[str, Any], trot: dict[str, Any]) -> str:
    """The gait with the higher success rate; a tie goes to the faster one. ``neither`` when
    both succeed in no trial: which falls faster says nothing about which to select."""
    if not bound["success_rate"] > 0 and not trot["success_rate"] > 0:
        return "neither"
    if bound["success_rate"] != trot["success_rate"]:
        return "bound" if bound["success_rate"] > trot["success_rate"] else "trot"
    return "bound" if bound["mean_speed_mps"] > trot["mean_speed_mps"] else "trot"


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per (kind, level, gait) rates and mean speed; per (kind, level) the better gait and
    whether the bound wins (a selector gains there by bounding)."""
    cells: list[dict[str, Any]] = []
    comparisons: list[dict[str, Any]] = []
    kinds = [k for k in KINDS if any(t["kind"] == k for t in trials)]
    for kind in kinds:
        for level in sorted({t["level"] for t in trials if t["kind"] == kind}):
            by_gait: dict[str, dict[str, Any]] = {}
            for gait in GAITS:
                ts = [
                    t
                    for t in trials
                    if t["kind"] == kind and t["level"] == level and t["gait"] == gait
                ]
                if not ts:
                    continue
                ok = [t for t in ts if t["success"]]
                cell = {
                    "kind": kind,
                    "level": level,
                    "gait": gait,
                    "trials": len(ts),
                    "success_rate": rate([t["success"] for t in ts]),
                    "mean_speed_mps": _mean([t["mean_speed_mps"] for t in ts]),
                    "mean_speed_success_mps": _mean([t["mean_speed_mps"] for t in ok]),
                    "fall_rate": rate([t["fell"] for t in ts]),
                    "stall_rate": rate([t["stalled"] for t in ts]),
                    "max_torque_ratio": max(t["max_torque_ratio"] for t in ts),
                }
                cells.append(cell)
                by_gait[gait] = cell
            if "bound" in by_gait and "trot" in by_gait:
                b, tr = by_gait["bound"], by_gait["trot"]
                comparisons.append(
                    {
                        "kind": kind,
                        "level": level,
                        "better_gait": better_gait(b, tr),
                        "bound_wins": bool(
                            b["success_rate"] > 0
                            and b["success_rate"] >= tr["success_rate"]
                            and b["mean_speed_mps"] > tr["mean_speed_mps"]
                        ),
                    }
                )
    return {
        "cells": cells,
        "comparisons": comparisons,
        "bound_wins": [[c["kind"], c["level"]] for c in comparisons if c["bound_wins"]],
    }


def _cell(summary: dict[str, Any], kind: str, level: float, gait: str) -> dict[str, Any] | None:
    for c in summary["cells"]:
        if c["kind"] == kind and c["level"] == level and c["gait"] == gait:
            return dict(c)
    return None


def _fmt(value: float, spec: str) -> str:
    return "–" if math.isnan(value) else format(value, spec)


def table(summary: dict[str, Any]) -> str:
    """The map as a markdown table: one row per (kind, level)."""
    lines = [
        "| kind | level | bound success | bound speed [m/s] | trot success | trot speed [m/s] "
        "| better gait |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for comp in summary["comparisons"]:
        kind, level = comp["kind"], comp["level"]
        b = _cell(summary, kind, level, "bound")
        tr = _cell(summary, kind, level, "trot")
        assert b is not None and tr is not None
        better = comp["better_gait"] + (" (bound wins)" if comp["bound_wins"] else "")
        lines.append(
            f"| {kind} | {level:g} | {_fmt(b['success_rate'], '.0%')} "
            f"| {_fmt(b['mean_speed_mps'], '.2f')} | {_fmt(tr['success_rate'], '.0%')} "
            f"| {_fmt(tr['mean_speed_mps'], '.2f')} | {better} |"
        )
    return "\n".join(lines) + "\n"


def write_readme(
    path: Path,
    summary: dict[str, Any],
    seeds: int,
    wall_s: float,
    profile: Profile = DEFAULT_PROFILE,
    controller: str = GaitMapTrial("flat", 0.0, "trot", 0).describe_controller(),
    command: str = "python -m training.gait_map",
) -> None:
    """``README.md``: what was run, the table and which cells the bound wins."""
    wins = ", ".join(f"{k}@{lv:g}" for k, lv in summary["bound_wins"]) or "none"
    text = (
        "# Per-gait map: fixed bound vs fixed trot\n\n"
        f"Bound at {GAIT_SPEEDS['bound']:g} m/s and trot at {GAIT_SPEEDS['trot']:g} m/s, "
        f"{REFERENCE} reference, {controller}, no gait switches, {seeds} seeds per cell, "
        f"{profile.describe()}. "
        "Success: the CoM "
        f"passes the segment's end + {GOAL_PAST_SEGMENT_M:g} m without a fall, within "
        f"{TIME_FACTOR:g} × distance / speed + {TIME_SLACK_S:g} s. Speed: distance along x / "
        "time, over all trials (failed ones count what they covered). Protocol: the docstring "
        f"of `training/gait_map.py`. Generated by `{command}`.\n\n"
        f"{describe_versions(versions())}\n\n"
        + table(summary)
        + f"\nThe bound wins (success at least the trot's, and faster) on: {wins}.\n\n"
        f"Wall time: {wall_s:.0f} s.\n\n![success rates](gait_map.png)\n"
    )
    write_text_atomic(path, text)


def plot(summary: dict[str, Any], out: Path) -> Path:
    """``gait_map.png``: success rate of each gait, kinds on y, levels on x, each cell annotated
    with its success rate and mean speed."""
    plt = pyplot()
    kinds = list(dict.fromkeys(c["kind"] for c in summary["cells"]))
    levels = sorted({c["level"] for c in summary["cells"]})
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.6 * len(kinds) + 1.8), sharey=True)
    image = None
    for ax, gait in zip(axes, GAITS, strict=True):
        success = np.full((len(kinds), len(levels)), np.nan)
        for i, kind in enumerate(kinds):
            for j, level in enumerate(levels):
                c = _cell(summary, kind, level, gait)
                if c is None:
                    continue
                success[i, j] = c["success_rate"]
                ax.text(
                    j,
                    i,
                    f"{c['success_rate']:.2f}\n{c['mean_speed_mps']:.2f} m/s",
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="black" if c["success_rate"] > 0.4 else "white",
                )
        image = ax.imshow(success, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(levels)), [f"{lv:g}" for lv in levels])
        ax.set_yticks(range(len(kinds)), kinds)
        ax.set_xlabel("difficulty level")
        ax.set_title(f"{gait} at {GAIT_SPEEDS[gait]:g} m/s: success rate")
    fig.colorbar(image, ax=axes, label="success rate", shrink=0.9)
    path = out / "gait_map.png"
    savefig_atomic(fig, path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m training.gait_map", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--family",
        default=None,
        help="map a benchmark family's segments under its reward instead "
        "(training/family_map.py; default --out reports/selector/map/FAMILY)",
    )
    parser.add_argument("--episodes", type=int, default=8, help="with --family: seeds per cell")
    parser.add_argument("--out", default=None, help="output folder (default reports/gait_map)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds per cell (default 3)")
    parser.add_argument("--levels", nargs="+", type=float, default=list(LEVELS))
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    add_executor_arguments(parser)
    add_terrain_controller_arguments(parser, friction_faces=4, foothold_search=0.0)
    add_profile_arguments(parser)
    args = parser.parse_args(argv)
    args.rates = profile_from_args(parser, args)
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    if any(not 0.0 <= lv <= 1.0 for lv in args.levels):
        parser.error("--levels must lie in [0, 1]")
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Runs the map; writes ``metrics.json``, ``README.md`` and ``gait_map.png`` into ``--out``
    and returns the summary."""
    args = parse_args(argv)
    command = shlex.join(
        ["python", "-m", "training.gait_map", *(sys.argv[1:] if argv is None else argv)]
    )
    if args.family is not None:
        from training import family_map

        fam_out = Path(args.out or f"reports/selector/map/{args.family}")
        return family_map.main(args.family, fam_out, args.episodes, args.profile)
    map_settings = (args.map, args.map_noise, args.map_dropout, args.map_drift)
    map_scan(*map_settings)  # a ConfigError naming a bad option before any trial runs
    out = Path(args.out or "reports/gait_map")
    out.mkdir(parents=True, exist_ok=True)
    executor = spec_from_args(args)
    workers = default_workers() if args.workers is None else args.workers
    start = time.perf_counter()
    records = run_trials(
        trial,
        grid(
            args.kinds,
            args.levels,
            args.seeds,
            args.rates,
            args.friction_faces,
            args.foothold_search,
            map_settings,
        ),
        executor=executor,
        desc="gait map",
    )
    wall_s = time.perf_counter() - start
    trials = all_succeeded(records, "gait map")
    summary = summarize(trials)
    write_result(
        out / "metrics.json",
        {
            "scenario": "gait_map",
            "gait_speeds_mps": {g: GAIT_SPEEDS[g] for g in GAITS},
            "reference": REFERENCE,
            "profile": asdict(args.rates),
            "friction_faces": args.friction_faces,
            "foothold_search_m": args.foothold_search,
            "map": dict(
                zip(("map", "noise_m", "dropout", "drift_m_per_sqrt_s"), map_settings, strict=True)
            ),
            "seeds": args.seeds,
            "command": command,
            "workers": "ray" if executor.uses_ray else workers,
            "wall_s": wall_s,
            "summary": summary,
            "trials": trials,
        },
    )
    controller = GaitMapTrial(
        "flat", 0.0, "trot", 0, args.rates, args.friction_faces, args.foothold_search, *map_settings
    ).describe_controller()
    write_readme(out / "README.md", summary, args.seeds, wall_s, args.rates, controller, command)
    plot(summary, out)
    print(table(summary), end="")
    return summary


if __name__ == "__main__":
    main()
