"""Foothold selection over holes and edges in closed loop with MuJoCo (the crafted-map cases are
the Rust unit tests of ``foothold_search.rs`` and ``holes.rs``): a gap too wide to step over
stops the robot before it, standing; a gap it can step over is crossed."""

from __future__ import annotations

import numpy as np
import pytest

from envs.controller import GAIT_SPEEDS
from envs.sim import NOMINAL_HEIGHT, Sim
from envs.terrain import Course, GapsSegment, course_from_difficulty
from training.gait_map import goal_x

FEET = ("FL_foot", "FR_foot", "HL_foot", "HR_foot")


def _sim(ground: object, gait: str, map: str = "exact") -> Sim:
    return Sim(
        ground,  # type: ignore[arg-type]
        gait=gait,
        reference="terrain_aware",
        friction_faces=8,
        foothold_search=0.08,
        map=map,
    )


@pytest.mark.parametrize(
    ("gait", "map"), [("trot", "exact"), ("bound", "exact"), ("trot", "perceived")]
)
def test_a_gap_wider_than_the_reach_stops_the_robot_before_it_standing(gait: str, map: str) -> None:
    # 70 cm across, a metre deep: wider than a foot can be moved on from either rim (0.45 m).
    run_up, spacing = 0.5, 1.0
    ground = Course(
        [GapsSegment(gap_width=0.7, num_gaps=1, spacing=spacing, depth=1.0)], run_up=run_up
    ).build()
    rim = run_up + spacing
    sim = _sim(ground, gait, map)
    feet = [sim.model.geom(name).id for name in FEET]
    command = (GAIT_SPEEDS[gait], 0.0, 0.0, NOMINAL_HEIGHT)
    assert not sim.run(6.0, command)
    data = sim.data
    assert sim.controller.gait == "stand"
    assert abs(float(data.qvel[0])) < 0.02
    feet_x = [float(data.geom_xpos[f][0]) for f in feet]
    # Every foot on the near side, the ring's margin (7.5 cm) clear of the rim, and the body
    # stopped within half a metre of it (it walked up to it).
    assert max(feet_x) <= rim - 0.07, feet_x
    assert rim - max(feet_x) < 0.5, feet_x
    assert abs(float(data.qpos[2]) - NOMINAL_HEIGHT) < 0.05


@pytest.mark.parametrize("map", ["exact", "perceived"])
def test_the_trot_steps_over_gaps_it_can_cross(map: str) -> None:
    # Level 0.5: three gaps of 22.5 cm, 80 cm apart.
    ground = course_from_difficulty("gaps", 0.5, seed=0).build()
    sim = _sim(ground, "trot", map)
    goal = goal_x(ground)
    command = (GAIT_SPEEDS["trot"], 0.0, 0.0, NOMINAL_HEIGHT)
    com = sim.data.subtree_com[sim.torso]
    safe_targets = []
    for _ in range(round(14.0 / sim.dt)):
        assert not sim.step(command), f"fell at x = {com[0]:.2f} m"
        out = sim.controller.last_output()
        targets, safe = out["swing_targets"], out["foothold_safe"]
        for leg, in_contact in enumerate(out["contact"]):
            # A stance leg has no target; a swinging one has a target and a search verdict.
            assert np.isnan(targets[leg]).all() == in_contact
            assert (safe[leg] is None) == in_contact
            if safe[leg]:
                safe_targets.append(targets[leg, :2])
        if com[0] >= goal:
            break
    assert com[0] >= goal
    # Every target the search called safe lies on the course's solid ground, not over a gap
    # (the floor is a metre down; the ground is level at 0 elsewhere).
    assert len(safe_targets) > 100
    ground_under = ground.height(np.array(safe_targets))
    assert ground_under.min() > -0.05, np.array(safe_targets)[ground_under.argmin()]
