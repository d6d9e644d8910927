"""Convex parts of obstacles: the exact decomposition the geometry's queries work on.

A convex obstacle is its own part (split into fans of at most MAX_PART_VERTICES
vertices when it has more); any other simple polygon, with or without holes, is
triangulated by GEOS's constrained Delaunay triangulation (shapely) and the triangles
are merged greedily into convex pieces (Hertel-Mehlhorn: drop a diagonal when the two
pieces it separates stay convex together). The parts tile the obstacle exactly, so
distances to the union of the parts are distances to the obstacle, and a first hit on any
part is the first hit on the obstacle.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

#: vertices of a convex part at most (so parts pack into fixed-width arrays; a circle
#: obstacle, a 16-gon, stays one part)
MAX_PART_VERTICES = 16
_AREA_EPS = 1e-14


def turns(xy: np.ndarray) -> np.ndarray:
    """Cross product of each pair of consecutive edges of a closed polygon (V,): the
    turn at vertex k+1 (positive left)."""
    e = np.roll(xy, -1, axis=0) - xy
    f = np.roll(e, -1, axis=0)
    return e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]


def is_convex(xy: np.ndarray) -> bool:
    """Whether the simple polygon xy turns one way only (collinear vertices allowed)."""
    cross = turns(xy)
    scale = max(float(np.abs(cross).max()), 1e-12)
    return not ((cross > 1e-9 * scale).any() and (cross < -1e-9 * scale).any())


def obstacle_polygon(obstacle):
    """The obstacle as a shapely Polygon, holes included."""
    from shapely.geometry import Polygon

    return Polygon(obstacle.vertices, [list(h) for h in obstacle.holes])


@lru_cache(maxsize=4096)
def convex_parts(obstacle) -> tuple[np.ndarray, ...]:
    """Counter-clockwise convex polygons (V_k <= MAX_PART_VERTICES, 2) tiling the obstacle.
    Cached per obstacle value: every stage builds its own World from the same obstacles."""
    xy = obstacle.array
    if not obstacle.holes and is_convex(xy):
        return tuple(_split_convex(_drop_repeats(xy)))
    return tuple(_merge_triangles(_triangles(obstacle_polygon(obstacle))))


def _drop_repeats(xy: np.ndarray) -> np.ndarray:
    keep = np.any(np.abs(xy - np.roll(xy, 1, axis=0)) > 0, axis=1)
    return xy[keep] if keep.sum() >= 3 else xy


def _split_convex(xy: np.ndarray) -> list[np.ndarray]:
    """Fans of a convex polygon with at most MAX_PART_VERTICES vertices each."""
    n = len(xy)
    if n <= MAX_PART_VERTICES:
        return [xy]
    step = MAX_PART_VERTICES - 2
    return [xy[np.r_[0, np.arange(i, min(i + step + 1, n))]] for i in range(1, n - 1, step)]


def _triangles(polygon) -> np.ndarray:
    """(T, 3, 2) counter-clockwise triangles tiling the polygon (no slivers of no area)."""
    import shapely

    pieces = shapely.get_parts(shapely.constrained_delaunay_triangles(polygon))
    if not len(pieces):
        return np.zeros((0, 3, 2))
    tri = shapely.get_coordinates(shapely.get_exterior_ring(pieces)).reshape(-1, 4, 2)[:, :3]
    area = _tri_cross(tri)
    tri = tri[np.abs(area) > _AREA_EPS * max(1.0, float(np.abs(area).max()))]
    flip = _tri_cross(tri) < 0
    tri[flip] = tri[flip][:, ::-1]
    return tri


def _tri_cross(tri: np.ndarray) -> np.ndarray:
    u, v = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def _merge_triangles(tri: np.ndarray) -> list[np.ndarray]:
    """Hertel-Mehlhorn over the triangulation: remove diagonals, longest first, while
    both sides stay convex and small enough."""
    if not len(tri):
        return []
    points, index = np.unique(tri.reshape(-1, 2), axis=0, return_inverse=True)
    corners = index.reshape(-1, 3)
    cycles: list[list[int]] = corners.tolist()
    xy = points.tolist()  # plain floats: the convexity tests run once per diagonal
    owner = list(range(len(cycles)))  # union-find over pieces

    def find(k: int) -> int:
        while owner[k] != k:
            owner[k] = owner[owner[k]]
            k = owner[k]
        return k

    for u, v, t1, t2 in _diagonals(corners, points):
        p, q = find(t1), find(t2)
        if p == q:
            continue
        merged = _joined(cycles[p], cycles[q], u, v)
        if merged is None or len(merged) > MAX_PART_VERTICES or not _convex_at(xy, merged, u, v):
            continue
        cycles[p], cycles[q] = merged, []
        owner[q] = p
    return [points[c] for k, c in enumerate(cycles) if c and find(k) == k]


def _diagonals(corners: np.ndarray, points: np.ndarray):
    """Interior edges (u, v, triangle, triangle) of a triangulation, longest first."""
    a = corners.reshape(-1)
    b = np.roll(corners, -1, axis=1).reshape(-1)
    tri = np.repeat(np.arange(len(corners)), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((hi, lo))
    lo, hi, tri = lo[order], hi[order], tri[order]
    shared = np.flatnonzero((lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1]))
    length = np.linalg.norm(points[lo[shared]] - points[hi[shared]], axis=1)
    by_length = shared[np.argsort(-length, kind="stable")]
    return zip(lo[by_length].tolist(), hi[by_length].tolist(), tri[by_length].tolist(),
               tri[by_length + 1].tolist())


def _joined(p: list[int], q: list[int], u: int, v: int) -> list[int] | None:
    """The cycle of two counter-clockwise cycles sharing the edge u-v, without it."""
    i = _edge_start(p, u, v)
    j = _edge_start(q, u, v)
    if i is None or j is None:
        return None
    # p runs p[i] -> p[i+1] along the shared edge, q runs it the other way
    rp = p[i + 1:] + p[:i + 1]          # starts after the edge, ends at its first vertex
    rq = q[j + 1:] + q[:j + 1]
    return rp + rq[1:-1]


def _edge_start(cycle: list[int], u: int, v: int) -> int | None:
    n = len(cycle)
    for k in range(n):
        a, b = cycle[k], cycle[(k + 1) % n]
        if (a == u and b == v) or (a == v and b == u):
            return k
    return None


def _convex_at(xy: list, cycle: list[int], u: int, v: int) -> bool:
    n = len(cycle)
    for vertex in (u, v):
        k = cycle.index(vertex)
        (ax, ay), (bx, by), (cx, cy) = xy[cycle[k - 1]], xy[vertex], xy[cycle[(k + 1) % n]]
        cross = (bx - ax) * (cy - by) - (by - ay) * (cx - bx)
        scale = math.hypot(bx - ax, by - ay) * math.hypot(cx - bx, cy - by)
        if cross < -1e-12 * max(scale, 1e-300):
            return False
    return True
