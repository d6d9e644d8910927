"""Online replanning, the paper's replanning snapshot.

On a trigger the team stops; the snapshot holds the stopped robot states, the remaining
centroid path γ_rem and the unexecuted waypoint suffix Π_rem. Mission changes (a new
goal) and a restarted world replan in full from the team's current centroid; team changes (a robot fails or
joins, the formation template changes) reuse γ_rem with the updated team. Either way the
new problem starts from the stopped positions (`Task.positions`), so the validator checks
the transition from where the robots are into the new plan.

A failed robot stays where it stopped and becomes an obstacle (a disk of radius r). A
joining robot first gets a path of its own to its slot next to the stopped team, then
the whole team replans.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Literal

import attrs
import numpy as np
from attrs import field, frozen

from eflux_core.model.formations import (
    TEMPLATES,
    count_rule,
    from_template,
    takes_count,
)
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import TimedPlan, WaypointPlan
from eflux_core.model.problem import Formation, Obstacle, Point, Problem, Task, Team, to_point
from eflux_core.numerics.geometry import World, rings
from eflux_core.numerics.placement import goal_placement, unreachable

TriggerKind = Literal["robot_failed", "robot_joined", "goal_changed", "formation_changed",
                      "world_restarted"]

#: the template a team switches to when its own does not take the new robot count
TEMPLATE_FOR_COUNT = {2: "line", 3: "triangle", 4: "square", 5: "wedge", 6: "hexagon",
                      7: "circle", 8: "square"}


@frozen
class Trigger:
    """Why the team replans."""

    kind: TriggerKind
    robot: str | None = field(default=None, metadata={"doc": "the robot that failed or joined (world_restarted: the first robot seen in the new world)"})
    goal: Point | None = field(default=None, converter=attrs.converters.optional(to_point))
    formation: str | None = field(default=None, metadata={"doc": "the new formation template"})

    def summary(self) -> str:
        detail = {"robot_failed": f"robot {self.robot} failed",
                  "robot_joined": f"robot {self.robot} joined",
                  "goal_changed": f"new goal {self.goal}",
                  "formation_changed": f"switch to the {self.formation} formation",
                  "world_restarted": f"the world of {self.robot or 'the team'} restarted"}[self.kind]
        return detail


def _pose_map(value) -> dict[str, tuple[float, float, float]]:
    return {str(k): (float(x), float(y), float(th)) for k, (x, y, th) in value.items()}


@frozen
class Snapshot:
    """The replanning snapshot: where everyone stopped, what was left to do."""

    t: float = field(metadata={"doc": "when the team stopped", "unit": "s"})
    trigger: Trigger
    poses: dict[str, tuple[float, float, float]] = field(converter=_pose_map, metadata={"doc": "stopped pose [x, y, θ] of every robot, failed and joining ones included"})
    progress: float = field(metadata={"doc": "arc length of γ the team had reached", "unit": "m"})
    remaining_path: CentroidPath = field(metadata={"doc": "γ_rem, from the team's centroid on"})
    remaining_plan: WaypointPlan = field(metadata={"doc": "Π_rem, the stations not yet reached"})
    passed_path: CentroidPath | None = field(default=None, metadata={"doc": "γ from its start to where the team had reached: the way the robots behind its centroid came (None at γ's start)"})

    def summary(self) -> str:
        return (f"t={self.t:.1f} s, {self.trigger.summary()}: {len(self.poses)} robots stopped "
                f"at s {self.progress:.1f} m, {self.remaining_path.length:.1f} m and "
                f"{len(self.remaining_plan.stations)} stations left")


def take_snapshot(trigger: Trigger, t: float, poses: Mapping[str, Sequence[float]],
                  path: CentroidPath, timed: TimedPlan) -> Snapshot:
    plan = timed.plan
    gone = trigger.robot if trigger.kind == "robot_failed" else None
    # γ_rem starts where the robots that carry on are, not where the failed one stopped
    team_ids = [r for r in plan.robots if r in poses and r != gone]
    centroid = np.mean([poses[r][:2] for r in team_ids], axis=0)
    progress = float(path.project(centroid))
    times = timed.plan.times if timed.plan.times is not None else np.zeros(len(plan.stations))
    upcoming = [s for s, when in zip(plan.stations, times) if when > t] or list(plan.stations[-1:])
    return Snapshot(t=t, trigger=trigger, poses=dict(poses), progress=progress,
                    remaining_path=remaining_path(path, progress, centroid),
                    remaining_plan=WaypointPlan(robots=plan.robots, stations=upcoming),
                    passed_path=passed_path(path, progress))


def remaining_path(path: CentroidPath, progress: float, centroid: np.ndarray) -> CentroidPath:
    """γ from the team on: the point of γ the team had reached, then γ's samples beyond."""
    here = path.at(progress)
    ahead = path.array[path.s > progress + 1e-6]
    points = np.vstack([here[None], ahead]) if len(ahead) else np.vstack([here, path.array[-1]])
    return CentroidPath.from_points(points, raw=points.tolist(), planner="remaining",
                                    clearance=path.clearance)


