"""The late-switch rescue: how much of the hindsight oracle's margin a selector that reacts could
reach.

The hindsight oracle (``training/hindsight.py``) saves the bound's falls by trotting the right
segment, chosen knowing how each run ends. A selector decides from what it senses, so the
question is how late it may decide. For each evaluation course of ``--family`` where the bound
fell at time T (its episode in the benchmark's ``results/bound/episodes.jsonl``), the same
course is run again, bounding until T − Δ and trotting from then on, for each Δ of ``--deltas``;
Δ = 0 replays the fall (a check that the episodes are the benchmark's). Per Δ: how many of the
falls reach the goal. Per course: how often its outcome flips between saved and fallen as Δ
grows (once is a window: too late, then in time, or in time, then trotting so long that the
trot falls too); a course that flips twice or more, saved at one Δ, fallen a quarter or half
a second either side, is chaotic there, and no selector can time its switch on it.

``python -m training.rescue --family mixed`` writes ``FAMILY.json`` (per course and Δ the
outcome, per Δ the share saved) and ``FAMILY.png`` into ``--out`` (default
``reports/selector/rescue``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from envs.errors import ConfigError
from envs.files import pyplot, savefig_atomic
from envs.gait_env import GaitVecEnv, make_config
from envs.provenance import write_result
from training.arms import resolve
from training.evaluate import GAITS

REPORT_DIR = Path(__file__).resolve().parent.parent / "reports" / "selector"
DELTAS: tuple[float, ...] = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 3.0)
"""How long before the fall the trot takes over [s]."""
DECISION_S = 0.25
"""The decision period of every benchmark arm [s]: the switch lands on a decision."""


def falls(episodes: Path, family_name: str) -> list[dict[str, Any]]:
    """The bound's fallen episodes of ``family_name`` in a benchmark ``episodes.jsonl``."""
    if not episodes.exists():
        raise ConfigError(
            f"{episodes} is missing: run `quadgait evaluate --selector bound --family "
            f"{family_name} --episodes 100 --out {episodes.parent}` first"
        )
    rows = [json.loads(line) for line in episodes.read_text().splitlines() if line.strip()]
    return [r for r in rows if r["family"] == family_name and r["fell"]]


def rescue(
    family_name: str, fallen: Sequence[dict[str, Any]], deltas: Sequence[float]
) -> list[dict[str, Any]]:
    """Per fallen episode, each Δ's rerun: reached the goal, fell, return."""
    arm = resolve("bound", family_name)
    config = make_config(
        "default", family=family_name, split="eval", gaits=GAITS, **arm.overrides()
    )
    out = []
    for episode in tqdm(fallen, desc=f"rescue on {family_name}", unit="course"):
        index, t_fall = int(episode["index"]), float(episode["time_s"])
        # The decision at which the trot is asked for: the last one at or before T − Δ.
        switch_at = [max(0, math.floor((t_fall - d) / DECISION_S + 1e-9)) for d in deltas]
        env = GaitVecEnv(len(deltas), config, seed=index, course_indices=[index] * len(deltas))
        ends: list[dict[str, Any] | None] = [None] * len(deltas)
        decision = 0
        while any(e is None for e in ends):
            gaits = ["bound" if decision < k else "trot" for k in switch_at]
            _, _, dones, infos = env.step(np.array([GAITS.index(g) for g in gaits]))
            for j in (int(k) for k in np.flatnonzero(dones)):
                if ends[j] is None:
                    info = infos[j]
                    ends[j] = {
                        "delta_s": deltas[j],
                        "reached_goal": bool(info["reached_goal"]),
                        "fell": bool(info["fell"]),
                        "return": float(info["episode"]["r"]),
                    }
            decision += 1
        env.close()
        out.append(
            {
                "index": index,
                "course_seed": int(episode["course_seed"]),
                "fall_time_s": t_fall,
                "bound_return": float(episode["return"]),
                "runs": ends,
                "flips": flips(ends),
            }
        )
    return out


def flips(runs: Sequence[dict[str, Any] | None]) -> int:
    """How often a course's outcome changes between saved and fallen along Δ > 0 (Δ = 0 is
    the replay)."""
    saved = [bool(r["reached_goal"]) for r in runs if r is not None and r["delta_s"] > 0]
    return sum(a != b for a, b in itertools.pairwise(saved))


def summarize(courses: Sequence[dict[str, Any]], deltas: Sequence[float]) -> dict[str, Any]:
    """Per Δ the share of the falls saved; how many Δ = 0 runs fell again (all, when the
    episodes are the benchmark's); the courses whose outcome flips twice or more."""
    n = len(courses)
    saved = {
        f"{d:g}": sum(c["runs"][j]["reached_goal"] for c in courses) / max(n, 1)
        for j, d in enumerate(deltas)
    }
    return {
        "falls": n,
        "saved_share": saved,
        "saved_by_some_delta": sum(
            any(r["reached_goal"] for r in c["runs"] if r["delta_s"] > 0) for c in courses
        ),
        "replayed": sum(
            c["runs"][j]["fell"] for c in courses for j, d in enumerate(deltas) if d == 0.0
        ),
        "chaotic": [c["index"] for c in courses if flips(c["runs"]) >= 2],
    }


def plot(summary: dict[str, Any], family_name: str, out: Path) -> Path:
    """``FAMILY.png``: the share of the bound's falls saved against Δ."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    deltas = [float(d) for d in summary["saved_share"]]
    ax.plot(deltas, [100 * v for v in summary["saved_share"].values()], "o-")
    ax.set_xlabel("trot from Δ before the bound's fall [s]")
    ax.set_ylabel("falls saved [%]")
    ax.set_ylim(0, 100)
    ax.set_title(f"{family_name}: {summary['falls']} falls of the bound")
    ax.grid(alpha=0.3)
    path = out / f"{family_name}.png"
    savefig_atomic(fig, path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m training.rescue", description=__doc__)
    parser.add_argument("--family", default="mixed")
    parser.add_argument("--deltas", nargs="+", type=float, default=list(DELTAS))
    parser.add_argument("--results", default=str(REPORT_DIR / "results"))
    parser.add_argument("--limit", type=int, default=None, help="the first N falls only")
    parser.add_argument("--out", default=str(REPORT_DIR / "rescue"))
    args = parser.parse_args(argv)
    if any(not (math.isfinite(d) and d >= 0.0) for d in args.deltas):
        raise ConfigError(f"--deltas must be finite and >= 0, got {args.deltas}")
    fallen = falls(Path(args.results) / "bound" / "episodes.jsonl", args.family)[: args.limit]
    courses = rescue(args.family, fallen, args.deltas)
    summary = summarize(courses, args.deltas)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"family": args.family, "summary": summary, "courses": courses}
    write_result(out / f"{args.family}.json", result)
    plot(summary, args.family, out)
    print(json.dumps(summary, indent=2))
    return result


if __name__ == "__main__":
    main()
