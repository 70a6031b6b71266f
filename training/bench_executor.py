"""``python -m training.bench_executor``: one evaluation run three ways on this machine, in one
run: one batch in this process (the default of ``quadgait evaluate``), in chunks on forked
local processes (``--workers``), and in chunks on an embedded local Ray instance (``--ray``,
its start and shutdown timed apart). Checks that the three give the same episodes and prints
JSON: wall times and the overhead of each against the single batch.

``--selector trot --family paper --episodes 100`` by default (any arm of
``quadgait evaluate``).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from envs.executor import ExecutorSpec, default_workers
from envs.provenance import emit_result
from training.evaluate import evaluate, evaluate_on, resolve_arms


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m training.bench_executor", description=__doc__)
    parser.add_argument("--selector", default="trot")
    parser.add_argument("--family", default="paper")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--profile", default="default")
    parser.add_argument("--chunk-episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    arms, policy = resolve_arms(args.selector, [args.family], args.profile)
    arm = arms[args.family]
    common = {"seed_offset": 0, "profile": args.profile}
    walls: dict[str, float] = {}

    began = time.perf_counter()
    batch = evaluate(arm, args.family, args.episodes, progress=False, policy=policy, **common)
    walls["one_batch_s"] = time.perf_counter() - began

    def chunked(spec: ExecutorSpec) -> list[Any]:
        return evaluate_on(
            spec, arm, args.family, args.episodes, chunk_episodes=args.chunk_episodes, **common
        )

    workers = default_workers()
    began = time.perf_counter()
    local = chunked(ExecutorSpec(workers=workers))
    walls["local_processes_s"] = time.perf_counter() - began

    import ray

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    began = time.perf_counter()
    ray.init(
        address="local",
        num_cpus=workers,
        include_dashboard=False,
        log_to_driver=False,
        configure_logging=False,
    )
    walls["ray_start_s"] = time.perf_counter() - began
    began = time.perf_counter()
    on_ray = chunked(ExecutorSpec(ray=True))
    walls["ray_s"] = time.perf_counter() - began
    began = time.perf_counter()
    ray.shutdown()
    walls["ray_shutdown_s"] = time.perf_counter() - began

    records = [e.record() for e in batch]
    result = {
        "selector": arm.name,
        "family": args.family,
        "episodes": args.episodes,
        "profile": args.profile,
        "cores": workers,
        "chunk_episodes": args.chunk_episodes,
        **walls,
        "local_processes_vs_batch": walls["local_processes_s"] / walls["one_batch_s"],
        "ray_vs_batch": walls["ray_s"] / walls["one_batch_s"],
        "same_episodes": records == [e.record() for e in local] == [e.record() for e in on_ray],
        "core_s_per_episode": walls["one_batch_s"] * workers / args.episodes,
    }
    return emit_result(result, args.out)


if __name__ == "__main__":
    main()
