"""The ``quadgait`` command line, run as a user would (subprocesses)."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        capture_output=True,
        text=True,
        env=full_env,
        timeout=300,
        check=False,
    )


def test_help_lists_the_subcommands() -> None:
    result = run_cli("--help")
    assert result.returncode == 0
    for command in ("render", "demo", "bench"):
        assert command in result.stdout
    render_help = run_cli("render", "--help")
    assert render_help.returncode == 0
    for option in ("--terrain", "--seed", "--difficulty", "--mass-model", "--out"):
        assert option in render_help.stdout


@pytest.mark.render
def test_render_writes_a_png_of_the_robot(tmp_path: Path) -> None:
    out = tmp_path / "robot.png"
    result = run_cli(
        "render", "--terrain", "stairs", "--out", str(out), "--width", "320", "--height", "180"
    )
    assert result.returncode == 0, result.stderr
    image = iio.imread(out)
    assert image.shape == (180, 320, 3)
    # The robot is yellow (rgba 0.95 0.77 0.06): some pixels must be strongly yellow.
    yellow = (image[..., 0] > 150) & (image[..., 1] > 110) & (image[..., 2] < 60)
    assert yellow.sum() > 100
    assert np.std(image) > 10  # not a blank frame


def test_unknown_terrain_is_rejected_with_the_choices() -> None:
    result = run_cli("render", "--terrain", "lava")
    assert result.returncode == 2
    assert "invalid choice" in result.stderr and "paper" in result.stderr


def test_out_of_range_difficulty_is_a_clear_error(tmp_path: Path) -> None:
    result = run_cli(
        "render", "--terrain", "incline", "--difficulty", "3", "--out", str(tmp_path / "x.png")
    )
    assert result.returncode == 2
    assert "quadgait: error:" in result.stderr and "[0, 1]" in result.stderr
    assert "Traceback" not in result.stderr


def test_an_invalid_gl_backend_is_a_clear_error(tmp_path: Path) -> None:
    result = run_cli("render", "--out", str(tmp_path / "x.png"), env={"MUJOCO_GL": "bogus"})
    assert result.returncode == 2
    assert "MUJOCO_GL" in result.stderr and "egl" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.skipif(
    ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed here"
)
def test_a_missing_gl_library_is_a_render_error(tmp_path: Path) -> None:
    result = run_cli("render", "--out", str(tmp_path / "x.png"), env={"MUJOCO_GL": "osmesa"})
    assert result.returncode == 2
    # Depending on the PyOpenGL version, MuJoCo fails on import or when the renderer opens.
    assert "MUJOCO_GL=osmesa" in result.stderr and "apt-get install" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.render
def test_rendering_works_when_mujoco_was_imported_first(tmp_path: Path) -> None:
    out = tmp_path / "first.png"
    code = (
        "import mujoco\n"  # before envs: MuJoCo has picked GLFW, which needs a display
        "from envs.scene import render_robot_on_terrain\n"
        f"render_robot_on_terrain({str(out)!r}, terrain_name='flat', width=160, height=90)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert iio.imread(out).shape == (90, 160, 3)


def test_run_defaults_to_the_benchmark_controller_and_the_plain_one_stays_an_option(
    tmp_path: Path,
) -> None:
    import json

    specs = {}
    for name, extra in (("default", ()), ("plain", ("--plain-controller",))):
        out = tmp_path / name
        r = run_cli("run", "--duration", "0.1", "--out", str(out), *extra)
        assert r.returncode == 0, r.stderr
        specs[name] = json.loads((out / "metrics.json").read_text())["spec"]
    assert (specs["default"]["friction_faces"], specs["default"]["foothold_search"]) == (8, 0.08)
    assert (specs["plain"]["friction_faces"], specs["plain"]["foothold_search"]) == (4, 0.0)
