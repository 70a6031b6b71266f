"""Where trials run (``envs.executor``): serially, in local processes and on Ray, with the same
results; a raising trial is a failed record; a dead Ray worker is retried, then recorded as
crashed; an unreachable cluster fails in seconds. The tests marked ``ray`` share one local
2-CPU Ray instance (``make test`` installs the ``ray`` extra)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from app.scenarios import reference
from envs.errors import ConfigError, PolicyError
from envs.executor import ExecutorSpec, failed, run_trials, split_failed
from training.arms import resolve
from training.evaluate import evaluate, evaluate_on

ROOT = Path(__file__).resolve().parent.parent


def square(x: int) -> dict[str, Any]:
    return {"x": x, "square": x * x}


def picky(x: int) -> dict[str, Any]:
    if x == 2:
        raise PolicyError(f"no policy for {x}")
    return {"x": x}


def dies_once(marker: str) -> dict[str, Any]:
    """Kills its own process the first time (a segfaulting simulation, say), then succeeds."""
    path = Path(marker)
    if not path.exists():
        path.write_text("died once")
        os._exit(1)
    return {"survived": True}


def always_dies(_: int) -> dict[str, Any]:
    os._exit(1)


def _records(trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in t.items() if k != "traceback"} for t in trials]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_raising_trial_is_a_failed_record_and_the_sweep_goes_on(workers: int) -> None:
    records = run_trials(picky, [0, 1, 2, 3], executor=ExecutorSpec(workers=workers))
    ok, bad = split_failed(records)
    assert [r["x"] for r in ok] == [0, 1, 3]
    assert len(bad) == 1 and bad[0]["trial_index"] == 2
    assert bad[0]["error_type"] == "PolicyError" and "no policy for 2" in bad[0]["error"]
    assert run_trials(square, [3, 1, 2], executor=2) == [square(3), square(1), square(2)]


def test_bad_executor_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="workers"):
        ExecutorSpec(workers=0)
    with pytest.raises(ConfigError, match="not both"):
        ExecutorSpec(ray=True, ray_address="127.0.0.1:6379")
    assert failed(ValueError("bad\nsecond line"), 4)["error"] == "bad"


@pytest.fixture(scope="module")
def local_ray(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ExecutorSpec]:
    ray = pytest.importorskip("ray")
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        configure_logging=False,
        _temp_dir=str(tmp_path_factory.mktemp("ray")),
    )
    # The test module's trials travel by value: Ray's workers cannot import a test file.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ExecutorSpec(ray=True, max_retries=1)
    ray.shutdown()


@pytest.mark.ray
def test_ray_gives_the_serial_results_of_a_scenario_sweep(local_ray: ExecutorSpec) -> None:
    params = [reference.ReferenceTrial(m, 0, 2.0) for m in ("constant", "terrain_height")]
    serial = run_trials(reference.trial, params, executor=ExecutorSpec(workers=1))
    on_ray = run_trials(reference.trial, params, executor=local_ray)
    assert not split_failed(on_ray)[1]
    assert on_ray == serial  # bit for bit, in submission order


@pytest.mark.ray
def test_ray_gives_the_batched_evaluations_episodes(local_ray: ExecutorSpec) -> None:
    arm = resolve("trot", "paper")
    batched = evaluate(arm, "paper", 4, seed_offset=3, profile="fast", progress=False)
    chunked = evaluate_on(
        local_ray, arm, "paper", 4, seed_offset=3, profile="fast", chunk_episodes=2
    )
    assert [e.record() for e in chunked] == [e.record() for e in batched]


@pytest.mark.ray
def test_ray_records_failures_and_retries_dead_workers(
    local_ray: ExecutorSpec, tmp_path: Path
) -> None:
    bad = _records(run_trials(picky, [1, 2], executor=local_ray))
    assert bad[0] == {"x": 1} and bad[1]["error_type"] == "PolicyError"
    retried = run_trials(dies_once, [str(tmp_path / "marker")], executor=local_ray)
    assert retried == [{"survived": True}]
    crashed = run_trials(always_dies, [0], executor=local_ray)
    assert crashed[0]["failed"] and crashed[0]["crashed"]


@pytest.mark.ray
def test_an_unreachable_cluster_fails_in_seconds_and_writes_nothing(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    out = tmp_path / "ev"
    # A hang guard, not a timing: the connect gives up after RAY_CONNECT_TIMEOUT_S, and the
    # whole command (imports of torch, Ray and MuJoCo included) ends long before this.
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "evaluate", "--selector", "trot", "--family", "paper",
         "--episodes", "2", "--ray-address", "127.0.0.1:9", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=180,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    assert "127.0.0.1:9" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.ray
def test_a_tune_grid_trains_every_point_and_seed_and_writes_the_table(
    local_ray: ExecutorSpec, tmp_path: Path
) -> None:
    pytest.importorskip("ray.tune")
    from training.sweep_selector import sweep

    tiny = [
        'family="cell:flat@0:paper"', "num_envs=2", "checkpoint_every=16", "validate_every=16",
        "validate_episodes=1", "ppo.n_steps=8", "ppo.batch_size=16", "profile=fast",
        "budget_decisions=32",
    ]  # fmt: skip
    rows = sweep(
        ROOT / "configs" / "selector" / "mixed.toml",
        [0],
        ["ppo.learning_rate=1e-4,3e-4"],
        tiny,
        tmp_path / "sweep",
        local_ray,
        1,
    )
    assert [r["point"] for r in rows] == ["ppo.learning_rate=1e-4", "ppo.learning_rate=3e-4"]
    assert all(r.get("error") is None and r["decisions"] == 32 for r in rows), rows
    assert (tmp_path / "sweep" / "sweep.csv").read_text().count("\n") == 3
