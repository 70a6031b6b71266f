"""``quadgait report``: runs every scenario and writes ``reports/paper/README.md``, a table of the
paper's claims, the paper's numbers, ours and the command behind each of ours, with the
scenarios' plots beside it."""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from app.scenarios import REPORT_RUNS, SCENARIO_NAMES, STEEP, scenario
from envs.errors import ConfigError
from envs.executor import ExecutorSpec, ray_session
from envs.files import write_json, write_text_atomic
from envs.provenance import provenance_lines
from training.selector_report import STEEP_SLOPE_DEG, STEEP_SUCCESS_TARGET, steep_policy_cells

FULL_OPTIONS: dict[str, list[str]] = {
    "transition": ["--timer-sweep"],
    "push": [],
    "drop": [],
    "incline": [],
    "reference": [],
    "robustness": [],
}
"""Options of each scenario's full sweep (beyond its defaults)."""
QUICK_OPTIONS: dict[str, list[str]] = {
    "transition": ["--slopes", "10", "--seeds", "1"],
    "push": [
        "--modes",
        "trot",
        "--directions",
        "front",
        "--forces",
        "150",
        "--durations",
        "0.1",
        "--seeds",
        "1",
    ],
    "drop": ["--heights", "1.0", "--orientations", "level", "--seeds", "1"],
    "incline": ["--slopes", "20", "--up-only", "--references", "terrain_aware", "--seeds", "1"],
    "reference": ["--models", "constant", "terrain_height", "--seeds", "1", "--duration", "4"],
    "robustness": [
        "--courses",
        "paper",
        "--gaits",
        "bound",
        "--perturbations",
        "nominal",
        "latency_ms",
        "--seeds",
        "1",
    ],
}
"""Tiny grids: a smoke test of the whole pipeline (``--quick``)."""
STEEP_RULES: tuple[str, ...] = ("stall_timer", "slope_rule", "trot", "bound")


def steep_options(quick: bool) -> list[str]:
    """The steep course's options: with the shipped policy when it has been exported."""
    from policies import SHIPPED_DIR, SHIPPED_NAME

    if quick:
        return ["--slopes", f"{STEEP_SLOPE_DEG:g}", "--selectors", "trot", "--seeds", "1"]
    selectors = list(STEEP_RULES)
    if (SHIPPED_DIR / f"{SHIPPED_NAME}.safetensors").exists():
        selectors.append(f"policies/{SHIPPED_NAME}")
    return ["--slopes", f"{STEEP_SLOPE_DEG:g}", "--selectors", *selectors, "--seeds", "20"]


def run_scenario(name: str) -> str:
    """The scenario a report run runs (the steep course is the transition's)."""
    return "transition" if name == STEEP else name


def _parse(name: str, options: list[str], out: Path, executor: ExecutorSpec) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=f"quadgait scenario {run_scenario(name)}")
    scenario(run_scenario(name)).add_arguments(parser)
    args = parser.parse_args(options)
    args.out = str(out / name)
    args.executor = executor
    return args


def command(name: str, options: list[str], out: Path) -> str:
    """The shell command that reruns scenario ``name`` as the report ran it."""
    return " ".join(
        ["quadgait", "scenario", run_scenario(name), *options, "--out", str(out / name)]
    )


def write_report(
    out: Path,
    *,
    quick: bool = False,
    executor: ExecutorSpec | None = None,
    only: tuple[str, ...] | None = None,
) -> Path:
    """Runs the scenarios into ``out/<name>/`` on ``executor`` (:mod:`envs.executor`; Ray, when
    asked, starts once for all of them) and writes ``out/README.md``; returns its path.

    With ``only``, just those scenarios run; the others' summaries are read back from their
    ``metrics.json`` (which must exist)."""
    executor = executor or ExecutorSpec()
    with ExitStack() as stack:
        if executor.uses_ray:
            stack.enter_context(ray_session(executor))
        return _write_report(out, quick, executor, only)


def _write_report(
    out: Path, quick: bool, executor: ExecutorSpec, only: tuple[str, ...] | None
) -> Path:
    options = {**(QUICK_OPTIONS if quick else FULL_OPTIONS), STEEP: steep_options(quick)}
    summaries: dict[str, dict[str, Any]] = {}
    seconds: dict[str, float] = {}
    for name in REPORT_RUNS:
        if only is not None and name not in only:
            metrics = out / name / "metrics.json"
            if not metrics.exists():
                raise ConfigError(f"{metrics} is missing: run the report without --only first")
            payload = json.loads(metrics.read_text())
            summaries[name] = payload["summary"]
            seconds[name] = float(payload.get("wall_s", math.nan))
            continue
        start = time.perf_counter()
        summaries[name] = scenario(run_scenario(name)).main(
            _parse(name, options[name], out, executor)
        )
        seconds[name] = time.perf_counter() - start
        _record_wall_time(out / name / "metrics.json", seconds[name])
    commands = {n: command(n, options[n], out) for n in REPORT_RUNS}
    stamps: list[tuple[str, Any]] = []
    for n in REPORT_RUNS:
        metrics = json.loads((out / n / "metrics.json").read_text())
        stamps.append((n, metrics.get("versions")))
        stamps += [(f"{n} (kept trials)", v) for v in metrics.get("kept_trials_versions", [])]
    text = render(summaries, commands, seconds, quick, out, provenance_lines(stamps))
    path = out / "README.md"
    write_text_atomic(path, text)
    return path


