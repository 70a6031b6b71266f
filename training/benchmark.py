"""The whole gait-selection benchmark, step by step, each step skipped when its output exists
(``--force`` reruns; ``--families`` reruns those families and keeps the others' results): the
per-gait map of each mapped family, the rules' tuning on training
seeds, every baseline on every family's evaluation seeds, then the report.

``python -m training.benchmark`` (``make report-selector``) writes under ``reports/selector/``:
``map/F/``, ``tuned.json``, ``results/ARM/{summary.json, episodes.jsonl}``, ``README.md`` and
the plots.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections.abc import Sequence
from pathlib import Path

from envs.families import CONTROLLER_SOURCE, FAMILIES, TUNED_PATH, TUNING_FAMILIES
from envs.files import write_text_atomic
from policies import SHIPPED_DIR
from training import family_map, tune_rules
from training.arms import (
    BASELINES,
    CEILINGS,
    DEPLOYED,
    DEPLOYED_ARMS,
    MAP_DIR,
    REPORT_DIR,
    resolve,
)
from training.evaluate import run
from training.selector_report import write_report

MAPPED_FAMILIES: tuple[str, ...] = ("paper", "mixed", "gaps")
"""Families with a per-gait map of their own (``heldout`` reads ``mixed``'s)."""
CONTROLLER_FAMILIES: tuple[str, ...] = tuple(f for f in FAMILIES if f not in CONTROLLER_SOURCE)
"""Families whose controller is tuned on their own training seeds (``heldout`` runs
``mixed``'s)."""
DEPLOYED_FAMILIES: tuple[str, ...] = ("paper", "mixed", "heldout")
"""The families of the deployment rows."""
RESULTS_DIR = REPORT_DIR / "results"
WALL_PATH = RESULTS_DIR / "wall.json"
"""Per selector and family, the wall time of its last evaluation [s]."""


def main(argv: Sequence[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m training.benchmark", description=__doc__)
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per family")
    parser.add_argument("--map-episodes", type=int, default=8, help="training seeds per map cell")
    parser.add_argument("--tune-episodes", type=int, default=16, help="training seeds per point")
    parser.add_argument("--selectors", nargs="*", default=[*BASELINES, *CEILINGS])
    parser.add_argument("--families", nargs="+", default=list(FAMILIES))
    parser.add_argument("--profile", default="default")
    parser.add_argument("--force", action="store_true", help="rerun steps whose output exists")
    parser.add_argument(
        "--deployed",
        action="store_true",
        help="also the deployment rows: the baselines and the shipped policy on the perceived "
        "map and the estimated state, on paper, mixed and heldout",
    )
    parser.add_argument(
        "--keep-maps",
        action="store_true",
        help="with --force, keep the per-gait maps (their cells did not change)",
    )
    args = parser.parse_args(argv)
    force_maps = args.force and not args.keep_maps
    for fam in MAPPED_FAMILIES:
        out = MAP_DIR / fam
        if fam in args.families and (force_maps or not (out / "metrics.json").exists()):
            family_map.main(fam, out, args.map_episodes, args.profile)
    controlled = [f for f in CONTROLLER_FAMILIES if f in args.families]
    tuned = [f for f in TUNING_FAMILIES if f in args.families]
    if controlled and (args.force or not TUNED_PATH.exists()):
        # The controller first (every arm and the rules run on it), then the rules on it.
        common = ["--episodes", str(args.tune_episodes), "--profile", args.profile]
        tune_rules.main([*common, "--rules", "controller", "--families", *controlled])
        if tuned:
            rules = ["stall_timer", "slope_rule"]
            tune_rules.main([*common, "--rules", *rules, "--families", *tuned])
    runs = [(name, args.families) for name in args.selectors]
    if args.deployed:
        shipped = [f"{SHIPPED_DIR}{DEPLOYED}"] if (SHIPPED_DIR / "policy.json").exists() else []
        wanted = [f for f in DEPLOYED_FAMILIES if f in args.families]
        runs += [(name, wanted) for name in (*DEPLOYED_ARMS, *shipped)]
    for name, families in runs:
        out = RESULTS_DIR / Path(name).name
        if not args.force and (out / "summary.json").exists():
            continue
        arms = {f: resolve(name, f) for f in families}
        with tempfile.TemporaryDirectory() as tmp:
            fresh = run(arms, args.episodes, Path(tmp), profile=args.profile)
            merge_results(out, Path(tmp))
        wall = json.loads(WALL_PATH.read_text()) if WALL_PATH.exists() else {}
        per_family = wall.get(out.name, {})
        per_family.update({f: s["wall_s"] for f, s in fresh["families"].items()})
        wall[out.name] = per_family
        write_text_atomic(WALL_PATH, json.dumps(wall, indent=2) + "\n")
    return write_report(REPORT_DIR)


def merge_results(out: Path, fresh: Path) -> None:
    """Moves the evaluation in ``fresh`` into ``out``, keeping ``out``'s families that
    ``fresh`` did not evaluate (``--families`` reruns a subset)."""
    new = json.loads((fresh / "summary.json").read_text())
    lines = (fresh / "episodes.jsonl").read_text().splitlines()
    if (out / "summary.json").exists():
        old = json.loads((out / "summary.json").read_text())
        # A kept family keeps the versions it was made with (a report names the stale ones).
        kept = {
            f: {"versions": old.get("versions"), **v}
            for f, v in old["families"].items()
            if f not in new["families"]
        }
        new["families"] = {**kept, **new["families"]}
        old_lines = (out / "episodes.jsonl").read_text().splitlines()
        lines = [ln for ln in old_lines if ln and json.loads(ln)["family"] in kept] + lines
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "summary.json", json.dumps(new, indent=2, allow_nan=False) + "\n")
    write_text_atomic(out / "episodes.jsonl", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
