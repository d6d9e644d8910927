"""Vectorized geometry of a workspace and its obstacles.

`World` answers the questions every stage asks (how far is each of these points from
the nearest obstacle or the boundary, how close does each of these segments come, where
do these lines first hit something) as numpy operations over many points at once. The
obstacles (any simple polygons, with holes) are split into convex parts
(`eflux_core.numerics.convex`) indexed by a shapely STRtree: each query looks only at the
parts the tree says are near, so maps with many thousands of edges stay fast.

Signed clearances are positive in free space and negative inside an obstacle or outside
the workspace. `owner` indices name the nearest convex part (`World.owner_id` gives its
obstacle's id); the boundary is index `World.boundary_index`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cached_property, lru_cache

import numpy as np

from eflux_core.model.problem import Obstacle, Workspace
from eflux_core.numerics.convex import MAX_PART_VERTICES, convex_parts, obstacle_polygon

BOUNDARY = "boundary"

#: metres by which a clearance or separation may fall short of its requirement by
#: rounding alone (robots placed exactly 2(r+δ) apart): the loader and the validator agree
GEOMETRIC_TOLERANCE = 1e-9

#: samples along a segment that enters an obstacle, to measure how deep it goes
PENETRATION_SAMPLES = 33
#: (line, part) pairs evaluated at once by the ray queries (bounds their memory)
HIT_CHUNK = 200_000


# ---- predicates used when loading scenarios ------------------------------------------------


def polygon_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why `points` is not a simple polygon with area, or None."""
    from shapely import validation
    from shapely.geometry import LinearRing, Polygon

    xy = np.asarray(points, dtype=float)
    if len(np.unique(xy, axis=0)) < 3:
        return "has fewer than 3 distinct vertices"
    if not LinearRing(xy).is_simple:
        return "its edges cross each other (" + validation.explain_validity(Polygon(xy)) + ")"
    if Polygon(xy).area <= 1e-12:
        return "has no area (all vertices on one line)"
    return None


def holes_problem(outline: Sequence[Sequence[float]], holes: Sequence) -> str | None:
    """Why `holes` are not valid holes of the simple polygon `outline`, or None."""
    if not holes:
        return None
    from shapely import validation
    from shapely.geometry import Polygon

    polygon = Polygon(outline, [list(h) for h in holes])
    return None if polygon.is_valid else validation.explain_validity(polygon)


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    from shapely.geometry import Polygon

    return Polygon(a).intersection(Polygon(b)).area > 1e-12


def point_in_polygon(point: Sequence[float], polygon: np.ndarray) -> bool:
    return bool(inside_polygon(np.asarray([point], dtype=float), np.asarray(polygon))[0])


def clearance_and_owner(points: np.ndarray, workspace: Workspace,
                        obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, list[str]]:
    world = World(workspace, tuple(obstacles))
    clearance, owner = world.clearance(points)
    return clearance, [world.owner_id(k) for k in owner]


# ---- elementary vectorized pieces -----------------------------------------------------------


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def rings(centre: np.ndarray, step: float, reach: float, directions: int) -> np.ndarray:
    """Points round `centre` (2,): rings every `step` out to `reach`, nearest first, each
    of `directions` points from angle 0 anticlockwise: (rings, directions, 2)."""
    radii = np.arange(1, int(reach / step + 1e-9) + 1) * step
    angles = np.linspace(0.0, 2 * math.pi, directions, endpoint=False)
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    return np.asarray(centre, dtype=float) + radii[:, None, None] * ring[None]


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points p (P, 2) to segments a-b (E, 2): shape (P, E)."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    ap = p[:, None, :] - a[None, :, :]
    f = np.clip(np.einsum("pej,ej->pe", ap, ab) / denom, 0.0, 1.0)
    d = ap - f[..., None] * ab
    return np.sqrt(np.einsum("pej,pej->pe", d, d))


