"""Seeded runs whose every number must stay the same through a change meant to move code, not
behaviour (a layering move, a split of a module): a trot on the paper course through
``quadgait run``, each benchmark arm on 4 ``mixed`` evaluation courses through the evaluator,
and a trot on the perceived map. ``python tests/golden_runs.py --record`` rewrites
``tests/golden_runs.json``; ``tests/test_golden_runs.py`` recomputes and compares.

Bit-identical holds for one MuJoCo, one compiler and one CPU model: the recording names them, and
after ``make upgrade-lock`` (or on another CPU) it is recorded anew, on purpose."""

from __future__ import annotations

import hashlib
import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
RECORDING = Path(__file__).with_name("golden_runs.json")
_TIMING = re.compile(r"wall|_us|_ms|per_s|realtime|elapsed|versions|machine")


def _numbers(value: Any) -> Any:
    """``value`` without its timing entries (wall time varies run to run), as plain JSON."""
    if isinstance(value, dict):
        return {k: _numbers(v) for k, v in value.items() if not _TIMING.search(k)}
    if isinstance(value, (list, tuple)):
        return [_numbers(v) for v in value]
    if isinstance(value, (np.generic, np.ndarray)):
        return _numbers(value.tolist())
    return value


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(_numbers(value), sort_keys=True).encode()).hexdigest()


def trot_on_the_paper_course() -> dict[str, Any]:
    from app.run import RunSpec, run

    with tempfile.TemporaryDirectory() as tmp:
        metrics = run(RunSpec(gait="trot", speed=0.6, terrain="paper", duration=3.0), Path(tmp))
    return {"distance_m": metrics["distance_m"], "digest": _digest(metrics)}


def each_arm_on_four_mixed_courses() -> dict[str, Any]:
    from training.arms import BASELINES, resolve
    from training.evaluate import evaluate

    out = {}
    for name in BASELINES:
        episodes = evaluate(resolve(name, "mixed"), "mixed", 4, num_envs=4, progress=False)
        records = [e.record() for e in episodes]
        out[name] = {
            "returns": [r["return"] for r in records],
            "digest": _digest(records),
        }
    return out


def trot_on_the_perceived_map() -> dict[str, Any]:
    from envs.batch import BatchSim, batch_course
    from envs.height_scan import ScanConfig

    sim = BatchSim(2, map="perceived", scan=ScanConfig())
    for i in range(2):
        sim.reset(i, batch_course(0.5, i))
    sim.commands[:, 0] = 0.5
    sim.step(round(1.5 / sim.dt))
    qpos = np.asarray(sim.qpos)
    return {"x_m": qpos[:, 0].tolist(), "digest": _digest(qpos)}


RUNS = {
    "trot_paper_course": trot_on_the_paper_course,
    "arms_mixed_4_courses": each_arm_on_four_mixed_courses,
    "trot_perceived_map": trot_on_the_perceived_map,
}


def record() -> dict[str, Any]:
    from envs.provenance import machine, versions

    v = versions()
    return {
        "recorded_with": {
            "mujoco": v["mujoco"],
            "rustc": v["rustc"],
            "numpy": v["numpy"],
            "cpu_model": machine()["cpu_model"],
            "git_commit": v["git_commit"],
        },
        "runs": {name: fn() for name, fn in RUNS.items()},
    }


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/golden_runs.py --record")
    sys.path.insert(0, str(ROOT))
    from envs.files import write_json

    write_json(RECORDING, record())
    print(f"wrote {RECORDING}")