def passed_path(path: CentroidPath, progress: float) -> CentroidPath | None:
    """γ from its start to the point the team had reached, or None there."""
    if progress <= 1e-6:
        return None
    points = np.vstack([path.array[path.s < progress - 1e-6], path.at(progress)[None]])
    if len(points) < 2:
        return None
    return CentroidPath.from_points(points, raw=points.tolist(), planner="passed",
                                    clearance=path.clearance)


def without_robots(problem: Problem, robots: Sequence[str], poses: dict) -> tuple[Problem, dict]:
    """The problem and poses with `robots` (failed in the same moment as the trigger's)
    taken out of the team, in its remaining slots, and standing as obstacles where they
    stopped."""
    if not robots:
        return problem, poses
    team = resized_team(problem.team, [r for r in problem.team.robot_ids if r not in robots],
                        keep_slots=True)
    discs = tuple(Obstacle.from_circle(f"failed-{r}", poses[r][:2], problem.team.robot_radius)
                  for r in robots)
    task = problem.task
    if task.positions is not None:
        task = attrs.evolve(task, positions={r: p for r, p in task.positions.items()
                                             if r not in robots})
    if task.headings is not None:
        task = attrs.evolve(task, headings={r: h for r, h in task.headings.items()
                                            if r not in robots})
    new = attrs.evolve(problem, team=team, obstacles=tuple(problem.obstacles) + discs, task=task)
    return new, {r: p for r, p in poses.items() if r not in robots}


def replanning_problems(problem: Problem, snapshot: Snapshot):
    """The problems to try, best first, each with γ to reuse (None: plan γ anew): a team
    that changes size takes the template for its new count, or, if that cannot be
    planned from where the robots stand (say, mid-corridor), keeps its remaining slots;
    then the template for its count along a γ planned anew; last, after a failure, the
    first with its goal slots handed out by the ways to them (`reachable_slots`)."""
    first = replanning_problem(problem, snapshot)
    yield first
    if snapshot.trigger.kind in ("robot_failed", "robot_joined"):
        yield replanning_problem(problem, snapshot, keep_slots=True)
        if first[1] is not None:  # γ_rem may lead the team past the failed robots where
            yield first[0], None  # it no longer fits (a bypass): plan γ anew round them
    if snapshot.trigger.kind == "robot_failed":
        reached = reachable_slots(first[0])
        if reached is not None:  # a slot beyond the wall failed robots make near the goal
            yield reached, first[1]


#: teams up to this size may have their goal slots handed out by the ways to them
REACHED_SLOTS_MAX = 16
#: 1/m: the weight of the squared ways beside their sum in that hand-out (a tie-break)
EVEN_WAYS = 1e-4


def reachable_slots(problem: Problem) -> Problem | None:
    """The problem with the goal slots handed to the robots so that the ways from where
    they stand to their slots (shortest discs' paths at r + δ, round the failed robots)
    are the shortest in total: robots handed slots by their order along γ may have to go
    round failed robots resting side by side near the goal. None where that hands out the
    slots as they are (or the team is larger than REACHED_SLOTS_MAX, or the task has no
    goal heading to place the slots with)."""
    from scipy.optimize import linear_sum_assignment

    from eflux_core.numerics.shortest_path import disc_path_lengths, obstacles_near

    team, task = problem.team, problem.task
    if task.positions is None or task.goal_heading is None or \
            team.formation.count > REACHED_SLOTS_MAX:
        return None
    offsets = team.formation.array
    slots = team.formation.placed(task.goal, task.goal_heading)
    here = np.array([task.positions[r] for r in team.robot_ids], dtype=float)
    nearby = obstacles_near(problem.obstacles, np.vstack([here, slots]), 2.0)
    lengths = disc_path_lengths(problem.workspace, nearby, here, slots, team.clearance)
    # several hand-outs often tie in total (robots in a row swapping slots): the one with
    # the most even ways wins, not whichever rounding of the lengths comes first
    cost = np.where(np.isfinite(lengths), lengths + EVEN_WAYS * lengths ** 2, 1e6)
    rows, cols = linear_sum_assignment(cost)
    order = cols[np.argsort(rows)]
    if np.array_equal(order, np.arange(len(here))):
        return None
    formation = Formation.from_offsets(team.formation.name, team.robot_ids, offsets[order],
                                       team.formation.edges, team.formation.size)
    return attrs.evolve(problem, team=attrs.evolve(team, formation=formation))


