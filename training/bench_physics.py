"""Physics benchmark: cost and fidelity of candidate simulation options for the robot model.

For each candidate :class:`envs.robot_model.SimOptions` and each terrain (a flat plane and a
bumpy heightfield), the robot runs three scripted scenarios under a joint PD (Kp 300, Kd 5, torques
clipped to the SDK limits, recomputed every physics step like the real controller):

- ``stand`` (2 s from the home pose): steady torso height (vs the reference), foot penetration,
  foot slip (sliding of the contact point after 0.5 s; rolling of the sphere does not count);
- ``drop`` (1 s, released 0.3 m above the standing pose): peak foot penetration; the rebound
  and the feet's air fraction after touchdown (both dominated by the PD legs' springiness, so
  they compare option sets, not the robot with reality);
- ``crouch`` (2 s of a 1 Hz crouch plus a 0.5 Hz lateral sway): torso position and attitude
  error against the reference (dt 1 ms, implicitfast, elliptic cone with impratio 100,
  converged Newton) at the end and RMS over the run.

A candidate is "ok" when it is stable, does not fall, and is within :data:`TOLERANCES` of the
reference on that terrain. Cost is the time of the ``mj_step`` call alone while standing
(median of ``--repeats`` blocks of ``--timing-steps`` steps, interleaved across candidates),
reported per step and per simulated second.

Run: ``python -m training.bench_physics --out out/bench_physics.json`` (≈ 45 s on 2 cores).
Timings on shared machines are noisy: compare medians from the same run only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from envs.files import strict, write_text_atomic
from envs.provenance import stamp
from envs.robot_model import (
    FALL_GEOM_NAMES,
    FOOT_RADIUS,
    HOME_JOINT_POS,
    LEG_NAMES,
    SimOptions,
    build_model,
    joint_pd,
)

KP = 300.0
"""Joint PD stiffness of the scripted scenarios [N·m/rad]."""
KD = 5.0
"""Joint PD damping of the scripted scenarios [N·m·s/rad] (explicit; stable down to dt 4 ms)."""
SAMPLE_DT = 0.02
"""Trajectory sampling period [s] for the divergence measure (a multiple of every dt tested)."""


@dataclass(frozen=True)
class Candidate:
    """One option set to measure."""

    name: str
    """Short label used in the table."""
    options: SimOptions
    """The options under test."""
    note: str = ""
    """What this candidate varies (for the table)."""


@dataclass(frozen=True)
class Scenario:
    """Durations of the scripted scenarios [s]."""

    stand_s: float = 2.0
    drop_s: float = 1.0
    crouch_s: float = 2.0
    drop_height: float = 0.3
    settle_s: float = 0.5
    """Stand samples before this time are a transient and excluded from steady metrics."""


REFERENCE = Candidate(
    "ref",
    SimOptions(
        timestep=0.001,
        integrator="implicitfast",
        cone="elliptic",
        impratio=100.0,
        iterations=100,
        ls_iterations=50,
        tolerance=1e-10,
    ),
    "reference: dt 1 ms, implicitfast, elliptic/100, converged Newton",
)


def default_candidates() -> list[Candidate]:
    """The reference plus one-factor-at-a-time variations around a dt-2-ms base, and the
    published configurations (menagerie- and Playground-like)."""
    base = dataclasses.replace(REFERENCE.options, timestep=0.002, tolerance=1e-8)
    r = dataclasses.replace
    pyr = {"cone": "pyramidal", "impratio": 1.0}
    men_foot = {"foot_condim": 6, "foot_friction": (0.8, 0.02, 0.01)}
    return [
        REFERENCE,
        Candidate("base", base, "dt 2 ms, implicitfast, elliptic/100, Newton 100/50, condim 3"),
        Candidate("euler", r(base, integrator="Euler"), "Euler integrator"),
        Candidate("discrete", r(base, integrator="discrete"), "discrete integrator (new in 4.0)"),
        Candidate("pyramidal", r(base, **pyr), "pyramidal cone, impratio 1"),
        Candidate("ell_imp10", r(base, impratio=10.0), "elliptic, impratio 10 (menagerie a)"),
        Candidate("ell_imp1", r(base, impratio=1.0), "elliptic, impratio 1"),
        Candidate("it10_ls50", r(base, iterations=10, ls_iterations=50), "Newton 10/50"),
        Candidate("it4_ls50", r(base, iterations=4, ls_iterations=50), "Newton 4/50"),
        Candidate("it4_ls20", r(base, iterations=4, ls_iterations=20), "Newton 4/20"),
        Candidate("it4_ls8", r(base, iterations=4, ls_iterations=8), "Newton 4/8"),
        Candidate("it1_ls5", r(base, iterations=1, ls_iterations=5), "Newton 1/5"),
        Candidate("pyr_it4_ls8", r(base, **pyr, iterations=4, ls_iterations=8), "pyramidal, 4/8"),
        Candidate("pyr_it1_ls5", r(base, **pyr, iterations=1, ls_iterations=5), "pyramidal, 1/5"),
        Candidate("condim6", r(base, **men_foot), "foot condim 6 (torsion 0.02, rolling 0.01)"),
        Candidate("solref4ms", r(base, foot_solref=(0.004, 1.0)), "foot solref 4 ms (stiffer)"),
        Candidate("solref20ms", r(base, foot_solref=(0.02, 1.0)), "foot solref 20 ms (default)"),
        Candidate("dt4", r(base, timestep=0.004), "dt 4 ms"),
        Candidate("dt4_pyr", r(base, timestep=0.004, **pyr), "dt 4 ms, pyramidal, impratio 1"),
        Candidate(
            "pg_like",
            r(base, timestep=0.004, integrator="Euler", **pyr, iterations=1, ls_iterations=5),
            "Playground: dt 4 ms, Euler, pyramidal, 1/5",
        ),
        Candidate(
            "men_like",
            r(base, **men_foot, foot_solref=(0.004, 1.0)),
            "menagerie b: dt 2 ms, elliptic/100, condim 6, solref 4 ms",
        ),
    ]


# ---------------------------------------------------------------------------------------------
# Terrain for the benchmark (self-contained, so results don't move when envs/terrain.py does).
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BumpyHField:
    """A 20 × 20 m heightfield of smooth 5 cm bumps on a 101 × 101 grid (≈ 0.2 m cells), as in
    spot_facts §9; implements :class:`envs.robot_model.TerrainLike`."""

    nrow: int = 101
    half_size: float = 10.0
    bump: float = 0.05
    seed: int = 0

    def elevation(self) -> NDArray[np.float64]:
        """Normalised elevation in [0, 1], shape (nrow, nrow), row = y, column = x."""
        rng = np.random.default_rng(self.seed)
        xs = np.linspace(-self.half_size, self.half_size, self.nrow)
        x, y = np.meshgrid(xs, xs)
        h = np.zeros_like(x)
        for wavelength in (0.9, 1.3, 2.1, 3.4):
            kx, ky = rng.normal(size=2)
            k = 2.0 * math.pi / wavelength / math.hypot(kx, ky)
            h += np.sin(k * (kx * x + ky * y) + rng.uniform(0.0, 2.0 * math.pi))
        h -= h.min()
        return np.asarray(h / h.max(), dtype=np.float64)

    def mjcf_asset(self) -> str:
        elev = " ".join(f"{v:.4f}" for v in self.elevation().ravel())
        return (
            f'<hfield name="bench_hfield" nrow="{self.nrow}" ncol="{self.nrow}" '
            f'size="{self.half_size} {self.half_size} {self.bump} 0.5" elevation="{elev}"/>'
        )

    def mjcf_worldbody(self) -> str:
        return (
            f'<geom name="terrain" type="hfield" hfield="bench_hfield" pos="0 0 {-self.bump / 2}" '
            'contype="1" conaffinity="1" condim="3" friction="1 0.005 0.0001" group="0" '
            'rgba="0.35 0.4 0.45 1"/>'
        )


TERRAINS: dict[str, Callable[[], BumpyHField | None]] = {
    "flat": lambda: None,
    "hfield": BumpyHField,
}


# ---------------------------------------------------------------------------------------------
# Simulation helpers.
# ---------------------------------------------------------------------------------------------


@dataclass
class Sim:
    """A model, its data and the ids the metrics need."""

    model: mujoco.MjModel
    data: mujoco.MjData
    foot_geoms: NDArray[np.int64]
    foot_sites: list[int]
    fall_geoms: NDArray[np.int64]
    niter: list[int] = field(default_factory=list)
    """Solver iterations of every scripted step (not of the timed ones)."""

    @classmethod
    def make(cls, options: SimOptions, terrain: str) -> Sim:
        m = build_model(TERRAINS[terrain](), options=options)
        d = mujoco.MjData(m)
        geom, site = mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_SITE
        return cls(
            model=m,
            data=d,
            foot_geoms=np.array([mujoco.mj_name2id(m, geom, f"{leg}_foot") for leg in LEG_NAMES]),
            foot_sites=[mujoco.mj_name2id(m, site, f"{leg}_foot") for leg in LEG_NAMES],
            fall_geoms=np.array([mujoco.mj_name2id(m, geom, n) for n in FALL_GEOM_NAMES]),
        )

    def reset(self, lift: float = 0.0) -> None:
        """Home keyframe, raised so the highest ground point under a foot just touches its sole,
        plus ``lift`` [m]."""
        m, d = self.model, self.data
        mujoco.mj_resetDataKeyframe(m, d, 0)
        mujoco.mj_forward(m, d)
        ground = max(self.ground_height(d.site_xpos[s]) for s in self.foot_sites)
        d.qpos[2] += ground + lift
        mujoco.mj_forward(m, d)

    def ground_height(self, p: NDArray[np.float64]) -> float:
        """Terrain height [m] below world point ``p`` (ray cast against geom group 0 only)."""
        groups = np.zeros(6, dtype=np.uint8)
        groups[0] = 1
        geomid = np.zeros(1, dtype=np.int32)
        top = 5.0
        dist = mujoco.mj_ray(
            self.model,
            self.data,
            np.array([p[0], p[1], top]),
            np.array([0.0, 0.0, -1.0]),
            groups,
            1,
            -1,
            geomid,
        )
        return top - dist if dist >= 0 else 0.0

    def step(self) -> None:
        """One ``mj_step``, recording the solver's iteration count."""
        mujoco.mj_step(self.model, self.data)
        self.niter.append(int(self.data.solver_niter[0]))

    def pd(self, q_des: NDArray[np.float64]) -> None:
        self.data.ctrl[:] = joint_pd(self.data, q_des, KP, KD)

    def foot_penetration(self) -> float:
        """Deepest foot penetration [m] (≥ 0) among the current contacts."""
        d = self.data
        n = d.ncon
        if n == 0:
            return 0.0
        g = d.contact.geom[:n]
        mask = np.isin(g, self.foot_geoms).any(axis=1)
        return float(max(0.0, -d.contact.dist[:n][mask].min())) if mask.any() else 0.0

    def feet_in_contact(self) -> int:
        d = self.data
        n = d.ncon
        return int(np.isin(self.foot_geoms, d.contact.geom[:n]).sum()) if n else 0

    def fallen(self) -> bool:
        d = self.data
        n = d.ncon
        return bool(n and np.isin(d.contact.geom[:n], self.fall_geoms).any())

    def unstable(self) -> bool:
        w = self.data.warning
        return any(
            w[int(k)].number > 0
            for k in (
                mujoco.mjtWarning.mjWARN_BADQACC,
                mujoco.mjtWarning.mjWARN_BADQVEL,
                mujoco.mjtWarning.mjWARN_BADQPOS,
            )
        )


