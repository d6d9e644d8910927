"""Online replanning from a snapshot of stopped robots (the planning side; the Zenoh
processes that trigger it are tested in test_distributed.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eflux_core.inputs import scenario
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.numerics.replanning import (
    Trigger,
    rendezvous,
    replanning_problems,
    resized_team,
    take_snapshot,
)
from eflux_runtime.plugins import load_registry

REGISTRY = load_registry(autoload=False)


@pytest.fixture(scope="module")
def executed():
    """The 1.2 m corridor's plan and the team's poses along it at a given time."""
    problem = scenario.load("corridor-1.2-square")
    result = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None)).run()
    timed = result.timed

    def poses_at(t):
        k = int(np.searchsorted(timed.plan.times, t))
        return {r: (*timed.plan.array[k, i], 0.0) for i, r in enumerate(timed.plan.robots)}

    return problem, result, poses_at


def replan(problem, snapshot):
    for candidate, path in replanning_problems(problem, snapshot):
        result = Planner(candidate, REGISTRY.select({}), EventBus(lambda e: None), path=path).run()
        if result.admissible:
            return candidate, path, result
    raise AssertionError("no admissible replan")


def test_after_the_reused_path_the_last_candidate_plans_the_path_anew(executed):
    """γ_rem may lead past the failed robot where the team no longer fits (a bypass it
    half closes): the last candidate is the first one's problem with γ planned anew."""
    problem, result, poses_at = executed
    snapshot = take_snapshot(Trigger("robot_failed", robot="r2"), 3.0, poses_at(3.0),
                             result.path, result.timed)
    candidates = list(replanning_problems(problem, snapshot))
    (first, reused), (kept, _), (last, anew) = candidates[:3]
    assert reused is not None and anew is None
    assert last == first and kept.team.formation.name != first.team.formation.name
    for reached, path in candidates[3:]:  # the slots handed out by the ways to them
        assert path is reused and reached.team.robot_ids == first.team.robot_ids
        assert sorted(map(tuple, reached.team.formation.array.round(9))) == \
            sorted(map(tuple, first.team.formation.array.round(9)))


def test_a_failed_robot_leaves_a_three_robot_formation_that_starts_where_it_stopped(executed):
    problem, result, poses_at = executed
    poses = poses_at(3.0)
    snapshot = take_snapshot(Trigger("robot_failed", robot="r2"), 3.0, poses, result.path, result.timed)
    assert snapshot.remaining_path.length < result.path.length
    assert len(snapshot.remaining_plan.stations) < len(result.timed.plan.stations)
    candidate, path, replanned = replan(problem, snapshot)
    assert candidate.team.robot_ids == ("r1", "r3", "r4")
    assert candidate.team.formation.name == "triangle"
    assert path is not None  # γ_rem reused
    failed = candidate.obstacle("failed-r2")
    assert np.allclose(failed.center, poses["r2"][:2])
    first = replanned.final.plan.array[0]
    assert np.allclose(first, [poses[r][:2] for r in candidate.team.robot_ids], atol=1e-9)
    assert np.linalg.norm(replanned.final.plan.array[-1].mean(axis=0) - problem.task.goal) < 1e-6


def test_a_failure_mid_corridor_keeps_the_remaining_slots(executed):
    problem, result, poses_at = executed
    snapshot = take_snapshot(Trigger("robot_failed", robot="r2"), 8.0, poses_at(8.0),
                             result.path, result.timed)
    candidate, _, replanned = replan(problem, snapshot)
    assert replanned.admissible and len(candidate.team.robot_ids) == 3


