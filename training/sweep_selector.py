"""A Ray Tune grid over seeds and PPO hyper-parameters of the learned selector.

``python -m training.sweep_selector --config configs/selector/mixed.toml --seeds 0 1 2
--grid ppo.learning_rate=1e-4,3e-4 --grid ppo.n_epochs=5,10 --out runs/sweep/NAME
[--ray | --ray-address ADDR] [--task-cpus 2]``

Every combination of the ``--grid`` values, at every seed, is one Tune trial: a training run
(:mod:`training.train_selector`) into ``OUT/runs/<point>/seed-S`` with its threads limited to
``--task-cpus``. Tune keeps its own records under ``OUT/tune``; the results table (the point,
the seed, the best and the last validation return, the last training return and success rate,
the wall time, the run folder) is written to ``OUT/sweep.csv`` and ``OUT/sweep.json``. Without
``--ray-address`` Tune runs on an embedded local Ray instance. Needs the ``tune`` extra
(``pip install -e ".[tune]"``, about 600 MB).
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from envs.errors import ConfigError, QuadgaitError
from envs.executor import ExecutorSpec, add_executor_arguments, ray_session, spec_from_args
from envs.files import write_json, write_text_atomic
from training.train_selector import SeedJob, load_config, train_seed


def parse_grid(items: Sequence[str]) -> list[dict[str, str]]:
    """The combinations of ``KEY=V1,V2,…`` items, as ``--set`` overrides (``KEY=V``)."""
    axes: list[list[tuple[str, str]]] = []
    for item in items:
        key, eq, values = item.partition("=")
        if not eq or not key.strip() or not values.strip():
            raise ConfigError(f"--grid takes KEY=V1,V2,…, got {item!r}")
        axes.append([(key.strip(), v.strip()) for v in values.split(",") if v.strip()])
    return [dict(combo) for combo in itertools.product(*axes)] if axes else [{}]


def point_name(point: dict[str, str]) -> str:
    """A folder name for a grid point (``ppo.learning_rate=1e-4,ppo.n_epochs=5``)."""
    return ",".join(f"{k}={v}" for k, v in point.items()) or "base"


def curve_summary(run_dir: Path) -> dict[str, Any]:
    """The learning curve's best and last validation return and last training return and
    success rate."""
    with (run_dir / "learning_curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    validations = [float(r["validation_return_mean"]) for r in rows if r["validation_return_mean"]]
    last = rows[-1] if rows else {}
    return {
        "decisions": int(last.get("decisions", 0) or 0),
        "validation_return_best": max(validations) if validations else None,
        "validation_return_last": validations[-1] if validations else None,
        "return_mean_last": float(last["return_mean"]) if last.get("return_mean") else None,
        "success_rate_last": float(last["success_rate"]) if last.get("success_rate") else None,
    }


def tune_trial(config: dict[str, Any]) -> dict[str, Any]:
    """Tune's function trainable: one training run; its result is the curve's summary."""
    job: SeedJob = config["job"]
    started = time.perf_counter()
    record = train_seed(job)
    return {**curve_summary(job.out), "wall_s": time.perf_counter() - started, **record}


def sweep(
    config_path: Path,
    seeds: Sequence[int],
    grid: Sequence[str],
    overrides: Sequence[str],
    out: Path,
    executor: ExecutorSpec,
    task_cpus: int,
) -> list[dict[str, Any]]:
    """Runs the grid on Tune; writes and returns the results table (module docstring)."""
    try:
        from ray import tune
    except ImportError:
        raise ConfigError(
            'Ray Tune is not installed: pip install -e ".[tune]" (or train seeds with --seeds)'
        ) from None
    if task_cpus < 1:
        raise ConfigError(f"--task-cpus must be ≥ 1, got {task_cpus}")
    out = out.resolve()
    points = parse_grid(grid)
    jobs = []
    for point, seed in itertools.product(points, seeds):
        sets = (*overrides, *(f"{k}={v}" for k, v in point.items()))
        load_config(config_path, list(sets), seed)  # a bad field fails here, before any run
        run_dir = out / "runs" / point_name(point) / f"seed-{seed}"
        jobs.append(SeedJob(config_path.resolve(), tuple(sets), seed, run_dir, False, task_cpus))
    spec = executor if executor.uses_ray else ExecutorSpec(ray=True, ray_cpus=executor.ray_cpus)
    with ray_session(spec):
        tuner = tune.Tuner(
            tune.with_resources(tune_trial, {"cpu": task_cpus}),
            param_space={"job": tune.grid_search(jobs)},
            run_config=tune.RunConfig(storage_path=str(out / "tune"), name="sweep", verbose=0),
        )
        results = tuner.fit()
    rows: list[dict[str, Any]] = []
    for result in (results[i] for i in range(len(results))):
        job = (result.config or {})["job"]
        metrics = result.metrics or {}
        row: dict[str, Any] = {
            "point": job.out.parent.name,  # runs/<point>/seed-S
            "seed": job.seed,
            "run": str(job.out),
        }
        if result.error is not None:
            row["error"] = f"{type(result.error).__name__}: {result.error}".splitlines()[0]
        for key in (
            "decisions",
            "validation_return_best",
            "validation_return_last",
            "return_mean_last",
            "success_rate_last",
            "wall_s",
        ):
            row[key] = metrics.get(key)
        rows.append(row)
    rows.sort(key=lambda r: (r["point"], r["seed"]))
    write_json(out / "sweep.json", {"config": str(config_path), "grid": list(grid), "runs": rows})
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]) if rows else ["point"])
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(out / "sweep.csv", buffer.getvalue())
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m training.sweep_selector", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--config", type=Path, required=True, help="TOML file of settings")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument(
        "--grid", action="append", default=[], metavar="KEY=V1,V2", help="a swept field"
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="a fixed override"
    )
    parser.add_argument("--out", type=Path, required=True, help="the sweep's folder")
    parser.add_argument("--task-cpus", type=int, default=2, help="CPUs per training run")
    add_executor_arguments(parser, workers=False)
    args = parser.parse_args(argv)
    try:
        rows = sweep(
            args.config,
            args.seeds,
            args.grid,
            args.set,
            args.out,
            spec_from_args(args),
            args.task_cpus,
        )
    except QuadgaitError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
