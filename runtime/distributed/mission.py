"""What a coordinator's mission is judged against and what it came to: its options, the
team plan in force, the online replans, and the episode measured from the team's samples
with the simulator's own definitions (success, contact, deadlock, time limit; e_sim against
the team plan in force at each sample)."""

from __future__ import annotations

from collections.abc import Sequence

import attrs
import numpy as np
from attrs import define, field, frozen

from eflux_core.kernel.pipeline import PlanningResult
from eflux_core.model.execution import Contact, EpisodeResult, TrackerCommand, TrajectoryFile
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Formation, Problem
from eflux_core.numerics import metrics
from eflux_core.numerics.geometry import World
from eflux_core.numerics.replanning import Trigger
from eflux_core.numerics.simulator import (
    CentroidProgress,
    episode_result,
    goal_slots,
    plan_formation,
)
from eflux_runtime.distributed.messages import PlanMessage, RobotCommand

Poses = dict[str, tuple[float, float, float]]


@frozen
class CoordinatorOptions:
    lead: float = field(default=0.5, metadata={"doc": "world time from publishing a plan to its t0", "unit": "s"})
    lease: float = field(default=1.0, metadata={"doc": "wall time of silence (of the world, or of this process) after which the team holds", "unit": "s"})
    stop_timeout: float = field(default=10.0, metadata={"doc": "wall time allowed for the team to stop on a hold", "unit": "s"})
    start_timeout: float | None = field(default=None, metadata={"doc": "wall time allowed for the trackers and states to appear (None: wait)", "unit": "s"})
    state_timeout: float = field(default=10.0, metadata={"doc": "wall time without any robot state that ends the mission", "unit": "s"})
    answer_timeout: float = field(default=15.0, metadata={"doc": "wall time a tracker whose token is alive may leave its robot's fresh states unanswered while the team holds, before the robot is taken for failed", "unit": "s"})
    join_timeout: float = field(default=60.0, metadata={"doc": "wall time the world may stand still while a joining robot goes to its rendezvous", "unit": "s"})
    progress_every: float = field(default=5.0, metadata={"doc": "world time between progress lines", "unit": "s"})


@define
class TeamPlan:
    """The team plan in force: what success and deadlock are judged against."""

    message: PlanMessage
    start: float  # mission time of the plan's time 0
    path: CentroidPath
    formation: Formation
    slots: np.ndarray
    goal: np.ndarray
    progress: CentroidProgress

    @property
    def robots(self) -> tuple[str, ...]:
        return self.message.robots

    @property
    def problem(self) -> Problem:
        return self.message.problem

    @property
    def timed(self) -> TimedPlan:
        return self.message.timed

    @property
    def t0(self) -> float:
        return self.start

    @classmethod
    def for_message(cls, message: PlanMessage, path: CentroidPath | None, *,
                    t0: float | None = None) -> TeamPlan:
        """What a published team plan is judged against: its formation's goal slots and
        the centroid's progress along the plan (γ when given, else the plan's own)."""
        problem, timed = message.problem, message.timed
        goal = np.asarray(problem.task.goal, dtype=float)
        formation = plan_formation(problem, timed.plan.robots)
        slots = goal_slots(formation, timed.plan.array[-1], problem.task.goal)
        progress = CentroidProgress.along(timed, goal, problem.params.sim.progress_step)
        return cls(message=message, start=message.t0 if t0 is None else t0,
                   path=path or progress.path, formation=formation,
                   slots=slots, goal=goal, progress=progress)


@frozen
class Replan:
    """One online replanning, for the summary."""

    trigger: Trigger
    t: float = field(metadata={"unit": "s"})
    plan_id: int
    robots: int
    formation: str
    seconds: float = field(metadata={"doc": "wall time from the trigger to the new plan", "unit": "s"})

    def line(self) -> str:
        return (f"t={self.t:.1f} s: {self.trigger.summary()} -> plan {self.plan_id} "
                f"({self.robots} robots, {self.formation}), out {self.seconds:.2f} s after it")


@define
class MissionOutcome:
    """What the coordinator's mission came to."""

    first: PlanningResult
    result: EpisodeResult | None = None
    trajectory: TrajectoryFile | None = None
    replans: list[Replan] = field(factory=list)
    refused: list[str] = field(factory=list)
    wall: float = 0.0
    #: survivors cut off from the goal by a failure (who, why), held while the others went on
    cut_off: dict[str, str] = field(factory=dict)


