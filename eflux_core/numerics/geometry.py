"""Vectorized geometry of a workspace and its convex obstacles.

`World` answers the questions every stage asks (how far is each of these points from
the nearest obstacle or the boundary, how close does each of these segments come, where
do these lines first hit something) as numpy operations over many points at once. Each
obstacle is culled by its bounding circle: a query with a finite `reach` is exact where
the answer is below `reach` and a lower bound elsewhere, which keeps dense maps fast.

Signed clearances are positive in free space and negative inside an obstacle or outside
the workspace. `owner` indices name the nearest obstacle; the boundary is index
`len(obstacles)` (`World.boundary_index`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np

from eflux_core.model.problem import Obstacle, Workspace

BOUNDARY = "boundary"

#: metres by which a clearance or separation may fall short of its requirement by
#: rounding alone (robots placed exactly 2(r+δ) apart): the loader and the validator agree
GEOMETRIC_TOLERANCE = 1e-9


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


def convexity_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why the simple polygon `points` is not convex, or None (collinear vertices allowed)."""
    xy = np.asarray(points, dtype=float)
    e = np.roll(xy, -1, axis=0) - xy
    cross = _cross2(e, np.roll(e, -1, axis=0))
    scale = max(float(np.abs(cross).max()), 1e-12)
    if (cross > 1e-9 * scale).any() and (cross < -1e-9 * scale).any():
        k = int(np.argmax(cross * np.sign(cross.sum()) < -1e-9 * scale))
        vertex = xy[(k + 1) % len(xy)]
        return f"is not convex (it turns the other way at vertex [{vertex[0]:g}, {vertex[1]:g}])"
    return None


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


