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


@pytest.mark.parametrize("seed", [10, 17])
def test_a_maze_whose_path_runs_close_to_one_wall_is_shaped_from_where_that_begins(seed):
    """γ hugging a maze wall, the other side open: the region is a 'funnel' by its width,
    but the formation is short of room from its start, not only where it is narrowest.
    Holding the shape from the narrowest point put a robot inside the wall (mazes 10 and
    17 had no plan after five attempts; 26 of 30 mazes planned)."""
    from eflux_core.kernel.events import EventBus
    from eflux_core.kernel.pipeline import Planner
    from eflux_runtime.plugins import load_registry

    problem = map_kinds.problem(map_kinds.generate("maze", seed))
    result = Planner(problem, load_registry(autoload=False).select({}), EventBus(lambda e: None)).run()
    assert result.admissible, result.final.verdict.blocking_violations[:2]
    regions = {r.id: r for r in result.records.regions}
    reach = float(np.abs(problem.team.formation.array).max())  # the shape's extent along γ, at most
    one_sided = 0
    for a in result.strategy.adaptations:
        first = regions[a.regions[0]]
        if a.kind == "deformation" and not (first.left_obstacles and first.right_obstacles):
            one_sided += 1
            assert a.s_hold <= first.arc_range[0] + reach, (a, first.arc_range)
    assert one_sided
