"""The paired evaluator of the gait-selection benchmark: one selector (an arm of
:mod:`training.arms`) on a family's evaluation courses, episode by episode, in the
batched environment the policies train in.

Pairing: episode ``k`` runs on the course of evaluation index ``seed_offset + k`` of the family,
whatever the selector, so two selectors' episodes with the same index ran the same course.
Episodes are handed to the batch's environments in index order and the run stops when episodes
``seed_offset … seed_offset + N − 1`` are all done; episodes started beyond them are dropped.

Per episode (``episodes.jsonl``): index, course seed, success (reached the goal without a fall),
fell, truncated, time [s], distance [m], return, cost of transport, switches, and the gait trace
(x where each gait began). Per family (``summary.json``): ``episodes``, ``success_rate``,
``fall_rate``, ``time_to_goal_s_median`` (successes), ``cost_of_transport_median`` (successes),
``return_mean``, ``switches_mean``, each with a 95 % percentile-bootstrap interval over episodes
(``*_ci``, 2000 resamples, seeded); strict JSON: a missing value is ``null``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from envs.errors import ConfigError
from envs.executor import ExecutorSpec, all_succeeded, ray_session, run_trials
from envs.families import family
from envs.files import strict, write_text_atomic
from envs.gait_env import GaitVecEnv, make_config
from envs.provenance import stamp
from training.arms import SLOPE_LOOKAHEAD_M, Arm, make_selector, resolve

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 12345
GAITS: tuple[str, ...] = ("trot", "bound")
"""The action set of every benchmark family."""


def default_envs() -> int:
    """Robots per batch: 8 per core (the batch steps them on every core)."""
    return max(8, 8 * (os.cpu_count() or 1))


@dataclass
class Episode:
    """One finished episode."""

    index: int
    course_seed: int
    success: bool
    fell: bool
    truncated: bool
    time_s: float
    distance_m: float
    ret: float
    cost_of_transport: float | None
    switches: int
    trace: list[tuple[float, str]]
    x_max_m: float = math.nan
    """The furthest x of the CoM at a decision [m]: a selector deciding on x (a plan) that
    asks for another gait only beyond it would have run the same episode
    (:mod:`training.hindsight`)."""
    plan: str | None = None
    """The hindsight oracle's: the candidate whose episode this is."""
    plan_returns: dict[str, float] | None = None
    """The hindsight oracle's: every candidate's return on this course."""

    def record(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "course_seed": self.course_seed,
            "success": self.success,
            "fell": self.fell,
            "truncated": self.truncated,
            "time_s": self.time_s,
            "distance_m": self.distance_m,
            "return": self.ret,
            "cost_of_transport": self.cost_of_transport,
            "switches": self.switches,
            "trace": [[round(x, 3), g] for x, g in self.trace],
            "x_max_m": self.x_max_m,
            **({"plan": self.plan} if self.plan is not None else {}),
            **({"plan_returns": self.plan_returns} if self.plan_returns is not None else {}),
        }


PolicyFn = Callable[[NDArray[np.float32], NDArray[np.bool_]], NDArray[np.int64]]
Recorder = Callable[[int, NDArray[np.float32], int, NDArray[np.bool_]], None]
"""``record(course index, observation, action, action mask)``: one decision."""


