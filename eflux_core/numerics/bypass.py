"""Whether a channel beside γ really bypasses the obstacle between them.

A narrow region's cross-section is one line across γ. Beside γ's own channel it may show
free space beyond an obstacle that does not lead anywhere: past the end of a wall that
meets the boundary (a comb or a maze) the line runs through the wall into the bay the
team is leaving. A parallel split through such a "channel" sends a subgroup into a dead
end. A channel bypasses when the free space of one robot (the workspace shrunk by r + δ,
minus the obstacles grown by r + δ) joins it to γ both before and after the region with
γ's own channel closed off at the cross-section.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon, box

from eflux_core.model.path import CentroidPath
from eflux_core.model.problem import Problem
from eflux_core.model.regions import Channel, NarrowRegion

BEYOND = 1.0        # m of γ before and after the region that a bypass must join
GATE = 0.05         # m, half the thickness of the bar that closes γ's own channel
#: a bypass may be at most this much longer than γ through the region (then it is no
#: split of one passage but another way round); the free space is looked at that far
DETOUR_FACTOR, DETOUR_SLACK = 1.5, 2.0  # (factor, m)


class ChannelJoins:
    """`joins(region, own, channel)` for one problem and γ; the free space is built per
    region, from the obstacles near it only."""

    def __init__(self, problem: Problem, path: CentroidPath) -> None:
        self.path = path
        self.clearance = problem.team.clearance
        self.room = Polygon(problem.workspace.array).buffer(-self.clearance)
        self.obstacles = [Polygon(o.array) for o in problem.obstacles]
        self.tree = shapely.STRtree(self.obstacles) if self.obstacles else None

    def __call__(self, region: NarrowRegion, own: Channel, channel: Channel) -> bool:
        before, after = self._ends(region)
        reach = 0.5 * DETOUR_FACTOR * (region.arc_range[1] - region.arc_range[0] + 2 * BEYOND) \
            + DETOUR_SLACK
        centre = 0.5 * (before + after)
        area = box(*(centre - reach), *(centre + reach))
        free = self._free(area)
        section = region.cross_section
        normal = np.array([-math.sin(section.heading), math.cos(section.heading)])
        point = np.asarray(section.point, dtype=float)
        gate = LineString([point + normal * (own.offset_min - self.clearance),
                           point + normal * (own.offset_max + self.clearance)]).buffer(GATE)
        parts = free.difference(gate)
        inside = Point(point + normal * channel.center_offset)
        for part in getattr(parts, "geoms", [parts]):
            if part.distance(inside) < 1e-6:
                return part.distance(Point(before)) < 1e-6 and part.distance(Point(after)) < 1e-6
        return False

    def _ends(self, region: NarrowRegion) -> tuple[np.ndarray, np.ndarray]:
        s0 = max(region.arc_range[0] - BEYOND, 0.0)
        s1 = min(region.arc_range[1] + BEYOND, self.path.length)
        ends = self.path.at(np.array([s0, s1]))
        return ends[0], ends[1]

    def _free(self, area: Polygon):
        room = self.room.intersection(area)
        if self.tree is None:
            return room
        near = [self.obstacles[k] for k in self.tree.query(area)]
        grown = shapely.union_all([o.buffer(self.clearance) for o in near]) if near else None
        return room if grown is None else room.difference(grown)
