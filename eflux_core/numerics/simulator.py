"""The kinematic simulator that executes a synchronized plan with one tracker per robot.

At every control period (Θ.tracking.rate) each robot's tracker gets its own sensed
pose and the other robots' broadcast positions and returns a command (v, ω); the
simulator integrates the unicycles exactly over Θ.sim.substeps finer steps, with
optional actuation and sensing noise from a seeded generator, and checks every substep
for contact (a robot's body touching an obstacle, the boundary or another robot).

An episode ends, and says which:
- success: the centroid within Θ.sim.goal_tolerance of the goal and every robot within
  Θ.sim.slot_tolerance of its slot of the nominal formation at the goal, without contact;
- contact: at the first contact (unless Θ.sim.stop_on_contact is off);
- deadlock: the centroid made no progress (Θ.sim.progress_step) along the planned
  centroid trajectory for Θ.sim.deadlock_time, counted from when the plan itself had
  made that progress;
- time_limit: Θ.sim.time_limit elapsed;
- stopped: the time the caller set (`until`) came, as when a robot fails and the team
  must stop to replan (`eflux_runtime.inprocess.failures`).
`numerics.outcome.OutcomeJudge` decides it. A failed robot's own contact (`failed`) ends
nothing: it is recorded, and the robot stops where it hit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from attrs import define, field

from eflux_core.kernel.contracts import Tracker
from eflux_core.model.execution import (
    Contact,
    EpisodeResult,
    TeamCommand,
    TeamState,
    TrackerCommand,
)
from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Formation, Problem
from eflux_core.numerics import metrics
from eflux_core.numerics.geometry import World
from eflux_core.numerics.outcome import (  # noqa: F401  (the executors import them from here)
    CentroidProgress,
    OutcomeJudge,
    arrived,
    plan_centroid_path,
)
from eflux_core.numerics.reference import Reference, robot_references

Emit = Callable[[str, Any], None]

#: Body gaps are computed exactly below this at every substep (contacts, the minimum
#: clearance); farther ones only at the control-rate samples, once, at the end.
NEAR = 0.5


# ---- kinematics -----------------------------------------------------------------------------


def unicycle_arcs(poses: np.ndarray, controls: np.ndarray, dt: float, steps: int = 1) -> np.ndarray:
    """Exact unicycle motion of every robot with constant controls, sampled at the end of
    each of `steps` equal substeps of dt: poses (N, 3) as (x, y, θ), controls (N, 2) as
    (v, ω) -> poses (steps, N, 3)."""
    x, y, theta = poses.T
    v, omega = controls.T
    tau = (dt / steps) * np.arange(1, steps + 1)[:, None]   # (S, 1)
    new_theta = theta + omega * tau
    turning = np.abs(omega) > 1e-9
    radius = np.where(turning, v / np.where(turning, omega, 1.0), 0.0)
    dx = np.where(turning, radius * (np.sin(new_theta) - np.sin(theta)), v * tau * np.cos(theta))
    dy = np.where(turning, -radius * (np.cos(new_theta) - np.cos(theta)), v * tau * np.sin(theta))
    return np.stack([x + dx, y + dy, new_theta], axis=-1)


def integrate_unicycles(poses: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
    """Exact unicycle motion over dt: poses (N, 3), controls (N, 2) -> poses (N, 3)."""
    return unicycle_arcs(poses, controls, dt)[-1]


def goal_slots(formation: Formation, final_positions: np.ndarray, goal) -> np.ndarray:
    """The slots (N, 2) of the nominal formation at the goal, turned to best match the
    plan's final station (the rotation of a 2-D Procrustes fit)."""
    offsets = formation.array
    centred = np.asarray(final_positions, dtype=float) - np.mean(final_positions, axis=0)
    dot = float(np.sum(offsets * centred))
    cross = float(np.sum(offsets[:, 0] * centred[:, 1] - offsets[:, 1] * centred[:, 0]))
    return formation.placed(goal, math.atan2(cross, dot))


# ---- episodes -------------------------------------------------------------------------------


