"""Refinement plugin `casadi`: the paper's constrained local refiner.

    min  J_track(Π, Π_k) + λ_rep J_rep(Π) + λ_ε ||ε||²
    s.t. g_sep, g_obs, g_seg >= -ε,   ||Π - Π_k||_∞ <= δ_max

solved with CasADi as a sequence of convex QPs (OSQP). Each round linearizes the
constraints at the current plan as half-planes: a robot's segment near an obstacle must
keep both its stations on the far side of the line at distance r + δ from the obstacle's
closest point (which keeps the whole segment clear, the obstacle being convex); a pair
of robots close along a segment must keep their relative position on one side of a line
at distance 2(r + δ) at both stations (which keeps the swept approach clear). Repulsion
is a hinge on the same half-planes out to Θ.refine.repulsion_range. The first and last
stations stay fixed; the trust region is measured from the candidate Π_k.
"""

from __future__ import annotations

import time

import numpy as np

from eflux_core.kernel import interrupts
from eflux_core.kernel.contracts import RefineRequest, RefineResult, Registration, StageContext
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.numerics.geometry import World

ROUNDS = 3              # linearize-and-solve rounds
SEGMENT_SAMPLES = 9     # points per segment used to find its closest approach
CLEARANCE_SLACK = 0.01  # m beyond r + δ (and 2(r + δ)) the half-planes ask for


@hookimpl
def eflux_register_refiners() -> list[Registration]:
    return [Registration("casadi", refine,
                         "CasADi QP refiner: half-plane constraints, trust region, slack")]


def refine(request: RefineRequest, ctx: StageContext) -> RefineResult:
    problem, plan = request.problem, request.plan
    params = ctx.params.refine
    column = {r: k for k, r in enumerate(plan.robots)}
    order = [column[r] for r in problem.team.robot_ids]
    original = plan.array[:, order]
    world = World(problem.workspace, problem.obstacles)
    started = time.perf_counter()
    x, status = original.copy(), "unchanged"
    for _ in range(ROUNDS):
        rows = Constraints.linearize(x, world, problem.team, params)
        if not rows.count:
            status = status if status != "unchanged" else "no active constraints"
            break
        x, status = solve(original, x, rows, params)
        if status != "solved":
            break
    inverse = np.argsort(order)
    refined = plan.with_array(x[:, inverse], note=(plan.note + "; refined").lstrip("; "))
    return RefineResult(plan=refined, status=status, solve_time=time.perf_counter() - started)


