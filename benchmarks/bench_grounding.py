"""Geometric grounding and validation speed.

    python benchmarks/bench_grounding.py [--repeat 5] [--save F] [--baseline F]

Prints, per example scenario, the median time of path planning and of environment
analysis; the environment analysis of a 40 m path with 36 ray pairs and 50 obstacles
(target < 50 ms); and the validator on a plan of 8 robots x 200 stations (target < 20 ms).

Maps (issue 17): a 4000 x 4000 cell occupancy grid (a 200 m office floor at 0.05 m)
read and converted into obstacles (target < 2 s) and its World built (convex parts and
STRtrees); a 4-robot square planned across a 50 m x 50 m office map, load and all stages
(target < 5 s, seeds 1..3); and T_plan against the number of obstacle edges, 10^2 to 10^5
(wavy non-convex obstacles along a 40 m field). Geometry caches are cleared before
every measurement, so each one pays for its decomposition.
"""

from __future__ import annotations

from functools import partial

import numpy as np
from benchlib import Report, arguments, median_time
from make_maps import office_image, write_office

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
    maps_figures(report, registry, args.repeat)
    failed = report.print()
    report.save(args.save)
    return 1 if failed else 0


def cold() -> None:
    """Forget every cached decomposition and index (each measurement pays for its own)."""
    from eflux_core.numerics import convex, geometry

    convex.convex_parts.cache_clear()
    geometry.parts_of.cache_clear()
    geometry.edges_of.cache_clear()


def maps_figures(report: Report, registry, repeat: int) -> None:
    import tempfile
    from pathlib import Path

    from PIL import Image

    from eflux_core.inputs import maps
    from eflux_core.numerics.geometry import World

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        Image.fromarray(office_image(200.0, 0.05)).save(tmp / "big.pgm")
        (tmp / "big.yaml").write_text("image: big.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n"
                                      "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")

        def convert():
            grid = maps.load_grid(tmp / "big.yaml")
            return grid, maps.grid_obstacles(grid, grid.resolution / 2)

        grid, obstacles = convert()
        report.add(f"4000 x 4000 cell map -> {len(obstacles)} obstacles, "
                   f"{sum(len(o.vertices) + sum(map(len, o.holes)) for o in obstacles)} edges",
                   median_time(convert, max(repeat // 2, 1), warmup=0), target=2.0)

        def build():
            cold()
            return World(grid.workspace(), obstacles)

        report.add(f"  its World: {build().parts.count} convex parts, STRtrees",
                   median_time(build, max(repeat // 2, 1), warmup=0))
        office = write_office(tmp / "office", 50.0, 0.05)
        times, admissible = [], 0
        for seed in (1, 2, 3):
            elapsed, ok = plan_once(registry, office, seed)
            times.append(elapsed)
            admissible += ok
        times.sort()
        report.add(f"50 m x 50 m office, 4-robot square: load + plan (median of 3 seeds, "
                   f"{admissible}/3 admissible)", times[1], target=5.0)
    for count, vertices in ((25, 4), (50, 20), (100, 100), (200, 500)):
        problem = star_field(count, vertices)
        edges = count * vertices
        report.add(f"T_plan, {edges:>6} obstacle edges ({count} blobs x {vertices})",
                   plan_problem(registry, problem)[0])


def plan_once(registry, path, seed: int) -> tuple[float, bool]:
    import time

    from eflux_core.inputs import scenario

    cold()
    start = time.perf_counter()
    problem = scenario.load(path)
    problem = problem.with_params(problem.params.override("path", seed=seed))
    elapsed, ok = plan_problem(registry, problem, clear=False)
    return time.perf_counter() - start, ok


def plan_problem(registry, problem, clear: bool = True) -> tuple[float, bool]:
    """Wall time of the whole pipeline (Algorithm 1) and whether its plan is admissible."""
    import time

    from eflux_core.kernel.errors import PlanningFailed

    if clear:
        cold()
    start = time.perf_counter()
    try:
        result = Planner(problem, registry.select({}), EventBus(lambda e: None)).run()
        ok = bool(result.admissible)
    except PlanningFailed:
        ok = False
    return time.perf_counter() - start, ok


def star_field(count: int, vertices: int) -> Problem:
    """`count` wavy (non-convex) obstacles of `vertices` vertices each, off the
    centre line of a 40 m x 12 m field (seeded)."""
    rng = np.random.default_rng(11)
    obstacles = []
    angles = np.linspace(0.0, 2 * np.pi, vertices, endpoint=False)
    radius = 1.0 + 0.25 * np.sin(6 * angles)  # a wavy, non-convex blob
    while len(obstacles) < count:
        x, y = rng.uniform([1.0, 0.5], [39.0, 11.5])
        size = rng.uniform(0.2, 0.45)
        if abs(y - 6.0) < 1.6 + size:
            continue
        xy = np.column_stack([x + size * radius * np.cos(angles), y + size * radius * np.sin(angles)])
        obstacles.append(Obstacle.from_polygon(f"s{len(obstacles)}", xy.tolist()))
    team = Team(0.15, 0.1, from_template("square", 0.8, 4))
    return Problem(name="stars", workspace=Workspace.from_size(40.0, 12.0), obstacles=obstacles,
                   team=team, task=Task(start=(1.0, 6.0), goal=(39.0, 6.0)))


if __name__ == "__main__":
    raise SystemExit(main())
