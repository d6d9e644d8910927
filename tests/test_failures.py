"""Robot failures injected into executed runs, in one process: the team stops where the
failure finds it (split around the block, at a corridor's mouth, in single file inside
it, at the goal), the survivors replan from there and reach the goal, or the run ends
saying why no admissible motion exists."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import StageContext
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.numerics.geometry import World
from eflux_recordings.reader import read
from eflux_runtime.inprocess.failures import (
    HOLD,
    Failure,
    execute_with_failures,
    parse_failure,
    trackers_of,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def planned(registry):
    done = {}

    def plan(name):
        if name not in done:
            problem = scenario.load(name)
            stages = registry.select({})
            bus = EventBus(lambda e: None)
            result = Planner(problem, stages, bus).run()
            assert result.admissible
            done[name] = problem, stages, bus, result
        return done[name]

    return plan


def fail(planned, name, fraction, robot="r2"):
    problem, stages, bus, result = planned(name)
    trackers = trackers_of(stages, lambda p: StageContext.for_stage(p, stages, bus, "tracking"))
    failure = Failure(robot, round(fraction * result.timed.duration, 3))
    return problem, execute_with_failures(problem, stages, bus, result, [failure], trackers)


def assert_survivors_at_the_goal(problem, run, robot):
    assert run.success, run.message
    (replan,) = run.replans
    assert robot not in replan.robots and len(replan.robots) == len(problem.team.robot_ids) - 1
    final = run.episodes[-1]
    assert not final.result.contacts
    # an independent look at the end: the survivors stand around the goal, clear of the
    # failed robot (now an obstacle) and of each other by their bodies
    ends = final.poses[-1, :, :2]
    assert np.linalg.norm(ends.mean(axis=0) - np.asarray(run.problem.task.goal)) < 0.3
    world = World(run.problem.workspace, run.problem.obstacles)
    clearance, _ = world.clearance(ends, 1.0)
    assert clearance.min() > problem.team.robot_radius
    gaps = np.linalg.norm(ends[:, None] - ends[None], axis=-1)[np.triu_indices(len(ends), 1)]
    assert gaps.min() > 2 * problem.team.robot_radius


@pytest.mark.parametrize("fraction", [0.1, 0.75, 0.92])
def test_a_failure_before_at_the_exit_of_and_near_the_goal_of_the_0_7_m_corridor(planned, fraction):
    problem, run = fail(planned, "corridor-0.7-square", fraction)
    assert_survivors_at_the_goal(problem, run, "r2")


def test_a_failure_in_single_file_inside_the_0_7_m_corridor_ends_saying_why(planned):
    """r2 stops in the 0.7 m corridor with r3 behind it in the file: no motion can bring
    r3 past; the others go on (a partial arrival) and the run says why r3 could not."""
    _, run = fail(planned, "corridor-0.7-square", 0.5)
    assert run.outcome == "partial", run.message
    assert "no admissible motion exists" in run.message and "r3" in run.message
    assert "closes the way" in run.message


def test_a_failure_while_split_around_the_block(planned):
    """r2 stops while the team is split around the block (the planned centroid is inside
    it): each survivor keeps its side of the block, eases in round its corners, and they
    merge behind it."""
    from shapely import Point, Polygon

    problem, _, _, result = planned("challenge-square")
    block = Polygon(problem.obstacle("block").vertices)
    plan = result.timed.plan
    inside = [k for k, x in enumerate(plan.array) if block.contains(Point(x.mean(axis=0)))]
    assert inside
    fraction = plan.times[inside[len(inside) // 2]] / result.timed.duration
    problem, run = fail(planned, "challenge-square", fraction)
    assert_survivors_at_the_goal(problem, run, "r2")


@pytest.mark.parametrize("fraction", [0.45, 0.65])
def test_a_failure_before_and_after_the_1_2_m_corridor(planned, fraction):
    problem, run = fail(planned, "challenge-square", fraction)
    assert_survivors_at_the_goal(problem, run, "r2")


def test_a_failure_as_the_team_arrives_moves_the_survivors_into_the_goal_formation(planned):
    """r3 stops when the team's centroid is already at the goal: the replan's γ has no
    length, and the survivors ease from where they stand into the goal formation."""
    problem, run = fail(planned, "challenge-square", 0.95, robot="r3")
    assert run.replans[0].planning.path.length < 1e-6
    assert_survivors_at_the_goal(problem, run, "r3")


def closed_off(problem, run, robot) -> set[str]:
    """An independent look (shapely) at who cannot reach the goal: the survivors whose
    stopped centre lies in another piece of the free space than the goal, once the failed
    robot's disc is taken out of it."""
    from shapely import Point, Polygon, unary_union

    snapshot_at = run.episodes[1].poses[-1]
    robots = list(run.episodes[1].robots)
    clearance = problem.team.clearance
    where = dict(zip(robots, map(tuple, snapshot_at[:, :2])))
    free = Polygon(problem.workspace.boundary).buffer(-clearance).difference(unary_union(
        [Polygon(o.vertices).buffer(clearance) for o in problem.obstacles]
        + [Point(where[robot]).buffer(problem.team.robot_radius + clearance)]))
    pieces = list(getattr(free, "geoms", [free]))
    goal_piece = next(k for k, g in enumerate(pieces) if g.distance(Point(problem.task.goal)) < 1e-6)
    return {r for r, p in where.items() if r != robot and
            min(range(len(pieces)), key=lambda k: pieces[k].distance(Point(p))) != goal_piece}


