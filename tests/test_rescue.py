"""The late-switch rescue (``training/rescue.py``): Δ = 0 replays the benchmark's episode, a
switch Δ before its end changes it, and the summary counts what was saved and what flips."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from envs.errors import ConfigError
from training.arms import resolve
from training.evaluate import evaluate
from training.rescue import falls, rescue, summarize


def test_a_zero_delta_replays_the_episode_and_an_earlier_switch_trots_to_the_goal() -> None:
    (episode,) = evaluate(resolve("bound", "paper"), "paper", 1, progress=False)
    row = {**dataclasses.asdict(episode), "return": episode.ret}
    (course,) = rescue("paper", [row], (0.0, 6.0))
    replay, switched = course["runs"]
    assert replay["return"] == episode.ret and replay["reached_goal"] == episode.success
    # Trotting the last 6 s of a 13 s bound: slower, so it returns less, and still arrives.
    assert switched["reached_goal"] and switched["return"] < episode.ret


def test_the_summary_counts_the_saved_the_replays_and_the_chaotic_courses() -> None:
    def course(index: int, saved: list[bool]) -> dict[str, object]:
        runs = [{"delta_s": 0.0, "reached_goal": False, "fell": True}]
        runs += [
            {"delta_s": 0.5 * (k + 1), "reached_goal": s, "fell": not s}
            for k, s in enumerate(saved)
        ]
        return {"index": index, "runs": runs}

    courses = [
        course(1, [False, True, True]),
        course(2, [True, False, True]),
        course(3, [False] * 3),
    ]
    summary = summarize(courses, (0.0, 0.5, 1.0, 1.5))
    assert summary["falls"] == 3 and summary["replayed"] == 3
    assert summary["saved_share"] == {"0": 0.0, "0.5": 1 / 3, "1": 1 / 3, "1.5": 2 / 3}
    assert summary["saved_by_some_delta"] == 2 and summary["chaotic"] == [2]


def test_missing_benchmark_episodes_name_the_command_that_makes_them(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="quadgait evaluate --selector bound"):
        falls(tmp_path / "bound" / "episodes.jsonl", "mixed")
