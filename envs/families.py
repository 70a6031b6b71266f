"""Course families of the gait-selection benchmark: seeded courses where the choice of gait
matters, each with its segment mix, difficulty levels, length, time limit and reward, defined
here and nowhere else.

A family draws a course from a seed: a flat run-up, then segments separated by flat connectors
(where a fast gait pays), padded with flat ground to the family's fixed length (every course of
a family has the same grid, so one batch holds any of them). Training and evaluation seeds are
disjoint (:func:`envs.batch.course_seed`): episode ``k`` of split ``s`` always gets the same
course, so every selector evaluated on a split sees the same courses (paired comparisons).

Difficulty levels are drawn from :data:`LEVEL_GRID`, not from a continuum, so that the per-gait
map (``python -m training.gait_map --family F``) measures every segment a family can draw, and
the oracle's per-segment choice is read from the map, not interpolated.

Families (``FAMILIES``):

- ``paper``: the paper's course, a 5 m flat run-up, one 4 m inclined uneven segment at 15–30°
  (roughness growing with the slope), 5 m of flat ground.
- ``mixed``: three segments of sine, incline (up or down), stairs (up) and rocks at levels
  0.75–1.0, with 1.5–3.5 m flat stretches between them. Levels 0.5–0.625 were dropped (v2):
  on the v2 controller the bound passes every segment there, and with them the hindsight
  oracle beat the bound by 13 %, under the 15 % the benchmark asks of a family where the
  choice matters; at 0.75–1.0 it beat it by 43 % (24 training courses, offset 5000).
- ``heldout``: four segments at levels 0.75–1.0 with short (0.5–1.5 m) connectors, rocks and
  steep inclines twice as likely as the others: harder than ``mixed`` (one more segment, less
  flat to recover on, more of the kinds the bound falls on), never used for training or tuning.
- ``gaps``: gaps and stepping stones at levels 0.25–0.75. No controller arm passes them yet, so
  the family is reported as a row and is in no headline number.

Stairs clamp to level 0.75 in every family (:data:`STAIRS_MAX_LEVEL`: steeper stairs are beyond
the robot's specification and no gait passes them).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from envs.controller_defaults import DEFAULT_FOOTHOLD_SEARCH_M, DEFAULT_FRICTION_FACES
from envs.errors import ConfigError
from envs.terrain import (
    Course,
    FlatSegment,
    InclineSegment,
    Segment,
    StairsSegment,
    segment_from_difficulty,
)

LEVEL_GRID: tuple[float, ...] = (0.25, 0.5, 0.625, 0.75, 0.875, 1.0)
"""The difficulty levels a family may draw (incline slopes 7.5°, 15°, 18.75°, 22.5°, 26.25°,
30°; stairs rises 9–25 cm)."""
DIRECTIONAL_KINDS: tuple[str, ...] = ("incline",)
"""Kinds a family draws going up or down. Stairs only go up: going down, both gaits fall at
every level from 0.5 (``reports/selector/map/mixed``), so until the controller descends stairs
they are, like gaps, a segment no selector can choose around."""
STAIRS_MAX_LEVEL = 0.75
"""Stairs are drawn at most at this level (rise 0.20 m, run 0.295 m): a family's higher levels
clamp to it. Spot is specified for US code stairs (about 0.18 m rise, 0.25–0.28 m run:
``shared/docs/spot_facts.md``); levels 0.875 and 1.0 (0.22 m and 0.25 m rises on 0.28 m and 0.26
m runs) are steeper than any code stair, and in the courses both gaits fall there most of the
time (mixed, 100 evaluation courses: trot passed 4 / 19 and 0 / 11, bound 9 / 17 and 3 / 11),
so they are, like gaps, a segment no selector can choose around. At level 0.75 the gait
matters: the trot passed 12 / 13, the bound 8 / 15."""
GOAL_BEFORE_END_M = 1.5
"""The goal lies this far before the course's end [m] (the end pad the robot stops on)."""
_FAMILY_STREAM = 2  # spawn_key of a family's layout stream (terrain uses 0 and 1)


