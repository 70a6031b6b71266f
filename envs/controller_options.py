"""The controller's command-line options (terrain-aware stance and footholds, ablations, the
perceived map), shared by `quadgait run`, the scenarios and the gait map, so that each names them
the same way."""

from __future__ import annotations

import argparse
from typing import Any

from envs.controller_defaults import PLAIN_CONTROLLER


def add_ablation_arguments(parser: argparse.ArgumentParser) -> None:
    """``--no-swing-feedforward`` and ``--no-reach``: run without the swing feed-forward or the
    late-touchdown reach (``make_controller``'s ``swing_feedforward`` / ``reach_for_ground``),
    to measure what each gives."""
    parser.add_argument(
        "--no-swing-feedforward",
        action="store_true",
        help="swing PD without the trajectory-acceleration feed-forward",
    )
    parser.add_argument(
        "--no-reach",
        action="store_true",
        help="stance legs apply the plan's force even before their foot is down",
    )


def add_terrain_controller_arguments(
    parser: argparse.ArgumentParser, *, friction_faces: int, foothold_search: float
) -> None:
    """``--friction-faces`` (the MPC's friction pyramid: 4, the square, or 8, the octagon
    inscribed in the cone) and ``--foothold-search`` (the radius of the controller's foothold
    search [m], 0: off), with the caller's defaults; and the map the controller plans on:
    ``--map`` (``exact``, the simulated terrain, the default; ``perceived``, built from a height
    scan, :mod:`envs.height_scan`) with the scan's ``--map-noise`` (range σ [m]),
    ``--map-dropout`` (fraction of rays without a return) and ``--map-drift`` (random walk of
    the sensor's position [m/√s]); ``envs.height_scan.map_scan`` reads them."""
    shape = {4: "the square", 8: "the octagon inscribed in the cone"}[friction_faces]
    parser.add_argument(
        "--friction-faces",
        type=int,
        choices=(4, 8),
        default=friction_faces,
        help=f"faces of the MPC's friction pyramid (default {friction_faces}: {shape})",
    )
    parser.add_argument(
        "--foothold-search",
        type=float,
        default=foothold_search,
        help=f"radius [m] of the controller's foothold search (default {foothold_search:g}; 0: "
        "off)",
    )
    parser.add_argument(
        "--plain-controller",
        action=_PlainController,
        nargs=0,
        help="the square friction pyramid and no foothold search (sets both above; a later "
        "--friction-faces or --foothold-search still applies)",
    )
    add_map_arguments(parser)


class _PlainController(argparse.Action):
    """``--plain-controller``: sets the friction pyramid and the search radius of
    :data:`PLAIN_CONTROLLER`."""

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        for key, value in PLAIN_CONTROLLER.items():
            setattr(namespace, key, value)


def add_map_arguments(parser: argparse.ArgumentParser) -> None:
    """``--map`` (``exact``: the simulated terrain, the default; ``perceived``: a map fused from
    a height scan, :mod:`envs.height_scan`) and the scan's ``--map-noise``, ``--map-dropout``
    and ``--map-drift``, for a scenario that keeps its own controller settings
    (``robustness``); ``envs.height_scan.map_scan`` reads them."""
    # Imported here: this module is imported by the command line before MuJoCo has been loaded
    # (and its GL backend checked), and the scan needs MuJoCo.
    from envs.controller import MAPS
    from envs.height_scan import ScanConfig

    defaults = ScanConfig()
    parser.add_argument(
        "--map",
        choices=MAPS,
        default="exact",
        help="what the controller plans on: the simulated terrain (exact, the default) or a map "
        "fused from a simulated height scan (perceived)",
    )
    parser.add_argument(
        "--map-noise",
        type=float,
        default=defaults.range_sigma,
        help=f"height scan range noise σ [m] (default {defaults.range_sigma:g}: the RealSense "
        "D400 datasheet's RMS error at 1 m)",
    )
    parser.add_argument(
        "--map-dropout",
        type=float,
        default=defaults.dropout,
        help=f"fraction of the scan's rays without a return (default {defaults.dropout:g}: the "
        "datasheet's fill rate)",
    )
    parser.add_argument(
        "--map-drift",
        type=float,
        default=defaults.drift_position,
        help="random walk of the scanner's position [m/√s] (default 0: none)",
    )
