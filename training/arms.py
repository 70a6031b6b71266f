"""The arms of the gait-selection benchmark, by name, each one ``envs._core.Selector`` (Rust)
per environment, or a learned policy (:mod:`policies.loader`).

Names (``quadgait evaluate --selector NAME``):

- ``trot``, ``bound``: a fixed gait;
- ``stall_timer``: the paper's rule (bound until the progress over T falls below ε, then trot
  for good), at the (T, ε) tuned on the family's training seeds
  (``reports/selector/tuned.json``, written by ``python -m training.tune_rules``);
- ``slope_rule``: trot while the map's slope over the next metre exceeds a threshold (tuned the
  same way), bound again below it minus 5° for 1 s;
- ``footholds``: the paper's future work: no switching, the controller picks safe footholds on
  its map; the best single gait on the family's controller, chosen on the family's training
  seeds (``python -m training.tune_rules --rules controller``). It runs the controller every
  other arm runs;
- ``oracle``: per segment, the gait the family's per-gait map says is best there, switched
  :data:`ORACLE_LEAD_M` before the segment, knowing the course;
- ``hindsight``: the ceiling: on each course, the best return of every per-segment plan (each
  segment in trot or bound, switched :data:`ORACLE_LEAD_M` before it, flat ground in the flat
  gait) and both fixed gaits, knowing how each run ends (:mod:`training.hindsight`);
- a path: a trained policy (a folder with ``policy.json``), run by torch; or its exported
  ``NAME.safetensors`` (``python -m training.export``), run by the Rust runtime (the arm is named
  ``NAME-rust``).

``NAME:key=value,…`` sets a rule's parameters (``stall_timer:window_s=1,epsilon_m=0.3``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from envs import _core
from envs.errors import ConfigError
from envs.families import TUNED_PATH, TUNING_FAMILIES, Family, family

REPORT_DIR = TUNED_PATH.parent
"""The benchmark's report folder; ``TUNED_PATH`` in it holds the rules' tuned parameters per
family and the families' controllers (``python -m training.tune_rules``)."""
MAP_DIR = REPORT_DIR / "map"
"""The per-gait maps the oracle reads (``python -m training.gait_map --family F``)."""
BASELINES: tuple[str, ...] = ("trot", "bound", "oracle", "slope_rule", "stall_timer", "footholds")
PLAN_GAITS: tuple[str, ...] = ("trot", "bound")
"""The gaits a per-segment plan chooses among (the benchmark's action set)."""
DEPLOYED_ARMS: tuple[str, ...] = tuple(
    f"{b}@deployed" for b in ("trot", "bound", "slope_rule", "stall_timer", "footholds")
)
"""The baselines the benchmark's deployment rows run (``--deployed``); the shipped policy's
deployed row is its folder's (``policies/NAME@deployed``)."""
CEILINGS: tuple[str, ...] = ("hindsight",)
"""Selectors that know the course's outcome, not only its layout: reported as the ceiling."""
ORACLE_LEAD_M = 1.0
"""The oracle asks for a segment's gait this far before it [m]: a switch waits for a phase-safe
instant (up to 1 s), and the bound covers about 1 m in that time."""
SLOPE_LOOKAHEAD_M = 1.0
"""How far ahead the slope rule reads the map [m]."""
RULE_DEFAULTS: dict[str, dict[str, Any]] = {
    "stall_timer": {"window_s": 0.5, "epsilon_m": 0.02, "grace_s": 1.0},
    "slope_rule": {"threshold_deg": 10.0, "hysteresis_deg": 5.0, "hold_s": 1.0},
    "footholds": {"gait": "bound"},
}


@dataclass(frozen=True)
class Arm:
    """One selector of the benchmark, resolved for a family."""

    name: str
    """The name as reported (``stall_timer``, ``oracle``, a policy's folder name…)."""
    kind: str
    """``fixed``, ``stall_timer``, ``slope_rule``, ``footholds``, ``oracle`` or ``policy``."""
    params: dict[str, Any] = field(default_factory=dict)
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """``GaitEnvConfig`` fields this arm changes: none for a benchmark arm, which runs its
    family's controller; a controller sweep's fixed gait sets the setting it sweeps."""
    start_gait: str = "bound"

    def describe(self) -> str:
        """One line: the name and its parameters."""
        if not self.params or self.kind in ("fixed", "oracle"):
            return self.name
        inner = ", ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in self.params.items()
            if k != "table"
        )
        return f"{self.name} ({inner})" if inner else self.name

    def overrides(self) -> dict[str, Any]:
        """The ``GaitEnvConfig`` fields this arm sets."""
        if self.kind == "footholds" and "map" in self.params:
            # The sensing, not the controller: the foothold arm planning on a height scan's map.
            return {**self.env_overrides, "map": str(self.params["map"])}
        return dict(self.env_overrides)

    @property
    def first_gait(self) -> str:
        """The gait an episode starts in."""
        if self.kind in ("fixed", "footholds"):
            return str(self.params["gait"])
        return self.start_gait


