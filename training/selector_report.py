"""``reports/selector/README.md``: the gait-selection benchmark's tables and plots, from the
evaluations under ``reports/selector/results/`` (``python -m training.benchmark`` runs them;
``quadgait report selector`` only rewrites the report).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.controller import GAIT_SPEEDS
from envs.families import FAMILIES, HEADLINE_FAMILIES, family
from envs.files import pyplot, save_figure, write_text_atomic
from envs.provenance import provenance_lines
from training.arms import BASELINES, CEILINGS, DEPLOYED, ORACLE_LEAD_M, SLOPE_LOOKAHEAD_M

MARGIN_TARGET = 0.15
"""The hindsight oracle's margin over the best fixed gait wanted on two headline families."""
MAP_MARGIN_TARGET = 0.10
"""The hindsight oracle's margin over the map oracle wanted on those families: the ceiling
stands clear of a selector that knows every segment's average outcome."""
GAIT_COLORS = {"bound": "tab:orange", "trot": "tab:blue"}
PAPER_REPORT_DIR = Path(__file__).resolve().parent.parent / "reports" / "paper"
"""The paper report, whose steep-course run holds the learned selector's steep clause."""

STEEP_SLOPE_DEG = 30.0
STEEP_SUCCESS_TARGET = 0.9
"""The shipped policy's success wanted on the steep course (the paper's course at 30°, run by
``quadgait report``'s ``steep`` run over 20 seeds)."""
DEPLOYMENT_SLACK = 0.05
"""A deployed arm's success may fall this far below its exact-map success (the target)."""
WIN_SUCCESS_SLACK = 0.02
WIN_GAP_CLOSED = {"mixed": 0.5, "heldout": 1 / 3}
"""Share of the return gap from the best baseline to the hindsight oracle a learned arm must
close, per family."""
WIN_SWITCH_FACTOR = 2.0
SYSTEMS: tuple[tuple[str, str], ...] = (
    ("stall_timer", "the paper's system: bound, trot for good once progress stalls"),
    ("footholds", "the paper's future work: foothold selection, the best single gait"),
)
"""The systems the project exists to compare, with the learned selector and both oracles."""


