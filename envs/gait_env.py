"""The gait-selection MDP: a policy picks the gait every decision period while the Rust
controller walks; batched as an SB3 ``VecEnv`` (:class:`GaitVecEnv`) and single as a
``gymnasium.Env`` (:class:`GaitEnv`, registered as ``quadgait/GaitSelect-v0``).

Action: ``Discrete(K)`` over :attr:`GaitEnvConfig.gaits`; each gait runs at its nominal speed
(:data:`GAIT_SPEEDS`: the paper's bound for high speed, trot for medium pace). A switch is made
by the controller at its next phase-safe instant with enough support margin; asking for the
gait running while a switch is pending cancels it (a change of mind costs nothing but the
decision). ``action_masks()`` marks the gaits that may be asked for now: the gait running and the
pending target, and another gait the scheduler can switch to; within
:attr:`GaitEnvConfig.min_dwell_s` of a decision that asked for a switch (or cancelled one), only
the gait it asked for (a masked action is
taken as asking for the pending target, and counted in ``info["masked"]``); with
``sb3_contrib.MaskablePPO`` use ``env_method("action_masks")`` (what its ``get_action_masks``
calls).

Observation (float32): built in Rust (``quadgait::observation``, through
``BatchController.observe``), the same builder a policy run in the Rust runtime reads, so training
and deployment see the same numbers. :func:`observation_doc` names each entry; the layout is
versioned (:attr:`GaitEnvConfig.observation_version`; ``envs._core.OBSERVATION_LAYOUT_VERSION`` is
the newest). Version 2, the default, is perceptive: the command the controller tracks, the
pending switch, the time since the decision that asked for a switch, the slope rule's signal and
a summary of the map 3 m ahead in 0.5 m bins (bin b from 0.5 b m ahead) on three lines
(``quadgait::terrain_features``).
Version 1 (a gait one-hot and raw heights every 0.2 m to 2 m, ``strip``) is still built for the
policies trained on it (their ``observation_layout_version`` chooses it). This table is the Rust
layout's own (:func:`observation_table`, tested), with K gaits:

| index | meaning | unit | frame |
|---|---|---|---|
| 0–2 | base linear velocity | m/s | heading (yaw-only) frame |
| 3–5 | base angular velocity | rad/s | body |
| 6–7 | roll, pitch | rad | ZYX Euler |
| 8 | torso height above the ground under it | m | world z |
| 9–11 | tracked command (ramped): vx, vy, yaw rate | m/s, m/s, rad/s | heading |
| 12 … 11+K | current gait, one-hot | – | – |
| 12+K … 11+2K | pending switch's target, one-hot (0: none) | – | – |
| 12+2K | a switch is pending (1) or not (0) | – | – |
| 13+2K, 14+2K | gait phase as (sin, cos) of 2π ψ | – | – |
| 15+2K | time since the decision that asked for a switch (≤ 5 s) | s | – |
| 16+2K … 18+2K | CoM progress along the course over the last 0.5, 1, 2 s | m | world x |
| 19+2K | MPC fallbacks in the last decision period | count | – |
| 20+2K | log(1 + last MPC objective) | – | – |
| 21+2K | slope over 1 m ahead (the slope rule's signal) | rad | heading |
| 22+2K+11b … +3 | bin b, centre line: height, slope, riser, roughness | m, rad, m, m | heading |
| +4 … +9 | bin b, left then right line (±0.2 m): slope, riser, roughness | rad, m, m | heading |
| +10 | bin b: fraction of it the map has seen | – | – |

Reward per decision, as named terms (each logged in ``info["reward_terms"]``):
``progress`` = w_p · Δx of the CoM along the course [m]; ``time`` = −w_t · the decision period
[s] (speed pays: 0 by default, set by the benchmark families); ``fall`` = −w_f on a fall;
``energy`` = −w_e · E / (m g) with E the actuator energy over the period [J] from the power model
P = Σ_joints (max(τ q̇, 0) + c_J τ²) (positive mechanical work — the motors do not recover
negative work — plus Joule heating with the lumped coefficient c_J = 0.01 W/(N·m)²), so that
``energy`` per metre of progress is the cost of transport; ``switch`` = −w_s per gait change.

Start: every episode starts from the same state, standing in the home pose in
:attr:`GaitEnvConfig.start_gait` (what the first observation shows); the first decision picks
the episode's first gait at no switch cost (the robot is set down again in it).

Termination: a fall (torso or knee contact, tilt past 60°, or a non-finite state: a diverged
simulation ends its own episode, never the batch), or the end of the course. Truncation: the
episode time limit.

Courses: ``level`` and ``kinds`` draw random mixed courses (:func:`envs.batch.batch_course`);
``family`` draws them from a benchmark family instead (:mod:`envs.families`), and
``make_config(family=F)`` also sets that family's reward weights, time limit and controller
options (friction pyramid, foothold search), so training, evaluation and the baselines run the
same controller on the same task.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv

from envs.batch import COURSE_X_MAX, BatchSim, batch_course, course_seed
from envs.controller import GAIT_SPEEDS
from envs.errors import ConfigError, ShapeError
from envs.height_scan import map_scan
from envs.profiles import Profile
from envs.profiles import profile as named_profile
from envs.robot_model import SimOptions
from envs.sensors import check_state
from envs.sim import NOMINAL_HEIGHT
from envs.terrain import Terrain

JOULE_COEFFICIENT = 0.01
"""c_J of the power model [W/(N·m)²]."""


@dataclass(frozen=True)
class GaitEnvConfig:
    """Settings of the MDP (every field checked)."""

    gaits: tuple[str, ...] = ("trot", "bound")
    """The action set, in action order."""
    decision_s: float = 0.25
    """Decision period [s]; a multiple of the physics step."""
    episode_s: float = 40.0
    """Episode time limit [s] (truncation)."""
    level: float = 0.4
    """Course difficulty in [0, 1]."""
    kinds: tuple[str, ...] | None = None
    """Segment kinds of the courses (None: all)."""
    split: str = "train"
    """Course seeds: 'train' or 'eval' (disjoint ranges)."""
    strip: tuple[float, ...] = tuple(0.2 * k for k in range(1, 11))
    """Distances ahead of the torso at which terrain heights are observed [m]."""
    family: str | None = None
    """A benchmark course family (:mod:`envs.families`): its courses replace ``level`` and
    ``kinds``, and the course ends at its length. ``make_config(family=F)`` also sets the
    family's reward weights, time limit and controller."""
    w_progress: float = 1.0
    w_time: float = 0.0
    """Per second of episode time."""
    w_fall: float = 10.0
    w_energy: float = 0.05
    w_switch: float = 0.05
    friction_faces: int = 4
    """Faces of the MPC's friction pyramid (4: square, 8: the octagon, for steep ground)."""
    foothold_search: float = 0.0
    """Radius of the controller's terrain-aware foothold search [m] (0: off)."""
    swing_feedforward: bool = True
    reach_for_ground: bool = True
    steer_to_centerline: bool = True
    """Command a yaw rate that brings the robot back to the course's centre line y = 0
    (:func:`centerline_yaw_rate`). Without it, a straight command drifts up to 2.6 m sideways
    over a 25 m course (measured, bound on ``mixed``), off the 4 m-wide course: a third of the
    bound's falls there."""
    mpc_backend: str = "condensed"
    """The MPC's QP solver: ``condensed`` (the default: the fast interior point, with clarabel as
    its fallback; ``core/quadgait/src/mpc/condensed.rs``) or ``clarabel`` (the reference)."""
    start_gait: str = "trot"
    mpc_hz: float = 30.0
    """MPC rate [Hz]."""
    reference: str = "terrain_aware"
    sim_dt: float = 0.002
    """Physics step [s], also the controller's (one controller step per physics step)."""
    impratio: float = 100.0
    """Friction cone impratio of the physics."""
    mpc_horizon: int = 10
    """MPC horizon [steps]."""
    mpc_tolerance: float = 1e-5
    """The MPC solver's tolerance. ``make_config(profile="fast")`` sets this field, the four
    above and ``decision_s`` to the fast profile (:mod:`envs.profiles`)."""
    map: str = "exact"
    """What the controllers plan on: ``exact`` (the course itself) or ``perceived`` (maps built
    from height scans, :mod:`envs.height_scan`, scanned at the scan rate, 5 Hz, the decision periods
    split at the scans). The observation's terrain strip and the slope rule read the same map."""
    map_noise: float = 0.02
    """The height scan's range noise σ [m], in [0, 0.2] (``map="perceived"`` only)."""
    map_dropout: float = 0.01
    """Fraction of the scan's rays that return nothing, in [0, 0.9]."""
    map_drift: float = 0.0
    """Random walk of the scanner's position [m/√s], in [0, 0.1]."""
    state: str = "exact"
    """What the controllers read of their robots: ``exact`` (the simulator's state) or
    ``estimated`` (as on a robot: the IMU and encoders with ``sensor_noise``, the torso's
    position and velocity from the state estimator; :class:`envs.batch.BatchSim`). The
    observation, the rules and the steering read the same; the rewards are the simulator's."""
    sensor_noise: float = 1.0
    """The sensors' noise under ``state="estimated"``, times :data:`envs.sensors.NOISE_SIGMAS`
    (0: exact sensors, the estimator still in the loop), in [0, 10]."""
    observation_version: int = 2
    """The observation layout (``quadgait::observation``): 2, the perceptive one (the module
    docstring's table), or 1, the first (a gait one-hot and ``strip`` heights), which the
    policies trained on it still get."""
    min_dwell_s: float = 0.0
    """After a decision that asks for a switch (or cancels one), the other gaits are masked for
    this long [s], in [0, 10]: a config can forbid blips. 0 (the default): off."""

    def __post_init__(self) -> None:
        distinct = len(set(self.gaits)) == len(self.gaits)
        if len(self.gaits) < 2 or not distinct or any(g not in GAIT_SPEEDS for g in self.gaits):
            raise ConfigError(
                f"gaits must be at least two distinct of {', '.join(GAIT_SPEEDS)}, got "
                f"{self.gaits!r}"
            )
        if self.start_gait not in self.gaits:
            raise ConfigError(
                f"start_gait must be one of gaits {self.gaits}, got {self.start_gait!r}"
            )
        if not (1.0 <= self.episode_s <= 3600.0):
            raise ConfigError(f"episode_s must be in [1, 3600] s, got {self.episode_s}")
        if self.family is not None:
            from envs.families import family

            family(self.family)  # a ConfigError for an unknown family
        check_mpc_backend(self.mpc_backend)
        if self.friction_faces not in (4, 8):
            raise ConfigError(f"friction_faces must be 4 or 8, got {self.friction_faces}")
        if not (0.0 <= self.foothold_search <= 0.3):
            raise ConfigError(f"foothold_search must be in [0, 0.3] m, got {self.foothold_search}")
        weights = (self.w_progress, self.w_time, self.w_fall, self.w_energy, self.w_switch)
        if not all(math.isfinite(w) and w >= 0.0 for w in weights):
            raise ConfigError(f"reward weights must be finite and ≥ 0, got {weights}")
        if self.observation_version not in (1, 2):
            raise ConfigError(
                f"observation_version must be 1 or 2, got {self.observation_version!r}"
            )
        if not (math.isfinite(self.min_dwell_s) and 0.0 <= self.min_dwell_s <= 10.0):
            raise ConfigError(f"min_dwell_s must be in [0, 10] s, got {self.min_dwell_s}")
        if not (0.0 <= self.level <= 1.0):
            raise ConfigError(f"level must be in [0, 1], got {self.level}")
        if self.split not in ("train", "eval"):
            raise ConfigError(f"split must be 'train' or 'eval', got {self.split!r}")
        if not self.strip or any(not (0.0 < d <= 5.0) for d in self.strip):
            raise ConfigError(f"strip distances must be in (0, 5] m, got {self.strip!r}")
        self.sim_options()  # checks the rates (Profile) and the physics options
        self.scan_kwargs()  # checks the map options

    @property
    def profile(self) -> Profile:
        """The physics and controller rates of this configuration."""
        return Profile(
            self.sim_dt,
            self.impratio,
            self.mpc_hz,
            self.mpc_horizon,
            self.decision_s,
            self.mpc_tolerance,
        )

    def sim_options(self) -> SimOptions:
        """The physics options: the defaults with this configuration's step and impratio."""
        return self.profile.sim_options()

    def controller_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``envs._core.BatchController``: the rates and the options."""
        return {
            **self.profile.controller_kwargs(),
            "reference": self.reference,
            "friction_faces": self.friction_faces,
            "foothold_search": self.foothold_search,
            "swing_feedforward": self.swing_feedforward,
            "reach_for_ground": self.reach_for_ground,
            "mpc_backend": self.mpc_backend,
        }

    def scan_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`envs.batch.BatchSim`: the map and its sensor, and what
        the controllers read of their robots."""
        scan = map_scan(
            self.map, self.map_noise, self.map_dropout, self.map_drift, owner="GaitEnvConfig"
        )
        check_state(self.state, self.sensor_noise)
        return {
            "map": self.map,
            "scan": scan,
            "state": self.state,
            "sensor_noise": self.sensor_noise,
        }

    @property
    def goal_x(self) -> float:
        """x of the CoM that ends an episode at the end of the course [m]."""
        if self.family is not None:
            from envs.families import family

            return family(self.family).goal_x
        return COURSE_X_MAX - 1.5

    def course(self, seed: int) -> Terrain:
        """The course of ``seed``."""
        if self.family is not None:
            from envs.families import family

            return family(self.family).course(seed)[0].build()
        return batch_course(self.level, seed, self.kinds)

    @property
    def obs_size(self) -> int:
        """Length of the observation."""
        if self.observation_version == 1:
            return 20 + len(self.gaits) + len(self.strip)
        return len(observation_doc(self))