@dataclass(frozen=True)
class Reward:
    """A family's reward weights (:mod:`envs.gait_env` defines each term)."""

    progress: float = 1.0
    """Per metre of CoM progress along x."""
    time: float = 0.25
    """Per second of episode time: below 0.25 m/s a gait loses reward by moving."""
    energy: float = 0.1
    """Per metre of weight lifted, E / (m g): w_energy × cost of transport per metre."""
    fall: float = 10.0
    """Once, on a fall."""
    switch: float = 0.05
    """Per gait change."""


@dataclass(frozen=True)
class ControllerOptions:
    """The controller every arm of a family runs (``GaitEnvConfig`` fields), in training and in
    evaluation: :func:`family_controller`."""

    friction_faces: int = DEFAULT_FRICTION_FACES
    """The octagonal friction pyramid: the square one cannot hold a foot on 30° ground."""
    foothold_search: float = DEFAULT_FOOTHOLD_SEARCH_M
    """The terrain-aware foothold search [m] of the incline scenario, which climbs 30°: without
    it both gaits fall on the steep half of the paper family (7 / 16 each, measured), and no
    selector could choose around that. A family tuned on its training seeds replaces it
    (:func:`family_controller`)."""


TUNED_PATH = Path(__file__).resolve().parent.parent / "reports" / "selector" / "tuned.json"
"""The tuning on training seeds (``python -m training.tune_rules``): its ``controller`` entry
holds each tuned family's foothold search radius."""
CONTROLLER_SOURCE: dict[str, str] = {"heldout": "mixed"}
"""Families never tuned on, and the family whose tuned controller they run."""


def family_controller(name: str) -> ControllerOptions:
    """The controller of family ``name`` (a cell family: its parent's): the radius chosen on
    training seeds where the tuning has one (``tuned.json``), else :class:`ControllerOptions`'
    default. One per family, whatever the arm."""
    parent = name.split(":")[-1]
    source = CONTROLLER_SOURCE.get(parent, parent)
    base = ControllerOptions()
    if not TUNED_PATH.exists():
        return base
    entry = json.loads(TUNED_PATH.read_text()).get("controller", {}).get(source)
    if entry is None:
        return base
    return dataclasses.replace(base, foothold_search=float(entry["params"]["foothold_search_m"]))


@dataclass(frozen=True)
class SegmentDraw:
    """One segment of a course as the family drew it: what the per-gait map and the oracle
    look up."""

    kind: str
    level: float
    descending: bool = False

    @property
    def key(self) -> str:
        """``kind@level`` with ``:down`` for descending inclines and stairs."""
        return f"{self.kind}@{self.level:g}" + (":down" if self.descending else "")

    def segment(self) -> Segment:
        """The terrain segment."""
        return segment_from_difficulty(self.kind, self.level, descending=self.descending)


