"""Puts trained selector runs into the benchmark: every seed's validation-best policy
(``best/``, chosen on training courses; ``policy/``, the final one, for a run that never
validated) evaluated as one arm (``reports/selector/results/ppo-FAMILY-seedS``, pooled over
seeds by the report), its learning curve copied beside it
(``reports/selector/training/ppo-FAMILY/seed-S.csv``), and, with ``--ship NAME``, the policy of
the seed with the best validation return copied into ``policies/NAME`` with its run's config and
its evaluation, so that ``quadgait evaluate --selector policies/NAME`` works on a fresh clone.

``python -m training.publish_runs --family mixture [--seeds 0 1 2 3 4] [--ship mixture-ppo]``
(``make evaluate-selector``). A seed whose evaluation exists is skipped unless ``--force``.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections.abc import Sequence
from pathlib import Path

from envs.errors import ConfigError, PolicyError
from envs.families import FAMILIES
from envs.files import write_text_atomic
from policies.loader import load_policy
from training.arms import REPORT_DIR
from training.evaluate import resolve_arms, run
from training.selector_report import SEED_SEPARATOR, write_report

ROOT = Path(__file__).resolve().parent.parent
RUNS_DIR = ROOT / "runs" / "selector"
POLICIES_DIR = ROOT / "policies"
SHIPPED_FILES = ("policy.json", "model.zip", "vecnormalize.json")


def arm_name(family: str, seed: int) -> str:
    """The results folder of ``family``'s seed ``seed``."""
    return f"ppo-{family}{SEED_SEPARATOR}{seed}"


def checkpoint_folder(run_dir: Path) -> Path:
    """The policy of ``run_dir`` that is evaluated and shipped: the validation-best one, else
    the final one."""
    for name in ("best", "policy"):
        if (run_dir / name / "policy.json").exists():
            return run_dir / name
    raise ConfigError(f"{run_dir} has no policy yet (train it until its first validation)")


def best_validated_seed(runs: Path, seeds: Sequence[int]) -> int:
    """The seed whose run has the highest best validation return (training courses only)."""

    def best(seed: int) -> float:
        state = runs / f"seed-{seed}" / "checkpoint" / "state.json"
        value = json.loads(state.read_text()).get("best_validation") if state.exists() else None
        return -float("inf") if value is None else float(value)

    return max(seeds, key=best)


def evaluate_seed(
    run_dir: Path, out: Path, families: Sequence[str], episodes: int, profile: str
) -> None:
    """The run's validation-best policy on ``families``, written to ``out``."""
    folder = checkpoint_folder(run_dir)
    arms, act = resolve_arms(str(folder), families, profile)
    run(arms, episodes, out, profile=profile, policy=act)


def ship(
    run_dir: Path,
    evaluation: Path,
    out: Path,
    *,
    check_observations: int = 10_000,
    parity_episodes: int = 20,
) -> Path:
    """Copies the run's validation-best policy, config, run metadata, learning curve and evaluation
    (``evaluation``'s summary) into ``out``, and exports it for the Rust runtime
    (:func:`training.export.export`, its check on ``check_observations`` recorded observations
    and ``parity_episodes`` evaluation courses)."""
    out.mkdir(parents=True, exist_ok=True)
    for f in SHIPPED_FILES:
        src = checkpoint_folder(run_dir) / f
        if src.exists():
            shutil.copy2(src, out / f)
    for f in ("config.json", "run.json", "learning_curve.csv"):
        shutil.copy2(run_dir / f, out / f)
    summary = evaluation / "summary.json"
    if summary.exists():
        # Which benchmark arm this is (the report states the shipped policy's own clauses).
        record = {**json.loads(summary.read_text()), "benchmark_arm": evaluation.name}
        write_text_atomic(out / "evaluation.json", json.dumps(record, indent=2) + "\n")
    load_policy(out)  # what a user will load: it must
    from training.export import export

    record = export(
        out,
        out,
        check_observations=check_observations,
        parity_episodes=parity_episodes,
        progress=False,
    )
    if not record["passed"]:
        raise PolicyError(f"the export of {out} does not match torch: see {out}/export.json")
    _write_readme(out, run_dir, evaluation)
    return out