def test_a_goal_change_replans_in_full_and_a_formation_switch_reuses_the_path(executed):
    problem, result, poses_at = executed
    poses = poses_at(3.0)
    goal = take_snapshot(Trigger("goal_changed", goal=(16.0, 5.0)), 3.0, poses, result.path, result.timed)
    candidate, path, replanned = replan(problem, goal)
    assert path is None and candidate.task.goal == (16.0, 5.0)
    assert np.linalg.norm(replanned.final.plan.array[-1].mean(axis=0) - [16.0, 5.0]) < 1e-6
    switch = take_snapshot(Trigger("formation_changed", formation="diamond"), 3.0, poses,
                           result.path, result.timed)
    candidate, path, replanned = replan(problem, switch)
    assert path is not None and candidate.team.formation.name == "diamond"
    assert replanned.final.verdict.admissible


def test_a_joining_robot_gets_a_slot_and_a_rendezvous_behind_the_team(executed):
    problem, result, poses_at = executed
    poses = dict(poses_at(3.0))
    poses["r5"] = (1.0, 1.0, 0.0)
    snapshot = take_snapshot(Trigger("robot_joined", robot="r5"), 3.0, poses, result.path, result.timed)
    team = resized_team(problem.team, list(problem.team.robot_ids) + ["r5"])
    assert team.robot_ids[-1] == "r5" and team.formation.name == "wedge"
    meeting = np.array(rendezvous(team, snapshot, "r5"))
    members = np.array([poses[r][:2] for r in problem.team.robot_ids])
    assert np.linalg.norm(members - meeting, axis=1).min() >= team.separation
    assert meeting[0] < members[:, 0].min()  # behind a team heading +x
    poses["r5"] = (*meeting, 0.0)
    moved = take_snapshot(Trigger("robot_joined", robot="r5"), 3.0, poses, result.path, result.timed)
    candidate, _, replanned = replan(problem, moved)
    assert candidate.team.robot_ids == ("r1", "r2", "r3", "r4", "r5") and replanned.admissible


def test_survivors_that_drove_on_past_the_failed_robot_replan_from_where_they_are(executed):
    problem, result, poses_at = executed
    poses = dict(poses_at(5.0))
    behind = poses_at(2.0)["r2"]
    poses["r2"] = behind  # r2 died 3 s ago; the others kept going
    snapshot = take_snapshot(Trigger("robot_failed", robot="r2"), 5.0, poses, result.path, result.timed)
    survivors = np.mean([poses[r][:2] for r in ("r1", "r3", "r4")], axis=0)
    assert np.allclose(snapshot.remaining_path.array[0], result.path.at(result.path.project(survivors)))
    _, _, replanned = replan(problem, snapshot)
    assert replanned.admissible


def test_a_robot_failed_in_the_goal_formation_moves_the_goal_to_the_nearest_placement(executed):
    """r1 stops two stations before the end, where the survivors' triangle would stand
    around X_g: the goal shifts to the nearest placement that keeps every slot r+δ from
    the failed robot, and the survivors are planned into it."""
    from eflux_core.numerics.geometry import World

    problem, result, _ = executed
    timed = result.timed
    k = len(timed.plan.times) - 3
    poses = {r: (*timed.plan.array[k, i], 0.0) for i, r in enumerate(timed.plan.robots)}
    snapshot = take_snapshot(Trigger("robot_failed", robot="r1"), float(timed.plan.times[k]),
                             poses, result.path, timed)
    candidate, _, replanned = replan(problem, snapshot)
    shift = np.linalg.norm(np.subtract(candidate.task.goal, problem.task.goal))
    assert 0.0 < shift < 0.3
    end = replanned.final.plan.array[-1]
    assert np.linalg.norm(end.mean(axis=0) - candidate.task.goal) < 1e-6
    clearance, _ = World(candidate.workspace, candidate.obstacles).clearance(end, 1.0)
    assert clearance.min() >= candidate.team.clearance - 1e-6


