"""The exact shortest path of one disc through the obstacles: the single-disc bound.

A disc of radius ρ (for the team: r + δ) among obstacles (each split into its convex
parts) in a polygonal workspace moves its centre in the free space {p : every obstacle
and the boundary at least ρ away}. Its boundary is made of straight pieces (obstacle
edges pushed out by ρ, boundary edges pushed in) and circular arcs of radius ρ around
obstacle vertices and around the workspace's reflex corners (radius R + ρ around a
circular obstacle of radius R). A shortest path is taut: straight segments tangent to
those circles, joined by arcs along them. So the tangent visibility graph (start, goal
and every tangent point of every circle; every free tangent segment between them; every
free arc between neighbouring tangent points on a circle) holds it, and Dijkstra's
algorithm finds it.

Circular obstacles are taken as the true circles, not the circumscribed polygons the
rest of EFLUX checks against, so the length is a lower bound for both. Segments are
checked exactly (a tolerance of TOLERANCE metres lets a path run along a pushed-out
edge); arcs are checked at samples every ARC_STEP radians, which can only admit a
shortcut, never lose a path, so the result never exceeds the true shortest length.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

import numpy as np
from attrs import frozen

from eflux_core.model.problem import Obstacle, Workspace
from eflux_core.numerics.geometry import (
    World,
    inside_polygon,
    point_segment_distance,
    segment_segment_distance,
)

TOLERANCE = 1e-7   # m a tangent may come closer than ρ by rounding alone
ARC_STEP = 0.02    # rad between the samples an arc is checked at
ARC_EXCESS = 1e-4  # m the polyline of an arc may stand beyond its circle
MAX_CIRCLES = 600  # beyond, the pairwise tangents (4 per pair) would not fit in memory


@frozen(eq=False)
class DiscPath:
    """A shortest path of the disc's centre: its length and points along it (arcs drawn
    as circumscribed polylines, `outside_arc`; the length is the arcs'). `exact` is False when the start or the goal is not free: the length is
    then the straight-line distance, still a lower bound."""

    length: float
    points: np.ndarray
    exact: bool = True


class FreeSpace:
    """Which points and segments keep ρ from every obstacle and the boundary: polygons
    through the World's spatial index (its cost grows with the parts near a query, so
    maps with hundreds of vertices stay fast), circles as true circles."""

    def __init__(self, workspace: Workspace, obstacles: Sequence[Obstacle], rho: float) -> None:
        self.rho = float(rho)
        self.boundary = workspace.array
        polygons = [o for o in obstacles if o.shape != "circle"]
        self.world = World(workspace, polygons)
        # a taut path winds only round corners that reach into the free space: an
        # outline's convex vertices, a hole's (and the boundary's) reflex ones
        self.corners = ([_convex_corners(o.array) for o in polygons]
                        + [_reflex_corners(_ccw(np.asarray(h, dtype=float)))
                           for o in polygons for h in o.holes])
        discs = [o for o in obstacles if o.shape == "circle"]
        self.disc_centres = np.array([o.center for o in discs], dtype=float).reshape(-1, 2)
        self.disc_radii = np.array([o.radius for o in discs], dtype=float)

    def circles(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (M, 2) and radii (M,) of every circle a taut path can wind around."""
        corners = self.corners + [_reflex_corners(self.boundary)]
        centres = np.concatenate(corners + [self.disc_centres]).reshape(-1, 2)
        radii = np.concatenate([np.full(len(centres) - len(self.disc_radii), self.rho),
                                self.disc_radii + self.rho])
        return centres, radii

    def points_free(self, p: np.ndarray) -> np.ndarray:
        from shapely import points

        p = np.asarray(p, dtype=float).reshape(-1, 2)
        limit = self.rho - TOLERANCE
        ok = self.world.boundary_distances(p) >= limit
        ok[self._near_parts(points(p), limit)] = False
        if len(self.disc_radii):
            gap = np.linalg.norm(p[:, None] - self.disc_centres[None], axis=-1) - self.disc_radii
            ok &= gap.min(axis=1) >= limit
        return ok

    def segments_free(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        from shapely import linestrings

        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        limit = self.rho - TOLERANCE
        walls = segment_segment_distance(a, b, self.world.boundary_a, self.world.boundary_b)
        ok = inside_polygon(a, self.boundary) & inside_polygon(b, self.boundary)
        ok &= walls.min(axis=1) >= limit
        ok[self._near_parts(linestrings(np.stack([a, b], axis=1)), limit)] = False
        if len(self.disc_radii):
            gap = point_segment_distance(self.disc_centres, a, b).T - self.disc_radii  # (S, D)
            ok &= gap.min(axis=1) >= limit
        return ok

    def _near_parts(self, geometries, limit: float) -> np.ndarray:
        """Rows of the geometries that come closer than `limit` to a polygon (GEOS's exact
        distance through the parts' STRtree: a crossing or a part inside is distance 0)."""
        if not self.world.parts.count or not len(geometries):
            return np.zeros(0, dtype=int)
        rows, _ = self.world.parts.tree.query(geometries, predicate="dwithin", distance=limit)
        return np.unique(rows)


def shortest_disc_path(workspace: Workspace, obstacles: Sequence[Obstacle], start, goal,
                       rho: float) -> DiscPath | None:
    """The shortest path of a disc of radius `rho` from `start` to `goal` (centres), or
    None when no path exists. Where the start or the goal is not free, or the obstacles
    have more than MAX_CIRCLES corners a path can wind round (a large occupancy grid),
    the straight line: still a lower bound, not exact."""
    space = FreeSpace(workspace, obstacles, rho)
    s, g = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    if (len(space.circles()[0]) > MAX_CIRCLES
            or not space.points_free(np.stack([s, g])).all()):
        return DiscPath(float(np.linalg.norm(g - s)), np.stack([s, g]), exact=False)
    graph = TangentGraph(space, np.stack([s, g]))
    return graph.shortest()


def disc_path_lengths(workspace: Workspace, obstacles: Sequence[Obstacle], starts, goals,
                      rho: float) -> np.ndarray:
    """(S, G): the length of `shortest_disc_path` from every start to every goal (inf where
    none exists, the straight line where an end is not free or the map has more than
    MAX_CIRCLES corners), from one tangent graph over all of them: the circles' tangents
    are found once, not once per pair."""
    space = FreeSpace(workspace, obstacles, rho)
    a = np.asarray(starts, dtype=float).reshape(-1, 2)
    b = np.asarray(goals, dtype=float).reshape(-1, 2)
    out = np.linalg.norm(a[:, None] - b[None], axis=-1)
    if len(space.circles()[0]) > MAX_CIRCLES:
        return out
    free = space.points_free(np.concatenate([a, b]))
    fa, fb = np.flatnonzero(free[:len(a)]), np.flatnonzero(free[len(a):])
    if not len(fa) or not len(fb):
        return out
    graph = TangentGraph(space, np.concatenate([a[fa], b[fb]]))
    for row, i in enumerate(fa):
        reached = graph.distances(row)
        out[i, fb] = [reached.get(len(fa) + k, math.inf) for k in range(len(fb))]
    return out


def obstacles_near(obstacles: Sequence[Obstacle], points: np.ndarray, reach: float
                   ) -> list[Obstacle]:
    """The obstacles whose bounding boxes come within `reach` of the points' box: the ones
    a short way between those points can wind round."""
    lo, hi = points.min(axis=0) - reach, points.max(axis=0) + reach
    return [o for o in obstacles
            if (o.array.min(axis=0) <= hi).all() and (o.array.max(axis=0) >= lo).all()]


class TangentGraph:
    """Nodes: the terminals (0 the start, 1 the goal of one path), then tangent points on
    circles."""

    def __init__(self, space: FreeSpace, terminals: np.ndarray) -> None:
        self.space = space
        self.centres, self.radii = space.circles()
        self.terminals = np.asarray(terminals, dtype=float).reshape(-1, 2)
        count = len(self.terminals)
        self.points: list[np.ndarray] = list(self.terminals)
        self.circle_of: list[int] = [-1] * count
        self.angle_of: list[float] = [0.0] * count
        self.edges: dict[int, list[tuple[int, float]]] = {}
        self.sweeps: dict[tuple[int, int], float] = {}  # arcs: signed angle from u to v
        self._segments()
        self._arcs()

    # ---- building -------------------------------------------------------------------------

    def _node(self, circle: int, angle: float) -> int:
        c, r = self.centres[circle], self.radii[circle]
        self.points.append(c + r * np.array([math.cos(angle), math.sin(angle)]))
        self.circle_of.append(circle)
        self.angle_of.append(angle)
        return len(self.points) - 1

    def _link(self, i: int, j: int, length: float) -> None:
        self.edges.setdefault(i, []).append((j, length))
        self.edges.setdefault(j, []).append((i, length))

    def _segments(self) -> None:
        """Every candidate tangent segment, checked at once; the free ones become edges.
        An end is a terminal k (encoded as circle -1 - k) or a tangent point (circle, angle)."""
        count = len(self.terminals)
        i, j = np.triu_indices(count, 1)
        ends: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = [
            (-1 - i, np.zeros(len(i)), -1 - j, np.zeros(len(j)))]
        for node, p in enumerate(self.terminals):
            circle, angle = _point_tangents(p, self.centres, self.radii)
            ends.append((np.full(len(circle), -1 - node), np.zeros(len(circle)), circle, angle))
        ends.append(_circle_tangents(self.centres, self.radii))
        ca, aa, cb, ab = (np.concatenate(column) for column in zip(*ends))
        pa, pb = self._ends(ca, aa), self._ends(cb, ab)
        free = np.flatnonzero(self.space.points_free(pa) & self.space.points_free(pb))
        free = free[self.space.segments_free(pa[free], pb[free])]
        lengths = np.linalg.norm(pb - pa, axis=1)
        for k in free:
            self._link(self._as_node(int(ca[k]), float(aa[k])),
                       self._as_node(int(cb[k]), float(ab[k])), float(lengths[k]))

    def _ends(self, circle: np.ndarray, angle: np.ndarray) -> np.ndarray:
        on = np.flatnonzero(circle >= 0)
        points = np.empty((len(circle), 2))
        points[on] = self.centres[circle[on]] + self.radii[circle[on], None] * np.column_stack(
            [np.cos(angle[on]), np.sin(angle[on])])
        off = np.flatnonzero(circle < 0)
        points[off] = self.terminals[-1 - circle[off]]
        return points

    def _as_node(self, circle: int, angle: float) -> int:
        return -1 - circle if circle < 0 else self._node(circle, angle)

    def _arcs(self) -> None:
        """Neighbouring tangent points on each circle, joined by the arc between them
        where every sample of it is free (all samples checked in one call)."""
        by_circle: dict[int, list[int]] = {}
        for node, circle in enumerate(self.circle_of):
            if circle >= 0:
                by_circle.setdefault(circle, []).append(node)
        arcs, rings = [], []
        for circle, nodes in by_circle.items():
            nodes.sort(key=lambda n: self.angle_of[n] % (2 * math.pi))
            c, r = self.centres[circle], self.radii[circle]
            for k, u in enumerate(nodes):
                v = nodes[(k + 1) % len(nodes)]
                if u == v:
                    continue
                a0 = self.angle_of[u] % (2 * math.pi)
                sweep = (self.angle_of[v] - a0) % (2 * math.pi)
                samples = a0 + np.linspace(0.0, sweep, max(2, int(math.ceil(sweep / ARC_STEP)) + 1))
                rings.append(c + r * np.column_stack([np.cos(samples), np.sin(samples)]))
                arcs.append((u, v, r * sweep, sweep))
        if not arcs:
            return
        free = self.space.points_free(np.concatenate(rings))
        starts = np.cumsum([0] + [len(ring) for ring in rings[:-1]])
        for (u, v, length, sweep), ok in zip(arcs, np.logical_and.reduceat(free, starts)):
            if ok:
                self._link(u, v, length)
                self.sweeps[(u, v)], self.sweeps[(v, u)] = sweep, -sweep

    # ---- searching ------------------------------------------------------------------------

    def shortest(self) -> DiscPath | None:
        """The shortest path from terminal 0 to terminal 1."""
        best, previous, done = self._dijkstra(0, 1)
        if 1 not in done:
            return None
        chain = [1]
        while chain[-1] != 0:
            chain.append(previous[chain[-1]])
        return DiscPath(best[1], self._polyline(chain[::-1]))

    def distances(self, source: int) -> dict[int, float]:
        """The shortest distance from node `source` to every node it reaches."""
        best, _, done = self._dijkstra(source, None)
        return {v: best[v] for v in done}

    def _dijkstra(self, source: int, target: int | None
                  ) -> tuple[dict[int, float], dict[int, int], set[int]]:
        best = {source: 0.0}
        previous: dict[int, int] = {}
        queue = [(0.0, source)]
        done: set[int] = set()
        while queue:
            d, u = heapq.heappop(queue)
            if u in done:
                continue
            done.add(u)
            if u == target:
                break
            for v, w in self.edges.get(u, ()):
                if d + w < best.get(v, math.inf):
                    best[v], previous[v] = d + w, u
                    heapq.heappush(queue, (d + w, v))
        return best, previous, done

    def _polyline(self, chain: list[int]) -> np.ndarray:
        """The path's points, each arc drawn outside its circle (`outside_arc`)."""
        out = [self.points[chain[0]]]
        for u, v in zip(chain, chain[1:]):
            if (u, v) in self.sweeps:
                circle = self.circle_of[u]
                out.extend(outside_arc(self.centres[circle], self.radii[circle],
                                       self.angle_of[u], self.sweeps[(u, v)]))
            out.append(self.points[v])
        return np.array(out)


def outside_arc(centre: np.ndarray, radius: float, start: float, sweep: float) -> np.ndarray:
    """The inner vertices of the polyline circumscribing an arc: its chords are tangent to
    the circle, so the polyline keeps `radius` from the centre everywhere (an inscribed
    one cuts inside), and stands at most ARC_EXCESS beyond the circle."""
    turn = 2.0 * math.acos(radius / (radius + ARC_EXCESS)) if radius > 0 else math.pi
    count = max(1, int(math.ceil(abs(sweep) / turn)))
    step = sweep / count
    angles = start + step * (np.arange(count) + 0.5)
    reach = radius / math.cos(0.5 * step)
    return centre + reach * np.column_stack([np.cos(angles), np.sin(angles)])


# ---- tangents --------------------------------------------------------------------------------


def _point_tangents(p: np.ndarray, centres: np.ndarray, radii: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Circle indices and angles of the tangent points of both tangents from p to every
    circle it is outside of."""
    rel = p - centres
    d = np.linalg.norm(rel, axis=1)
    outside = np.flatnonzero(d > radii)
    base = np.arctan2(rel[outside, 1], rel[outside, 0])
    half = np.arccos(radii[outside] / d[outside])
    return np.repeat(outside, 2), np.column_stack([base + half, base - half]).reshape(-1)


def _circle_tangents(centres: np.ndarray, radii: np.ndarray):
    """(circle i, angle on i, circle j, angle on j) of the up to four common tangents of
    every pair of circles i < j: the outer ones touch both at the same angle (parallel
    radii), the inner ones at opposite angles."""
    i, j = np.triu_indices(len(centres), 1)
    rel = centres[j] - centres[i]
    d = np.linalg.norm(rel, axis=1)
    theta = np.arctan2(rel[:, 1], rel[:, 0])
    ri, rj = radii[i], radii[j]
    out = []
    outer = np.flatnonzero(d > np.abs(ri - rj) + 1e-12)
    beta = np.arccos((ri - rj)[outer] / d[outer])
    for sign in (1.0, -1.0):
        angle = theta[outer] + sign * beta
        out.append((i[outer], angle, j[outer], angle))
    inner = np.flatnonzero(d > ri + rj + 1e-12)
    beta = np.arccos((ri + rj)[inner] / d[inner])
    for sign in (1.0, -1.0):
        angle = theta[inner] + sign * beta
        out.append((i[inner], angle, j[inner], angle + math.pi))
    return tuple(np.concatenate(column) for column in zip(*out))


def _ccw(ring: np.ndarray) -> np.ndarray:
    x, y = ring[:, 0], ring[:, 1]
    area = np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))
    return ring if area >= 0 else ring[::-1]


def _convex_corners(outline: np.ndarray) -> np.ndarray:
    """Vertices (K, 2) of an obstacle's outline where it turns outward."""
    ring = _ccw(outline)
    return ring[_turns(ring) > 0]


def _turns(ring: np.ndarray) -> np.ndarray:
    before = ring - np.roll(ring, 1, axis=0)
    after = np.roll(ring, -1, axis=0) - ring
    return before[:, 0] * after[:, 1] - before[:, 1] * after[:, 0]


def _reflex_corners(boundary: np.ndarray) -> np.ndarray:
    """Vertices (K, 2) of the counter-clockwise boundary where it turns clockwise: the
    corners that reach into the free space."""
    return boundary[_turns(boundary) < 0]


def traversal_bound(problem) -> tuple[float, float]:
    """(length, seconds): the shortest path of one disc of radius r + δ from the task's
    start to its goal, and the time it takes at v_max. No robot of the team, which must
    keep r + δ too, can arrive sooner. (inf, inf) when no path exists."""
    path = shortest_disc_path(problem.workspace, problem.obstacles, problem.task.start,
                              problem.task.goal, problem.team.clearance)
    length = math.inf if path is None else path.length
    return length, length / problem.params.limits.v_max


def rest_to_rest_time(length: float, v_max: float, a_max: float) -> float:
    """The least time one disc needs from rest to rest over `length` metres under v_max
    and a_max: L/v_max + v_max/a_max when it reaches v_max (L >= v_max²/a_max), else the
    triangular profile's 2·sqrt(L/a_max)."""
    if not math.isfinite(length):
        return math.inf
    if length >= v_max * v_max / a_max:
        return length / v_max + v_max / a_max
    return 2.0 * math.sqrt(length / a_max)
