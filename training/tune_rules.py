"""Tunes, on each tuning family's TRAINING seeds, the family's controller and the rule
baselines: ``controller`` sweeps the foothold search radius with both fixed gaits and keeps the
radius of the best mean return over the two gaits (a choice of the controller, the same for
every arm; the foothold arm's gait is then the better fixed gait on it); the stall timer's
(T, ε) and the slope rule's threshold, each over a grid, the best mean return kept. The held-out
family is never tuned on: it uses the ``mixed`` family's values (``training.arms.tuned``).

``python -m training.tune_rules [--episodes 16] [--families paper mixed]`` writes
``reports/selector/tuned.json``: per rule and family the chosen parameters and the whole sweep
(each grid point's success rate and mean return, on training seeds 0 … episodes − 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from envs.executor import (
    ExecutorSpec,
    add_executor_arguments,
    all_succeeded,
    ray_session,
    run_trials,
    spec_from_args,
)
from envs.families import TUNED_PATH
from envs.provenance import write_result
from training.arms import resolve, with_overrides
from training.evaluate import EvaluationChunk, chunk_episodes, summarize

STALL_WINDOWS_S: tuple[float, ...] = (0.5, 1.0)
STALL_SPEEDS_MPS: tuple[float, ...] = (0.2, 0.4, 0.6)
"""ε = speed × T: the timer fires when the torso's mean speed over T falls below this (the
bound runs at 1 m/s, the trot at 0.5)."""
SLOPE_THRESHOLDS_DEG: tuple[float, ...] = (10.0, 15.0, 20.0, 24.0)
FOOTHOLD_RADII_M: tuple[float, ...] = (0.08, 0.12, 0.16, 0.2)
"""The controller's foothold search radii swept (0.2 m is the controller's largest)."""


def grid(rule: str) -> list[dict[str, Any]]:
    """The parameters swept for ``rule``."""
    if rule == "stall_timer":
        return [
            {"window_s": w, "epsilon_m": round(v * w, 4)}
            for w in STALL_WINDOWS_S
            for v in STALL_SPEEDS_MPS
        ]
    if rule == "slope_rule":
        return [{"threshold_deg": t} for t in SLOPE_THRESHOLDS_DEG]
    if rule == "footholds":
        return [{"gait": "bound"}, {"gait": "trot"}]
    raise ValueError(rule)


def controller_sweep(
    family_name: str, episodes: int, profile: str, executor: ExecutorSpec | None = None
) -> dict[str, Any]:
    """Both fixed gaits at every radius of :data:`FOOTHOLD_RADII_M` on ``family_name``'s
    training seeds; the radius of the best mean return over the two gaits, and the better gait
    there (the foothold arm's)."""
    chunks = [
        EvaluationChunk(
            dataclasses.replace(resolve(gait, family_name), env_overrides={"foothold_search": r}),
            family_name,
            episodes,
            0,
            profile,
            None,
            "train",
        )
        for r in FOOTHOLD_RADII_M
        for gait in ("trot", "bound")
    ]
    records = run_trials(
        grid_point,
        chunks,
        executor=executor or ExecutorSpec(workers=1),
        desc=f"controller on {family_name}",
    )
    points = all_succeeded(records, f"tuning the controller on {family_name}")
    for chunk, p in zip(chunks, points, strict=True):
        p["params"] = {
            "foothold_search_m": chunk.arm.env_overrides["foothold_search"],
            **p["params"],
        }
        print(f"  controller {family_name} {p['params']}: success {p['success_rate']:.2f}, "
              f"return {p['return_mean']:.2f}", flush=True)  # fmt: skip
    by_radius = {
        r: [p for p in points if p["params"]["foothold_search_m"] == r] for r in FOOTHOLD_RADII_M
    }
    radius = max(FOOTHOLD_RADII_M, key=lambda r: sum(p["return_mean"] for p in by_radius[r]))
    gait = max(by_radius[radius], key=lambda p: p["return_mean"])["params"]["gait"]
    return {
        "params": {"foothold_search_m": radius},
        "footholds_gait": gait,
        "episodes": episodes,
        "split": "train",
        "sweep": points,
    }


def grid_point(chunk: EvaluationChunk) -> dict[str, Any]:
    """A trial of :mod:`envs.executor`: one grid point's arm on its training seeds."""
    s = summarize(chunk_episodes(chunk))
    return {
        "params": dict(chunk.arm.params),
        "success_rate": s["success_rate"],
        "return_mean": s["return_mean"],
        "switches_mean": s["switches_mean"],
    }


def sweep(
    rule: str,
    family_name: str,
    episodes: int,
    profile: str,
    executor: ExecutorSpec | None = None,
) -> dict[str, Any]:
    """Every grid point of ``rule`` on ``family_name``'s training seeds, each a trial on
    ``executor`` (default: one after the other in this process); the best one."""
    base = resolve(f"{rule}", family_name)
    chunks = [
        EvaluationChunk(
            with_overrides(base, **params), family_name, episodes, 0, profile, None, "train"
        )
        for params in grid(rule)
    ]
    records = run_trials(
        grid_point,
        chunks,
        executor=executor or ExecutorSpec(workers=1),
        desc=f"{rule} on {family_name}",
    )
    points = all_succeeded(records, f"tuning {rule} on {family_name}")
    for p in points:
        print(
            f"  {rule} {family_name} {p['params']}: success {p['success_rate']:.2f}, "
            f"return {p['return_mean']:.2f}",
            flush=True,
        )
    best = max(points, key=lambda p: p["return_mean"])
    return {"params": best["params"], "episodes": episodes, "split": "train", "sweep": points}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m training.tune_rules", description=__doc__)
    parser.add_argument("--episodes", type=int, default=16, help="training seeds per point")
    parser.add_argument("--families", nargs="+", default=["paper", "mixed"])
    parser.add_argument(
        "--rules",
        nargs="+",
        choices=("controller", "stall_timer", "slope_rule", "footholds"),
        default=["controller", "stall_timer", "slope_rule"],
        help="what to tune (default: the controller first, whose sweep also chooses the "
        "foothold arm's gait, then the two rules on it)",
    )
    parser.add_argument("--profile", default="default")
    parser.add_argument("--out", type=Path, default=TUNED_PATH)
    add_executor_arguments(parser)
    args = parser.parse_args(argv)
    # Without --workers or Ray, the points run one after the other (each batch uses every core).
    distributed = args.workers is not None or args.ray or args.ray_address is not None
    executor = spec_from_args(args) if distributed else ExecutorSpec(workers=1)
    if "heldout" in args.families:
        parser.error("the held-out family is never tuned on")
    result: dict[str, Any] = json.loads(args.out.read_text()) if args.out.exists() else {}
    start = time.perf_counter()
    with ExitStack() as stack:
        if executor.uses_ray:
            stack.enter_context(ray_session(executor))
        for rule in args.rules:
            for fam in args.families:
                if rule == "controller":
                    entry = controller_sweep(fam, args.episodes, args.profile, executor)
                    result.setdefault("controller", {})[fam] = entry
                    result.setdefault("footholds", {})[fam] = {
                        "params": {"gait": entry["footholds_gait"]},
                        "from": "the controller sweep: the better fixed gait on the chosen radius",
                    }
                else:
                    result.setdefault(rule, {})[fam] = sweep(
                        rule, fam, args.episodes, args.profile, executor
                    )
                result["profile"] = args.profile
                result["wall_s"] = time.perf_counter() - start
                write_result(args.out, result)
    return result


if __name__ == "__main__":
    main()