def _quat_angle_deg(q1: NDArray[np.float64], q2: NDArray[np.float64]) -> float:
    dot = min(1.0, abs(float(np.dot(q1, q2))))
    return math.degrees(2.0 * math.acos(dot))


def run_stand(sim: Sim, sc: Scenario) -> dict[str, float]:
    """Standing under PD from the home pose.

    Slip is the path length travelled by the foot's lowest material point (sphere centre −
    radius·z) while in contact, after the settling transient: rolling of the sphere does not
    count, sliding does (friction creep under the static load is what it catches).
    """
    m, d = sim.model, sim.data
    sim.reset()
    dt = m.opt.timestep
    n = round(sc.stand_s / dt)
    n_settle = round(sc.settle_s / dt)
    n_tail = round(0.5 / dt)
    z, pen = np.zeros(n), np.zeros(n)
    slip = np.zeros(4)
    vel = np.zeros(6)
    down = np.array([0.0, 0.0, -FOOT_RADIUS])
    fell = False
    for i in range(n):
        sim.pd(HOME_JOINT_POS)
        sim.step()
        z[i] = d.qpos[2]
        pen[i] = sim.foot_penetration()
        fell |= sim.fallen()
        if i >= n_settle:
            for k, s in enumerate(sim.foot_sites):
                mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, s, vel, 0)
                v_point = vel[3:] + np.cross(vel[:3], down)  # world frame, (ang, lin) order
                slip[k] += float(np.hypot(v_point[0], v_point[1])) * dt
    return {
        "stand_z": float(z[-n_tail:].mean()),
        "stand_pen_mm": 1e3 * float(pen[-n_tail:].mean()),
        "stand_slip_mm": 1e3 * float(slip.max()),
        "stand_fell": float(fell),
        "stand_unstable": float(sim.unstable()),
    }


