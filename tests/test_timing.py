"""The time-optimal parameterization and the single-disc bound.

The bound is checked against maps whose shortest path is known in closed form (tangents
and arcs) and against an independent polygonal visibility graph on a built-in map. The
parameterization is checked on profiles with a closed form (trapezoid, triangle) and on
real plans: every limit holds at every sample of every robot's reference, from rest to
rest; the robots stay synchronized, so the validator's separation holds between the
samples; and it is faster than the old parameterization."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import StageContext, TimingRequest
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.model.problem import Obstacle, Workspace
from eflux_core.numerics.geometry import point_segment_distance
from eflux_core.numerics.reference import robot_references
from eflux_core.numerics.shortest_path import (
    ARC_EXCESS,
    disc_path_lengths,
    rest_to_rest_time,
    shortest_disc_path,
    traversal_bound,
)
from eflux_plugins import synchronized_timing, time_optimal_timing
from eflux_plugins.time_optimal_timing import TimeOptimalSettings, TimingLaw
from eflux_runtime.plugins import load_registry

REGISTRY = load_registry(autoload=False)
ROOM = Workspace.from_size(10.0, 10.0)


# ---- the single-disc bound -----------------------------------------------------------------


def test_an_open_room_gives_the_straight_line():
    path = shortest_disc_path(ROOM, [], (1.0, 1.0), (9.0, 5.0), 0.25)
    assert path.exact and path.length == pytest.approx(math.hypot(8.0, 4.0), abs=1e-9)


def test_a_square_in_the_way_is_passed_along_its_pushed_out_edge():
    # square of side 2 centred at (5, 5); the disc (ρ = 0.5) goes over it: tangent to the
    # circle round (4, 6), along the edge pushed out to y = 6.5, tangent down to the goal
    square = Obstacle.from_rectangle("box", (5.0, 5.0), (2.0, 2.0))
    rho, d = 0.5, math.hypot(3.0, 1.0)
    turn = math.atan2(1.0, 3.0) + math.asin(rho / d)
    expected = 2 * (math.sqrt(d ** 2 - rho ** 2) + rho * turn) + 2.0
    path = shortest_disc_path(ROOM, [square], (1.0, 5.0), (9.0, 5.0), rho)
    assert path.length == pytest.approx(expected, abs=1e-6)
    assert path.points[:, 1].max() == pytest.approx(6.5, abs=1e-6) or \
        path.points[:, 1].min() == pytest.approx(3.5, abs=1e-6)


def test_a_circle_in_the_way_is_wrapped_at_its_radius_plus_the_clearance():
    disc = Obstacle.from_circle("disc", (5.0, 5.0), 1.0)
    r, d = 1.25, 4.0  # the obstacle's radius plus ρ = 0.25; start and goal 4 m from its centre
    expected = 2 * math.sqrt(d ** 2 - r ** 2) + r * (math.pi - 2 * math.acos(r / d))
    path = shortest_disc_path(ROOM, [disc], (1.0, 5.0), (9.0, 5.0), 0.25)
    assert path.length == pytest.approx(expected, abs=1e-6)


@settings(max_examples=30, deadline=None)
@given(x=st.floats(3.0, 7.0), y=st.floats(3.0, 7.0), radius=st.floats(0.05, 1.5),
       rho=st.floats(0.05, 0.45))
def test_the_drawn_path_keeps_the_disc_clear_of_a_circle_between_its_points(x, y, radius, rho):
    """The points follow each arc outside its circle (chords tangent to it): every
    segment keeps R + ρ from the circle's centre, so a path kept at exactly ρ is kept at
    ρ where it is drawn too, and none stands more than ARC_EXCESS beyond; the length is
    the arcs', not the polyline's."""
    disc = Obstacle.from_circle("disc", (x, y), radius)
    path = shortest_disc_path(ROOM, [disc], (0.5, 5.0), (9.5, 5.2), rho)
    assert path.exact
    centre = np.array([[x, y]])
    gaps = point_segment_distance(centre, path.points[:-1], path.points[1:]).ravel()
    assert gaps.min() >= radius + rho - 1e-9
    near = np.linalg.norm(path.points - centre, axis=1) < radius + rho + 0.01
    assert (np.linalg.norm(path.points[near] - centre, axis=1)
            <= radius + rho + ARC_EXCESS + 1e-9).all()
    drawn = float(np.linalg.norm(np.diff(path.points, axis=0), axis=1).sum())
    assert path.length <= drawn


def test_a_reflex_corner_of_the_workspace_is_rounded():
    l_shape = Workspace(boundary=[(0, 0), (10, 0), (10, 4), (4, 4), (4, 10), (0, 10)])
    rho, d = 0.5, math.sqrt(20.0)  # start and goal sqrt(20) m from the corner (4, 4)
    free_side = 2 * math.pi - math.acos(-0.8)  # the angle at the corner on the room's side
    expected = 2 * math.sqrt(d ** 2 - rho ** 2) + rho * (free_side - 2 * math.acos(rho / d))
    path = shortest_disc_path(l_shape, [], (8.0, 2.0), (2.0, 8.0), rho)
    assert path.length == pytest.approx(expected, abs=1e-6)


def test_a_gap_narrower_than_the_disc_has_no_path_and_a_blocked_start_is_flagged():
    walls = [Obstacle.from_rectangle("south", (5.0, 2.4), (1.0, 4.8)),
             Obstacle.from_rectangle("north", (5.0, 7.6), (1.0, 4.8))]  # a 0.4 m gap
    assert shortest_disc_path(ROOM, walls, (1.0, 5.0), (9.0, 5.0), 0.25) is None
    assert shortest_disc_path(ROOM, walls, (1.0, 5.0), (9.0, 5.0), 0.15) is not None
    inside = shortest_disc_path(ROOM, walls, (5.0, 2.0), (9.0, 5.0), 0.25)
    assert not inside.exact and inside.length == pytest.approx(5.0)


def test_the_lengths_from_one_graph_are_those_of_one_path_at_a_time():
    """From every start to every goal at once (the goal slots a replan hands out): the
    same lengths as path by path, a walled-off goal unreachable (inf), a start inside
    an obstacle the straight line."""
    walls = [Obstacle.from_rectangle("south", (5.0, 2.4), (1.0, 4.8)),
             Obstacle.from_rectangle("north", (5.0, 7.7), (1.0, 4.6)),
             Obstacle.from_circle("disc", (2.5, 7.0), 0.6),
             Obstacle.from_rectangle("pen-w", (8.0, 1.5), (0.2, 3.0)),
             Obstacle.from_rectangle("pen-n", (9.0, 3.0), (2.0, 0.2))]
    rng = np.random.default_rng(3)
    starts = np.array([[1.0, 1.0], [1.0, 9.0], [3.5, 5.0], [7.0, 6.0], [9.0, 9.0], [5.0, 2.0]])
    goals = np.vstack([rng.uniform(0.5, 9.5, (5, 2)), [[9.2, 1.0]]])
    lengths = disc_path_lengths(ROOM, walls, starts, goals, 0.25)
    for i, a in enumerate(starts):
        for j, b in enumerate(goals):
            one = shortest_disc_path(ROOM, walls, a, b, 0.25)
            assert lengths[i, j] == pytest.approx(math.inf if one is None else one.length)
    assert np.isinf(lengths[:-1, -1]).all()          # the pen in the corner is closed
    assert lengths[-1, 0] == pytest.approx(np.linalg.norm(goals[0] - starts[-1]))


def test_too_many_corners_give_the_straight_line_not_a_memory_blow_up():
    """2500 small squares, 10 000 corners: 5e7 circle pairs would not fit in memory."""
    room = Workspace.from_size(120.0, 120.0)
    squares = [Obstacle.from_rectangle(f"o{i}", (10.0 + 2 * (i % 50), 10.0 + 2 * (i // 50)),
                                       (0.5, 0.5)) for i in range(2500)]
    path = shortest_disc_path(room, squares, (2.0, 2.0), (118.0, 118.0), 0.25)
    assert not path.exact and path.length == pytest.approx(116.0 * math.sqrt(2))


def _polygonal_visibility_graph(problem, quad_segs: int = 16) -> float:
    """Shortest path over the vertices of shapely's buffered obstacles: an independent
    method (its chords lie inside the true rounded obstacles, so it is slightly shorter)."""
    import shapely
    from shapely.geometry import Point, Polygon
    from shapely.ops import unary_union

    rho = problem.team.clearance
    blocked = unary_union([Point(o.center).buffer(o.radius + rho, quad_segs=quad_segs)
                           if o.shape == "circle" else
                           Polygon(o.vertices, o.holes).buffer(rho, quad_segs=quad_segs)
                           for o in problem.obstacles])
    free = Polygon(problem.workspace.array).buffer(-rho, join_style="mitre").difference(blocked)
    free = free.buffer(1e-6)
    shapely.prepare(free)
    corners = [c for g in getattr(blocked, "geoms", [blocked])
               for ring in [g.exterior, *g.interiors] for c in ring.coords[:-1]]
    nodes = np.array([problem.task.start, problem.task.goal]
                     + [c for c in corners if free.contains(Point(c))])
    i, j = np.triu_indices(len(nodes), 1)
    visible = shapely.contains(free, shapely.linestrings(np.stack([nodes[i], nodes[j]], axis=1)))
    edges: dict[int, list[tuple[int, float]]] = {}
    for a, b in zip(i[visible], j[visible]):
        w = float(np.linalg.norm(nodes[a] - nodes[b]))
        edges.setdefault(a, []).append((b, w))
        edges.setdefault(b, []).append((a, w))
    best, queue = {0: 0.0}, [(0.0, 0)]
    while queue:
        d, u = heapq.heappop(queue)
        if u == 1:
            return d
        for v, w in edges.get(u, ()):
            if d + w < best.get(v, math.inf):
                best[v] = d + w
                heapq.heappush(queue, (d + w, v))
    return math.inf


@pytest.mark.parametrize("name, quad_segs, tolerance", [
    ("large-obstacle-square", 16, 2e-3),
    ("mrpb-office02-triangle", 4, 2e-2),  # non-convex walls with a hole: an occupancy grid
])
def test_the_bound_agrees_with_an_independent_visibility_graph_on_a_builtin_map(
        name, quad_segs, tolerance):
    problem = scenario.load(name)
    length, seconds = traversal_bound(problem)
    independent = _polygonal_visibility_graph(problem, quad_segs)
    assert independent - 1e-3 <= length <= independent + tolerance
    assert seconds == pytest.approx(length / problem.params.limits.v_max)
    assert length > np.linalg.norm(np.subtract(problem.task.goal, problem.task.start))


# ---- the parameterization on closed-form profiles --------------------------------------------


def _line(length: float, spacing: float = 0.4) -> np.ndarray:
    s = np.linspace(0.0, length, int(round(length / spacing)) + 1)
    return np.stack([s, np.zeros_like(s)], axis=1)[:, None, :]          # (S, 1, 2)


def test_a_long_straight_run_is_the_trapezoid_and_a_short_one_the_triangle():
    v, a = 2.2, 1.0
    long_run = TimingLaw(_line(10.0), v=v, omega=2.0, a=a)
    assert long_run.station_times()[-1] == pytest.approx(10.0 / v + v / a, abs=0.01)
    assert long_run.peak_speed() == pytest.approx(v, rel=1e-9)
    short_run = TimingLaw(_line(2.0), v=v, omega=2.0, a=a)               # 2 m < v² / a
    assert short_run.station_times()[-1] == pytest.approx(2 * math.sqrt(2.0 / a), abs=0.01)
    one_step = TimingLaw(_line(0.4, spacing=0.4), v=v, omega=2.0, a=a)   # two stations
    assert one_step.station_times()[-1] == pytest.approx(2 * math.sqrt(0.4 / a), abs=0.01)


def test_the_rest_to_rest_bound_is_the_time_optimal_profile_of_a_straight_run():
    v, a = 2.2, 1.0
    for length in (0.4, 2.0, v * v / a, 10.0):    # triangle, triangle, the knee, trapezoid
        law = TimingLaw(_line(length, spacing=0.4 if length < 1 else 0.2), v=v, omega=2.0, a=a)
        assert rest_to_rest_time(length, v, a) == pytest.approx(law.station_times()[-1],
                                                                abs=0.01)
    assert rest_to_rest_time(math.inf, v, a) == math.inf


def test_a_station_where_nobody_moves_is_a_wait_at_rest():
    x = _line(4.0)
    x = np.concatenate([x[:5], x[4:]])          # station 4 twice
    law = TimingLaw(x, v=2.2, omega=2.0, a=1.0)
    rate = law.rate[law.station_nodes()]
    assert rate[4] == rate[5] == 0.0
    assert np.all(np.diff(law.station_times()) > 0)
    # two rest-to-rest runs of 1.6 and 2.4 m and the wait
    expected = 2 * math.sqrt(1.6) + 2 * math.sqrt(2.4) + time_optimal_timing.WAIT
    assert law.station_times()[-1] == pytest.approx(expected, abs=0.01)


def test_a_robot_that_stands_facing_away_from_its_first_motion_turns_before_the_team_moves():
    """A replan from where the team stopped gives the robots' headings: one facing 150°
    away from where it goes first turns in place before the team sets off (a unicycle
    cannot take that turn moving; tracking it moving ran two survivors together); 90° away
    it turns on the way, as at a corner."""
    v, a, omega = 2.2, 1.0, 2.0
    plain = TimingLaw(_line(4.0), v=v, omega=omega, a=a).station_times()
    turned = TimingLaw(_line(4.0), v=v, omega=omega, a=a,
                       headings=np.radians([150.0])).station_times()
    assert turned[1:] - plain[1:] == pytest.approx(np.full(len(plain) - 1,
                                                           math.radians(150.0) / omega))
    aside = TimingLaw(_line(4.0), v=v, omega=omega, a=a, headings=np.radians([90.0]))
    assert aside.station_times() == pytest.approx(plain)


def test_a_sharp_corner_slows_the_team_to_the_turn_rate():
    run = np.linspace(0.0, 4.0, 11)                                      # 0.4 m steps
    corner = np.concatenate([np.stack([run, 0 * run], axis=1),
                             np.stack([0 * run[1:] + 4.0, run[1:]], axis=1)])[:, None, :]
    law = TimingLaw(corner, v=2.2, omega=2.0, a=1.0)
    rate = law.rate[law.station_nodes()]
    assert rate[10] * (math.pi / 2) == pytest.approx(2.0, rel=1e-9)  # φ σ̇ = ω at the corner
    assert rate[10] * 0.4 < 2.2                                          # below v_max there
    assert law.peak_turn_rate() == pytest.approx(2.0, rel=1e-9)


def test_a_reversal_rests_the_team_while_the_robot_turns_in_place():
    """A robot that goes 2 m east and comes back (a cusp, as a re-forming survivor's or a
    waiting lane robot's path can have): the team arrives at the cusp at rest, waits π/ω
    there, and the robot's reference faces west during the wait."""
    from eflux_core.model.plan import TimedPlan, WaypointPlan

    out = np.linspace(0.0, 2.0, 6)
    x = np.concatenate([out, out[::-1][1:]])[:, None]
    x = np.concatenate([x, 0 * x], axis=1)[:, None, :]                  # (11, 1, 2)
    omega = 2.0
    law = TimingLaw(x, v=2.2, omega=omega, a=1.0)
    assert law.reversals()[5] == pytest.approx(math.pi)
    assert law.dwell[5] == pytest.approx(math.pi / omega) and law.dwell.sum() == law.dwell[5]
    assert law.rate[law.station_nodes()][5] == 0.0
    arrive, leave = law.station_times()[5], law.departure_times()[5]
    assert leave - arrive == pytest.approx(math.pi / omega)
    # each leg rest to rest (2 √(2 m / a)), plus the turn
    assert law.station_times()[-1] == pytest.approx(4 * math.sqrt(2.0) + math.pi / omega, abs=0.01)
    plan = WaypointPlan.from_array(("r1",), x, [[("r1",)]] * len(x), times=law.station_times())
    timed = TimedPlan(plan=plan, duration=float(law.station_times()[-1]), peak_speed=2.2,
                      peak_turn_rate=omega, progress=tuple(map(tuple, law.progress_samples())))
    reference = robot_references(timed)["r1"]
    middle = 0.5 * (arrive + leave)
    assert reference.position(middle) == pytest.approx([2.0, 0.0], abs=1e-9)
    assert reference.speed(middle) == 0.0
    assert abs(reference.heading(middle)) == pytest.approx(math.pi)     # facing back already


# ---- the parameterization on real plans -------------------------------------------------------


@pytest.fixture(scope="module")
def challenge():
    """A real plan with subgroups, turns and deformations, time-parameterized by both."""
    problem = scenario.load("challenge-square")
    result = Planner(problem, REGISTRY.select({}), EventBus(REGISTRY.notify)).run()
    assert result.admissible
    ctx = StageContext(problem=problem, stage="timing", plugin_id="synchronized",
                       plugin_version="", bus=EventBus(REGISTRY.notify))
    old = synchronized_timing.parameterize(TimingRequest(problem, result.final.plan), ctx)
    return problem, result.timed, old


def _sampled(timed):
    references = robot_references(timed)
    robots = timed.plan.robots
    times = references[robots[0]].times
    assert all(np.array_equal(references[r].times, times) for r in robots)
    return times, np.stack([references[r].positions for r in robots], axis=1)  # (T, N, 2)


def test_every_limit_holds_at_every_sample_from_rest_to_rest(challenge):
    problem, timed, _ = challenge
    limits = problem.params.limits
    f = TimeOptimalSettings().reference_fraction
    times, xy = _sampled(timed)
    dt = np.diff(times)
    move = np.diff(xy, axis=0)
    speed = np.linalg.norm(move, axis=-1) / dt[:, None]                  # (T-1, N)
    assert speed.max() <= f * limits.v_max * (1 + 1e-6)
    assert timed.peak_speed <= f * limits.v_max * (1 + 1e-6)
    # along a straight piece the speed changes by at most f a_max per unit of time
    station_times = timed.plan.times
    same_segment = np.searchsorted(station_times, times[1:-1], side="left") == \
        np.searchsorted(station_times, times[1:-1], side="right")         # not on a station
    accel = np.abs(np.diff(speed, axis=0)) / (0.5 * (dt[:-1] + dt[1:]))[:, None]
    assert accel[same_segment].max() <= f * limits.a_max * (1 + 1e-3)
    # it starts from rest and stops at rest: the first and last steps are what a_max allows
    assert speed[0].max() / (0.5 * dt[0]) <= f * limits.a_max * (1 + 1e-3)
    assert speed[-1].max() / (0.5 * dt[-1]) <= f * limits.a_max * (1 + 1e-3)
    assert np.allclose(xy[0], timed.plan.array[0]) and np.allclose(xy[-1], timed.plan.array[-1])


def test_turns_and_step_changes_at_stations_keep_the_limits(challenge):
    problem, timed, _ = challenge
    limits = problem.params.limits
    f = TimeOptimalSettings().reference_fraction
    x = timed.plan.array
    step = np.linalg.norm(np.diff(x, axis=0), axis=-1)                  # (S-1, N)
    lead = step.max(axis=1)
    table = np.asarray(timed.progress)
    t, sigma = table[:, 0], table[:, 1]
    at = np.searchsorted(t, timed.plan.times[1:-1])                       # inner stations
    slopes = np.diff(sigma) / np.diff(t)
    # σ̇ at a station: the mean slope of a neighbouring sample interval of length d is off
    # by at most |σ̈| d / 2, and |σ̈| <= f a_max / (longest step) on either side
    d = np.maximum(t[at] - t[at - 1], t[at + 1] - t[at])
    accel = f * limits.a_max / np.minimum(lead[:-1], lead[1:])
    passing = np.minimum(slopes[at - 1], slopes[at]) - accel * d / 2
    turn = synchronized_timing.turn_angles(x)[1:].max(axis=1)
    change = np.abs(np.diff(step, axis=0)).max(axis=1)
    assert (turn * passing).max() <= f * limits.omega_max * (1 + 1e-9)
    assert (change * np.maximum(passing, 0) ** 2).max() <= f * limits.a_max * (1 + 1e-9)
    assert timed.peak_turn_rate <= f * limits.omega_max * (1 + 1e-9)
    # and the profile does use the limits somewhere: it is not just slow
    assert (turn * np.minimum(slopes[at - 1], slopes[at])).max() > 0.9 * f * limits.omega_max


def test_the_robots_stay_synchronized_so_the_validated_separation_holds(challenge):
    from eflux_core.numerics.metrics import swept_pair_distances

    problem, timed, _ = challenge
    times, xy = _sampled(timed)
    x, station_times = timed.plan.array, timed.plan.times
    # every robot is at its station at the station's time ...
    assert np.allclose(xy[np.searchsorted(times, station_times)], x, atol=1e-9)
    # ... and between stations all robots are the same fraction of their step along
    k = np.clip(np.searchsorted(station_times, times, side="right") - 1, 0, len(x) - 2)
    step = x[k + 1] - x[k]
    share = np.einsum("tnk,tnk->tn", xy - x[k], step) / np.maximum(
        np.einsum("tnk,tnk->tn", step, step), 1e-18)
    moving = np.linalg.norm(step, axis=-1) > 1e-6
    spread = np.where(moving, share, np.nan)
    assert np.nanmax(spread, axis=1) - np.nanmin(spread, axis=1) == pytest.approx(0, abs=1e-6)
    i, j = np.triu_indices(xy.shape[1], 1)
    assert swept_pair_distances(xy, i, j).min() >= problem.team.separation - 1e-9


def test_it_is_faster_than_the_old_parameterization(challenge):
    problem, timed, old = challenge
    assert np.array_equal(timed.plan.array, old.plan.array)
    assert timed.duration < 0.75 * old.duration


@pytest.mark.slow
def test_the_mpc_follows_it_under_noise(challenge):
    """A real closed-loop episode with the default actuation noise of `eflux bench`."""
    from eflux_core.numerics.simulator import simulate
    from eflux_plugins.mpc_tracker import make_tracker

    problem, timed, old = challenge
    # lock-step: the MPC's wall-clock late_after does not apply, a loaded machine changes nothing
    noisy = problem.with_params(problem.params.override("sim", actuation_noise=0.02, seed=3))
    episode = simulate(noisy, timed, make_tracker)
    metrics = episode.result.metrics
    assert episode.result.success, episode.result.message
    assert metrics["fallbacks"] == 0
    assert metrics["min_clearance"] > problem.team.safety_margin / 2
    assert metrics["T_tr"] < 0.75 * old.duration


def test_a_held_reference_slows_to_a_stop_on_its_path():
    """What a distributed tracker follows on a hold: the same path, stopped within a_max."""
    from eflux_core.numerics.reference import Reference, braked

    v, a = 2.2, 1.0
    corner = Reference([0.0, 5.0, 10.0], [[0.0, 0.0], [11.0, 0.0], [11.0, 11.0]])
    slowed = braked(corner, 4.0, v / a)
    t = slowed.times
    assert np.allclose(slowed.position(t[t <= 4.0]), corner.position(t[t <= 4.0]))
    # it stops where the plan would have been (v / a) / 2 later, on the path round the corner
    assert np.allclose(slowed.positions[-1], corner.position(4.0 + v / a / 2))
    assert np.any(np.all(np.isclose(slowed.positions, [11.0, 0.0]), axis=1))  # the corner
    speed = np.linalg.norm(np.diff(slowed.positions, axis=0), axis=1) / np.diff(t)
    after = t[:-1] >= 4.0
    assert np.all(np.diff(speed[after]) <= 1e-9)                           # never speeds up
    middle = 0.5 * (t[:-1] + t[1:])[after]
    assert np.max(-np.diff(speed[after]) / np.diff(middle)) <= a * (1 + 1e-6)
