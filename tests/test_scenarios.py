"""The paper's experiments: a short seeded version of each scenario (the full sweeps are
``quadgait report``), the gait selectors, margin-gated switches and the report pipeline."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest

from app.cli import main as cli_main
from app.report import write_report
from app.scenarios import drop, incline, push, reference, scenario, transition
from app.scenarios.common import centered_mean, settle_time
from envs import _core
from envs.errors import ConfigError, NonFiniteError
from envs.executor import ExecutorSpec
from envs.sim import NOMINAL_HEIGHT, Sim
from policies import SHIPPED_DIR, SHIPPED_NAME

ROOT = Path(__file__).resolve().parent.parent


def test_a_150_newton_push_on_the_trot_is_recovered_within_a_second_and_a_half() -> None:
    for direction in ("front", "left"):
        r = push.trial(push.PushTrial("trot", direction, 150.0, 0.1, seed=0))
        assert r["success"] and not r["fell"], r
        assert r["recovery_s"] <= 1.5
        # The push really moved the robot off its set-point before it came back.
        assert r["peak_position_error_m"] > 0.02
        assert r["mpc_fallbacks"] == 0


def test_a_standing_robot_cannot_take_a_large_side_push() -> None:
    # It has no steps to take: 400 N for 0.2 s (80 N·s) from the side knocks it over. The
    # success criterion can fail.
    r = push.trial(push.PushTrial("stand", "left", 400.0, 0.2, seed=0))
    assert not r["success"]


def test_a_one_metre_drop_lands_and_stands() -> None:
    r = drop.trial(drop.DropTrial(1.0, "roll+15", seed=0))
    assert r["success"] and not r["fell"], r
    assert r["final_tilt_deg"] < 2.0
    assert r["peak_impact_body_weights"] > 2.0  # it did hit the ground


def test_without_landing_mode_a_one_metre_drop_overloads_the_joints() -> None:
    # The standing controller alone (its feet planned on the ground while in the air): what
    # landing mode is for. Measured on seeds 0-2: the impact asks 17-24 times the joints'
    # torque limits without it and 1.5-3.2 times with it; a level drop may still end standing
    # (2 seeds in 3), a pitched one topples (tilt 42-59°, 3 in 3).
    for orientation in ("level", "pitch+15"):
        with_mode = drop.trial(drop.DropTrial(1.0, orientation, seed=0))
        without = drop.trial(drop.DropTrial(1.0, orientation, seed=0, landing=False))
        assert without["peak_torque_ratio"] > 3.0 * with_mode["peak_torque_ratio"], orientation
    assert not without["success"] and without["final_tilt_deg"] > 20.0


def test_the_slope_selector_switches_to_trot_on_the_incline_and_climbs() -> None:
    r = transition.trial(transition.TransitionTrial(20.0, seed=0, selector="slope"))
    assert r["success"] and not r["fell"], r
    assert math.isfinite(r["switch_s"])
    assert r["height_climbed_m"] > 1.3  # 4 m at 20°: 1.46 m
    # The switch was made in a four-foot window with the CoM inside the feet.
    assert r["switch_margin_m"] >= 0.02


def test_a_gentle_slope_needs_no_switch() -> None:
    r = transition.trial(transition.TransitionTrial(10.0, seed=0, selector="stall"))
    assert r["success"]
    assert math.isnan(r["switch_s"])


def test_the_transition_takes_the_evaluators_selector_names_and_a_policy() -> None:
    shipped = SHIPPED_DIR
    assert transition.selector_spec("stall_timer") == "stall"
    assert transition.selector_spec("slope_rule") == "slope"
    assert transition.selector_spec(str(shipped)) == str(shipped / f"{SHIPPED_NAME}.safetensors")
    with pytest.raises(ConfigError, match=r"a policy folder or a \.safetensors"):
        transition.selector_spec("coin_flip")
    # The policy decides inside the Rust controller: its decisions are the switches.
    r = transition.trial(
        transition.TransitionTrial(10.0, seed=0, selector=transition.selector_spec(str(shipped)))
    )
    assert not r["fell"] and r["x_reached_m"] > 4.0, r


def test_the_terrain_aware_reference_leans_into_the_incline() -> None:
    aware = incline.trial(incline.InclineTrial(20.0, "terrain_aware", 0))
    assert aware["success"], aware
    assert abs(aware["mean_pitch_on_slope_deg"] + 20.0) < 4.0
    level = incline.trial(incline.InclineTrial(20.0, "terrain_height", 0))
    assert abs(level["mean_pitch_on_slope_deg"]) < 4.0
    # No torque claim: this test once asserted that leaning in needs less peak torque, but the
    # peak is one step's spike and went either way with the seed and the MPC backend. On the
    # slope (seeds 0 and 1, either backend) the 95th percentiles per joint were: knees front
    # 0.41 vs 0.47 of their limit (aware vs level), hind 0.51 vs 0.41; front hip roll 0.78–0.91
    # vs 0.51. Leaning in moves load from the front knees to the hind knees and front hips.


def test_the_terrain_aware_trot_climbs_30_degrees() -> None:
    # The protocol's defaults: octagonal friction pyramid, foothold search on the map.
    r = incline.trial(incline.InclineTrial(30.0, "terrain_aware", 3))
    assert r["success"] and not r["fell"], r
    assert abs(r["mean_pitch_on_slope_deg"] + 30.0) < 5.0


def test_the_terrain_reference_holds_height_better_than_the_constant() -> None:
    const = reference.trial(reference.ReferenceTrial("constant", 0, duration_s=6.0))
    terrain = reference.trial(reference.ReferenceTrial("terrain_height", 0, duration_s=6.0))
    assert not const["fell"] and not terrain["fell"]
    assert terrain["height_error_rms_m"] < 0.5 * const["height_error_rms_m"]
    amp, wavelength, _ = terrain["sine_fit"]
    assert 0.02 < amp < 0.04 and wavelength == 1.5  # half the 6 cm peak is along x


def test_the_stall_timer_binding() -> None:
    timer = _core.StallTimer(0.5, 0.02, grace_s=0.0)
    assert timer.gait == "bound"
    for k in range(100):
        timer.update(k * 0.01, 1.0)  # not moving
    assert timer.gait == "trot" and timer.fired_at is not None
    assert timer.fired_at == pytest.approx(0.5, abs=0.02)
    with pytest.raises(ConfigError, match="window_s"):
        _core.StallTimer(0.0, 0.02)
    with pytest.raises(ConfigError, match="gait"):
        _core.StallTimer(0.5, 0.02, to_gait="canter")
    with pytest.raises(NonFiniteError):
        timer.update(math.nan, 0.0)


def test_the_slope_selector_binding() -> None:
    sel = _core.SlopeSelector()
    assert sel.update(0.0, math.radians(15.0)) == "trot"
    assert sel.update(0.5, 0.0) == "trot"
    assert sel.update(1.6, 0.0) == "bound"
    with pytest.raises(ConfigError, match="hysteresis"):
        _core.SlopeSelector(10.0, 20.0)


def test_a_switch_that_never_has_margin_is_forced_after_the_longest_wait() -> None:
    # A margin no posture has (1 m) defers the trot → pace switch to the longest wait.
    sim = Sim(None, gait="trot", transition_min_margin=1.0, transition_max_delay_s=0.5)
    command = (0.3, 0.0, 0.0, NOMINAL_HEIGHT)
    sim.run(1.0, command)
    sim.controller.request_gait("walk")
    requested = float(sim.data.time)
    sim.run(2.0, command)
    stats = sim.controller.stats()
    assert stats["gait_switches"] == 1 and stats["forced_switches"] == 1
    assert stats["deferred_switch_steps"] > 0
    switch_t = float(stats["switches"][0, 0])
    assert switch_t - requested >= 0.5
    margins = sim.log.arrays()["margin"]
    assert np.isfinite(margins).any()


def test_switches_are_made_with_the_com_inside_the_feet() -> None:
    sim = Sim(None, gait="trot")
    command = (0.5, 0.0, 0.0, NOMINAL_HEIGHT)
    sim.run(1.5, command)
    for gait in ("walk", "trot", "bound", "trot"):
        sim.controller.request_gait(gait)
        assert not sim.run(1.5, command), gait
    stats = sim.controller.stats()
    assert stats["gait_switches"] == 4 and stats["forced_switches"] == 0
    assert (stats["switches"][:, 1] >= 0.02).all()


def test_smoothing_and_settling_helpers() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    x = np.where(t < 0.5, 1.0, 0.0)
    assert centered_mean(t, x, 0.2)[0] == 1.0
    ok = t >= 0.3
    assert settle_time(t, ok, 0.1) == pytest.approx(0.2)
    assert settle_time(t, ~ok, 0.1) == math.inf


def test_unknown_scenario_and_bad_options_are_clear_errors(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(ConfigError, match="scenario must be one of"):
        scenario("cartwheel")
    with pytest.raises(SystemExit):
        cli_main(["scenario", "push", "--modes", "gallop", "--out", "x"])
    assert "invalid choice" in capsys.readouterr().err


def test_a_scenario_command_writes_metrics_and_plots(tmp_path: Path) -> None:
    code = cli_main(
        [
            "scenario",
            "drop",
            "--heights",
            "0.5",
            "--orientations",
            "level",
            "--seeds",
            "1",
            "--workers",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert code == 0
    payload = json.loads((tmp_path / "metrics.json").read_text())
    assert payload["scenario"] == "drop" and len(payload["trials"]) == 1
    assert payload["summary"]["per_height"][0]["success_rate"] == 1.0
    assert (tmp_path / "success_vs_height.png").stat().st_size > 10_000


def test_the_quick_report_writes_its_table_and_pictures(tmp_path: Path) -> None:
    path = write_report(tmp_path, quick=True, executor=ExecutorSpec(workers=1))
    text = path.read_text()
    assert "| claim | paper | ours | scenario |" in text
    assert "Quick mode" in text
    for line in text.splitlines():
        if line.startswith("![") and "(" in line:
            assert (tmp_path / line.split("(")[1].rstrip(")")).exists(), line
    # Rerunning one scenario reuses the others' results.
    write_report(tmp_path, quick=True, executor=ExecutorSpec(workers=1), only=("reference",))
    assert "## push" in path.read_text()


def test_the_incline_ablation_switches_reach_the_trials() -> None:
    parser = argparse.ArgumentParser()
    incline.add_arguments(parser)
    args = parser.parse_args(["--slopes", "30", "--up-only", "--seeds", "1"])
    (on,) = [t for t in incline.grid(args) if t.reference == "terrain_aware"]
    assert on.swing_feedforward and on.reach_for_ground
    assert on.friction_faces == 8 and on.foothold_search == incline.FOOTHOLD_SEARCH
    args = parser.parse_args(
        ["--slopes", "30", "--up-only", "--seeds", "1", "--no-reach", "--no-swing-feedforward"]
    )
    (off,) = [t for t in incline.grid(args) if t.reference == "terrain_aware"]
    assert not off.swing_feedforward and not off.reach_for_ground


def test_metrics_are_written_as_strict_json_with_null_for_non_finite_values(tmp_path: Path) -> None:
    from envs.files import write_json

    path = tmp_path / "m.json"
    write_json(path, {"a": float("nan"), "b": np.array([1.0, np.inf]), "c": np.float64(2.5)})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": 2.5}


def test_robustness_perturbs_the_simulated_robot_and_not_the_controller() -> None:
    from app.scenarios import robustness
    from envs.robot_model import build_model

    model = build_model(None)
    torso = model.body("body").id
    mass, ipos = float(model.body_mass.sum()), model.body_ipos[torso].copy()
    robustness.perturb_model(model, torso, {"mass": 1.2, "motor": 0.8, "joint_damping": 0.5})
    assert float(model.body_mass.sum()) == pytest.approx(1.2 * mass)
    assert np.allclose(model.actuator_gear[:, 0], 0.8 * build_model(None).actuator_gear[:, 0])
    assert np.all(model.dof_damping[6:] >= 0.5)
    model = build_model(None)
    robustness.perturb_model(model, torso, {"payload": 10.0})
    # The payload's 10 kg 10 cm ahead moves the torso's centre of mass forward.
    m_torso = float(build_model(None).body_mass[torso])
    assert model.body_ipos[torso, 0] - ipos[0] == pytest.approx(1.0 / (m_torso + 10.0))
    # The centre of mass MuJoCo reports follows the perturbed masses (its subtree masses are
    # recomputed): every mass scaled by 0.8 leaves it where it was.
    model = build_model(None)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    data.qpos[0] = 10.0
    mujoco.mj_forward(model, data)
    com = data.subtree_com[torso].copy()
    robustness.perturb_model(model, torso, {"mass": 0.8})
    mujoco.mj_forward(model, data)
    assert model.body_subtreemass[torso] == pytest.approx(0.8 * mass)
    assert np.allclose(data.subtree_com[torso], com)
    # One trial: nominal bound over a paper course reaches the goal (course 10: 15°, which the
    # bound climbs with margin; not the 26° of course 0, where it succeeds on 9 seeds in 10).
    ok = robustness.trial(robustness.RobustnessTrial("paper", "bound", "nominal", 0.0, 10))
    assert ok["success"] and ok["x_reached_m"] >= ok["goal_x_m"]
    # With 10 ms latency the trot climbs when the controller predicts the state forward by the
    # delay; uncompensated, 20 ms topples it within about a second (on every seed measured;
    # 10 ms is near the edge: 5 ms climbs, 10 ms falls).
    late = robustness.RobustnessTrial("paper", "trot", "latency_ms", 10.0, 0)
    assert robustness.trial(late)["success"]
    uncompensated = robustness.RobustnessTrial("paper", "trot", "latency_ms", 20.0, 0, False)
    assert robustness.trial(uncompensated)["fell"]
    assert (
        robustness.settings(robustness.RobustnessTrial("paper", "trot", "all", 1.0, 0))[
            "latency_ms"
        ]
        == 10.0
    )


def test_a_robustness_update_replaces_its_cells_and_keeps_the_others(tmp_path: Path) -> None:
    from app.scenarios import robustness

    parser = argparse.ArgumentParser()
    robustness.add_arguments(parser)
    old = {"course": "paper", "gait": "trot", "level": 0.0, "seed": 0, "success": False}
    kept = {**old, "perturbation": "pushes", "level": 100.0, "fell": True}
    stale = {**old, "perturbation": "nominal", "fell": True}
    payload = {"scenario": "robustness", "trials": [kept, stale]}
    (tmp_path / "metrics.json").write_text(json.dumps(payload))
    options = ["--courses", "paper", "--gaits", "trot", "--perturbations", "nominal"]
    args = parser.parse_args([*options, "--seeds", "1", "--update"])
    args.out, args.executor = str(tmp_path), ExecutorSpec(workers=1)
    robustness.main(args)
    trials = json.loads((tmp_path / "metrics.json").read_text())["trials"]
    assert [t["perturbation"] for t in trials] == ["pushes", "nominal"]
    assert trials[1]["success"], "the nominal cell was rerun, not kept"
    args = parser.parse_args([*options, "--levels", "7", "--update"])
    args.out = str(tmp_path)
    with pytest.raises(ConfigError, match="no trials"):
        robustness.main(args)


def test_the_robustness_map_and_held_out_seeds_reach_the_trials_and_the_cells() -> None:
    from app.scenarios import robustness

    parser = argparse.ArgumentParser()
    robustness.add_arguments(parser)
    options = ["--courses", "paper", "--gaits", "trot", "--perturbations", "estimated_state"]
    args = parser.parse_args([*options, "--map", "perceived", "--seeds", "2", "--first-seed", "10"])
    trials = robustness.grid(args)
    assert {(t.map, t.level, t.seed) for t in trials} == {
        ("perceived", level, seed) for level in (0.0, 1.0) for seed in (10, 11)
    }
    assert trials[0].map_noise == 0.02 and trials[0].map_dropout == 0.01
    assert trials[0].slip_speed == robustness.SLIP_SPEED > 0.0
    off = robustness.grid(parser.parse_args([*options, "--slip-speed", "0"]))
    assert {t.slip_speed for t in off} == {0.0}
    with pytest.raises(ConfigError, match="slip-speed"):
        robustness.grid(parser.parse_args([*options, "--slip-speed", "-0.1"]))
    with pytest.raises(ConfigError, match="map_noise"):
        robustness.grid(parser.parse_args([*options, "--map", "perceived", "--map-noise", "-1"]))
    # The same cell on the two maps stays two cells; a record from before the option is exact.
    record = {"course": "paper", "gait": "trot", "perturbation": "nominal", "level": 0.0}
    perceived = {**record, "map": "perceived", "success": True, "fell": False}
    exact = {**record, "success": False, "fell": True}
    summary = robustness.summarize([perceived, exact])
    assert [(c["map"], c["success_rate"]) for c in summary["cells"]] == [
        ("exact", 0.0),
        ("perceived", 1.0),
    ]
    assert list(summary["below_90"]) == ["paper/trot/nominal"]


def test_the_robustness_friction_estimate_is_its_own_cell_and_lowers_mu_on_slippery_ground(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from app.scenarios import robustness

    parser = argparse.ArgumentParser()
    robustness.add_arguments(parser)
    options = ["--courses", "paper", "--gaits", "trot", "--perturbations", "friction"]
    trials = robustness.grid(parser.parse_args([*options, "--friction-estimate", "--seeds", "1"]))
    assert {t.friction_estimate for t in trials} == {True}
    assert not any(t.friction_estimate for t in robustness.grid(parser.parse_args(options)))
    record = {"course": "paper", "gait": "trot", "perturbation": "friction", "level": 0.5}
    summary = robustness.summarize(
        [
            {**record, "success": False, "fell": True},
            {**record, "friction_estimate": True, "success": True, "fell": False},
        ]
    )
    assert [(c["friction_estimate"], c["success_rate"]) for c in summary["cells"]] == [
        (False, 0.0),
        (True, 1.0),
    ]
    # Paper course 3 climbs 30° on feet of μ 0.35: the planned μ 0.6 slides (at μ 0.5 the
    # estimate ends near 0.49 on average, too close to call), the estimate drops below 0.5 and
    # stays within its floor.
    made: list[Sim] = []
    real_sim = robustness.Sim

    def sim(*args: Any, **kwargs: Any) -> Sim:
        made.append(real_sim(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(robustness, "Sim", sim)
    slippery = robustness.RobustnessTrial(
        "paper", "trot", "friction", 0.35, 3, friction_estimate=True
    )
    robustness.trial(slippery)
    controller = made[-1].controller
    assert controller.stats()["slips"] >= 1
    assert 0.3 <= controller.last_output()["mu"] < 0.5


def test_the_robustness_stall_timer_arm_switches_on_its_rule(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from app.scenarios import robustness

    # Its settings are the benchmark's tuned ones for both courses.
    repo = Path(__file__).resolve().parents[1]
    tuned = json.loads((repo / "reports/selector/tuned.json").read_text())["stall_timer"]
    for course in robustness.COURSES:
        assert tuned[course]["params"] == robustness.STALL_TIMER
    # The tuned rule never fires on a nominal paper course: the bound does not stall there.
    nominal = robustness.trial(
        robustness.RobustnessTrial("paper", "stall_timer", "nominal", 0.0, 10)
    )
    assert nominal["success"] and nominal["stall_fired_s"] is None
    # A threshold no robot meets (10 m per 0.5 s) fires as the 1 s grace period ends, and the
    # trot it switches to finishes the course, slower than the bound.
    monkeypatch.setitem(robustness.STALL_TIMER, "epsilon_m", 10.0)
    forced = robustness.trial(
        robustness.RobustnessTrial("paper", "stall_timer", "nominal", 0.0, 10)
    )
    assert forced["stall_fired_s"] == pytest.approx(1.0, abs=0.3)
    assert forced["success"] and forced["time_s"] > nominal["time_s"]


def test_the_robustness_policy_arm_decides_in_the_controller() -> None:
    from app.scenarios import robustness

    trial = robustness.RobustnessTrial("paper", SHIPPED_NAME, "nominal", 0.0, 10)  # 15°
    r = robustness.trial(trial)
    # One decision per 0.25 s of the run, made by the Rust decider on the shipped policy.
    assert r["policy_decisions"] == pytest.approx(r["time_s"] / 0.25, abs=2)
    assert r["success"]