def check_mpc_backend(name: str) -> None:
    """ConfigError unless ``name`` is one of the controller's QP solvers
    (``envs._core.MPC_BACKENDS``)."""
    from envs import _core

    if name not in _core.MPC_BACKENDS:
        raise ConfigError(
            f"mpc_backend must be {' or '.join(repr(b) for b in _core.MPC_BACKENDS)}, got {name!r}"
        )


STEER_GAIN_PER_M = 0.5
"""Heading wanted per metre of lateral offset: ψ_wanted = −atan(k · y), clipped to ±20°."""
STEER_MAX_HEADING_RAD = math.radians(20.0)
STEER_YAW_GAIN = 1.5
"""Yaw rate per radian of heading error [1/s], clipped to ±:data:`STEER_MAX_YAW_RATE`."""
STEER_MAX_YAW_RATE = 0.5


def centerline_yaw_rate(qpos: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N,) yaw-rate commands [rad/s] steering each robot of ``qpos`` (N, nq) towards y = 0: a
    heading that points back to the line, proportional to the offset, and a yaw rate towards
    that heading."""
    w, x, y, z = qpos[:, 3], qpos[:, 4], qpos[:, 5], qpos[:, 6]
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    wanted = np.clip(
        -np.arctan(STEER_GAIN_PER_M * qpos[:, 1]), -STEER_MAX_HEADING_RAD, STEER_MAX_HEADING_RAD
    )
    error = np.angle(np.exp(1j * (wanted - yaw)))
    rate: NDArray[np.float64] = np.clip(
        STEER_YAW_GAIN * error, -STEER_MAX_YAW_RATE, STEER_MAX_YAW_RATE
    )
    return np.nan_to_num(rate, nan=0.0)


def observation_doc(config: GaitEnvConfig) -> list[str]:
    """The name of each observation entry (index order), from the Rust layout."""
    from envs import _core

    return list(
        _core.observation_names(list(config.gaits), list(config.strip), config.observation_version)
    )


def observation_table(version: int = 2) -> str:
    """The observation's entries of layout ``version`` as the module docstring's markdown
    table, from the Rust layout (``envs._core.observation_groups``)."""
    from envs import _core

    rows = ["| index | meaning | unit | frame |", "|---|---|---|---|"]
    rows += [f"| {' | '.join(group)} |" for group in _core.observation_groups(version)]
    return "\n".join(rows)


@dataclass
class _Episode:
    """Book-keeping of one environment's episode."""

    index: int
    seed: int
    t0: float = 0.0
    x0: float = 0.0
    switches_at_decision: float = 0.0
    energy_j: float = 0.0
    ret: float = 0.0
    length: int = 0
    target: str = ""
    """The gait asked for last (the pending switch's target, or the gait running)."""
    decided_at: float = -math.inf
    """Simulated time of the last decision that asked for a switch or cancelled one [s]."""


