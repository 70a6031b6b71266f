"""``python -m training.export``: a policy exported to safetensors (the Rust runtime) and ONNX
gives torch's logits and decisions; the Rust-run policy is an arm of ``quadgait evaluate``; bad
files are typed errors naming the problem."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from envs import _core
from envs.errors import NonFiniteError, PolicyError, QuadgaitError, ShapeError
from envs.gait_env import GaitVecEnv, make_config
from policies import export as formats
from policies.loader import load_policy, load_rust_policy, save_policy
from training import export
from training.arms import resolve
from training.evaluate import GAITS

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A freshly initialised policy with a normaliser, its logits scaled away from zero,
    exported with a short check."""
    from sb3_contrib import MaskablePPO

    tmp = tmp_path_factory.mktemp("export")
    config = make_config(family="paper", gaits=GAITS)
    env = GaitVecEnv(1, config)
    model = MaskablePPO("MlpPolicy", env, n_steps=8, batch_size=8, seed=3, device="cpu")
    with torch.no_grad():
        model.policy.action_net.weight.mul_(200.0)  # SB3 initialises the logits near zero
    n = config.obs_size
    rng = np.random.default_rng(0)
    normalizer = {
        "mean": rng.normal(0.0, 0.3, n).tolist(),
        "var": rng.uniform(0.5, 2.0, n).tolist(),
        "epsilon": 1e-8,
        "clip_obs": 10.0,
    }
    save_policy(model, config, tmp / "src", profile="default", normalizer=normalizer)
    out = tmp / "tiny"
    result = export.export(
        tmp / "src", out, check_observations=96, parity_episodes=1, progress=False
    )
    assert result["passed"], result
    return out


def test_the_exported_files_give_torchs_logits_and_decisions(exported: Path) -> None:
    record = json.loads((exported / "export.json").read_text())
    assert record["observations"] == 96
    assert record["max_abs_logit_diff_rust"] <= 1e-5
    assert record["max_abs_logit_diff_onnx"] <= 1e-5
    assert record["decisions_differing_rust"] == 0 == record["decisions_differing_onnx"]
    assert record["episode_parity"]["episodes_differing"] == 0
    policy = load_policy(exported)
    rust = load_rust_policy(exported / "tiny.safetensors")
    # Crafted observations spread over the normaliser's range: the logits are far from zero
    # and both gaits are chosen, so the comparison can fail.
    rng = np.random.default_rng(1)
    obs = rng.normal(0.0, 2.0, (500, len(policy.meta["obs_names"]))).astype(np.float32)
    want = formats.torch_logits(policy, obs)
    got = rust.native.logits(obs.astype(np.float64))
    assert np.abs(want).max() > 1.0
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(
        formats.onnx_logits((exported / "tiny.onnx").read_bytes(), obs), want, atol=1e-5
    )
    masks = np.ones((500, 2), dtype=bool)
    masks[::3, 1] = False
    decided = rust.act(obs, masks)
    np.testing.assert_array_equal(decided, policy.act(obs, masks))
    assert set(decided.tolist()) == {0, 1}
    assert not decided[::3].any(), "a masked gait is never chosen"
    meta = rust.meta
    assert meta["format"] == formats.FORMAT and json.loads(meta["gaits"]) == list(GAITS)
    assert meta["observation_layout_version"] == str(_core.OBSERVATION_LAYOUT_VERSION)
    import onnx

    graph = onnx.load(exported / "tiny.onnx")
    onnx.checker.check_model(graph)
    assert [i.name for i in graph.graph.input] == ["obs"]
    assert {p.key: p.value for p in graph.metadata_props}["config_hash"] == meta["config_hash"]


