"""``transition``: the paper's experiment. Bound on flat ground into an inclined uneven segment;
the bound stalls, the stall timer switches to trot, the trot climbs.

Protocol (one trial): a course of 4 m flat, 4 m of incline at the given slope with 2 cm seeded
roughness, 3 m flat plateau; the terrain-aware controller of the ``incline`` scenario (torso
reference along the terrain, octagonal friction pyramid, foothold search within 0.08 m:
``--friction-faces 4 --foothold-search 0`` gives the plain one). Bound at 1.0 m/s (the paper's
high pace); every 10 ms the selector decides and, when it picks trot, the controller is asked for
a trot, which runs at 0.5 m/s (medium pace). Selectors: ``stall`` is the paper's stall timer
(T, ε) on the CoM's progress along x; ``slope`` is ours, perception-based: trot while the terrain
map's slope over the next 0.6 m exceeds 10° (bound again below 5° for 1 s); ``trot`` and
``bound`` hold one gait; a policy (a folder holding ``NAME.safetensors``, or the file) decides
inside the Rust controller every decision period of its own (the runtime of ``quadgait run
--selector``), on this scenario's controller like every other selector. ``stall_timer`` and
``slope_rule`` (the names of ``quadgait evaluate``) are aliases of ``stall`` and ``slope``.
Success: no fall
and the CoM reaches the plateau (0.5 m past the incline's top) within 40 s. Reported: the stall
time (when the timer fired), the switch time (when the controller's gait changed, at a
phase-safe instant with enough support margin), the delay from the stall's onset (the first
time the CoM's speed, averaged over 0.2 s, fell below ε / T) to the switch, the support margin
at the switch, and the height climbed.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.scenarios.common import centered_mean, run_sweep
from app.scenarios.incline import FOOTHOLD_SEARCH
from envs import _core
from envs.controller import GAIT_SPEEDS
from envs.controller_options import add_terrain_controller_arguments
from envs.errors import ConfigError
from envs.executor import rate, spec_from_args
from envs.files import pyplot, save_figure
from envs.height_scan import map_scan
from envs.sim import NOMINAL_HEIGHT, Sim
from envs.terrain import Course, FlatSegment, InclineSegment, Terrain

FLAT_M = 4.0
INCLINE_M = 4.0
PLATEAU_M = 3.0
BOUND_SPEED = GAIT_SPEEDS["bound"]
TROT_SPEED = GAIT_SPEEDS["trot"]
TIME_LIMIT_S = 40.0
DECISION_S = 0.01
REFERENCE = "terrain_aware"


@dataclass(frozen=True)
class TransitionTrial:
    """One run up the course."""

    slope_deg: float
    seed: int
    window_s: float = 0.5
    epsilon_m: float = 0.02
    selector: str = "stall"
    friction_faces: int = 8
    foothold_search: float = FOOTHOLD_SEARCH
    map_options: tuple[str, float, float, float] = ("exact", 0.02, 0.01, 0.0)
    """The map the controller plans on, and its scan's noise, dropout and drift (``--map*``,
    :func:`envs.height_scan.map_scan`)."""


def course(slope_deg: float, seed: int) -> Terrain:
    """Flat, incline at ``slope_deg`` with 2 cm roughness, plateau."""
    return Course(
        (
            FlatSegment(FLAT_M),
            InclineSegment(length=INCLINE_M, slope_deg=slope_deg, roughness=0.02),
            FlatSegment(PLATEAU_M),
        ),
        seed=seed,
        run_up=0.0,
        name=f"transition_{slope_deg:g}deg",
    ).build()


RULES: tuple[str, ...] = ("stall", "slope", "trot", "bound")
"""The selectors that are no policy file."""
ALIASES: dict[str, str] = {"stall_timer": "stall", "slope_rule": "slope"}


def selector_spec(name: str) -> str:
    """``name`` as a trial's selector: a rule (aliases resolved) or a policy's safetensors
    path (a folder: the ``.safetensors`` file in it). ConfigError for anything else."""
    name = ALIASES.get(name, name)
    if name in RULES:
        return name
    path = Path(name)
    if path.is_dir():
        files = sorted(path.glob("*.safetensors"))
        if len(files) != 1:
            raise ConfigError(
                f"selector {name!r}: a policy folder holds one .safetensors (the exported "
                f"policy: python -m training.export), found {len(files)}"
            )
        return str(files[0])
    if path.suffix == ".safetensors" and path.exists():
        return str(path)
    raise ConfigError(
        f"selector must be one of {', '.join([*RULES, *ALIASES])}, a policy folder or a "
        f".safetensors file, got {name!r}"
    )


def selector_label(selector: str) -> str:
    """How plots and tables name a trial's selector."""
    labels = {
        "stall": "stall timer (paper)",
        "slope": "slope ahead (ours)",
        "trot": "trot",
        "bound": "bound",
    }
    return labels.get(selector, f"policy {Path(selector).stem}")