def _record_wall_time(path: Path, seconds: float) -> None:
    payload = json.loads(path.read_text())
    payload["wall_s"] = seconds
    write_json(path, payload)


def _pct(x: float | None) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.0f} %"


def _num(x: Any, fmt: str = ".2f", unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:{fmt}}{unit}"


def render(
    s: dict[str, dict[str, Any]],
    commands: dict[str, str],
    seconds: dict[str, float],
    quick: bool,
    out: Path,
    provenance: Sequence[str] = (),
) -> str:
    """The report's Markdown; ``provenance`` (:func:`provenance_lines`) goes under its title."""
    tr, push, drop, inc, ref, rob = (s[n] for n in SCENARIO_NAMES)
    rows = []
    for c in tr["per_slope"]:
        who = "stall timer (paper's rule)" if c["selector"] == "stall" else "slope ahead (ours)"
        rows.append(
            (
                f"Bound → trot, {who}, {c['slope_deg']:g}° inclined uneven course",
                "executed successfully (one run, 20°)" if c["selector"] == "stall" else "–",
                f"success {_pct(c['success_rate'])} of {c['trials']}; switched to trot in "
                f"{_pct(c['switched_rate'])}; {c['falls_within_2s_of_switch']} falls within 2 s "
                "of a "
                f"switch; onset → switch {_num(c['onset_to_switch_s_median'], '.2f', ' s')}; "
                f"climbed {_num(c['height_climbed_m_median'], '.2f', ' m')}",
                "transition",
            )
        )
    for c in tr["per_timer_20deg"]:
        rows.append(
            (
                f"Stall timer T = {c['window_s']:g} s, ε = {100 * c['epsilon_m']:g} cm, 20° course",
                "–",
                f"success {_pct(c['success_rate'])}, fired {_pct(c['switched_rate'])}, "
                f"falls {_pct(c['fall_rate'])}",
                "transition",
            )
        )
    for mode in ("trot", "stand"):
        if mode not in push:
            continue
        m = push[mode]
        by_dir = ", ".join(
            f"{d} {_pct(v)}"
            for d, v in m["paper_150N_0.1s_recovered_within_1.5s_by_direction"].items()
        )
        cells = [
            c
            for c in push["cells"]
            if c["mode"] == mode and c["force_n"] == 150.0 and c["duration_s"] == 0.1
        ]
        rec = [c["recovery_s_median"] for c in cells if math.isfinite(c["recovery_s_median"])]
        worst = _num(max(rec) if rec else None, ".2f", " s")
        doing = "trotting at 0.5 m/s" if mode == "trot" else "standing"
        rows.append(
            (
                f"Push 150 N for 0.1 s while {doing}",
                "recovered; 2 s, rising to 4.5 s at 150 N",
                f"recovered within 1.5 s: {by_dir}; median recovery {worst} (worst direction)",
                "push",
            )
        )
        rows.append(
            (
                f"Largest impulse recovered in ≥ 90 % of trials ({mode})",
                "150 N (duration not given)",
                f"{_num(m['largest_impulse_recovered_90pct_ns'], 'g', ' N·s')}",
                "push",
            )
        )
    for c in drop["per_height"]:
        if c["height_m"] in (0.8, 1.0, 1.2) or len(drop["per_height"]) == 1:
            rows.append(
                (
                    f"Drop from {100 * c['height_m']:.0f} cm (feet to ground), level and "
                    "±15° roll/pitch",
                    "survives up to 80 cm",
                    f"success {_pct(c['success_rate'])} of {c['trials']} "
                    f"(level {_pct(c['success_rate_level'])}); "
                    f"peak torque / limit {_num(c['peak_torque_ratio_median'])}; "
                    f"impact {_num(c['peak_impact_body_weights_median'], '.1f', ' × weight')}",
                    "drop",
                )
            )
    rows.append(
        (
            "Highest drop survived in ≥ 90 % of trials",
            "80 cm",
            _num(100 * drop["highest_survived_90pct_m"], ".0f", " cm"),
            "drop",
        )
    )
    for refname, best in inc["steepest"].items():
        rows.append(
            (
                f"Trot up / down inclined uneven terrain, {refname} reference",
                "climbs 20°",
                f"steepest ≥ 90 %: up {_num(best['steepest_up_90pct_deg'], 'g', '°')}, "
                f"down {_num(best['steepest_down_90pct_deg'], 'g', '°')}",
                "incline",
            )
        )
    for r in ref["per_model"]:
        rows.append(
            (
                f"Torso reference model: {r['model']} (sine ground, MPC 20 Hz)",
                "sine holds the set-point, constant drifts"
                if r["model"] in ("sine", "constant")
                else "–",
                f"height error RMS {_num(100 * r['height_error_rms_m'], '.1f', ' cm')}, "
                f"position error RMS {_num(100 * r['position_error_rms_m'], '.1f', ' cm')}, "
                f"final yaw {_num(r['final_abs_yaw_deg'], '.2f', '°')}, falls {r['falls']}",
                "reference",
            )
        )
    targets = [
        (
            "push 150 N / 0.1 s recovered within 1.5 s in ≥ 95 % from every direction (trot)",
            push.get("trot", {}).get("paper_150N_0.1s_target_met"),
        ),
        (
            "push 150 N / 0.1 s recovered within 1.5 s in ≥ 95 % from every direction (stand)",
            push.get("stand", {}).get("paper_150N_0.1s_target_met"),
        ),
        ("drop 100 cm survived in ≥ 90 %", drop["target_100cm_90pct_met"]),
        ("incline 30° climbed in trot", inc["target_30deg_up_met"]),
    ]
    targets += _robustness_targets(rob)
    targets += [
        (f"transition bound→trot ≥ 95 % on 20° over 20 seeds, no fall in a transition ({k})", v)
        for k, v in tr["target_20deg_95pct_met"].items()
    ]
    steep = _steep_cells(s[STEEP])
    policies = steep_policy_cells(s[STEEP]["per_slope"])
    targets += [
        (
            f"steep course {STEEP_SLOPE_DEG:g}°: the shipped policy succeeds in "
            f"≥ {100 * STEEP_SUCCESS_TARGET:.0f} % of {c['trials']} seeds",
            c["success_rate"] >= STEEP_SUCCESS_TARGET,
        )
        for c in policies
    ]
    lines = [
        "# The paper's experiments, reproduced",
        "",
        "Generated by `quadgait report` (`make report`); every number below comes from the",
        "scenario command in its row's last column, rerunnable as it stands. Protocols: "
        "`quadgait scenario NAME --help`.",
        *(["", *provenance] if provenance else []),
    ]
    if quick:
        lines += ["", "**Quick mode: tiny grids, a smoke test only. Not results.**"]
    lines += [
        "",
        f"Machine: {platform.machine()}, {platform.system()}; wall time per scenario: "
        + ", ".join(f"{n} {_num(seconds[n], '.0f', ' s')}" for n in REPORT_RUNS)
        + ".",
        "",
        "## Claims",
        "",
        "| claim | paper | ours | scenario |",
        "|---|---|---|---|",
    ]
    lines += [f"| {a} | {b} | {c} | [{d}](#{d}) |" for a, b, c, d in rows]
    lines += ["", "## Targets", "", "| target | met |", "|---|---|"]
    lines += [f"| {t} | {'yes' if ok else ('–' if ok is None else 'no')} |" for t, ok in targets]
    pictures = {
        "transition": ["trace.png", "success_vs_slope.png", "timer_sweep.png"],
        "push": ["success_vs_force.png", "pose_vs_force.png"],
        "drop": ["success_vs_height.png"],
        "incline": ["success_vs_slope.png"],
        "reference": ["torso_vs_time.png"],
        "robustness": ["robustness.png"],
        STEEP: ["trace.png", "success_vs_slope.png"],
    }
    for name in REPORT_RUNS:
        lines += ["", f"## {name}", "", f"`{commands[name]}`", ""]
        if name == "robustness":
            lines += _robustness_table(rob)
        if name == STEEP:
            lines += _steep_table(steep)
        lines += [f"![{name} {p}]({name}/{p})" for p in pictures[name] if (out / name / p).exists()]
    return "\n".join(lines) + "\n"


