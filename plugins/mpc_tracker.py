"""The built-in tracker `mpc`: one nonlinear MPC per robot on unicycle kinematics.

Each robot solves, at the control rate (10 Hz), a 12-step problem over its controls
u_k = (v_k, ω_k), its states x_k = (p_k, θ_k) following from the measured state by RK4
integration of the unicycle (single shooting):

    min  Σ_k  w_p ||p_k - r_k||² + w_θ (1 - cos(θ_k - θ^r_k))
            + w_u ((v_k - v^r_k)² + ω_k²) + w_s ||u_k - u_{k-1}||²
            + w_a Σ_e max(0, d_o - dist(p_k, e))² + w_a Σ_j max(0, d_n - ||p_k - q_j,k||)²
    s.t. |v_k| <= v_max,  |ω_k| <= ω_max,  |v_k - v_{k-1}| <= a_max Δt

The decision variables are the speed increments Δv_k = v_k - v_{k-1} and the turn
rates ω_k, so the acceleration and turn-rate limits are simple bounds and only the speed
limit is a (linear) constraint.

r_k, θ^r_k, v^r_k come from the robot's own reference; e are the nearest obstacle and
boundary edges (exact point-segment distance, active within d_o = r + avoidance_range of
the centre, i.e. within avoidance_range of the body); q_j,k are the neighbours' latest
broadcast positions, predicted to move with the team (shifted by the robot's own
reference motion r_k - r(t)), active within d_n = 2r + avoidance_range. Treating
neighbours as standing still instead makes every robot brake for the one ahead of it in
a column. The avoidance is short range on purpose: the plan is already collision free;
the term is redundancy against tracking errors.

Solver choices, all measured (see benchmarks/bench_tracking.py):
- The cost is a sum of squares, so sqpmethod gets the Gauss-Newton Hessian 2JᵀJ:
  positive semi-definite by construction, so no convexification is needed. (CasADi
  3.8.2's eigen-clip convexification aborts with no status whenever the Hessian is
  already positive definite; regularization densifies the QP.)
- Single shooting over bounded increments: every SQP iterate is a feasible control
  sequence, and the QPs have no two constraints on the same variable to cycle on. A
  solve that stops at its iteration limit still descended from the warm start; its first
  control is used (Θ.tracking.accept_inexact), in the manner of real-time-iteration MPC.
  With multiple shooting, or with the acceleration limit as a constraint on v, Gauss-
  Newton SQP stalled whenever a robot was a metre or more off its reference.
- The NLP is built once per shape and thread and shared by every tracker of that shape
  running on the thread; each tracker keeps its own warm start, the previous solution
  shifted by one step, or a pursuit rollout after a failure.

A solve that fails (an error, a non-finite result, or an inexact result when those are
not accepted), or is given a non-finite state falls back to braking at a_max; the command
says which. So does a solve slower than Θ.tracking.late_after, but only in real time (a
tracker process, whose world does not wait for it): in a lock-step simulation the result
depends on the seed alone, never on the machine's load.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
from attrs import frozen

from eflux_core.kernel import interrupts
from eflux_core.kernel.contracts import Registration, StageContext, TrackerRequest
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.execution import TrackerCommand
from eflux_core.numerics.geometry import edges_of

#: Obstacle and boundary edges each MPC considers (the nearest ones).
EDGE_SLOTS = 4
#: Neighbours each MPC considers (the nearest ones).
NEIGHBOUR_SLOTS = 4
#: Where unused slots are put: far beyond any activation distance.
FAR = 1.0e4
#: Per-step reference values: x, y, cos θ, sin θ, v.
REF_WIDTH = 5
#: Solver statuses whose (feasible, improved) last iterate may be used.
INEXACT = ("Maximum_Iterations_Exceeded", "Search_Direction_Becomes_Too_Small")
#: Iteration limit of each QP inside the SQP; a QP that needs more is cycling.
QP_ITERATIONS = 100


@hookimpl
def eflux_register_trackers() -> list[Registration]:
    return [Registration("mpc", track,
                         "one nonlinear MPC per robot on unicycle kinematics (CasADi sqpmethod "
                         "+ qrqp), soft short-range avoidance of obstacles and neighbours, "
                         "braking fallback")]


def track(request: TrackerRequest, ctx: StageContext) -> MpcTracker:
    return make_tracker(request.robot_id, request.problem, ctx, real_time=request.real_time)


def make_tracker(robot_id: str, problem, ctx=None, *, real_time: bool = False) -> MpcTracker:
    return MpcTracker(robot_id, problem, real_time=real_time)


# ---- the NLP, built once per shape ----------------------------------------------------------


@frozen
class MpcShape:
    """What fixes the structure of the NLP; everything else is a parameter of the solve."""

    horizon: int
    dt: float
    edge_slots: int
    neighbour_slots: int
    solver: str
    max_iterations: int

    @property
    def n_w(self) -> int:
        return 2 * self.horizon

    @property
    def n_p(self) -> int:
        return (3 + 2 + len(WEIGHTS) + 2 + REF_WIDTH * self.horizon + 4 * self.edge_slots
                + 2 * self.neighbour_slots)


#: The weights (as square roots: they scale residuals) and activation distances passed to
#: every solve, in this order.
WEIGHTS = ("position", "heading", "control", "smoothness", "avoidance", "edge_range",
           "neighbour_range")


def _unicycle_rk4(ca, x, u, dt):
    def f(s):
        return ca.vertcat(u[0] * ca.cos(s[2]), u[0] * ca.sin(s[2]), u[1])

    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _segment_distance(ca, p, a, b):
    ab = b - a
    f = ca.fmin(ca.fmax(ca.dot(p - a, ab) / (ca.dot(ab, ab) + 1e-12), 0), 1)
    d = p - a - f * ab
    return ca.sqrt(ca.dot(d, d) + 1e-8)


_PER_THREAD = threading.local()


def solver_for(shape: MpcShape):
    """The solver of this shape for the calling thread. A CasADi Function keeps its work
    memory inside, so two threads must not call the same one; trackers that run
    concurrently (the simulator steps robots in parallel, as real robots compute) each
    use their thread's copy."""
    solvers = getattr(_PER_THREAD, "solvers", None)
    if solvers is None:
        solvers = _PER_THREAD.solvers = {}
    if shape not in solvers:
        solvers[shape] = build_solver(shape)
    return solvers[shape]


