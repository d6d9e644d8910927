"""Robot failures injected into an executed run, in one process.

At a failure's time nothing commands the robot any more and it brakes to a stop (it is
an obstacle from then on, a disk of radius r); the others hold, braking too, as the
Zenoh world and trackers do; the paper's replanning snapshot is taken (stopped states, γ_rem, Π_rem), and the survivors
replan from where they stand (`eflux_core.numerics.replanning`, as the Zenoh
coordinator does) and go on; the next failure, if any, interrupts that plan in turn.
The run succeeds when the survivors reach the goal in their new formation; a failure
after which no admissible plan exists ends it with exit 1, saying why.

`eflux run --fail ROBOT@T` (repeatable) uses this.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import numpy as np
from attrs import define, evolve, field, frozen

from eflux_core.kernel.contracts import Selection, TrackerRequest
from eflux_core.kernel.errors import PARTIAL_EXIT, EfluxError, InputError
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner, PlanningResult
from eflux_core.model.execution import TrackerCommand
from eflux_core.model.params import LimitParams
from eflux_core.model.plan import TimedPlan, WaypointPlan
from eflux_core.model.problem import Problem
from eflux_core.numerics.geometry import World
from eflux_core.numerics.hold import escape, held_reference, plan_hold
from eflux_core.numerics.reference import (
    Reference,
    braking_lane,
    clear_of_braking,
    held_speed,
    robot_references,
)
from eflux_core.numerics.replanning import (
    Trigger,
    cut_off,
    no_way_through,
    partial_arrival,
    replanning_problems,
    take_snapshot,
    without_robots,
)
from eflux_core.numerics.simulator import Episode, Simulator

SAME_MOMENT = 1.0  # s: failures this close to the first are held and replanned as one
HOLD = 2.5  # s at least that the team gets to brake and stand still before the snapshot


@frozen
class Failure:
    """Robot `robot` fails `t` seconds into the execution: nothing commands it any more,
    and it brakes straight on at a_max (model "brake") or stops dead ("dead")."""

    robot: str
    t: float = field(metadata={"unit": "s"})
    model: str = "brake"

    def summary(self) -> str:
        how = "" if self.model == "brake" else f" ({self.model})"
        return f"{self.robot} fails at t={self.t:g} s{how}"


def parse_failure(text: str) -> Failure:
    """ROBOT@SECONDS[:dead], as `--fail r2@12.5` writes it."""
    found = re.fullmatch(r"\s*([^@\s]+)\s*@\s*([0-9]*\.?[0-9]+)\s*(?::\s*(brake|dead)\s*)?",
                         text)
    if found is None:
        raise InputError(f"--fail {text!r}: write ROBOT@SECONDS, for example --fail r2@12.5 "
                         f"(robot r2 fails 12.5 s into the execution and brakes straight on), "
                         f"or --fail r2@12.5:dead (it stops dead).")
    return Failure(found.group(1), float(found.group(2)), found.group(3) or "brake")


@define
class Replan:
    """One replanning after a failure."""

    failure: Failure
    t: float
    robots: tuple[str, ...]
    formation: str
    planning: PlanningResult | None
    message: str = ""
    problem: Problem | None = None  # the survivors' problem the plan is for

    @property
    def admissible(self) -> bool:
        return self.planning is not None and self.planning.admissible


@define
class FailureRun:
    """What an execution with failures gave: every stretch of execution, every replan,
    how it ended, and the problem and plan in force at the end."""

    episodes: list[Episode] = field(factory=list)
    replans: list[Replan] = field(factory=list)
    outcome: str = "success"
    message: str = ""
    problem: Problem | None = None
    timed: TimedPlan | None = None
    #: survivors cut off from the goal (who, why), held where they stood while the others went on
    cut_off: dict[str, str] = field(factory=dict)

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    @property
    def exit_code(self) -> int:
        """0 every survivor arrived, PARTIAL_EXIT some were cut off, 1 otherwise."""
        return 0 if self.success else PARTIAL_EXIT if self.outcome == "partial" else 1

    @property
    def failed_contacts(self) -> list:
        """Contacts of failed robots: recorded, not the outcome (the survivors')."""
        return [c for e in self.episodes for c in e.failed_contacts]

    @property
    def duration(self) -> float:
        return float(self.episodes[-1].times[-1]) if self.episodes else 0.0


Trackers = Callable[[Problem, Sequence[str]], dict]


def execute_with_failures(problem: Problem, stages: Selection, bus: EventBus,
                          result: PlanningResult, failures: Sequence[Failure],
                          trackers_for: Trackers, *,
                          say: Callable[[str], None] | None = None,
                          emit: Callable[[str, object], None] | None = None) -> FailureRun:
    """Execute `result`'s plan, failing robots as `failures` say (see the module)."""
    say = say or (lambda text: None)
    run = FailureRun(problem=problem, timed=result.timed)
    path, timed = result.path, result.timed
    assert path is not None and timed is not None
    pending = sorted(failures, key=lambda f: f.t)
    t0, poses, trackers = 0.0, None, trackers_for(problem, timed.plan.robots)
    while True:
        failure = next((f for f in pending if f.robot in timed.plan.robots), None)
        # a failure during the last hold or replan strikes as this stretch begins
        until = None if failure is None else max(failure.t, t0)
        episode = Simulator(problem, timed, trackers, emit=emit, initial=poses,
                            until=until, t0=t0).run()
        run.episodes.append(episode)
        if episode.result.outcome != "stopped" or failure is None:
            run.outcome, run.message = episode.result.outcome, episode.result.message
            run.problem, run.timed = problem, timed
            if run.success and run.cut_off:
                run.outcome, run.message = "partial", partial_arrival(timed.plan.robots, run.cut_off)
            return run
        group = [f for f in pending if f.robot in timed.plan.robots
                 and f.t <= failure.t + SAME_MOMENT]
        for f in group:
            pending.remove(f)
            say(f"{'failure':>10} . {f.summary()}: the others stop and replan")
        stopped, hold = _stop(problem, timed, trackers, episode, group, t0, emit)
        run.episodes.append(hold)
        for contact in hold.failed_contacts:
            say(f"{'failure':>10} . the failed {contact.summary()} at "
                f"({contact.position[0]:.2f}, {contact.position[1]:.2f}): recorded; the "
                f"survivors go on")
        if hold.result.outcome not in ("stopped", "success"):
            run.outcome, run.message = hold.result.outcome, hold.result.message
            return run
        problem, stopped = without_robots(problem, [f.robot for f in group[1:]], stopped)
        trigger = Trigger("robot_failed", robot=failure.robot)
        snapshot = take_snapshot(trigger, until - t0, stopped, path, timed)
        stuck = cut_off(problem, snapshot)
        if stuck and len(stuck) < len(snapshot.poses) - 1:  # some can go on: a partial arrival
            why = no_way_through(problem, snapshot) or "cut off"
            run.cut_off.update(dict.fromkeys(stuck, why))
            say(f"{'failure':>10} . {', '.join(stuck)} cannot reach the goal and hold where "
                f"{'it stands' if len(stuck) == 1 else 'they stand'}; the others go on")
            problem, stopped = without_robots(problem, stuck, stopped)
            snapshot = take_snapshot(trigger, until - t0, stopped, path, timed)
        if emit is not None:
            emit("trigger", trigger)
            emit("snapshot", snapshot)
        replan = _replan(problem, stages, bus, snapshot, failure, float(hold.times[-1]))
        run.replans.append(replan)
        if not replan.admissible:
            run.outcome, run.message = "no_admissible_plan", replan.message
            run.problem = problem
            return run
        planning = replan.planning
        assert planning is not None and planning.timed is not None and planning.path is not None
        assert replan.problem is not None
        problem = replan.problem
        path, timed = planning.path, planning.timed
        say(f"{'replan':>10} . {len(replan.robots)} robots in a {replan.formation}, "
            f"{timed.duration:.1f} s to the goal")
        t0 = float(hold.times[-1])
        poses = {r: stopped[r] for r in timed.plan.robots}
        trackers = trackers_for(problem, timed.plan.robots)


def _stop(problem: Problem, timed: TimedPlan, trackers: dict, episode: Episode,
          failures: Sequence[Failure], t0: float,
          emit) -> tuple[dict[str, tuple[float, float, float]], Episode]:
    """Every robot brakes to a stop: the failed one straight on at a_max (or dead, as
    its `model` says), because nothing commands it any more; the survivors together along
    the plan, over the time the fastest of them needs (`numerics.hold`), except those that
    would close in on the failed robot's track, which brake as hard as they can; one that
    would still not stop clear of it steers round the lane it brakes in
    (`reference.clear_of_braking`, `reference.braking_lane`). Their poses when they
    stand, and the hold."""
    robots = list(episode.robots)
    last = episode.poses[-1]
    speed = _speeds(episode)
    limits = problem.params.limits
    dt = 1.0 / problem.params.tracking.rate
    failed = {f.robot: (robots.index(f.robot),
                        float(speed[robots.index(f.robot)]) if f.model == "brake" else 0.0)
              for f in failures}
    references = robot_references(timed)
    survivors = [r for r in robots if r not in failed]
    t = float(episode.times[-1])
    tracks = [(last[i], v) for i, v in failed.values()]
    held = plan_hold({r: references[r] for r in survivors}, t - t0,
                     {r: float(speed[robots.index(r)]) for r in survivors},
                     tracks, limits.a_max, problem.team.separation)
    braking = held.durations
    hold_time = max(HOLD, max(braking.values(), default=0.0) + 1.0,
                    max(v for _, v in tracks) / limits.a_max + 1.0)
    plan = WaypointPlan.from_array(robots, np.stack([last[:, :2], last[:, :2]]),
                                   [[robots]] * 2, times=np.array([0.0, hold_time]))
    hold_plan = TimedPlan(plan=plan, duration=hold_time, peak_speed=0.0, peak_turn_rate=0.0)
    for r in survivors:  # round where a failed robot comes to rest, unless they stop clear
        avoid = getattr(trackers[r], "avoid", None)
        own = r in held.hard
        lanes = [braking_lane(last[i], v, limits.a_max, problem.team.robot_radius,
                              f"where {name} brakes to rest")
                 for name, (i, v) in failed.items()
                 if own and not clear_of_braking(references[r], t - t0,
                                                 float(speed[robots.index(r)]), last[i], v,
                                                 limits.a_max, problem.team.separation)]
        if avoid is not None and lanes:
            avoid(lanes)
    dead = np.array([last[robots.index(f.robot), :2] for f in failures if f.model == "dead"])
    world = World(problem.workspace, problem.obstacles) if len(dead) else None
    stood_dead = Standing(dead.reshape(-1, 2), problem.team.robot_radius, limits,
                          None if world is None else (lambda p: world.clearance(p)[0]))
    holders: dict = {r: HeldTracker(trackers[r],
                                    held_reference(references[r], t - t0,
                                                   float(speed[robots.index(r)]), limits.a_max,
                                                   braking[r], r in held.hard),
                                    t0, float(speed[robots.index(r)]), limits.a_max, dt,
                                    stood_dead)
                     for r in survivors}
    for name, (_, v) in failed.items():
        holders[name] = Braking(v, limits.a_max, dt)
    hold = Simulator(problem, hold_plan, holders, emit=emit,
                     initial={r: tuple(last[i]) for i, r in enumerate(robots)},
                     until=t + hold_time, t0=t, failed=frozenset(failed)).run()
    poses = {r: tuple(float(v) for v in hold.poses[-1][i]) for i, r in enumerate(robots)}
    return poses, hold


@frozen(eq=False)
class Standing:
    """Failed robots that stopped dead where they stand (M, 2), and what an escape round
    them needs (`hold.escape`): the robot radius, the drive limits, the obstacle clearance."""

    points: np.ndarray
    radius: float
    limits: LimitParams
    clearance: Callable[[np.ndarray], np.ndarray] | None = None


class HeldTracker:
    """A robot's tracker on its reference slowed to a stop (times from `t0` on), whatever
    reference the hold's own plan would give it, its speed never above the slowed
    reference's where a_max allows (`reference.held_speed`); it is told the speed and turn
    rate it last commanded, as a robot reports them. Where braking straight on would
    touch a robot that stopped dead, it brakes turning aside (`hold.escape`)."""

    def __init__(self, tracker, slowed: Reference, t0: float, speed: float, a_max: float,
                 dt: float, standing: Standing | None = None) -> None:
        self.tracker, self.slowed, self.t0 = tracker, slowed, t0
        self.a_max, self.dt = a_max, dt
        self.last: tuple[float, float] | None = None
        self.speed = speed
        self.standing = standing

    def set_reference(self, times: np.ndarray, positions: np.ndarray) -> None:
        self.tracker.set_reference(self.slowed.times + self.t0, self.slowed.positions)

    def step(self, t: float, state: np.ndarray, neighbours: np.ndarray) -> TrackerCommand:
        state = np.asarray(state, dtype=float).reshape(-1)[:3]
        if self.last is not None:
            state = np.concatenate([state, self.last])
        cmd = self.tracker.step(t, state, neighbours)
        v = held_speed(float(cmd.v), float(self.slowed.speed(t - self.t0 + self.dt)),
                       self.speed, self.a_max, self.dt)
        omega = float(cmd.omega)
        aside = self._escape(state[:3], (v, omega), neighbours)
        if aside is not None:
            v, omega = aside
        self.speed, self.last = v, (v, omega)
        return cmd if (v, omega) == (cmd.v, cmd.omega) else evolve(cmd, v=v, omega=omega)

    def _escape(self, pose, command, neighbours) -> tuple[float, float] | None:
        standing = self.standing
        if standing is None or len(standing.points) == 0:
            return None
        return escape(pose, self.speed, command, standing.points,
                      np.asarray(neighbours, dtype=float).reshape(-1, 2), standing.radius,
                      self.a_max, standing.limits.omega_max, self.dt, standing.clearance)


class Braking:
    """A tracker that only brakes: from speed v0 down by a_max per second, straight on."""

    def __init__(self, v0: float, a_max: float, dt: float) -> None:
        self.v, self.step_down = v0, a_max * dt

    def set_reference(self, times: np.ndarray, positions: np.ndarray) -> None:
        pass

    def step(self, t: float, state: np.ndarray, neighbours: np.ndarray) -> TrackerCommand:
        self.v = max(self.v - self.step_down, 0.0)
        return TrackerCommand(v=self.v, omega=0.0, status="ok", solve_time=0.0)


def _speeds(episode: Episode) -> np.ndarray:
    if len(episode.times) < 2:
        return np.zeros(len(episode.robots))
    dt = max(float(episode.times[-1] - episode.times[-2]), 1e-9)
    return np.linalg.norm(episode.poses[-1, :, :2] - episode.poses[-2, :, :2], axis=1) / dt


def _replan(problem: Problem, stages: Selection, bus: EventBus, snapshot, failure: Failure,
            t: float) -> Replan:
    """The first admissible plan of the replanning candidates (the survivors in the
    template for their count, then in their remaining slots), or why there is none."""
    if len(snapshot.poses) <= 1:
        return Replan(failure, t, (), "", None, f"{failure.summary()} and no robot is left")
    blocked = no_way_through(problem, snapshot)
    if blocked is not None:
        return Replan(failure, t, (), "", None, f"{failure.summary()}: {blocked}")
    reasons = []
    for candidate, path in replanning_problems(problem, snapshot):
        try:
            result = Planner(candidate, stages, bus, path=path).run()
        except EfluxError as exc:
            reasons.append(exc.message if hasattr(exc, "message") else str(exc))
            continue
        if result.admissible and result.timed is not None:
            return Replan(failure, t, candidate.team.robot_ids, candidate.team.formation.name,
                          result, problem=candidate)
        verdict = result.final.verdict if result.final is not None else None
        if verdict is not None:
            reasons.append("; ".join(v.message for v in verdict.blocking_violations[:2]))
    why = "; then, ".join(reasons) if reasons else "no candidate could be planned"
    return Replan(failure, t, (), "", None,
                  f"no admissible plan for the team without {failure.robot} from where it "
                  f"stopped (t={failure.t:.1f} s): {why}")


def trackers_of(stages: Selection, ctx_for: Callable[[Problem], object]) -> Trackers:
    """A tracker factory over the selected tracking stage."""
    impl = stages["tracking"]

    def make(problem: Problem, robots: Sequence[str]) -> dict:
        ctx = ctx_for(problem)
        return {rid: impl.function(TrackerRequest(rid, problem), ctx) for rid in robots}

    return make