class GaitVecEnv(VecEnv):
    """``num_envs`` gait-selection environments over one :class:`envs.batch.BatchSim`, on the
    courses of indices ``seed``, ``seed + 1``… (or ``course_indices`` first, in their order).

    SB3 semantics: ``step`` returns the next observation; a finished environment is reset in
    the same step, its last observation in ``infos[i]["terminal_observation"]`` and
    ``infos[i]["TimeLimit.truncated"]`` true when only the time limit ended it.
    """

    def __init__(
        self,
        num_envs: int = 16,
        config: GaitEnvConfig | None = None,
        *,
        seed: int = 0,
        nthread: int = 0,
        render_mode: str | None = None,
        course_indices: Sequence[int] | None = None,
    ) -> None:
        self.config = config or GaitEnvConfig()
        cfg = self.config
        self.sim = BatchSim(
            num_envs,
            nthread=nthread,
            options=cfg.sim_options(),
            scan_seed=seed,
            noise_seed=seed,
            **cfg.scan_kwargs(),
            **cfg.controller_kwargs(),
        )
        self.substeps = round(cfg.decision_s / self.sim.dt)  # whole: the config checked it
        self.sim.controller.set_observation(
            list(cfg.gaits), list(cfg.strip), cfg.observation_version
        )
        observation_space = gym.spaces.Box(-np.inf, np.inf, (cfg.obs_size,), np.float32)
        action_space = gym.spaces.Discrete(len(cfg.gaits))
        self.render_mode = render_mode  # read by VecEnv.__init__
        super().__init__(num_envs, observation_space, action_space)
        # Episodes take the course indices given, in order, then go on past the largest.
        self._queue = list(course_indices or [])
        self._next_index = max([seed - 1, *self._queue]) + 1 if self._queue else seed
        self._episodes: list[_Episode] = [self._new_episode() for _ in range(num_envs)]
        self._actions: NDArray[np.int64] = np.zeros(num_envs, dtype=np.int64)
        self.substep_hook: tuple[int, Callable[[], None]] | None = None
        """``(k, f)``: call ``f()`` after every ``k`` physics steps of a decision (videos)."""
        for i in range(num_envs):
            self._reset_env(i)

    # ---- VecEnv API ------------------------------------------------------------------------

    def reset(self) -> NDArray[np.float32]:
        for i in range(self.num_envs):
            self._episodes[i] = self._new_episode()
            self._reset_env(i)
        return self._observe()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Does not move the courses: they are the constructor's stream (``seed``, ``seed +
        1``…). SB3 seeds its VecEnv with the run's seed, which would start every environment
        at course ``seed + i`` and give runs of neighbouring seeds the same courses."""
        return [None] * self.num_envs

    def step_async(self, actions: NDArray[Any]) -> None:
        actions = np.asarray(actions)
        if actions.shape not in ((self.num_envs,), (self.num_envs, 1)):
            raise ShapeError(f"actions must have shape ({self.num_envs},), got {actions.shape}")
        actions = actions.reshape(self.num_envs)
        integral = np.issubdtype(actions.dtype, np.integer) or (
            np.all(np.isfinite(actions)) and np.all(actions == np.round(actions))
        )
        if not integral:
            raise ConfigError(f"actions must be integers, got {actions!r}")
        k = len(self.config.gaits)
        if np.any((actions < 0) | (actions >= k)):
            raise ConfigError(f"actions must be in [0, {k}), got {actions!r}")
        self._actions = actions.astype(np.int64)

    def step_wait(
        self,
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], list[dict[str, Any]]]:
        cfg = self.config
        sim = self.sim
        n = self.num_envs
        status = sim.controller.status()
        # An episode's first decision picks its first gait at no switch cost: the robot,
        # still in the state every episode starts from, is set down again in that gait.
        starting = [
            i
            for i, a in enumerate(self._actions)
            if self._episodes[i].length == 0 and cfg.gaits[int(a)] != status["gait"][i]
        ]
        for i in starting:
            self._reset_env(i, cfg.gaits[int(self._actions[i])], sim.terrains[i])
            self._observe_one(i)  # its builder sees the start again, as at the reset
        if starting:
            status = sim.controller.status()
        switch_requested = np.zeros(n, dtype=bool)
        cancelled = np.zeros(n, dtype=bool)
        masked = np.zeros(n, dtype=bool)
        for i, a in enumerate(self._actions):
            ep = self._episodes[i]
            gait = cfg.gaits[int(a)]
            current = status["gait"][i]
            pending = bool(status["pending"][i])
            target = ep.target if pending else current
            if not self._allowed(i, gait, current, target):
                gait, masked[i] = target, True
            if gait not in (current, target):  # allowed: the scheduler can switch to it
                sim.controller.request_gait(i, gait)
                switch_requested[i] = True
                ep.target, ep.decided_at = gait, float(sim.time[i])
            elif gait == current and pending:
                sim.controller.request_gait(i, gait)  # the gait running: cancels the switch
                cancelled[i] = True
                ep.target, ep.decided_at = gait, float(sim.time[i])
            sim.commands[i, 0] = GAIT_SPEEDS[gait]
        if cfg.steer_to_centerline:
            sim.commands[:, 2] = centerline_yaw_rate(sim.reads()[0])  # steered by its estimate
        x_before = sim.com()[:, 0].copy()
        # The controller tallies work and falls at every physics step (in Rust, in parallel):
        # per-step numpy here cost about 10 % of a decision.
        before = sim.tallies()
        if self.substep_hook is None:
            sim.step(self.substeps)
        else:  # a demo renders frames within the decision period
            every, hook = self.substep_hook
            stepped = 0
            while stepped < self.substeps:
                k = min(every, self.substeps - stepped)
                sim.step(k)
                stepped += k
                hook()
        after = sim.tallies()
        fallen = after["fallen"]
        energy = (after["positive_work_j"] - before["positive_work_j"]) + JOULE_COEFFICIENT * (
            after["torque_sq_s"] - before["torque_sq_s"]
        )
        x_after = sim.com()[:, 0]
        status = sim.controller.status()
        obs = self._observe()
        rewards = np.zeros(n, dtype=np.float32)
        dones = np.zeros(n, dtype=bool)
        infos: list[dict[str, Any]] = []
        weight = sim.mass * 9.81
        for i in range(n):
            ep = self._episodes[i]
            progress = float(x_after[i] - x_before[i]) if math.isfinite(x_after[i]) else 0.0
            switches = float(status["gait_switches"][i])
            switched = switches - ep.switches_at_decision
            ep.switches_at_decision = switches
            terms = {
                "progress": cfg.w_progress * progress,
                "fall": -cfg.w_fall if fallen[i] else 0.0,
                "time": -cfg.w_time * cfg.decision_s,
                "energy": -cfg.w_energy * float(energy[i]) / weight,
                "switch": -cfg.w_switch * switched,
            }
            reward = float(sum(terms.values()))
            ep.energy_j += float(energy[i])
            ep.ret += reward
            ep.length += 1
            rewards[i] = reward
            t = float(sim.time[i]) - ep.t0
            end_of_course = x_after[i] >= cfg.goal_x
            terminated = bool(fallen[i] or end_of_course)
            truncated = (not terminated) and t >= cfg.episode_s - 1e-9
            info: dict[str, Any] = {
                "reward_terms": terms,
                "gait": status["gait"][i],
                "switch_requested": bool(switch_requested[i]),
                "switch_cancelled": bool(cancelled[i]),
                "masked": bool(masked[i]),
                "fell": bool(fallen[i]),
            }
            if terminated or truncated:
                distance = float(x_after[i]) - ep.x0
                info["terminal_observation"] = obs[i].copy()
                info["TimeLimit.truncated"] = truncated
                info["episode"] = {"r": ep.ret, "l": ep.length, "t": t}
                info["course_seed"] = ep.seed
                info["course_index"] = ep.index
                info["reached_goal"] = bool(end_of_course and not fallen[i])
                info["switches"] = int(switches)
                info["distance_m"] = distance
                info["cost_of_transport"] = (
                    ep.energy_j / (weight * distance) if distance > 0.1 else math.nan
                )
                if not sim.ok[i]:
                    info["controller_failure"] = sim.controller.failure(i)
                dones[i] = True
                self._episodes[i] = self._new_episode()
                self._reset_env(i)
                obs[i] = self._observe_one(i)
            infos.append(info)
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Nothing to release: rendering holds no context between calls."""

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        if method_name == "action_masks":
            status = self.sim.controller.status()
            return [self.action_mask(i, status) for i in self._indices(indices)]
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[NDArray[np.uint8] | None]:
        return [self.render_env(0)] + [None] * (self.num_envs - 1)

    # ---- the MDP ---------------------------------------------------------------------------

    def action_mask(self, i: int, status: dict[str, Any] | None = None) -> NDArray[np.bool_]:
        """(K,) the gaits environment ``i`` may be asked for now (``status``: the batch's
        ``controller.status()`` if the caller has it)."""
        status = self.sim.controller.status() if status is None else status
        current = status["gait"][i]
        target = self._episodes[i].target if status["pending"][i] else current
        return np.array([self._allowed(i, g, current, target) for g in self.config.gaits])

    def _allowed(self, i: int, gait: str, current: str, target: str) -> bool:
        """Whether environment ``i`` (running ``current``, asked last for ``target``) may be
        asked for ``gait`` now (:meth:`action_mask`); the scheduler is probed only for a gait
        that is neither."""
        ep = self._episodes[i]
        if float(self.sim.time[i]) - ep.decided_at < self.config.min_dwell_s - 1e-9:
            return gait == target  # only the gait last asked for: no switch back, no cancel
        return gait in (current, target) or bool(self.sim.controller.can_switch(i, gait))

    def action_masks(self) -> NDArray[np.bool_]:
        """(N, K) :meth:`action_mask` of every environment."""
        status = self.sim.controller.status()
        return np.stack([self.action_mask(i, status) for i in range(self.num_envs)])

    def render_env(self, i: int = 0) -> NDArray[np.uint8]:
        """An offscreen RGB frame of environment ``i`` (640 × 360).

        Each call makes and releases its own GL context: a context kept alive between calls
        was measured to crash the process later, when torch trained in it.
        """
        from envs.render import offscreen

        model = self.sim.models[i]
        data = self.sim.datas[i]
        with offscreen(model, 640, 360, shadows=False) as frames:
            frame: NDArray[np.uint8] = frames.rgb(data)
        return frame

    def _indices(self, indices: Any) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def _new_episode(self) -> _Episode:
        if self._queue:
            index = self._queue.pop(0)
        else:
            index = self._next_index
            self._next_index += 1
        return _Episode(index=index, seed=course_seed(self.config.split, index))

    def _reset_env(self, i: int, gait: str | None = None, terrain: Terrain | None = None) -> None:
        """Starts robot ``i`` on its episode's course (``terrain``: that course, already built)
        in ``gait`` (default: :attr:`GaitEnvConfig.start_gait`)."""
        ep = self._episodes[i]
        cfg = self.config
        gait = gait or cfg.start_gait
        self.sim.reset(i, terrain or cfg.course(ep.seed), gait=gait)
        self.sim.commands[i] = (GAIT_SPEEDS[gait], 0.0, 0.0, NOMINAL_HEIGHT)
        ep.t0 = float(self.sim.time[i])
        ep.x0 = float(self.sim.com()[i, 0])
        ep.switches_at_decision = 0.0
        ep.target, ep.decided_at = gait, -math.inf

    def _observe(self) -> NDArray[np.float32]:
        """Every robot's observation (a decision: the Rust builders record their history)."""
        sim = self.sim
        return sim.controller.observe(*sim.reads(), sim.time, sim.commands)

    def _observe_one(self, i: int) -> NDArray[np.float32]:
        """Robot ``i``'s observation (a decision for it alone)."""
        sim = self.sim
        rows = sim.controller.observe(*sim.reads(), sim.time, sim.commands, [i])
        row: NDArray[np.float32] = rows[0]
        return row