def run_drop(sim: Sim, sc: Scenario) -> dict[str, float]:
    """Release from ``drop_height`` above the standing pose, PD holding the home joints."""
    m, d = sim.model, sim.data
    sim.reset(lift=sc.drop_height)
    n = round(sc.drop_s / m.opt.timestep)
    z, pen, nfeet = np.zeros(n), np.zeros(n), np.zeros(n)
    fell = False
    for i in range(n):
        sim.pd(HOME_JOINT_POS)
        sim.step()
        z[i] = d.qpos[2]
        pen[i] = sim.foot_penetration()
        nfeet[i] = sim.feet_in_contact()
        fell |= sim.fallen()
    touched = np.flatnonzero(nfeet > 0)
    t0 = int(touched[0]) if touched.size else n - 1
    i_min = t0 + int(np.argmin(z[t0:]))  # deepest point of the landing
    after = z[i_min:]
    return {
        "drop_pen_max_mm": 1e3 * float(pen.max()),
        "drop_rebound_mm": 1e3 * float(after.max() - after.min()) if after.size else 0.0,
        "drop_air_frac": float(1.0 - nfeet[t0:].mean() / 4.0),
        "drop_fell": float(fell),
        "drop_unstable": float(sim.unstable()),
    }


def crouch_target(t: float) -> NDArray[np.float64]:
    """Joint targets [rad] (12,) of the scripted crouch-and-sway at time ``t`` [s]."""
    s = math.sin(2.0 * math.pi * 1.0 * t)
    sway = 0.12 * math.sin(2.0 * math.pi * 0.5 * t)
    q = HOME_JOINT_POS.copy()
    q[0::3] += sway
    q[1::3] += 0.2 * s  # hy and kn together keep the foot roughly under the hip
    q[2::3] -= 0.4 * s
    return q


def run_crouch(sim: Sim, sc: Scenario) -> dict[str, Any]:
    """The scripted crouch; returns the sampled torso trajectory for the divergence measure."""
    m, d = sim.model, sim.data
    sim.reset()
    dt = m.opt.timestep
    n = round(sc.crouch_s / dt)
    every = round(SAMPLE_DT / dt)
    pos, quat = [], []
    fell = False
    for i in range(n):
        sim.pd(crouch_target(d.time))
        sim.step()
        fell |= sim.fallen()
        if (i + 1) % every == 0:
            pos.append(d.qpos[:3].copy())
            quat.append(d.qpos[3:7].copy())
    return {
        "pos": np.array(pos),
        "quat": np.array(quat),
        "crouch_fell": float(fell),
        "crouch_unstable": float(sim.unstable()),
    }


def time_steps(sim: Sim, steps: int, repeats: int) -> list[float]:
    """Per-repeat mean time of one ``mj_step`` call [µs] while standing under PD."""
    m, d = sim.model, sim.data
    out = []
    for _ in range(repeats):
        sim.reset()
        total = 0
        for _ in range(steps):
            sim.pd(HOME_JOINT_POS)
            t0 = time.perf_counter_ns()
            mujoco.mj_step(m, d)
            total += time.perf_counter_ns() - t0
        out.append(total / steps / 1e3)
    return out


def measure(sim: Sim, cand: Candidate, terrain: str, sc: Scenario) -> dict[str, Any]:
    """The fidelity metrics of one candidate on one terrain (crouch trajectory kept for
    comparison with the reference)."""
    res: dict[str, Any] = {"candidate": cand.name, "terrain": terrain}
    res.update(run_stand(sim, sc))
    res.update(run_drop(sim, sc))
    res.update(run_crouch(sim, sc))
    res["niter_mean"] = float(np.mean(sim.niter))
    res["niter_max"] = int(np.max(sim.niter))
    return res


def add_timing(res: dict[str, Any], us: list[float], timestep: float) -> None:
    """Store the timing repeats [µs/step] and their median-derived rates, in place."""
    res["us_per_step_repeats"] = us
    res["us_per_step"] = float(np.median(us))
    res["steps_per_s"] = 1e6 / res["us_per_step"]
    res["ms_per_sim_s"] = res["us_per_step"] / timestep / 1e3


def compare(res: dict[str, Any], ref: dict[str, Any]) -> None:
    """Add the crouch divergence against the reference (same terrain), in place."""
    res["stand_dz_mm"] = 1e3 * (res["stand_z"] - ref["stand_z"])
    res["slip_excess_mm"] = max(0.0, res["stand_slip_mm"] - ref["stand_slip_mm"])
    res["drop_pen_excess_mm"] = res["drop_pen_max_mm"] - ref["drop_pen_max_mm"]
    k = min(len(res["pos"]), len(ref["pos"]))
    if k == 0:
        res["crouch_pos_err_mm"] = res["crouch_rms_err_mm"] = res["crouch_att_err_deg"] = math.nan
        return
    err = np.linalg.norm(res["pos"][:k] - ref["pos"][:k], axis=1)
    res["crouch_pos_err_mm"] = 1e3 * float(err[-1])
    res["crouch_rms_err_mm"] = 1e3 * float(np.sqrt(np.mean(err**2)))
    res["crouch_att_err_deg"] = _quat_angle_deg(res["quat"][k - 1], ref["quat"][k - 1])


def ok(res: dict[str, Any]) -> bool:
    """Fidelity gate: stable, no fall, and close to the reference (thresholds in the docs)."""
    bad = any(
        res[k]
        for k in (
            "stand_fell",
            "stand_unstable",
            "drop_fell",
            "drop_unstable",
            "crouch_fell",
            "crouch_unstable",
        )
    )
    return (
        not bad
        and abs(res.get("stand_dz_mm", 0.0)) <= 2.0
        and res["stand_slip_mm"] <= 1.0
        and res.get("crouch_pos_err_mm", 0.0) <= 5.0
        and res.get("crouch_att_err_deg", 0.0) <= 0.5
    )


COLUMNS: list[tuple[str, str, str]] = [
    ("candidate", "candidate", "{}"),
    ("terrain", "terrain", "{}"),
    ("us_per_step", "µs/step", "{:.1f}"),
    ("steps_per_s", "steps/s", "{:.0f}"),
    ("ms_per_sim_s", "ms/sim-s", "{:.1f}"),
    ("stand_dz_mm", "Δz stand mm", "{:+.2f}"),
    ("stand_pen_mm", "pen mm", "{:.2f}"),
    ("stand_slip_mm", "slip mm", "{:.3f}"),
    ("drop_pen_max_mm", "drop pen mm", "{:.2f}"),
    ("drop_rebound_mm", "rebound mm", "{:.1f}"),
    ("drop_air_frac", "air frac", "{:.3f}"),
    ("crouch_pos_err_mm", "crouch err mm", "{:.2f}"),
    ("crouch_rms_err_mm", "crouch rms mm", "{:.2f}"),
    ("crouch_att_err_deg", "att err °", "{:.3f}"),
    ("niter_mean", "iters mean", "{:.2f}"),
    ("niter_max", "iters max", "{}"),
    ("ok", "ok", "{}"),
]


