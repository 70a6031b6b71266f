"""The per-gait map of a benchmark family: every segment the family can draw (each kind, level
and direction, and flat ground), run alone by a fixed bound and a fixed trot, scored under the
family's own reward, controller and time limit. It says where the choice of gait matters and
which gait is best on each segment: the oracle's table (``training.arms``).

One cell is the one-segment family ``cell:KIND@LEVEL[:down]:FAMILY`` (2 m run-up, the segment,
flat ground past it; :func:`envs.families.cell_family`) evaluated with
:func:`training.evaluate.evaluate` on the family's TRAINING seeds (the oracle is a baseline:
nothing it reads comes from evaluation seeds). Per cell and gait: success rate, fall rate,
return mean, time to the goal and cost of transport (median over successes). The best gait of a
cell is the one with the higher return mean; ``matters`` marks cells where the two gaits'
returns differ by more than 1 (a fall costs 10).

``python -m training.gait_map --family F --out reports/selector/map/F`` writes
``metrics.json``, ``README.md`` and ``gait_map.png``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.controller import GAIT_SPEEDS
from envs.families import SegmentDraw, cell_name, family
from envs.files import pyplot, savefig_atomic, write_text_atomic
from envs.provenance import write_result
from training.arms import Arm
from training.evaluate import evaluate, summarize

GAITS: tuple[str, ...] = ("bound", "trot")
MATTERS_RETURN = 1.0
"""A cell where the gaits' mean returns differ by more than this is one where the choice
matters."""


def cells(family_name: str) -> list[SegmentDraw]:
    """The segments mapped: flat ground, then every draw of the family."""
    return [SegmentDraw("flat", 0.0), *family(family_name).segment_draws()]


def run_map(
    family_name: str, episodes: int, profile: str = "default", progress: bool = True
) -> dict[str, Any]:
    """Measures every cell; returns the summary (``cells`` and ``comparisons``)."""
    from tqdm import tqdm

    rows: list[dict[str, Any]] = []
    comparisons: list[dict[str, Any]] = []
    todo = cells(family_name)
    bar = tqdm(total=len(todo) * len(GAITS), desc=f"map {family_name}", disable=not progress)
    for draw in todo:
        name = cell_name(draw, family_name)
        by_gait: dict[str, dict[str, Any]] = {}
        for gait in GAITS:
            eps = evaluate(
                Arm(gait, "fixed", {"gait": gait}, start_gait=gait),
                name,
                episodes,
                profile=profile,
                split="train",
                progress=False,
            )
            s = summarize(eps)
            cell = {
                "key": draw.key,
                "kind": draw.kind,
                "level": draw.level,
                "descending": draw.descending,
                "gait": gait,
                **s,
            }
            rows.append(cell)
            by_gait[gait] = cell
            bar.update(1)
        b, t = by_gait["bound"], by_gait["trot"]
        best = "bound" if b["return_mean"] >= t["return_mean"] else "trot"
        comparisons.append(
            {
                "key": draw.key,
                "best_gait": best,
                "return_gap": abs(b["return_mean"] - t["return_mean"]),
                "matters": abs(b["return_mean"] - t["return_mean"]) > MATTERS_RETURN,
            }
        )
    bar.close()
    return {"cells": rows, "comparisons": comparisons}


def _fmt(v: Any, spec: str) -> str:
    return "–" if v is None else format(v, spec)


def table(summary: dict[str, Any]) -> str:
    """Markdown: one row per cell."""
    lines = [
        "| segment | bound success | bound return | bound time [s] | bound CoT | trot success "
        "| trot return | trot time [s] | trot CoT | best | matters |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    by = {(c["key"], c["gait"]): c for c in summary["cells"]}
    for comp in summary["comparisons"]:
        cols = [comp["key"]]
        for c in (by[(comp["key"], "bound")], by[(comp["key"], "trot")]):
            cols += [
                _fmt(c["success_rate"], ".0%"),
                _fmt(c["return_mean"], ".2f"),
                _fmt(c["time_to_goal_s_median"], ".1f"),
                _fmt(c["cost_of_transport_median"], ".2f"),
            ]
        cols += [comp["best_gait"], "yes" if comp["matters"] else ""]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, Any], out: Path, title: str) -> Path:
    """``gait_map.png``: each gait's mean return per cell, and the best gait."""
    plt = pyplot()
    comps = summary["comparisons"]
    by = {(c["key"], c["gait"]): c for c in summary["cells"]}
    keys = [c["key"] for c in comps]
    y = np.arange(len(keys))
    fig, ax = plt.subplots(figsize=(8, 0.28 * len(keys) + 1.5))
    for k, (gait, color) in enumerate((("bound", "tab:orange"), ("trot", "tab:blue"))):
        values = [by[(key, gait)]["return_mean"] for key in keys]
        success = [by[(key, gait)]["success_rate"] for key in keys]
        ax.barh(
            y + (k - 0.5) * 0.4,
            values,
            height=0.4,
            color=color,
            label=f"{gait} at {GAIT_SPEEDS[gait]:g} m/s",
        )
        for yi, v, s in zip(y, values, success, strict=True):
            ax.text(v, yi + (k - 0.5) * 0.4, f" {s:.0%}", va="center", fontsize=6)
    ax.set_yticks(y, keys, fontsize=7)
    ax.invert_yaxis()
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_xlabel("mean return of the one-segment course (labels: success rate)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "gait_map.png"
    savefig_atomic(fig, path, dpi=100)
    plt.close(fig)
    return path


def main(family_name: str, out: Path, episodes: int, profile: str) -> dict[str, Any]:
    """Runs the map of ``family_name`` and writes it into ``out``."""
    fam = family(family_name)
    start = time.perf_counter()
    summary = run_map(family_name, episodes, profile)
    wall = time.perf_counter() - start
    out.mkdir(parents=True, exist_ok=True)
    write_result(
        out / "metrics.json",
        {
            "scenario": "family_map",
            "family": family_name,
            "profile": profile,
            "episodes_per_cell": episodes,
            "wall_s": wall,
            "summary": summary,
        },
    )
    r = fam.reward
    title = f"per-gait map of family {family_name!r} ({profile} profile, {episodes} training seeds)"
    text = (
        f"# Per-gait map: family `{family_name}`\n\n"
        f"{fam.description}. Each segment alone (2 m run-up, the segment, flat past it), fixed "
        f"bound at {GAIT_SPEEDS['bound']:g} m/s and fixed trot at {GAIT_SPEEDS['trot']:g} m/s, "
        f"{episodes} training seeds per cell, the {profile} profile, the family's controller "
        f"(friction pyramid with {fam.controller.friction_faces} faces, foothold search "
        f"{fam.controller.foothold_search:g} m) and reward (progress {r.progress:g}/m, time "
        f"−{r.time:g}/s, energy −{r.energy:g}·E/(mg), fall −{r.fall:g}, switch −{r.switch:g}). "
        "Best: the gait with the higher mean return (the oracle's choice). Matters: the returns "
        f"differ by more than {MATTERS_RETURN:g}. Time and CoT: medians over successes. "
        f"Generated by `python -m training.gait_map --family {family_name} --episodes {episodes}`"
        f" in {wall:.0f} s.\n\n" + table(summary) + "\n![per-gait map](gait_map.png)\n"
    )
    write_text_atomic(out / "README.md", text)
    plot(summary, out, title)
    print(table(summary), end="")
    return summary


def cli(argv: Sequence[str] | None = None) -> None:
    """``python -m training.family_map FAMILY [--episodes N] [--out DIR]``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m training.family_map")
    parser.add_argument("family")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--profile", default="default")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else Path("reports/selector/map") / args.family
    main(args.family, out, args.episodes, args.profile)


if __name__ == "__main__":
    cli()
