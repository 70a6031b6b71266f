"""The whole gait-selection benchmark, step by step, each step skipped when its output exists
(``--force`` reruns): the per-gait map of each mapped family, the rules' tuning on training
seeds, every baseline on every family's evaluation seeds, then the report.

``python -m training.benchmark`` (``make report-selector``) writes under ``reports/selector/``:
``map/F/``, ``tuned.json``, ``results/ARM/{summary.json, episodes.jsonl}``, ``README.md`` and
the plots.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

from envs.families import FAMILIES
from training import family_map, tune_rules
from training.arms import BASELINES, MAP_DIR, REPORT_DIR, TUNED_PATH, resolve
from training.evaluate import run
from training.selector_report import write_report

MAPPED_FAMILIES: tuple[str, ...] = ("paper", "mixed", "gaps")
"""Families with a per-gait map of their own (``heldout`` reads ``mixed``'s)."""
RESULTS_DIR = REPORT_DIR / "results"


def main(argv: Sequence[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m training.benchmark", description=__doc__)
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per family")
    parser.add_argument("--map-episodes", type=int, default=8, help="training seeds per map cell")
    parser.add_argument("--tune-episodes", type=int, default=16, help="training seeds per point")
    parser.add_argument("--selectors", nargs="+", default=list(BASELINES))
    parser.add_argument("--families", nargs="+", default=list(FAMILIES))
    parser.add_argument("--profile", default="default")
    parser.add_argument("--force", action="store_true", help="rerun steps whose output exists")
    args = parser.parse_args(argv)
    for fam in MAPPED_FAMILIES:
        out = MAP_DIR / fam
        if args.force or not (out / "metrics.json").exists():
            family_map.main(fam, out, args.map_episodes, args.profile)
    if args.force or not TUNED_PATH.exists():
        tune_rules.main(["--episodes", str(args.tune_episodes), "--profile", args.profile])
    timings = {}
    for name in args.selectors:
        out = RESULTS_DIR / name
        if not args.force and (out / "summary.json").exists():
            continue
        arms = {f: resolve(name, f) for f in args.families}
        start = time.perf_counter()
        run(arms, args.episodes, out, profile=args.profile)
        timings[name] = time.perf_counter() - start
    if timings:
        path = RESULTS_DIR / "wall.json"
        old = json.loads(path.read_text()) if path.exists() else {}
        old.update(timings)
        path.write_text(json.dumps(old, indent=2) + "\n")
    return write_report(REPORT_DIR)


if __name__ == "__main__":
    main()
