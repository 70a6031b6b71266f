"""The per-gait map (``training.gait_map``): one real trial, and the summary's gait comparison on
synthetic trials (the full map is ``python -m training.gait_map``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from training import gait_map


def test_a_trot_crosses_easy_sine_ground() -> None:
    r = gait_map.trial(gait_map.GaitMapTrial("sine", 0.25, "trot", seed=0))
    assert r["success"] and not r["fell"] and not r["stalled"], r
    assert r["x_reached_m"] >= r["goal_x_m"]
    # Started from rest, it still averages close to the commanded 0.5 m/s.
    assert 0.35 < r["mean_speed_mps"] <= 0.55
    assert r["time_s"] < r["time_limit_s"]
    assert 0.0 < r["max_torque_ratio"] <= 1.0


def _synthetic(gait: str, success: bool, speed: float) -> dict[str, Any]:
    return {
        "kind": "rocks",
        "level": 0.5,
        "gait": gait,
        "seed": 0,
        "success": success,
        "fell": not success,
        "stalled": False,
        "mean_speed_mps": speed,
        "max_torque_ratio": 0.5,
    }


def test_summarize_compares_the_gaits_per_cell(tmp_path: Path) -> None:
    trials = [_synthetic("bound", True, 0.9), _synthetic("trot", True, 0.45)]
    s = gait_map.summarize(trials)
    assert len(s["cells"]) == 2
    bound = next(c for c in s["cells"] if c["gait"] == "bound")
    assert bound["trials"] == 1 and bound["success_rate"] == 1.0 and bound["fall_rate"] == 0.0
    assert bound["mean_speed_mps"] == 0.9
    (comp,) = s["comparisons"]
    assert comp["better_gait"] == "bound" and comp["bound_wins"]
    assert s["bound_wins"] == [["rocks", 0.5]]
    assert "| rocks | 0.5 | 100% | 0.90 | 100% | 0.45 | bound (bound wins) |" in gait_map.table(s)
    gait_map.plot(s, tmp_path)
    assert (tmp_path / "gait_map.png").stat().st_size > 0

    # A bound that falls loses to a trot that arrives, however fast it was going.
    s = gait_map.summarize([_synthetic("bound", False, 0.9), _synthetic("trot", True, 0.45)])
    assert s["comparisons"][0]["better_gait"] == "trot" and not s["bound_wins"]
    # Both falling: neither gait is worth selecting.
    s = gait_map.summarize([_synthetic("bound", False, 0.9), _synthetic("trot", False, 0.45)])
    assert s["comparisons"][0]["better_gait"] == "neither" and not s["bound_wins"]
