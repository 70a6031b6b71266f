"""A move of code must not move behaviour: the seeded runs of ``tests/golden_runs.py`` give
bit for bit what was recorded (tolerance zero), on the recording's MuJoCo, compiler and CPU."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import golden_runs

RECORDED = json.loads(golden_runs.RECORDING.read_text())


def _same_setting() -> str | None:
    from envs.provenance import machine, versions

    now = {**versions(), "cpu_model": machine()["cpu_model"]}
    rec = RECORDED["recorded_with"]
    keys = ("mujoco", "rustc", "numpy", "cpu_model")
    return "; ".join(f"{k} {rec[k]} → {now[k]}" for k in keys if rec[k] != now[k]) or None


@pytest.mark.parametrize("name", list(golden_runs.RUNS))
def test_a_seeded_run_is_bit_identical_to_its_recording(name: str) -> None:
    other = _same_setting()
    if other is not None:
        pytest.skip(
            f"recorded on another setting ({other}): `python tests/golden_runs.py --record`"
        )
    assert golden_runs.RUNS[name]() == RECORDED["runs"][name]
