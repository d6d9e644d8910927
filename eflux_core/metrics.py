"""The paper's formation and traversal metrics, defined once and shared by the
validator, the simulator and the benchmarks.

The formation is a weighted graph over the robots with A_ij = ||p_i - p_j||^2 for
{i, j} in E_nom; L = D - A, and the normalized Laplacian L^ = D^-1/2 L D^-1/2 is a
translation-, rotation- and uniform-scale-invariant descriptor of the shape. The shape
error of a snapshot is e_sim = ||L^(p) - L^_nom||_F^2 over the full robot set.
"""

from __future__ import annotations

import numpy as np


def normalized_laplacian(positions: np.ndarray, adjacency: np.ndarray) -> np.ndarray:
    """L^ for positions (..., N, 2) and a boolean adjacency (N, N); shape (..., N, N).
    Isolated or coincident robots get zero rows (their degree is zero)."""
    p = np.asarray(positions, dtype=float)
    diff = p[..., :, None, :] - p[..., None, :, :]
    a = np.einsum("...ijk,...ijk->...ij", diff, diff) * adjacency
    degree = a.sum(axis=-1)
    inv_sqrt = np.where(degree > 0, 1.0 / np.sqrt(np.where(degree > 0, degree, 1.0)), 0.0)
    n = p.shape[-2]
    lap = np.eye(n) * (degree > 0)[..., None] - a * inv_sqrt[..., :, None] * inv_sqrt[..., None, :]
    return lap


def shape_error(positions: np.ndarray, nominal: np.ndarray, adjacency: np.ndarray) -> np.ndarray:
    """e_sim for every snapshot in positions (..., N, 2) against the nominal offsets (N, 2)."""
    target = normalized_laplacian(nominal, adjacency)
    diff = normalized_laplacian(positions, adjacency) - target
    return np.einsum("...ij,...ij->...", diff, diff)


def algebraic_connectivity(positions: np.ndarray, adjacency: np.ndarray) -> float:
    """λ2 of the normalized Laplacian of one snapshot (N, 2); 0 for a disconnected graph.
    A single robot counts as connected (returns +inf)."""
    n = len(positions)
    if n < 2:
        return float("inf")
    eigenvalues = np.linalg.eigvalsh(normalized_laplacian(positions, adjacency))
    return float(max(eigenvalues[1], 0.0))


def path_lengths(trajectories: np.ndarray) -> np.ndarray:
    """Length of each robot's path; trajectories (T, N, 2) -> (N,)."""
    steps = np.diff(np.asarray(trajectories, dtype=float), axis=0)
    return np.linalg.norm(steps, axis=-1).sum(axis=0)


def total_path_length(trajectories: np.ndarray) -> float:
    """L_total: summed path length of all robots."""
    return float(path_lengths(trajectories).sum())


def min_pairwise_distance(positions: np.ndarray) -> np.ndarray:
    """Smallest robot-robot distance in each snapshot; positions (..., N, 2) -> (...)."""
    p = np.asarray(positions, dtype=float)
    d = np.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1)
    n = p.shape[-2]
    d = d + np.where(np.eye(n, dtype=bool), np.inf, 0.0)
    return d.min(axis=(-1, -2))