#: where a 12-robot comb team stood 18.4 s into its plan when r1 failed (a recorded run):
#: the front half out of the first opening, the rest in a file round wall1's end
STOPPED_ROUND_THE_WALL = {
    "r1": (5.385, 9.520, -1.303), "r2": (5.208, 10.167, -1.382), "r3": (5.393, 10.857, -0.817),
    "r4": (4.686, 11.278, -0.383), "r5": (4.110, 11.437, -0.188), "r6": (3.230, 11.616, -0.235),
    "r7": (3.039, 9.247, 2.003), "r8": (2.766, 9.815, 2.028), "r9": (2.962, 10.340, 1.647),
    "r10": (3.034, 11.071, -0.103), "r11": (4.924, 10.599, -0.758), "r12": (4.516, 10.786, -0.339),
}


@pytest.mark.slow
def test_a_file_stopped_round_a_walls_end_replans_round_it_in_the_order_it_stands():
    """γ_rem starts at the survivors' centroid in the opening, so the robots still west of
    wall1 all lie behind its start. They come round the wall's end (not through it) and
    in the order of their way there: the last round the corner fills the last row."""
    from test_validator import shapely_violations

    problem = scenario.load(Path(__file__).parent / "scenarios" / "comb-12.toml")
    result = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None)).run()
    snapshot = take_snapshot(Trigger("robot_failed", robot="r1"), 18.4, STOPPED_ROUND_THE_WALL,
                             result.path, result.timed)
    candidate, _, replanned = replan(problem, snapshot)
    x = replanned.final.plan.array
    # r11 and r12 braked to 0.45 m of each other: that pair may part, never come closer
    start = np.linalg.norm(x[0][:, None] - x[0][None], axis=-1)
    tight = {(i, j) for i, j in zip(*np.nonzero(start < candidate.team.separation)) if i < j}
    assert [f for f in shapely_violations(candidate, x)
            if not (f.startswith("pair") and tuple(map(int, f.split()[2:])) in tight)] == []
    for i, j in tight:
        assert np.linalg.norm(x[:, i] - x[:, j], axis=1).min() >= start[i, j] - 1e-6
    slots = candidate.team.formation.array
    ids = list(candidate.team.robot_ids)
    # r7, the farthest round the corner, takes a slot in the rearmost row
    assert slots[ids.index("r7"), 0] == pytest.approx(slots[:, 0].min())


#: The same comb's file at 75 % of its run, through wall4's opening, when r5 fails.
STOPPED_IN_THE_LAST_OPENING = {
    "r1": (18.348, 0.913, 0.874), "r2": (17.383, 0.672, 0.044), "r3": (16.863, 1.523, -1.22),
    "r4": (16.613, 2.25, -1.212), "r5": (16.366, 2.899, -1.207), "r6": (16.069, 3.688, -1.184),
    "r7": (14.918, 5.029, -0.864), "r8": (15.542, 4.43, -0.852), "r9": (15.433, 3.799, -1.164),
    "r10": (15.701, 3.173, -1.15), "r11": (15.875, 2.648, -1.208), "r12": (16.277, 1.598, -1.205),
}


@pytest.mark.slow
def test_a_replan_left_just_short_by_the_refiner_is_refined_again_from_where_it_ended():
    """The first refined replan (benchmarks/bench_failures.py, held-out comb, r5 at 75 %)
    keeps r7 0.228 m from the failed r5, short of r + δ = 0.25 m: the refiner's trust
    region lies round the first candidate, far from the clear plan. The retry offers Π*
    as it stands, the refiner takes it on from a trust region round Π*, and it clears."""
    from test_validator import shapely_violations

    problem = scenario.load(Path(__file__).parent / "scenarios" / "comb-12.toml")
    result = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None)).run()
    snapshot = take_snapshot(Trigger("robot_failed", robot="r5"), 55.1,
                             STOPPED_IN_THE_LAST_OPENING, result.path, result.timed)
    (candidate, path), *_ = replanning_problems(problem, snapshot)
    events = []
    replanned = Planner(candidate, REGISTRY.select({}), EventBus(events.append), path=path).run()
    assert replanned.admissible
    verdicts = [e.payload for e in events if e.kind == "verdict"]
    candidates = [e.payload for e in events if e.kind == "candidate"]
    assert not verdicts[1].admissible  # attempt 1, refined
    assert candidates[1].note == "attempt 2: Π* refined again"
    assert candidates[1].array.tolist() == events[[e.kind for e in events].index("refined")
                                                  ].payload.plan.array.tolist()
    assert shapely_violations(candidate, replanned.final.plan.array) == []