def replanning_problem(problem: Problem, snapshot: Snapshot, *, keep_slots: bool = False
                       ) -> tuple[Problem, CentroidPath | None]:
    """The problem to plan from the snapshot, and γ to reuse (None: plan γ anew)."""
    trigger = snapshot.trigger
    team, obstacles, goal = problem.team, problem.obstacles, problem.task.goal
    if trigger.kind == "robot_failed":
        team = resized_team(team, [r for r in team.robot_ids if r != trigger.robot],
                            keep_slots=keep_slots)
        x, y, _ = snapshot.poses[trigger.robot]
        obstacles = obstacles + (Obstacle.from_circle(f"failed-{trigger.robot}", (x, y),
                                                      problem.team.robot_radius),)
    elif trigger.kind == "robot_joined":
        team = resized_team(team, list(team.robot_ids) + [trigger.robot], keep_slots=keep_slots)
    elif trigger.kind == "formation_changed":
        team = attrs.evolve(team, formation=switched_formation(team.formation, trigger.formation))
    elif trigger.kind == "goal_changed":
        goal = trigger.goal
    positions = {r: snapshot.poses[r][:2] for r in team.robot_ids}
    world = World(problem.workspace, obstacles)
    if not keep_slots and trigger.kind in ("robot_failed", "robot_joined", "formation_changed"):
        team = attrs.evolve(team, formation=matched_slots(
            team.formation, positions, snapshot.remaining_path, world=world,
            passed=snapshot.passed_path))
    headings = [snapshot.poses[r][2] for r in team.robot_ids]
    centroid = np.mean(list(positions.values()), axis=0)
    heading = math.atan2(np.mean(np.sin(headings)), np.mean(np.cos(headings)))
    # a new goal, or a restarted world (the robots stand where the new world has them),
    # is planned in full
    reuse = None if trigger.kind in ("goal_changed", "world_restarted") else snapshot.remaining_path
    if reuse is not None and not _clear(world, reuse, team.clearance):
        reuse = None  # the failed robot blocks γ_rem: plan around it
    # the survivors' slots and the centroid (where γ ends) clear of the failed robot
    placed = goal_placement(world, team, goal, _arrival_heading(reuse, snapshot, goal),
                            centre=trigger.kind == "robot_failed")
    if placed is not None and np.linalg.norm(np.subtract(placed[0], goal)) > 1e-9:
        goal, reuse = placed[0], None  # an obstacle (the failed robot) holds the goal: move it
    task = Task(start=_free_start(world, centroid, snapshot.remaining_path, team.clearance),
                goal=goal, heading=heading, positions=positions,
                goal_heading=None if placed is None else placed[1],
                headings={r: snapshot.poses[r][2] for r in team.robot_ids})
    new = attrs.evolve(problem, team=team, obstacles=obstacles, task=task)
    if reuse is not None:
        reuse = attrs.evolve(reuse, clearance=team.clearance)
    return new, reuse


def cut_off(problem: Problem, snapshot: Snapshot) -> list[str]:
    """The survivors of a failure that cannot reach the goal from where they stopped."""
    if snapshot.trigger.kind != "robot_failed":
        return []
    candidate, _ = replanning_problem(problem, snapshot)
    world = World(candidate.workspace, candidate.obstacles)
    return unreachable(world, candidate.team.clearance, dict(candidate.task.positions or {}),
                       candidate.task.goal)


def partial_arrival(arrived: Iterable[str], cut_off: Mapping[str, str]) -> str:
    """The end of a mission some survivors could not finish: who arrived, who held, why."""
    held, why = ", ".join(cut_off), next(iter(cut_off.values()))
    return (f"a partial arrival: {', '.join(arrived)} reached the goal; {held} held where "
            f"{'it' if len(cut_off) == 1 else 'they'} stopped, cut off: {why}")


def no_way_through(problem: Problem, snapshot: Snapshot) -> str | None:
    """Why no admissible motion exists after a failure, when none does: the robots that
    cannot reach the goal from where they stopped, and what blocks them; None otherwise."""
    stuck = cut_off(problem, snapshot)
    if not stuck:
        return None
    failed = snapshot.trigger.robot
    x, y, _ = snapshot.poses[failed]
    return (f"no admissible motion exists: {', '.join(stuck)} cannot reach the goal from "
            f"where {'it' if len(stuck) == 1 else 'they'} stopped, because the failed robot "
            f"{failed}, standing at ({x:.2f}, {y:.2f}), closes the way (a robot needs "
            f"2(r+δ) = {problem.team.separation:.2f} m of free width to pass, and no path "
            f"goes around it)")