def evaluate(
    arm: Arm,
    family_name: str,
    episodes: int,
    *,
    seed_offset: int = 0,
    profile: str = "default",
    split: str = "eval",
    num_envs: int | None = None,
    progress: bool = True,
    policy: PolicyFn | None = None,
    indices: Sequence[int] | None = None,
    record: Recorder | None = None,
) -> list[Episode]:
    """Runs ``arm`` on ``episodes`` courses of ``family_name``'s ``split`` (``indices``: on
    those course indices instead); returns them in index order (module docstring).
    ``record(index, observation, action, mask)`` is called at every decision of the courses
    asked for (the warm start's demonstrations)."""
    if arm.kind == "hindsight":
        from training.hindsight import search

        return search(
            arm, family_name, episodes, evaluate,
            seed_offset=seed_offset, profile=profile, split=split, num_envs=num_envs,
            progress=progress,
        )  # fmt: skip
    fam = family(family_name)
    config = make_config(
        profile,
        family=family_name,
        split=split,
        gaits=GAITS,
        **arm.overrides(),
    )
    wanted = list(indices) if indices is not None else range(seed_offset, seed_offset + episodes)
    if not wanted:
        return []
    n = min(num_envs or default_envs(), len(wanted))
    env = GaitVecEnv(n, config, seed=seed_offset, course_indices=indices)
    sim = env.sim
    x_max = np.full(n, -np.inf)
    done: dict[int, Episode] = {}
    selectors: list[Any] = [None] * n
    traces: list[list[tuple[float, str]]] = [[] for _ in range(n)]

    def start(i: int) -> None:
        ep = env._episodes[i]
        if arm.kind != "policy":
            selectors[i] = make_selector(arm, fam, ep.seed, sim.terrains[i].spans)
        traces[i] = []
        x_max[i] = -np.inf

    for i in range(n):
        start(i)
    obs = env._observe()
    bar = tqdm(
        total=len(wanted), desc=f"{arm.name} on {family_name}", unit="ep", disable=not progress
    )
    while len(done) < len(wanted):
        x = sim.com()[:, 0]
        np.fmax(x_max, x, out=x_max)
        status = sim.controller.status()
        if arm.kind == "policy":
            assert policy is not None
            masks = env.action_masks()
            actions = policy(obs, masks)
        else:
            actions = rule_actions(env, selectors, obs)
        if record is not None:
            masks = env.action_masks()
            for i in range(n):
                k = env._episodes[i].index
                if k in wanted and k not in done:
                    record(k, obs[i], int(actions[i]), masks[i])
        for i in range(n):
            # An episode's first decision picks the gait it starts in (GaitVecEnv).
            first = env._episodes[i].length == 0
            gait = GAITS[int(actions[i])] if first else status["gait"][i]
            if not traces[i] or traces[i][-1][1] != gait:
                traces[i].append((float(x[i]), gait))
        running = [env._episodes[i].index for i in range(n)]
        step_obs, _, dones, infos = env.step(actions)
        obs = np.asarray(step_obs, dtype=np.float32)
        for i in (int(k) for k in np.flatnonzero(dones)):
            x_end = (
                float(info_x)
                if math.isfinite(info_x := infos[i].get("x_end_m", math.nan))
                else -np.inf
            )
            x_max[i] = max(x_max[i], x_end)
            info = infos[i]
            index = running[i]
            if index in wanted and index not in done:
                cot = info["cost_of_transport"]
                done[index] = Episode(
                    index=index,
                    course_seed=int(info["course_seed"]),
                    success=bool(info["reached_goal"]),
                    fell=bool(info["fell"]),
                    truncated=bool(info["TimeLimit.truncated"]),
                    time_s=float(info["episode"]["t"]),
                    distance_m=float(info["distance_m"]),
                    ret=float(info["episode"]["r"]),
                    cost_of_transport=float(cot) if math.isfinite(cot) else None,
                    switches=int(info["switches"]),
                    trace=traces[i],
                    x_max_m=float(x_max[i]),
                )
                bar.update(1)
            start(i)
    bar.close()
    env.close()
    return [done[k] for k in wanted]


def resolve_arms(
    spec: str, families: Sequence[str], profile: str
) -> tuple[dict[str, Arm], PolicyFn | None]:
    """The arm ``spec`` names for each of ``families``, and for a policy folder its decision
    function, checked against every family's observation layout and gaits (ConfigError or
    PolicyError before anything runs)."""
    arms = {f: resolve(spec, f) for f in families}
    first = arms[families[0]]
    if first.kind != "policy":
        return arms, None
    loaded = _load_policy(first)
    for f in families:
        loaded.check(make_config(profile, family=f, gaits=GAITS, **arms[f].overrides()))
    return arms, loaded.act


def _load_policy(arm: Arm) -> Any:
    """The policy of a ``policy`` arm, run by torch or (``runtime`` ``rust``) by Rust."""
    from policies.loader import load_policy, load_rust_policy

    path = Path(arm.params["path"])
    return load_rust_policy(path) if arm.params.get("runtime") == "rust" else load_policy(path)


@dataclass(frozen=True)
class EvaluationChunk:
    """One task of a distributed evaluation: episodes ``seed_offset … + episodes − 1``."""

    arm: Arm
    family: str
    episodes: int
    seed_offset: int
    profile: str
    num_envs: int | None
    split: str = "eval"