def build_solver(shape: MpcShape):
    """The NLP solver for one shape. Variables w = [Δv_0, ω_0, Δv_1, ω_1, ...],
    constraints g = [v_0, v_1, ...]; the parameters are laid out as
    `MpcTracker._parameters` writes them."""
    import casadi as ca

    n = shape.horizon
    w = ca.SX.sym("w", shape.n_w)
    p = ca.SX.sym("p", shape.n_p)
    controls = ca.reshape(w, 2, n)
    x0, u_prev = p[0:3], p[3:5]
    k = 5 + len(WEIGHTS)
    wp, wh, wu, ws, wa = (p[5 + i] for i in range(5))  # square roots of the weights
    d_o, d_n = p[10], p[11]
    ref_now = p[k:k + 2]
    k += 2
    ref = ca.reshape(p[k:k + REF_WIDTH * n], REF_WIDTH, n)
    k += REF_WIDTH * n
    edges = ca.reshape(p[k:k + 4 * shape.edge_slots], 4, shape.edge_slots)
    k += 4 * shape.edge_slots
    neighbours = ca.reshape(p[k:k + 2 * shape.neighbour_slots], 2, shape.neighbour_slots)

    residuals, speeds = [], []
    state, previous = x0, u_prev
    for i in range(n):
        u = ca.vertcat(previous[0] + controls[0, i], controls[1, i])
        speeds.append(u[0])
        state = _unicycle_rk4(ca, state, u, shape.dt)
        pos = state[0:2]
        residuals += [wp * (pos - ref[0:2, i]),
                      wh / math.sqrt(2) * ca.vertcat(ca.cos(state[2]) - ref[2, i],
                                                     ca.sin(state[2]) - ref[3, i]),
                      wu * ca.vertcat(u[0] - ref[4, i], u[1]),
                      ws * (u - previous)]
        for e in range(shape.edge_slots):
            gap = d_o - _segment_distance(ca, pos, edges[0:2, e], edges[2:4, e])
            residuals.append(wa * ca.fmax(gap, 0))
        drift = ref[0:2, i] - ref_now  # neighbours are predicted to move with the team
        for j in range(shape.neighbour_slots):
            diff = pos - neighbours[:, j] - drift
            residuals.append(wa * ca.fmax(d_n - ca.sqrt(ca.dot(diff, diff) + 1e-8), 0))
        previous = u
    r = ca.vertcat(*residuals)
    nlp = {"x": w, "p": p, "f": ca.dot(r, r), "g": ca.vertcat(*speeds)}
    options = _solver_options(shape)
    if shape.solver == "sqp":
        options["hess_lag"] = _gauss_newton_hessian(ca, ca.Function("jac_r", [w, p], [ca.jacobian(r, w)]), shape)
    return ca.nlpsol("mpc", _PLUGIN[shape.solver], nlp, options)


def _gauss_newton_hessian(ca, jacobian, shape: MpcShape):
    """2 lam_f JᵀJ as a Function of (x, p, lam_f, lam_g). The product is formed at run
    time from the evaluated sparse Jacobian; expanding it symbolically costs four times
    as much per evaluation."""
    w, p = ca.MX.sym("w", shape.n_w), ca.MX.sym("p", shape.n_p)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", shape.horizon)
    jac = jacobian(w, p)
    return ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [2 * lam_f * ca.mtimes(jac.T, jac)],
                       ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