def _arrival_heading(path: CentroidPath | None, snapshot: Snapshot, goal) -> float:
    """The direction the team arrives at the goal in: γ_rem's last, or the straight way."""
    rest = path if path is not None else snapshot.remaining_path
    if rest.length > 1e-6 and np.linalg.norm(rest.array[-1] - np.asarray(goal)) < 1e-6:
        return float(rest.heading(rest.length))
    start = rest.array[0]
    return math.atan2(goal[1] - start[1], goal[0] - start[0])


def matched_slots(formation: Formation, positions: Mapping[str, Point],
                  path: CentroidPath, world: World | None = None,
                  passed: CentroidPath | None = None) -> Formation:
    """The formation with its slots handed to the robots in the order they stand: robots
    front to back along γ fill the slots front to back, row by row, and within a row
    left to right by where they stand across γ. So robots that stopped in a file, or
    that lost a neighbour, do not cross each other's way to the new shape. With the
    world, where they stand along γ is `standing_progress`."""
    ids = list(formation.robot_ids)
    xy = np.array([positions[r] for r in ids], dtype=float)
    u = path.along_track(xy) if world is None else standing_progress(world, path, xy, passed)
    tangent = path.tangent(u)
    across = np.einsum("ij,ij->i", xy - path.at(u), np.column_stack([-tangent[:, 1], tangent[:, 0]]))
    offsets = formation.array
    slots = np.lexsort((-offsets[:, 1], -offsets[:, 0].round(6)))   # front to back, left first
    robots = np.argsort(-u, kind="stable")
    assigned = np.empty_like(offsets)
    k = 0
    for row in _rows(offsets[slots, 0]):
        members = robots[k:k + len(row)]
        members = members[np.argsort(-across[members], kind="stable")]
        assigned[members] = offsets[slots[row]]
        k += len(row)
    return Formation.from_offsets(formation.name, ids, assigned, formation.edges, formation.size)


PROGRESS_SAMPLE = 0.1  # m between the points of γ a stopped robot is tested to see


def standing_progress(world: World, path: CentroidPath, points: np.ndarray,
                      passed: CentroidPath | None = None) -> np.ndarray:
    """Where stopped robots stand along γ (`along_track`), as a file that has to come
    round a corner does: a robot that does not see its projection on γ (γ is nearest
    across a wall) stands at the nearest point of γ it sees (γ's start if it sees none);
    with `passed` (γ up to γ's start: the way the team came), a robot behind γ's start
    stands where it is along that way, not along γ's first tangent carried backwards
    (which, round a wall's end, ranks the last robot of the file among the first)."""
    xy = np.asarray(points, dtype=float).reshape(-1, 2)
    u = path.along_track(xy)
    if passed is not None and passed.length > 1e-6:
        behind = u < 0
        u[behind] = np.minimum(passed.along_track(xy[behind]) - passed.length, 0.0)
    ahead = np.flatnonzero(u > 0)
    hidden = ahead[~world.sees(xy[ahead], path.at(u[ahead]))]
    if not hidden.size:
        return u
    s = np.linspace(0.0, path.length, max(int(math.ceil(path.length / PROGRESS_SAMPLE)), 1) + 1)
    samples = path.at(s)
    for i in hidden:
        visible = world.sees(np.repeat(xy[i:i + 1], len(s), axis=0), samples)
        near = np.linalg.norm(samples - xy[i], axis=1)
        u[i] = s[int(np.argmin(np.where(visible, near, np.inf)))] if visible.any() else 0.0
    return u


def _rows(x: np.ndarray) -> list[np.ndarray]:
    """Index runs of (sorted, descending) x that are level with each other."""
    breaks = np.flatnonzero(np.abs(np.diff(x)) > 1e-6) + 1
    return np.split(np.arange(len(x)), breaks)


#: m beyond r + δ that γ_rem's start keeps: path planners check a clearance grown by their
#: own tolerances (OMPL's free region by 0.6 % and 5 mm), and a failed robot's disc is a
#: circumscribed polygon (maze-14: a centroid 0.254 m from the failed r1 was refused)
START_ROOM = 0.02