def trial(p: TransitionTrial) -> dict[str, Any]:
    """Runs one trial; returns its metrics (and a coarse trace for plots)."""
    ground = course(p.slope_deg, p.seed)
    sim = Sim(
        ground,
        gait="trot" if p.selector == "trot" else "bound",
        reference=REFERENCE,
        friction_faces=p.friction_faces,
        foothold_search=p.foothold_search,
        map=p.map_options[0],
        scan=map_scan(*p.map_options),
        scan_seed=p.seed,
    )
    timer = _core.StallTimer(p.window_s, p.epsilon_m)
    slope_selector = _core.SlopeSelector()
    policy = p.selector not in RULES
    if policy:
        from app.run import policy_setup

        _, config = policy_setup(Path(p.selector))
        # The controller decides and commands each gait's speed itself (the Rust runtime).
        sim.controller.set_policy(
            p.selector, list(config.strip), config.decision_s,
            [GAIT_SPEEDS[g] for g in config.gaits],
        )  # fmt: skip
    goal_x = FLAT_M + INCLINE_M + 0.5
    every = round(DECISION_S / sim.dt)
    speed = TROT_SPEED if p.selector == "trot" else BOUND_SPEED
    fell = reached = False
    for step in range(round(TIME_LIMIT_S / sim.dt)):
        if step % every == 0:
            com_x = float(sim.data.subtree_com[sim.torso][0])
            now = float(sim.data.time)
            choice = p.selector if p.selector in ("trot", "bound") else None
            if p.selector == "stall":
                choice = timer.update(now, com_x)
            elif p.selector == "slope":
                slope = sim.controller.slope_ahead(0.6)
                choice = slope_selector.update(now, 0.0 if slope is None else slope)
            wanted = TROT_SPEED if choice == "trot" else BOUND_SPEED
            if choice is not None and wanted != speed:
                sim.controller.request_gait(choice)
                speed = wanted
            if com_x >= goal_x:
                reached = True
                break
        if sim.step((speed, 0.0, 0.0, NOMINAL_HEIGHT)):
            fell = True
            break
    a = sim.log.arrays()
    stats = sim.controller.stats()
    switches = np.asarray(stats["switches"]).reshape(-1, 2)
    switch_t = float(switches[0, 0]) if len(switches) else math.nan
    switch_margin = float(switches[0, 1]) if len(switches) else math.nan
    fired = timer.fired_at if p.selector == "stall" else None
    # Stall onset: the first time after the grace period the smoothed speed fell below ε / T.
    vx = centered_mean(a["t"], a["qvel"][:, 0], 0.2)
    slow = (a["t"] >= 1.0) & (vx < p.epsilon_m / p.window_s)
    onset = float(a["t"][np.argmax(slow)]) if slow.any() else math.nan
    fell_in_transition = fell and math.isfinite(switch_t) and float(sim.data.time) - switch_t < 2.0
    z0 = float(a["qpos"][0, 2]) if len(a["t"]) else math.nan
    return {
        **asdict(p),
        "success": reached and not fell,
        "fell": fell,
        "fell_within_2s_of_switch": fell_in_transition,
        "duration_s": float(sim.data.time),
        "stall_fired_s": math.nan if fired is None else float(fired),
        "stall_onset_s": onset,
        "switch_s": switch_t,
        "onset_to_switch_s": switch_t - onset if math.isfinite(onset) else math.nan,
        "fired_to_switch_s": switch_t - fired if fired is not None else math.nan,
        "switch_margin_m": switch_margin,
        "deferred_switch_steps": int(stats["deferred_switch_steps"]),
        "height_climbed_m": float(a["qpos"][:, 2].max() - z0) if len(a["t"]) else 0.0,
        "x_reached_m": float(a["com"][:, 0].max()) if len(a["t"]) else 0.0,
        "mpc_fallbacks": int(stats["mpc_fallbacks"]),
        "max_torque_ratio": float(stats["max_torque_ratio"]),
        "trace": {
            "t": a["t"][::5].round(3).tolist(),
            "x": a["com"][::5, 0].round(4).tolist(),
            "z": a["qpos"][::5, 2].round(4).tolist(),
            "pitch_deg": np.degrees(a["euler"][::5, 1]).round(2).tolist(),
            "trot": (a["gait"][::5] == "trot").tolist(),
        },
    }


