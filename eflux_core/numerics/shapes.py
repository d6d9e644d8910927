"""Adapted formation shapes: what a `Deformation` does to the nominal offsets.

All offsets are in the path frame (x along γ, y to its left). Scaling preserves L^ (so
e_sim stays zero); lateral compression squeezes y and stretches x just enough to keep
every pair 2(r+δ) apart; shear shifts x by shear·y; columns put the robots in k files
side by side (the tightest lattice of the formation that a passage of some width holds),
robots taken into the files by how far left they are and kept front to back within each;
a line puts the robots in single file along γ, in an order that keeps their paths from
crossing.
"""

from __future__ import annotations

import numpy as np

from eflux_core.model.strategy import Deformation
from eflux_core.numerics.metrics import min_pairwise_distance, shape_error

MAX_STRETCH = 3.0      # longest a compression may stretch the formation along γ
LINE_SLACK = 0.15      # m beyond 2(r+δ) between neighbours of a line
SEPARATION_SLACK = 0.05  # m beyond 2(r+δ) every adapted shape keeps between robots


def footprint_width(offsets: np.ndarray, robot_radius: float) -> float:
    """Path-lateral width of the robots' bodies."""
    return float(np.ptp(offsets[:, 1])) + 2 * robot_radius if len(offsets) else 0.0


def min_separation(offsets: np.ndarray) -> float:
    return float(min_pairwise_distance(offsets)) if len(offsets) >= 2 else float("inf")


def line_order(offsets: np.ndarray) -> np.ndarray:
    """Robots front to back (largest x first), ties broken left to right."""
    return np.lexsort((-offsets[:, 1], -offsets[:, 0]))


def line_offsets(offsets: np.ndarray, spacing: float) -> np.ndarray:
    """Single file along x, centred, in `line_order`."""
    n = len(offsets)
    x = (np.arange(n)[::-1] - (n - 1) / 2) * spacing
    out = np.zeros_like(offsets)
    out[line_order(offsets), 0] = x
    return out


def column_spacing(separation: float) -> float:
    """Lateral distance between neighbouring files of a `columns` shape."""
    return separation + SEPARATION_SLACK


def columns_width(k: int, robot_radius: float, separation: float) -> float:
    """Footprint width of k files side by side, bodies included."""
    return (k - 1) * column_spacing(separation) + 2 * robot_radius


def columns_fitting(width: float, robot_radius: float, separation: float) -> int:
    """The most files side by side that a footprint of `width` holds (at least 1)."""
    return max(int((width - 2 * robot_radius) / column_spacing(separation) + 1e-9) + 1, 1)


def column_members(offsets: np.ndarray, k: int) -> list[np.ndarray]:
    """Robot indices per file, right to left: robots ordered by how far left they are
    (ties front to back), shared out as evenly as possible."""
    order = np.lexsort((-offsets[:, 0], offsets[:, 1]))
    return [part for part in np.array_split(order, k) if len(part)]


def column_offsets(offsets: np.ndarray, k: int, separation: float) -> np.ndarray:
    """k files side by side, `column_spacing` apart, each front to back at LINE_SLACK
    beyond the separation, neighbouring files staggered by half that; centred."""
    row = separation + LINE_SLACK
    out = np.zeros_like(offsets, dtype=float)
    files = column_members(offsets, k)
    for c, members in enumerate(files):
        ranked = members[np.argsort(-offsets[members, 0], kind="stable")]
        out[ranked, 0] = -np.arange(len(ranked)) * row - (c % 2) * row / 2
        out[ranked, 1] = (c - (len(files) - 1) / 2) * column_spacing(separation)
    return out - out.mean(axis=0)


def compression(offsets: np.ndarray, centre_width: float, separation: float
                ) -> tuple[float, float] | None:
    """(stretch along x, squeeze across) that fits the robot centres into `centre_width`
    while every pair stays `separation` apart, or None when no stretch up to MAX_STRETCH does
    (two robots side by side cannot be squeezed closer than the separation)."""
    extent = float(np.ptp(offsets[:, 1]))
    squeeze = 1.0 if extent <= centre_width or extent == 0 else max(centre_width, 0.0) / extent
    i, j = np.triu_indices(len(offsets), 1)
    dx = np.abs(offsets[i, 0] - offsets[j, 0])
    dy = np.abs(offsets[i, 1] - offsets[j, 1]) * squeeze
    short = dy < separation
    if np.any(short & (dx < 1e-9)):
        return None
    need = np.sqrt(np.maximum(separation ** 2 - dy[short] ** 2, 0.0)) / np.maximum(dx[short], 1e-9)
    stretch = max(1.0, float(need.max())) if need.size else 1.0
    return (stretch, squeeze) if stretch <= MAX_STRETCH else None


def deformed(offsets: np.ndarray, deformation: Deformation, robot_radius: float,
             separation: float) -> np.ndarray | None:
    """The offsets (N, 2) the deformation holds, or None if it cannot keep the separation."""
    sep = separation + SEPARATION_SLACK
    centre_width = deformation.target_width - 2 * robot_radius
    mode = deformation.mode
    if mode == "line":
        out = line_offsets(offsets, separation + LINE_SLACK)
    elif mode == "columns":
        if deformation.columns < 2 or deformation.columns > len(offsets) // 2:
            return None
        out = column_offsets(offsets, deformation.columns, separation)
    elif mode == "scale":
        extent = float(np.ptp(offsets[:, 1]))
        factor = 1.0 if extent <= centre_width or extent == 0 else centre_width / extent
        out = offsets * factor
        if min_separation(out) < sep - 1e-9:
            return None
    else:
        factors = compression(offsets, centre_width, sep)
        if factors is None:
            return None
        out = offsets * np.array(factors)
        if mode == "shear":
            out = out + np.column_stack([deformation.shear * out[:, 1], np.zeros(len(out))])
            if min_separation(out) < sep - 1e-9:
                return None
    return out + np.array([0.0, deformation.lateral_bias])


def distortion(offsets: np.ndarray, adapted: np.ndarray, adjacency: np.ndarray) -> float:
    """e_sim of an adapted shape against the nominal one."""
    return float(shape_error(adapted, offsets, adjacency))