def chunk_episodes(chunk: EvaluationChunk) -> list[Episode]:
    """The chunk's episodes, evaluated in this process (its policy loaded here)."""
    policy = _load_policy(chunk.arm).act if chunk.arm.kind == "policy" else None
    return evaluate(
        chunk.arm,
        chunk.family,
        chunk.episodes,
        seed_offset=chunk.seed_offset,
        profile=chunk.profile,
        split=chunk.split,
        num_envs=chunk.num_envs,
        progress=False,
        policy=policy,
    )


def evaluate_chunk(chunk: EvaluationChunk) -> dict[str, Any]:
    """A trial of :mod:`envs.executor`: :func:`chunk_episodes` as plain records."""
    return {"episodes": [dataclasses.asdict(e) for e in chunk_episodes(chunk)]}


def evaluate_on(
    executor: ExecutorSpec,
    arm: Arm,
    family_name: str,
    episodes: int,
    *,
    seed_offset: int = 0,
    profile: str = "default",
    num_envs: int | None = None,
    chunk_episodes: int = 10,
) -> list[Episode]:
    """:func:`evaluate`, its episodes split into chunks of ``chunk_episodes`` run as trials on
    ``executor`` (:mod:`envs.executor`). Each episode's course, controller and policy are its
    own, so the episodes are the same as one batched run's (tested)."""
    if chunk_episodes < 1:
        raise ConfigError(f"chunk_episodes must be ≥ 1, got {chunk_episodes}")
    starts = range(seed_offset, seed_offset + episodes, chunk_episodes)
    chunks = [
        EvaluationChunk(
            arm,
            family_name,
            min(chunk_episodes, seed_offset + episodes - k),
            k,
            profile,
            num_envs,
        )
        for k in starts
    ]
    records = run_trials(
        evaluate_chunk, chunks, executor=executor, desc=f"{arm.name} on {family_name}"
    )
    done = all_succeeded(records, f"evaluation of {arm.name} on {family_name}")
    return [
        Episode(**{**e, "trace": [tuple(t) for t in e["trace"]]})
        for r in done
        for e in r["episodes"]
    ]


def rule_actions(
    env: GaitVecEnv, selectors: Sequence[Any], obs: NDArray[np.float32]
) -> NDArray[np.int64]:
    """(N,) the action each environment's Rust selector decides now, from the episode time,
    the CoM's x, the map's slope ahead and the observation."""
    sim = env.sim
    x = sim.reads()[2][:, 0]  # the position the controller reads (its estimate, if any)
    slopes = sim.controller.slope_ahead(SLOPE_LOOKAHEAD_M)
    gait_index = {g: k for k, g in enumerate(env.config.gaits)}
    actions = np.zeros(env.num_envs, dtype=np.int64)
    for i, selector in enumerate(selectors):
        t = float(sim.time[i]) - env._episodes[i].t0
        slope = float(slopes[i]) if math.isfinite(slopes[i]) else 0.0
        actions[i] = gait_index[selector.decide(t, float(x[i]), slope, obs[i].tolist())]
    return actions


def bootstrap_ci(
    values: Sequence[float],
    statistic: Callable[[NDArray[np.float64]], float] = np.mean,
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    level: float = 0.95,
) -> list[float] | None:
    """The percentile-bootstrap interval of ``statistic`` over ``values``; None when empty."""
    data = np.asarray(values, dtype=np.float64)
    if data.size == 0:
        return None
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, data.size, size=(resamples, data.size))
    stats = np.array([statistic(data[p]) for p in picks])
    alpha = (1.0 - level) / 2.0
    return [float(np.quantile(stats, alpha)), float(np.quantile(stats, 1.0 - alpha))]


def _stat(
    values: Sequence[float], statistic: Callable[[NDArray[np.float64]], float]
) -> tuple[float | None, list[float] | None]:
    if not values:
        return None, None
    return float(statistic(np.asarray(values, dtype=np.float64))), bootstrap_ci(values, statistic)


