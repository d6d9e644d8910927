"""Scenario files: every malformed case is rejected with exit code 2 and a message that
names the key (and line) and says what is expected."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import CORRIDOR

from eflux_core.inputs import scenario
from eflux_core.kernel.errors import ScenarioError


def load_text(text: str):
    return scenario.loads(text, source_name="s.toml")


def error_of(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        load_text(text)
    assert info.value.exit_code == 2
    return info.value.message


def replace(old: str, new: str, text: str = CORRIDOR) -> str:
    assert old in text, old
    return text.replace(old, new)


def test_the_corridor_loads_into_the_model():
    problem = load_text(CORRIDOR)
    assert problem.name == "test-corridor"
    assert [o.id for o in problem.obstacles] == ["wall-north", "wall-south"]
    assert problem.team.robot_ids == ("r1", "r2", "r3", "r4")
    assert problem.team.clearance == pytest.approx(0.25)
    assert problem.team.nominal_width() == pytest.approx(1.8)
    assert np.allclose(problem.team.formation.array.mean(axis=0), 0.0)
    assert problem.source == CORRIDOR


def test_toml_syntax_error_names_the_line():
    message = error_of("name = \"x\"\n[workspace\nsize = [1, 2]\n")
    assert "not valid TOML" in message and "line 2" in message


def test_missing_key():
    message = error_of(replace('goal = [17.5, 4.0]\n', ''))
    assert "task" in message and "missing required key 'goal'" in message


def test_unknown_key_suggests_the_near_spelling_and_gives_the_line():
    message = error_of(replace("robot_radius", "robot_radious"))
    assert "team.robot_radious" in message
    assert "did you mean 'robot_radius'" in message
    assert "line 12" in message  # the line of robot_radious in CORRIDOR
    assert "missing" not in message  # the misspelling is reported once


def test_unknown_parameter_key():
    message = error_of(CORRIDOR + "[params.path]\nturn_spacng = 1.0\n")
    assert "params.path.turn_spacng" in message and "did you mean 'turn_spacing'" in message


def test_a_key_that_moved_to_a_plugin_says_where():
    message = error_of(CORRIDOR + "[params.path]\nseed = 3\n")
    assert "line 20: params.path.seed" in message
    assert "setting of the 'ompl' plugin" in message and "[plugins.ompl]" in message
    message = error_of(CORRIDOR + "[params.llm]\nretries = 0\n")
    assert "params.llm.retries" in message and "[plugins.anthropic]" in message


def test_a_string_under_plugins_chooses_a_stage_a_table_sets_settings():
    problem = scenario.loads(CORRIDOR + '[plugins]\nscene = "geometric"\n[plugins.ompl]\nseed = 4\n')
    assert dict(problem.plugins) == {"scene": "geometric"}
    assert problem.settings == {"ompl": {"seed": 4}}
    message = error_of(CORRIDOR + '[plugins]\nscnee = "geometric"\n')
    assert "line 20: plugins.scnee: unknown stage; did you mean 'scene'?" in message


def test_wrong_type():
    message = error_of(replace("size = 1.5", 'size = "big"'))
    assert "team.size" in message and "must be a number" in message and "'big'" in message


@pytest.mark.parametrize("literal", ["nan", "inf", "-inf"])
def test_non_finite_numbers(literal):
    message = error_of(replace("start = [2.5, 4.0]", f"start = [2.5, {literal}]"))
    assert "task.start[1]" in message and "finite" in message


@pytest.mark.parametrize("key", ["robot_radius", "safety_margin"])
@pytest.mark.parametrize("value", ["0.0", "-0.1"])
def test_non_positive_radius_or_margin(key, value):
    line = f"{key} = {'0.15' if key == 'robot_radius' else '0.1'}"
    message = error_of(replace(line, f"{key} = {value}"))
    assert f"team.{key}" in message and "greater than 0" in message


def test_boundary_needs_three_vertices():
    message = error_of(replace("size = [20.0, 8.0]", "boundary = [[0.0, 0.0], [20.0, 0.0]]"))
    assert "workspace.boundary" in message and "at least 3" in message


def test_self_intersecting_boundary():
    bowtie = "boundary = [[0.0, 0.0], [20.0, 8.0], [20.0, 0.0], [0.0, 8.0]]"
    message = error_of(replace("size = [20.0, 8.0]", bowtie))
    assert "workspace.boundary" in message and "not a simple polygon" in message


def test_boundary_in_either_orientation():
    clockwise = "boundary = [[0.0, 0.0], [0.0, 8.0], [20.0, 8.0], [20.0, 0.0]]"
    problem = load_text(replace("size = [20.0, 8.0]", clockwise))
    assert problem.workspace.bounds == (0.0, 0.0, 20.0, 8.0)


def test_non_convex_obstacle_loads_and_bad_holes_are_named():
    arrow = 'polygon = [[5.0, 1.0], [7.0, 1.0], [6.0, 1.5], [7.0, 2.0], [5.0, 2.0]]'
    problem = scenario.loads(replace('rectangle = { center = [10.0, 1.825], size = [6.0, 3.65] }', arrow))
    assert problem.obstacle("wall-south").vertices[2] == (6.0, 1.5)
    crossing = arrow + '\nholes = [[[5.5, 1.2], [6.8, 1.2], [6.8, 1.8], [5.5, 1.8]]]'
    message = error_of(replace('rectangle = { center = [10.0, 1.825], size = [6.0, 3.65] }', crossing))
    assert "obstacles[1].holes" in message and "'wall-south'" in message
    assert "inside the outline" in message


def test_obstacle_outside_the_workspace():
    message = error_of(replace("center = [10.0, 1.825]", "center = [40.0, 1.825]"))
    assert "obstacles[1]" in message and "entirely outside the workspace" in message


def test_duplicate_obstacle_ids():
    message = error_of(replace('id = "wall-south"', 'id = "wall-north"'))
    assert "duplicate obstacle id 'wall-north'" in message


def test_unknown_formation_lists_the_known_ones():
    message = error_of(replace('"square"', '"sqare"'))
    assert "team.formation" in message and "Did you mean 'square'" in message
    for name in ("line", "triangle", "hexagon", "grid"):
        assert name in message


def test_template_count_that_the_template_does_not_take():
    message = error_of(replace("size = 1.5", "size = 1.5\ncount = 5"))
    assert "team.count" in message and "4, 6 or 8, or more than 8" in message
    assert "grid, circle, line and wedge take any number" in message


def test_a_large_team_on_a_square_perimeter_loads_and_a_crowded_one_is_refused():
    """12 robots on a 1.5 m square sit 0.5 m apart on its perimeter, as in the scalability
    suite; 16 would not (0.375 m < 2(r+δ)): the message says how to fix it."""
    problem = load_text(replace("size = 1.5", "size = 1.5\ncount = 12"))
    xy = problem.team.formation.array
    assert len(xy) == 12 and np.allclose(np.abs(xy).max(axis=1), 0.75)   # all on the perimeter
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(12, 1)]
    assert gaps.min() == pytest.approx(0.5)
    crowded = error_of(replace("size = 1.5", "size = 1.5\ncount = 16"))
    assert "need 2(r+δ) = 0.500 m" in crowded and "Increase the formation size" in crowded


EXPLICIT = """\
[team]
robot_radius = 0.15
safety_margin = 0.1
[[team.robots]]
id = "a"
offset = [0.0, 0.6]
[[team.robots]]
id = "{second}"
offset = [0.0, {y}]
"""


def with_team(team: str) -> str:
    head, _, tail = CORRIDOR.partition("[team]")
    return head + team + "[task]" + tail.partition("[task]")[2]


def test_explicit_robots_load_with_the_centroid_moved_to_the_origin():
    problem = load_text(with_team(EXPLICIT.format(second="b", y="-0.6")))
    assert problem.team.formation.name == "custom"
    assert problem.team.formation.offsets == ((0.0, 0.6), (0.0, -0.6))


def test_duplicate_robot_ids():
    message = error_of(with_team(EXPLICIT.format(second="a", y="-0.6")))
    assert "team.robots[1]" in message and "duplicate robot id 'a'" in message


def test_robots_closer_than_twice_radius_plus_margin():
    message = error_of(with_team(EXPLICIT.format(second="b", y="0.3")))
    assert "robots a and b" in message and "0.300 m apart" in message and "0.500 m" in message


def test_template_and_explicit_robots_together():
    message = error_of(replace("size = 1.5", 'size = 1.5\n[[team.robots]]\nid = "x"\noffset = [0.0, 0.0]'))
    assert "'formation' (with 'size') or 'robots'" in message


@pytest.mark.parametrize("key", ["start", "goal"])
def test_start_or_goal_outside_the_workspace(key):
    old = "start = [2.5, 4.0]" if key == "start" else "goal = [17.5, 4.0]"
    message = error_of(replace(old, f"{key} = [25.0, 4.0]"))
    assert f"task.{key}" in message and "outside the workspace" in message


def test_nominal_formation_colliding_at_the_start():
    # in the 0.7 m corridor's mouth: the 1.5 m square fits at no heading
    message = error_of(replace("start = [2.5, 4.0]", "start = [7.5, 4.0]"))
    assert "task.start" in message and "does not fit at the start" in message
    assert "wall-" in message


def test_an_impossible_task_is_not_a_loading_error():
    # a wall across the whole room: valid input, planning (not loading) must say no
    wall = '[[obstacles]]\nid = "dam"\nrectangle = { center = [10.0, 4.0], size = [1.0, 8.0] }\n'
    problem = load_text(replace("[team]", wall + "[team]"))
    assert problem.obstacle("dam").shape == "rectangle"


def test_builtin_names_resolve_and_near_misses_are_suggested():
    assert scenario.resolve("corridor-0.7-square").name == "corridor-0.7-square.toml"
    with pytest.raises(ScenarioError) as info:
        scenario.resolve("corridor-0.7-sqare")
    assert "Did you mean the built-in 'corridor-0.7-square'" in info.value.message


def test_circles_are_conservative_polygons():
    circle = scenario.loads(replace('rectangle = { center = [10.0, 1.825], size = [6.0, 3.65] }',
                                    'circle = { center = [10.0, 1.0], radius = 0.5 }'))
    obstacle = circle.obstacle("wall-south")
    d = np.linalg.norm(obstacle.array - [10.0, 1.0], axis=1)
    apothem = d.min() * math.cos(math.pi / obstacle.CIRCLE_SEGMENTS)
    assert apothem == pytest.approx(0.5) and obstacle.radius == 0.5


def test_cli_check_prints_one_line_or_the_error(eflux, corridor_file, write_scenario):
    ok = eflux("scenario", "check", corridor_file)
    assert ok.returncode == 0 and ok.stdout.startswith("ok: test-corridor: 4 robots")
    lines = ok.stdout.strip().splitlines()
    assert len(lines) == 2 and lines[1].strip().startswith("narrowest passage between start and goal:")
    bad = write_scenario(replace("robot_radius", "robot_radious"), "bad.toml")
    result = eflux("scenario", "check", bad)
    assert result.returncode == 2
    assert "bad.toml: line 12: team.robot_radious" in result.stderr
    assert "Traceback" not in result.stderr


def test_a_team_that_does_not_fit_facing_the_goal_turns_until_it_fits():
    text = """
