"""Vectorized geometry of a workspace and its obstacles.

`World` stacks every obstacle edge and boundary edge into arrays once, so clearance
queries, segment checks and ray casts run as numpy operations over all points and edges
together. Signed clearances are positive in free space and negative inside an obstacle
or outside the workspace; `owner` says which obstacle (or the boundary) is nearest.
"""

from __future__ import annotations

from functools import cached_property
from typing import Sequence

import numpy as np

from .model import Obstacle, Workspace

BOUNDARY = "boundary"


# ---- predicates used when loading scenarios ------------------------------------------------


def polygon_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why `points` is not a simple polygon with area, or None."""
    from shapely import validation
    from shapely.geometry import LinearRing, Polygon

    xy = np.asarray(points, dtype=float)
    if len(np.unique(xy, axis=0)) < 3:
        return "has fewer than 3 distinct vertices"
    ring = LinearRing(xy)
    if not ring.is_simple:
        return "its edges cross each other (" + validation.explain_validity(Polygon(xy)) + ")"
    if Polygon(xy).area <= 1e-12:
        return "has no area (all vertices on one line)"
    return None


def convexity_problem(points: Sequence[Sequence[float]]) -> str | None:
    """Why the simple polygon `points` is not convex, or None (collinear vertices allowed)."""
    xy = np.asarray(points, dtype=float)
    e = np.roll(xy, -1, axis=0) - xy
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    scale = max(float(np.abs(cross).max()), 1e-12)
    if (cross > 1e-9 * scale).any() and (cross < -1e-9 * scale).any():
        sign = np.sign(cross.sum())
        k = int(np.argmax(cross * sign < -1e-9 * scale))
        vertex = xy[(k + 1) % len(xy)]
        return f"is not convex (it turns the other way at vertex [{vertex[0]:g}, {vertex[1]:g}])"
    return None


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    from shapely.geometry import Polygon

    return Polygon(a).intersection(Polygon(b)).area > 1e-12


def point_in_polygon(point: Sequence[float], polygon: np.ndarray) -> bool:
    return bool(_inside_polygon(np.asarray([point], dtype=float), np.asarray(polygon))[0])


def clearance_and_owner(points: np.ndarray, workspace: Workspace,
                        obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, list[str]]:
    world = World(workspace, tuple(obstacles))
    clearance, owner = world.clearance(points)
    return clearance, [world.owner_id(k) for k in owner]


# ---- elementary vectorized pieces -----------------------------------------------------------


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points p (..., 1, 2) to segments a-b (E, 2), broadcast to (..., E)."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    ap = p - a
    f = np.clip(np.einsum("...ij,ij->...i", ap, ab) / denom, 0.0, 1.0)
    d = ap - f[..., None] * ab
    return np.sqrt(np.einsum("...ij,...ij->...i", d, d))


def _inside_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule for a simple polygon (N, 2); points (P, 2) -> (P,) bool."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    px, py = points[:, None, 0], points[:, None, 1]
    straddles = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(straddles & (px < x_cross), axis=1) % 2) == 1


def _cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


class World:
    """Obstacles and boundary of one problem as edge arrays, for vectorized queries."""

    def __init__(self, workspace: Workspace, obstacles: tuple[Obstacle, ...]) -> None:
        self.workspace = workspace
        self.obstacles = obstacles
        starts, ends, owner = [], [], []
        for k, obstacle in enumerate(obstacles):
            v = obstacle.array
            starts.append(v)
            ends.append(np.roll(v, -1, axis=0))
            owner.append(np.full(len(v), k))
        self.obstacle_a = np.concatenate(starts) if starts else np.zeros((0, 2))
        self.obstacle_b = np.concatenate(ends) if ends else np.zeros((0, 2))
        self.edge_owner = np.concatenate(owner) if owner else np.zeros(0, dtype=int)
        self.boundary = workspace.array
        self.boundary_a = self.boundary
        self.boundary_b = np.roll(self.boundary, -1, axis=0)
        # all edges together, boundary edges owned by index len(obstacles)
        self.all_a = np.concatenate([self.obstacle_a, self.boundary_a])
        self.all_b = np.concatenate([self.obstacle_b, self.boundary_b])
        self.all_owner = np.concatenate([self.edge_owner,
                                         np.full(len(self.boundary_a), len(obstacles))])
        # obstacle edges sorted by owner, for per-obstacle reductions
        self._starts = np.searchsorted(self.edge_owner, np.arange(len(obstacles)))
        edge = self.obstacle_b - self.obstacle_a
        self._outward = np.column_stack([edge[:, 1], -edge[:, 0]])  # CCW -> outward normal
        norm = np.linalg.norm(self._outward, axis=1, keepdims=True)
        self._outward = self._outward / np.maximum(norm, 1e-18)

    @property
    def boundary_index(self) -> int:
        return len(self.obstacles)

    def owner_id(self, index: int) -> str:
        return BOUNDARY if index >= len(self.obstacles) else self.obstacles[index].id

    @cached_property
    def obstacle_ids(self) -> tuple[str, ...]:
        return tuple(o.id for o in self.obstacles)

    # ---- clearance of points ----------------------------------------------------------------

    def obstacle_distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (P, O) from each point to each obstacle (negative inside)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if not len(self.obstacles):
            return np.zeros((len(p), 0))
        d = point_segment_distance(p[:, None, :], self.obstacle_a, self.obstacle_b)
        per_obstacle = np.minimum.reduceat(d, self._starts, axis=1)
        # inside a convex CCW polygon: on the inner side of every edge
        side = np.einsum("pej,ej->pe", p[:, None, :] - self.obstacle_a, self._outward)
        inside = np.maximum.reduceat(side, self._starts, axis=1) < 0
        return np.where(inside, -per_obstacle, per_obstacle)

    def boundary_distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (P,) to the boundary ∂X (negative outside the workspace)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        d = point_segment_distance(p[:, None, :], self.boundary_a, self.boundary_b).min(axis=1)
        return np.where(_inside_polygon(p, self.boundary), d, -d)

    def clearance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed clearance (P,) to the nearest obstacle or the boundary, and its owner index
        (len(obstacles) for the boundary)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        obstacle = self.obstacle_distances(p)
        boundary = self.boundary_distances(p)
        table = np.column_stack([obstacle, boundary])
        owner = np.argmin(table, axis=1)
        return table[np.arange(len(p)), owner], owner

    # ---- clearance of segments --------------------------------------------------------------

    def segment_clearance(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smallest signed clearance (S,) along each segment a[k]-b[k], and its owner.

        Exact while a segment stays outside every obstacle (the distance between two
        segments is attained at an endpoint of one of them); a segment that enters an
        obstacle or leaves the workspace gets the signed clearance of its worst endpoint or
        crossing, at most zero."""
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1, 2)
        ea, eb, owner = self.all_a, self.all_b, self.all_owner
        d = np.minimum(
            np.minimum(point_segment_distance(a[:, None, :], ea, eb),
                       point_segment_distance(b[:, None, :], ea, eb)),
            np.minimum(_endpoint_to_segments(ea, a, b), _endpoint_to_segments(eb, a, b)))
        crossing = _segments_cross(a, b, ea, eb)
        d = np.where(crossing, 0.0, d)
        n_obs = len(self.obstacles)
        starts = np.concatenate([self._starts, [len(self.obstacle_a)]]) if n_obs else np.array([0])
        per_owner = np.minimum.reduceat(d, starts, axis=1)
        endpoint_a, owner_a = self.clearance(a)
        endpoint_b, owner_b = self.clearance(b)
        worst_end = np.minimum(endpoint_a, endpoint_b)
        k = np.argmin(per_owner, axis=1)
        best = per_owner[np.arange(len(a)), k]
        bad = worst_end < 0
        clearance = np.where(bad, worst_end, np.where(best <= 0, 0.0, best))
        owner_idx = np.where(bad, np.where(endpoint_a <= endpoint_b, owner_a, owner_b), k)
        return clearance, owner_idx

    # ---- ray casting ------------------------------------------------------------------------

    def line_hits(self, points: np.ndarray, directions: np.ndarray, max_range: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For each point (M, 2) and line direction (L, 2) through it: the first-hit
        distance forward and backward (M, L), capped at max_range, and what was hit
        (owner index, -1 for nothing within range). Edges farther than max_range from a
        point are skipped."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        u = np.asarray(directions, dtype=float).reshape(-1, 2)
        ea, eb, owner = self.all_a, self.all_b, self.all_owner
        m, l = len(p), len(u)
        forward = np.full((m, l), max_range)
        backward = np.full((m, l), max_range)
        hit_f = np.full((m, l), -1)
        hit_b = np.full((m, l), -1)
        near = point_segment_distance(p[:, None, :], ea, eb) <= max_range  # (M, E)
        chunk = 64
        for lo in range(0, m, chunk):
            rows = slice(lo, min(lo + chunk, m))
            cols = np.flatnonzero(near[rows].any(axis=0))
            if not len(cols):
                continue
            a, e = ea[cols], eb[cols] - ea[cols]
            rel = a[None, :, :] - p[rows, None, :]               # (C, K, 2)
            denom = _cross2(u[:, None, :], e[None, :, :])        # (L, K)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = _cross2(rel[:, None, :, :], e[None, None, :, :]) / denom      # (C, L, K)
                f = _cross2(rel[:, None, :, :], u[None, :, None, :]) / denom      # (C, L, K)
            valid = (np.abs(denom) > 1e-12) & (f >= 0) & (f <= 1) & near[rows][:, None, :][..., cols]
            t_pos = np.where(valid & (t >= 0), t, np.inf)
            t_neg = np.where(valid & (t <= 0), -t, np.inf)
            kf, kb = np.argmin(t_pos, axis=2), np.argmin(t_neg, axis=2)
            df = np.take_along_axis(t_pos, kf[..., None], 2)[..., 0]
            db = np.take_along_axis(t_neg, kb[..., None], 2)[..., 0]
            forward[rows] = np.minimum(df, max_range)
            backward[rows] = np.minimum(db, max_range)
            hit_f[rows] = np.where(df <= max_range, owner[cols][kf], -1)
            hit_b[rows] = np.where(db <= max_range, owner[cols][kb], -1)
        return forward, backward, hit_f, hit_b


def _endpoint_to_segments(e: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (S, E) from edge endpoints e (E, 2) to segments a[k]-b[k] (S, 2)."""
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    ap = e[None, :, :] - a[:, None, :]
    f = np.clip(np.einsum("sej,sj->se", ap, ab) / denom[:, None], 0.0, 1.0)
    d = ap - f[..., None] * ab[:, None, :]
    return np.sqrt(np.einsum("sej,sej->se", d, d))


def _segments_cross(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Whether segment a[k]-b[k] (S) properly or improperly crosses edge c[e]-d[e] (E)."""
    r = (b - a)[:, None, :]
    s = (d - c)[None, :, :]
    qp = c[None, :, :] - a[:, None, :]
    denom = _cross2(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross2(qp, s) / denom
        u = _cross2(qp, r) / denom
    return (np.abs(denom) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
