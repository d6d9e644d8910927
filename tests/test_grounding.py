"""Geometric grounding on hand-built geometries with known answers: corridor widths,
formation margins, narrow regions, cross-section channels; the OMPL centroid path."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import scenario_text
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import AnalysisRequest, PathQuery
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.model.path import CentroidPath
from eflux_core.numerics.bypass import ChannelJoins
from eflux_core.numerics.geometry import World
from eflux_plugins.geometric_analysis import analyse, corridor_widths, placed_clearances
from eflux_plugins.geometric_scene import bypass_channels
from eflux_plugins.ompl_path import resample
from eflux_runtime.plugins import load_registry

REGISTRY = load_registry(autoload=False)


def corridor_text(gap: float, extra: str = "", formation: str = 'formation = "square"\nsize = 1.5') -> str:
    half = gap / 2
    return f"""
name = "corridor"
[workspace]
size = [20.0, 8.0]
[[obstacles]]
id = "north"
rectangle = {{ center = [10.0, {(4 + half + 8) / 2}], size = [6.0, {8 - 4 - half}] }}
[[obstacles]]
id = "south"
rectangle = {{ center = [10.0, {(4 - half) / 2}], size = [6.0, {4 - half}] }}
{extra}
[team]
robot_radius = 0.15
safety_margin = 0.1
{formation}
[task]
start = [2.5, 4.0]
goal = [17.5, 4.0]
"""


def straight(problem) -> CentroidPath:
    return CentroidPath.from_points([problem.task.start, problem.task.goal], clearance=0.25)


def context(problem):
    return Planner(problem, REGISTRY.select({}), EventBus(lambda e: None)).context("analysis")


@pytest.mark.parametrize("gap", [0.5, 0.7, 1.2, 2.3])
def test_the_width_of_a_straight_corridor_is_its_gap(gap):
    problem = scenario.loads(corridor_text(gap))
    world = World(problem.workspace, problem.obstacles)
    inside = np.column_stack([np.linspace(8.5, 11.5, 7), np.full(7, 4.0)])
    assert np.allclose(corridor_widths(world, inside, 36, 5.0), gap, atol=1e-9)
    off_centre = inside + [0.0, gap / 4]
    assert np.allclose(corridor_widths(world, off_centre, 36, 5.0), gap, atol=1e-9)


@pytest.mark.parametrize("gap", [1.2, 2.0, 3.0])
def test_the_margin_of_a_square_in_a_corridor_is_known_in_closed_form(gap):
    problem = scenario.loads(corridor_text(gap))
    world = World(problem.workspace, problem.obstacles)
    q = np.array([[10.0, 4.0]])
    clearance, _, _ = placed_clearances(world, problem.team, q, np.array([0.0]), 5.0)
    # the square's side robots are 0.75 m off the centre line, walls gap/2 away
    assert clearance.min() - 0.15 == pytest.approx(gap / 2 - 0.75 - 0.15)


def test_a_0_7_m_corridor_and_a_square_of_side_1_5_give_one_narrow_region():
    problem = scenario.loads(corridor_text(0.7))
    records = analyse(AnalysisRequest(problem, straight(problem)), context(problem))
    assert len(records.regions) == 1
    region = records.regions[0]
    assert region.min_width == pytest.approx(0.7)
    assert region.nominal_width == pytest.approx(1.5 + 2 * 0.15)
    assert region.width_ratio == pytest.approx(0.7 / 1.8, abs=1e-6)
    assert region.safe_width == pytest.approx(0.7 - 2 * 0.1)
    assert region.left_obstacles == ("north",) and region.right_obstacles == ("south",)
    # the region starts when the front robots (0.75 m ahead) come within r+δ of the mouth
    # at x = 7 and ends when the rear robots leave at x = 13; the centroid starts at 2.5
    start, end = region.arc_range
    assert start == pytest.approx(7.0 - 0.75 - 0.25 - 2.5 + 0.1 * 0, abs=0.11)
    assert end == pytest.approx(13.0 + 0.75 + 0.25 - 2.5, abs=0.11)
    section = region.cross_section
    assert len(section.channels) == 1
    assert section.channels[0].width == pytest.approx(0.7)
    assert (section.channels[0].left_obstacle, section.channels[0].right_obstacle) == ("north", "south")


def test_a_block_in_the_middle_of_a_corridor_gives_two_channels():
    block = '[[obstacles]]\nid = "block"\nrectangle = { center = [10.0, 4.0], size = [2.0, 0.8] }'
    problem = scenario.loads(corridor_text(2.4, block))
    path = CentroidPath.from_points([[2.5, 4.0], [8.0, 4.0], [9.0, 4.8], [11.0, 4.8],
                                     [12.0, 4.0], [17.5, 4.0]], clearance=0.25)
    records = analyse(AnalysisRequest(problem, path), context(problem))
    region = min(records.regions, key=lambda r: r.min_width)
    channels = region.cross_section.traversable_channels
    assert len(channels) == 2
    assert sorted(round(c.width, 3) for c in channels) == [0.8, 0.8]
    assert {channels[0].left_obstacle, channels[1].right_obstacle} == {"block"}


def doors_text(thickness: float) -> str:
    """A wall across a room with two 1.5 m doors, centred 2 m above and below y = 8."""
    walls = [(0.0, 5.25), (6.75, 9.25), (10.75, 16.0)]
    blocks = "".join(f'[[obstacles]]\nid = "wall{k + 1}"\nrectangle = {{ center = [10.0, '
                     f'{(a + b) / 2}], size = [{thickness}, {b - a}] }}\n'
                     for k, (a, b) in enumerate(walls))
    return (f'name = "doors"\n[workspace]\nsize = [20.0, 16.0]\n{blocks}'
            '[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = "square"\n'
            'size = 1.2\n[task]\nstart = [3.0, 10.0]\ngoal = [17.0, 10.0]\n')


@settings(max_examples=12, deadline=None)
@given(slant=st.floats(0.0, 25.0), thickness=st.floats(0.8, 1.2), side=st.sampled_from([-1, 1]))
def test_a_door_crossed_at_a_slant_measures_both_doors_square_to_the_wall(slant, thickness,
                                                                          side):
    """γ through the upper door at a slant: a section perpendicular to γ would leave the
    wall through its face into the room behind and take the lower door for a channel as
    wide as the room; the section meets the wall square instead, and both doors measure
    1.5 m, each between the walls either side of it."""
    problem = scenario.loads(doors_text(thickness))
    turn = np.radians(side * slant)
    along = np.array([np.cos(turn), np.sin(turn)])
    path = CentroidPath.from_points([(10.0, 10.0) - 7 * along, (10.0, 10.0) + 7 * along],
                                    clearance=0.25)
    region = min(analyse(AnalysisRequest(problem, path), context(problem)).regions,
                 key=lambda r: r.min_width)
    channels = region.cross_section.channels
    assert [(c.right_obstacle, c.left_obstacle) for c in channels] == [("wall1", "wall2"),
                                                                       ("wall2", "wall3")]
    assert [c.width for c in channels] == pytest.approx([1.5, 1.5], abs=0.01)


WALL_END = scenario_text("wall-end")


def test_free_space_beyond_a_walls_end_is_no_bypass_but_a_block_is_passed_both_sides():
    """A wall rising from the boundary leaves a 1.5 m opening at its end. The cross-
    sections where γ rounds the wall's end also cross the bay beside it: one line sees a
    channel beyond the wall, but that bay leads nowhere, so no parallel split may send a
    subgroup into it. A block in the middle of a corridor is passed on both sides."""
    problem = scenario.loads(WALL_END)
    path = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None)).call(
        "path", PathQuery.for_centroid(problem))
    joins = ChannelJoins(problem, path)
    regions = analyse(AnalysisRequest(problem, path), context(problem)).regions
    seen = [r for r in regions if len(bypass_channels(r, problem.team.separation)) == 2]
    assert seen  # what one cross-section alone takes for a bypass
    assert all(not bypass_channels(r, problem.team.separation, joins) for r in regions)
    block = '[[obstacles]]\nid = "block"\nrectangle = { center = [10.0, 4.0], size = [2.0, 0.8] }'
    problem = scenario.loads(corridor_text(2.4, block))
    path = CentroidPath.from_points([[2.5, 4.0], [8.0, 4.0], [9.0, 4.8], [11.0, 4.8],
                                     [12.0, 4.0], [17.5, 4.0]], clearance=0.25)
    region = min(analyse(AnalysisRequest(problem, path), context(problem)).regions,
                 key=lambda r: r.min_width)
    assert len(bypass_channels(region, problem.team.separation,
                               ChannelJoins(problem, path))) == 2


def test_regions_relate_by_their_gaps():
    problem = scenario.load("challenge-square")
    path = Planner(problem, REGISTRY.select({}), EventBus(lambda e: None)).call(
        "path", PathQuery.for_centroid(problem))
    records = analyse(AnalysisRequest(problem, path), context(problem))
    assert [r.relation_to_next for r in records.regions] == ["independent", "independent", None]
    for a, b in zip(records.regions, records.regions[1:]):
        assert a.gap_to_next == pytest.approx(b.arc_range[0] - a.arc_range[1])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.5, 19.5), st.floats(0.5, 7.5)), min_size=1, max_size=30))
def test_point_clearance_agrees_with_shapely(points):
    problem = scenario.load("sparse-field-square")
    world = World(problem.workspace, problem.obstacles)
    p = np.array(points)
    clearance, _ = world.clearance(p)
    shapes = [Polygon(o.array) for o in problem.obstacles]
    boundary = Polygon(problem.workspace.array).exterior
    for (x, y), c in zip(points, clearance):
        inside = any(s.contains(Point(x, y)) for s in shapes)
        expected = min([s.exterior.distance(Point(x, y)) for s in shapes] + [boundary.distance(Point(x, y))])
        assert abs(c) == pytest.approx(expected, abs=1e-9)
        assert (c < 0) == inside


@settings(max_examples=60, deadline=None)
@given(st.tuples(st.floats(0.5, 29.5), st.floats(0.5, 9.5)), st.tuples(st.floats(0.5, 29.5), st.floats(0.5, 9.5)))
def test_segment_clearance_agrees_with_shapely_while_clear(a, b):
    problem = scenario.load("sparse-field-square")
    world = World(problem.workspace, problem.obstacles)
    clearance, _ = world.segment_clearance(np.array([a]), np.array([b]))
    segment = LineString([a, b]) if a != b else Point(a)
    shapes = [Polygon(o.array) for o in problem.obstacles]
    exact = min([s.distance(segment) for s in shapes] +
                [Polygon(problem.workspace.array).exterior.distance(segment)])
    if exact > 0:
        assert clearance[0] == pytest.approx(exact, abs=1e-9)
    else:
        assert clearance[0] <= 1e-12


@pytest.mark.parametrize("name", ["dense-field-1-square", "dense-field-2-square", "sparse-field-square"])
def test_the_ompl_path_keeps_its_clearance_everywhere(name):
    import eflux

    problem = scenario.load(name)
    world = World(problem.workspace, problem.obstacles)
    for seed in range(6):  # six seeds: six different paths
        stages = eflux.select(problem, options={"ompl": {"seed": seed}})
        path = Planner(problem, stages, EventBus(lambda e: None)).call(
            "path", PathQuery.for_centroid(problem))
        clearance, _ = world.segment_clearance(path.array[:-1], path.array[1:])
        assert clearance.min() >= problem.team.clearance - 1e-9
        assert tuple(path.points[0]) == problem.task.start
        assert tuple(path.points[-1]) == problem.task.goal


def test_resampling_is_dense_at_turns_and_sparse_on_straights():
    vertices = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    samples = resample(vertices, 0.25, 1.0)
    steps = np.linalg.norm(np.diff(samples, axis=0), axis=1)
    to_turn = np.linalg.norm(samples[1:] - [10.0, 0.0], axis=1)
    assert np.median(steps[to_turn < 1.0]) < 0.5
    assert np.median(steps[to_turn > 3.0]) == pytest.approx(1.0, abs=0.01)
    assert any(np.allclose(s, [10.0, 0.0]) for s in samples)


PATH_OF = """
import json, sys
import eflux
from eflux_core.kernel.contracts import PathQuery
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
problem = eflux.load_scenario("dense-field-3-square")
stages = eflux.select(problem, options={"ompl": {"seed": int(sys.argv[1])}})
planner = Planner(problem, stages, EventBus(lambda e: None))
print(json.dumps(planner.call("path", PathQuery.for_centroid(problem)).raw))
"""


def _path_in_new_process(seed: int) -> tuple[list, str]:
    result = subprocess.run([sys.executable, "-c", PATH_OF, str(seed)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout, result.stderr


def test_the_path_is_reproducible_with_a_seed_and_ompl_stays_quiet():
    first, err1 = _path_in_new_process(3)
    second, err2 = _path_in_new_process(3)
    assert first == second
    for err in (err1, err2):
        assert "nanobind" not in err and "leaked" not in err
        assert "Info:" not in err and "Warning:" not in err


def test_a_path_depends_on_its_query_and_seed_alone_not_on_what_was_planned_before():
    """A replan, or the next test, plans in a process where OMPL has already sampled: its
    γ is still the one a fresh process plans with the same seed."""
    import json

    import eflux

    fresh, _ = _path_in_new_process(3)
    problem = eflux.load_scenario("dense-field-3-square")

    def path(seed: int, which=problem) -> list:
        stages = eflux.select(which, options={"ompl": {"seed": seed}})
        return json.loads(json.dumps(Planner(which, stages, EventBus(lambda e: None)).call(
            "path", PathQuery.for_centroid(which)).raw))

    first = path(3)
    path(4)
    path(3, eflux.load_scenario("dense-field-1-square"))
    assert path(3) == first == json.loads(fresh)
    assert path(4) != first


def test_ompl_logs_only_when_asked(eflux, corridor_file):
    quiet = eflux("plan", corridor_file, "--no-record")
    loud = eflux("plan", corridor_file, "--no-record", "-v")
    assert quiet.returncode == loud.returncode == 0
    assert "BITstar" not in quiet.stdout + quiet.stderr
    assert "BITstar" in loud.stdout + loud.stderr
    assert "leaked" not in quiet.stderr + loud.stderr


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), straight=st.floats(0.0, 30.0))
def test_projection_of_many_points_is_every_segments_exactly(seed, straight):
    """A large team's points projected on a long γ through the k-d trees get exactly the
    arc lengths that measuring every segment against every point gives, ties included
    (points on γ's samples, a long straight among short segments)."""
    from eflux_core.model.path import EVERY_SEGMENT, CentroidPath

    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.02, 0.4, 400))
    t[200:] += straight
    path = CentroidPath.from_points(np.column_stack([t, 3.0 * np.sin(t / 4.0)]))
    points = path.array[rng.integers(0, 400, (600, 2))] + rng.normal(0.0, 1.0, (600, 2, 2))
    points[0, 0] = path.array[100]                    # exactly on a sample: two segments tie
    assert points.size // 2 * (len(path.array) - 1) > EVERY_SEGMENT
    every = np.concatenate([path.project(row) for row in points.reshape(-1, 40, 2)])
    assert np.array_equal(path.project(points).reshape(-1), every)