def closest_on_segments(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For points p (P, 2): the closest point on any of the segments a-b (E, 2) and its distance."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    ap = p[:, None, :] - a[None, :, :]
    f = np.clip(np.einsum("pej,ej->pe", ap, ab) / denom, 0.0, 1.0)
    d = np.linalg.norm(ap - f[..., None] * ab, axis=-1)
    k = np.argmin(d, axis=1)
    rows = np.arange(len(p))
    return a[k] + f[rows, k, None] * ab[k], d[rows, k]


def segment_segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance (S, E) between segments a[s]-b[s] (S, 2) and c[e]-d[e] (E, 2); 0 where they cross."""
    dist = np.minimum(
        np.minimum(point_segment_distance(a, c, d), point_segment_distance(b, c, d)),
        np.minimum(point_segment_distance(c, a, b).T, point_segment_distance(d, a, b).T))
    return np.where(segments_cross(a, b, c, d), 0.0, dist)


def segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Whether segment a[s]-b[s] (S) touches or crosses segment c[e]-d[e] (E): (S, E)."""
    r = (b - a)[:, None, :]
    s = (d - c)[None, :, :]
    qp = c[None, :, :] - a[:, None, :]
    denom = _cross2(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross2(qp, s) / denom
        u = _cross2(qp, r) / denom
    return (np.abs(denom) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)


def inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule for a simple polygon (V, 2); points (P, 2) -> (P,) bool."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    px, py = points[:, None, 0], points[:, None, 1]
    straddles = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(straddles & (px < x_cross), axis=1) % 2) == 1


class Parts:
    """The convex parts of a set of obstacles, packed into fixed-width arrays (a part with
    fewer than MAX_PART_VERTICES edges repeats its first edge), with an STRtree over them.
    Built once per obstacle set (`parts_of`)."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        from shapely import STRtree, polygons

        pieces, owner = [], []
        for k, obstacle in enumerate(obstacles):
            for part in convex_parts(obstacle):
                pieces.append(part)
                owner.append(k)
        width = MAX_PART_VERTICES
        self.count = len(pieces)
        self.obstacle = np.asarray(owner, dtype=int)
        a = np.empty((self.count, width, 2))
        b = np.empty((self.count, width, 2))
        for k, part in enumerate(pieces):
            n = len(part)
            a[k, :n], a[k, n:] = part, part[0]
            b[k, :n - 1], b[k, n - 1:] = part[1:], part[0]
            b[k, n:] = part[1]
        self.a, self.b = a, b
        edge = b - a
        normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)  # outward for CCW parts
        self.normal = normal / np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-18)
        self.offset = np.einsum("kvj,kvj->kv", self.normal, a)
        # the padding repeats the first vertex: a valid ring with repeated points
        self.tree = STRtree(polygons(a) if self.count else [])

    # -- pairwise kernels: row i of the inputs against part k[i]

    def side(self, p: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Largest signed distance (n,) of points to the supporting lines of their parts'
        edges: negative exactly inside, minus the depth."""
        return (np.einsum("nvj,nj->nv", self.normal[k], p) - self.offset[k]).max(axis=1)

    def signed_distance(self, p: np.ndarray, k: np.ndarray) -> np.ndarray:
        d = _edge_distance(p[:, None, :], self.a[k], self.b[k]).min(axis=1)
        side = self.side(p, k)
        return np.where(side < 0, side, d)

    def closest(self, p: np.ndarray, k: np.ndarray) -> np.ndarray:
        a, ab = self.a[k], self.b[k] - self.a[k]
        f = _edge_fraction(p[:, None, :], a, ab)
        foot = a + f[..., None] * ab
        nearest = np.argmin(np.einsum("nvj,nvj->nv", foot - p[:, None], foot - p[:, None]), axis=1)
        return foot[np.arange(len(p)), nearest]

    def segment_distance(self, a: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Distance (n,) from segments a-b to their parts' boundaries (0 where they meet)."""
        c, d = self.a[k], self.b[k]
        a3, b3 = a[:, None, :], b[:, None, :]
        dist = np.minimum(np.minimum(_edge_distance(a3, c, d), _edge_distance(b3, c, d)),
                          np.minimum(_edge_distance(c, a3, b3), _edge_distance(d, a3, b3)))
        dist = np.where(_crossing(a3, b3, c, d), 0.0, dist)
        return dist.min(axis=1)


@lru_cache(maxsize=16)
def parts_of(obstacles: tuple[Obstacle, ...]) -> Parts:
    return Parts(obstacles)


class Edges:
    """Every edge of the obstacles' outlines and holes and of the boundary ∂X, as arrays
    with an STRtree over them: the first hits of rays and the nearest edges of a robot.
    (The convex parts' inner diagonals are not edges of anything a robot can meet.)"""

    def __init__(self, obstacles: Sequence[Obstacle], workspace: Workspace) -> None:
        from shapely import STRtree, linestrings

        rings = [o.array for o in obstacles] + [np.asarray(h, dtype=float)
                                                 for o in obstacles for h in o.holes]
        rings.append(workspace.array)
        self.a = np.concatenate(rings)
        self.b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
        self.rows = np.column_stack([self.a, self.b])
        self.ax, self.ay = self.a[:, 0].copy(), self.a[:, 1].copy()
        self.ex, self.ey = self.b[:, 0] - self.a[:, 0], self.b[:, 1] - self.a[:, 1]
        self.tree = STRtree(linestrings(np.stack([self.a, self.b], axis=1)))

    def __len__(self) -> int:
        return len(self.a)

    def hits(self, p: np.ndarray, u: np.ndarray, max_range: float,
             forward: np.ndarray, backward: np.ndarray) -> None:
        """Lower `forward`/`backward` (n,) in place to the first hits of the lines
        p + t u (t in units of |u|) within max_range."""
        from shapely import linestrings

        if not len(p):
            return
        reach = u * (float(max_range) / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12))
        rows, k = self.tree.query(linestrings(np.stack([p - reach, p + reach], axis=1)))
        px, py, ux, uy = p[:, 0].copy(), p[:, 1].copy(), u[:, 0].copy(), u[:, 1].copy()
        for chunk in range(0, len(rows), HIT_CHUNK):
            r, e = rows[chunk:chunk + HIT_CHUNK], k[chunk:chunk + HIT_CHUNK]
            # components as flat arrays: the gathers dominate, and these are the cheapest
            rx, ry = self.ax[e] - px[r], self.ay[e] - py[r]
            ex, ey, vx, vy = self.ex[e], self.ey[e], ux[r], uy[r]
            denom = vx * ey - vy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (rx * ey - ry * ex) / denom
                f = (rx * vy - ry * vx) / denom
            valid = (np.abs(denom) > 1e-12) & (f >= 0) & (f <= 1)
            _lower(forward, r, np.where(valid & (t >= 0), t, np.inf))
            _lower(backward, r, np.where(valid & (t <= 0), -t, np.inf))

    def nearest(self, position: np.ndarray, k: int, far: float, radius: float = 1.0) -> np.ndarray:
        """The k edges nearest to `position` as rows [ax, ay, bx, by], nearest first;
        missing rows at `far`. Exact: the search box grows until it holds k edges no
        farther than its half-width (an edge outside the box is farther than that)."""
        from shapely import box

        x, y = float(position[0]), float(position[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return np.full((k, 4), float(far))
        while True:
            found = self.tree.query(box(x - radius, y - radius, x + radius, y + radius))
            if len(found) >= k or len(found) == len(self.a):
                d = _edge_distance(np.asarray(position, dtype=float), self.a[found], self.b[found])
                order = np.argsort(d, kind="stable")[:k]
                if len(found) == len(self.a) or d[order[-1]] <= radius:
                    out = np.full((k, 4), float(far))
                    out[:len(order)] = self.rows[found[order]]
                    return out
            radius *= 2.0


@lru_cache(maxsize=16)
def edges_of(obstacles: tuple[Obstacle, ...], workspace: Workspace) -> Edges:
    return Edges(obstacles, workspace)


class World:
    """Obstacles and boundary of one problem, for vectorized clearance queries.

    Queries run against the obstacles' convex parts through an STRtree, so their cost
    grows with the parts near each query, not with all of them. Owner indices name parts
    (`owner_id` gives the obstacle's id, `owner_obstacle` its index); the boundary is
    `boundary_index`. Clearances are exact; `reach` arguments are accepted for callers
    that only need exactness below it."""

    def __init__(self, workspace: Workspace, obstacles: Sequence[Obstacle]) -> None:
        self.workspace = workspace
        self.obstacles = tuple(obstacles)
        self.parts = parts_of(self.obstacles)
        self.edges = edges_of(self.obstacles, workspace)
        self.boundary = workspace.array
        self.boundary_a = self.boundary
        self.boundary_b = np.roll(self.boundary, -1, axis=0)

    @property
    def boundary_index(self) -> int:
        return self.parts.count

    @property
    def edge_count(self) -> int:
        """Edges of the obstacles' outlines and holes and of the boundary."""
        return len(self.edges)

    def owner_id(self, index: int) -> str:
        if index >= self.parts.count:
            return BOUNDARY
        return self.obstacles[self.parts.obstacle[index]].id

    def owner_obstacle(self, owners: np.ndarray) -> np.ndarray:
        """Obstacle index of each owner (len(obstacles) for the boundary)."""
        owners = np.asarray(owners, dtype=int)
        out = np.full(owners.shape, len(self.obstacles))
        part = owners < self.parts.count
        out[part] = self.parts.obstacle[owners[part]]
        return out

    @cached_property
    def obstacle_ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.obstacles)

    # ---- points -------------------------------------------------------------------------

    def obstacle_clearance(self, points: np.ndarray, reach: float = np.inf
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (P,) to the nearest obstacle (inside overlapping obstacles,
        minus the deepest penetration) and its part; `reach` (owner: the boundary) where
        no obstacle is that close, so inf without obstacles."""
        from shapely import points as to_points

        p = np.asarray(points, dtype=float).reshape(-1, 2)
        value = np.full(len(p), float(reach))
        owner = np.full(len(p), self.boundary_index)
        if not self.parts.count or not len(p):
            return value, owner
        geoms = to_points(p)
        rows, k = self.parts.tree.query_nearest(geoms, max_distance=_finite(reach),
                                                all_matches=False)
        value[rows], owner[rows] = self.parts.signed_distance(p[rows], k), k
        inside = rows[value[rows] <= 0]
        if inside.size:
            sub, k = self.parts.tree.query(geoms[inside], predicate="intersects")
            rows = inside[sub]
            _take_min(value, owner, rows, self.parts.signed_distance(p[rows], k), k)
        return value, owner

    def near(self, points: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every (point row, part, signed distance) with the part within `reach` of the point."""
        from shapely import points as to_points

        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if not self.parts.count or not len(p):
            empty = np.zeros(0, dtype=int)
            return empty, empty, np.zeros(0)
        rows, k = self.parts.tree.query(to_points(p), predicate="dwithin", distance=reach)
        return rows, k, self.parts.signed_distance(p[rows], k)

    def nearest_owners(self, points: np.ndarray, m: int, reach: float
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The m nearest owners (P, m) of each point among the parts within `reach` and
        the boundary, with their signed distances (P, m), nearest first; missing slots
        are the boundary at an infinite distance."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        rows, parts, distance = self.near(p, reach)
        rows = np.append(rows, np.arange(len(p)))
        parts = np.append(parts, np.full(len(p), self.boundary_index))
        distance = np.append(distance, self.boundary_distances(p))
        order = np.lexsort((distance, rows))
        rows, parts, distance = rows[order], parts[order], distance[order]
        rank = np.arange(len(rows)) - np.searchsorted(rows, rows)
        keep = rank < m
        owners = np.full((len(p), m), self.boundary_index)
        gaps = np.full((len(p), m), np.inf)
        owners[rows[keep], rank[keep]] = parts[keep]
        gaps[rows[keep], rank[keep]] = distance[keep]
        return owners, gaps

    def owner_distances(self, points: np.ndarray, owners: np.ndarray) -> np.ndarray:
        """Signed distance (P,) of each point to the given owner (part or boundary)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        owners = np.asarray(owners, dtype=int).reshape(-1)
        out = self.boundary_distances(p)
        part = owners < self.parts.count
        if part.any():
            out[part] = self.parts.signed_distance(p[part], owners[part])
        return out

    def boundary_distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (P,) to the boundary ∂X (negative outside the workspace)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        d = point_segment_distance(p, self.boundary_a, self.boundary_b).min(axis=1)
        return np.where(inside_polygon(p, self.boundary), d, -d)

    def clearance(self, points: np.ndarray, reach: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Signed clearance (P,) to the nearest obstacle or the boundary, and the owner
        index of what is nearest. Exact below `reach`; where nothing is that close, at
        least `reach` (the search stops there, which keeps queries in open space cheap)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        value, owner = self.obstacle_clearance(p, reach)
        boundary = self.boundary_distances(p)
        closer = ~(value <= boundary)
        return np.where(closer, boundary, value), np.where(closer, self.boundary_index, owner)

    def closest_points(self, points: np.ndarray, owners: np.ndarray) -> np.ndarray:
        """The closest point (P, 2) on the given owner (part or boundary) of each point."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        owners = np.asarray(owners, dtype=int).reshape(-1)
        out = np.empty_like(p)
        on_boundary = owners >= self.parts.count
        if on_boundary.any():
            out[on_boundary] = closest_on_segments(p[on_boundary], self.boundary_a, self.boundary_b)[0]
        if (~on_boundary).any():
            out[~on_boundary] = self.parts.closest(p[~on_boundary], owners[~on_boundary])
        return out

    # ---- segments -----------------------------------------------------------------------

    def segment_clearance(self, a: np.ndarray, b: np.ndarray, reach: float = np.inf
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Smallest signed clearance (S,) along each segment a[s]-b[s] to obstacles and the
        boundary, and the owner index: exact while the segment stays outside (below
        `reach`; at least `reach` beyond); for a segment that enters an obstacle, minus
        its deepest penetration (sampled)."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        value = np.minimum(self._segment_boundary_clearance(a, b), reach)
        owner = np.full(len(a), self.boundary_index)
        if self.parts.count and len(a):
            self._segment_obstacles(a, b, value, owner, reach)
        return value, owner

    def sees(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(S,) whether nothing solid lies on each straight segment a[s]-b[s]."""
        value, _ = self.segment_clearance(a, b, reach=0.01)
        return value > 0.0

    def _segment_obstacles(self, a: np.ndarray, b: np.ndarray, value: np.ndarray,
                           owner: np.ndarray, reach: float) -> None:
        from shapely import linestrings

        lines = linestrings(np.stack([a, b], axis=1))
        rows, k = self.parts.tree.query_nearest(lines, max_distance=_finite(reach),
                                                all_matches=False)
        d = self.parts.segment_distance(a[rows], b[rows], k)
        d = np.where(self.parts.side(a[rows], k) < 0, 0.0, d)
        _take_min(value, owner, rows, d, k)
        entering = rows[d <= 0]
        if not entering.size:
            return
        sub, k = self.parts.tree.query(lines[entering], predicate="intersects")
        rows = entering[sub]
        tau = np.linspace(0.0, 1.0, PENETRATION_SAMPLES)
        pts = a[rows, None, :] + tau[None, :, None] * (b - a)[rows, None, :]       # (n, T, 2)
        side = self.parts.side(pts.reshape(-1, 2), np.repeat(k, len(tau)))
        depth = np.maximum(-side.reshape(len(rows), len(tau)).min(axis=1), 0.0)
        _take_min(value, owner, rows, -depth, k)

    def _segment_boundary_clearance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = segment_segment_distance(a, b, self.boundary_a, self.boundary_b).min(axis=1)
        outside = ~(inside_polygon(a, self.boundary) & inside_polygon(b, self.boundary))
        crossing = d <= 0
        worst_end = np.minimum(self.boundary_distances(a), self.boundary_distances(b))
        return np.where(outside | crossing, np.minimum(worst_end, 0.0), d)

    # ---- rays ---------------------------------------------------------------------------

    def line_hits(self, points: np.ndarray, directions: np.ndarray, max_range: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """For each point (M, 2) and each line direction (L, 2) through it: the first-hit
        distance forward and backward (M, L), capped at max_range."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        u = np.asarray(directions, dtype=float).reshape(-1, 2)
        forward, backward = self.ray_pairs(np.repeat(p, len(u), axis=0), np.tile(u, (len(p), 1)),
                                           max_range)
        return forward.reshape(len(p), len(u)), backward.reshape(len(p), len(u))

    def ray_pairs(self, points: np.ndarray, directions: np.ndarray, max_range: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Like `line_hits`, but each point (P, 2) has its own line direction (P, 2):
        first-hit distance forward and backward (P,), capped at max_range."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        u = np.asarray(directions, dtype=float).reshape(-1, 2)
        forward, backward = np.full(len(p), float(max_range)), np.full(len(p), float(max_range))
        self.edges.hits(p, u, max_range, forward, backward)
        return forward, backward

    # ---- shapely views ------------------------------------------------------------------

    @cached_property
    def free_space(self):
        """Workspace minus obstacles, as a shapely geometry (not inflated)."""
        from shapely.geometry import Polygon

        region = Polygon(self.boundary)
        if self.obstacles:
            region = region.difference(obstacles_union(self.obstacles))
        return region


def obstacles_union(obstacles: Sequence[Obstacle]):
    """The union of the obstacles (holes kept) as one shapely geometry."""
    from shapely import union_all

    return union_all([obstacle_polygon(o) for o in obstacles])


def grown_union(obstacles: Sequence[Obstacle], distance: float, quad_segs: int = 8):
    """The union of the obstacles grown by `distance` (their Minkowski sum with a disc),
    as one shapely geometry: the union of their convex parts, each grown. The same set as
    `obstacles_union(obstacles).buffer(distance)`, but GEOS grows a convex piece in linear
    time, where the buffer of one wiggly outline of 5,000 vertices took 38 s and GBs."""
    from shapely import buffer, polygons, union_all

    parts = parts_of(tuple(obstacles))
    if not parts.count:
        return union_all([])
    return union_all(buffer(polygons(parts.a), distance, quad_segs=quad_segs))


def _take_min(value: np.ndarray, owner: np.ndarray, rows: np.ndarray, candidate: np.ndarray,
              who: np.ndarray) -> None:
    """value[rows] = min(value[rows], candidate), owner following, for repeated rows too."""
    if not len(rows):
        return
    order = np.lexsort((candidate, rows))
    rows, candidate, who = rows[order], candidate[order], who[order]
    first = np.ones(len(rows), dtype=bool)
    first[1:] = rows[1:] != rows[:-1]
    rows, candidate, who = rows[first], candidate[first], who[first]
    better = candidate < value[rows]
    value[rows[better]] = candidate[better]
    owner[rows[better]] = who[better]


def _finite(reach: float) -> float | None:
    return float(reach) if math.isfinite(reach) else None


def _lower(out: np.ndarray, rows: np.ndarray, values: np.ndarray) -> None:
    """out[rows] = min(out[rows], values) for rows sorted ascending (repeats allowed)."""
    if not len(rows):
        return
    starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
    target = rows[starts]
    out[target] = np.minimum(out[target], np.minimum.reduceat(values, starts))


def _edge_fraction(p: np.ndarray, a: np.ndarray, ab: np.ndarray) -> np.ndarray:
    denom = np.maximum(np.einsum("...j,...j->...", ab, ab), 1e-18)
    return np.clip(np.einsum("...j,...j->...", p - a, ab) / denom, 0.0, 1.0)


def _edge_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p to segments a-b, broadcast elementwise over (..., 2)."""
    ab = b - a
    gap = (p - a) - _edge_fraction(p, a, ab)[..., None] * ab
    return np.sqrt(np.einsum("...j,...j->...", gap, gap))


def _crossing(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Whether segments a-b and c-d touch or cross, broadcast elementwise."""
    r, s, qp = b - a, d - c, c - a
    denom = _cross2(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross2(qp, s) / denom
        u = _cross2(qp, r) / denom
    return (np.abs(denom) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