@define
class Episode:
    """An executed episode: samples at the control rate, the commands, the result."""

    robots: tuple[str, ...]
    times: np.ndarray                   # (T,)
    poses: np.ndarray                   # (T, N, 3)
    commands: list[tuple[TrackerCommand, ...]]
    result: EpisodeResult
    dt: float
    #: contacts of failed robots (with obstacles or each other): recorded, not an end
    failed_contacts: list[Contact] = field(factory=list)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[..., :2]


# ---- judgements shared by every executor (this simulator, the Zenoh world and coordinator) -----


def pair_gaps(positions: np.ndarray, radius: float) -> np.ndarray:
    """Body gaps (S, N, N) between every pair, +inf on the diagonal."""
    d = np.linalg.norm(positions[:, :, None, :] - positions[:, None, :, :], axis=-1)
    n = positions.shape[1]
    return d - 2 * radius + np.where(np.eye(n, dtype=bool), np.inf, 0.0)


def new_contacts(world: World, robots: tuple[str, ...], t: float, h: float, path: np.ndarray,
                 gaps: np.ndarray, owners: np.ndarray, pair_gap: np.ndarray,
                 touching: set[tuple[str, str]]) -> list[Contact]:
    """Contacts that begin in the control period from t, sampled at its substeps of h:
    path (S, N, 3), gaps and owners (S, N) from `metrics.body_clearances`, pair gaps
    (S, N, N). A pair already touching is not counted again until it separates."""
    if not ((gaps < 0).any() or (pair_gap < 0).any()):
        touching.clear()
        return []
    found: list[Contact] = []
    for j in range(path.shape[0]):
        now: set[tuple[str, str]] = set()
        for i in np.flatnonzero(gaps[j] < 0):
            other = world.owner_id(int(owners[j, i]))
            now.add((robots[i], other))
            if (robots[i], other) not in touching:
                kind = "boundary" if owners[j, i] == world.boundary_index else "obstacle"
                found.append(Contact(t=t + (j + 1) * h, kind=kind, robot=robots[i],
                                     other=other, gap=float(gaps[j, i]),
                                     position=tuple(path[j, i, :2])))
        for a, b in zip(*np.nonzero(np.triu(pair_gap[j] < 0, 1))):
            pair = (robots[a], robots[b])
            now.add(pair)
            if pair not in touching:
                found.append(Contact(t=t + (j + 1) * h, kind="robot", robot=robots[a],
                                     other=robots[b], gap=float(pair_gap[j, a, b]),
                                     position=tuple(path[j, a, :2])))
        touching.clear()
        touching.update(now)
    return found


def plan_formation(problem: Problem, robots: tuple[str, ...]) -> Formation:
    """The nominal formation in the plan's robot order."""
    formation = problem.team.formation
    if formation.robot_ids == tuple(robots):
        return formation
    index = [formation.robot_ids.index(r) for r in robots]
    return Formation.from_offsets(formation.name, robots, formation.array[index],
                                  formation.edges, formation.size)


def episode_result(world: World, formation: Formation, radius: float, outcome: str,
                   message: str, times: np.ndarray, poses: np.ndarray,
                   commands: list[tuple[TrackerCommand, ...]], contacts: list[Contact],
                   near_clearance: float = math.inf,
                   near_separation: float = math.inf) -> EpisodeResult:
    """The result and metrics of an episode from its samples, times (T,) and poses
    (T, N, 3), and the commands of every step; `near_*` are the smallest gaps seen
    between the samples (at the substeps), if any were measured."""
    success = outcome == "success"
    xy = poses[..., :2]
    # a partial arrival's T_tr is when the survivors that had a way arrived
    values = metrics.episode_metrics(times, xy, nominal=formation.array,
                                     adjacency=formation.adjacency,
                                     success=outcome in ("success", "partial"),
                                     contacts=len(contacts))
    values["min_clearance"] = min(near_clearance, metrics.min_clearance(world, xy, radius))
    if xy.shape[1] > 1:
        values["min_separation"] = min(near_separation, metrics.min_separation(xy, radius))
    flat = [c for step in commands for c in step]
    values.update(metrics.solve_time_stats(np.array([c.solve_time for c in flat])))
    values["fallbacks"] = float(sum(c.fallback for c in flat))
    values["robot_steps"] = float(len(flat))
    return EpisodeResult(outcome=outcome, success=success, message=message,
                         duration=float(times[-1]), contacts=contacts, metrics=values)