@pytest.mark.parametrize("formation, size, count", [("square", 1.5, 12), ("grid", 2.0, 24),
                                                   ("circle", 1.5, 8)])
def test_survivors_get_a_template_whose_neighbours_keep_the_separation(formation, size, count):
    """A template at the team's old size can stand fewer robots closer: 12 robots on a
    1.5 m square's perimeter are exactly 2(r+δ) apart, 11 of them 0.40 m. The survivors'
    template grows until they are not."""
    from eflux_core.model.formations import from_template
    from eflux_core.model.problem import Team

    team = Team(robot_radius=0.15, safety_margin=0.1,
                formation=from_template(formation, size, count))
    for lost in range(1, 4):
        smaller = resized_team(team, list(team.robot_ids[lost:]))
        xy = smaller.formation.array
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(len(xy), 1)]
        assert gaps.min() >= team.separation - 1e-9, (formation, count - lost)
        assert smaller.formation.size >= size


def test_a_survivor_stopped_inside_the_margin_is_not_cut_off():
    """A survivor that braked to a stop 0.1 m from a failed robot's body (inside r+δ,
    not touching) can still step away: it is in the piece of free space next to it."""
    from eflux_core.model.problem import Obstacle
    from eflux_core.numerics.geometry import World
    from eflux_core.numerics.placement import unreachable

    problem = scenario.load("corridor-1.2-square")
    r, clearance = problem.team.robot_radius, problem.team.clearance
    failed = Obstacle.from_circle("failed-r1", (3.0, 4.0), r)
    world = World(problem.workspace, problem.obstacles + (failed,))
    stopped = {"r2": (3.0 - 2 * r - 0.1, 4.0), "r3": (1.0, 1.0)}
    assert 2 * r < np.linalg.norm(np.subtract(stopped["r2"], (3.0, 4.0))) < r + clearance
    assert unreachable(world, clearance, stopped, problem.task.goal) == []


@settings(max_examples=60, deadline=None)
@given(wall=st.floats(0.16, 0.22), ahead=st.floats(0.42, 0.5), across=st.floats(-0.1, 0.1))
def test_a_survivor_stopped_inside_the_margin_steps_out_without_coming_closer(wall, ahead, across):
    """Braked to rest by a wall and a robot that stopped dead (comb-3 and bypasses-3 met
    it), a survivor's way into the new plan first steps to the nearest point that keeps
    the clearance, never closer to anything than it stood (the validator's rule for a
    start inside the margin; the straight blend passed 0.169 m from the failed robot)."""
    from eflux_core.model.problem import Obstacle, Workspace
    from eflux_core.numerics.geometry import World
    from eflux_plugins.geometric_waypoints import stepped_out

    start = np.array([wall, 2.0])  # `wall` from the workspace's edge at x = 0
    failed = Obstacle.from_circle("failed-r1", (wall + ahead, 2.0 + across), 0.15)
    world = World(Workspace.from_size(6.0, 4.0), (failed,))
    rho = 0.31
    clearance = world.clearance(start[None])[0][0]
    out = stepped_out(world, start, rho)
    assert clearance < rho and world.clearance(out[None])[0][0] >= rho
    assert world.segment_clearance(start[None], out[None])[0][0] >= clearance - 1e-9
    assert np.linalg.norm(out - start) <= 0.6 + 1e-9