class ConvexPolygon:
    """One convex obstacle's edges, outward normals and bounding circle."""

    def __init__(self, vertices: np.ndarray) -> None:
        self.a = np.asarray(vertices, dtype=float)
        self.b = np.roll(self.a, -1, axis=0)
        edge = self.b - self.a
        normal = np.column_stack([edge[:, 1], -edge[:, 0]])  # outward for CCW vertices
        self.normal = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-18)
        self.offset = np.einsum("ij,ij->i", self.normal, self.a)
        self.center = self.a.mean(axis=0)
        self.radius = float(np.linalg.norm(self.a - self.center, axis=1).max())

    def side(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (P, V) of points to each edge's supporting line (positive outside)."""
        return p @ self.normal.T - self.offset

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        d = point_segment_distance(p, self.a, self.b).min(axis=1)
        inside = self.side(p).max(axis=1) < 0
        return np.where(inside, -d, d)

    def segment_signed_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Smallest signed distance along each segment a[s]-b[s]: exact when the segment
        stays outside; for a segment that enters, minus its deepest penetration (sampled)."""
        d = segment_segment_distance(a, b, self.a, self.b).min(axis=1)
        entering = (d <= 0) | (self.side(a).max(axis=1) < 0)
        if entering.any():
            tau = np.linspace(0.0, 1.0, 33)
            pa, pb = a[entering], b[entering]
            pts = pa[:, None, :] + tau[None, :, None] * (pb - pa)[:, None, :]
            depth = -self.side(pts.reshape(-1, 2)).max(axis=1).reshape(len(pa), len(tau))
            d = d.copy()
            d[entering] = -np.maximum(depth.max(axis=1), 0.0)
        return d


class World:
    """Obstacles and boundary of one problem, for vectorized clearance queries."""

    def __init__(self, workspace: Workspace, obstacles: Sequence[Obstacle]) -> None:
        self.workspace = workspace
        self.obstacles = tuple(obstacles)
        self.polygons = [ConvexPolygon(o.array) for o in self.obstacles]
        self.centers = np.array([p.center for p in self.polygons]).reshape(-1, 2)
        self.radii = np.array([p.radius for p in self.polygons])
        self.boundary = workspace.array
        self.boundary_a = self.boundary
        self.boundary_b = np.roll(self.boundary, -1, axis=0)

    @property
    def boundary_index(self) -> int:
        return len(self.obstacles)

    def owner_id(self, index: int) -> str:
        return BOUNDARY if index >= len(self.obstacles) else self.obstacles[index].id

    @cached_property
    def obstacle_ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.obstacles)

    # ---- points -------------------------------------------------------------------------

    def _center_bound(self, p: np.ndarray) -> np.ndarray:
        """Lower bound (P, O) of the distance from each point to each obstacle."""
        return np.linalg.norm(p[:, None, :] - self.centers[None], axis=-1) - self.radii

    def obstacle_distances(self, points: np.ndarray, reach: float = np.inf) -> np.ndarray:
        """Signed distance (P, O) from each point to each obstacle: exact below `reach`."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        out = self._center_bound(p)
        for k, polygon in enumerate(self.polygons):
            rows = np.flatnonzero(out[:, k] < reach)
            if rows.size:
                out[rows, k] = polygon.signed_distance(p[rows])
        return out

    def boundary_distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (P,) to the boundary ∂X (negative outside the workspace)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        d = point_segment_distance(p, self.boundary_a, self.boundary_b).min(axis=1)
        return np.where(inside_polygon(p, self.boundary), d, -d)

    def clearance(self, points: np.ndarray, reach: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Signed clearance (P,) to the nearest obstacle or the boundary, and the owner
        index of what is nearest. Exact where the clearance is below `reach`."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        table = np.column_stack([self.obstacle_distances(p, reach), self.boundary_distances(p)])
        owner = np.argmin(table, axis=1)
        return table[np.arange(len(p)), owner], owner

    def closest_points(self, points: np.ndarray, owners: np.ndarray) -> np.ndarray:
        """The closest point (P, 2) on the given owner (obstacle index or boundary) of each point."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.empty_like(p)
        for owner in np.unique(owners):
            rows = np.flatnonzero(owners == owner)
            if owner >= len(self.polygons):
                a, b = self.boundary_a, self.boundary_b
            else:
                a, b = self.polygons[owner].a, self.polygons[owner].b
            out[rows] = closest_on_segments(p[rows], a, b)[0]
        return out

    # ---- segments -----------------------------------------------------------------------

    def segment_clearance(self, a: np.ndarray, b: np.ndarray, reach: float = np.inf
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Smallest signed clearance (S,) along each segment a[s]-b[s] to obstacles and the
        boundary, and the owner index; exact where below `reach`."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        n = len(self.polygons)
        table = np.empty((len(a), n + 1))
        if n:
            # distance from each centre to each segment bounds the obstacle's distance below
            centre_to_segment = point_segment_distance(self.centers, a, b).T  # (S, O)
            table[:, :n] = centre_to_segment - self.radii
            for k, polygon in enumerate(self.polygons):
                rows = np.flatnonzero(table[:, k] < reach)
                if rows.size:
                    table[rows, k] = polygon.segment_signed_distance(a[rows], b[rows])
        table[:, n] = self._segment_boundary_clearance(a, b)
        owner = np.argmin(table, axis=1)
        return table[np.arange(len(a)), owner], owner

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
        distance forward and backward (M, L), capped at max_range. (`ray_pairs` does the
        same for one direction per point; this one shares each direction's work.)"""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        u = np.asarray(directions, dtype=float).reshape(-1, 2)
        shape = (len(p), len(u))
        forward, backward = np.full(shape, float(max_range)), np.full(shape, float(max_range))
        sources = [(k, poly.a, poly.b) for k, poly in enumerate(self.polygons)]
        sources.append((self.boundary_index, self.boundary_a, self.boundary_b))
        near_obstacle = self._center_bound(p) < max_range if self.polygons else None
        for owner, ea, eb in sources:
            rows = (np.flatnonzero(near_obstacle[:, owner]) if owner < len(self.polygons)
                    else np.arange(len(p)))
            if not rows.size:
                continue
            tf, tb = _line_edge_hits(p[rows], u, ea, eb)
            forward[rows] = np.minimum(forward[rows], tf)
            backward[rows] = np.minimum(backward[rows], tb)
        return forward, backward

    def ray_pairs(self, points: np.ndarray, directions: np.ndarray, max_range: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Like `line_hits`, but each point (P, 2) has its own line direction (P, 2):
        first-hit distance forward and backward (P,), capped at max_range."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        u = np.asarray(directions, dtype=float).reshape(-1, 2)
        forward, backward = np.full(len(p), float(max_range)), np.full(len(p), float(max_range))
        sources = [poly for poly in self.polygons] + [None]
        near = self._center_bound(p) < max_range if self.polygons else None
        for k, poly in enumerate(sources):
            ea, eb = (self.boundary_a, self.boundary_b) if poly is None else (poly.a, poly.b)
            rows = np.arange(len(p)) if poly is None else np.flatnonzero(near[:, k])
            if not rows.size:
                continue
            e = eb - ea                                               # (E, 2)
            rel = ea[None] - p[rows, None]                            # (R, E, 2)
            denom = _cross2(u[rows, None], e[None])                   # (R, E)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = _cross2(rel, e[None]) / denom
                f = _cross2(rel, u[rows, None]) / denom
            valid = (np.abs(denom) > 1e-12) & (f >= 0) & (f <= 1)
            forward[rows] = np.minimum(forward[rows], np.where(valid & (t >= 0), t, np.inf).min(axis=1))
            backward[rows] = np.minimum(backward[rows], np.where(valid & (t <= 0), -t, np.inf).min(axis=1))
        return forward, backward

    # ---- shapely views ------------------------------------------------------------------

    @cached_property
    def free_space(self):
        """Workspace minus obstacles, as a shapely geometry (not inflated)."""
        from shapely.geometry import Polygon
        from shapely.ops import unary_union

        region = Polygon(self.boundary)
        if self.obstacles:
            region = region.difference(unary_union([Polygon(o.array) for o in self.obstacles]))
        return region


def _line_edge_hits(p: np.ndarray, u: np.ndarray, a: np.ndarray, b: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit distance forward and backward (P, L) of lines p + t u on edges a-b."""
    e = b - a
    rel = a[None, :, :] - p[:, None, :]                        # (P, E, 2)
    denom = _cross2(u[:, None, :], e[None, :, :])              # (L, E)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross2(rel[:, None, :, :], e[None, None, :, :]) / denom      # (P, L, E)
        f = _cross2(rel[:, None, :, :], u[None, :, None, :]) / denom      # (P, L, E)
    valid = (np.abs(denom) > 1e-12) & (f >= 0) & (f <= 1)
    forward = np.where(valid & (t >= 0), t, np.inf).min(axis=2)
    backward = np.where(valid & (t <= 0), -t, np.inf).min(axis=2)
    return forward, backward
