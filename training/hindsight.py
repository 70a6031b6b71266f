"""The hindsight oracle, the benchmark's ceiling over its gait menu: on each course, every
per-segment plan (each of the course's S segments in trot or bound, asked for
:data:`training.arms.ORACLE_LEAD_M` before it, flat ground in the flat gait) and both fixed
gaits, 2^S + 2 candidates, the best return kept. It knows the course and how each run ends, so
no selector over these gaits (with these switch points) returns more on a course; the map
oracle's plan is one of the candidates, so it never returns more either.

Affordable by exact sharing, not by snapshots: the episodes are deterministic, and two plans ask
for the same gaits until the first segment where they differ, so a plan whose sibling's episode
ended (a fall, the time limit) before the CoM reached that segment's switch point (its furthest x
at a decision, ``Episode.x_max_m``) would have run exactly that episode. Candidates run in order,
each only on the courses where no earlier candidate's episode stands in for it
(``shared`` counts the others).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Callable, Sequence
from typing import Any

from envs.batch import course_seed
from envs.families import family
from training.arms import PLAN_GAITS, Arm, plan_arm, resolve, segment_starts

Candidate = tuple[str, tuple[str, ...] | None]
"""A candidate's name and its per-segment gaits (None: a fixed gait)."""

LAST_SEARCH: dict[str, dict[str, Any]] = {}
"""Per family, what the last search in this process cost (candidates, episodes run and shared,
wall time): the evaluator writes it into the family's summary."""


def candidates(num_segments: int, flat: str) -> list[Candidate]:
    """Both fixed gaits, then every per-segment plan in order, named ``plan:G1,G2,…`` (the
    plan with every segment in the flat gait is the fixed flat gait, and is left out)."""
    plans: list[Candidate] = [
        ("plan:" + ",".join(p), p)
        for p in itertools.product(PLAN_GAITS, repeat=num_segments)
        if set(p) != {flat}
    ]
    return [("trot", None), ("bound", None), *plans]


def first_difference(a: Sequence[str], b: Sequence[str]) -> int | None:
    """The first segment where two plans ask for different gaits (None: the same plan)."""
    return next((j for j, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)


def search(
    arm: Arm,
    family_name: str,
    episodes: int,
    evaluate: Callable[..., list[Any]],
    *,
    seed_offset: int = 0,
    profile: str = "default",
    split: str = "eval",
    num_envs: int | None = None,
    progress: bool = True,
) -> list[Any]:
    """The hindsight oracle's episodes on ``episodes`` courses from ``seed_offset``: per
    course the best candidate's, with ``plan`` (its name) and ``plan_returns`` (every
    candidate's return). ``evaluate`` is :func:`training.evaluate.evaluate`."""
    fam = family(family_name)
    flat = str(arm.params["flat_gait"])
    indices = list(range(seed_offset, seed_offset + episodes))
    starts = {
        k: segment_starts(fam.course(course_seed(split, k))[0].build().spans, fam.num_segments)
        for k in indices
    }
    results: dict[str, dict[int, Any]] = {}
    plans: dict[str, tuple[str, ...]] = {}
    shared = 0
    began = time.perf_counter()
    for name, gaits in candidates(fam.num_segments, flat):
        found: dict[int, Any] = {}
        if gaits is not None:
            for k in indices:
                stand_in = _stand_in(gaits, k, plans, results, starts[k])
                if stand_in is not None:
                    found[k] = stand_in
        todo = [k for k in indices if k not in found]
        shared += len(found)
        candidate = resolve(name, family_name) if gaits is None else plan_arm(gaits, flat)
        ran = evaluate(
            candidate, family_name, len(todo), profile=profile, split=split,
            num_envs=num_envs, progress=progress, indices=todo,
        )  # fmt: skip
        found.update({e.index: e for e in ran})
        results[name] = found
        if gaits is not None:
            plans[name] = gaits
    best = []
    for k in indices:
        returns = {name: float(r[k].ret) for name, r in results.items()}
        top = max(returns, key=lambda name: returns[name])
        best.append(dataclasses.replace(results[top][k], plan=top, plan_returns=returns))
    LAST_SEARCH[family_name] = {
        "candidates": len(results),
        "episodes_run": len(results) * len(indices) - shared,
        "episodes_shared": shared,
        "wall_s": time.perf_counter() - began,
    }
    return best


def _stand_in(
    gaits: tuple[str, ...],
    k: int,
    plans: dict[str, tuple[str, ...]],
    results: dict[str, dict[int, Any]],
    starts: Sequence[float],
) -> Any | None:
    """An earlier plan's episode on course ``k`` that this plan would have run exactly: it
    asks for the same gaits up to a segment whose switch point that episode never reached."""
    for name, other in plans.items():
        j = first_difference(gaits, other)
        if j is not None and results[name][k].x_max_m < starts[j]:
            return results[name][k]
    return None