@settings(max_examples=12, deadline=None)
@given(room=st.floats(-0.1, 0.015))
def test_the_replan_starts_where_the_path_planner_lets_a_robot_stand(executed, room):
    """The survivors' centroid may stop just over r + δ from the failed robot: maze-14,
    r1 failed at 85 %, stopped 0.254 m from it, and every candidate was refused by the path
    planner ("0.254 m from obstacle 'failed-r1', ... needs 0.250 m"), which checks a
    clearance grown by its own tolerances; or within r + δ of it (funnel-16, 0.231 m).
    The start of every candidate is in the planner's own free region."""
    from shapely import contains_xy

    from eflux_core.kernel.contracts import PathQuery
    from eflux_plugins.ompl_path import free_region

    problem, result, poses_at = executed
    poses = dict(poses_at(3.0))
    centroid = np.mean([poses[r][:2] for r in ("r1", "r3", "r4")], axis=0)
    r, clearance = problem.team.robot_radius, problem.team.clearance
    poses["r2"] = (centroid[0], centroid[1] + r + clearance + room, 0.0)
    snapshot = take_snapshot(Trigger("robot_failed", robot="r2"), 3.0, poses, result.path,
                             result.timed)
    for candidate, _ in replanning_problems(problem, snapshot):
        start = candidate.task.start
        assert contains_xy(free_region(PathQuery.for_centroid(candidate)), *start), start


@settings(max_examples=40, deadline=None)
@given(width=st.floats(0.5005, 0.555), behind=st.floats(0.45, 0.8), beyond=st.floats(0.25, 1.5))
def test_a_survivor_behind_a_failed_robot_in_a_throat_eases_in_through_the_gap_it_leaves(
        width, behind, beyond):
    """A survivor at rest behind a robot that failed in a throat, the gap between that
    robot and the wall a little wider than 2(r+δ) (funnel-17: 0.515 m): no way keeping a
    slack beyond r+δ leads past it (and the plan's station at the ease's end may itself
    keep less), so the straight blend into the plan, which passes through the failed
    robot's margin, used to be kept. The way round keeps r+δ at every station, down to a
    gap of 2(r+δ) to the failed robot's outline, which the validator checks."""
    import attrs

    from eflux_core.model.problem import Obstacle, Workspace
    from eflux_core.numerics.geometry import World
    from eflux_core.numerics.shortest_path import FreeSpace
    from eflux_core.numerics.streams import smoothstep
    from eflux_plugins.geometric_waypoints import TURN_IN, _around_obstacles

    problem = scenario.load("corridor-1.2-square")
    r, rho = problem.team.robot_radius, problem.team.clearance
    below = -Obstacle.from_circle("unit", (0.0, 0.0), r).array[:, 1].min()
    centre = np.array([3.0, 1.6 + width + below])  # the wall's top at y = 1.6
    walls = (Obstacle.from_rectangle("floor", (3.0, 0.8), (2.0, 1.6)),
             Obstacle.from_rectangle("roof", (3.0, 3.2 + centre[1] / 2 + r / 2 + 0.1),
                                     (2.0, 4.0 - centre[1] - r - 0.2)))
    failed = Obstacle.from_circle("failed-r4", tuple(centre), r)
    problem = attrs.evolve(problem, workspace=Workspace.from_size(8.0, 4.0),
                           obstacles=(*walls, failed))
    start = centre - [behind, 0.0]
    s = np.arange(0.0, 3.0 + 1e-9, 0.1)
    plan = np.column_stack([centre[0] + beyond - TURN_IN + s, np.full_like(s, 1.6 + width / 2)])
    ease = smoothstep(s / TURN_IN)
    x = ((1 - ease)[:, None] * start + ease[:, None] * plan)[:, None]
    space = FreeSpace(problem.workspace, problem.obstacles, rho)
    assert space.points_free(np.stack([start, plan[10]])).all()
    assert not space.segments_free(x[:-1, 0], x[1:, 0]).all()  # the blend passes too close
    routed = _around_obstacles(x, s, ease, problem)[:, 0]
    clearance, _ = World(problem.workspace, problem.obstacles).clearance(routed)
    assert clearance.min() >= rho - 1e-6, (routed[np.argmin(clearance)], clearance.min())
