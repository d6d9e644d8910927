"""The seeded maps of named kinds (`eflux_core.inputs.map_kinds`) and the independent
judge of whether survivors still have a way (`way_exists`, shapely only)."""

from __future__ import annotations

import numpy as np
import pytest

from eflux_core.inputs import map_kinds


@pytest.mark.parametrize("kind", sorted(map_kinds.KINDS))
def test_every_kind_loads_as_a_scenario_for_several_seeds_and_differs_by_seed(kind):
    texts = set()
    for seed in (1, 2, 3):
        kind_map = map_kinds.generate(kind, seed)
        problem = map_kinds.problem(kind_map)  # checked as any scenario file is
        assert 4 <= len(problem.team.robot_ids) == kind_map.count <= 16
        assert map_kinds.way_exists(problem, [], {"here": problem.task.start}) == {"here": True}
        texts.add(kind_map.text)
    assert len(texts) == 3
    assert map_kinds.generate(kind, 1) == map_kinds.generate(kind, 1)


def test_a_robot_failed_in_the_narrow_line_closes_it_to_those_behind_only():
    problem = map_kinds.problem(map_kinds.generate("narrow-line", 1))
    walls = [o for o in problem.obstacles]
    low, high = walls[0].vertices, walls[1].vertices
    x = (min(p[0] for p in low) + max(p[0] for p in low)) / 2
    y = (max(p[1] for p in low) + min(p[1] for p in high)) / 2  # the corridor's middle
    width, height = problem.workspace.boundary[2]
    before, after = (2.0, height / 2), (width - 2.0, height / 2)
    ways = map_kinds.way_exists(problem, [(x, y)], {"behind": before, "beyond": after})
    assert ways == {"behind": False, "beyond": True}
    assert map_kinds.way_exists(problem, [], {"behind": before}) == {"behind": True}


def test_the_robots_failed_are_the_first_a_middle_and_the_last():
    assert map_kinds.robots_to_fail(("r1", "r2", "r3", "r4")) == ("r1", "r3", "r4")
    assert map_kinds.moments(10.0) == (2.5, 5.5, 8.5)


def _plan(problem):
    from eflux_core.kernel.events import EventBus
    from eflux_core.kernel.pipeline import Planner
    from eflux_runtime.plugins import load_registry

    return Planner(problem, load_registry(autoload=False).select({}), EventBus(lambda e: None))


@pytest.mark.parametrize("seed", [4, 8, 10, 17])
def test_a_maze_whose_path_hugs_a_wall_plans_whichever_end_of_the_region_binds(seed):
    """γ hugging a maze wall, the other side open: the region is a 'funnel' by its width.
    In mazes 10 and 17 the formation is short of room from the region's start, so the
    attempt that holds the shape only from the narrowest point puts a robot inside the
    wall, and the retry must hold it from before that hit; in mazes 4 and 8 holding it
    from the region's start is what fails. Both kinds plan."""
    result = _plan(map_kinds.problem(map_kinds.generate("maze", seed))).run()
    assert result.admissible, result.final.verdict.blocking_violations[:2]


@pytest.mark.parametrize("seed", [28, 35])
def test_a_candidate_the_refiner_no_longer_mends_gives_way_to_an_escalated_layout(seed):
    """Mazes 28 and 35 (8 robots, held-out seeds): Π* one robot inside a wall, refined
    again at every attempt for a score 1 % lower each time (1.31 -> 1.29), until the five
    attempts were spent. A retry now escalates A where the last refinement gained less
    than 10 % and left as many blocking violations; both plan within the five."""
    result = _plan(map_kinds.problem(map_kinds.generate("maze", seed))).run()
    assert result.admissible, result.final.summary()


@pytest.mark.parametrize("seed", range(1, 31))
def test_an_opening_in_a_wall_thinner_than_the_formation_is_its_narrowest_region(seed):
    """A wall thinner than the formation's rows: centred in the opening, the nominal
    formation straddles the wall and its margin is clear, which split the passage in two
    regions as wide as the room before and after it (neck-19: 2.5 m for a 0.94 m
    opening, and no plan). The records must see the opening's width."""
    from eflux_core.kernel.contracts import AnalysisRequest, PathQuery

    kind_map = map_kinds.generate("neck", seed)
    problem = map_kinds.problem(kind_map)
    below, above = (np.asarray(o.vertices)[:, 1] for o in problem.obstacles)
    opening = above.min() - below.max()
    planner = _plan(problem)
    path = planner.call("path", PathQuery.for_centroid(problem))
    records = planner.call("analysis", AnalysisRequest(problem, path))
    narrowest = min(r.min_width for r in records.regions)
    assert narrowest <= opening + 0.05, (narrowest, opening, [r.arc_range for r in records.regions])


def test_every_seeded_map_loads_as_a_scenario():
    """A map whose team does not fit its start is no map to fail robots on (l-turn-35:
    a 3 m hexagon in a 3 m leg); its team is drawn again, the other maps stay the same."""
    for kind in map_kinds.KINDS:
        for seed in range(1, 61):
            map_kinds.problem(map_kinds.generate(kind, seed))
    assert map_kinds.generate("l-turn", 35).count == 4