@dataclass(frozen=True)
class Family:
    """A seeded family of courses (module docstring)."""

    name: str
    description: str
    kinds: tuple[str, ...]
    """Segment kinds drawn (with repeats to weight them)."""
    levels: tuple[float, ...]
    """Levels drawn, a subset of :data:`LEVEL_GRID`."""
    num_segments: int
    connector_m: tuple[float, float]
    """Flat ground between segments [m], drawn uniformly."""
    run_up_m: float
    length_m: float
    """x where every course of the family ends [m]."""
    reward: Reward = Reward()
    headline: bool = True
    """Whether the family counts in headline numbers."""
    fixed_segments: tuple[SegmentDraw, ...] | None = None
    """For a family of one segment (the map's cells): that segment, no draw."""

    def __post_init__(self) -> None:
        if not set(self.levels) <= set(LEVEL_GRID):
            raise ConfigError(f"Family.levels must lie in {LEVEL_GRID}, got {self.levels}")

    @property
    def goal_x(self) -> float:
        """x the CoM must reach [m]."""
        return self.length_m - GOAL_BEFORE_END_M

    @property
    def time_limit_s(self) -> float:
        """Twice the trot's nominal time to the goal, plus 5 s to get going [s]."""
        from envs.controller import GAIT_SPEEDS

        return float(np.ceil(2.0 * self.goal_x / GAIT_SPEEDS["trot"] + 5.0))

    @property
    def controller(self) -> ControllerOptions:
        """The controller every arm runs on this family (:func:`family_controller`)."""
        return family_controller(self.name)

    def env_fields(self) -> dict[str, object]:
        """The ``GaitEnvConfig`` fields this family sets: reward weights, time limit,
        controller options."""
        r = self.reward
        return {
            "family": self.name,
            "w_progress": r.progress,
            "w_time": r.time,
            "w_energy": r.energy,
            "w_fall": r.fall,
            "w_switch": r.switch,
            "episode_s": self.time_limit_s,
            "friction_faces": self.controller.friction_faces,
            "foothold_search": self.controller.foothold_search,
        }

    def draws(self, seed: int) -> tuple[tuple[SegmentDraw, ...], tuple[float, ...]]:
        """The segments and the connectors after each but the last, drawn from ``seed``."""
        if self.fixed_segments is not None:
            return self.fixed_segments, (self.connector_m[0],) * (len(self.fixed_segments) - 1)
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_FAMILY_STREAM,)))
        segs: list[SegmentDraw] = []
        gaps: list[float] = []
        z = 0.0
        for i in range(self.num_segments):
            kind = self.kinds[int(rng.integers(len(self.kinds)))]
            level = _clamp_level(kind, self.levels[int(rng.integers(len(self.levels)))])
            # Up from the ground, down from a plateau (keeps the course near height 0), and up or
            # down at random in between.
            descending = kind in DIRECTIONAL_KINDS and (z > 1e-9 and bool(rng.random() < 0.75))
            draw = SegmentDraw(kind, level, descending)
            seg = draw.segment()
            if isinstance(seg, InclineSegment):
                z += seg.rise
            elif isinstance(seg, StairsSegment):
                z += seg.total_rise
            segs.append(draw)
            if i + 1 < self.num_segments:
                gaps.append(float(rng.uniform(*self.connector_m)))
        return tuple(segs), tuple(gaps)

    def course(self, seed: int) -> tuple[Course, tuple[SegmentDraw, ...]]:
        """The course of ``seed`` and its segments' draws (in order)."""
        draws, gaps = self.draws(seed)
        segments: list[Segment] = []
        for i, d in enumerate(draws):
            segments.append(d.segment())
            if i < len(gaps) and gaps[i] >= 0.1:
                segments.append(FlatSegment(gaps[i]))
        used = self.run_up_m + sum(s.length for s in segments)
        if used > self.length_m - GOAL_BEFORE_END_M - 0.5:
            raise ConfigError(
                f"family {self.name!r}: seed {seed} draws {used:.2f} m of course, more than its "
                f"length {self.length_m} m allows"
            )
        course = Course(
            segments=tuple(segments),
            seed=int(seed),
            run_up=self.run_up_m,
            end_pad=self.length_m - used,
            name=f"{self.name}#{seed}",
        )
        return course, draws

    def segment_draws(self) -> tuple[SegmentDraw, ...]:
        """Every segment the family can draw (what its per-gait map measures)."""
        if self.fixed_segments is not None:
            return self.fixed_segments
        out: list[SegmentDraw] = []
        for kind in dict.fromkeys(self.kinds):
            for level in dict.fromkeys(_clamp_level(kind, lv) for lv in self.levels):
                out.append(SegmentDraw(kind, level))
                if kind in DIRECTIONAL_KINDS and self.num_segments > 1:
                    out.append(SegmentDraw(kind, level, descending=True))
        return tuple(out)