def _free_start(world: World, centroid: np.ndarray, rest: CentroidPath, clearance: float) -> Point:
    """The centroid, or (when it is inside an obstacle, as between two split subgroups,
    or closer to one than r + δ + START_ROOM) the first sample of γ_rem a single robot
    can stand on, or else the nearest such point within 1 m of the centroid."""
    candidates = np.vstack([centroid[None], rest.array[1:],
                            rings(centroid, 0.05, 1.0, 36).reshape(-1, 2)])
    value, _ = world.clearance(candidates, reach=clearance + 0.1)
    free = np.flatnonzero(value >= clearance + START_ROOM)
    return tuple(candidates[free[0]] if free.size else centroid)


def rendezvous(team: Team, snapshot: Snapshot, robot: str) -> Point:
    """Where a joining robot drives before it counts: just behind the stopped team, on
    its heading, clear of every member by 2(r + δ). The replan then folds it into the
    new formation from there."""
    members = np.array([snapshot.poses[r][:2] for r in team.robot_ids if r != robot])
    headings = [snapshot.poses[r][2] for r in team.robot_ids if r != robot]
    heading = math.atan2(np.mean(np.sin(headings)), np.mean(np.cos(headings)))
    back = -np.array([math.cos(heading), math.sin(heading)])
    centroid = members.mean(axis=0)
    reach = float(np.max((members - centroid) @ back, initial=0.0))
    return tuple(centroid + back * (reach + team.separation + 0.1))


def _clear(world: World, path: CentroidPath, clearance: float) -> bool:
    value, _ = world.segment_clearance(path.array[:-1], path.array[1:], reach=clearance + 0.1)
    return bool(value[1:].min(initial=np.inf) >= clearance) if len(value) > 1 else True


def resized_team(team: Team, robot_ids: list[str], *, keep_slots: bool = False) -> Team:
    """The team with these robots: the same template at the new count if it takes it,
    else the template usual for that count. With `keep_slots` (and for custom formations)
    the remaining robots keep their slots and a newcomer trails the formation."""
    old = team.formation
    if old.name in TEMPLATES and old.size is not None and not keep_slots:
        name = old.name if takes_count(old.name, len(robot_ids)) else \
            TEMPLATE_FOR_COUNT.get(len(robot_ids), "circle")
        size = roomy_size(name, old.size, len(robot_ids), team.separation)
        formation = from_template(name, size, len(robot_ids), robot_ids=robot_ids)
    else:
        kept = [old.offsets[old.robot_ids.index(r)] for r in robot_ids if r in old.robot_ids]
        if len(kept) != len(robot_ids):
            radius = max(np.linalg.norm(old.array, axis=1).max(), team.separation)
            kept += [(0.0, -radius - team.separation)] * (len(robot_ids) - len(kept))
        formation = Formation.from_offsets("custom", robot_ids, kept, size=old.size)
    return attrs.evolve(team, formation=formation)


def roomy_size(name: str, size: float, count: int, separation: float) -> float:
    """`size`, or the template's footprint grown until its neighbours stand `separation`
    apart: a template at the old size can put fewer robots closer (12 robots on a 1.5 m
    square's perimeter stand 0.5 m apart; 11 on a 1.5 m circle, 0.42 m)."""
    offsets = from_template(name, size, count).array
    if len(offsets) < 2:
        return size
    gaps = np.linalg.norm(offsets[:, None] - offsets[None], axis=-1)
    closest = float(gaps[np.triu_indices(len(offsets), 1)].min())
    return size if closest >= separation else size * separation / max(closest, 1e-9) * (1 + 1e-6)


def switched_formation(old: Formation, name: str) -> Formation:
    if not takes_count(name, old.count):
        raise ValueError(f"the {name} template takes {count_rule(name)} robots, not {old.count}")
    return from_template(name, old.size or 1.5, old.count, robot_ids=list(old.robot_ids))


def rendezvous_problem(problem: Problem, poses, robot: str, meet) -> Problem:
    """A one-robot problem: the joining robot from where it stands to its rendezvous,
    around the obstacles and the stopped team (each member a disk of radius r)."""
    r = problem.team.robot_radius
    members = tuple(Obstacle.from_circle(f"robot-{rid}", pose[:2], r)
                    for rid, pose in poses.items() if rid != robot)
    x, y, theta = poses[robot]
    team = Team(robot_radius=r, safety_margin=problem.team.safety_margin,
                formation=Formation.from_offsets("single", [robot], [(0.0, 0.0)]))
    task = Task(start=(x, y), goal=tuple(meet), heading=theta, positions={robot: (x, y)})
    return attrs.evolve(problem, name=f"{problem.name}-rendezvous-{robot}", team=team,
                        obstacles=tuple(problem.obstacles) + members, task=task)