_PLUGIN = {"sqp": "sqpmethod", "ipopt": "ipopt"}


def _solver_options(shape: MpcShape) -> dict[str, Any]:
    quiet: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if shape.solver == "sqp":
        return {**quiet, "qpsol": "qrqp",
                "qpsol_options": {"print_iter": False, "print_header": False,
                                  "print_info": False, "error_on_fail": False,
                                  "max_iter": QP_ITERATIONS},
                "tol_du": 1e-2, "tol_pr": 1e-6, "max_iter": shape.max_iterations,
                "print_header": False, "print_iteration": False, "print_status": False}
    return {**quiet, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-6,
                               "max_iter": shape.max_iterations}}


# ---- one robot's tracker --------------------------------------------------------------------


class MpcTracker:
    """The MPC of one robot. It knows its reference, its own state and its neighbours'
    broadcast positions, nothing else: the same object runs in the simulator and in a
    tracker process on a robot."""

    def __init__(self, robot_id: str, problem, *, real_time: bool = False) -> None:
        params = problem.params
        self.robot_id = robot_id
        self.real_time = real_time
        self.tracking = params.tracking
        self.limits = params.limits
        self.radius = problem.team.robot_radius
        self.dt = 1.0 / self.tracking.rate
        team_size = len(problem.team.robot_ids)
        self.shape = MpcShape(horizon=self.tracking.horizon, dt=self.dt,
                              edge_slots=EDGE_SLOTS,
                              neighbour_slots=max(1, min(NEIGHBOUR_SLOTS, team_size - 1)),
                              solver=self.tracking.solver,
                              max_iterations=self.tracking.max_iterations)
        solver_for(self.shape)  # build it now, in the thread that makes the tracker
        self._world = (tuple(problem.obstacles), problem.workspace)
        self.edges = edges_of(*self._world)
        self.reference = None
        self.u_prev = np.zeros(2)
        self._warm: np.ndarray | None = None
        self._weights = np.array([
            *np.sqrt([self.tracking.position_weight, self.tracking.heading_weight,
                      self.tracking.control_weight, self.tracking.smoothness_weight,
                      self.tracking.avoidance_weight]),
            self.radius + self.tracking.avoidance_range,
            2 * self.radius + self.tracking.avoidance_range])
        n = self.shape.horizon
        self._steps = self.dt * np.arange(n + 1)
        self._ubx = np.tile([self.limits.a_max * self.dt, self.limits.omega_max], n)
        self._lbx = -self._ubx
        self._ubg = np.full(n, self.limits.v_max)
        self._lbg = -self._ubg
        self.solves = 0
        self.fallbacks = 0

    @property
    def solver(self):
        return solver_for(self.shape)

    # ---- Tracker protocol ---------------------------------------------------------------

    def set_reference(self, times: np.ndarray, positions: np.ndarray) -> None:
        from eflux_core.numerics.reference import Reference

        self.reference = Reference.from_stations(times, positions)
        self._warm = None

    def avoid(self, obstacles) -> None:
        """Keep clear of `obstacles` too, found while the robot runs (a failed robot
        braking to rest ahead), keeping the warm start and the last command."""
        fixed, workspace = self._world
        self.edges = edges_of(fixed + tuple(obstacles), workspace)

    def step(self, t: float, state: np.ndarray, neighbours: np.ndarray) -> TrackerCommand:
        if self.reference is None:
            raise RuntimeError(f"tracker {self.robot_id}: step() before set_reference()")
        state = np.asarray(state, dtype=float).reshape(-1)
        if state.size == 5:  # measured speed and turn rate: start from them, not the last command
            if np.isfinite(state[3:5]).all():
                self.u_prev = state[3:5].copy()
            state = state[:3]
        state = state.reshape(3)
        if not np.isfinite(state).all():
            self._warm = None
            return self._brake("failed", 0.0, 0, "non-finite state")
        p = self._parameters(t, state, np.asarray(neighbours, dtype=float).reshape(-1, 2))
        start = time.perf_counter()
        try:
            solver = self.solver
            # a signal waits for the solve and the reading of its result (CasADi's C++ must
            # not see an exception raised under it), then stops the run
            with interrupts.native():
                sol = solver(x0=self._initial_guess(t, state), p=p, lbx=self._lbx,
                             ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
                stats = solver.stats()
                w = np.asarray(sol["x"]).reshape(-1)
        except RuntimeError as exc:  # CasADi raises when an evaluation fails
            self._warm = None
            return self._brake("failed", time.perf_counter() - start, 0,
                               str(exc).splitlines()[0])
        elapsed = time.perf_counter() - start
        self.solves += 1
        iterations = int(stats.get("iter_count", 0))
        status = str(stats.get("return_status", ""))
        inexact = not stats.get("success", False)
        usable = np.isfinite(w).all() and (
            not inexact or (self.tracking.accept_inexact and status in INEXACT))
        if not usable:
            self._warm = None
            return self._brake("failed", elapsed, iterations, status)
        self._warm = w
        if self.real_time and elapsed > self.tracking.late_after:
            return self._brake("late", elapsed, iterations, f"solve took {elapsed * 1e3:.1f} ms")
        v, omega = float(self.u_prev[0] + w[0]), float(w[1])
        self.u_prev = np.array([v, omega])
        return TrackerCommand(v=v, omega=omega, status="ok", solve_time=elapsed,
                              iterations=iterations, note=status if inexact else "")

    # ---- pieces -------------------------------------------------------------------------

    def _brake(self, status: str, elapsed: float, iterations: int, note: str) -> TrackerCommand:
        """Decelerate at a_max along the current heading, no turning."""
        self.fallbacks += 1
        v = float(self.u_prev[0])
        v = math.copysign(max(abs(v) - self.limits.a_max * self.dt, 0.0), v)
        self.u_prev = np.array([v, 0.0])
        return TrackerCommand(v=v, omega=0.0, status=status, solve_time=elapsed,
                              iterations=iterations, note=note)

    def _reference_rows(self, t: float) -> np.ndarray:
        """[x, y, cos θ, sin θ, v] of the reference at t and at the horizon's steps."""
        return self.reference.table(t + self._steps)

    def _parameters(self, t: float, state: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
        rows = self._reference_rows(t)
        return np.concatenate([state, self.u_prev, self._weights, rows[0, 0:2],
                               rows[1:].reshape(-1),
                               self._nearest_edges(state[:2]).reshape(-1),
                               self._nearest_neighbours(state[:2], neighbours).reshape(-1)])

    def _nearest_edges(self, position: np.ndarray) -> np.ndarray:
        """The edges nearest to the robot as rows [ax, ay, bx, by], unused slots far away
        (from the spatial index, so the cost does not grow with the map)."""
        return self.edges.nearest(position, self.shape.edge_slots, FAR)

    def _nearest_neighbours(self, position: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
        slots = np.full((self.shape.neighbour_slots, 2), FAR)
        finite = neighbours[np.isfinite(neighbours).all(axis=1)]
        if len(finite):
            d = np.linalg.norm(finite - position, axis=1)
            k = np.argsort(d)[: self.shape.neighbour_slots]
            slots[: len(k)] = finite[k]
        return slots

    def _initial_guess(self, t: float, state: np.ndarray) -> np.ndarray:
        """The previous solution shifted by one step, or a pursuit rollout."""
        if self._warm is not None:
            u = self._warm.reshape(-1, 2)
            return np.vstack([u[1:], [0.0, u[-1, 1]]]).reshape(-1)
        rollout = self._pursuit_rollout(t, state)
        dv = np.diff(np.concatenate([[self.u_prev[0]], rollout[:, 0]]))
        return np.column_stack([dv, rollout[:, 1]]).reshape(-1)

    def _pursuit_rollout(self, t: float, state: np.ndarray) -> np.ndarray:
        """Controls (n, 2) that steer towards each reference point in turn, within the
        limits, integrated from the measured state."""
        rows = self._reference_rows(t)[1:]
        limits = self.limits
        out = np.empty((self.shape.horizon, 2))
        x, v_prev = state.copy(), float(self.u_prev[0])
        for k in range(self.shape.horizon):
            to = rows[k, 0:2] - x[0:2]
            error = _wrap(math.atan2(to[1], to[0]) - x[2])
            omega = float(np.clip(2.0 * error, -limits.omega_max, limits.omega_max))
            v = max(math.cos(error), 0.0) * math.hypot(to[0], to[1]) / self.dt
            v = float(np.clip(v, v_prev - limits.a_max * self.dt, v_prev + limits.a_max * self.dt))
            v = min(v, limits.v_max)
            x = _unicycle_step(x, np.array([v, omega]), self.dt)
            out[k] = (v, omega)
            v_prev = v
        return out


def _unicycle_step(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """Exact unicycle motion over dt with constant controls."""
    theta = x[2] + u[1] * dt
    if abs(u[1]) < 1e-9:
        return np.array([x[0] + u[0] * dt * math.cos(x[2]),
                         x[1] + u[0] * dt * math.sin(x[2]), theta])
    r = u[0] / u[1]
    return np.array([x[0] + r * (math.sin(theta) - math.sin(x[2])),
                     x[1] - r * (math.cos(theta) - math.cos(x[2])), theta])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi
