"""Simulation profiles: the physics step, the friction stiffness and the MPC's rate and horizon,
which together set what a simulated second costs.

Two are named (measured in the README's "Environment throughput"):

- ``default``: physics and controller at 2 ms, elliptic friction with impratio 100, MPC at 30 Hz
  over 10 steps (0.33 s). Every scenario, the acceptance runs and the report use it.
- ``fast``: physics and controller at 4 ms, impratio 30, MPC at 20 Hz (the paper's rate) over
  7 steps (0.35 s, about the default's horizon in time), decisions every 0.24 s (0.25 s is not a
  whole number of 4 ms steps). For training throughput. Why these:
  - the 4 ms step halves the steps per simulated second; its tracking error is 3–7 mm against
    1–2 mm at 2 ms (``envs/assets/SIM_OPTIONS.md``);
  - impratio 30 still holds a loaded foot (0.3–0.4 mm creep in 1.5 s against 0.1–0.2 mm at 100,
    and 0.9–1.2 mm at 10) and needs fewer Newton iterations at 4 ms (2.6 instead of 3.9 per
    trot step, measured in closed loop);
  - a shorter MPC horizon in steps keeps its time span and cuts a solve by about 35 %;
  - an MPC tolerance of 1e-4 (1e-5 by default) saves about one interior-point iteration in six,
    with plans within 1.4 N of a tight solve (0.5 N at 1e-5).
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any, Final

from envs.errors import ConfigError
from envs.robot_model import SimOptions


@dataclass(frozen=True)
class Profile:
    """Physics and controller rates (checked on construction)."""

    sim_dt: float = 0.002
    """Physics step [s], also the controller's (one controller step per physics step)."""
    impratio: float = 100.0
    """MuJoCo's friction-to-normal impedance ratio of the elliptic cone."""
    mpc_hz: float = 30.0
    """MPC rate [Hz]; also the length of one MPC step (1 / mpc_hz)."""
    mpc_horizon: int = 10
    """MPC horizon [steps], in [2, 30]."""
    decision_s: float = 0.25
    """The gait-selection environment's decision period [s], a multiple of :attr:`sim_dt`."""
    mpc_tolerance: float = 1e-5
    """The MPC solver's tolerance."""

    def __post_init__(self) -> None:
        if not (1.0 <= self.mpc_hz <= 200.0):
            raise ConfigError(f"mpc_hz must be in [1, 200] Hz, got {self.mpc_hz}")
        if not (2 <= self.mpc_horizon <= 30):
            raise ConfigError(f"mpc_horizon must be in [2, 30] steps, got {self.mpc_horizon}")
        if not (1e-12 <= self.mpc_tolerance <= 1e-2):
            raise ConfigError(f"mpc_tolerance must be in [1e-12, 1e-2], got {self.mpc_tolerance}")
        self.sim_options()  # checks sim_dt and impratio
        in_range = 0.01 <= self.decision_s <= 5.0  # False for NaN
        steps = round(self.decision_s / self.sim_dt) if in_range else 0
        whole = abs(steps * self.sim_dt - self.decision_s) <= 1e-9
        if not (in_range and whole):
            raise ConfigError(
                f"decision_s must be a multiple of the physics step {self.sim_dt} s in "
                f"[0.01, 5] s, got {self.decision_s}"
            )

    def sim_options(self) -> SimOptions:
        """The physics options: the defaults with this profile's step and impratio."""
        return SimOptions(timestep=self.sim_dt, impratio=self.impratio)

    def controller_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``envs._core.Controller`` / ``BatchController`` (their
        ``sim_dt`` comes from the model's timestep)."""
        return {
            "mpc_hz": self.mpc_hz,
            "horizon": self.mpc_horizon,
            "mpc_tolerance": self.mpc_tolerance,
        }

    def describe(self) -> str:
        """One line for reports."""
        return (
            f"physics and controller step {1e3 * self.sim_dt:g} ms, impratio {self.impratio:g}, "
            f"MPC at {self.mpc_hz:g} Hz over {self.mpc_horizon} steps"
        )


PROFILES: Final[dict[str, Profile]] = {
    "default": Profile(),
    "fast": Profile(
        sim_dt=0.004,
        impratio=30.0,
        mpc_hz=20.0,
        mpc_horizon=7,
        decision_s=0.24,
        mpc_tolerance=1e-4,
    ),
}
"""The named profiles (see the module docstring)."""
DEFAULT_PROFILE: Final = PROFILES["default"]
"""The default profile (a frozen value, safe to share)."""


def profile(name: str, **overrides: Any) -> Profile:
    """The named profile with ``overrides`` (field names of :class:`Profile`) applied."""
    if name not in PROFILES:
        raise ConfigError(f"profile must be one of {', '.join(PROFILES)}, got {name!r}")
    return dataclasses.replace(PROFILES[name], **overrides)


def add_profile_arguments(parser: argparse.ArgumentParser) -> None:
    """``--profile`` plus one flag per field, each overriding the profile's value."""
    parser.add_argument(
        "--profile",
        choices=tuple(PROFILES),
        default="default",
        help="simulation profile: default (2 ms, MPC 30 Hz × 10) or fast (4 ms, MPC 20 Hz × 7; "
        "see envs/profiles.py)",
    )
    parser.add_argument("--sim-dt", type=float, help="physics and controller step [s]")
    parser.add_argument("--impratio", type=float, help="friction cone impratio")
    parser.add_argument("--mpc-hz", type=float, help="MPC rate [Hz]")
    parser.add_argument("--horizon", type=int, help="MPC horizon [steps]")
    parser.add_argument(
        "--decision-s", type=float, help="decision period [s], a multiple of the physics step"
    )
    parser.add_argument("--mpc-tolerance", type=float, help="the MPC solver's tolerance")


def profile_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> Profile:
    """The profile the flags of :func:`add_profile_arguments` name (a parser error if bad)."""
    flags = {
        "sim_dt": args.sim_dt,
        "impratio": args.impratio,
        "mpc_hz": args.mpc_hz,
        "mpc_horizon": args.horizon,
        "decision_s": args.decision_s,
        "mpc_tolerance": args.mpc_tolerance,
    }
    try:
        return profile(args.profile, **{k: v for k, v in flags.items() if v is not None})
    except ConfigError as e:
        parser.error(str(e))