def _clamp_level(kind: str, level: float) -> float:
    """The level a family draws ``kind`` at (stairs clamp to :data:`STAIRS_MAX_LEVEL`)."""
    return min(level, STAIRS_MAX_LEVEL) if kind == "stairs" else level


_UPPER = tuple(lv for lv in LEVEL_GRID if lv >= 0.5)

FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family(
            name="paper",
            description="5 m flat, one 4 m inclined uneven segment at 15–30°, 5 m flat",
            kinds=("incline",),
            levels=_UPPER,
            num_segments=1,
            connector_m=(0.0, 0.0),
            run_up_m=5.0,
            length_m=14.0,
        ),
        Family(
            name="mixed",
            description="3 segments of sine, incline ±, stairs up, rocks at levels 0.75–1.0 "
            "(stairs at 0.75), 1.5–3.5 m flat between",
            kinds=("sine", "incline", "stairs", "rocks"),
            levels=(0.75, 0.875, 1.0),
            num_segments=3,
            connector_m=(1.5, 3.5),
            run_up_m=2.0,
            length_m=26.0,
        ),
        Family(
            name="heldout",
            description="4 segments at levels 0.75–1.0 (stairs at 0.75), rocks and inclines "
            "twice as likely, 0.5–1.5 m flat between (never trained or tuned on)",
            kinds=("incline", "incline", "rocks", "rocks", "stairs", "sine"),
            levels=(0.75, 0.875, 1.0),
            num_segments=4,
            connector_m=(0.5, 1.5),
            run_up_m=2.0,
            length_m=26.0,
        ),
        Family(
            name="gaps",
            description="2 segments of gaps and stepping stones at levels 0.25–0.75 "
            "(reported, in no headline)",
            kinds=("gaps", "stepping_stones"),
            levels=(0.25, 0.5, 0.75),
            num_segments=2,
            connector_m=(1.5, 2.5),
            run_up_m=2.0,
            length_m=16.0,
            headline=False,
        ),
    )
}
"""The benchmark's families by name."""
HEADLINE_FAMILIES: tuple[str, ...] = tuple(n for n, f in FAMILIES.items() if f.headline)
TUNING_FAMILIES: tuple[str, ...] = ("paper", "mixed")
"""Families whose training seeds the rule baselines are tuned on (never ``heldout``)."""


def family(name: str) -> Family:
    """The family called ``name``; ``cell:KIND@LEVEL[:down]:FAMILY`` is the map's one-segment
    family for that segment under ``FAMILY``'s reward."""
    if name.startswith("cell:"):
        return cell_family(name)
    if name not in FAMILIES:
        raise ConfigError(f"family must be one of {', '.join(FAMILIES)}, got {name!r}")
    return FAMILIES[name]


def cell_name(draw: SegmentDraw, parent: str) -> str:
    """The one-segment family of ``draw`` under ``parent``'s reward."""
    return f"cell:{draw.key}:{parent}"


def cell_family(name: str) -> Family:
    """A one-segment family: 2 m run-up, the segment, flat to 2.5 m past it (the map's
    cells)."""
    parts = name.split(":")
    if len(parts) not in (3, 4) or "@" not in parts[1]:
        raise ConfigError(f"a cell family is 'cell:KIND@LEVEL[:down]:FAMILY', got {name!r}")
    kind, level_text = parts[1].split("@", 1)
    descending = len(parts) == 4 and parts[2] == "down"
    parent = family(parts[-1])
    try:
        level = float(level_text)
    except ValueError:
        raise ConfigError(f"bad level in {name!r}") from None
    draw = SegmentDraw(kind, level, descending)
    length = 2.0 + draw.segment().length + 2.5 + GOAL_BEFORE_END_M
    return dataclasses.replace(
        parent,
        name=name,
        description=f"one segment {draw.key}",
        fixed_segments=(draw,),
        num_segments=1,
        run_up_m=2.0,
        length_m=float(np.ceil(length)),
        headline=False,
    )