def _parse(spec: str) -> tuple[str, dict[str, Any]]:
    name, _, rest = spec.partition(":")
    params: dict[str, Any] = {}
    if rest:
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq:
                raise ConfigError(f"selector parameters are key=value, got {item!r} in {spec!r}")
            try:
                params[key.strip()] = float(value)
            except ValueError:
                params[key.strip()] = value.strip()  # a gait name
    return name, params


def tuned(rule: str, family_name: str) -> dict[str, Any] | None:
    """The rule's parameters tuned for ``family_name`` (families never tuned on use the
    ``mixed`` family's), or None when no tuning has been written."""
    if not TUNED_PATH.exists():
        return None
    data = json.loads(TUNED_PATH.read_text())
    source = family_name if family_name in TUNING_FAMILIES else "mixed"
    entry = data.get(rule, {}).get(source)
    return None if entry is None else dict(entry["params"])


MAP_SOURCE: dict[str, str] = {"heldout": "mixed"}
"""Families whose oracle reads another family's map: every segment ``heldout`` draws is one of
``mixed``'s, under the same reward and controller, so its cells would be the same
measurements."""


def oracle_table(fam: Family) -> dict[str, str]:
    """Segment key → best gait, from the family's per-gait map."""
    parent = fam.name.split(":")[-1]
    parent = MAP_SOURCE.get(parent, parent)
    path = MAP_DIR / parent / "metrics.json"
    if not path.exists():
        raise ConfigError(
            f"the oracle needs the per-gait map of {parent!r}: run "
            f"`python -m training.gait_map --family {parent}` (missing {path})"
        )
    data = json.loads(path.read_text())
    return {c["key"]: c["best_gait"] for c in data["summary"]["comparisons"]}


DEPLOYED = "@deployed"
"""The suffix of an arm run as on the robot (``bound@deployed``, ``policies/NAME@deployed``):
its controller plans on the perceived map and reads the estimated state (:data:`DEPLOYMENT`),
the selector itself unchanged; the benchmark's deployment rows."""
DEPLOYMENT: dict[str, Any] = {"map": "perceived", "state": "estimated", "sensor_noise": 1.0}
"""The ``GaitEnvConfig`` fields of a deployed arm: the height scan's map (its default sensor),
the IMU and encoders at the robustness scenario's level-1 noise, the state estimator."""


def resolve(spec: str, family_name: str) -> Arm:
    """The arm ``spec`` names, for ``family_name`` (ConfigError for an unknown name or bad
    parameters; a path is a policy; ``NAME@deployed``: :data:`DEPLOYED`)."""
    if spec.endswith(DEPLOYED):
        arm = resolve(spec.removesuffix(DEPLOYED), family_name)
        if arm.kind == "hindsight":
            raise ConfigError("the hindsight oracle is a ceiling on the exact map: not deployed")
        if "map" in arm.params:
            raise ConfigError(f"{spec!r}: a deployed arm plans on the perceived map already")
        overrides = {**arm.env_overrides, **DEPLOYMENT}
        return replace(arm, name=arm.name + DEPLOYED, env_overrides=overrides)
    fam = family(family_name)
    if spec.endswith(".safetensors"):  # an exported policy, run by the Rust runtime
        from policies.loader import load_rust_policy

        rust = load_rust_policy(Path(spec))
        return Arm(
            f"{Path(spec).stem}-rust",
            "policy",
            {"path": spec, "runtime": "rust"},
            # What the policy sees, not the controller: the layout it was trained on.
            env_overrides={"observation_version": rust.layout_version},
            start_gait=rust.start_gait,
        )
    if "/" in spec or spec.endswith(".json") or Path(spec).is_dir():
        from policies.loader import load_policy

        policy = load_policy(Path(spec))
        # A policy trained with a dwell is evaluated with it: the rule is part of its actions.
        dwell = policy.meta.get("config", {}).get("env", {}).get("min_dwell_s")
        return Arm(
            Path(spec).name,
            "policy",
            {"path": str(Path(spec))},
            env_overrides={
                "observation_version": policy.layout_version,
                **({} if dwell is None else {"min_dwell_s": float(dwell)}),
            },
            start_gait=policy.start_gait,
        )
    name, params = _parse(spec)
    if name in ("trot", "bound"):
        if params:
            raise ConfigError(f"selector {name!r} takes no parameters")
        return Arm(name, "fixed", {"gait": name}, start_gait=name)
    if name == "footholds" and params.get("gait", "bound") not in ("bound", "trot"):
        raise ConfigError(f"footholds gait must be bound or trot, got {params['gait']!r}")
    perceived: dict[str, Any] = {}
    if name == "footholds" and "map" in params:
        # The foothold search on the map a height scan builds (``envs.height_scan``) rather
        # than on the course itself: ``footholds:map=perceived``.
        if params["map"] not in ("exact", "perceived"):
            raise ConfigError(f"footholds map must be exact or perceived, got {params['map']!r}")
        perceived = {"map": params.pop("map")}
    if name in RULE_DEFAULTS:
        base = dict(RULE_DEFAULTS[name])
        # Only the rule's own parameters: a tuning written by another version of the rule may
        # hold more (the v1 foothold arm's radius, now the family controller's).
        base.update({k: v for k, v in (tuned(name, fam.name) or {}).items() if k in base})
        unknown = set(params) - set(base)
        if unknown:
            raise ConfigError(
                f"selector {name!r} has parameters {', '.join(base)}; "
                f"got {', '.join(sorted(unknown))}"
            )
        base.update(params)
        base.update(perceived)
        return Arm(name, name, base)
    if name == "oracle":
        return Arm(name, "oracle", {"table": oracle_table(fam)}, start_gait="bound")
    if name == "hindsight":
        return Arm(name, "hindsight", {"flat_gait": flat_gait(fam)}, start_gait="bound")
    raise ConfigError(
        f"selector must be one of {', '.join(BASELINES)}, a policy folder or an exported "
        f"NAME.safetensors, got {spec!r}"
    )