def _steep_cells(summary: dict[str, Any]) -> list[dict[str, Any]]:
    return [c for c in summary["per_slope"] if c["slope_deg"] == STEEP_SLOPE_DEG]


def _steep_table(cells: list[dict[str, Any]]) -> list[str]:
    """Per selector on the steep course: success, falls, how often it switched to trot."""
    from app.scenarios.transition import selector_label

    rows = [
        f"The paper's course at {STEEP_SLOPE_DEG:g}° (4 m flat, 4 m incline with 2 cm roughness, "
        "3 m plateau): the stall timer's bound falls before it stalls; a policy decides inside "
        "the Rust controller (`quadgait run --selector`'s runtime).",
        "",
        "| selector | success | falls | switched to trot | height climbed (median) |",
        "|---|---|---|---|---|",
    ]
    rows += [
        f"| {selector_label(c['selector'])} | {_pct(c['success_rate'])} of {c['trials']} | "
        f"{_pct(c['fall_rate'])} | {_pct(c['switched_rate'])} | "
        f"{_num(c['height_climbed_m_median'], '.2f', ' m')} |"
        for c in cells
    ]
    return [*rows, ""]


ROBUSTNESS_TARGETS: tuple[tuple[str, float, bool, str], ...] = (
    ("mass", 0.8, False, "mass −20 %"),
    ("mass", 1.2, False, "mass +20 %"),
    ("friction", 0.5, False, "μ = 0.5"),
    ("friction", 0.5, True, "μ = 0.5, the controller estimating μ from slips"),
    ("latency_ms", 10.0, False, "10 ms latency"),
    ("estimated_state", 1.0, False, "the estimated state"),
)
"""The issue's targets on the trot over the paper's course: ≥ 90 % under each on its own
(perturbation, level, whether the controller runs its friction estimate, label)."""