def _write_readme(out: Path, run_dir: Path, evaluation: Path) -> None:
    config = json.loads((run_dir / "config.json").read_text())
    run_meta = json.loads((run_dir / "run.json").read_text())
    lines = [
        f"# {out.name}: the learned gait selector",
        "",
        f"MaskablePPO trained on family `{config['family']}` (seed {config['seed']}, "
        f"{config['budget_decisions']} decisions, profile `{config['profile']}`, MPC backend "
        f"`{config['mpc_backend']}`) at commit `{run_meta['git_commit']}`; it picks among "
        f"{', '.join(run_meta['gaits'])} every {run_meta['decision_s']:g} s from "
        f"{len(run_meta['obs_names'])} observations (`run.json` names them).",
        "",
        f"`quadgait evaluate --selector policies/{out.name} --family mixed --out DIR` runs it; "
        "`make demo` runs it against the stall timer on the paper's course. Files: "
        "`policy.json`, `model.zip`, `vecnormalize.json` (the policy folder, "
        "`policies/loader.py`), `config.json`, `run.json`, `learning_curve.csv`, and "
        "`evaluation.json` (100 evaluation courses per family).",
        "",
        f"For the Rust runtime (`python -m training.export`): `{out.name}.safetensors` (what "
        f"`quadgait::policy::MlpPolicy` loads; `quadgait run --selector "
        f"policies/{out.name}/{out.name}.safetensors`), `{out.name}.onnx` (the same policy as "
        f"one ONNX graph), `{out.name}.sample_obs.npy` and `{out.name}.sample_logits.npy` "
        "(recorded observations and torch's logits), and `export.json` (the parity check: "
        "logits against torch on 10 000 recorded observations, and evaluation courses run "
        "under both runtimes).",
        "",
    ]
    summary = evaluation / "summary.json"
    if summary.exists():
        fams = json.loads(summary.read_text())["families"]
        lines += ["| family | success | return | time to goal [s] |", "|---|---:|---:|---:|"]
        for name, f in fams.items():
            t = f["time_to_goal_s_median"]
            lines.append(
                f"| {name} | {100 * f['success_rate']:.0f} % | {f['return_mean']:.2f} | "
                + ("–" if t is None else f"{t:.1f}")
                + " |"
            )
        lines.append("")
    write_text_atomic(out / "README.md", "\n".join(lines))


def main(argv: Sequence[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m training.publish_runs", description=__doc__)
    parser.add_argument("--family", default="mixed", help="the family the runs trained on")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per family")
    parser.add_argument("--profile", default="default")
    parser.add_argument("--runs", type=Path, default=RUNS_DIR, help="folder of FAMILY/seed-S runs")
    parser.add_argument(
        "--ship", default=None, metavar="NAME", help="copy the best-validated seed's policy here"
    )
    parser.add_argument("--force", action="store_true", help="re-evaluate seeds evaluated before")
    parser.add_argument("--families", nargs="+", default=list(FAMILIES), help="evaluated on")
    parser.add_argument("--report", type=Path, default=REPORT_DIR, help="the benchmark's folder")
    parser.add_argument("--policies", type=Path, default=POLICIES_DIR, help="where --ship copies")
    parser.add_argument(
        "--export-observations", type=int, default=10_000, help="the export check's (--ship)"
    )
    parser.add_argument(
        "--export-parity-episodes", type=int, default=20, help="the export check's (--ship)"
    )
    args = parser.parse_args(argv)
    curves = args.report / "training" / f"ppo-{args.family}"
    curves.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        run_dir = args.runs / args.family / f"seed-{seed}"
        results = args.report / "results" / arm_name(args.family, seed)
        if args.force or not (results / "summary.json").exists():
            evaluate_seed(run_dir, results, args.families, args.episodes, args.profile)
        shutil.copy2(run_dir / "learning_curve.csv", curves / f"seed-{seed}.csv")
    if args.ship:
        seed = best_validated_seed(args.runs / args.family, args.seeds)
        run_dir = args.runs / args.family / f"seed-{seed}"
        results = args.report / "results" / arm_name(args.family, seed)
        out = ship(
            run_dir,
            results,
            args.policies / args.ship,
            check_observations=args.export_observations,
            parity_episodes=args.export_parity_episodes,
        )
        meta = json.loads((out / "policy.json").read_text())
        print(f"shipped {out} (family {meta['family']}, seed {seed})")
    return write_report(args.report)


if __name__ == "__main__":
    main()
