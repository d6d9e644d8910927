"""The formation's heading at the goal: where the nominal formation arriving along γ does
not fit at the goal, the waypoints turn it to the nearest heading at which it does
(`placement.fitting_heading`), so a goal in a corridor a little wider than the formation
across its flats is reached (the seeded L-turn of map_kinds, seed 1, had no plan)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import eflux
from eflux_core.inputs import map_kinds, scenario
from eflux_core.numerics.geometry import World
from eflux_core.numerics.placement import MARGIN, fitting_heading

HEXAGON_IN_A_CORRIDOR = """
name = "hexagon-corridor"
[workspace]
size = [{width}, 12.0]
[team]
robot_radius = 0.15
safety_margin = 0.1
formation = "hexagon"
size = 1.5
count = 6
[task]
start = [{middle}, 2.5]
goal = [{middle}, 9.5]
"""


def corridor(width: float):
    return scenario.loads(HEXAGON_IN_A_CORRIDOR.format(width=width, middle=width / 2))


def slots(problem, heading: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    return problem.team.formation.array @ np.array([[c, s], [-s, c]]) + problem.task.goal


@settings(max_examples=60, deadline=None)
@given(arrival=st.floats(-math.pi, math.pi), slack=st.floats(0.05, 0.2))
def test_the_heading_found_is_the_nearest_that_fits(arrival, slack):
    """A hexagon of size 1.5 is 2.60 m across its flats and 3.0 m across its corners: in
    a corridor between the two (with r + δ each side) only headings near square fit (5 cm
    to spare leaves ±2°, wider than the search's 1° steps)."""
    problem_clearance = 0.25
    problem = corridor(2 * 1.299 + 2 * problem_clearance + 2 * MARGIN + slack)
    world = World(problem.workspace, problem.obstacles)
    found = fitting_heading(world, problem.team, problem.task.goal, arrival)
    assert found is not None
    need = problem_clearance + MARGIN
    assert world.clearance(slots(problem, found), 1.0)[0].min() >= need - 1e-9
    turned = abs(math.remainder(found - arrival, 2 * math.pi))
    nearer = [arrival + sign * t for t in np.arange(0.0, turned - 1e-9, math.radians(1.0))
              for sign in (1, -1)]
    assert all(world.clearance(slots(problem, h), 1.0)[0].min() < need for h in nearer)


def test_nothing_fits_too_near_a_wall():
    problem = corridor(3.2)
    world = World(problem.workspace, problem.obstacles)
    assert fitting_heading(world, problem.team, (1.2, 9.5), 0.3) is None


def test_the_seeded_l_turn_plans_with_the_goal_formation_turned_to_fit():
    problem = map_kinds.problem(map_kinds.generate("l-turn", 1))
    result = eflux.plan(problem, record=None)
    assert result.admissible, result.message
    last = result.planning.timed.plan.array[-1]  # (N, 2)
    world = World(problem.workspace, problem.obstacles)
    assert world.clearance(last, 1.0)[0].min() >= problem.team.clearance - 1e-9
    assert np.linalg.norm(last.mean(axis=0) - problem.task.goal) < 1e-6


@settings(max_examples=40, deadline=None)
@given(length=st.floats(0.01, 4.0), start=st.floats(-3.0, 3.0), end=st.floats(-3.0, 3.0))
def test_a_path_of_any_length_starts_and_ends_at_the_headings_it_is_given(length, start, end):
    """A replan a step from the goal (γ shorter than the two turns) still ends at the goal
    heading its placement found, not mostly at where the robots stand (narrow-line-2 with
    r12 failing at 85 %: the last station then put r11 0.19 m from the failed robot)."""
    from eflux_core.model.path import CentroidPath
    from eflux_core.numerics.streams import SmoothCurve

    curve = SmoothCurve(CentroidPath.from_points([[0.0, 0.0], [length, 0.0]]), 0.5, start,
                        1.0, end)
    h = curve.heading(np.array([0.0, length]))
    assert abs(math.remainder(h[0] - start, 2 * math.pi)) < 1e-6
    assert abs(math.remainder(h[1] - end, 2 * math.pi)) < 1e-6