@pytest.mark.parametrize("name", ["challenge-square", "corridor-0.7-square"])
def test_a_failure_at_ten_moments_ends_with_the_survivors_at_the_goal_or_no_way_through(planned,
                                                                                       name):
    """r2 fails at 5 %, 15 %, ... 95 % of the plan: the survivors reach the goal, except
    where the failed robot cuts a survivor off from it (checked apart from the planner);
    then the run says so."""
    for k in range(10):
        problem, run = fail(planned, name, (k + 0.5) / 10)
        if len(run.episodes) == 1:  # the team was within the goal tolerance already
            assert run.success and run.episodes[0].result.outcome == "success"
            continue
        stuck = closed_off(problem, run, "r2")
        if stuck:
            assert run.outcome in ("partial", "no_admissible_plan"), (k, run.message)
            assert "no admissible motion exists" in run.message
            assert all(r in run.message for r in stuck)
        else:
            assert_survivors_at_the_goal(problem, run, "r2")


def test_a_robot_closing_in_fast_behind_the_failed_one_steers_round_where_it_stops(planned):
    """At 45 % of challenge-square r2 closes in on r1 at the 1.2 m corridor's mouth, at
    1.7 m/s and 1.25 m behind it, faster than r1: when r1 fails and brakes to rest, r2
    cannot stop as short at a_max. It steers round the lane r1 brakes in instead of
    running into it (before, the two touched 1.5 s after the failure)."""
    problem, run = fail(planned, "challenge-square", 0.45, robot="r1")
    hold = run.episodes[1]
    ids = list(hold.robots)
    a, b = ids.index("r1"), ids.index("r2")
    gap = np.linalg.norm(hold.poses[:, a, :2] - hold.poses[:, b, :2], axis=1)
    assert gap.min() > 2 * problem.team.robot_radius
    assert_survivors_at_the_goal(problem, run, "r1")


def test_failure_specs_are_parsed_or_refused_with_an_example():
    assert parse_failure("r3@12.5") == Failure("r3", 12.5)
    assert parse_failure("r3@12.5:dead") == Failure("r3", 12.5, "dead")
    with pytest.raises(Exception, match="ROBOT@SECONDS"):
        parse_failure("r3 at 12")


