"""The centroid reference path γ."""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from attrs import field, frozen

from eflux_core.model.fields import to_tuple
from eflux_core.model.problem import Point, to_points

#: points x segments up to which `project` measures every segment against every point
EVERY_SEGMENT = 200_000
PIECE = 0.5  # m: the longest piece of a segment `project` indexes in its k-d tree


@frozen
class CentroidPath:
    """γ: a polyline the team centroid follows, resampled densely at turns and sparsely
    on straights, with the arc length of every sample."""

    points: tuple[Point, ...] = field(converter=to_points, metadata={"doc": "resampled samples of γ"})
    arc_lengths: tuple[float, ...] = field(converter=to_tuple, metadata={"doc": "arc length at each sample", "unit": "m"})
    raw: tuple[Point, ...] = field(converter=to_points, metadata={"doc": "the planner's simplified vertices"})
    planner: str = field(metadata={"doc": "planner that produced γ"})
    solve_time: float = field(metadata={"doc": "planning and simplification time", "unit": "s"})
    clearance: float = field(metadata={"doc": "clearance every point of γ keeps (r + δ)", "unit": "m"})

    @classmethod
    def from_points(cls, points: Any, *, raw: Any = None, planner: str = "given",
                    solve_time: float = 0.0, clearance: float = 0.0) -> CentroidPath:
        xy = np.asarray(points, dtype=float).reshape(-1, 2)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        return cls(points=xy.tolist(), arc_lengths=s.tolist(),
                   raw=xy.tolist() if raw is None else raw, planner=planner,
                   solve_time=solve_time, clearance=clearance)

    @cached_property
    def array(self) -> np.ndarray:
        return np.asarray(self.points, dtype=float).reshape(-1, 2)

    @cached_property
    def s(self) -> np.ndarray:
        return np.asarray(self.arc_lengths, dtype=float)

    @property
    def length(self) -> float:
        return float(self.arc_lengths[-1]) if self.arc_lengths else 0.0

    def at(self, s: np.ndarray | float) -> np.ndarray:
        """Points of γ at arc lengths `s` (clipped to the path), shape (..., 2)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        x = np.interp(s, self.s, self.array[:, 0])
        y = np.interp(s, self.s, self.array[:, 1])
        return np.stack([x, y], axis=-1)

    def tangent(self, s: np.ndarray | float) -> np.ndarray:
        """Unit tangents of γ at arc lengths `s`, shape (..., 2); the direction of the
        segment containing each arc length."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        seg = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        d = self.array[seg + 1] - self.array[seg]
        unit: np.ndarray = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
        return unit

    def heading(self, s: np.ndarray | float) -> np.ndarray:
        t = self.tangent(s)
        angle: np.ndarray = np.arctan2(t[..., 1], t[..., 0])
        return angle

    def project(self, points: np.ndarray) -> np.ndarray:
        """Arc length of the closest point of γ to each of `points` (..., 2); of the
        first such segment where several are as close."""
        p = np.asarray(points, dtype=float)
        segments = len(self.array) - 1
        if p.size // 2 * segments > EVERY_SEGMENT and np.isfinite(p).all():
            return self._project_near(p.reshape(-1, 2)).reshape(p.shape[:-1])
        a, b = self.array[:-1], self.array[1:]
        ab = b - a
        denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
        rel = p[..., None, :] - a
        f = np.clip(np.einsum("...ij,ij->...i", rel, ab) / denom, 0.0, 1.0)
        closest = a + f[..., None] * ab
        d2 = np.sum((p[..., None, :] - closest) ** 2, axis=-1)
        k = np.argmin(d2, axis=-1)
        seg_len = np.sqrt(denom)
        arc: np.ndarray = self.s[k] + np.take_along_axis(f, k[..., None], -1)[..., 0] * seg_len[k]
        return arc

    def _project_near(self, p: np.ndarray) -> np.ndarray:
        """`project` of points (P, 2) against only the segments that may hold the closest
        point: those with a piece (at most PIECE long) within the distance to the nearest
        piece's centre (a point of γ) plus half a piece, found with one k-d tree. The same arithmetic per pair as
        every segment against every point, which a large team's plan on a long γ made a
        (P, M, 2) array of 0.6 GB."""
        from scipy.spatial import cKDTree

        a, b = self.array[:-1], self.array[1:]
        ab = b - a
        denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
        seg_len = np.sqrt(denom)
        pieces = np.maximum(np.ceil(seg_len / PIECE).astype(int), 1)
        parent = np.repeat(np.arange(len(a)), pieces)
        step = np.arange(len(parent)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
        centres = a[parent] + ((step + 0.5) / pieces[parent])[:, None] * ab[parent]
        tree = cKDTree(centres)
        found = tree.query_ball_point(p, tree.query(p)[0] + PIECE / 2 + 1e-9)
        counts = np.fromiter(map(len, found), int, len(found))
        piece = np.fromiter((k for near in found for k in near), int, int(counts.sum()))
        key = np.unique(np.repeat(np.arange(len(p)), counts) * len(a) + parent[piece])
        who, seg = key // len(a), key % len(a)
        f = np.clip(np.einsum("ij,ij->i", p[who] - a[seg], ab[seg]) / denom[seg], 0.0, 1.0)
        d2 = np.sum((p[who] - (a[seg] + f[:, None] * ab[seg])) ** 2, axis=-1)
        order = np.lexsort((seg, d2, who))                     # per point: least, then first
        first = np.ones(len(order), dtype=bool)
        first[1:] = who[order[1:]] != who[order[:-1]]
        pick = order[first]
        arc: np.ndarray = self.s[seg[pick]] + f[pick] * seg_len[seg[pick]]
        return arc

    def along_track(self, points: np.ndarray) -> np.ndarray:
        """`project`, extended straight beyond γ's ends: a point behind the start gets a
        negative arc length, one beyond the goal more than the length. Ranks robots front
        to back even where γ begins among them (a remaining γ starts at their centroid)."""
        p = np.asarray(points, dtype=float)
        arc = self.project(p)
        if self.length <= 1e-9:
            return arc
        for end, sign in ((0.0, -1.0), (self.length, 1.0)):
            beyond = np.abs(arc - end) <= 1e-9
            extra = np.einsum("...j,j->...", p - self.at(end), self.tangent(end))
            arc = np.where(beyond & (sign * extra > 0), end + extra, arc)
        return arc

    def advance_directions(self, s: np.ndarray) -> np.ndarray:
        """(S-1, 2) γ's direction over each step of a sequence of arc lengths s (S,):
        along γ from one to the next. A long team cuts the inside of a U-turn, and its
        centroid's projection then jumps round the bend: the tangent where it was would
        point back along the corridor it is leaving. Where s does not advance (the team
        waits or goes back), the tangent there."""
        s = np.asarray(s, dtype=float)
        tangent = self.tangent(s[:-1])
        chord = self.at(s[1:]) - self.at(s[:-1])
        norm = np.linalg.norm(chord, axis=1)
        ahead = (s[1:] > s[:-1]) & (norm > 1e-9)
        chord = chord / np.maximum(norm, 1e-12)[:, None]
        return np.where(ahead[:, None], chord, tangent)

    def summary(self) -> str:
        return (f"γ {self.length:.2f} m, {len(self.points)} samples "
                f"({len(self.raw)} planner vertices), {self.planner} in {self.solve_time:.3f} s")