def summarize(episodes: Sequence[Episode]) -> dict[str, Any]:
    """The family's summary (module docstring)."""
    ok = [e for e in episodes if e.success]
    out: dict[str, Any] = {"episodes": len(episodes)}
    median: Callable[[NDArray[np.float64]], float] = np.median
    mean: Callable[[NDArray[np.float64]], float] = np.mean
    rows: list[tuple[str, Sequence[float], Callable[[NDArray[np.float64]], float]]] = [
        ("success_rate", [float(e.success) for e in episodes], mean),
        ("fall_rate", [float(e.fell) for e in episodes], mean),
        ("time_to_goal_s_median", [e.time_s for e in ok], median),
        (
            "cost_of_transport_median",
            [e.cost_of_transport for e in ok if e.cost_of_transport is not None],
            median,
        ),
        ("return_mean", [e.ret for e in episodes], mean),
        ("switches_mean", [float(e.switches) for e in episodes], mean),
    ]
    for name, values, statistic in rows:
        value, ci = _stat(values, statistic)
        out[name] = value
        out[f"{name}_ci"] = ci
    return out


def controller_block(arm: Arm, family_name: str, profile: str) -> dict[str, Any]:
    """The controller ``arm`` ran on ``family_name``: the MPC's backend and rates, the friction
    pyramid, the foothold search, the reference and the map. The same for every benchmark arm
    of a family (the fairness rule)."""
    config = make_config(profile, family=family_name, gaits=GAITS, **arm.overrides())
    return {**config.controller_kwargs(), "map": config.map}


def _search_stats(arm: Arm, family_name: str) -> dict[str, Any]:
    """The hindsight oracle's search cost on the family (``search``), for its summary."""
    if arm.kind != "hindsight":
        return {}
    from training.hindsight import LAST_SEARCH

    return {"search": LAST_SEARCH.get(family_name, {})}


def write_results(
    out: Path,
    arms: dict[str, Arm],
    results: dict[str, list[Episode]],
    meta: dict[str, Any],
    walls: dict[str, float] | None = None,
) -> dict[str, Any]:
    """``out/summary.json`` (per family, with its evaluation's wall time ``wall_s`` where
    ``walls`` has it) and ``out/episodes.jsonl``; returns the summary."""
    walls = walls or {}
    first = next(iter(arms.values()))
    summary = {
        "selector": first.name,
        **meta,
        "families": {
            name: {
                "selector": arms[name].describe(),
                "params": {k: v for k, v in arms[name].params.items() if k != "table"},
                "controller": controller_block(arms[name], name, meta.get("profile", "default")),
                **summarize(eps),
                **({"wall_s": walls[name]} if name in walls else {}),
                **_search_stats(arms[name], name),
            }
            for name, eps in results.items()
        },
    }
    summary = dict(strict(stamp(summary)))
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    lines = [
        json.dumps(
            strict({"family": name, "selector": arms[name].name, **e.record()}), allow_nan=False
        )
        for name, eps in results.items()
        for e in eps
    ]
    write_text_atomic(out / "episodes.jsonl", "\n".join(lines) + "\n")
    return summary


def run(
    arms: dict[str, Arm],
    episodes: int,
    out: Path,
    *,
    seed_offset: int = 0,
    profile: str = "default",
    num_envs: int | None = None,
    policy: PolicyFn | None = None,
    executor: ExecutorSpec | None = None,
) -> dict[str, Any]:
    """Evaluates each family's arm (``arms``: family → arm) and writes the results into
    ``out``. With an ``executor`` (:mod:`envs.executor`; Ray or local processes) the episodes
    run in chunks as its trials; without one, in one batch in this process."""
    start = time.perf_counter()
    results: dict[str, list[Episode]] = {}
    walls: dict[str, float] = {}
    with ExitStack() as stack:
        if executor is not None and executor.uses_ray:
            stack.enter_context(ray_session(executor))
        for name, arm in arms.items():
            began = time.perf_counter()
            if executor is None:
                results[name] = evaluate(
                    arm,
                    name,
                    episodes,
                    seed_offset=seed_offset,
                    profile=profile,
                    num_envs=num_envs,
                    policy=policy,
                )
            else:
                results[name] = evaluate_on(
                    executor,
                    arm,
                    name,
                    episodes,
                    seed_offset=seed_offset,
                    profile=profile,
                    num_envs=num_envs,
                )
            walls[name] = time.perf_counter() - began
    meta = {
        "profile": profile,
        "seed_offset": seed_offset,
        "split": "eval",
        "episodes_per_family": episodes,
        "wall_s": time.perf_counter() - start,
    }
    return write_results(out, arms, results, meta, walls)
