"""``reports/selector/README.md``: the gait-selection benchmark's tables and plots, from the
evaluations under ``reports/selector/results/`` (``python -m training.benchmark`` runs them;
``quadgait report selector`` only rewrites the report).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.controller import GAIT_SPEEDS
from envs.families import FAMILIES, HEADLINE_FAMILIES, family
from envs.files import pyplot, save_figure, write_text_atomic
from envs.provenance import provenance_lines
from training.arms import BASELINES, ORACLE_LEAD_M, SLOPE_LOOKAHEAD_M

MARGIN_TARGET = 0.15
GAIT_COLORS = {"bound": "tab:orange", "trot": "tab:blue"}


WIN_SUCCESS_SLACK = 0.02
WIN_TIME_CUT = 0.15
WIN_COT_CUT = 0.10
WIN_EQUAL_TIME = 0.05
WIN_GAP_CLOSED = 0.5
WIN_HELDOUT_SUCCESS = 0.9


def _win_rows(summaries: dict[str, dict[str, Any]], qualifying: Sequence[str]) -> list[str]:
    """The learned selector's win as stated before training (the PPO issue), per learned arm
    (pooled over seeds) on each family where the oracle clears its margin: success no lower
    than the stall timer's and the foothold arm's less 2 points; time to goal 15 % below the
    stall timer's, or cost of transport 10 % below it at equal time (within 5 %); half of the
    return gap between the best baseline and the oracle closed; on ``heldout``, success at
    least 90 % of the oracle's."""
    learned = [n for n in summaries if n not in BASELINES]
    needed = ("stall_timer", "footholds", "oracle")
    if not learned or not all(n in summaries for n in needed):
        return []
    rows = [
        "",
        "### The learned selector's win, stated before training",
        "",
        "On each family where the oracle clears its margin ("
        + (", ".join(qualifying) or "none")
        + "), the mean over seeds: success ≥ max(stall timer, footholds) − 2 points; time to goal "
        "≤ 85 % of the stall timer's, or CoT ≤ 90 % of it at equal time (±5 %); ≥ 50 % of the "
        "return gap from the best baseline to the oracle closed. On `heldout`: success ≥ 90 % of "
        "the oracle's.",
        "",
        "| learned | family | success (bar) | time to goal vs stall timer | CoT vs stall timer | "
        "gap closed | met |",
        "|---|---|---|---|---|---|---|",
    ]

    def fam_of(name: str, f: str) -> dict[str, Any] | None:
        entry: dict[str, Any] | None = summaries.get(name, {}).get("families", {}).get(f)
        return entry

    for name in learned:
        for f in qualifying:
            mine, stall, feet, orc = (fam_of(n, f) for n in (name, *needed))
            if mine is None or stall is None or feet is None or orc is None:
                continue
            bar = max(stall["success_rate"], feet["success_rate"]) - WIN_SUCCESS_SLACK
            ok_success = mine["success_rate"] >= bar
            t, t_ref = mine["time_to_goal_s_median"], stall["time_to_goal_s_median"]
            c, c_ref = mine["cost_of_transport_median"], stall["cost_of_transport_median"]
            t_ratio = t / t_ref if t is not None and t_ref else None
            c_ratio = c / c_ref if c is not None and c_ref else None
            ok_speed = t_ratio is not None and (
                t_ratio <= 1 - WIN_TIME_CUT
                or (
                    c_ratio is not None
                    and c_ratio <= 1 - WIN_COT_CUT
                    and abs(t_ratio - 1) <= WIN_EQUAL_TIME
                )
            )
            base = {
                n: e["return_mean"]
                for n in BASELINES
                if n != "oracle" and (e := fam_of(n, f)) is not None
            }
            best = max(base, key=lambda n: base[n])
            gap = orc["return_mean"] - base[best]
            closed = (mine["return_mean"] - base[best]) / gap if gap > 0 else None
            ok_gap = closed is not None and closed >= WIN_GAP_CLOSED
            met = ok_success and ok_speed and ok_gap
            if f == "heldout":
                ok_held = mine["success_rate"] >= WIN_HELDOUT_SUCCESS * orc["success_rate"]
                met = met and ok_held
            rows.append(
                f"| {name} | {f} | {100 * mine['success_rate']:.0f} % ({100 * bar:.0f} %) | "
                + ("–" if t_ratio is None else f"{100 * (t_ratio - 1):+.0f} %")
                + " | "
                + ("–" if c_ratio is None else f"{100 * (c_ratio - 1):+.0f} %")
                + " | "
                + ("–" if closed is None else f"{100 * closed:.0f} % (of {best} → oracle)")
                + f" | {'yes' if met else 'no'} |"
            )
        held = fam_of(name, "heldout"), fam_of("oracle", "heldout")
        if "heldout" not in qualifying and held[0] is not None and held[1] is not None:
            ok = held[0]["success_rate"] >= WIN_HELDOUT_SUCCESS * held[1]["success_rate"]
            rows.append(
                f"| {name} | heldout (success only) | {100 * held[0]['success_rate']:.0f} % "
                f"({100 * WIN_HELDOUT_SUCCESS * held[1]['success_rate']:.0f} %) | | | | "
                f"{'yes' if ok else 'no'} |"
            )
    return rows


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