@define
class Simulator:
    """Runs one episode of `timed` with one tracker per robot."""

    problem: Problem
    timed: TimedPlan
    trackers: Mapping[str, Tracker]
    emit: Emit | None = None
    on_progress: Callable[[float, str], None] | None = None
    progress_every: float = 10.0
    #: poses (x, y, θ) to start from instead of the references' first (a team that has
    #: stopped where a robot failed); robots it does not name start on their reference
    initial: Mapping[str, tuple[float, float, float]] | None = None
    #: stop the episode at this time (outcome `stopped`), as when a robot fails
    until: float | None = None
    #: time of the first sample (a continued episode counts on)
    t0: float = 0.0
    #: robots that have failed (nothing commands them): their own contacts do not end the
    #: episode; each is recorded (`Episode.failed_contacts`) and the robot stops there
    failed: frozenset[str] = frozenset()
    world: World = field(init=False)
    references: dict[str, Reference] = field(init=False)

    def __attrs_post_init__(self) -> None:
        self.world = World(self.problem.workspace, tuple(self.problem.obstacles))
        self.references = robot_references(self.timed)
        missing = set(self.timed.plan.robots) - set(self.trackers)
        if missing:
            raise ValueError(f"no tracker for robot(s) {', '.join(sorted(missing))}")

    @property
    def robots(self) -> tuple[str, ...]:
        return self.timed.plan.robots

    def run(self) -> Episode:
        problem, sim = self.problem, self.problem.params.sim
        robots = self.robots
        n = len(robots)
        dt = 1.0 / problem.params.tracking.rate
        h = dt / sim.substeps
        radius = problem.team.robot_radius
        rng = np.random.default_rng(sim.seed)
        for rid in robots:
            ref = self.references[rid]
            self.trackers[rid].set_reference(ref.times + self.t0, ref.positions)
        poses = np.array([self._initial_pose(rid) for rid in robots])
        formation = self._formation()
        judge = self._judge(formation)
        limits = np.array([problem.params.limits.v_max, problem.params.limits.omega_max])
        resting = np.zeros(n, dtype=bool)  # failed robots stopped dead by their own contact

        times, samples, commands = [], [], []
        touching: set[tuple[str, str]] = set()
        clearance_min, separation_min = math.inf, math.inf
        outcome, message = "time_limit", ""
        steps = max(int(math.floor((sim.time_limit - self.t0) / dt + 1e-9)), 0)
        if self.until is not None:
            steps = min(steps, int(math.ceil((self.until - self.t0) / dt - 1e-9)))
        next_report = self.t0 + self.progress_every
        t = self.t0
        for k in range(steps + 1):
            t = self.t0 + k * dt
            times.append(t)
            samples.append(poses.copy())
            self._emit("team_state", TeamState(t=t, robots=robots, poses=poses))
            ended = judge.on_sample(t, poses, k == steps)
            if ended is not None:
                outcome, message = ended
                break
            if self.on_progress is not None and t >= next_report:
                next_report += self.progress_every
                self.on_progress(t, f"t={t:.0f} s, centroid "
                                    f"{np.linalg.norm(poses[:, :2].mean(axis=0) - judge.goal):.1f} m "
                                    f"from the goal")
            step_commands = self._commands(t, self._sense(poses, rng))
            commands.append(step_commands)
            self._emit("team_command", TeamCommand(t=t, robots=robots, commands=step_commands))
            controls = self._actuate(step_commands, limits, rng)
            controls[resting] = 0.0
            path = unicycle_arcs(poses, controls, dt, sim.substeps)
            poses = path[-1]
            gaps, owners = metrics.body_clearances(self.world, path[..., :2], radius, NEAR)
            near = np.delete(gaps, np.flatnonzero(resting), axis=1) if resting.any() else gaps
            near = near[near < NEAR]
            if near.size:
                clearance_min = min(clearance_min, float(near.min()))
            pair_gaps = self._pair_gaps(path[..., :2], radius)
            if n > 1:
                separation_min = min(separation_min, float(pair_gaps.min()))
            new = self._contacts(t, h, path, gaps, owners, pair_gaps, touching)
            own = len(judge.failed_contacts)
            first = judge.on_contacts(new) if new else None
            for contact in judge.failed_contacts[own:]:
                self._emit("failed_robot_contact", contact)
                i = robots.index(contact.robot)
                if not resting[i]:  # a failed robot that hits something stops there
                    resting[i] = True
                    poses[i] = path[max(int(round((contact.t - t) / h)) - 1, 0), i]
            if first is not None:
                hit = int(round((first.t - t) / h)) - 1
                poses = path[hit]
                t = first.t
                times.append(t)
                samples.append(poses.copy())
                self._emit("team_state", TeamState(t=t, robots=robots, poses=poses))
                outcome, message = "contact", first.summary()
                break

        times_a, poses_a = np.asarray(times), np.asarray(samples)
        result = episode_result(self.world, formation, radius, outcome, message, times_a,
                                poses_a, commands, judge.contacts, clearance_min, separation_min)
        self._emit("episode", result)
        return Episode(robots=robots, times=times_a, poses=poses_a, commands=commands,
                       result=result, dt=dt, failed_contacts=list(judge.failed_contacts))

    def _judge(self, formation: Formation) -> OutcomeJudge:
        problem = self.problem
        goal = np.asarray(problem.task.goal, dtype=float)
        slots = goal_slots(formation, self.timed.plan.array[-1], problem.task.goal)
        progress = CentroidProgress.along(self.timed, goal, problem.params.sim.progress_step,
                                          t0=self.t0)
        return OutcomeJudge(problem.params.sim, goal, slots, progress, self.until,
                            frozenset(self.failed))

    def _initial_pose(self, rid: str) -> np.ndarray:
        if self.initial is not None and rid in self.initial:
            return np.asarray(self.initial[rid], dtype=float)
        pose = np.asarray(self.references[rid].initial_pose(), dtype=float)
        headings = self.problem.task.headings
        if headings is not None and rid in headings:
            pose[2] = headings[rid]
        return pose

    # ---- one control period -------------------------------------------------------------

    def _commands(self, t: float, sensed: np.ndarray) -> tuple[TrackerCommand, ...]:
        """Each tracker sees its own sensed pose and the others' broadcast positions."""
        out = []
        for i, rid in enumerate(self.robots):
            others = np.delete(sensed[:, :2], i, axis=0)
            out.append(self.trackers[rid].step(t, sensed[i], others))
        return tuple(out)

    def _sense(self, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        sigma = self.problem.params.sim.sensing_noise
        if sigma <= 0:
            return poses.copy()
        noisy = poses.copy()
        noisy[:, :2] += rng.normal(0.0, sigma, size=(len(poses), 2))
        return noisy

    def _actuate(self, commands, limits: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        u = np.array([[c.v, c.omega] for c in commands], dtype=float).reshape(-1, 2)
        sigma = self.problem.params.sim.actuation_noise
        if sigma > 0:
            u = u + rng.normal(0.0, 1.0, size=u.shape) * sigma * limits
        return np.clip(np.nan_to_num(u), -limits, limits)

    # ---- contacts -----------------------------------------------------------------------

    _pair_gaps = staticmethod(pair_gaps)

    def _contacts(self, t: float, h: float, path: np.ndarray, gaps: np.ndarray,
                  owners: np.ndarray, pair_gaps: np.ndarray,
                  touching: set[tuple[str, str]]) -> list[Contact]:
        return new_contacts(self.world, self.robots, t, h, path, gaps, owners, pair_gaps,
                            touching)

    # ---- helpers ------------------------------------------------------------------------

    def _formation(self) -> Formation:
        return plan_formation(self.problem, self.robots)

    def _emit(self, kind: str, payload: Any) -> None:
        if self.emit is not None:
            self.emit(kind, payload)


def simulate(problem: Problem, timed: TimedPlan, tracker_factory, *, ctx=None,
             emit: Emit | None = None,
             on_progress: Callable[[float, str], None] | None = None) -> Episode:
    """One episode with a tracker per robot from `tracker_factory(robot_id, problem, ctx)`."""
    trackers = {rid: tracker_factory(rid, problem, ctx) for rid in timed.plan.robots}
    return Simulator(problem, timed, trackers, emit=emit, on_progress=on_progress).run()