def test_the_rust_run_policy_is_an_arm_of_evaluate_and_a_selector(exported: Path) -> None:
    arm = resolve(str(exported / "tiny.safetensors"), "paper")
    assert arm.name == "tiny-rust" and arm.kind == "policy"
    assert arm.params["runtime"] == "rust"
    # Behind the one selector trait, as the rules are.
    path = exported / "tiny.safetensors"
    selector = _core.Selector.policy(str(path))
    assert selector.kind == "policy"
    rust = load_rust_policy(path)
    n = len(rust.native.obs_names)
    obs = np.random.default_rng(2).normal(0.0, 2.0, (40, n)).astype(np.float32)
    want = rust.act(obs, np.ones((40, 2), dtype=bool))
    got = [GAITS.index(selector.decide(0.0, 0.0, 0.0, row.tolist(), [True, True])) for row in obs]
    assert got == want.tolist()


def _bad(tmp: Path, name: str, data: bytes) -> Path:
    path = tmp / name
    path.write_bytes(data)
    return path


def test_bad_policy_files_are_typed_errors_naming_the_problem(
    exported: Path, tmp_path: Path
) -> None:
    from safetensors.numpy import load, save

    good = (exported / "tiny.safetensors").read_bytes()
    with pytest.raises(PolicyError, match="not a safetensors file"):
        load_rust_policy(_bad(tmp_path, "cut.safetensors", good[: len(good) // 2]))
    with pytest.raises(PolicyError, match="not a safetensors file"):
        load_rust_policy(_bad(tmp_path, "zip.safetensors", (exported / "model.zip").read_bytes()))
    with pytest.raises(PolicyError, match="cannot be read"):
        load_rust_policy(tmp_path / "missing.safetensors")
    tensors = load(good)
    meta = dict(load_rust_policy(exported / "tiny.safetensors").meta)
    with pytest.raises(PolicyError, match="no __metadata__"):
        load_rust_policy(_bad(tmp_path, "nometa.safetensors", save(tensors)))
    for key, value, message in [
        ("format", "other/1", "format"),
        ("gaits", '["trot", "canter"]', "unknown gait"),
        ("activation", "gelu", "activation"),
        ("epsilon", "nan", "epsilon"),
    ]:
        bad = save(tensors, metadata={**meta, key: value})
        with pytest.raises(PolicyError, match=message):
            load_rust_policy(_bad(tmp_path, f"{key}.safetensors", bad))
    short = {**tensors, "normalizer.mean": tensors["normalizer.mean"][:-1]}
    with pytest.raises(PolicyError, match=r"normalizer\.mean"):
        load_rust_policy(_bad(tmp_path, "short.safetensors", save(short, metadata=meta)))
    rust = load_rust_policy(exported / "tiny.safetensors")
    with pytest.raises(PolicyError, match="observation layout version 2 differs"):
        # Layout 1 (heights on a strip), not the layout 2 it was trained on.
        rust.check(make_config(family="paper", gaits=GAITS, observation_version=1))
    with pytest.raises(PolicyError, match="selects among"):
        rust.check(make_config(family="paper", gaits=("bound", "trot")))
    n = len(rust.native.obs_names)
    obs = np.zeros((2, n))
    obs[1, 4] = np.nan
    with pytest.raises(NonFiniteError, match="observation"):
        rust.native.decide(obs)
    with pytest.raises(ShapeError):
        rust.native.decide(np.zeros((2, n + 1)))
    assert issubclass(PolicyError, QuadgaitError)


def test_the_cli_refuses_a_corrupt_policy_file_with_status_2(
    exported: Path, tmp_path: Path
) -> None:
    bad = _bad(tmp_path, "bad.safetensors", b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    out = tmp_path / "ev"
    r = subprocess.run(
        [sys.executable, "-m", "app.cli", "evaluate", "--selector", str(bad), "--family",
         "paper", "--episodes", "1", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert r.returncode == 2 and "bad.safetensors" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_the_controller_runs_the_exported_policy_itself(exported: Path, tmp_path: Path) -> None:
    from app.run import RunSpec, run

    metrics = run(
        RunSpec(selector=str(exported / "tiny.safetensors"), terrain="flat", duration=2.0),
        tmp_path / "run",
    )
    chosen = metrics["selector"]
    assert chosen["decisions"] == 8, "the first step, then every 0.25 s of 2 s"
    assert not metrics["fell"]
    assert abs(sum(chosen["time_share"].values()) - 1.0) < 1e-9
