"""``quadgait train``: a short run writes what it must and reloads; a killed run resumes; bad
configs, mismatched resumes and corrupt checkpoints are refused with a clear error."""

from __future__ import annotations

import csv
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from envs.errors import ConfigError
from policies.loader import load_policy
from training import publish_runs
from training.train_selector import Trainer, course_stream, load_config

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "selector" / "mixed.toml"
TINY = [
    "--set", 'family="cell:flat@0:paper"',
    "--set", "num_envs=2",
    "--set", "checkpoint_every=16",
    "--set", "validate_every=32",
    "--set", "validate_episodes=2",
    "--set", "ppo.n_steps=8",
    "--set", "ppo.batch_size=16",
    "--set", "profile=fast",  # seconds, not minutes; the config's backend (condensed) stays
]  # fmt: skip


def _train(out: Path, *extra: str, budget: int = 64) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", "train", "--config", str(CONFIG), *TINY,
         "--set", f"budget_decisions={budget}", "--out", str(out), *extra],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip


def _curve(out: Path) -> list[dict[str, str]]:
    with (out / "learning_curve.csv").open() as f:
        return list(csv.DictReader(f))


def test_a_short_run_writes_checkpoint_normalizer_and_metadata_that_reload(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = _train(out)
    assert r.returncode == 0, r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["gaits"] == ["trot", "bound"] and run["profile"] == "fast"
    assert len(run["obs_names"]) > 20 and run["git_commit"]
    assert run["versions"]["torch"] and run["versions"]["sb3-contrib"] and run["machine"]
    assert json.loads((out / "config.json").read_text())["mpc_backend"] == "condensed"
    assert json.loads((out / "checkpoint" / "state.json").read_text())["decisions"] == 64
    assert (out / "checkpoint" / "vecnormalize.pkl").stat().st_size > 0
    policy = load_policy(out / "policy")
    assert policy.obs_mean is not None and policy.obs_mean.shape == (len(run["obs_names"]),)
    assert (out / "best" / "policy.json").exists()
    rows = _curve(out)
    # The starting policy is validated before the first update (row 0, no training episodes).
    assert [int(r["decisions"]) for r in rows] == [0, 16, 32, 48, 64]
    assert rows[0]["validation_return_mean"] and not rows[0]["return_mean"]
    # Published: evaluated as a seed arm, its curve copied, the policy shipped and loadable.
    (tmp_path / "runs" / "cell").mkdir(parents=True)
    shutil.copytree(out, tmp_path / "runs" / "cell" / "seed-0")
    report = tmp_path / "report"
    publish_runs.main(
        ["--family", "cell", "--seeds", "0", "--episodes", "2", "--profile", "fast",
         "--families", "cell:flat@0:paper", "--runs", str(tmp_path / "runs"),
         "--report", str(report), "--ship", "tiny", "--policies", str(tmp_path / "policies"),
         "--export-observations", "32", "--export-parity-episodes", "0"]
    )  # fmt: skip
    summary = json.loads((report / "results" / "ppo-cell-seed0" / "summary.json").read_text())
    assert summary["families"]["cell:flat@0:paper"]["episodes"] == 2
    assert (report / "training" / "ppo-cell" / "seed-0.csv").exists()
    shipped = tmp_path / "policies" / "tiny"
    assert load_policy(shipped).gaits == ("trot", "bound")
    # The shipped copy's evaluation names the benchmark arm it is.
    assert json.loads((shipped / "evaluation.json").read_text()) == {
        **summary,
        "benchmark_arm": "ppo-cell-seed0",
    }
    assert json.loads((shipped / "export.json").read_text())["passed"]
    assert (shipped / "tiny.safetensors").stat().st_size > 0
    assert "ppo-cell (1 seeds)" in (report / "README.md").read_text()
    # The run folder is a selector of the benchmark.
    ev = subprocess.run(
        [sys.executable, "-m", "app.cli", "evaluate", "--selector", str(out / "policy"),
         "--family", "cell:flat@0:paper", "--episodes", "1", "--num-envs", "1",
         "--out", str(tmp_path / "ev")],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert ev.returncode == 0, ev.stderr


def test_a_killed_run_resumes_from_its_last_checkpoint(tmp_path: Path) -> None:
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "app.cli", "train", "--config", str(CONFIG), *TINY,
           "--set", "budget_decisions=160", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    state = out / "checkpoint" / "state.json"
    deadline = time.monotonic() + 120
    while not state.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert state.exists(), "the run wrote no checkpoint within 120 s"
    killed_at = json.loads(state.read_text())["decisions"]
    assert 16 <= killed_at < 160
    r = _train(out, "--resume", budget=160)
    assert r.returncode == 0, r.stderr
    assert json.loads(state.read_text())["decisions"] == 160
    steps = [int(row["decisions"]) for row in _curve(out)]
    assert steps[-1] == 160 and steps == sorted(steps)
    load_policy(out / "policy")


def test_bad_configs_name_the_field() -> None:
    with pytest.raises(ConfigError, match=r"unknown config field ppo\.learning_rat"):
        load_config(CONFIG, ["ppo.learning_rat=0.1"])
    with pytest.raises(ConfigError, match="num_envs"):
        load_config(CONFIG, ["num_envs=0"])
    with pytest.raises(ConfigError, match=r"ppo\.gamma"):
        load_config(CONFIG, ["ppo.gamma=1.5"])
    with pytest.raises(ConfigError, match="family must be one of"):
        load_config(CONFIG, ['family="moon"'])
    assert load_config(CONFIG, seed=3).seed == 3


def test_mismatched_resumes_and_corrupt_checkpoints_are_refused(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert _train(out, budget=32).returncode == 0
    r = _train(out, "--resume", "--set", "ppo.learning_rate=0.1")
    assert r.returncode == 2 and "another config" in r.stderr and "ppo" in r.stderr
    r = _train(out)
    assert r.returncode == 2 and "not empty" in r.stderr
    (out / "checkpoint" / "model.zip").write_bytes(b"garbage")
    before = sorted(p.name for p in out.rglob("*"))
    r = _train(out, "--resume")
    assert r.returncode == 2 and "cannot be loaded" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in out.rglob("*")) == before


def test_a_resume_across_commits_is_refused_unless_accepted_and_then_recorded(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    assert _train(out, budget=32).returncode == 0
    run_json = out / "run.json"
    meta = json.loads(run_json.read_text())
    meta["git_commit"] = "0" * 40
    run_json.write_text(json.dumps(meta))
    r = _train(out, "--resume", budget=48)
    assert r.returncode == 2 and "--accept-commit" in r.stderr and "0000" in r.stderr
    r = _train(out, "--resume", "--accept-commit", budget=48)
    assert r.returncode == 0, r.stderr
    assert len(json.loads(run_json.read_text())["resumed_at_commits"]) == 1
    assert json.loads((out / "checkpoint" / "state.json").read_text())["decisions"] == 48


MIXTURE = ['family="cell:flat@0:paper+cell:sine@0.5:mixed"', "num_envs=2"]


def test_a_mixture_trains_each_family_on_its_own_part_and_validates_on_both(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    extra = [a for m in MIXTURE for a in ("--set", m)]
    r = _train(out, *extra, "--set", "validate_every=16", budget=32)
    assert r.returncode == 0, r.stderr
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    # One course stream per family, each from the seed's stream start.
    assert len(state["next_course"]) == 2
    assert all(k > course_stream(0) for k in state["next_course"])
    assert json.loads((out / "config.json").read_text())["family"] == MIXTURE[0][8:-1]
    r = _train(out, *extra, "--set", "validate_every=16", "--resume", budget=48)
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "checkpoint" / "state.json").read_text())["decisions"] == 48


def test_patience_ends_a_run_at_its_plateau(tmp_path: Path) -> None:
    # A policy that cannot learn (learning rate 0) meets its first validation again: the run
    # stops at the next one, long before its budget.
    out = tmp_path / "run"
    r = _train(out, "--set", "validate_every=16", "--set", "patience=1",
               "--set", "ppo.learning_rate=0.0", budget=160)  # fmt: skip
    assert r.returncode == 0, r.stderr
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    assert state["validations_without_best"] == 1
    assert state["decisions"] < 160
    load_policy(out / "best")
    # Resumed, a run that stopped at its plateau trains no further and keeps its files.
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and "tb" not in p.parts}
    again = _train(out, "--set", "validate_every=16", "--set", "patience=1",
                   "--set", "ppo.learning_rate=0.0", "--resume", budget=160)  # fmt: skip
    assert again.returncode == 0, again.stderr
    assert "stopped at its plateau" in again.stdout
    changed = [p for p, b in files.items() if p.read_bytes() != b]
    assert not changed, changed


def test_each_seed_trains_on_its_own_course_stream(tmp_path: Path) -> None:
    overrides = [t for t in TINY[1::2]]
    starts = []
    for seed in (0, 1):
        trainer = Trainer(load_config(CONFIG, overrides, seed), tmp_path / f"s{seed}")
        base = trainer._make_base()
        starts.append(base._episodes[0].index)
    assert starts == [course_stream(0), course_stream(1)]
    assert course_stream(1) - course_stream(0) >= 10_000


def test_mixture_and_env_configs_are_checked() -> None:
    with pytest.raises(ConfigError, match="never trained on"):
        load_config(CONFIG, ['family="mixed+heldout"'])
    with pytest.raises(ConfigError, match="twice"):
        load_config(CONFIG, ['family="mixed+mixed"'])
    with pytest.raises(ConfigError, match=r"env\.friction_faces cannot be set"):
        load_config(CONFIG, ["env.friction_faces=4"])
    assert load_config(CONFIG, ["env.min_dwell_s=0.5"]).env == {"min_dwell_s": 0.5}
    assert load_config(CONFIG, ['family="paper+mixed"']).families == ("paper", "mixed")


def test_the_warm_start_clones_the_hindsight_oracles_decisions(tmp_path: Path) -> None:
    from training import warm_start

    cell = "cell:incline@1:paper"  # trot or bound up 30°: the oracle's choice differs by course
    data = warm_start.collect([cell], 2, profile="fast")
    n = len(data["actions"])
    assert n > 20 and data["obs"].shape[0] == n and data["masks"].shape == (n, 2)
    assert set(data["family"]) == {cell}
    path = tmp_path / "demo.npz"
    warm_start.save(data, path)
    out = tmp_path / "run"
    r = _train(out, "--set", f'family="{cell}"', "--set", f'warm_start="{path}"',
               "--set", "warm_start_epochs=30", budget=16)  # fmt: skip
    assert r.returncode == 0, r.stderr
    stats = json.loads((out / "warm_start.json").read_text())
    assert stats["decisions"] > 0
    assert stats["accuracy_after"] >= 0.9 and stats["accuracy_after"] >= stats["accuracy_before"]
    # Demonstrations of another layout are refused, naming the shapes.
    bad = tmp_path / "bad.npz"
    warm_start.save({**data, "obs": data["obs"][:, :5]}, bad)
    with pytest.raises(ConfigError, match="observes"):
        warm_start.load(bad, data["obs"].shape[1])


def test_the_training_benchmark_times_a_real_config_and_its_updates() -> None:
    from training import bench_training

    overrides = [t for t in TINY[1::2]]
    r = bench_training.measure(CONFIG, 32, overrides)
    assert r["decisions"] == 32 and r["settings"]["num_envs"] == 2
    assert r["env_only_decisions_per_s"] > 0 and r["training_decisions_per_s"] > 0
    assert 0.0 < r["update_share_of_training_time"] < 1.0