def _cell(fmt: str, v: Any) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    return fmt.format(v)


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The results as a Markdown table."""
    head = "| " + " | ".join(h for _, h, _ in COLUMNS) + " |"
    sep = "|" + "|".join("---" for _ in COLUMNS) + "|"
    body = [
        "| " + " | ".join(_cell(f, r.get(k, math.nan)) for k, _, f in COLUMNS) + " |" for r in rows
    ]
    return "\n".join([head, sep, *body])


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="quadgait bench physics", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON to this path")
    p.add_argument("--candidates", default="all", help="comma-separated candidate names, or 'all'")
    p.add_argument(
        "--terrains", default="flat,hfield", help="comma-separated subset of flat,hfield"
    )
    p.add_argument("--repeats", type=int, default=3, help="timing repeats (the median is reported)")
    p.add_argument("--timing-steps", type=int, default=1000, help="mj_step calls per timing repeat")
    p.add_argument(
        "--quick", action="store_true", help="short scenarios (a smoke test, not a measurement)"
    )
    p.add_argument("--list", action="store_true", help="list the candidates and exit")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table; write JSON to ``--out``. Returns the exit status."""
    args = parse_args(argv)
    cands = default_candidates()
    if args.list:
        for c in cands:
            print(f"{c.name:14s} {c.note}")
        return 0
    if args.candidates != "all":
        wanted = [s.strip() for s in args.candidates.split(",") if s.strip()]
        known = {c.name for c in cands}
        unknown = [w for w in wanted if w not in known]
        if unknown:
            print(
                f"error: --candidates: unknown {unknown}; known: {sorted(known)}", file=sys.stderr
            )
            return 2
        cands = [REFERENCE] + [c for c in cands if c.name in wanted and c.name != "ref"]
    terrains = [s.strip() for s in args.terrains.split(",") if s.strip()]
    if not terrains or any(t not in TERRAINS for t in terrains):
        print(
            f"error: --terrains must be a subset of {sorted(TERRAINS)}, got {args.terrains!r}",
            file=sys.stderr,
        )
        return 2
    if args.repeats < 1 or args.timing_steps < 1:
        print("error: --repeats and --timing-steps must be >= 1", file=sys.stderr)
        return 2
    sc = Scenario(stand_s=0.6, drop_s=0.4, crouch_s=0.4) if args.quick else Scenario()

    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)  # count, don't spam: instability is a metric
    rows: list[dict[str, Any]] = []
    t_start = time.perf_counter()
    try:
        sims: list[tuple[Sim, Candidate, dict[str, Any]]] = []
        for terrain in terrains:
            ref: dict[str, Any] | None = None
            for c in cands:
                sim = Sim.make(c.options, terrain)
                r = measure(sim, c, terrain, sc)
                ref = r if ref is None else ref
                compare(r, ref)
                r["ok"] = ok(r)
                rows.append(r)
                sims.append((sim, c, r))
                print(f"  {terrain:6s} {c.name:14s} ok={r['ok']}", file=sys.stderr, flush=True)
        # Timing repeats interleaved across candidates, so a burst of load from other processes
        # on the shared cores spreads over all of them instead of hitting one.
        times: list[list[float]] = [[] for _ in sims]
        for _ in range(args.repeats):
            for k, (sim, _, _) in enumerate(sims):
                times[k] += time_steps(sim, args.timing_steps, 1)
        for (_, c, r), us in zip(sims, times, strict=True):
            add_timing(r, us, c.options.timestep)
    finally:
        mujoco.set_mju_user_warning(previous)
    elapsed = time.perf_counter() - t_start

    order = {c.name: i for i, c in enumerate(cands)}
    rows.sort(key=lambda r: (order[r["candidate"]], r["terrain"]))
    print(markdown_table(rows))
    tail = f"{len(rows)} runs in {elapsed:.0f} s; mujoco {mujoco.__version__}"
    print(f"\n{tail}; {len(warnings)} MuJoCo warnings")

    if args.out is not None:
        notes = {c.name: c.note for c in cands}
        payload = {
            "mujoco": mujoco.__version__,
            "python": platform.python_version(),
            "machine": platform.machine(),
            "scenario": dataclasses.asdict(sc),
            "kp": KP,
            "kd": KD,
            "repeats": args.repeats,
            "timing_steps": args.timing_steps,
            "elapsed_s": elapsed,
            "mujoco_warnings": len(warnings),
            "candidates": {
                c.name: {"note": notes[c.name], **dataclasses.asdict(c.options)} for c in cands
            },
            "results": [{k: v for k, v in r.items() if k not in ("pos", "quat")} for r in rows],
        }
        write_text_atomic(args.out, json.dumps(strict(stamp(payload)), indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