def _robustness_targets(rob: dict[str, Any]) -> list[tuple[str, bool | None]]:
    cells = {
        (c["perturbation"], c["level"], c.get("friction_estimate", False)): c["success_rate"]
        for c in rob["cells"]
        if c["course"] == "paper"
        and c["gait"] == "trot"
        and c.get("latency_compensation", True)
        and c.get("map", "exact") == "exact"  # the targets are on the course's own map
    }
    out: list[tuple[str, bool | None]] = []
    for name, level, estimate, label in ROBUSTNESS_TARGETS:
        rate_ = cells.get((name, level, estimate))
        out.append(
            (
                f"robustness: the trot on the paper's course ≥ 90 % with {label}",
                None if rate_ is None else rate_ >= rob["target"],
            )
        )
    return out


def _robustness_table(rob: dict[str, Any]) -> list[str]:
    """Success [%] per perturbation level (rows) and course × gait (columns)."""
    columns = sorted({(c["course"], c["gait"]) for c in rob["cells"]})
    rows: dict[tuple[str, float], dict[tuple[str, str], float]] = {}
    for c in rob["cells"]:
        name = c["perturbation"]
        if not c.get("latency_compensation", True):
            name += " (uncompensated)"
        if c.get("map", "exact") != "exact":
            name += f" ({c['map']} map)"
        if c.get("friction_estimate", False):
            name += " (friction estimate)"
        rows.setdefault((name, c["level"]), {})[(c["course"], c["gait"])] = c["success_rate"]
    head = "| perturbation | level | " + " | ".join(f"{c} {g}" for c, g in columns) + " |"
    lines = [head, "|---|---:|" + "---:|" * len(columns)]
    for (name, level), by in rows.items():
        cells = " | ".join(_pct(by.get(col)) for col in columns)
        lines.append(f"| {name} | {level:g} | {cells} |")
    lines += [
        "",
        "`latency_ms`: the controller is told the nominal delay and predicts the measured state "
        "forward by it (`latency_compensation_s`); rows marked *(uncompensated)* are the same "
        "cells run with `--no-latency-compensation`. `estimated_state`: the controller reads "
        "the torso position and velocity of the Kalman filter (`envs._core.StateEstimator`), "
        "with exact (0) or level-1 noisy (1) sensors; a stance leg whose odometry is off the "
        "predicted velocity by more than `--slip-speed` is left out of its update. Rows marked "
        "*(friction estimate)*: the controller lowers the μ it plans with (0.6) when loaded "
        "stance feet slide (`--friction-estimate`, `quadgait::friction`).",
    ]
    errors = [
        f"{c['course']} {c['gait']} level {c['level']:g}: "
        f"{c['velocity_rmse_mps_mean']:.3f} m/s, {100 * c['position_rmse_m_mean']:.1f} cm"
        for c in rob["cells"]
        if "velocity_rmse_mps_mean" in c
    ]
    if errors:
        lines += [
            "",
            "Estimate error (RMS over each trial, falls included; mean of the seeds), velocity "
            "and position: " + "; ".join(errors) + ".",
        ]
    below = rob.get("below_90", {})
    if below:
        lines += [
            "",
            "Below 90 %: "
            + "; ".join(
                f"{k} at {', '.join(f'{v:g}' for v in levels)}" for k, levels in below.items()
            )
            + ".",
        ]
    return [*lines, ""]
