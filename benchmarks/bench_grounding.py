"""Geometric grounding and validation speed.

    python benchmarks/bench_grounding.py [--repeat 5] [--save F] [--baseline F]

Prints, per example scenario, the median time of path planning and of environment
analysis; the environment analysis of a 40 m path with 36 ray pairs and 50 obstacles
(target < 50 ms); and the validator on a plan of 8 robots x 200 stations (target < 20 ms).
"""

from __future__ import annotations

from functools import partial

import numpy as np
from benchlib import Report, arguments, median_time

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import AnalysisRequest, PathQuery
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_core.model.formations import from_template
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import WaypointPlan
from eflux_core.model.problem import Obstacle, Problem, Task, Team, Workspace
from eflux_plugins.geometric_analysis import analyse
from eflux_plugins.geometric_validator import GeometricValidator
from eflux_runtime.plugins import load_registry

EXAMPLES = ["corridor-0.7-square", "large-obstacle-square", "sparse-field-square",
            "dense-field-1-square", "challenge-square"]


def field_problem(robots: int = 4) -> Problem:
    """A 40 m field with 50 obstacles off a straight centre line (seeded)."""
    rng = np.random.default_rng(5)
    obstacles = []
    while len(obstacles) < 50:
        x, y = rng.uniform([1.0, 0.5], [39.0, 9.5])
        if abs(y - 5.0) < 0.9:
            continue
        k = len(obstacles)
        obstacles.append(Obstacle.from_circle(f"o{k}", (x, y), 0.3) if k % 2 else
                         Obstacle.from_rectangle(f"o{k}", (x, y), (0.5, 0.7), float(rng.uniform(0, 3))))
    size = 1.5 if robots <= 8 else 2.5
    team = Team(0.15, 0.1, from_template("square", size, robots))
    return Problem(name="field", workspace=Workspace.from_size(40.0, 10.0), obstacles=obstacles,
                   team=team, task=Task(start=(0.5, 5.0), goal=(39.5, 5.0)))


def main() -> int:
    args = arguments(__doc__.splitlines()[0]).parse_args()
    report = Report("grounding and validation", args.baseline)
    registry = load_registry(autoload=False)
    for name in EXAMPLES:
        problem = scenario.load(name)
        planner = Planner(problem, registry.select({}), EventBus(lambda e: None))
        query = PathQuery.for_centroid(problem)
        request = AnalysisRequest(problem, planner.call("path", query))
        ctx = planner.context("analysis")
        report.add(f"{name}: path planning",
                   median_time(partial(planner.call, "path", query), args.repeat))
        report.add(f"{name}: environment analysis",
                   median_time(partial(analyse, request, ctx), args.repeat))

    problem = field_problem()
    path = CentroidPath.from_points([[0.5, 5.0], [39.5, 5.0]], clearance=0.25)
    planner = Planner(problem, registry.select({}), EventBus(lambda e: None))
    ctx = planner.context("analysis")
    report.add("40 m path, 36 ray pairs, 50 obstacles: environment analysis",
               median_time(partial(analyse, AnalysisRequest(problem, path), ctx), args.repeat),
               target=0.050)

    eight = field_problem(8)
    validator = GeometricValidator(eight, path)
    s = np.linspace(0.0, path.length, 200)
    x = path.at(s)[:, None, :] + eight.team.formation.array[None] * 0.3
    plan = WaypointPlan.from_array(eight.team.robot_ids, x, [[eight.team.robot_ids]] * 200)
    report.add("validator, 8 robots x 200 stations", median_time(lambda: validator.validate(plan), args.repeat),
               target=0.020)
    failed = report.print()
    report.save(args.save)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