class Constraints:
    """Linear constraints a·x >= b (each with a slack) on the flattened positions, and the
    repulsion hinges, in triplet form."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.rows: list[tuple[list[int], list[float], float]] = []
        self.repulsion: list[tuple[list[int], list[float], float]] = []

    @property
    def count(self) -> int:
        return len(self.rows)

    def index(self, station: int, robot: int, axis: int) -> int:
        return (station * self.shape[1] + robot) * 2 + axis

    @classmethod
    def linearize(cls, x: np.ndarray, world: World, team, params) -> Constraints:
        out = cls(x.shape[:2])
        out._obstacles(x, world, team.clearance + CLEARANCE_SLACK, params.repulsion_range)
        out._pairs(x, team.separation + CLEARANCE_SLACK)
        return out

    def _obstacles(self, x: np.ndarray, world: World, clearance: float, reach: float) -> None:
        s, n = x.shape[:2]
        tau = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)
        a, b = x[:-1], x[1:]                                      # (S-1, N, 2)
        samples = a[..., None, :] + tau[:, None] * (b - a)[..., None, :]
        flat = samples.reshape(-1, 2)
        value, owner = world.clearance(flat, reach=clearance + reach + 0.5)
        value = value.reshape(s - 1, n, SEGMENT_SAMPLES)
        owner = owner.reshape(s - 1, n, SEGMENT_SAMPLES)
        worst = value.argmin(axis=2)
        k_idx, i_idx = np.nonzero(np.take_along_axis(value, worst[..., None], 2)[..., 0]
                                  < clearance + reach)
        if not len(k_idx):
            return
        w = worst[k_idx, i_idx]
        points = samples[k_idx, i_idx, w]
        owners = owner[k_idx, i_idx, w]
        closest = world.closest_points(points, owners)
        inside = value[k_idx, i_idx, w] < 0
        direction = np.where(inside[:, None], closest - points, points - closest)
        normal = direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
        offset = np.einsum("ij,ij->i", normal, closest)
        for k, i, nv, off in zip(k_idx, i_idx, normal, offset):
            for station in (k, k + 1):
                cols = [self.index(station, i, 0), self.index(station, i, 1)]
                self.rows.append((cols, [nv[0], nv[1]], off + clearance))
                self.repulsion.append((cols, [nv[0], nv[1]], off + clearance + reach))

    def _pairs(self, x: np.ndarray, separation: float) -> None:
        s, n = x.shape[:2]
        if n < 2:
            return
        i, j = np.triu_indices(n, 1)
        d0 = x[:-1, i] - x[:-1, j]
        d1 = x[1:, i] - x[1:, j]
        dd = d1 - d0
        tau = np.clip(-np.einsum("spk,spk->sp", d0, dd) /
                      np.maximum(np.einsum("spk,spk->sp", dd, dd), 1e-18), 0.0, 1.0)
        closest = d0 + tau[..., None] * dd
        dist = np.linalg.norm(closest, axis=-1)
        ks, ps = np.nonzero(dist < separation + 0.1)
        for k, p in zip(ks, ps):
            v = closest[k, p] if dist[k, p] > 1e-6 else d0[k, p]
            nv = v / max(np.linalg.norm(v), 1e-12)
            for station in (k, k + 1):
                cols = [self.index(station, i[p], 0), self.index(station, i[p], 1),
                        self.index(station, j[p], 0), self.index(station, j[p], 1)]
                self.rows.append((cols, [nv[0], nv[1], -nv[0], -nv[1]], separation))


def solve(original: np.ndarray, current: np.ndarray, rows: Constraints, params
          ) -> tuple[np.ndarray, str]:
    """One convex QP over positions, hinge variables t and slacks ε."""
    import casadi as ca

    n_x = original.size
    n_t, n_e = len(rows.repulsion), rows.count
    size = n_x + n_t + n_e
    r_idx, c_idx, vals, lba = [], [], [], []
    for r, (cols, coef, bound) in enumerate(rows.rows):      # a·x + ε >= b
        r_idx += [r] * (len(cols) + 1)
        c_idx += cols + [n_x + n_t + r]
        vals += coef + [1.0]
        lba.append(bound)
    base = rows.count
    for r, (cols, coef, bound) in enumerate(rows.repulsion):  # a·x + t >= b
        r_idx += [base + r] * (len(cols) + 1)
        c_idx += cols + [n_x + r]
        vals += coef + [1.0]
        lba.append(bound)
    n_rows = base + n_t
    a = ca.DM.triplet(r_idx, c_idx, ca.DM(vals), n_rows, size)
    weights = np.concatenate([np.ones(n_x), np.full(n_t, params.repulsion_weight),
                              np.full(n_e, params.slack_weight)])
    h = ca.DM(ca.Sparsity.diag(size), 2.0 * weights)
    flat = original.reshape(-1)
    g = np.concatenate([-2.0 * flat, np.zeros(n_t + n_e)])
    lbx = np.concatenate([flat - params.trust_region, np.zeros(n_t + n_e)])
    ubx = np.concatenate([flat + params.trust_region, np.full(n_t + n_e, np.inf)])
    fixed = np.r_[0:original.shape[1] * 2, n_x - original.shape[1] * 2:n_x]
    lbx[fixed] = ubx[fixed] = flat[fixed]
    solver = ca.conic("refine", "osqp", {"h": h.sparsity(), "a": a.sparsity()},
                      {"osqp": {"verbose": False, "max_iter": params.max_iterations * 20,
                                "eps_abs": 1e-6, "eps_rel": 1e-6, "polish": True},
                       "error_on_fail": False})
    x0 = np.concatenate([current.reshape(-1), np.zeros(n_t + n_e)])
    with interrupts.native():  # the solve and the reading of its result
        sol = solver(h=h, g=g, a=a, lba=np.array(lba), uba=np.full(n_rows, np.inf), lbx=lbx,
                     ubx=ubx, x0=x0)
        stats = solver.stats()
        x = np.asarray(sol["x"]).reshape(-1)[:n_x].reshape(original.shape)
    ok = bool(stats.get("success", False))
    if not np.isfinite(x).all():
        return current, "failed: non-finite solution"
    return x, "solved" if ok else f"failed: {stats.get('return_status', 'unknown')}"