def _win_rows(
    summaries: dict[str, dict[str, Any]],
    results: Path,
    raw: dict[str, dict[str, Any]] | None = None,
) -> list[str]:
    """The learned selector's win as stated before training (the learned-selector issue), per
    learned arm pooled over its seeds, on ``mixed`` and ``heldout``: mean return above every
    baseline's (on ``mixed`` the paired difference to the best baseline with a 95 % interval
    above 0); success at least the best baseline's less 2 points; at least half (``mixed``) or
    a third (``heldout``) of the return gap from the best baseline to the hindsight oracle
    closed; switches per episode at most twice the hindsight oracle's."""
    learned = [n for n in summaries if n not in BASELINES and n not in CEILINGS]
    rows = ["", "## The learned selector's win, stated before training", ""]
    if not learned:
        return [*rows, "No learned arm has been evaluated under this protocol yet.", ""]
    rows += [
        "| learned | family | return (best baseline) | paired Δ to it | success (bar) | gap to "
        "hindsight closed (bar) | switches (≤ 2× hindsight) | met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in learned:
        for f, bar_closed in WIN_GAP_CLOSED.items():
            mine = summaries[name]["families"].get(f)
            ceiling = summaries.get("hindsight", {}).get("families", {}).get(f)
            base = _baselines(summaries, f)
            if mine is None or ceiling is None or not base:
                continue
            best, ok_return, bar = _against_baselines(mine, base)
            b = base[best]
            delta = paired_delta(results, name, best, f)
            ok_delta = f != "mixed" or (delta is not None and (delta[1] or [0, 0])[0] > 0)
            gap = ceiling["return_mean"] - b["return_mean"]
            closed = (mine["return_mean"] - b["return_mean"]) / gap if gap > 0 else None
            ok_closed = closed is not None and closed >= bar_closed
            ok_switch = mine["switches_mean"] <= WIN_SWITCH_FACTOR * ceiling["switches_mean"]
            met = ok_return and ok_delta and mine["success_rate"] >= bar and ok_closed and ok_switch
            rows.append(
                f"| {name} | {f} | {mine['return_mean']:.2f} ({best} {b['return_mean']:.2f}) | "
                + ("–" if delta is None else _delta_text(delta))
                + f" | {100 * mine['success_rate']:.0f} % ({100 * bar:.0f} %) | "
                + ("–" if closed is None else f"{100 * closed:.0f} %")
                + f" ({100 * bar_closed:.0f} %) | {mine['switches_mean']:.2f} "
                f"({WIN_SWITCH_FACTOR * ceiling['switches_mean']:.2f}) | {'yes' if met else 'no'} |"
            )
    rows += ["", "| clause | measured | met |", "|---|---|---|"]
    for name in learned:
        mine = summaries[name]["families"].get("paper")
        stall = summaries.get("stall_timer", {}).get("families", {}).get("paper")
        if mine is not None and stall is not None:
            ok = mine["return_mean"] >= stall["return_mean"]
            rows.append(
                f"| {name} on `paper`: return ≥ the stall timer's | {mine['return_mean']:.2f} "
                f"against {stall['return_mean']:.2f} | {'yes' if ok else 'no'} |"
            )
    rows += _steep_rows()
    rows += _shipped_rows(raw or {}, results)
    return [*rows, ""]


def _baselines(summaries: dict[str, dict[str, Any]], f: str) -> dict[str, dict[str, Any]]:
    """Each baseline's entry on family ``f``, for those evaluated there."""
    return {
        n: summaries[n]["families"][f]
        for n in BASELINES
        if n in summaries and f in summaries[n]["families"]
    }


def _against_baselines(
    mine: dict[str, Any], base: dict[str, dict[str, Any]]
) -> tuple[str, bool, float]:
    """Clauses 1 and 2 of the win against the baselines' entries ``base``: the best baseline by
    return, whether ``mine`` returns more than every one, and the success bar (the best
    baseline's success less :data:`WIN_SUCCESS_SLACK`)."""
    best = max(base, key=lambda n: base[n]["return_mean"])
    ok_return = all(mine["return_mean"] > e["return_mean"] for e in base.values())
    bar = max(e["success_rate"] for e in base.values()) - WIN_SUCCESS_SLACK
    return best, ok_return, bar


def _exact_twin(name: str, summaries: dict[str, Any], raw: dict[str, Any]) -> Any:
    """The exact-map evaluation of deployed arm ``name``: the same arm's, or for the shipped
    policy the benchmark arm it was copied from (its ``evaluation.json``)."""
    from policies import SHIPPED_DIR, SHIPPED_NAME

    base = name.removesuffix(DEPLOYED)
    if base in summaries:
        return summaries[base]
    evaluation = SHIPPED_DIR / "evaluation.json"
    if base in (SHIPPED_NAME, f"{SHIPPED_NAME}-rust") and evaluation.exists():
        return raw.get(json.loads(evaluation.read_text()).get("benchmark_arm"))
    return None


def _deployment_rows(
    deployed: dict[str, Any], summaries: dict[str, Any], raw: dict[str, Any]
) -> list[str]:
    """Each deployed arm (``NAME@deployed``: the perceived map and the estimated state) beside
    its exact-map row: success rates and the target, within 5 points."""
    if not deployed:
        return []
    rows = [
        "",
        "## Deployment: the perceived map and the estimated state",
        "",
        "Each arm as on the robot (`NAME@deployed`, `training.arms.DEPLOYMENT`): the controller "
        "plans on the map its height scans build and reads the IMU and encoders with the "
        "robustness scenario's level-1 noise, the torso's position and velocity from the state "
        "estimator; the selector reads the same. Same courses as the exact rows. Target: each "
        f"arm's success within {100 * DEPLOYMENT_SLACK:.0f} points of its exact-map success.",
        "",
        "| arm | family | success exact | success deployed | return exact | return deployed "
        "| within target |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for name, summary in deployed.items():
        twin = _exact_twin(name, summaries, raw)
        for f, d in summary["families"].items():
            e = None if twin is None else twin["families"].get(f)
            if e is None:
                rows.append(
                    f"| {name} | {f} | – | {100 * d['success_rate']:.0f} % | – | "
                    f"{d['return_mean']:.2f} | – |"
                )
                continue
            ok = d["success_rate"] >= e["success_rate"] - DEPLOYMENT_SLACK
            rows.append(
                f"| {name} | {f} | {100 * e['success_rate']:.0f} % | "
                f"{100 * d['success_rate']:.0f} % | {e['return_mean']:.2f} | "
                f"{d['return_mean']:.2f} | {'yes' if ok else 'no'} |"
            )
    return [*rows, ""]


def steep_policy_cells(per_slope: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The transition scenario's cells of a policy (an exported ``.safetensors``) on the
    steep course: what the steep clause judges."""
    return [
        c
        for c in per_slope
        if c["slope_deg"] == STEEP_SLOPE_DEG and Path(c["selector"]).suffix == ".safetensors"
    ]


def _steep_rows() -> list[str]:
    """The steep-course clause, from the paper report's run of it (``quadgait report --only
    steep``): the shipped policy's success at 30° over its seeds."""
    metrics = PAPER_REPORT_DIR / "steep" / "metrics.json"
    if not metrics.exists():
        return [f"| the steep course ({STEEP_SLOPE_DEG:g}°) | not run | – |"]
    rows = []
    for c in steep_policy_cells(json.loads(metrics.read_text())["summary"]["per_slope"]):
        ok = c["success_rate"] >= STEEP_SUCCESS_TARGET
        rows.append(
            f"| {Path(c['selector']).stem} on the steep course ({STEEP_SLOPE_DEG:g}°, "
            f"{c['trials']} seeds): success ≥ {100 * STEEP_SUCCESS_TARGET:.0f} % | "
            f"{100 * c['success_rate']:.0f} % | {'yes' if ok else 'no'} |"
        )
    return rows or [f"| the steep course ({STEEP_SLOPE_DEG:g}°) | no policy in the run | – |"]


def _shipped_rows(raw: dict[str, dict[str, Any]], results: Path) -> list[str]:
    """Clauses 1 and 2 for the shipped policy alone: the evaluated seed it was copied from."""
    from policies import SHIPPED_DIR, SHIPPED_NAME

    evaluation = SHIPPED_DIR / "evaluation.json"
    if not evaluation.exists():
        return []
    arm = json.loads(evaluation.read_text()).get("benchmark_arm")
    if arm not in raw:
        return []
    rows = []
    for f in WIN_GAP_CLOSED:
        mine = raw[arm]["families"].get(f)
        base = _baselines(raw, f)
        if mine is None or not base:
            continue
        best, ok_return, bar = _against_baselines(mine, base)
        ok_success = mine["success_rate"] >= bar
        rows.append(
            f"| shipped `{SHIPPED_NAME}` ({arm}) on `{f}`: return above every baseline, success "
            f"≥ the best less 2 points | {mine['return_mean']:.2f} ({best} "
            f"{base[best]['return_mean']:.2f}), {100 * mine['success_rate']:.0f} % "
            f"({100 * bar:.0f} %) | {'yes' if ok_return and ok_success else 'no'} |"
        )
    return rows


def _systems_rows(summaries: dict[str, dict[str, Any]], families: Sequence[str]) -> list[str]:
    """The top table: the paper's system, its future work, the learned selector (when one was
    evaluated) and both oracles, per headline family: mean return with its interval and
    success."""
    learned = [n for n in summaries if n not in BASELINES and n not in CEILINGS]
    names = [
        *SYSTEMS,
        *((n, "the learned selector (PPO), pooled over its seeds") for n in learned),
        ("oracle", "map oracle: per segment the per-gait map's gait"),
        ("hindsight", "hindsight oracle: per course the best plan (the ceiling)"),
    ]
    rows = [
        "## The systems compared",
        "",
        "Mean return over the evaluation courses [95 % interval] and success rate; every arm "
        "ran its family's controller (`controller` in each `summary.json`). A learned arm is "
        "pooled over its seeds (each seed's validation-best checkpoint), with the interquartile "
        "mean over seeds × courses and its stratified-bootstrap interval (rliable).",
        "",
        "| system | " + " | ".join(families) + " |",
        "|---|" + "---|" * len(families),
    ]
    for name, what in names:
        if name not in summaries:
            continue
        cells = []
        for f in families:
            e = summaries[name]["families"].get(f)
            cells.append(
                "–"
                if e is None
                else f"{_ci(e, 'return_mean', '.2f')}, {100 * e['success_rate']:.0f} %"
                + ("" if "return_iqm" not in e else f"; IQM {_ci(e, 'return_iqm', '.2f')}")
            )
        rows.append(f"| `{name}`: {what} | " + " | ".join(cells) + " |")
    return [*rows, ""]


def _wall_rows(wall: dict[str, Any]) -> list[str]:
    """The wall-time target's rows: the evaluations timed at this commit (``wall.json``: per
    selector and family), and the last full run when only some families were rerun."""
    timed = {k: v for k, v in wall.items() if not k.startswith("_") and k in BASELINES}
    rows = []
    families = sorted({f for v in timed.values() for f in v}, key=list(FAMILIES).index)
    if timed:
        total = sum(s for v in timed.values() for s in v.values())
        complete = set(families) == set(FAMILIES) and len(timed) == len(BASELINES)
        rows.append(
            f"| all baselines on all families ≤ 30 min on 2 cores | {total / 60:.1f} min for "
            f"{len(timed)} selectors on {', '.join(families)} ("
            + ", ".join(f"{k} {sum(v.values()) / 60:.1f}" for k, v in timed.items())
            + ") | "
            + (("yes" if total <= 1800 else "no") if complete else "partial rerun, see below")
            + " |"
        )
    if wall.get("_note"):
        rows.append(f"| (timing conditions) | {wall['_note']} | |")
    full = wall.get("_full_run")
    if full and not (timed and set(families) == set(FAMILIES)):
        rows.append(
            f"| the same, last full run (commit {full['commit']}, "
            f"{', '.join(full['families'])}) | {full['total_s'] / 60:.1f} min | "
            f"{'yes' if full['total_s'] <= 1800 else 'no'} |"
        )
    ceiling = wall.get("hindsight", {})
    if ceiling:
        total = sum(ceiling.values())
        rows.append(
            f"| the hindsight oracle within another 30 min | {total / 60:.1f} min ("
            + ", ".join(f"{f} {v / 60:.1f}" for f, v in ceiling.items())
            + f") | {'yes' if total <= 1800 else 'no'} |"
        )
    return rows


def _load(results: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for name in BASELINES:
        path = results / name / "summary.json"
        if path.exists():
            out[name] = json.loads(path.read_text())
    for path in sorted(results.glob("*/summary.json")):
        if path.parent.name not in out:
            out[path.parent.name] = json.loads(path.read_text())
    return out


def _stamps(raw: dict[str, dict[str, Any]]) -> list[tuple[str, Any]]:
    """Each row (arm × family) with the versions that made it: the family's own where a merge
    kept an older family (:func:`training.benchmark.merge_results`), else its summary's."""
    return [
        (f"{name} on {fam}", entry.get("versions", summary.get("versions")))
        for name, summary in raw.items()
        for fam, entry in summary["families"].items()
    ]


def _episodes(results: Path, name: str) -> list[dict[str, Any]]:
    path = results / name / "episodes.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _ci(s: dict[str, Any], key: str, spec: str, scale: float = 1.0) -> str:
    v, ci = s.get(key), s.get(f"{key}_ci")
    if v is None:
        return "–"
    text = format(v * scale, spec)
    if ci:
        text += f" [{format(ci[0] * scale, spec)}, {format(ci[1] * scale, spec)}]"
    return text


def margin(oracle: float, best: float) -> float:
    """The oracle's margin over the best fixed gait, relative to the best fixed gait's return
    (its magnitude: a negative best return is a real baseline too)."""
    return (oracle - best) / max(abs(best), 1e-9)


SEED_SEPARATOR = "-seed"
"""A learned arm's results folder is ``NAME-seedS``; its seeds are pooled into one row."""
POOLED_KEYS = (
    "success_rate",
    "fall_rate",
    "time_to_goal_s_median",
    "cost_of_transport_median",
    "return_mean",
    "switches_mean",
)


def pool_seeds(summaries: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``summaries`` with every ``NAME-seedS`` group replaced by one ``NAME (k seeds)`` entry:
    per family the mean over seeds of each metric, its interval a bootstrap over the seeds'
    values (over episodes, as for the baselines, when there is one seed)."""
    from training.evaluate import bootstrap_ci

    groups: dict[str, list[str]] = {}
    out: dict[str, dict[str, Any]] = {}
    for name in summaries:
        if SEED_SEPARATOR in name:
            groups.setdefault(name.split(SEED_SEPARATOR)[0], []).append(name)
        else:
            out[name] = summaries[name]
    for group, names in groups.items():
        fams: dict[str, Any] = {}
        for fam in summaries[names[0]]["families"]:
            rows = [summaries[n]["families"][fam] for n in names if fam in summaries[n]["families"]]
            entry: dict[str, Any] = {
                "selector": f"{group} ({len(rows)} seeds)",
                "episodes": sum(r["episodes"] for r in rows),
            }
            for key in POOLED_KEYS:
                values = [r[key] for r in rows if r[key] is not None]
                entry[key] = float(np.mean(values)) if values else None
                if len(values) >= 2:
                    entry[f"{key}_ci"] = bootstrap_ci(values)
                elif len(rows) == 1:
                    entry[f"{key}_ci"] = rows[0].get(f"{key}_ci")
            fams[fam] = entry
        out[f"{group} ({len(names)} seeds)"] = {**summaries[names[0]], "families": fams}
    return out


def seed_iqm(
    results: Path, group: str, fam: str, reps: int = 2000
) -> tuple[float, list[float]] | None:
    """The interquartile mean of a learned arm's returns on ``fam`` over its seeds × the courses
    every seed ran, with rliable's stratified-bootstrap 95 % interval (seeds resampled within each
    course), as RL papers report a learned result; None below two seeds."""
    from rliable import library as rly
    from rliable import metrics

    seeds = sorted(p.name for p in results.glob(f"{group}{SEED_SEPARATOR}*") if p.is_dir())
    per_seed = [_returns_by_course(results, seed, fam) for seed in seeds]
    per_seed = [r for r in per_seed if r]
    if len(per_seed) < 2:
        return None
    common = sorted(set.intersection(*(set(r) for r in per_seed)))
    scores = np.array([[r[k] for k in common] for r in per_seed])  # (seeds, courses)
    with warnings.catch_warnings():  # arch, under rliable, warns of its own future API
        warnings.simplefilter("ignore", FutureWarning)
        point, interval = rly.get_interval_estimates(
            {group: scores},
            lambda x: np.array([metrics.aggregate_iqm(x)]),
            reps=reps,
            random_state=np.random.RandomState(0),  # reproducible reports
        )
    return float(point[group][0]), [float(interval[group][0, 0]), float(interval[group][1, 0])]


def _moving_mean(y: np.ndarray, width: int) -> np.ndarray:
    """Mean over a centred window of ``width`` points, shrunk at the ends (no zero padding,
    which would drag a curve's first and last points towards 0)."""
    half = width // 2
    return np.array([y[max(0, i - half) : i + half + 1].mean() for i in range(len(y))])


def plot_learning_curves(training: Path, out: Path) -> Path | None:
    """``learning_curves.png``: per learned arm, the training return (mean over seeds, band from
    the lowest to the highest seed) against decisions, from ``training/NAME/seed-S.csv``. A seed
    with no ended training episode yet (a short run) has no curve; with none at all, no plot."""
    import csv

    curves_of: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for group in sorted(p for p in training.glob("*") if p.is_dir()):
        for path in sorted(group.glob("seed-*.csv")):
            with path.open() as f:
                rows = [r for r in csv.DictReader(f) if r["return_mean"]]
            if rows:
                curves_of.setdefault(group.name, []).append(
                    (
                        np.array([float(r["decisions"]) for r in rows]),
                        np.array([float(r["return_mean"]) for r in rows]),
                    )
                )
    if not curves_of:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for name, curves in curves_of.items():
        grid = np.linspace(0, min(x[-1] for x, _ in curves), 50)
        ys = np.array([np.interp(grid, x, _moving_mean(y, 5)) for x, y in curves])
        ax.plot(grid, ys.mean(axis=0), label=f"{name} ({len(ys)} seeds)")
        ax.fill_between(grid, ys.min(axis=0), ys.max(axis=0), alpha=0.25)
    ax.set_xlabel("decisions")
    ax.set_ylabel("training episode return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, out / "learning_curves.png")


def _delta_text(delta: tuple[float, list[float] | None]) -> str:
    """A paired difference with its interval, ``+0.12 [-0.03, +0.27]``."""
    lo, hi = delta[1] or (delta[0], delta[0])
    return f"{delta[0]:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def paired_delta(
    results: Path, name: str, reference: str, fam: str
) -> tuple[float, list[float] | None] | None:
    """Mean and interval of the per-course return difference ``name − reference`` on ``fam``
    (the evaluator's pairing: the same index, the same course); None without both."""
    from training.evaluate import bootstrap_ci

    mine = _returns_by_course(results, name, fam)
    ref = _returns_by_course(results, reference, fam)
    common = sorted(set(mine) & set(ref))
    if not common:
        return None
    diffs = [mine[k] - ref[k] for k in common]
    return float(np.mean(diffs)), bootstrap_ci(diffs)


def _returns_by_course(results: Path, name: str, fam: str) -> dict[int, float]:
    """Course index → return of arm ``name`` on ``fam``; for a pooled learned arm
    (``NAME (k seeds)``), the mean over its seeds on each course (the pooled arm's paired
    comparison: every seed counts, none is picked)."""
    if name.endswith(" seeds)"):
        group = name.rsplit(" (", 1)[0]
        seeds = sorted(p.name for p in results.glob(f"{group}{SEED_SEPARATOR}*") if p.is_dir())
        per_seed = [_returns_by_course(results, seed, fam) for seed in seeds]
        common = set.intersection(*(set(r) for r in per_seed)) if per_seed else set()
        return {k: float(np.mean([r[k] for r in per_seed])) for k in common}
    return {e["index"]: e["return"] for e in _episodes(results, name) if e["family"] == fam}


def _results_table(summaries: dict[str, dict[str, Any]], fam: str) -> list[str]:
    lines = [
        "| selector | success % | time to goal [s] | CoT | return | switches | falls % |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, summ in summaries.items():
        s = summ["families"].get(fam)
        if s is None:
            continue
        lines.append(
            f"| {s.get('selector', name)} | {_ci(s, 'success_rate', '.0f', 100)} "
            f"| {_ci(s, 'time_to_goal_s_median', '.1f')} "
            f"| {_ci(s, 'cost_of_transport_median', '.2f')} "
            f"| {_ci(s, 'return_mean', '.2f')} | {_ci(s, 'switches_mean', '.2f')} "
            f"| {_ci(s, 'fall_rate', '.0f', 100)} |"
        )
    return lines


def plot_returns(summaries: dict[str, dict[str, Any]], families: list[str], out: Path) -> Path:
    """``returns.png``: each selector's mean return with its interval, one panel per family."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(families), figsize=(4.2 * len(families), 3.6), squeeze=False)
    names = list(summaries)
    for ax, fam in zip(axes[0], families, strict=True):
        for k, name in enumerate(names):
            s = summaries[name]["families"].get(fam)
            if s is None or s["return_mean"] is None:
                continue
            lo, hi = s["return_mean_ci"] or (s["return_mean"], s["return_mean"])
            ax.errorbar(
                k,
                s["return_mean"],
                yerr=[[s["return_mean"] - lo], [hi - s["return_mean"]]],
                fmt="o",
                capsize=4,
            )
            ax.text(k, hi, f"{s['success_rate']:.0%}", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{fam}", fontsize=10)
        ax.set_ylabel("mean return (95 % CI); labels: success")
        ax.grid(alpha=0.3)
    return save_figure(fig, out / "returns.png")


def plot_traces(results: Path, names: list[str], families: list[str], out: Path) -> Path:
    """``traces.png``: for the first evaluation course of each family, the terrain profile and
    the gait each selector ran along x."""
    plt = pyplot()
    fig, axes = plt.subplots(len(families), 1, figsize=(11, 2.6 * len(families)), squeeze=False)
    episodes = {n: _episodes(results, n) for n in names}
    for ax, fam_name in zip(axes[:, 0], families, strict=True):
        fam = family(fam_name)
        from envs.batch import course_seed

        seed = course_seed("eval", 0)
        terrain = fam.course(seed)[0].build()
        xs = np.linspace(-0.5, fam.length_m, 600)
        zs = terrain.height(np.column_stack((xs, np.zeros_like(xs))), outside="clamp")
        ax.fill_between(xs, zs.min() - 0.3, zs, color="0.85")
        ax.plot(xs, zs, color="0.4", lw=1)
        top = float(zs.max()) + 0.25
        for k, name in enumerate(names):
            ep = next(
                (e for e in episodes[name] if e["family"] == fam_name and e["index"] == 0), None
            )
            if ep is None:
                continue
            y = top + 0.18 * k
            trace = ep["trace"]
            end = ep["distance_m"] + (trace[0][0] if trace else 0.0)
            for j, (x0, gait) in enumerate(trace):
                x1 = trace[j + 1][0] if j + 1 < len(trace) else end
                ax.plot(
                    [x0, x1], [y, y], color=GAIT_COLORS.get(gait, "k"), lw=5, solid_capstyle="butt"
                )
            mark = "✓" if ep["success"] else ("fell" if ep["fell"] else "timeout")
            ax.text(-0.6, y, name, ha="right", va="center", fontsize=7)
            ax.text(end + 0.1, y, mark, va="center", fontsize=7)
        ax.set_xlim(-3.0, fam.length_m + 1.0)
        ax.set_ylabel("z [m]")
        ax.set_title(
            f"{fam_name}, evaluation course 0 (seed {seed}): orange bound, blue trot", fontsize=9
        )
    axes[-1, 0].set_xlabel("x [m]")
    return save_figure(fig, out / "traces.png")


def _tuned_section(tuned: dict[str, Any]) -> list[str]:
    lines = ["## The tuning on training seeds (the controller, then the rules)", ""]
    for rule in ("controller", "stall_timer", "slope_rule", "footholds"):
        for fam, entry in tuned.get(rule, {}).items():
            chosen = ", ".join(
                f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                for k, v in entry["params"].items()
            )
            if "sweep" not in entry:  # chosen by another sweep (the foothold arm's gait)
                lines += [f"**{rule} on {fam}**: {chosen} ({entry.get('from', 'given')}).", ""]
                continue
            lines.append(
                f"**{rule} on {fam}** ({entry['episodes']} training seeds per point): "
                f"chosen {chosen}."
            )
            lines.append("")
            keys = [
                k
                for k in entry["sweep"][0]["params"]
                if k not in ("grace_s", "hysteresis_deg", "hold_s")
            ]
            lines.append("| " + " | ".join(keys) + " | success % | return |")
            lines.append("|" + "---:|" * (len(keys) + 2))
            for p in entry["sweep"]:
                vals = " | ".join(
                    f"{p['params'][k]:g}"
                    if isinstance(p["params"][k], float)
                    else str(p["params"][k])
                    for k in keys
                )
                lines.append(f"| {vals} | {100 * p['success_rate']:.0f} | {p['return_mean']:.2f} |")
            lines.append("")
    return lines


def write_report(out: Path) -> Path:
    """Writes ``out/README.md`` and the plots from ``out/results/``; returns the README."""
    results = out / "results"
    raw = _load(results)
    summaries = pool_seeds(raw)
    for name, summary in summaries.items():
        if name.endswith(" seeds)"):
            for fam, entry in summary["families"].items():
                iqm = seed_iqm(results, name.rsplit(" (", 1)[0], fam)
                if iqm is not None:
                    entry["return_iqm"], entry["return_iqm_ci"] = iqm
    if not summaries:
        from envs.errors import ConfigError

        raise ConfigError(f"no evaluations under {results}: run `python -m training.benchmark`")
    # Deployed arms get a section of their own, beside their exact rows, not rows among them.
    deployed = {n: v for n, v in summaries.items() if DEPLOYED in n}
    summaries = {n: v for n, v in summaries.items() if DEPLOYED not in n}
    found = {f for s in summaries.values() for f in s["families"]}
    families = [f for f in FAMILIES if f in found] + sorted(found - set(FAMILIES))
    tuned_path = out / "tuned.json"
    tuned = json.loads(tuned_path.read_text()) if tuned_path.exists() else {}
    wall_path = results / "wall.json"
    wall = json.loads(wall_path.read_text()) if wall_path.exists() else {}
    any_summary = next(iter(summaries.values()))
    profile = any_summary.get("profile", "default")
    episodes = any_summary.get("episodes_per_family")
    lines = [
        "# Gait-selection benchmark",
        "",
        f"Every selector on the same evaluation courses of each family ({episodes} per family, "
        f"paired by course index), the {profile} profile, each gait at its nominal speed (bound "
        f"{GAIT_SPEEDS['bound']:g} m/s, trot {GAIT_SPEEDS['trot']:g} m/s), decisions every 0.25 s. "
        "Intervals: 95 % percentile bootstrap over episodes. Generated by "
        "`python -m training.benchmark` (`make report-selector`); one arm alone: "
        "`quadgait evaluate --selector NAME --family F --episodes 100 --out DIR`.",
        *["", *provenance_lines(_stamps(raw))],
        "",
        *_systems_rows(summaries, [f for f in families if f in HEADLINE_FAMILIES] or families),
        "## Families",
        "",
        "| family | courses | goal [m] | time limit [s] | reward | controller | headline |",
        "|---|---|---:|---:|---|---|---|",
    ]
    for f in families:
        fam = family(f)
        r = fam.reward
        lines.append(
            f"| {f} | {fam.description} | {fam.goal_x:g} | {fam.time_limit_s:g} | progress "
            f"{r.progress:g}/m, time −{r.time:g}/s, energy −{r.energy:g}·E/(mg), fall −{r.fall:g}, "
            f"switch −{r.switch:g} | {fam.controller.friction_faces}-face pyramid, foothold search "
            f"{fam.controller.foothold_search:g} m | {'yes' if fam.headline else 'no (reported)'} |"
        )
    lines += [
        "",
        "Nothing was trained or tuned on `heldout`: the rules use the parameters tuned on "
        "`mixed`, and the oracle reads `mixed`'s per-gait map (every segment `heldout` draws is "
        "one of `mixed`'s). The map and the tuning use training seeds only.",
        "",
        "## Selectors",
        "",
        "- `trot`, `bound`: a fixed gait.",
        "- `stall_timer`: the paper's rule: bound; when the torso's progress over T falls below "
        "ε, trot for good. (T, ε) tuned per family (below).",
        f"- `slope_rule`: trot while the map's slope over the next {SLOPE_LOOKAHEAD_M:g} m is "
        "steeper than a threshold (tuned), bound again 5° below it after 1 s.",
        "- `footholds`: the paper's future work: no switching; the controller chooses safe "
        "footholds on its map; the better single gait on the family's controller, chosen on "
        "training seeds (below).",
        f"- `oracle`: per segment, the gait with the higher mean return in the family's per-gait "
        f"map ([map/](map/)), asked for {ORACLE_LEAD_M:g} m before the segment.",
        "- `hindsight`: the ceiling: per course, the best return of every per-segment plan "
        f"(each segment in trot or bound, asked for {ORACLE_LEAD_M:g} m before it, flat ground "
        "in the flat gait) and both fixed gaits (`training/hindsight.py`; its plan per course "
        "in `results/hindsight/episodes.jsonl`).",
        "",
        "Every arm runs its family's controller, in training and evaluation alike: the friction "
        "pyramid and the foothold search radius chosen on training seeds (`python -m "
        "training.tune_rules --rules controller`, below), the condensed MPC. Every episode "
        "starts from the same state; the first decision picks the first gait at no cost.",
        "",
    ]
    headline_margins = []
    for f in families:
        fam = family(f)
        lines += [f"## {f}" + ("" if fam.headline else " (reported, not in any headline)"), ""]
        lines += _results_table(summaries, f)
        fixed = {
            n: summaries[n]["families"][f]["return_mean"]
            for n in ("trot", "bound")
            if n in summaries and f in summaries[n]["families"]
        }
        if "oracle" in summaries and f in summaries["oracle"]["families"] and fixed:
            best_name = max(fixed, key=lambda n: fixed[n])
            o = summaries["oracle"]["families"][f]["return_mean"]
            m = margin(o, fixed[best_name])
            h_entry = summaries.get("hindsight", {}).get("families", {}).get(f)
            h = None if h_entry is None else margin(h_entry["return_mean"], fixed[best_name])
            over_map = None if h_entry is None else margin(h_entry["return_mean"], o)
            if fam.headline:
                headline_margins.append((f, over_map, h))
            lines += [
                "",
                f"Margins over the best fixed gait ({best_name}, return {fixed[best_name]:.2f}): "
                f"map oracle {o:.2f}, **{100 * m:+.0f} %**"
                + (
                    ""
                    if h_entry is None or h is None
                    else f"; hindsight oracle {h_entry['return_mean']:.2f}, **{100 * h:+.0f} %**"
                    f" ({h_entry.get('search', {}).get('episodes_run', '?')} episodes run, "
                    f"{h_entry.get('search', {}).get('episodes_shared', '?')} shared)"
                )
                + ".",
            ]
            lines += [
                "",
                f"Paired return difference to `{best_name}` on the same courses "
                "(mean over episodes, 95 % bootstrap interval):",
                "",
            ]
            for name in summaries:
                delta = paired_delta(results, name, best_name, f)
                if delta is not None and name != best_name:
                    lines.append(f"- {name}: {_delta_text(delta)}")
            beats = [
                r
                for r in ("stall_timer", "slope_rule")
                if r in summaries
                and f in summaries[r]["families"]
                and all(summaries[r]["families"][f]["return_mean"] > v for v in fixed.values())
            ]
            lines += [
                "",
                "Rules that beat both fixed gaits here: " + (", ".join(beats) or "none") + ".",
            ]
        lines.append("")
    met_h = sum(h is not None and h >= MARGIN_TARGET for _, _, h in headline_margins)
    met_m = sum(
        h is not None and h >= MARGIN_TARGET and m is not None and m >= MAP_MARGIN_TARGET
        for _, m, h in headline_margins
    )
    lines += [
        "## Acceptance",
        "",
        "| target | measured | met |",
        "|---|---|---|",
        f"| hindsight oracle ≥ {100 * MARGIN_TARGET:.0f} % over the best fixed gait on ≥ 2 "
        "headline families | "
        + ", ".join(
            f"{f} " + ("–" if h is None else f"{100 * h:+.0f} %") for f, _, h in headline_margins
        )
        + f" | {'yes' if met_h >= 2 else 'no'} |",
        f"| and ≥ {100 * MAP_MARGIN_TARGET:.0f} % over the map oracle on those families | "
        + ", ".join(
            f"{f} " + ("–" if m is None else f"{100 * m:+.0f} %") for f, m, _ in headline_margins
        )
        + f" | {'yes' if met_m >= 2 else 'no'} |",
    ]
    lines += _wall_rows(wall)
    lines += _win_rows(summaries, results, raw)
    lines += _deployment_rows(deployed, summaries, raw)
    lines += ["", "![returns](returns.png)", "", "![traces](traces.png)", ""]
    lines += _tuned_section(tuned)
    lines += ["## Per-gait maps", ""]
    for f in ("paper", "mixed", "gaps"):
        if (out / "map" / f / "README.md").exists():
            lines.append(f"- [{f}](map/{f}/README.md)")
    lines.append("")
    plot_returns(summaries, families, out)
    headline = [f for f in families if f in HEADLINE_FAMILIES] or families
    plot_traces(
        results, [n for n in raw if SEED_SEPARATOR not in n or n.endswith("-seed0")], headline, out
    )
    if plot_learning_curves(out / "training", out) is not None:
        lines += ["## Learning curves", "", "![learning curves](learning_curves.png)", ""]
    path = out / "README.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path
