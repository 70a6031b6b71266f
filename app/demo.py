"""The demo (``make demo``, ``quadgait demo``): the robot on every terrain preset, then the Rust MPC
controller trotting it over the paper's course (5 m flat → 4 m of 20° rough incline → 5 m flat),
with a video, plots and metrics."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from app.run import RunSpec, run
from envs import terrain as terrain_lib
from envs.scene import render_robot_on_terrain


def demo(out: Path, *, seed: int = 0, video: bool = True) -> list[Path]:
    """Writes ``out/terrain_<preset>.png`` for each preset and ``out/trot_paper_course/``
    (metrics.json, pose.png, forces.png, gait.png, run.mp4). Returns the written paths."""
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name in tqdm(terrain_lib.PRESET_NAMES, desc="rendering terrains", unit="terrain"):
        written.append(
            render_robot_on_terrain(out / f"terrain_{name}.png", terrain_name=name, seed=seed)
        )
    run_dir = out / "trot_paper_course"
    spec = RunSpec(gait="trot", speed=0.6, terrain="paper", duration=30.0, seed=seed, video=video)
    run(spec, run_dir)
    written.extend(sorted(run_dir.iterdir()))
    return written
