"""The paper's experiments as scenarios: ``quadgait scenario NAME --out DIR`` runs one sweep and
writes ``DIR/metrics.json`` and PNG plots; ``quadgait report`` runs them all and writes
``reports/paper/README.md``.

Each scenario module has ``add_arguments(parser)``, ``trial(params)`` (one seeded trial, a
module-level function so sweeps can run it in worker processes), ``grid(args)``,
``summarize(trials)``, ``plot(trials, out)`` and ``main(args)``.
"""

from __future__ import annotations

from types import ModuleType

SCENARIO_NAMES: tuple[str, ...] = (
    "transition",
    "push",
    "drop",
    "incline",
    "reference",
    "robustness",
)
"""The scenarios, in the report's order."""
STEEP = "steep"
"""The steep course (the learned-selector issue): ``transition`` at 30° with the shipped policy,
a run of the report of its own (``app.report.steep_options``)."""
REPORT_RUNS: tuple[str, ...] = (*SCENARIO_NAMES, STEEP)
"""What ``quadgait report`` runs, in its order: every scenario's sweep, then the steep course."""


def scenario(name: str) -> ModuleType:
    """The module of scenario ``name``."""
    from importlib import import_module

    from envs.errors import ConfigError

    if name not in SCENARIO_NAMES:
        raise ConfigError(f"scenario must be one of {', '.join(SCENARIO_NAMES)}, got {name!r}")
    return import_module(f"app.scenarios.{name}")
