"""The ``quadgait`` command line: ``quadgait --help`` lists the subcommands.

Every subcommand writes its outputs under ``--out`` and prints where. Errors the project raises on
purpose (:class:`~envs.errors.QuadgaitError`) are printed as one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from app.scenarios import REPORT_RUNS
from envs.controller_defaults import DEFAULT_FOOTHOLD_SEARCH_M, DEFAULT_FRICTION_FACES
from envs.controller_options import add_ablation_arguments, add_terrain_controller_arguments
from envs.errors import GL_HELP, ConfigError, QuadgaitError
from envs.executor import add_executor_arguments, spec_from_args


def _add_terrain_args(parser: argparse.ArgumentParser) -> None:
    from envs.scene import TERRAIN_NAMES

    parser.add_argument(
        "--terrain",
        default="paper",
        choices=TERRAIN_NAMES,
        help="terrain preset, or with --difficulty a segment kind (default: %(default)s; "
        "'paper' is the paper's 5 m flat → 4 m 20° rough incline → 5 m flat)",
    )
    parser.add_argument(
        "--difficulty",
        type=float,
        default=None,
        help="difficulty in [0, 1]: build a one-segment course of the kind given by --terrain",
    )
    parser.add_argument("--seed", type=int, default=0, help="terrain seed (default: %(default)s)")
    parser.add_argument(
        "--mass-model",
        default="published",
        choices=("published", "urdf"),
        help="published: 32.5 kg (Spot's spec sheet); urdf: the public URDF's 50.34 kg",
    )


def _cmd_render(args: argparse.Namespace) -> int:
    from envs import scene

    path = scene.render_robot_on_terrain(
        args.out,
        terrain_name=args.terrain,
        difficulty=args.difficulty,
        seed=args.seed,
        mass_model=args.mass_model,
        width=args.width,
        height=args.height,
        x=args.x,
    )
    print(f"wrote {path}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from app.demo import demo

    for path in demo(Path(args.out), seed=args.seed, video=not args.no_video):
        print(f"wrote {path}")
    from app.selector_demo import demo as selector_demo

    for path in selector_demo(Path(args.out) / "selectors_paper_course", video=not args.no_video):
        print(f"wrote {path}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from app.run import RunSpec, run

    spec = RunSpec(
        gait=args.gait,
        speed=args.speed,
        lateral=args.lateral,
        yaw_rate=args.yaw_rate,
        terrain=args.terrain,
        difficulty=args.difficulty,
        duration=args.duration,
        seed=args.seed,
        mpc_hz=args.mpc_hz,
        horizon=args.horizon,
        video=args.video,
        mass_model=args.mass_model,
        reference=args.reference,
        friction_faces=args.friction_faces,
        foothold_search=args.foothold_search,
        swing_feedforward=not args.no_swing_feedforward,
        reach_for_ground=not args.no_reach,
        selector=None if args.selector is None else str(args.selector),
    )
    metrics = run(spec, args.out)
    summary = {k: v for k, v in metrics.items() if k != "spec"}
    for key, value in summary.items():
        print(f"  {key:24s} {value}")
    print(f"wrote {args.out}/metrics.json and plots")
    return 0


def _cmd_bench_physics(args: argparse.Namespace) -> int:
    from training import bench_physics

    return bench_physics.main(list(args.rest))


def _cmd_bench_controller(args: argparse.Namespace) -> int:
    from training import bench_controller

    return bench_controller.main(list(args.rest))


def _cmd_bench_env(args: argparse.Namespace) -> int:
    from training import bench_env

    return bench_env.main(list(args.rest))


def _cmd_bench_perception(args: argparse.Namespace) -> int:
    from training import bench_perception

    return bench_perception.main(list(args.rest))


def _cmd_scenario(args: argparse.Namespace) -> int:
    import json

    from app.scenarios import scenario

    summary = scenario(args.scenario).main(args)
    print(json.dumps(summary, indent=2, default=str)[:4000])
    print(f"wrote {Path(args.out) / 'metrics.json'} and plots")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from training.evaluate import resolve_arms, run

    # Everything is resolved and checked before anything is written: a bad selector, family or
    # policy file leaves --out untouched.
    arms, policy = resolve_arms(args.selector, args.family, args.profile)
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be ≥ 1, got {args.episodes}")
    if args.seed_offset < 0:
        raise ConfigError(f"--seed-offset must be ≥ 0, got {args.seed_offset}")
    out = Path(args.out)
    # Without --workers or Ray, one batch in this process (it steps on every core already).
    distributed = args.workers is not None or args.ray or args.ray_address is not None
    summary = run(
        arms,
        args.episodes,
        out,
        seed_offset=args.seed_offset,
        profile=args.profile,
        num_envs=args.num_envs,
        policy=policy,
        executor=spec_from_args(args) if distributed else None,
    )
    for f, fs in summary["families"].items():
        print(
            f"{arms[f].describe()} on {f}: success {fs['success_rate']:.2f}, return "
            f"{fs['return_mean']:.2f} {fs['return_mean_ci']}, falls {fs['fall_rate']:.2f}"
        )
    print(f"wrote {out}/summary.json and episodes.jsonl")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from training import export

    return export.main(list(args.rest))


def _cmd_train(args: argparse.Namespace) -> int:
    from training.train_selector import train

    path = train(args)
    print(f"wrote {path} (policy), {args.out}/learning_curve.csv and checkpoints")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    if args.what == "readme":
        from app.readme_tables import update_readme

        readme = Path(args.out or "README.md")
        for block in update_readme(readme, root=Path(".")):
            print(f"wrote {readme}: {block.marker} from {block.report}")
        return 0
    if args.what == "selector":
        from training.selector_report import write_report as write_selector_report

        path = write_selector_report(Path(args.out or "reports/selector"))
        print(f"wrote {path}")
        return 0
    from app.report import write_report

    only = tuple(args.only) if args.only is not None else None
    path = write_report(
        Path(args.out or "reports/paper"),
        quick=args.quick,
        executor=spec_from_args(args),
        only=only,
    )
    print(f"wrote {path}")
    return 0


def _add_scenario_parsers(sub: argparse._SubParsersAction) -> None:
    from app.scenarios import SCENARIO_NAMES, scenario

    parser = sub.add_parser(
        "scenario",
        help="the paper's experiments: transition, push, drop, incline, reference",
        description="Runs one of the paper's experiments as a seeded sweep and writes "
        "DIR/metrics.json (summary and every trial) and PNG plots. See "
        "`quadgait scenario NAME --help` for each protocol.",
    )
    names = parser.add_subparsers(dest="scenario", required=True, metavar="NAME")
    for name in SCENARIO_NAMES:
        module = scenario(name)
        doc = (module.__doc__ or "").strip()
        p = names.add_parser(
            name,
            help=doc.splitlines()[0] if doc else name,
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.add_arguments(p)
        p.add_argument("--out", required=True, help="output directory")
        add_executor_arguments(p)
        p.set_defaults(func=_cmd_scenario)


def build_parser() -> argparse.ArgumentParser:
    """The ``quadgait`` argument parser (subcommands: render, demo, bench)."""
    parser = argparse.ArgumentParser(
        prog="quadgait",
        description="Terrain-adaptive gait transitioning for a Spot-class quadruped: "
        "Rust convex MPC under MuJoCo. Rendering is offscreen (MUJOCO_GL=egl by default).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    render = sub.add_parser(
        "render",
        help="write a PNG of the robot standing on a terrain",
        description="Render the robot in its home pose on a terrain, offscreen, to a PNG.",
    )
    _add_terrain_args(render)
    render.add_argument(
        "--out", type=Path, default=Path("out/render.png"), help="PNG path (default: %(default)s)"
    )
    render.add_argument("--width", type=int, default=1280, help="image width [px]")
    render.add_argument("--height", type=int, default=720, help="image height [px]")
    render.add_argument(
        "--x", type=float, default=0.0, help="where along the course to place the robot [m]"
    )
    render.set_defaults(func=_cmd_render)

    run = sub.add_parser(
        "run",
        help="simulate one gait under a velocity command; write metrics.json and plots",
        description="Simulate the robot under the Rust MPC controller with one gait and a "
        "constant velocity command, on a terrain; write OUT/metrics.json, OUT/pose.png, "
        "OUT/forces.png, OUT/gait.png and, with --video, OUT/run.mp4.",
    )
    from envs.controller import GAITS

    run.add_argument("--gait", default="trot", choices=GAITS, help="gait (default: %(default)s)")
    run.add_argument("--speed", type=float, default=0.5, help="forward velocity [m/s]")
    run.add_argument("--lateral", type=float, default=0.0, help="lateral velocity [m/s], + left")
    run.add_argument("--yaw-rate", type=float, default=0.0, help="yaw rate [rad/s], + left")
    _add_terrain_args(run)
    run.set_defaults(terrain="flat")
    run.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    run.add_argument("--mpc-hz", type=float, default=30.0, help="MPC rate [Hz] (paper: 20)")
    run.add_argument("--horizon", type=int, default=10, help="MPC horizon [steps]")
    from envs.controller import REFERENCE_MODELS

    run.add_argument(
        "--reference",
        default="terrain_height",
        choices=REFERENCE_MODELS,
        help="torso reference model (default: %(default)s; terrain_aware leans into slopes)",
    )
    add_terrain_controller_arguments(
        run, friction_faces=DEFAULT_FRICTION_FACES, foothold_search=DEFAULT_FOOTHOLD_SEARCH_M
    )
    add_ablation_arguments(run)
    run.add_argument(
        "--selector",
        type=Path,
        default=None,
        help="an exported policy (NAME.safetensors) run inside the Rust controller, choosing "
        "the gait every decision period at each gait's nominal speed (--gait and --speed are "
        "then ignored; the controller takes the policy's family settings)",
    )
    run.add_argument("--out", type=Path, default=Path("out/run"), help="output folder")
    run.add_argument("--video", action="store_true", help="also write an MP4 (offscreen)")
    run.set_defaults(func=_cmd_run)

    demo = sub.add_parser(
        "demo",
        help="render every terrain and trot over the paper's course (PNGs, MP4, plots)",
        description="The demo: the robot on each terrain preset (PNG), then the MPC controller "
        "trotting at 0.6 m/s over the paper's course (MP4, plots, metrics.json).",
    )
    demo.add_argument("--no-video", action="store_true", help="skip the MP4")
    demo.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    demo.add_argument("--seed", type=int, default=0, help="terrain seed (default: %(default)s)")
    demo.set_defaults(func=_cmd_demo)

    _add_scenario_parsers(sub)
    report = sub.add_parser(
        "report",
        help="run every scenario and write reports/paper/README.md with its plots",
        description="Runs the five scenarios' full sweeps (about 15 minutes on 2 cores) into "
        "OUT/<scenario>/ and writes OUT/README.md: each paper claim, the paper's number, ours, "
        "and the command that reproduces ours.",
    )
    report.add_argument(
        "what",
        nargs="?",
        choices=("paper", "selector", "readme"),
        default="paper",
        help="paper: the paper's scenarios (default); selector: the gait-selection benchmark "
        "from the evaluations under reports/selector/ (`make report-selector` reruns them); "
        "readme: copy both reports' headline tables into README.md (runs nothing)",
    )
    report.add_argument(
        "--out", default=None, help="default: reports/paper, reports/selector or README.md"
    )
    report.add_argument(
        "--quick", action="store_true", help="tiny grids (a smoke test of the pipeline)"
    )
    add_executor_arguments(report)
    report.add_argument(
        "--only",
        nargs="*",
        choices=REPORT_RUNS,
        help="rerun only these scenarios; the others' results are read from OUT/<name>/ "
        "(none given: rerun nothing, rewrite OUT/README.md from the results there)",
    )
    report.set_defaults(func=_cmd_report)

    from envs.families import FAMILIES
    from envs.profiles import PROFILES

    evaluate = sub.add_parser(
        "evaluate",
        help="run a gait selector on a benchmark family's evaluation courses (summary.json)",
        description="Runs one selector (a baseline by name, or a trained policy's folder) on "
        "the evaluation courses of each --family, the same courses for every selector, and "
        "writes OUT/summary.json (rates and means with 95 %% bootstrap intervals) and "
        "OUT/episodes.jsonl. Selectors: trot, bound, stall_timer, slope_rule, footholds, "
        "oracle (NAME:key=value,… sets a rule's parameters), a policy folder (run by torch) "
        "or its exported NAME.safetensors (run by the Rust runtime).",
    )
    evaluate.add_argument("--selector", required=True, help="NAME or PATH")
    evaluate.add_argument(
        "--family", nargs="+", required=True, help=f"one or more of {', '.join(FAMILIES)}"
    )
    evaluate.add_argument("--episodes", type=int, default=100, help="per family (default 100)")
    evaluate.add_argument(
        "--seed-offset", type=int, default=0, help="first evaluation course index (default 0)"
    )
    evaluate.add_argument("--profile", choices=tuple(PROFILES), default="default")
    evaluate.add_argument(
        "--num-envs", type=int, default=None, help="robots per batch (default: 8 per core)"
    )
    evaluate.add_argument("--out", required=True, help="output folder")
    add_executor_arguments(evaluate)
    evaluate.set_defaults(func=_cmd_evaluate)

    train = sub.add_parser(
        "train",
        help="train the learned gait selector (MaskablePPO) on a benchmark family",
        description="Trains MaskablePPO on one family's training courses; see "
        "training/train_selector.py for the run folder's contents.",
    )
    from training.train_selector import add_arguments as add_train_arguments

    add_train_arguments(train)
    train.set_defaults(func=_cmd_train)

    # Parses its own options (`quadgait export --help`): main() hands it the rest.
    sub.add_parser(
        "export",
        help="export a trained selector for the Rust runtime (safetensors) and ONNX, checked",
    )

    bench = sub.add_parser("bench", help="benchmarks (see `quadgait bench physics --help`)")
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    # The benchmark parses its own options (`quadgait bench physics --help`): main() hands it
    # everything after the subcommand.
    bench_sub.add_parser("physics", help="cost and fidelity of the MuJoCo simulation options")
    bench_sub.add_parser(
        "controller", help="real-time factor of one simulation with and without the controller"
    )
    bench_sub.add_parser(
        "env", help="throughput of the batched environment: physics only vs closed loop (JSON)"
    )
    bench_sub.add_parser(
        "perception", help="cost of one height scan and of its fusion into the perceived map"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``quadgait`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        import mujoco  # noqa: F401  (its first import loads the GL backend: fail clearly here)
    except Exception as exc:  # unknown backend (RuntimeError), missing library (Attribute/Import)
        backend = os.environ.get("MUJOCO_GL", "<unset>")
        print(
            f"quadgait: error: MuJoCo failed to load its OpenGL backend MUJOCO_GL={backend} "
            f"({type(exc).__name__}: {exc}); {GL_HELP}",
            file=sys.stderr,
        )
        return 2
    try:
        if argv[:2] == ["bench", "physics"]:
            args = argparse.Namespace(command="bench", func=_cmd_bench_physics, rest=argv[2:])
        elif argv[:2] == ["bench", "controller"]:
            args = argparse.Namespace(command="bench", func=_cmd_bench_controller, rest=argv[2:])
        elif argv[:2] == ["bench", "env"]:
            args = argparse.Namespace(command="bench", func=_cmd_bench_env, rest=argv[2:])
        elif argv[:2] == ["bench", "perception"]:
            args = argparse.Namespace(command="bench", func=_cmd_bench_perception, rest=argv[2:])
        elif argv[:1] == ["export"]:
            args = argparse.Namespace(command="export", func=_cmd_export, rest=argv[1:])
        else:
            args = build_parser().parse_args(argv)
        code: int = args.func(args)
    except QuadgaitError as exc:
        print(f"quadgait: error: {exc}", file=sys.stderr)
        return 2
    return code


if __name__ == "__main__":
    raise SystemExit(main())