def test_eflux_run_fail_replans_records_and_draws_the_survivors(tmp_path):
    from conftest import run_eflux
    from distributed_harness import check_trajectories

    run, trajectory = tmp_path / "fail.mcap", tmp_path / "fail.json"
    result = run_eflux("run", "challenge-square", "--fail", "r2@6.6", "-o", run,
                       "--trajectory-json", trajectory, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "r2 fails at t=6.6 s" in result.stderr and "3 robots in a triangle" in result.stderr
    assert "episode: success" in result.stdout
    # the file holds the whole run, as the Zenoh coordinator's does: r2 stands where it
    # braked to rest in the hold, the survivors end in their triangle at the goal
    data = json.loads(trajectory.read_text())
    rest = read(run).of_kind("snapshot")[0].payload.poses["r2"][:2]
    r2 = np.array(data["robots"]["r2"])
    moving = np.flatnonzero(np.linalg.norm(r2[:, 1:3] - rest, axis=1) > 1e-6)
    stopped_at = r2[moving[-1] + 1, 0]
    assert 6.6 < stopped_at < 6.6 + HOLD and r2[-1, 0] > stopped_at + 10.0
    check_trajectories(data, scenario.load("challenge-square"), final_team=("r1", "r3", "r4"),
                       stopped={"r2": (stopped_at, rest)})
    audit = run_eflux("audit", run, cwd=tmp_path)
    assert audit.returncode == 0 and "clean" in audit.stdout, audit.stdout + audit.stderr
    picture = run_eflux("render", run, "-o", tmp_path / "fail.png", cwd=tmp_path)
    assert picture.returncode == 0, picture.stderr
    assert (tmp_path / "fail.png").stat().st_size > 10_000
    # the summary and the picture tell the whole story: the failure, the replan, the run's
    # L_total in both; r2 drawn with the others and marked where it stopped
    import re

    from eflux_runtime.offline.render import Scene, _title

    said = re.search(r"failure: r2 failed at t=6\.6 s at \([\d.]+, [\d.]+\) m and braked "
                     r"straight on to rest at \(([\d.]+), ([\d.]+)\) m", result.stdout)
    assert said and np.allclose([float(said.group(1)), float(said.group(2))], rest, atol=0.006)
    assert "replans: 1, going on as 3 robots in a triangle" in result.stdout
    scene = Scene.from_recording(run)
    assert "r2" in scene.robots and [s.trigger.robot for s in scene.stops] == ["r2"]
    total = float(re.search(r"L_total (\d+\.\d+)", result.stdout).group(1))
    titled = float(re.search(r"L_total (\d+\.\d+) m", _title(scene)).group(1))
    assert abs(titled - total) <= 0.05 + 1e-9 and "r2 failed, 1 replan(s)" in _title(scene)


def test_eflux_run_fail_says_why_when_nothing_can_pass_and_refuses_unknown_robots(tmp_path):
    from conftest import run_eflux

    # 5.1 s: r2 in the corridor (the failure-safe spacing slows the team into its mouth)
    blocked = run_eflux("run", "corridor-0.7-square", "--fail", "r2@5.1", "--no-record",
                        cwd=tmp_path)
    assert blocked.returncode == 3  # a partial arrival: r3, behind r2, is cut off
    assert "no admissible motion exists" in blocked.stderr and "closes the way" in blocked.stderr
    for spec, words in (("r9@3", "has no robot 'r9'"), ("r2 at 3", "ROBOT@SECONDS")):
        bad = run_eflux("run", "corridor-0.7-square", "--fail", spec, "--no-record", cwd=tmp_path)
        assert bad.returncode == 2 and words in bad.stderr, bad.stderr
        assert bad.stderr.startswith("eflux: error: ") and bad.stderr.count("\n") == 1


def test_eflux_run_fail_dead_says_how_to_time_the_plan_for_robots_that_stop_dead(tmp_path):
    """A robot in file close behind one that stops dead cannot always stop short of it
    (the unseen sweep met it in necks, chicanes and funnels): under the default spacing
    for robots that brake, `--fail R@T:dead` says which option times the plan for both."""
    from conftest import run_eflux

    args = ("run", "corridor-0.7-square", "--fail", "r1@3:dead", "--no-record")
    default = run_eflux(*args, cwd=tmp_path)
    assert default.returncode == 0, default.stderr
    assert "--option time-optimal.failure_spacing=brake-or-dead" in default.stderr
    both = run_eflux(*args, "--option", "time-optimal.failure_spacing=brake-or-dead",
                     cwd=tmp_path)
    assert both.returncode == 0, both.stderr
    assert "failure_spacing" not in both.stderr and "stopped dead" in both.stdout


def test_a_failure_in_a_twelve_robot_field_brakes_each_survivor_as_hard_as_it_can(registry):
    """Twelve robots in a seeded field; r1 fails at 25 % with r2 right behind it at about
    its speed while the team's fastest robot, on the outside of a turn, goes 1.8 m/s.
    Braked over the fastest robot's time, r2 braked softer than r1 and ran into it; each
    survivor now brakes as hard as a_max allows. r2 stops inside r1's margin, not
    touching it, and is not taken for cut off; the eleven survivors, too many for the
    1.5 m square's perimeter, get a larger one, and reach the goal."""
    problem, run = fail_in_the_field(registry, 0.25)
    hold = run.episodes[1]
    ids = list(hold.robots)
    gap = np.linalg.norm(hold.poses[:, ids.index("r1"), :2] - hold.poses[:, ids.index("r2"), :2],
                         axis=1)
    assert 2 * problem.team.robot_radius < gap[-1] < problem.team.separation  # inside the margin
    assert gap.min() > 2 * problem.team.robot_radius
    assert_survivors_at_the_goal(problem, run, "r1")
    assert run.problem.team.formation.size > problem.team.formation.size


def test_a_file_braking_behind_a_failed_robot_in_the_field_keeps_its_file(registry):
    """r1 fails at 92 %, at the head of its file at 2 m/s with r2 0.6 m behind: both
    brake as hard as a_max allows, so r2 never closes in. Steering round the lane r1
    brakes in, r2 swerved into the next file and the push went on until r5 touched r6;
    r2 stops clear of r1 anyway, so it keeps its file (`reference.clear_of_braking`)."""
    problem, run = fail_in_the_field(registry, 0.92)
    assert not run.episodes[1].result.contacts
    assert_survivors_at_the_goal(problem, run, "r1")


def fail_in_the_field(registry, fraction: float):
    """The twelve robots of tests/scenarios/field-12.toml with r1 failing at `fraction` of
    the plan, executed in process."""
    from conftest import SCENARIOS

    problem = scenario.load(SCENARIOS / "field-12.toml")
    stages = registry.select({})
    bus = EventBus(lambda e: None)
    result = Planner(problem, stages, bus).run()
    assert result.admissible
    trackers = trackers_of(stages, lambda p: StageContext.for_stage(p, stages, bus, "tracking"))
    failure = Failure("r1", round(fraction * result.timed.duration, 3))
    return problem, execute_with_failures(problem, stages, bus, result, [failure], trackers)


def test_two_robots_failing_side_by_side_by_the_goal_leave_every_survivor_a_way(registry):
    """l-turn-2 (map_kinds, seed 2), r1 and r8 failing together at 85 %: they come to rest
    0.31 m apart, a wall no robot passes, and the slot the standing order gave r5 lay
    beyond it. The survivors' goal slots are handed out by the ways to them
    (`replanning.reachable_slots`), the stations follow those ways, and all arrive."""
    run = _failing_on_map(registry, "l-turn", 2, 0.85, ("r1", "r8"))
    assert run.success, run.message
    (replan,) = run.replans
    assert set(replan.robots) == {"r2", "r3", "r4", "r5", "r6", "r7"}
    assert not run.episodes[-1].result.contacts


def test_a_survivor_at_rest_behind_a_robot_failed_in_a_throat_passes_it(registry):
    """funnel-17 (map_kinds, seed 17), r4 failing at 55 % in the throat: r3 brakes to rest
    behind it, and the gap r4 leaves by the wall is 0.515 m, 2(r+δ) and 15 mm. No way
    keeping 3 cm beyond r+δ passes it, so r3 eased in straight through r4's margin
    ("0.163 m from obstacle failed-r4 at stations 1") on every attempt; its way into the
    plan now keeps what the throat leaves, and all three survivors arrive."""
    run = _failing_on_map(registry, "funnel", 17, 0.55, ("r4",))
    assert run.success, run.message
    (replan,) = run.replans
    assert set(replan.robots) == {"r1", "r2", "r3"}
    assert not run.episodes[-1].result.contacts


def _failing_on_map(registry, kind: str, seed: int, fraction: float, robots: tuple[str, ...]):
    """The run of a map_kinds map with `robots` failing together at `fraction` of the plan."""
    from eflux_core.inputs import map_kinds

    problem = map_kinds.problem(map_kinds.generate(kind, seed))
    stages = registry.select({})
    bus = EventBus(lambda e: None)
    result = Planner(problem, stages, bus).run()
    t = round(fraction * result.timed.duration, 3)
    trackers = trackers_of(stages, lambda p: StageContext.for_stage(p, stages, bus, "tracking"))
    return execute_with_failures(problem, stages, bus, result, [Failure(r, t) for r in robots],
                                 trackers)