def with_overrides(arm: Arm, **params: float) -> Arm:
    """``arm`` with some parameters replaced (for sweeps)."""
    return dataclasses.replace(arm, params={**arm.params, **params})


def oracle_plan(
    table: dict[str, str], draws: Any, spans: Any, flat_gait: str
) -> list[tuple[float, str]]:
    """``(x_from, gait)`` for a course: each segment's gait from :data:`ORACLE_LEAD_M` before
    it, the flat gait after it."""
    return segment_plan([table.get(d.key, flat_gait) for d in draws], spans, flat_gait)


def segment_spans(spans: Any, num_segments: int) -> list[Any]:
    """The spans of a course's segments (its spans less the flat connectors)."""
    return list(spans) if len(spans) == num_segments else [s for s in spans if s.kind != "flat"]


def segment_starts(spans: Any, num_segments: int) -> list[float]:
    """Per segment, the x from which a plan asks for its gait (:func:`segment_plan`)."""
    starts, last = [], -1e9
    for span in segment_spans(spans, num_segments):
        starts.append(max(span.x_start - ORACLE_LEAD_M, last))
        last = span.x_end
    return starts


def segment_plan(gaits: Any, spans: Any, flat_gait: str) -> list[tuple[float, str]]:
    """``(x_from, gait)``: segment ``j`` in ``gaits[j]`` from :data:`ORACLE_LEAD_M` before it,
    the flat gait after it."""
    plan: list[tuple[float, str]] = []
    starts = segment_starts(spans, len(gaits))
    for gait, start, span in zip(gaits, starts, segment_spans(spans, len(gaits)), strict=True):
        plan.append((start, gait))
        plan.append((span.x_end, flat_gait))
    return plan


def flat_gait(fam: Family) -> str:
    """The gait of a plan's flat ground: the per-gait map's choice on flat ground where the
    family has a map (the oracle's), else the bound (the faster gait)."""
    try:
        return oracle_table(fam).get("flat", "bound")
    except ConfigError:
        return "bound"


def plan_arm(gaits: Any, flat: str) -> Arm:
    """The fixed plan that runs segment ``j`` in ``gaits[j]`` and flat ground in ``flat``
    (:func:`segment_plan`): one candidate of the hindsight oracle."""
    return Arm(",".join(gaits), "plan", {"gaits": tuple(gaits), "flat_gait": flat}, start_gait=flat)


def make_selector(arm: Arm, fam: Family, seed: int, spans: Any) -> _core.Selector:
    """A fresh Rust selector of ``arm`` for the course of ``seed`` (the oracle reads it)."""
    p = arm.params
    if arm.kind in ("fixed", "footholds"):
        return _core.Selector.fixed(p["gait"])
    if arm.kind == "stall_timer":
        return _core.Selector.stall_timer(p["window_s"], p["epsilon_m"], grace_s=p["grace_s"])
    if arm.kind == "slope_rule":
        return _core.Selector.slope_rule(p["threshold_deg"], p["hysteresis_deg"], p["hold_s"])
    if arm.kind == "plan":
        return _core.Selector.oracle(
            p["flat_gait"], segment_plan(p["gaits"], spans, p["flat_gait"])
        )
    if arm.kind == "oracle":
        table = p["table"]
        flat_gait = table.get("flat", "bound")
        draws = fam.draws(seed)[0]
        return _core.Selector.oracle(flat_gait, oracle_plan(table, draws, spans, flat_gait))
    raise ConfigError(f"no Rust selector for arm kind {arm.kind!r}")
