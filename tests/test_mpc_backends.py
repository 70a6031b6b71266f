"""The MPC backend switch in the scripts: ``quadgait bench env --mpc-backend`` and the recorder
of closed-loop QPs (``app/record_mpc_qps.py``), both with tiny budgets."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from envs import _core
from envs.controller_defaults import DEFAULT_FRICTION_FACES


def test_bench_env_measures_the_chosen_backend(capsys: pytest.CaptureFixture[str]) -> None:
    from training import bench_env

    argv = ["--num-envs", "2", "--seconds", "0.2", "--stagger", "off", "--skip-env"]
    assert bench_env.main([*argv, "--mpc-backend", "condensed"]) == 0
    out = json.loads(capsys.readouterr().out)
    loop = out["synchronized"]
    assert loop["mpc_backend"] == "condensed"
    assert loop["mpc_solves_timed"] > 0 and loop["mpc_solve_us_median"] > 0
    assert loop["mpc_fallbacks"] == 0
    assert "env" not in out
    assert out["versions"]["mujoco"] and out["machine"]["cpu_model"]
    with pytest.raises(SystemExit):
        bench_env.main([*argv, "--mpc-backend", "qpoases"])


def test_recorder_writes_the_rust_record_format(tmp_path: Path) -> None:
    from app import record_mpc_qps

    out, sample = tmp_path / "qps.bin", tmp_path / "sample.bin"
    argv = ["--out", str(out), "--scale", "0.03", "--sample", "5", "--sample-out", str(sample)]
    assert record_mpc_qps.main(argv) == 0
    data = out.read_bytes()
    assert data.startswith(_core.MPC_RECORD_MAGIC)
    records = record_mpc_qps.split_records(data[len(_core.MPC_RECORD_MAGIC) :])
    assert len(records) > 100
    first = np.frombuffer(records[0], dtype="<f4")
    horizon, dt, mu, faces = first[:4]
    assert (horizon, faces) == (10, DEFAULT_FRICTION_FACES)  # the first QPs: the default controller
    assert dt == pytest.approx(1 / 30) and mu == pytest.approx(0.6)
    assert len(record_mpc_qps.split_records(sample.read_bytes()[8:])) == 5
