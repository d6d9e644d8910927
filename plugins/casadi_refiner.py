"""Refinement plugin `casadi`: the paper's constrained local refiner.

    min  J_track(Π, Π_k) + λ_rep J_rep(Π) + λ_ε ||ε||²
    s.t. g_sep, g_obs, g_seg >= -ε,   ||Π - Π_k||_∞ <= δ_max

solved with CasADi as a sequence of convex QPs (OSQP; DAQP in blocks). Each round
linearizes the constraints at the current plan as half-planes: a robot's segment near an
obstacle part must keep both its stations on the far side of the line at distance r + δ
from the nearest part's closest point (which keeps the whole segment clear of it, the
part being convex; above DENSE_PAIRS robots, or where one line per segment leaves the plan
inadmissible, a line for every part near the segment); a
pair of robots close along a segment must keep their relative position on one side of a
line at distance 2(r + δ) at both stations (which keeps the swept approach clear).
Repulsion is a hinge on the same half-planes out to Θ.refine.repulsion_range. The first
and last stations stay fixed; the trust region is measured from the candidate Π_k. While
blocking violations remain and the validator's score falls, the refined plan is refined
again (PASSES in all: linearized afresh, with the robots its violations name, still
within δ_max of Π_k); a pass that did not lower the score is tried again with the pairs
close in one round kept in the next (above DENSE_PAIRS robots, kept first and dropped on
the second try). In plans of more than WHOLE_PLAN waypoints only
those near the blocking violations move (the robots they name over their stations and a
few more, and the robots next to them), so the problem stays small for teams of 32;
smaller plans are refined whole. Above DENSE_PAIRS robots the QP is solved in blocks:
the sets of rows that share a variable, each a few neighbours at one station.
"""

from __future__ import annotations

import time

import numpy as np
from attrs import frozen

from eflux_core.kernel import interrupts
from eflux_core.kernel.contracts import RefineRequest, RefineResult, Registration, StageContext
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.numerics.geometry import World
from eflux_core.numerics.metrics import DENSE_PAIRS, near_pairs

ROUNDS = 3              # linearize-and-solve rounds
SEGMENT_SAMPLES = 9     # points per segment used to find its closest approach
NEAR_OWNERS = 3         # obstacle parts (or the boundary) per sample a large team's row may name
CLEARANCE_SLACK = 0.01  # m beyond r + δ (and 2(r + δ)) the half-planes ask for
FIXED_MARGIN = 1e-3     # m beyond a fixed station's pair distance asked of the moving end
WINDOW = 4              # stations either side of a violation the refiner may move
NEIGHBOURHOOD = 0.8     # m: robots this close to a violating one may move with it
WHOLE_PLAN = 2000       # waypoints up to which a plan is refined whole
#: passes over the refined plan, each from where the last ended (within δ_max of Π_k) while
#: the validator's score falls: the last blocking violations of a large team often need a
#: second look, at the robots they name then
PASSES = 6
#: the violations a half-plane for every near obstacle part can mend (no other kind: a
#: small team whose refinement ends with none of these left is not refined again)
OBSTACLE_KINDS = ("obstacle_clearance", "segment_clearance", "boundary")
#: OSQP's (absolute, relative) tolerance for the whole QP of a small team
WHOLE_TOLERANCE = (1e-6, 1e-6)
#: variables up to which a block of a large team's QP goes to DAQP, whose dense
#: factorization of a block of 52,000 (256 robots of a degenerate candidate piled up at
#: one station, every pair of them close) ran out of memory; larger blocks go to OSQP
DAQP_VARIABLES = 4000
#: OSQP's iteration limit and (absolute, relative) tolerance for such a block, as for a
#: station's QP before DAQP
LARGE_BLOCK = (4000, (1e-5, 1e-5))


@hookimpl
def eflux_register_refiners() -> list[Registration]:
    return [Registration("casadi", refine,
                         "CasADi QP refiner: half-plane constraints, trust region, slack")]


def refine(request: RefineRequest, ctx: StageContext) -> RefineResult:
    problem, plan = request.problem, request.plan
    params = ctx.params.refine
    column = {r: k for k, r in enumerate(plan.robots)}
    order = [column[r] for r in problem.team.robot_ids]
    inverse = np.argsort(order)
    world = World(problem.workspace, problem.obstacles)
    started = time.perf_counter()
    candidate = plan.array[:, order]
    every_part = candidate.shape[1] > DENSE_PAIRS
    x, verdict, status = _passes(candidate, candidate, request.verdict, world, problem.team,
                                 params, every_part, lambda a: request.validator.validate(
                                     plan.with_array(a[:, inverse])))
    if not verdict.admissible and not every_part and any(
            v.kind in OBSTACLE_KINDS for v in verdict.blocking_violations):
        # a segment squeezed between two parts may be pushed off each into the other in
        # turn; a row for every near part holds it off both, but is kept only where it
        # makes the plan admissible: as the default it changed tested replans for the worse
        y, y_verdict, again = _passes(candidate, x, verdict, world, problem.team, params,
                                      True, lambda a: request.validator.validate(
                                          plan.with_array(a[:, inverse])))
        if y_verdict.admissible:
            x, status = y, again
    refined = plan.with_array(x[:, inverse], note=(plan.note + "; refined").lstrip("; "))
    return RefineResult(plan=refined, status=status, solve_time=time.perf_counter() - started)


def _passes(candidate: np.ndarray, x: np.ndarray, verdict, world: World, team, params,
            every_part: bool, validate) -> tuple[np.ndarray, object, str]:
    """Up to PASSES passes from `x` while the score falls: the refined plan, its verdict
    and the last solver status. A pass that did not lower the score is tried again with
    the pairs of one round remembered in the next; a large team's passes remember first,
    since without the rows its first pass pushed robots into neighbours that had none
    (128 on the challenge map: 99 blocking violations to 163, then the pass again)."""
    status = "unchanged"
    tries = (True, False) if x.shape[1] > DENSE_PAIRS else (False, True)
    for _ in range(PASSES):
        active = active_entries(verdict, team.robot_ids, x)
        for remember in tries:
            moved, status = _rounds(candidate, x, world, team, params, active, every_part,
                                    remember)
            if moved is x:
                break
            moved_verdict = validate(moved)
            if moved_verdict.score < verdict.score:
                break
        if moved is x or moved_verdict.score >= verdict.score:
            break
        x, verdict = moved, moved_verdict
        if verdict.admissible:
            break
    return x, verdict, status


def _rounds(candidate: np.ndarray, start: np.ndarray, world: World, team, params,
            active: np.ndarray, every_part: bool,
            remember: bool = False) -> tuple[np.ndarray, str]:
    """One pass from `start`: ROUNDS of linearizing and solving, the objective and the
    trust region always measured from the candidate Π_k. An inaccurate OSQP solution is
    kept (the validator judges it) and linearized again; `start` itself when nothing
    could be solved. With `remember` (see `_passes` for when), a pair close in one round
    keeps its half-plane in the next (linearized afresh) even where it has moved apart:
    else the next solve, free of it, may take the pair back where it was, and the rounds
    swing between the two. Not always: the extra rows cost refinements that need none."""
    x, status = start, "unchanged"
    remembered = np.zeros(0, dtype=np.int64)
    for _ in range(ROUNDS):
        rows = Constraints.linearize(x, world, team, params, active, remembered, every_part)
        remembered = rows.pair_keys if remember else remembered
        if not rows.count:
            status = status if status != "unchanged" else "no active constraints"
            break
        solved, status = solve(candidate, x, rows, params, active)
        if solved is x:
            break
        x = solved
        if status not in ("solved", "failed: solved inaccurate"):
            break
    return x, status


def active_entries(verdict, robots: tuple[str, ...], x: np.ndarray) -> np.ndarray:
    """(S, N): the waypoints the refiner may move: those of the robots a blocking
    violation names, over its stations and WINDOW more either side, and of the robots
    within NEIGHBOURHOOD of them there (so they can make room); never the first or last
    station. A violation naming no robot (progress, direction) frees every robot there.
    Refining only these keeps the problem small for large teams; the rest stays fixed.
    Plans of up to WHOLE_PLAN waypoints are refined whole (every waypoint may move)."""
    s, n = x.shape[:2]
    if s * n <= WHOLE_PLAN:
        mask = np.ones((s, n), dtype=bool)
        mask[0] = mask[-1] = False
        return mask
    mask = np.zeros((s, n), dtype=bool)
    index = {r: k for k, r in enumerate(robots)}
    for v in verdict.blocking_violations:
        if v.stations is not None:
            first, last = v.stations
        elif v.segments is not None:
            first, last = v.segments[0], v.segments[1] + 1
        else:
            first, last = 0, s - 1
        rows = slice(max(first - WINDOW, 0), min(last + WINDOW, s - 1) + 1)
        who = [index[r] for r in v.robots if r in index] or list(range(n))
        mask[rows, who] = True
    if n > 1 and mask.any():
        mask |= _beside(x, mask)
    mask[0] = mask[-1] = False
    return mask


