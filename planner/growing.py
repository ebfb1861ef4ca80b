"""What a scene that only grows carries from problem to problem (a palletizing job's picks).

The HMDP's lazy collision maps, extended with each problem's new obstacles instead of built
again (planner.lazymap.GrowingMaps), and the paths found, to start the next similar problem
from (planner.known_paths). Pass the same one to ``planner.plan(problem, "hmdp", scene=…)``
for every problem of the scene, in order; a problem that drops an obstacle is planned on new
maps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planner.known_paths import KnownPaths
from planner.lazymap import GrowingMaps


@dataclass
class GrowingScene:
    """The maps and the known paths of one growing scene."""

    maps: GrowingMaps = field(default_factory=GrowingMaps)
    paths: KnownPaths = field(default_factory=KnownPaths)
