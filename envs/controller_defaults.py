"""The controller's default settings, at the bottom of the layers (no MuJoCo, no native module):
``envs.controller.make_controller``, the command line's options and the benchmark families all
start from them."""

from __future__ import annotations

DEFAULT_FRICTION_FACES = 8
"""The controller's default friction pyramid: the octagon (the square cannot hold a foot on 30°
ground)."""
DEFAULT_FOOTHOLD_SEARCH_M = 0.08
"""The controller's default foothold search radius [m]: with the octagon, what crosses gaps and
stepping stones at level 0.45 in either gait (6 of 6 seeds, where the plain controller, the
square pyramid without the search, falls on 6 of 6); a benchmark family tunes its own
(:func:`envs.families.family_controller`)."""
PLAIN_CONTROLLER = {"friction_faces": 4, "foothold_search": 0.0}
"""The plain controller (``--plain-controller``): the square pyramid, footholds where the
Raibert heuristic puts them."""