def grid(args: argparse.Namespace) -> list[TransitionTrial]:
    """The slope sweep at (T, ε) = (window, epsilon), then with ``--timer-sweep`` the (T, ε)
    sweep on the 20° course."""
    maps = (args.map, args.map_noise, args.map_dropout, args.map_drift)
    map_scan(*maps)  # refuse bad options before any trial runs
    trials = [
        TransitionTrial(
            float(s),
            seed,
            args.window,
            args.epsilon,
            selector,
            args.friction_faces,
            args.foothold_search,
            maps,
        )
        for selector in dict.fromkeys(selector_spec(name) for name in args.selectors)
        for s in args.slopes
        for seed in range(args.first_seed, args.first_seed + args.seeds)
    ]
    if args.timer_sweep:
        trials += [
            TransitionTrial(
                20.0, seed, w, e, "stall", args.friction_faces, args.foothold_search, maps
            )
            for w in (0.25, 0.5, 1.0, 2.0)
            for e in (0.01, 0.02, 0.05)
            if (w, e) != (args.window, args.epsilon)
            for seed in range(args.first_seed, args.first_seed + args.seeds)
        ]
    return trials


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scenario's options."""
    parser.add_argument(
        "--slopes",
        nargs="+",
        type=float,
        default=[10.0, 15.0, 20.0, 25.0, 30.0],
        help="incline slopes [deg] (default 10 … 30 in 5° steps)",
    )
    parser.add_argument("--seeds", type=int, default=20, help="seeds per slope (default 20)")
    parser.add_argument(
        "--first-seed", type=int, default=0, help="the first terrain seed (default 0)"
    )
    parser.add_argument(
        "--selectors",
        nargs="+",
        default=["stall", "slope"],
        metavar="SELECTOR",
        help="gait selectors to run: stall (stall_timer), the paper's stall timer; slope "
        "(slope_rule), our slope-ahead rule; trot or bound alone; a policy folder or an exported "
        "NAME.safetensors (default: stall slope)",
    )
    parser.add_argument("--window", type=float, default=0.5, help="stall timer T [s]")
    parser.add_argument("--epsilon", type=float, default=0.02, help="stall timer ε [m]")
    parser.add_argument(
        "--timer-sweep",
        action="store_true",
        help="also sweep T ∈ {0.25, 0.5, 1, 2} s × ε ∈ {1, 2, 5} cm on the 20° course",
    )
    add_terrain_controller_arguments(parser, friction_faces=8, foothold_search=FOOTHOLD_SEARCH)


def _cell(ts: list[dict[str, Any]]) -> dict[str, Any]:
    def med(key: str) -> float:
        vals = [t[key] for t in ts if math.isfinite(t[key])]
        return float(np.median(vals)) if vals else math.nan

    return {
        "trials": len(ts),
        "success_rate": rate([t["success"] for t in ts]),
        "fall_rate": rate([t["fell"] for t in ts]),
        "falls_within_2s_of_switch": int(sum(t["fell_within_2s_of_switch"] for t in ts)),
        "switched_rate": rate([math.isfinite(t["switch_s"]) for t in ts]),
        "onset_to_switch_s_median": med("onset_to_switch_s"),
        "fired_to_switch_s_median": med("fired_to_switch_s"),
        "switch_margin_m_min": float(np.nanmin([t["switch_margin_m"] for t in ts] + [math.inf])),
        "height_climbed_m_median": med("height_climbed_m"),
    }


def summarize(trials: list[dict[str, Any]]) -> dict[str, Any]:
    """Per selector and slope (the stall timer at its first trial's T, ε), and per (T, ε) on
    20°."""
    stall = [t for t in trials if t["selector"] == "stall"]
    default = (stall[0]["window_s"], stall[0]["epsilon_m"]) if stall else (0.5, 0.02)
    per_slope = []
    for selector in dict.fromkeys(t["selector"] for t in trials):
        sel = [
            t
            for t in trials
            if t["selector"] == selector
            and (selector == "slope" or (t["window_s"], t["epsilon_m"]) == default)
        ]
        per_slope += [
            {"selector": selector, "slope_deg": s, **_cell([t for t in sel if t["slope_deg"] == s])}
            for s in sorted({t["slope_deg"] for t in sel})
        ]
    timers = sorted({(t["window_s"], t["epsilon_m"]) for t in stall if t["slope_deg"] == 20.0})
    per_timer = [
        {
            "window_s": w,
            "epsilon_m": e,
            **_cell(
                [
                    t
                    for t in stall
                    if t["slope_deg"] == 20.0 and (t["window_s"], t["epsilon_m"]) == (w, e)
                ]
            ),
        }
        for w, e in timers
    ]

    def met(selector: str) -> bool:
        at20 = [c for c in per_slope if c["slope_deg"] == 20.0 and c["selector"] == selector]
        return (
            bool(at20)
            and at20[0]["success_rate"] >= 0.95
            and at20[0]["falls_within_2s_of_switch"] == 0
        )

    return {
        "timer": {"window_s": default[0], "epsilon_m": default[1]},
        "per_slope": per_slope,
        "per_timer_20deg": per_timer,
        "target_20deg_95pct_met": {s: met(s) for s in dict.fromkeys(t["selector"] for t in trials)},
    }