def measured_episode(problem: Problem, ended: tuple[str, str],
                     samples: Sequence[tuple[float, Poses]], history: Sequence[TeamPlan],
                     commands: Sequence[RobotCommand], contacts: Sequence[Contact],
                     first_t0: float | None, replans: Sequence[Replan],
                     extra: dict[str, float] | None = None,
                     jumps: Sequence[tuple[str, int]] = ()
                     ) -> tuple[EpisodeResult, TrajectoryFile | None, bool]:
    """The episode's result, with its metrics, and its trajectories; and whether the
    mission ended as an episode does (success, contact, deadlock, time limit; no states
    counts as the last), which then gets its `episode` event. An interrupted mission, or
    one left without an admissible plan, has only its metrics. `jumps` (robot, sample)
    are where a robot appears in a restarted world: no path was driven there, and
    L_total leaves it out."""
    outcome, message = ended
    episode = _episode_outcome(outcome)
    robots = sorted({r for _, poses in samples for r in poses})
    if not samples or not robots:
        result = EpisodeResult(outcome=episode or "time_limit", success=False, message=message,
                               duration=0.0, contacts=(), metrics={})
        return result, None, episode is not None
    times = np.array([t for t, _ in samples]) - (first_t0 or 0.0)
    poses = _filled(samples, robots)  # (T, N, 3)
    world = World(problem.workspace, tuple(problem.obstacles))
    everyone = Formation.from_offsets("everyone", robots, np.zeros((len(robots), 2)))
    executed = tuple(TrackerCommand(v=c.v, omega=c.omega, status=c.status,
                                    solve_time=c.solve_time, iterations=c.iterations,
                                    note=c.note) for c in commands if c.active)
    result = episode_result(world, everyone, problem.team.robot_radius, episode or "time_limit",
                            message, times, poses, [executed], list(contacts))
    values = dict(result.metrics)
    values["e_sim"] = formation_error(history, times + (first_t0 or 0.0), poses[..., :2], robots)
    values["L_total"] -= sum(float(np.linalg.norm(poses[k, robots.index(r), :2] -
                                                  poses[k - 1, robots.index(r), :2]))
                             for r, k in jumps if 0 < k < len(poses) and r in robots)
    values["replans"] = float(len(replans))
    values.update(extra or {})
    if replans:
        values["replan_s_max"] = max(r.seconds for r in replans)
    result = attrs.evolve(result, metrics=values)
    if episode is None:
        return result, None, False
    final = history[-1].formation if history else problem.team.formation
    return result, trajectory_file(problem, result, final, times, poses, robots), True


def formation_error(history: Sequence[TeamPlan], world_times, xy, robots) -> float:
    """e_sim: the mean over samples of the shape error of the team plan in force."""
    errors = []
    starts = [p.t0 for p in history]
    for k, t in enumerate(world_times):
        plan = history[max(int(np.searchsorted(starts, t + 1e-9, side="right")) - 1, 0)]
        index = [robots.index(r) for r in plan.robots]
        errors.append(float(metrics.shape_error(xy[k, index], plan.formation.array,
                                                plan.formation.adjacency)))
    return float(np.mean(errors))


def trajectory_file(problem: Problem, result: EpisodeResult, final: Formation, times, poses,
                    robots) -> TrajectoryFile:
    return TrajectoryFile(
        scenario=problem.name, success=result.success, outcome=result.outcome,
        dt=1.0 / problem.params.tracking.rate,
        robots={r: tuple((float(t), *map(float, poses[k, i])) for k, t in enumerate(times))
                for i, r in enumerate(robots)},
        nominal_offsets={r: tuple(map(float, final.array[j])) for j, r in enumerate(final.robot_ids)},
        metrics=dict(result.metrics))


def _episode_outcome(outcome: str) -> str | None:
    """The episode outcome a mission's end stands for (None: it was not an episode's end)."""
    if outcome in ("success", "partial", "contact", "deadlock", "time_limit"):
        return outcome
    return "time_limit" if outcome == "no_states" else None


def _filled(samples, robots) -> np.ndarray:
    """Poses (T, N, 3) of every robot at every sample: a robot missing from some samples
    (its states came late, or not at all for a while) is interpolated in time between the
    samples that have it, and keeps its first or last pose before or after them."""
    times = np.array([t for t, _ in samples], dtype=float)
    out = np.full((len(samples), len(robots), 3), np.nan)
    for k, (_, poses) in enumerate(samples):
        for i, r in enumerate(robots):
            if r in poses:
                out[k, i] = poses[r]
    for i in range(len(robots)):
        known = np.flatnonzero(~np.isnan(out[:, i, 0]))
        if len(known) == len(samples):
            continue
        for axis in (0, 1):
            out[:, i, axis] = np.interp(times, times[known], out[known, i, axis])
        heading = np.unwrap(out[known, i, 2])
        out[:, i, 2] = np.interp(times, times[known], heading)
    return out