class GaitEnv(gym.Env[NDArray[np.float32], np.int64]):
    """One gait-selection environment (a :class:`GaitVecEnv` of one), as a ``gymnasium.Env``.

    ``reset(seed=s)`` starts on training course ``s`` (``options={"course_index": k}`` too).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}  # noqa: RUF012 (gymnasium's API)

    def __init__(self, config: GaitEnvConfig | None = None, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._vec = GaitVecEnv(1, config, nthread=1)
        self.config = self._vec.config
        self.observation_space = self._vec.observation_space
        self.action_space = self._vec.action_space
        self.render_mode = render_mode

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        index = None
        if options and "course_index" in options:
            index = int(options["course_index"])
        elif seed is not None:
            index = int(seed) % 1_000_000
        if index is not None:
            self._vec._next_index = index
        self._vec._episodes[0] = self._vec._new_episode()
        self._vec._reset_env(0)
        obs = self._vec._observe_one(0)
        return obs, {"course_seed": self._vec._episodes[0].seed}

    def step(
        self, action: np.int64 | int
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(np.int64(action)):
            raise ConfigError(f"action must be in {self.action_space}, got {action!r}")
        self._vec.step_async(np.array([action]))
        obs, rewards, dones, infos = self._vec.step_wait()
        info = infos[0]
        if dones[0]:
            obs_out = info.pop("terminal_observation")
            truncated = bool(info["TimeLimit.truncated"])
            return obs_out, float(rewards[0]), not truncated, truncated, info
        return obs[0], float(rewards[0]), False, False, info

    def action_masks(self) -> NDArray[np.bool_]:
        """(K,) the gaits that may be asked for now."""
        return self._vec.action_mask(0)

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        return self._vec.render_env(0)

    def close(self) -> None:
        self._vec.close()


def make_config(profile: str = "default", **overrides: Any) -> GaitEnvConfig:
    """A :class:`GaitEnvConfig` with the rates of the named ``profile`` (:mod:`envs.profiles`),
    then, with ``family=F``, that family's reward, time limit and controller
    (:meth:`envs.families.Family.env_fields`), then ``overrides`` (checked)."""
    rates: dict[str, Any] = dataclasses.asdict(named_profile(profile))
    name = overrides.get("family")
    if name is not None:
        from envs.families import family

        rates.update(family(name).env_fields())
    return dataclasses.replace(GaitEnvConfig(), **{**rates, **overrides})


gym.register(id="quadgait/GaitSelect-v0", entry_point="envs.gait_env:GaitEnv")
