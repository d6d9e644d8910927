"""The deterministic validator M: never crashes on arbitrary plans, admissible plans are
admissible by an independent (shapely) check, each blocking check fires where it should."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import scenario_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import PathQuery, ValidationRequest
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import WaypointPlan
from eflux_runtime.plugins import load_registry

REGISTRY = load_registry(autoload=False)


@pytest.fixture(scope="module")
def planned():
    """A real admissible plan for the 1.2 m corridor, and its validator."""
    problem = scenario.load("corridor-1.2-square")
    planner = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None))
    result = planner.run()
    assert result.admissible
    validator = planner.call("validation", ValidationRequest(problem, result.path))
    return problem, result, validator


def shapely_violations(problem, x: np.ndarray) -> list[str]:
    """Everything the validator's blocking geometric checks look at, recomputed with
    shapely and plain sampling."""
    c, sep = problem.team.clearance, problem.team.separation
    obstacles = [Polygon(o.array) for o in problem.obstacles]
    room = Polygon(problem.workspace.array)
    found = []
    s, n = x.shape[:2]
    for k in range(s):
        for i in range(n):
            p = Point(x[k, i])
            if not room.contains(p) or room.exterior.distance(p) < c - 1e-9:
                found.append(f"boundary {k} {i}")
            if any(o.distance(p) < c - 1e-9 for o in obstacles):
                found.append(f"obstacle {k} {i}")
            if k + 1 < s and not np.allclose(x[k, i], x[k + 1, i]):
                seg = LineString([x[k, i], x[k + 1, i]])
                if any(o.distance(seg) < c - 1e-9 for o in obstacles) or \
                        room.exterior.distance(seg) < c - 1e-9:
                    found.append(f"segment {k} {i}")
    tau = np.linspace(0.0, 1.0, 201)
    for k in range(s - 1):
        moving = x[k][None] + tau[:, None, None] * (x[k + 1] - x[k])[None]
        for i in range(n):
            for j in range(i + 1, n):
                if np.linalg.norm(moving[:, i] - moving[:, j], axis=1).min() < sep - 1e-6:
                    found.append(f"pair {k} {i} {j}")
    return found


def test_the_planned_plan_is_admissible_by_shapely_too(planned):
    problem, result, validator = planned
    assert validator.validate(result.final.plan).admissible
    assert shapely_violations(problem, result.final.plan.array) == []


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(noise=st.floats(0.0, 0.25), seed=st.integers(0, 10_000), fraction=st.floats(0.02, 1.0))
def test_admissible_means_admissible_by_an_independent_check(planned, noise, seed, fraction):
    problem, result, validator = planned
    x = result.final.plan.array.copy()
    rng = np.random.default_rng(seed)
    touched = rng.random(x.shape[:2]) < fraction
    touched[[0, -1]] = False  # keep the endpoints, so only geometry is at stake
    x[touched] += rng.normal(0.0, noise, (int(touched.sum()), 2))
    verdict = validator.validate(result.final.plan.with_array(x))
    independent = shapely_violations(problem, x)
    geometric = [v for v in verdict.blocking_violations
                 if v.kind in ("obstacle_clearance", "boundary", "segment_clearance",
                               "separation", "swept_separation")]
    if verdict.admissible:
        assert independent == []
    if independent:
        assert geometric, independent[:5]


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**12, 10**12) |
    st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=20)
coordinate = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.integers(-10**9, 10**9)
stations = st.lists(st.fixed_dictionaries({
    "positions": st.dictionaries(st.sampled_from(["r1", "r2", "r3", "r4", "r9", ""]),
                                 st.lists(coordinate, min_size=0, max_size=3), max_size=5),
    "groups": st.lists(st.lists(st.sampled_from(["r1", "r2", "r3", "r4", "x"]), max_size=4), max_size=3),
}), max_size=6)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.one_of(json_values, st.fixed_dictionaries({"stations": stations}),
                      st.fixed_dictionaries({"robots": st.lists(st.text(max_size=3), max_size=5),
                                             "stations": stations})))
def test_the_validator_never_crashes_on_arbitrary_plans(planned, data):
    _, _, validator = planned
    verdict = validator.validate(data)
    assert not verdict.admissible
    assert verdict.blocking >= 1 and verdict.score >= 1
    assert all(v.message for v in verdict.violations)


def test_huge_plans_are_checked_not_crashed(planned):
    problem, result, validator = planned
    x = result.final.plan.array.copy()
    x[5:9, 1] = [1e300, -1e300]
    verdict = validator.validate(result.final.plan.with_array(x))
    assert not verdict.admissible and kinds(verdict) == ["schema"]
    assert "far outside any workspace" in verdict.violations[0].message
    x[5:9, 1] = [50.0, -50.0]
    verdict = validator.validate(result.final.plan.with_array(x))
    assert "boundary" in kinds(verdict)


def _team_plan(problem, xs, groups=None) -> WaypointPlan:
    x = np.asarray(xs, dtype=float)
    ids = problem.team.robot_ids
    return WaypointPlan.from_array(ids, x, groups or [[list(ids)]] * len(x))


@pytest.fixture(scope="module")
def open_room():
    problem = scenario.loads(scenario_text("pair-in-the-open"))
    planner = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None))
    path = planner.call("path", PathQuery.for_centroid(problem))
    return problem, planner.call("validation", ValidationRequest(problem, path))


def straight_stations(problem, count=17):
    x = np.linspace(2.0, 18.0, count)
    return np.stack([np.column_stack([x, np.full(count, 5.5)]),
                     np.column_stack([x, np.full(count, 4.5)])], axis=1)


def kinds(verdict):
    return sorted({v.kind for v in verdict.blocking_violations})


def test_a_clean_plan_in_an_open_room_is_admissible(open_room):
    problem, validator = open_room
    verdict = validator.validate(_team_plan(problem, straight_stations(problem)))
    assert verdict.admissible and verdict.shape_error == pytest.approx(0.0)


def timed(problem, x, times) -> WaypointPlan:
    ids = problem.team.robot_ids
    return WaypointPlan.from_array(ids, x, [[list(ids)]] * len(x), times=times)


def test_station_times_are_checked_against_the_limits(open_room):
    problem, validator = open_room
    x = straight_stations(problem)           # 16 m in 16 segments of 1 m
    limits = problem.params.limits
    ramp = np.concatenate([[0.0], np.cumsum(np.full(16, 2.0))])
    assert validator.validate(timed(problem, x, ramp)).admissible  # 0.5 m/s, 0.5 m/s² at the ends
    fast = timed(problem, x, 0.001 * np.arange(17))  # 1000 m/s
    verdict = validator.validate(fast)
    speeding = [v for v in verdict.blocking_violations if "speed reaches" in v.message]
    assert {v.robots for v in speeding} == {(r,) for r in problem.team.robot_ids}
    assert all(v.segments == (0, 15) and v.actual > limits.v_max for v in speeding)
    assert "above Θ.limits.v_max = 2.2 m/s" in speeding[0].message
    jolt = ramp.copy()
    jolt[1:] -= 1.5  # from rest to 2 m/s over the first metre: 8 m/s² by the station times
    verdict = validator.validate(timed(problem, x, jolt))
    accel = [v for v in verdict.blocking_violations if "acceleration" in v.message]
    assert len(accel) == 2 and all(v.stations == (0, 0) for v in accel)


@pytest.mark.parametrize(("edit", "says"), [
    (lambda t: t - 1.0, "the first station's time is -1 s; times start at 0"),
    (lambda t: np.where(np.arange(len(t)) == 5, t[4], t), "do not increase over segments 4"),
    (lambda t: np.where(np.arange(len(t)) == 5, np.nan, t), "stations 5 is not a finite number of seconds"),
])
def test_station_times_must_be_finite_from_zero_and_increasing(open_room, edit, says):
    problem, validator = open_room
    x = straight_stations(problem)
    verdict = validator.validate(timed(problem, x, edit(2.0 * np.arange(17))))
    assert not verdict.admissible
    assert any(says in v.message and v.kind == "timing" for v in verdict.violations)


def test_the_planned_timing_passes_the_time_checks(planned):
    problem, result, validator = planned
    verdict = validator.validate(result.timed.plan)
    assert verdict.admissible, [v.message for v in verdict.blocking_violations]


def test_robots_that_swap_sides_between_two_stations_collide_while_moving(open_room):
    problem, validator = open_room
    x = straight_stations(problem)
    x[8:, 0, 1], x[8:, 1, 1] = 4.5, 5.5  # a and b swap between stations 7 and 8
    x[-1] = straight_stations(problem)[-1][[1, 0]]  # and end in each other's slot
    verdict = validator.validate(_team_plan(problem, x))
    swept = [v for v in verdict.blocking_violations if v.kind == "swept_separation"]
    assert swept and swept[0].segments == (7, 7) and swept[0].robots == ("a", "b")
    assert swept[0].actual == pytest.approx(0.0, abs=1e-9)


def test_going_backwards_along_the_path_is_blocking(open_room):
    problem, validator = open_room
    x = straight_stations(problem)
    x[9:12] -= [3.0, 0.0]
    verdict = validator.validate(_team_plan(problem, x))
    assert "progress" in kinds(verdict) and "direction" in kinds(verdict)


def test_moving_sideways_is_a_direction_violation(open_room):
    problem, validator = open_room
    x = straight_stations(problem, 9)
    x = np.insert(x, 5, x[4] + [-0.2, 2.0], axis=0)  # a step aside and a little back
    verdict = validator.validate(_team_plan(problem, x))
    direction = [v for v in verdict.blocking_violations if v.kind == "direction"]
    assert direction and direction[0].segments == (4, 4)
    assert direction[0].actual == pytest.approx(-(math.pi / 2 + math.atan2(0.2, 2.0)), abs=0.01)


def test_robots_going_on_along_both_legs_of_a_u_turn_are_not_going_back():
    """One robot comes back along the return leg of a U-turn, fast, while the other is
    still on the outward leg, slowly: both go on along γ, but their centroid, midway
    between the legs, projects onto the outward leg and moves back along it. Judged by
    the robots' own progress, the team is not going back; when both turn round, it is
    (though the centroid then seems to go on)."""
    from eflux_plugins.geometric_validator import GeometricValidator
    problem = scenario.loads(scenario_text("pair-in-the-open"))
    path = CentroidPath.from_points([[2.0, 4.0], [14.0, 4.0], [14.0, 5.0], [2.0, 5.0]])
    validator = GeometricValidator(problem, path)
    t = np.arange(12.0)[:, None]
    on_both_legs = np.stack([np.column_stack([10.0 - 0.5 * t[:, 0], np.full(12, 5.0)]),
                             np.column_stack([6.0 + 0.1 * t[:, 0], np.full(12, 4.0)])], axis=1)
    centroid = on_both_legs.mean(axis=1)
    assert np.diff(path.project(centroid)).sum() < -1.0  # what the centroid alone says
    verdict = validator.validate(_team_plan(problem, on_both_legs))
    assert not {"progress", "direction"} & set(kinds(verdict))
    turned_round = on_both_legs[::-1]
    assert "progress" in kinds(validator.validate(_team_plan(problem, turned_round)))


def test_a_jostle_of_centimetres_is_not_a_direction_violation(open_room):
    """A step 0.1 m aside and 2 cm back turns the centroid's motion 101 degrees from γ,
    but over less than progress_tolerance (0.3 m): a long team flowing round a bend
    jostles its centroid like this. The 2 m step aside above is blocking."""
    problem, validator = open_room
    x = straight_stations(problem, 9)
    x = np.insert(x, 5, x[4] + [-0.02, 0.1], axis=0)
    assert "direction" not in kinds(validator.validate(_team_plan(problem, x)))


def test_a_file_cutting_the_inside_of_a_u_turn_keeps_gammas_direction():
    """Two robots 4 m apart in file round a U-turn of γ (out along y = 4, back along
    y = 6): their centroid cuts across the bend, and its projection jumps from the outward leg to the
    return leg. Its motion follows γ there (across the bend), not the outward tangent."""
    from eflux_plugins.geometric_validator import GeometricValidator
    problem = scenario.loads(scenario_text("pair-in-the-open"))
    corners = np.array([[2.0, 4.0], [14.0, 4.0], [14.0, 6.0], [6.0, 6.0]])
    path = CentroidPath.from_points(corners)
    validator = GeometricValidator(problem, path)
    u = np.arange(0.0, path.length - 4.0, 0.1)
    lead, trail = path.at(u + 4.0), path.at(u)
    x = np.stack([lead, trail], axis=1)
    centroid = x[1:].mean(axis=1)
    assert np.ptp(path.project(centroid)[40:160]) > 0  # the projection does jump
    assert "direction" not in kinds(validator.validate(_team_plan(problem, x)))
    back = x.copy()
    back[100:] = back[100][None]  # then the file turns round and goes back the way it came
    back = np.concatenate([back[:101], x[100::-1][1:60]])
    assert "direction" in kinds(validator.validate(_team_plan(problem, back)))


def test_the_first_and_last_stations_must_be_the_start_and_the_nominal_goal(open_room):
    problem, validator = open_room
    x = straight_stations(problem)
    x[0] += [0.5, 0.0]
    x[-1, 0] += [0.0, 0.4]
    verdict = validator.validate(_team_plan(problem, x))
    endpoints = [v for v in verdict.blocking_violations if v.kind == "endpoints"]
    assert [v.stations for v in endpoints] == [(0, 0), (16, 16)]
    rotated = straight_stations(problem)
    rotated[-1] = [[18.5, 5.0], [17.5, 5.0]]  # nominal shape, turned a quarter: allowed
    assert validator.validate(_team_plan(problem, rotated)).admissible


def test_a_subgroup_disconnected_under_its_topology_is_blocking():
    problem = scenario.loads(scenario_text("chain"))
    planner = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None))
    validator = planner.call("validation", ValidationRequest(problem, planner.call("path", PathQuery.for_centroid(problem))))
    x = np.linspace(2.0, 18.0, 9)
    xs = np.stack([np.column_stack([x, np.full(9, y)]) for y in (6.0, 5.0, 4.0)], axis=1)
    groups = [[["a", "b", "c"]]] * 2 + [[["a", "c"], ["b"]]] * 5 + [[["a", "b", "c"]]] * 2
    verdict = validator.validate(_team_plan(problem, xs, groups))
    connectivity = [v for v in verdict.blocking_violations if v.kind == "connectivity"]
    assert len(connectivity) == 1 and connectivity[0].stations == (2, 6)
    assert connectivity[0].robots == ("a", "c")


def test_schema_problems_are_named(open_room):
    problem, validator = open_room
    good = _team_plan(problem, straight_stations(problem))
    from eflux_core.kernel.codec import to_data

    data = to_data(good)
    data["stations"][3]["positions"]["zz"] = [1.0, 2.0]
    data["stations"][4]["groups"] = [["a"]]
    verdict = validator.validate(data)
    messages = " ".join(v.message for v in verdict.violations)
    assert kinds(verdict) == ["schema"]
    assert "station 3 has positions for ['a', 'b', 'zz']" in messages
    assert "station 4: groups [['a']] do not partition the team" in messages
    assert "are not the team" in validator.validate({"robots": ["a"], "stations": data["stations"]}).violations[0].message


def test_the_tool_checks(planned):
    problem, _, validator = planned
    inside = validator.check_point([10.0, 4.0])
    assert inside["ok"] and inside["clearance"] == pytest.approx(0.6)
    near = validator.check_point([10.0, 4.5])
    assert not near["ok"] and near["nearest"] == "wall-north" and near["required"] == 0.25
    path = validator.check_path([[5.0, 4.0], [10.0, 4.0], [10.0, 6.0]])
    assert not path["ok"] and path["worst_segment"] == 1
    assert path["violating_segments"][0]["nearest"] == "wall-north"
    snapshot = validator.check_snapshot({"r1": [0.0, 0.0], "r2": [0.3, 0.0], "r3": [0.0, 2.0],
                                         "r4": [2.0, 2.0]}, [["r1", "r2"], ["r3", "r4"]])
    assert not snapshot["ok"] and snapshot["too_close"] == [{"robots": ["r1", "r2"], "distance": 0.3}]
    assert snapshot["lambda2"]["r1,r2"] == pytest.approx(2.0)
    with pytest.raises(ValueError):
        validator.check_point([float("nan"), 1.0])
    with pytest.raises(ValueError):
        validator.check_snapshot({"zz": [0, 0]})


def test_check_plan_agrees_with_the_planner(eflux, tmp_path):
    plan = tmp_path / "plan.json"
    made = eflux("plan", "large-obstacle-square", "--plan-json", plan, "--no-record", "-q")
    assert made.returncode == 0, made.stderr
    checked = eflux("check-plan", "large-obstacle-square", plan)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert "admissible" in checked.stdout
    import json

    data = json.loads(plan.read_text())
    data["stations"][10]["positions"]["r1"] = [10.0, 2.6]  # inside the block
    plan.write_text(json.dumps(data))
    broken = eflux("check-plan", "large-obstacle-square", plan)
    assert broken.returncode == 1
    assert "BLOCKING obstacle_clearance" in broken.stdout and "inside obstacle block" in broken.stdout
    plan.write_text("{not json")
    garbage = eflux("check-plan", "large-obstacle-square", plan)
    assert garbage.returncode == 2 and "is not JSON" in garbage.stderr


def test_robots_exactly_two_r_plus_delta_apart_are_not_rejected_by_rounding():
    """Twelve robots on a 1.5 m square's 6 m perimeter are 2(r+δ) = 0.5 m apart; turned
    along γ some pairs are 0.4999999999999964 m apart in floating point. The scenario
    loader accepts that formation, so the validator must too; a micrometre closer is not
    rounding."""
    from eflux_runtime.bench.episodes import with_team_size

    problem = with_team_size(scenario.load("challenge-square"), 12, 1.5)
    turned = problem.team.formation.placed(problem.task.goal, 0.3)
    d = np.linalg.norm(turned[:, None] - turned[None], axis=-1)[np.triu_indices(12, 1)]
    assert d.min() < problem.team.separation  # the rounding case this test is about
    planner = Planner(problem, load_registry(autoload=False).select({}), EventBus(lambda e: None))
    path = planner.call("path", PathQuery.for_centroid(problem))
    validator = planner.call("validation", ValidationRequest(problem, path))
    ids = problem.team.robot_ids
    assert validator.check_snapshot(dict(zip(ids, turned.tolist())))["ok"]
    pair = np.unravel_index(np.argmin(np.linalg.norm(turned[:, None] - turned[None], axis=-1)
                                      + np.eye(12) * 9), (12, 12))
    closer = turned.copy()
    closer[pair[1]] += 1e-6 * (turned[pair[0]] - turned[pair[1]]) / d.min()
    assert not validator.check_snapshot(dict(zip(ids, closer.tolist())))["ok"]


def test_a_given_start_closer_than_the_separation_may_only_open_up(planned):
    """Robots stopped by a failure may stand closer than 2(r+δ) (tracking error): a plan
    from there is admissible while they part, never when they close in further."""
    import attrs

    problem, result, _ = planned
    x = result.final.plan.array.copy()
    x[0, 1] = x[0, 0] + (x[0, 1] - x[0, 0]) * 0.45 / np.linalg.norm(x[0, 1] - x[0, 0])
    given = attrs.evolve(problem, task=attrs.evolve(problem.task, positions=dict(
        zip(result.final.plan.robots, map(tuple, x[0])))))
    validator = Planner(given, REGISTRY.select({}), EventBus(lambda e: None)).call(
        "validation", ValidationRequest(given, result.path))
    x[1] = 0.5 * (x[0] + x[2])  # halfway from where they stand to the old plan: parting
    parting = validator.validate(WaypointPlan.from_array(result.final.plan.robots, x,
                                                         [[list(result.final.plan.robots)]] * len(x)))
    assert not [v for v in parting.blocking_violations if v.kind == "separation"]
    x[1, 1] = x[1, 0] + (x[0, 1] - x[0, 0]) * 0.9  # closer still: 0.405 m
    closing = validator.validate(WaypointPlan.from_array(result.final.plan.robots, x,
                                                         [[list(result.final.plan.robots)]] * len(x)))
    assert [v.stations for v in closing.blocking_violations if v.kind == "separation"] == [(1, 1)]


def test_a_given_start_inside_the_margin_may_step_out_never_pass_closer(planned):
    """A robot stopped r+δ - 15 mm from a failed robot (now an obstacle): its first segment
    may go on from there while it steps out of the margin, and no closer than it stood.
    Before, the segment was held to r+δ from its very start, so no plan could leave."""
    import attrs

    from eflux_core.model.problem import Obstacle

    problem, result, _ = planned
    r, clearance = problem.team.robot_radius, problem.team.clearance
    x = result.final.plan.array.copy()
    ahead = x[2, 0] - x[0, 0]
    ahead /= np.linalg.norm(ahead)
    outward = np.array([-ahead[1], ahead[0]])  # the failed robot stands beside r1, outside
    outward *= np.sign(outward @ (x[0, 0] - x[0].mean(axis=0)))
    stood = clearance - 0.015
    failed = Obstacle.from_circle("failed-r9", tuple(x[0, 0] + outward * (r + stood)), r)
    given = attrs.evolve(problem, obstacles=problem.obstacles + (failed,),
                         task=attrs.evolve(problem.task, positions=dict(
                             zip(result.final.plan.robots, map(tuple, x[0])))))
    validator = Planner(given, REGISTRY.select({}), EventBus(lambda e: None)).call(
        "validation", ValidationRequest(given, result.path))
    robots = result.final.plan.robots

    def near_failed(first_station) -> list[str]:
        x[1] = 0.5 * (x[0] + x[2])
        x[1, 0] = first_station
        verdict = validator.validate(WaypointPlan.from_array(robots, x, [[list(robots)]] * len(x)))
        return [v.kind for v in verdict.blocking_violations
                if v.obstacle == "failed-r9" and v.robots == ("r1",)]  # r2 passes it later

    assert near_failed(x[0, 0] + 0.1 * (ahead - outward)) == []  # out of the margin
    # on along a chord that first dips to 0.219 m: closer than it stood
    assert near_failed(x[0, 0] + 0.5 * ahead + 0.15 * outward) == ["segment_clearance"]


# ---- large teams: the pairs a k-d tree keeps, connectivity by components --------------------


def test_the_near_pairs_of_a_large_team_are_every_pair_that_comes_within_reach():
    """64 robots wandering at random, two swapping sides in one step: every pair whose
    swept or station distance drops below the reach is among the near pairs."""
    from eflux_core.numerics.metrics import DENSE_PAIRS, near_pairs, swept_pair_distances

    rng = np.random.default_rng(3)
    n = DENSE_PAIRS + 16
    x = np.cumsum(rng.normal(0.0, 0.3, (12, n, 2)), axis=0) + rng.uniform(0, 8, (1, n, 2))
    x[6, 0], x[7, 0], x[6, 1], x[7, 1] = (0, 0), (4, 0), (4, 0.1), (0, 0.1)  # a swap
    i, j = np.triu_indices(n, 1)
    swept = swept_pair_distances(x, i, j).min(axis=0)
    reach = 0.6
    expected = {(a, b) for a, b, d in zip(i, j, swept) if d < reach}
    found = set(zip(*near_pairs(x, reach)))
    assert (0, 1) in expected and expected <= found
    assert len(found) < len(i)  # the point: far fewer than every pair


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), leap=st.floats(1.0, 40.0))
def test_one_robots_long_step_brings_in_no_pairs_of_the_others(seed, leap):
    """The near pairs of robots that never come close stay the same whatever step
    another robot takes (each pair is kept by its own half-steps, not the longest of
    the plan's), and every pair that does come within reach is among them."""
    from eflux_core.numerics.metrics import DENSE_PAIRS, near_pairs, swept_pair_distances

    rng = np.random.default_rng(seed)
    n = DENSE_PAIRS + 8
    x = np.cumsum(rng.normal(0.0, 0.2, (8, n, 2)), axis=0) + rng.uniform(0, 10, (1, n, 2))
    reach = 0.6
    quiet = {pair for pair in zip(*near_pairs(x, reach)) if 0 not in pair}
    x[4:, 0] += (leap, 0.0)                                    # robot 0 leaps away at station 4
    i, j = np.triu_indices(n, 1)
    swept = swept_pair_distances(x, i, j).min(axis=0)
    found = set(zip(*near_pairs(x, reach)))
    assert {(a, b) for a, b, d in zip(i, j, swept) if d < reach} <= found
    assert {pair for pair in found if 0 not in pair} == quiet


def test_connectivity_by_components_agrees_with_lambda2():
    from eflux_core.numerics.metrics import disconnected, normalized_laplacian

    rng = np.random.default_rng(5)
    for _ in range(20):
        m = int(rng.integers(3, 9))
        adjacency = np.triu(rng.random((m, m)) < 0.4, 1)
        adjacency = adjacency | adjacency.T
        x = rng.uniform(0, 3, (6, m, 2))
        x[2, 1] = x[2, 0]  # two robots on one spot: their edge weighs nothing
        lam2 = np.linalg.eigvalsh(normalized_laplacian(x, adjacency))[:, 1]
        assert (disconnected(x, adjacency) == (lam2 <= 1e-9)).all()


def test_a_robot_beside_a_thin_wall_keeps_to_its_own_leg_of_a_u_turn():
    """γ round the end of a 0.4 m wall (y 4.0-4.4): out along y = 3.7 under it, back
    along y = 5.9 over it. A robot on the return leg 0.3 m above the wall is nearer the
    outward leg, through the wall, than its own (maze-8 and maze-19: "the team goes back
    along γ by 2.9 m", no plan). Its progress is along the part of γ in its sight; a
    team that really turns back still goes back."""
    from eflux_plugins.geometric_validator import GeometricValidator
    text = scenario_text("pair-in-the-open").replace(
        "[task]", '[[obstacles]]\nid = "wall"\npolygon = [[0, 4.0], [15.5, 4.0], [15.5, 4.4], '
        '[0, 4.4]]\n\n[task]')
    problem = scenario.loads(text.replace("start = [2.0, 5.0]", "start = [1.0, 3.2]"))
    path = CentroidPath.from_points([[1.0, 3.7], [16.0, 3.7], [16.0, 5.9], [1.0, 5.9]])
    validator = GeometricValidator(problem, path)
    lead = path.at(np.linspace(0.0, path.length, 80))
    beside = lead.copy()
    beside[:, 1] = np.where(lead[:, 1] > 4.7, 4.7, lead[:, 1] - 0.5)
    x = np.stack([lead, beside], axis=1)
    assert path.project(beside)[-1] < 2.0  # its nearest point of γ: back at the start
    assert "progress" not in kinds(validator.validate(_team_plan(problem, x)))
    back = np.concatenate([x, x[::-1][1:40]])
    assert "progress" in kinds(validator.validate(_team_plan(problem, back)))
