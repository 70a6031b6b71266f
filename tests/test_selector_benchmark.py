"""The gait-selection benchmark: families, selectors, the paired evaluator, its intervals and the
``quadgait evaluate`` command (a short seeded run, and bad input)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs import _core
from envs.batch import course_seed
from envs.errors import ConfigError, PolicyError
from envs.families import FAMILIES, LEVEL_GRID, STAIRS_MAX_LEVEL, cell_family, family
from envs.gait_env import GaitVecEnv, make_config
from training.arms import Arm, oracle_plan, resolve
from training.evaluate import GAITS, bootstrap_ci, evaluate, summarize

ROOT = Path(__file__).resolve().parent.parent
SHORT = "cell:flat@0:paper"
"""A one-segment family of flat ground: an episode of a few simulated seconds."""


def test_families_draw_the_same_course_from_the_same_seed_and_stay_in_their_grid() -> None:
    for name, fam in FAMILIES.items():
        a, draws = fam.course(7)
        b, _ = fam.course(7)
        assert a == b
        ta, tb = a.build(), b.build()
        assert np.array_equal(ta.heights, tb.heights)
        assert a.length == pytest.approx(fam.length_m), name
        assert len(draws) == fam.num_segments
        assert all(d.level in fam.levels and d.kind in fam.kinds for d in draws)
    assert set(FAMILIES["paper"].levels) <= set(LEVEL_GRID)
    # Different seeds, different courses (somewhere among a few).
    assert len({FAMILIES["mixed"].draws(s)[0] for s in range(10)}) > 5
    # Stairs never steeper than the robot's code-stair envelope, and the map measures what is drawn.
    for fam in (FAMILIES["mixed"], FAMILIES["heldout"]):
        stairs = [d for s in range(200) for d in fam.draws(s)[0] if d.kind == "stairs"]
        assert stairs and max(d.level for d in stairs) == STAIRS_MAX_LEVEL
        assert {d.key for d in stairs} <= {d.key for d in fam.segment_draws()}
    assert course_seed("train", 3) != course_seed("eval", 3)


def test_unknown_families_and_bad_cells_are_refused() -> None:
    with pytest.raises(ConfigError, match="family must be one of"):
        family("moon")
    with pytest.raises(ConfigError):
        cell_family("cell:nonsense")
    cell = family("cell:stairs@1:down:mixed")
    assert cell.fixed_segments is not None and cell.fixed_segments[0].descending
    with pytest.raises(ConfigError):
        make_config(family="moon")


def test_the_family_config_carries_its_reward_limit_and_controller() -> None:
    fam = FAMILIES["mixed"]
    cfg = make_config(family="mixed")
    assert cfg.w_time == fam.reward.time
    assert cfg.episode_s == fam.time_limit_s
    assert cfg.friction_faces == fam.controller.friction_faces
    assert cfg.foothold_search == fam.controller.foothold_search
    assert cfg.goal_x == fam.goal_x
    # The slowest gait gets about twice its nominal time to the goal.
    assert fam.time_limit_s >= 2 * fam.goal_x / 0.5


def test_each_rule_decides_on_crafted_inputs() -> None:
    timer = _core.Selector.stall_timer(0.5, 0.1, grace_s=1.0)
    slope = _core.Selector.slope_rule(15.0)
    for k in range(30):
        t = 0.1 * k
        x = min(t, 2.0)  # stalls at x = 2 m from t = 2 s
        g_timer = timer.decide(t, x, 0.0, [])
        g_slope = slope.decide(t, x, math.radians(20.0) if t > 2.5 else 0.0)
        if t < 2.0:
            assert g_timer == "bound" and g_slope == "bound"
    assert g_timer == "trot" and g_slope == "trot"
    timer.reset()
    assert timer.decide(0.0, 0.0) == "bound"
    assert _core.Selector.fixed("trot").decide(0.0, 0.0) == "trot"
    with pytest.raises(ConfigError):
        _core.Selector.fixed("moonwalk")
    with pytest.raises(ConfigError):
        _core.Selector.stall_timer(-1.0, 0.1)
    oracle = _core.Selector.oracle("bound", [(3.0, "trot"), (7.0, "bound")])
    assert [oracle.decide(0.0, x) for x in (1.0, 3.5, 8.0)] == ["bound", "trot", "bound"]
    assert oracle.kind == "oracle"


def test_the_oracle_plans_each_segment_ahead_of_it() -> None:
    fam = FAMILIES["mixed"]
    course, draws = fam.course(3)
    spans = course.build().spans
    table = {d.key: "trot" for d in draws}
    plan = oracle_plan(table, draws, spans, "bound")
    segments = [s for s in spans if s.kind != "flat"]
    assert len(plan) == 2 * len(draws)
    xs = [x for x, _ in plan]
    assert xs == sorted(xs)
    assert plan[0] == (segments[0].x_start - 1.0, "trot")
    assert plan[1] == (segments[0].x_end, "bound")


def test_selector_names_resolve_and_bad_ones_are_refused() -> None:
    assert resolve("trot", "paper").kind == "fixed"
    arm = resolve("stall_timer:window_s=1,epsilon_m=0.3", "paper")
    assert arm.params["window_s"] == 1.0 and arm.params["epsilon_m"] == 0.3
    # Every benchmark arm runs its family's controller: the foothold arm changes nothing of it,
    # and a radius of its own is refused.
    for name in ("trot", "bound", "stall_timer", "slope_rule", "footholds", "oracle"):
        assert resolve(name, "mixed").overrides() == {}, name
    with pytest.raises(ConfigError, match="parameters"):
        resolve("footholds:foothold_search_m=0.12", "mixed")
    assert resolve("footholds:map=perceived", "mixed").overrides()["map"] == "perceived"
    with pytest.raises(ConfigError, match="footholds map"):
        resolve("footholds:map=guessed", "mixed")
    with pytest.raises(ConfigError, match="bound or trot"):
        resolve("footholds:gait=pace", "mixed")
    with pytest.raises(ConfigError, match="selector must be one of"):
        resolve("magic", "paper")
    with pytest.raises(ConfigError, match="parameters"):
        resolve("slope_rule:speed=3", "paper")
    with pytest.raises(PolicyError):
        resolve("no/such/policy", "paper")


def test_bootstrap_intervals_cover_a_known_mean() -> None:
    rng = np.random.default_rng(0)
    sample = rng.normal(2.0, 1.0, 400)
    lo, hi = bootstrap_ci(sample)  # type: ignore[misc]
    assert lo < 2.0 < hi
    # About ±1.96 σ/√n.
    assert hi - lo == pytest.approx(2 * 1.96 / math.sqrt(400), rel=0.2)
    assert bootstrap_ci([]) is None
    assert bootstrap_ci([3.0, 3.0, 3.0]) == [3.0, 3.0]
    assert bootstrap_ci(sample) == bootstrap_ci(sample)  # seeded


def test_the_evaluator_pairs_every_selector_on_the_same_courses() -> None:
    runs = {
        gait: evaluate(
            Arm(gait, "fixed", {"gait": gait}, start_gait=gait),
            SHORT,
            3,
            seed_offset=5,
            num_envs=2,
            progress=False,
        )
        for gait in GAITS
    }
    for eps in runs.values():
        assert [e.index for e in eps] == [5, 6, 7]
        assert [e.course_seed for e in eps] == [course_seed("eval", k) for k in (5, 6, 7)]
        assert all(e.success for e in eps)
    # Flat ground: the bound gets there in about half the trot's time, and earns more.
    t_bound = np.median([e.time_s for e in runs["bound"]])
    t_trot = np.median([e.time_s for e in runs["trot"]])
    assert t_bound < 0.7 * t_trot
    s = summarize(runs["bound"])
    assert s["episodes"] == 3 and s["success_rate"] == 1.0
    assert s["return_mean"] > summarize(runs["trot"])["return_mean"]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, cwd=ROOT
    )


def test_quadgait_evaluate_writes_strict_json(tmp_path: Path) -> None:
    out = tmp_path / "ev"
    r = _cli(
        "evaluate",
        "--selector",
        "bound",
        "--family",
        SHORT,
        "--episodes",
        "2",
        "--num-envs",
        "2",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    text = (out / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    summary = json.loads(text)
    versions = summary["versions"]
    assert versions["mujoco"] == _installed("mujoco") and len(versions["git_commit"]) == 40
    assert summary["machine"]["cores"] >= 1
    s = summary["families"][SHORT]
    assert s["episodes"] == 2
    for key in (
        "success_rate",
        "fall_rate",
        "time_to_goal_s_median",
        "cost_of_transport_median",
        "return_mean",
        "switches_mean",
    ):
        assert key in s and f"{key}_ci" in s
    lines = (out / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 2 and json.loads(lines[0])["trace"][0][1] == "bound"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--selector", "magic", "--family", "paper"), "selector must be one of"),
        (("--selector", "trot", "--family", "moon"), "family must be one of"),
        (("--selector", "missing/policy", "--family", "paper"), "no policy folder"),
    ],
)
def test_quadgait_evaluate_refuses_bad_input_and_writes_nothing(
    tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    out = tmp_path / "ev"
    r = _cli("evaluate", *args, "--episodes", "1", "--out", str(out))
    assert r.returncode == 2
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_corrupt_and_mismatched_policies_are_refused(tmp_path: Path) -> None:
    from sb3_contrib import MaskablePPO

    from policies.loader import load_policy, save_policy

    # A policy whose observation layout does not match the family's (layout 1 with a shorter
    # terrain strip: the version is the policy's, its entries are not the family's).
    config = make_config(family="paper", gaits=GAITS, strip=(0.2, 0.4), observation_version=1)
    env = GaitVecEnv(1, config)
    model = MaskablePPO("MlpPolicy", env, n_steps=8, batch_size=8, seed=0, device="cpu")
    folder = save_policy(model, config, tmp_path / "small", profile="default")
    policy = load_policy(folder)
    assert policy.gaits == GAITS
    with pytest.raises(PolicyError, match="observes"):
        policy.check(make_config(family="paper", gaits=GAITS, observation_version=1))
    with pytest.raises(PolicyError, match="observes"):
        policy.check(make_config(family="paper", gaits=GAITS))  # layout 2: another layout
    r = _cli(
        "evaluate",
        "--selector",
        str(folder),
        "--family",
        "paper",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "ev"),
    )
    assert r.returncode == 2 and "observes" in r.stderr
    assert not (tmp_path / "ev").exists()
    # Corrupt files.
    (folder / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(PolicyError, match="cannot be loaded"):
        load_policy(folder)
    (folder / "policy.json").write_text("{")
    with pytest.raises(PolicyError, match="not valid JSON"):
        load_policy(folder)


def test_the_report_tables_every_arm_with_its_margin(tmp_path: Path) -> None:
    from training.evaluate import run
    from training.selector_report import write_report

    for name in ("trot", "bound", "oracle"):
        run({SHORT: resolve(name, SHORT)}, 2, tmp_path / "results" / name, num_envs=2)
    path = write_report(tmp_path)
    text = path.read_text()
    assert "| oracle |" in text and "Margins over the best fixed gait (bound" in text
    assert (tmp_path / "returns.png").stat().st_size > 1000
    assert (tmp_path / "traces.png").stat().st_size > 1000


def test_the_learned_selectors_win_is_judged_against_the_stated_bars(tmp_path: Path) -> None:
    from training.selector_report import _win_rows

    def entry(success: float, ret: float, switches: float = 1.0) -> dict[str, object]:
        return {"success_rate": success, "return_mean": ret, "switches_mean": switches}

    def summaries(ppo: dict[str, object]) -> dict[str, dict[str, object]]:
        base = {
            "trot": entry(0.9, 5.0),
            "bound": entry(0.7, 10.0),
            "stall_timer": entry(0.8, 11.0),
            "slope_rule": entry(0.8, 10.5),
            "footholds": entry(0.7, 10.0),
            "oracle": entry(0.95, 12.0),
            "hindsight": entry(0.97, 15.0, 0.8),
        }
        out = {n: {"families": {"heldout": e}} for n, e in base.items()}
        out["ppo (5 seeds)"] = {"families": {"heldout": ppo}}
        return out

    results = tmp_path / "results"  # no episodes: the paired test only binds on mixed

    # On heldout: above every baseline (the oracle's 12), success within 2 points of the best
    # (0.95), a third of the gap to the hindsight oracle closed, at most twice its switches.
    def verdict(ppo: dict[str, object]) -> str:
        rows = _win_rows(summaries(ppo), results)
        return next(r for r in rows if r.startswith("| ppo (5 seeds) | heldout |"))

    assert verdict(entry(0.94, 13.2)).endswith("| yes |")
    assert verdict(entry(0.92, 13.2)).endswith("| no |")  # success
    assert verdict(entry(0.94, 12.5)).endswith("| no |")  # a sixth
    assert verdict(entry(0.94, 13.2, 1.7)).endswith("| no |")  # chatter
    # On paper: at least the stall timer's return.
    both = summaries(entry(0.94, 13.2))
    both["stall_timer"]["families"]["paper"] = entry(0.8, 7.0)
    both["ppo (5 seeds)"]["families"]["paper"] = entry(0.8, 6.9)
    paper = [r for r in _win_rows(both, results) if "on `paper`" in r]
    assert paper and paper[0].endswith("| no |") and "6.90 against 7.00" in paper[0]
    assert "No learned arm" in "".join(_win_rows({"trot": {"families": {}}}, results))


def test_a_deployed_arm_is_judged_against_its_exact_row() -> None:
    from training.selector_report import _deployment_rows

    def fam(success: float) -> dict[str, object]:
        return {"families": {"mixed": {"success_rate": success, "return_mean": 10.0}}}

    exact = {"bound": fam(0.84), "trot": fam(0.90)}
    deployed = {"bound@deployed": fam(0.80), "trot@deployed": fam(0.80), "nope@deployed": fam(1)}
    rows = _deployment_rows(deployed, exact, {})
    verdicts = {r.split(" | ")[0].lstrip("| "): r for r in rows if r.startswith("| ")}
    assert verdicts["bound@deployed"].endswith("| yes |")  # 4 points below
    assert verdicts["trot@deployed"].endswith("| no |")  # 10 points below
    assert verdicts["nope@deployed"].endswith("| – |")  # no exact row to compare with
    assert _deployment_rows({}, exact, {}) == []


def _installed(name: str) -> str:
    from importlib import metadata

    return metadata.version(name)


def test_learning_curves_plot_the_seeds_that_have_a_training_return(tmp_path: Path) -> None:
    from training.selector_report import plot_learning_curves

    group = tmp_path / "training" / "ppo-mixed"
    group.mkdir(parents=True)
    header = "decisions,return_mean,validation_return_mean\n"
    # A short run: no training episode ended, only validation returns.
    (group / "seed-0.csv").write_text(header + "16,,3.0\n32,,4.0\n")
    assert plot_learning_curves(tmp_path / "training", tmp_path) is None
    assert not (tmp_path / "learning_curves.png").exists()
    (group / "seed-1.csv").write_text(header + "16,2.0,\n32,5.0,6.0\n")
    path = plot_learning_curves(tmp_path / "training", tmp_path)
    assert path is not None and path.stat().st_size > 0


def test_the_hindsight_oracle_is_a_ceiling_on_every_course(tmp_path: Path) -> None:
    fam = "cell:incline@0.875:paper"  # one 26° segment: the trot climbs it, the bound may not
    r = _cli("evaluate", "--selector", "hindsight", "--family", fam, "--episodes", "3",
             "--num-envs", "3", "--out", str(tmp_path / "hindsight"))  # fmt: skip
    assert r.returncode == 0, r.stderr
    episodes = [
        json.loads(line)
        for line in (tmp_path / "hindsight" / "episodes.jsonl").read_text().splitlines()
    ]
    summary = json.loads((tmp_path / "hindsight" / "summary.json").read_text())
    search = summary["families"][fam]["search"]
    assert search["candidates"] == 3 and search["episodes_run"] + search["episodes_shared"] == 9
    for name in ("trot", "bound", "oracle"):
        arm = resolve(name, fam)
        others = evaluate(arm, fam, 3, num_envs=3, progress=False)
        for h, o in zip(episodes, others, strict=True):
            assert h["index"] == o.index and h["return"] >= o.ret, (name, h, o)
            if name != "oracle":  # a candidate itself: the same episode, bit for bit
                assert h["plan_returns"][name] == o.ret
    assert all(e["plan"] in e["plan_returns"] for e in episodes)


def test_a_plan_stands_in_for_a_sibling_only_before_their_first_difference() -> None:
    from types import SimpleNamespace

    from training.hindsight import _stand_in, candidates, first_difference

    assert [n for n, _ in candidates(2, "bound")] == [
        "trot", "bound", "plan:trot,trot", "plan:trot,bound", "plan:bound,trot"
    ]  # fmt: skip
    assert first_difference(("trot", "bound"), ("trot", "trot")) == 1
    assert first_difference(("trot",), ("trot",)) is None
    starts = [3.0, 10.0]  # the two segments' switch points on this course
    plans = {"plan:trot,trot": ("trot", "trot")}
    fell_early = {"plan:trot,trot": {0: SimpleNamespace(x_max_m=6.0)}}
    assert (
        _stand_in(("trot", "bound"), 0, plans, fell_early, starts)
        is fell_early["plan:trot,trot"][0]
    )  # it fell before segment 2's switch point: the same episode
    went_on = {"plan:trot,trot": {0: SimpleNamespace(x_max_m=12.0)}}
    assert _stand_in(("trot", "bound"), 0, plans, went_on, starts) is None
    assert _stand_in(("bound", "bound"), 0, plans, fell_early, starts) is None  # differs at 0


def test_every_arm_of_a_family_runs_the_same_controller() -> None:
    from training.evaluate import controller_block

    for fam in ("paper", "mixed", "heldout", "gaps"):
        blocks = [
            controller_block(resolve(n, fam), fam, "default")
            for n in (
                "trot",
                "bound",
                "stall_timer",
                "slope_rule",
                "footholds",
                "oracle",
                "hindsight",
            )
        ]
        assert all(b == blocks[0] for b in blocks), fam
        assert blocks[0]["foothold_search"] == FAMILIES[fam].controller.foothold_search
        assert blocks[0]["mpc_backend"] == "condensed"  # the one training uses too


def test_a_learned_arms_iqm_pools_its_seeds_with_a_stratified_interval(tmp_path: Path) -> None:
    from training.selector_report import seed_iqm

    results = tmp_path / "results"
    rng = np.random.default_rng(0)
    # Three seeds on 40 courses: returns around 10, one seed collapsed to around 2 on half of
    # them; the IQM trims the tails the mean keeps.
    table = rng.normal(10.0, 1.0, (3, 40))
    table[2, :20] = rng.normal(2.0, 0.5, 20)
    for s, row in enumerate(table):
        folder = results / f"ppo-seed{s}"
        folder.mkdir(parents=True)
        lines = [
            json.dumps({"family": "mixed", "index": k, "return": float(v)})
            for k, v in enumerate(row)
        ]
        (folder / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    iqm, (lo, hi) = seed_iqm(results, "ppo", "mixed", reps=500)
    flat = np.sort(table.ravel())
    assert iqm == pytest.approx(flat[30:90].mean())  # the middle half of 120 scores
    assert lo < iqm < hi and hi - lo < 3.0
    assert iqm > table.mean()  # the collapsed half-seed sits in the trimmed tail
    assert seed_iqm(results, "ppo", "paper") is None  # no seed ran it