def plot(trials: list[dict[str, Any]], out: Path) -> list[Path]:
    """``success_vs_slope.png`` and ``trace.png`` (x, z and pitch against time on the 20°
    course, bound and trot shaded, like the paper's transition figure); with a timer sweep,
    ``timer_sweep.png``."""
    plt = pyplot()
    paths = []
    summary = summarize(trials)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for selector in dict.fromkeys(c["selector"] for c in summary["per_slope"]):
        s = [c for c in summary["per_slope"] if c["selector"] == selector]
        label = selector_label(selector)
        axes[0].plot([c["slope_deg"] for c in s], [c["success_rate"] for c in s], "o-", label=label)
        axes[1].plot(
            [c["slope_deg"] for c in s],
            [c["height_climbed_m_median"] for c in s],
            "o-",
            label=label,
        )
    axes[0].legend(fontsize=8)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].set_xlabel("incline [°]")
    axes[0].set_ylabel("success rate")
    axes[1].set_xlabel("incline [°]")
    axes[1].set_ylabel("height climbed [m] (median)")
    for ax in axes:
        ax.grid(alpha=0.3)
    paths.append(save_figure(fig, out / "success_vs_slope.png"))

    # The figure shows a transition: a 20° trial that switched (the slope selector's, if run).
    switched = [t for t in trials if math.isfinite(t["switch_s"])]
    sample = next(
        (t for t in switched if t["slope_deg"] == 20.0 and t["selector"] == "slope"),
        next(iter(switched), trials[0] if trials else None),
    )
    if sample is not None:
        paths.append(trace_plot(sample, out))

    timers = summary["per_timer_20deg"]
    if len(timers) > 1:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for e in sorted({c["epsilon_m"] for c in timers}):
            sel = [c for c in timers if c["epsilon_m"] == e]
            ax.plot(
                [c["window_s"] for c in sel],
                [c["success_rate"] for c in sel],
                "o-",
                label=f"ε = {100 * e:g} cm",
            )
        ax.set_xscale("log", base=2)
        ax.set_xlabel("stall window T [s]")
        ax.set_ylabel("success rate, 20° course")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(save_figure(fig, out / "timer_sweep.png"))
    return paths


def trace_plot(sample: dict[str, Any], out: Path) -> Path:
    """``trace.png``: CoM x, torso z and pitch against time of one trial, bound and trot
    shaded, the stall timer's firing marked (the paper's transition figure)."""
    plt = pyplot()
    tr = sample["trace"]
    t = np.array(tr["t"])
    trot = np.array(tr["trot"], dtype=bool)
    fig, axes = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True)
    for ax, key, label in zip(
        axes, ["x", "z", "pitch_deg"], ["CoM x [m]", "torso z [m]", "pitch [°]"], strict=True
    ):
        ax.plot(t, tr[key], lw=1.2)
        ax.fill_between(
            t,
            0,
            1,
            where=trot,
            transform=ax.get_xaxis_transform(),
            color="C2",
            alpha=0.15,
            label="trot",
        )
        ax.fill_between(
            t,
            0,
            1,
            where=~trot,
            transform=ax.get_xaxis_transform(),
            color="C1",
            alpha=0.10,
            label="bound",
        )
        if math.isfinite(sample["stall_fired_s"]):
            ax.axvline(
                sample["stall_fired_s"], color="red", ls="--", lw=1, label="stall timer fires"
            )
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(
        f"Bound → trot on the {sample['slope_deg']:g}° inclined uneven course, "
        f"{sample['selector']} selector (seed {sample['seed']})"
    )
    return save_figure(fig, out / "trace.png")


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs the sweep; writes ``metrics.json`` and the plots into ``args.out``."""
    return run_sweep(
        "transition", trial, grid(args), summarize, plot, Path(args.out), spec_from_args(args)
    )