def _beside(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(S, N): waypoints within NEIGHBOURHOOD of a masked one at the same station, from
    one k-d tree over the stations that hold a masked waypoint (each lifted to its own
    height), so a large team never builds its (S, N, N) distances."""
    from scipy.spatial import cKDTree

    n = x.shape[1]
    rows = np.flatnonzero(mask.any(axis=1))
    lift = np.repeat(np.arange(len(rows)) * (2.0 * NEIGHBOURHOOD + 1.0), n)
    points = np.column_stack([x[rows].reshape(-1, 2), lift])
    pairs = cKDTree(points).query_pairs(NEIGHBOURHOOD, output_type="ndarray")
    flat = mask[rows].reshape(-1)
    out = np.zeros(len(flat), dtype=bool)
    out[pairs[:, 0][flat[pairs[:, 1]]]] = True
    out[pairs[:, 1][flat[pairs[:, 0]]]] = True
    full = np.zeros_like(mask)
    full[rows] = out.reshape(len(rows), n)
    return full


@frozen
class Rows:
    """Rows a·x >= b of up to four coefficients each on the flattened positions (column
    -1: none)."""

    cols: np.ndarray    # (R, 4) int
    coef: np.ndarray    # (R, 4)
    bound: np.ndarray   # (R,)

    @classmethod
    def of(cls, *parts: Rows) -> Rows:
        """The rows of `parts` in turn (none: no rows)."""
        if not parts:
            return cls(np.zeros((0, 4), dtype=np.int64), np.zeros((0, 4)), np.zeros(0))
        return cls(*(np.concatenate([getattr(p, name) for p in parts])
                     for name in ("cols", "coef", "bound")))

    def __len__(self) -> int:
        return len(self.bound)


def _padded(cols: np.ndarray, coef: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two-coefficient rows as four (the last two unused)."""
    return (np.column_stack([cols, np.full((len(cols), 2), -1)]),
            np.column_stack([coef, np.zeros((len(coef), 2))]))


class Constraints:
    """Linear constraints a·x >= b (each with a slack) on the flattened positions, and the
    repulsion hinges, as Rows."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.rows = Rows.of()
        self.repulsion = Rows.of()
        #: (segment k, robot i, robot j) of every pair row, as k N² + i N + j
        self.pair_keys = np.zeros(0, dtype=np.int64)

    @property
    def count(self) -> int:
        return len(self.rows)

    def index(self, station, robot, axis):
        """The flat coordinate of a waypoint's axis (arrays broadcast)."""
        return (station * self.shape[1] + robot) * 2 + axis

    @classmethod
    def linearize(cls, x: np.ndarray, world: World, team, params, active: np.ndarray,
                  remembered: np.ndarray | None = None,
                  every_part: bool | None = None) -> Constraints:
        """The half-planes at x; pair rows for the pairs close along a segment and for
        the `remembered` ones (pair keys of the round before), wherever they are now.
        `every_part` (by default for teams above DENSE_PAIRS): see `_obstacles`."""
        every_part = x.shape[1] > DENSE_PAIRS if every_part is None else every_part
        out = cls(x.shape[:2])
        moving = active[:-1] | active[1:]                          # (S-1, N) segments
        obstacle_rows, out.repulsion = out._obstacles(
            x, world, team.clearance + CLEARANCE_SLACK, params.repulsion_range, moving,
            every_part)
        pair_rows = out._pairs(x, team.separation + CLEARANCE_SLACK, active,
                               np.zeros(0, dtype=np.int64) if remembered is None else remembered)
        out.rows = Rows.of(obstacle_rows, pair_rows)
        return out

    def _obstacles(self, x: np.ndarray, world: World, clearance: float, reach: float,
                   moving: np.ndarray, every_part: bool) -> tuple[Rows, Rows]:
        """A half-plane per moving segment within `clearance + reach` of an owner (convex
        part or the boundary), at its worst sample against the owner nearest there; with
        `every_part` (teams above DENSE_PAIRS), one per owner within reach, at the sample
        closest to it, so a segment between two owners is held off both in one solve
        instead of being pushed off each into the other in turn. Small teams take these
        rows only where the one row leaves the plan inadmissible (`refine`). The rows,
        and the repulsion hinges on the same lines."""
        tau = np.linspace(0.0, 1.0, SEGMENT_SAMPLES)
        k_all, i_all = np.nonzero(moving)
        if not len(k_all):
            return Rows.of(), Rows.of()
        a, b = x[k_all, i_all], x[k_all + 1, i_all]               # (M, 2)
        samples = (a[:, None, :] + tau[:, None] * (b - a)[:, None, :]).reshape(-1, 2)
        near = NEAR_OWNERS if every_part else 1
        owners, gaps = world.nearest_owners(samples, near, clearance + reach)
        sample = np.repeat(np.arange(len(samples)), near)
        owner, gap = owners.reshape(-1), gaps.reshape(-1)
        hit = gap < clearance + reach
        sample, owner, gap = sample[hit], owner[hit], gap[hit]
        if not len(sample):
            return Rows.of(), Rows.of()
        segment = sample // SEGMENT_SAMPLES
        key = owner if every_part else np.zeros_like(owner)        # rows per segment
        order = np.lexsort((gap, key, segment))                    # worst sample first
        segment, owner, sample, key = segment[order], owner[order], sample[order], key[order]
        first = np.ones(len(segment), dtype=bool)
        first[1:] = (segment[1:] != segment[:-1]) | (key[1:] != key[:-1])
        segment, owner, points = segment[first], owner[first], samples[sample[first]]
        closest = world.closest_points(points, owner)
        inside = world.owner_distances(points, owner) < 0
        direction = np.where(inside[:, None], closest - points, points - closest)
        normal = direction / np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
        offset = np.einsum("ij,ij->i", normal, closest)
        k, i = k_all[segment], i_all[segment]
        station = np.column_stack([k, k + 1]).reshape(-1)          # both ends, in turn
        robot = np.repeat(i, 2)
        cols, coef = _padded(np.column_stack([self.index(station, robot, 0),
                                              self.index(station, robot, 1)]),
                             np.repeat(normal, 2, axis=0))
        bound = np.repeat(offset, 2)
        return (Rows(cols, coef, bound + clearance),
                Rows(cols, coef, bound + clearance + reach))

    def _pairs(self, x: np.ndarray, separation: float, active: np.ndarray,
               remembered: np.ndarray) -> Rows:
        s, n = x.shape[:2]
        if n < 2:
            return Rows.of()
        i, j = near_pairs(x, separation + 0.1)
        if remembered.size:
            keys = np.union1d(i * n + j, remembered % (n * n))
            i, j = keys // n, keys % n
        d0 = x[:-1, i] - x[:-1, j]
        d1 = x[1:, i] - x[1:, j]
        dd = d1 - d0
        tau = np.clip(-np.einsum("spk,spk->sp", d0, dd) /
                      np.maximum(np.einsum("spk,spk->sp", dd, dd), 1e-18), 0.0, 1.0)
        closest = d0 + tau[..., None] * dd
        dist = np.linalg.norm(closest, axis=-1)
        pair_active = active[:, i] | active[:, j]                     # (S, P) the pair moves
        close = (dist < separation + 0.1) & (pair_active[:-1] | pair_active[1:])
        ks, ps = np.nonzero(close)
        self.pair_keys = (ks * n + i[ps]) * n + j[ps]
        if remembered.size:
            close[remembered // (n * n), np.searchsorted(i * n + j, remembered % (n * n))] = True
            ks, ps = np.nonzero(close)
        moves = np.column_stack([pair_active[ks, ps], pair_active[ks + 1, ps]])
        normal, bound = _pair_lines(closest[ks, ps], d0[ks, ps], d1[ks, ps], separation, moves)
        station = np.column_stack([ks, ks + 1])[moves]             # a fixed end keeps what it has
        row = np.nonzero(moves)[0]
        a, b = i[ps[row]], j[ps[row]]
        cols = np.column_stack([self.index(station, a, 0), self.index(station, a, 1),
                                self.index(station, b, 0), self.index(station, b, 1)])
        nv = normal[row]
        return Rows(cols, np.column_stack([nv, -nv]), bound[row])


def _pair_lines(closest: np.ndarray, d0: np.ndarray, d1: np.ndarray, separation: float,
                moves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lines (P, 2) normals and (P,) distances that pairs' relative positions keep to
    along a segment, asked of the moving ends: at the closest approach, `separation` from
    it; or, where one end is fixed (the start, the goal, a station the refiner does not
    move), square to the pair there and FIXED_MARGIN beyond where it stands (at most
    `separation`), so the whole segment keeps the fixed end's distance. A formation whose
    neighbours start or end exactly 2(r + δ) apart can then still turn on its first or
    last segment; a line at the closest approach plus the slack would ask the fixed end
    for more than it has."""
    fixed = np.where(moves[:, :1], d1, d0)
    length = np.linalg.norm(fixed, axis=1)
    use_fixed = ~moves.all(axis=1) & (length > 1e-6)
    v = np.where((np.linalg.norm(closest, axis=1) > 1e-6)[:, None], closest, d0)
    v_length = np.maximum(np.linalg.norm(v, axis=1), 1e-12)
    normal = np.where(use_fixed[:, None], fixed / np.maximum(length, 1e-12)[:, None],
                      v / v_length[:, None])
    bound = np.where(use_fixed, np.minimum(separation, length + FIXED_MARGIN), separation)
    return normal, bound


def solve(original: np.ndarray, current: np.ndarray, rows: Constraints, params,
          active: np.ndarray) -> tuple[np.ndarray, str]:
    """The convex QP over the active waypoints (the others fixed where they are), hinge
    variables t and slacks ε. A large team's QP falls apart into blocks that share no
    variable (`_in_blocks`): each is solved on its own, and a waypoint in no row keeps
    Π_k."""
    qp = _Problem.assemble(original, current, rows, params, active)
    large = active.shape[1] > DENSE_PAIRS
    if large:
        moved, status = _in_blocks(qp)
    else:
        moved, status = qp.solve_block(*qp.whole(), params.max_iterations * 20)
    moved = moved[:qp.n_x]
    if not np.isfinite(moved).all():
        return current, "failed: non-finite solution"
    out = current.reshape(-1).copy()
    out[qp.free] = moved
    return out.reshape(original.shape), status


def _in_blocks(qp: _Problem) -> tuple[np.ndarray, str]:
    """The QP block by block, each with DAQP's dual active set: exact where OSQP on a
    station's QP of 128 robots took 1,000-4,000 iterations and still left rows 1-4 mm
    short; a block of more than DAQP_VARIABLES (DAQP is dense) with OSQP. A block whose
    QP fails does not stop the others' rounds: its last iterate is kept (to be
    linearized again), or, where not finite, where it stands."""
    solution = np.clip(qp.target, qp.lbx, qp.ubx)
    solved = True
    for variables, constraints in qp.blocks():
        large = len(variables) > DAQP_VARIABLES
        moved, status = qp.solve_block(variables, constraints, *(LARGE_BLOCK if large else ()))
        solution[variables] = moved if np.isfinite(moved).all() else qp.x0[variables]
        solved = solved and status == "solved"
    return solution, "solved" if solved else "failed: solved inaccurate"


@frozen
class _Problem:
    """min Σ w (z - target)² s.t. lba <= A z, lbx <= z <= ubx over z = (moved coordinates,
    hinges t, slacks ε), A in triplets; the station of every variable and row, so the
    problem splits where the stations do."""

    n_x: int
    free: np.ndarray             # the flat plan coordinates z[:n_x] stand for
    r_idx: np.ndarray
    c_idx: np.ndarray
    vals: np.ndarray
    lba: np.ndarray
    weights: np.ndarray
    target: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    x0: np.ndarray

    @classmethod
    def assemble(cls, original: np.ndarray, current: np.ndarray, rows: Constraints, params,
                 active: np.ndarray) -> _Problem:
        free = np.flatnonzero(np.repeat(active.reshape(-1), 2))   # flat coordinates moved
        column = np.full(original.size, -1)
        column[free] = np.arange(len(free))
        fixed = current.reshape(-1)
        n_x, n_t, n_e = len(free), len(rows.repulsion), rows.count
        cols = np.concatenate([rows.rows.cols, rows.repulsion.cols])
        coef = np.concatenate([rows.rows.coef, rows.repulsion.coef])
        lba = np.concatenate([rows.rows.bound, rows.repulsion.bound])
        used = cols >= 0
        flat_cols = np.where(used, cols, 0)
        variable = np.where(used, column[flat_cols], -1)          # -1: fixed or none
        # a fixed coordinate's term moves to the bound
        lba = lba - np.where(used & (variable < 0), coef * fixed[flat_cols], 0.0).sum(axis=1)
        r, k = np.nonzero(variable >= 0)
        count = len(lba)
        own = np.where(np.arange(count) < n_e, n_x + n_t + np.arange(count),
                       n_x + np.arange(count) - n_e)               # each row's slack or hinge
        r_idx = np.concatenate([r, np.arange(count)])
        c_idx = np.concatenate([variable[r, k], own])
        vals = np.concatenate([coef[r, k], np.ones(count)])
        flat = original.reshape(-1)[free]
        zeros = np.zeros(n_t + n_e)
        return cls(
            n_x=n_x, free=free, r_idx=r_idx, c_idx=c_idx, vals=vals, lba=lba,
            weights=np.concatenate([np.ones(n_x), np.full(n_t, params.repulsion_weight),
                                    np.full(n_e, params.slack_weight)]),
            target=np.concatenate([flat, zeros]),
            lbx=np.concatenate([flat - params.trust_region, zeros]),
            ubx=np.concatenate([flat + params.trust_region, np.full(n_t + n_e, np.inf)]),
            x0=np.concatenate([current.reshape(-1)[free], zeros]))

    def whole(self) -> tuple[np.ndarray, np.ndarray]:
        return np.arange(len(self.target)), np.arange(len(self.lba))

    def blocks(self):
        """(variables, rows) of every set of rows that share variables, through their
        triplets (no row couples two stations, and at a station rows couple only robots
        close to each other): independent QPs, solved one by one. A variable in no row
        is in no block."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        n_rows, n_vars = len(self.lba), len(self.target)
        incidence = coo_matrix((np.ones(len(self.r_idx)), (self.r_idx, n_rows + self.c_idx)),
                               shape=(n_rows + n_vars,) * 2)
        _, label = connected_components(incidence, directed=False)
        row_label, variable_label = label[:n_rows], label[n_rows:]
        used = np.zeros(n_vars, dtype=bool)
        used[self.c_idx] = True
        variables = np.flatnonzero(used)
        by_rows = np.argsort(row_label, kind="stable")
        by_variables = variables[np.argsort(variable_label[variables], kind="stable")]
        row_split = np.flatnonzero(np.diff(row_label[by_rows])) + 1
        variable_split = np.flatnonzero(np.diff(variable_label[by_variables])) + 1
        yield from zip(np.split(by_variables, variable_split), np.split(by_rows, row_split))

    def solve_block(self, variables: np.ndarray, constraints: np.ndarray,
                    iterations: int | None = None,
                    tolerance: tuple[float, float] = WHOLE_TOLERANCE) -> tuple[np.ndarray, str]:
        """The QP restricted to `variables` and `constraints` (no other variable appears in
        those rows): its solution and status, from OSQP within `iterations` and
        `tolerance` (its solution may be inaccurate), or from DAQP without them. Where
        Π_k itself meets every row, it is the solution and no solver is built."""
        import casadi as ca

        local = np.full(len(self.target), -1)
        local[variables] = np.arange(len(variables))
        row_local = np.full(len(self.lba), -1)
        row_local[constraints] = np.arange(len(constraints))
        keep = row_local[self.r_idx] >= 0
        size, n_rows = len(variables), len(constraints)
        nearest = np.clip(self.target[variables], self.lbx[variables], self.ubx[variables])
        row_values = np.bincount(row_local[self.r_idx[keep]],
                                 self.vals[keep] * nearest[local[self.c_idx[keep]]], n_rows)
        if (row_values >= self.lba[constraints]).all():
            return nearest, "solved"
        a = ca.DM.triplet(row_local[self.r_idx[keep]].tolist(),
                          local[self.c_idx[keep]].tolist(), ca.DM(self.vals[keep]),
                          n_rows, size)
        weights = self.weights[variables]
        h = ca.DM(ca.Sparsity.diag(size), 2.0 * weights)
        options = {} if iterations is None else {"osqp": {
            "verbose": False, "max_iter": iterations, "eps_abs": tolerance[0],
            "eps_rel": tolerance[1], "polish": True}}
        solver = ca.conic("refine", "daqp" if iterations is None else "osqp",
                          {"h": h.sparsity(), "a": a.sparsity()},
                          {**options, "error_on_fail": False})
        try:
            with interrupts.native():  # the solve and the reading of its result
                sol = solver(h=h, g=-2.0 * weights * self.target[variables], a=a,
                             lba=self.lba[constraints], uba=np.full(n_rows, np.inf),
                             lbx=self.lbx[variables], ubx=self.ubx[variables],
                             x0=self.x0[variables])
                stats = solver.stats()
                moved = np.asarray(sol["x"]).reshape(-1)
        except RuntimeError as error:  # the solver's own failure (memory): this block stays
            return self.x0[variables], f"failed: {str(error).splitlines()[-1][:80]}"
        status = ("solved" if stats.get("success", False)
                  else f"failed: {stats.get('return_status', 'unknown')}")
        return moved, status
