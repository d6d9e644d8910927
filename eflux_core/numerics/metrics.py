"""The paper's formation and traversal metrics, defined once and shared by the
validator, the simulator and the benchmarks.

The formation is a weighted graph over the robots with A_ij = ||p_i - p_j||^2 for
{i, j} in E_nom; L = D - A, and the normalized Laplacian L^ = D^-1/2 L D^-1/2 is a
translation-, rotation- and uniform-scale-invariant descriptor of the shape. The shape
error of a snapshot is e_sim = ||L^(p) - L^_nom||_F^2 over the full robot set.
"""

from __future__ import annotations

import numpy as np

#: teams up to this size compare every pair; larger ones only the pairs a spatial index
#: finds near each other (`near_pairs`)
DENSE_PAIRS = 48
#: floats a chunked computation holds at once (about 64 MB)
CHUNK_FLOATS = 8_000_000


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
    """e_sim for every snapshot in positions (..., N, 2) against the nominal offsets (N, 2),
    a block of snapshots at a time (a 256-robot Laplacian is half a megabyte)."""
    target = normalized_laplacian(nominal, adjacency)
    p = np.asarray(positions, dtype=float)
    flat = p.reshape(-1, *p.shape[-2:])
    step = max(1, CHUNK_FLOATS // (3 * p.shape[-2] ** 2 + 1))
    out = np.empty(len(flat))
    for k in range(0, len(flat), step):
        diff = normalized_laplacian(flat[k:k + step], adjacency) - target
        out[k:k + step] = np.einsum("...ij,...ij->...", diff, diff)
    return out.reshape(p.shape[:-2])


def algebraic_connectivity(positions: np.ndarray, adjacency: np.ndarray) -> float:
    """λ2 of the normalized Laplacian of one snapshot (N, 2); 0 for a disconnected graph.
    A single robot counts as connected (returns +inf)."""
    n = len(positions)
    if n < 2:
        return float("inf")
    eigenvalues = np.linalg.eigvalsh(normalized_laplacian(positions, adjacency))
    return float(max(eigenvalues[1], 0.0))


def disconnected(x: np.ndarray, adjacency: np.ndarray) -> np.ndarray:
    """(S,): where λ2 of the normalized Laplacian of x (S, M, 2) is zero. The graph's
    weights are squared distances, so λ2 > 0 exactly where the topology is connected and
    no two neighbours coincide: components first (scipy), eigenvalues only at stations
    where neighbours (nearly) coincide."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    if connected_components(csr_matrix(adjacency), directed=False)[0] > 1:
        return np.ones(len(x), dtype=bool)
    i, j = np.nonzero(np.triu(adjacency, 1))
    touching = (np.linalg.norm(x[:, i] - x[:, j], axis=-1) < 1e-3).any(axis=1)
    out = np.zeros(len(x), dtype=bool)
    if touching.any():
        lap = normalized_laplacian(x[touching], adjacency)
        out[touching] = np.linalg.eigvalsh(lap)[:, 1] <= 1e-9
    return out


def path_lengths(trajectories: np.ndarray) -> np.ndarray:
    """Length of each robot's path; trajectories (T, N, 2) -> (N,)."""
    steps = np.diff(np.asarray(trajectories, dtype=float), axis=0)
    return np.linalg.norm(steps, axis=-1).sum(axis=0)


def total_path_length(trajectories: np.ndarray) -> float:
    """L_total: summed path length of all robots."""
    return float(path_lengths(trajectories).sum())


def min_pairwise_distance(positions: np.ndarray) -> np.ndarray:
    """Smallest robot-robot distance in each snapshot; positions (..., N, 2) -> (...),
    a block of snapshots at a time."""
    p = np.asarray(positions, dtype=float)
    n = p.shape[-2]
    flat = p.reshape(-1, n, 2)
    step = max(1, CHUNK_FLOATS // (3 * n * n + 1))
    eye = np.where(np.eye(n, dtype=bool), np.inf, 0.0)
    out = np.empty(len(flat))
    for k in range(0, len(flat), step):
        block = flat[k:k + step]
        d = np.linalg.norm(block[:, :, None, :] - block[:, None, :, :], axis=-1) + eye
        out[k:k + step] = d.min(axis=(-1, -2))
    return out.reshape(p.shape[:-2])


#: the quantile of the half-steps a large team's pair query takes as its own reach
LONG_STEPS = 0.99


def near_pairs(x: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i < j) of robots that may come within `reach` of each other at a station
    or while moving linearly between stations x (S, N, 2); every other pair stays at
    least `reach` apart throughout. Every pair for teams of up to DENSE_PAIRS; for larger
    ones a k-d tree over the segments' midpoints: two robots within reach on a segment
    have midpoints within reach plus their two half-steps there. The tree is asked for
    pairs within reach plus twice the LONG_STEPS quantile of the half-steps, and each of
    the few longer half-steps for its own neighbours (one leap of a rigid candidate would
    otherwise widen every query); each pair found is kept by its own half-steps."""
    s, n = x.shape[:2]
    if n <= DENSE_PAIRS:
        return np.triu_indices(n, 1)
    from scipy.spatial import cKDTree

    mid = (x[:-1] + x[1:]) / 2 if s > 1 else x
    half = (np.linalg.norm(x[1:] - x[:-1], axis=-1) / 2 if s > 1 else np.zeros((1, n))).reshape(-1)
    longest = float(half.max(initial=0.0))
    usual = float(np.quantile(half, LONG_STEPS))
    # one tree over every segment, each lifted to its own height so none meets another's
    lift = np.repeat(np.arange(len(mid)) * (2.0 * (reach + 2.0 * longest) + 1.0), n)
    points = np.column_stack([mid.reshape(-1, 2), lift])
    tree = cKDTree(points)
    found = tree.query_pairs(reach + 2.0 * usual, output_type="ndarray")
    long = np.flatnonzero(half > usual)
    if long.size:
        balls = tree.query_ball_point(points[long], reach + half[long] + longest)
        counts = np.fromiter(map(len, balls), int, len(balls))
        other = np.fromiter((k for ball in balls for k in ball), int, int(counts.sum()))
        own = np.repeat(long, counts)
        found = np.concatenate([found.reshape(-1, 2), np.column_stack([own, other])[own != other]])
    apart = np.linalg.norm(points[found[:, 0], :2] - points[found[:, 1], :2], axis=1)
    found = found[apart - half[found[:, 0]] - half[found[:, 1]] < reach]
    a, b = found[:, 0] % n, found[:, 1] % n
    key = np.unique(np.minimum(a, b) * n + np.maximum(a, b))
    return key // n, key % n


def swept_pair_distances(x: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Closest approach (S-1, P) of robots i and j (P pairs) moving linearly between
    consecutive stations x (S, N, 2)."""
    d0 = x[:-1, i] - x[:-1, j]
    d1 = x[1:, i] - x[1:, j]
    dd = d1 - d0
    denom = np.einsum("spk,spk->sp", dd, dd)
    tau = np.clip(-np.einsum("spk,spk->sp", d0, dd) / np.maximum(denom, 1e-18), 0.0, 1.0)
    closest = d0 + tau[..., None] * dd
    return np.linalg.norm(closest, axis=-1)


# ---- execution metrics ----------------------------------------------------------------------


def formation_similarity_error(positions: np.ndarray, nominal: np.ndarray,
                               adjacency: np.ndarray) -> float:
    """e_sim of an execution: the mean over samples (T, N, 2) of ||L^(t) - L^_nom||_F^2,
    the whole team treated as one formation at every sample."""
    return float(np.mean(shape_error(positions, nominal, adjacency)))


def body_clearances(world, positions: np.ndarray, robot_radius: float,
                    reach: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Gap between each robot's body and the nearest obstacle or boundary (negative:
    overlap), and the owner index of that nearest thing; positions (..., 2) -> (...).
    Exact where the gap is below `reach`; elsewhere a lower bound above it."""
    p = np.asarray(positions, dtype=float)
    clearance, owner = world.clearance(p.reshape(-1, 2), reach + robot_radius)
    return (clearance - robot_radius).reshape(p.shape[:-1]), owner.reshape(p.shape[:-1])


def min_clearance(world, positions: np.ndarray, robot_radius: float) -> float:
    """The smallest body-to-obstacle-or-boundary gap over all robots and samples."""
    return float(body_clearances(world, positions, robot_radius)[0].min())


def min_separation(positions: np.ndarray, robot_radius: float) -> float:
    """The smallest body-to-body gap between two robots over all samples (T, N, 2)."""
    p = np.asarray(positions, dtype=float)
    if p.shape[-2] < 2:
        return float("inf")
    return float(min_pairwise_distance(p).min() - 2.0 * robot_radius)


def solve_time_stats(solve_times: np.ndarray) -> dict[str, float]:
    """Median, 95th percentile and largest MPC solve time, in milliseconds."""
    t = np.asarray(solve_times, dtype=float).reshape(-1) * 1e3
    if not len(t):
        return {"solve_ms_median": 0.0, "solve_ms_p95": 0.0, "solve_ms_max": 0.0}
    return {"solve_ms_median": float(np.median(t)), "solve_ms_p95": float(np.percentile(t, 95)),
            "solve_ms_max": float(t.max())}


def success_rate(successes) -> float:
    """SR: the percentage of successful episodes."""
    s = np.asarray(list(successes), dtype=bool)
    return float(100.0 * s.mean()) if len(s) else 0.0


def episode_metrics(times: np.ndarray, positions: np.ndarray, *, nominal: np.ndarray,
                    adjacency: np.ndarray, success: bool, contacts: int) -> dict[str, float]:
    """The paper's metrics of one episode from its samples: times (T,), positions (T, N, 2).
    T_tr (the traversal time) is reported for a successful episode only."""
    out = {"e_sim": formation_similarity_error(positions, nominal, adjacency),
           "L_total": total_path_length(positions),
           "T_end": float(times[-1]) if len(times) else 0.0,
           "contacts": float(contacts)}
    if success:
        out["T_tr"] = out["T_end"]
    return out