def paired_delta(
    results: Path, name: str, reference: str, fam: str
) -> tuple[float, list[float] | None] | None:
    """Mean and interval of the per-course return difference ``name − reference`` on ``fam``
    (the evaluator's pairing: the same index, the same course); None without both."""
    from training.evaluate import bootstrap_ci

    mine = {e["index"]: e for e in _episodes(results, name) if e["family"] == fam}
    ref = {e["index"]: e for e in _episodes(results, reference) if e["family"] == fam}
    common = sorted(set(mine) & set(ref))
    if not common:
        return None
    diffs = [mine[k]["return"] - ref[k]["return"] for k in common]
    return float(np.mean(diffs)), bootstrap_ci(diffs)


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
    lines = ["## The rules' tuning (training seeds)", ""]
    for rule in ("stall_timer", "slope_rule", "footholds"):
        for fam, entry in tuned.get(rule, {}).items():
            chosen = ", ".join(
                f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                for k, v in entry["params"].items()
            )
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
    if not summaries:
        from envs.errors import ConfigError

        raise ConfigError(f"no evaluations under {results}: run `python -m training.benchmark`")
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
        "footholds on its map, with the search radius and the gait tuned on training seeds "
        "(below). The other arms run the family's default search (0.08 m): without any search "
        "both gaits fall on 7 of 16 paper courses, and no selector could choose around that.",
        f"- `oracle`: per segment, the gait with the higher mean return in the family's per-gait "
        f"map ([map/](map/)), asked for {ORACLE_LEAD_M:g} m before the segment.",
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
            if fam.headline:
                headline_margins.append((f, m))
            lines += [
                "",
                f"Oracle margin over the best fixed gait ({best_name}, return "
                f"{fixed[best_name]:.2f}): return {o:.2f}, **{100 * m:+.0f} %** (target "
                f"≥ {100 * MARGIN_TARGET:.0f} % on at least two families).",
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
                    lo, hi = delta[1] or (delta[0], delta[0])
                    lines.append(f"- {name}: {delta[0]:+.2f} [{lo:+.2f}, {hi:+.2f}]")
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
    met = sum(m >= MARGIN_TARGET for _, m in headline_margins)
    lines += [
        "## Acceptance",
        "",
        "| target | measured | met |",
        "|---|---|---|",
        "| oracle ≥ 15 % over the best fixed gait on ≥ 2 families | "
        + ", ".join(f"{f} {100 * m:+.0f} %" for f, m in headline_margins)
        + f" | {'yes' if met >= 2 else 'no'} |",
    ]
    lines += _wall_rows(wall)
    qualifying = [f for f, m in headline_margins if m >= MARGIN_TARGET]
    lines += _win_rows(summaries, qualifying)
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