name = "corridor-start"
[workspace]
size = [20.0, 20.0]
[[obstacles]]
polygon = [[0, 0], [4.3, 0], [4.3, 15], [0, 15]]
[[obstacles]]
polygon = [[5.7, 0], [20, 0], [20, 15], [5.7, 15]]
[team]
robot_radius = 0.15
safety_margin = 0.1
formation = "line"
size = 2.0
count = 3
[task]
start = [5.0, 3.0]
goal = [15.0, 18.0]
"""
    problem = scenario.loads(text)  # facing the goal (56°) the 2 m line sticks into the walls
    assert problem.task.heading == pytest.approx(math.atan2(15, 10) + math.pi / 12)
    with pytest.raises(ScenarioError, match="does not fit at the start"):
        scenario.loads(text + "heading = 0.0\n")


def test_a_goal_where_the_formation_fits_at_no_heading_is_refused_with_a_place_that_fits():
    """The goal inside the 0.7 m corridor: a 1.5 m square can never arrive there; the
    loader says so at once (exit 2 from the CLI), with the nearest place where it fits,
    instead of five failed planning attempts."""
    message = error_of(replace("goal = [17.5, 4.0]", "goal = [10.0, 4.0]"))
    assert "task.goal" in message and "fits at the goal at no heading" in message
    x, y = map(float, message.split("nearest place where it fits is (")[1].split(")")[0].split(", "))
    assert abs(x - 10.0) >= 3.0 - 1e-6  # out of the corridor (its walls span x 7..13)
    fitted = load_text(replace("goal = [17.5, 4.0]", f"goal = [{x}, {y}]"))
    assert fitted.task.goal == (x, y)
