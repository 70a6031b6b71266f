"""The selector demo (part of ``make demo``): gait selectors side by side on the same course of
a benchmark family, each an offscreen video with the chosen gait written on every frame, and
one plot of the gait and the speed along x above the terrain profile.

With a shipped policy (``policies/NAME/policy.json``) the demo runs it against the paper's stall
timer; without one, the slope rule stands in for it (and the demo says so).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from envs.batch import course_seed
from envs.errors import ConfigError
from envs.families import family
from envs.files import pyplot, save_figure
from envs.gait_env import GaitVecEnv, make_config
from policies import SHIPPED_DIR
from training.arms import Arm, make_selector, resolve
from training.evaluate import GAITS, rule_actions

FPS = 25
GAIT_COLORS = {"bound": "tab:orange", "trot": "tab:blue"}


@dataclass
class DemoRun:
    """One selector's episode: samples at every frame, and its outcome."""

    name: str
    x: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    gait: list[str] = field(default_factory=list)
    success: bool = False
    fell: bool = False
    time_s: float = 0.0
    ret: float = 0.0


def _label(frame: NDArray[np.uint8], text: str) -> NDArray[np.uint8]:
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    draw.rectangle((8, 8, 8 + 9 * len(text), 30), fill=(0, 0, 0))
    draw.text((14, 12), text, fill=(255, 255, 255))
    return np.asarray(image)


def run_episode(
    arm: Arm,
    family_name: str,
    index: int = 0,
    *,
    profile: str = "default",
    video: Path | None = None,
    policy: Any = None,
) -> DemoRun:
    """``arm`` on evaluation course ``index`` of ``family_name``; with ``video`` an MP4 at
    :data:`FPS` frames per second."""
    fam = family(family_name)
    config = make_config(
        profile,
        family=family_name,
        split="eval",
        gaits=GAITS,
        **arm.overrides(),
    )
    env = GaitVecEnv(1, config, seed=index)
    sim = env.sim
    result = DemoRun(arm.name)
    selector = (
        None
        if arm.kind == "policy"
        else make_selector(arm, fam, env._episodes[0].seed, sim.terrains[0].spans)
    )
    frames: list[NDArray[np.uint8]] = []
    renderer: Any = None
    if video is not None:
        from envs.render import offscreen

        renderer = offscreen(sim.models[0], 640, 360, shadows=False)
        frames_ctx = renderer.__enter__()

    def sample() -> None:
        status = sim.controller.status()
        result.x.append(float(sim.com()[0, 0]))
        result.speed.append(float(sim.qvel[0, 0]))
        result.gait.append(str(status["gait"][0]))
        if renderer is not None:
            t = float(sim.time[0]) - env._episodes[0].t0
            text = f"{arm.name}: {status['gait'][0]}   t = {t:4.1f} s   x = {result.x[-1]:4.1f} m"
            frames.append(_label(frames_ctx.rgb(sim.datas[0]), text))

    every = max(1, round(1.0 / (FPS * sim.dt)))
    env.substep_hook = (every, sample)
    obs = env._observe()
    try:
        while True:
            if arm.kind == "policy":
                action = policy(obs, env.action_masks())
            else:
                assert selector is not None
                action = rule_actions(env, [selector], obs)
            step_obs, _, dones, infos = env.step(action)
            obs = np.asarray(step_obs, dtype=np.float32)
            if dones[0]:
                info = infos[0]
                result.success = bool(info["reached_goal"])
                result.fell = bool(info["fell"])
                result.time_s = float(info["episode"]["t"])
                result.ret = float(info["episode"]["r"])
                break
    finally:
        if renderer is not None:
            renderer.__exit__(None, None, None)
    if video is not None and frames:
        from envs.render import write_mp4

        write_mp4(video, frames, FPS)
    return result


def plot(runs: list[DemoRun], family_name: str, index: int, path: Path) -> Path:
    """Gait and speed along x for each run, above the terrain profile."""
    plt = pyplot()
    fam = family(family_name)
    terrain = fam.course(course_seed("eval", index))[0].build()
    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(10, 5.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    for k, run in enumerate(runs):
        x, v = np.array(run.x), np.array(run.speed)
        for gait, color in GAIT_COLORS.items():
            mask = np.array([g == gait for g in run.gait])
            top.scatter(x[mask], v[mask], s=3, color=color)
        outcome = "reached the goal" if run.success else ("fell" if run.fell else "timed out")
        top.plot(
            x,
            v,
            lw=0.6,
            color=f"C{k + 2}",
            label=f"{run.name}: {outcome} in {run.time_s:.1f} s, return {run.ret:.2f}",
        )
    top.set_ylabel("forward speed [m/s]\n(dots: orange bound, blue trot)")
    top.legend(fontsize=8, loc="lower right")
    top.grid(alpha=0.3)
    xs = np.linspace(-0.5, fam.length_m, 600)
    zs = terrain.height(np.column_stack((xs, np.zeros_like(xs))), outside="clamp")
    bottom.fill_between(xs, zs.min() - 0.2, zs, color="0.85")
    bottom.plot(xs, zs, color="0.4")
    for k, run in enumerate(runs):
        y = float(zs.max()) + 0.15 + 0.15 * k
        colors = [GAIT_COLORS.get(g, "k") for g in run.gait]
        bottom.scatter(run.x, [y] * len(run.x), c=colors, s=6, marker="s")
        bottom.text(
            run.x[0] - 0.3 if run.x else 0.0, y, run.name, ha="right", va="center", fontsize=7
        )
    bottom.set_xlabel("x [m]")
    bottom.set_ylabel("terrain z [m]")
    fig.suptitle(f"{family_name}, evaluation course {index}", fontsize=10)
    return save_figure(fig, path)


def shipped_policy() -> Path | None:
    """The shipped policy's folder (:data:`policies.SHIPPED_DIR`), if it is there."""
    return SHIPPED_DIR if (SHIPPED_DIR / "policy.json").exists() else None


def steepest_course(family_name: str = "paper", search: int = 100) -> int:
    """The first evaluation course of ``family_name`` whose segments are all drawn at the
    family's top level (on ``paper``: a 30° incline), chosen by its layout alone."""
    fam = family(family_name)
    top = max(fam.levels)
    for index in range(search):
        draws = fam.draws(course_seed("eval", index))[0]
        if all(d.level == top for d in draws):
            return index
    raise ConfigError(
        f"no evaluation course of {family_name!r} at level {top} in the first {search}"
    )


def demo(
    out: Path, *, family_name: str = "paper", index: int | None = None, video: bool = True
) -> list[Path]:
    """Writes ``out/<arm>.mp4`` for each arm and ``out/gait_speed.png``; returns the paths.
    The course is evaluation course ``index`` (default: the first one at the family's top
    level, :func:`steepest_course`)."""
    out.mkdir(parents=True, exist_ok=True)
    if index is None:
        index = steepest_course(family_name)
    arms: list[tuple[Arm, Any]] = [(resolve("stall_timer", family_name), None)]
    path = shipped_policy()
    if path is not None:
        from policies.loader import load_policy

        policy = load_policy(path)
        arms.append((resolve(str(path), family_name), policy.act))
    else:
        arms.append((resolve("slope_rule", family_name), None))
    runs = []
    written: list[Path] = []
    for arm, act in arms:
        mp4 = out / f"{arm.name}.mp4" if video else None
        runs.append(run_episode(arm, family_name, index, video=mp4, policy=act))
        if mp4 is not None:
            written.append(mp4)
    written.append(plot(runs, family_name, index, out / "gait_speed.png"))
    return written
