"""Large teams where one cross-section misleads and neighbours stand exactly 2(r + δ)
apart: 12 robots on a 1.5 m square perimeter (0.5 m between neighbours) snake through a
comb of walls that rise from the boundary, with 1.2 m openings at their ends. The plan is
checked independently (shapely on every station and segment) and executed in the
simulator; the trajectories are checked from the file alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from distributed_harness import check_trajectories
from test_validator import shapely_violations

from eflux_core.inputs import scenario
from eflux_recordings.reader import read

pytestmark = pytest.mark.slow


def comb_text(count: int = 12, size: float = 1.5, bay: float = 3.0, opening: float = 1.2,
              walls: int = 3, height: float = 8.0) -> str:
    """Walls 0.4 m thick across a room, rising in turn from its south and north sides
    and leaving `opening` free at their ends; the team starts in the first bay and ends in
    the last."""
    length = walls * (bay + 0.4) + bay
    blocks = []
    for k in range(walls):
        x, h = bay + 0.2 + k * (bay + 0.4), height - opening
        cy = h / 2 if k % 2 == 0 else opening + h / 2
        blocks.append(f'[[obstacles]]\nid = "wall{k + 1}"\n'
                      f'rectangle = {{ center = [{x:.2f}, {cy:.2f}], size = [0.4, {h:.2f}] }}\n')
    return (f'name = "comb-{count}"\n[workspace]\nsize = [{length:.2f}, {height}]\n'
            + "".join(blocks) +
            f'[team]\nrobot_radius = 0.15\nsafety_margin = 0.1\nformation = "square"\n'
            f'size = {size}\ncount = {count}\n'
            f'[task]\nstart = [{bay / 2}, {height / 2}]\ngoal = [{length - bay / 2:.2f}, {height / 2}]\n')


def run_to_goal(eflux, file: Path, problem, tmp_path):
    """`eflux run FILE` must exit 0; its plan is checked (`check_plan`) and its
    trajectories from the file alone. The recording, for more checks."""
    run, trajectory = tmp_path / "run.mcap", tmp_path / "trajectory.json"
    result = eflux("run", file, "-o", run, "--trajectory-json", trajectory)
    assert result.returncode == 0, result.stdout + result.stderr
    recording = read(run)
    check_plan(recording, problem)
    check_trajectories(json.loads(trajectory.read_text()), problem,
                       final_team=problem.team.robot_ids)
    return recording


def check_plan(recording, problem) -> None:
    """The recorded plan is admissible, and shapely finds no violation on its stations
    and segments."""
    plan = recording.last("plan").payload
    assert plan.admissible
    x = plan.plan.array[:, [plan.plan.robots.index(r) for r in problem.team.robot_ids]]
    assert shapely_violations(problem, x) == []


def test_twelve_robots_snake_through_a_comb_in_columns_and_arrive(eflux, tmp_path):
    text = comb_text()
    file = tmp_path / "comb.toml"
    file.write_text(text, encoding="utf-8")
    problem = scenario.loads(text)
    assert np.isclose(min(np.linalg.norm(a - b) for k, a in enumerate(problem.team.formation.array)
                          for b in problem.team.formation.array[k + 1:]), problem.team.separation)
    recording = run_to_goal(eflux, file, problem, tmp_path)
    # beyond each wall's end the cross-section sees the bay beside the wall: no split into it
    adaptations = recording.last("strategy").payload.adaptations
    assert adaptations and all(a.kind == "deformation" for a in adaptations)


def test_twenty_four_robots_wind_through_a_serpentine_and_fan_out_into_their_grid(eflux, tmp_path):
    """The files come out of the last opening beside the goal. Each robot leaves its file
    behind the grid's last row and comes to its slot along its own column, front rows
    first (out of the files straight into their slots, the robots crossed slots already
    taken, and the schedule left four of them in the opening)."""
    file = Path(__file__).parent / "scenarios" / "serpentine-24.toml"
    run_to_goal(eflux, file, scenario.load(file), tmp_path)


def test_thirty_two_robots_facing_their_goal_pour_into_files_that_leave_sideways(eflux, tmp_path):
    """The grid faces east, its goal; γ leaves the first bay northwards. The robots leave
    in the order they stand along γ, each taking the lane of its rank across γ (in the
    order the grid stood facing east, its rows crossed each other pouring into the files,
    and the best plan kept 34 violations)."""
    file = Path(__file__).parent / "scenarios" / "comb-32.toml"
    problem = scenario.load(file)
    run = tmp_path / "plan.mcap"
    result = eflux("plan", file, "-o", run)
    assert result.returncode == 0, result.stdout + result.stderr
    check_plan(read(run), problem)


def test_thirty_two_robots_fan_out_of_the_last_opening_into_a_grid_at_the_boundary(eflux,
                                                                                  tmp_path):
    """Each robot comes into its goal slot along its column; a way in that comes too close
    to an obstacle is not taken. The grid's corner slot itself lies 1 mm inside r + δ of
    the boundary. Every way into it was refused, so the robot eased straight in across
    its neighbour's slot. It waited there for good: 19 robots never arrived, and the plan
    closed on the goal through the wall. A way in may now come as close as its slot is."""
    file = Path(__file__).parent / "scenarios" / "serpentine-32.toml"
    run = tmp_path / "plan.mcap"
    result = eflux("plan", file, "-o", run)
    assert result.returncode == 0, result.stdout + result.stderr
    check_plan(read(run), scenario.load(file))
