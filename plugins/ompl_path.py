"""Path planning plugin `ompl`: the centroid reference path γ with OMPL.

A 2-D state is valid when its clearance to every obstacle and to the boundary is at
least r + δ (the free region is precomputed with shapely, so a check is one prepared
point-in-polygon test). Motions are checked at a resolution tied to r. The planner (BIT*,
asymptotically optimal, by default) runs for `iterations`, stopping early once it is
within `cost_threshold` of the straight line, then OMPL simplifies the path, and γ
is resampled densely at turns and sparsely on straight runs (Θ.path).

Its settings (`[plugins.ompl]`, `--option ompl.KEY=VALUE`) are OmplSettings below.

Reproducibility: OMPL's random generator can be seeded once per process, so the first
planning call seeds it with `seed` and a budget in iterations (not seconds) keeps the
result independent of the machine's speed; `time_budget` and `simplify_time` are caps on
the planning thread's CPU time (not the wall clock), so a busy machine gives the planner
the same work and the same seed gives the same γ.

OMPL objects live only inside `_solve` and are dropped before it returns, so no nanobind
leak warnings appear at exit; OMPL's own log stays quiet unless eflux runs with -v (its
info messages) or -vv (debug).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Literal

import attrs
import numpy as np
from attrs import frozen

from eflux_core.kernel import interrupts
from eflux_core.kernel.contracts import PathQuery, Registration, StageContext
from eflux_core.kernel.errors import NoPathFound
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.params import MAX_SEED, param
from eflux_core.model.path import CentroidPath

log = logging.getLogger("eflux.ompl")

#: Θ.path.planner -> OMPL geometric planner class name
PLANNERS = {
    "rrtstar": "RRTstar",
    "informed_rrtstar": "InformedRRTstar",
    "bitstar": "BITstar",
    "prmstar": "PRMstar",
    "rrtconnect": "RRTConnect",
}

# The buffer of a polygon is a polygon whose vertices lie on the true offset curve; its
# chords cut inside the curve by at most c(1 - cos(π / 4q)). Inflating by 1/cos covers it.
QUAD_SEGMENTS = 8
INFLATION = 1.0 / math.cos(math.pi / (4 * QUAD_SEGMENTS))
# Between two motion checks h apart a path can cut into the rounded corner of an
# inflated obstacle by about h²/(8(r+δ)); checks every (r+δ)/8 keep that under 1 mm,
# and the free region is shrunk by this margin on top.
CHECK_MARGIN = 5e-3
FALLBACK_BUDGET = 0.5  # s, for RRTConnect when the chosen planner found nothing
#: when no path was found but the narrowest passage lets a robot through, RRTConnect
#: searches again GROWTHS times, each with GROWTH times the budget (iterations and seconds)
GROWTH, GROWTHS = 4, 2


@frozen
class OmplSettings:
    """The OMPL search for γ."""

    planner: Literal["bitstar", "rrtstar", "informed_rrtstar", "prmstar", "rrtconnect"] = param(
        "bitstar", "OMPL planner (BIT* is asymptotically optimal and stops early at "
        "`cost_threshold`)")
    iterations: int = param(3000, "planner iterations: the budget that keeps γ reproducible for "
                            "a seed (planners without an iteration count use `time_budget`)",
                            minimum=1, maximum=1_000_000)
    time_budget: float = param(1.0, "hard cap on the planner's CPU time (not wall time, so a "
                               "loaded machine changes nothing); a plan stopped by it depends "
                               "on the machine's speed", unit="s", minimum=0.001, maximum=600)
    simplify_time: float = param(1.0, "cap on OMPL's path simplification, which stops when it "
                                 "converges (within tens of ms on the built-in maps); CPU time, "
                                 "like `time_budget`", unit="s", minimum=0, maximum=60)
    cost_threshold: float = param(1.02, "stop early once the path is at most this factor "
                                  "longer than the straight line", minimum=1, maximum=100)
    seed: int = param(1, "seed of OMPL's random number generator; the same seed gives the same path",
                      minimum=0, maximum=MAX_SEED)


@hookimpl
def eflux_register_path_planners() -> list[Registration]:
    return [Registration("ompl", plan_path, "OMPL sampling-based planner on the r+δ free space")]


@hookimpl
def eflux_plugin_settings() -> dict[str, type]:
    return {"ompl": OmplSettings}


def plan_path(query: PathQuery, ctx: StageContext) -> CentroidPath:
    params: OmplSettings = ctx.settings
    spacing = ctx.params.path
    free = free_region(query)
    _check_endpoint("start", query.start, free, query)
    _check_endpoint("goal", query.goal, free, query)
    component = _same_component(free, query)
    started = time.perf_counter()
    raw = _solve(query, free, params, params.planner, params.time_budget)
    if raw is None and params.planner != "rrtconnect":
        log.info("%s found no exact path; retrying with RRTConnect", params.planner)
        raw = _solve(query, free, params, "rrtconnect", max(params.time_budget, FALLBACK_BUDGET))
    grown = params
    for _ in range(GROWTHS):  # a way exists (the narrowest passage fits a robot): search longer
        if raw is not None or not _way_exists(query):
            break
        grown = attrs.evolve(grown, iterations=GROWTH * grown.iterations,
                             time_budget=GROWTH * grown.time_budget)
        log.info("no path in budget though a way exists: %d iterations, %.1f s",
                 grown.iterations, grown.time_budget)
        raw = _solve(query, free, grown, "rrtconnect", grown.time_budget)
    if raw is None:
        spent = time.perf_counter() - started
        _raise_if_only_out_of_budget(query, grown, spent)
        raise NoPathFound(_no_path_message(query, component,
                                           f"the planners found none in {spent:.2f} s"))
    points = resample(raw, spacing.turn_spacing, spacing.straight_spacing)
    return CentroidPath.from_points(points, raw=raw.tolist(), planner=f"ompl:{params.planner}",
                                    solve_time=time.perf_counter() - started,
                                    clearance=query.clearance)


def free_region(query: PathQuery):
    """Where a centre of clearance `query.clearance` may be, as a prepared shapely geometry."""
    from shapely import prepare
    from shapely.geometry import Polygon

    from eflux_core.numerics.geometry import grown_union

    c = _checked_clearance(query)
    region = Polygon(query.workspace.array).buffer(-c, quad_segs=QUAD_SEGMENTS, join_style="mitre")
    if query.obstacles:
        blocked = grown_union(query.obstacles, c, quad_segs=QUAD_SEGMENTS)
        region = region.difference(blocked)
    prepare(region)
    return region


def _checked_clearance(query: PathQuery) -> float:
    return query.clearance * INFLATION + CHECK_MARGIN


def _check_endpoint(which: str, point, free, query: PathQuery) -> None:
    from shapely import contains_xy

    if contains_xy(free, *point):
        return
    from eflux_core.numerics.geometry import World

    world = World(query.workspace, query.obstacles)
    clearance, owner = world.clearance(np.array([point]))
    what = world.owner_id(int(owner[0]))
    near = "the boundary" if what == "boundary" else f"obstacle {what!r}"
    raise NoPathFound(
        f"no path: the {which} ({point[0]:g}, {point[1]:g}) of the team centroid is "
        f"{clearance[0]:.3f} m from {near}, but a single robot there needs a clearance of "
        f"r+δ = {query.clearance:.3f} m (checked as {_checked_clearance(query):.3f} m, on "
        f"polygons of {QUAD_SEGMENTS} segments a quarter circle). Move the {which} into open "
        f"space.")


def _same_component(free, query: PathQuery):
    """The connected piece of free space holding the start; NoPathFound if the goal is
    in another one (then no planner could succeed)."""
    from shapely.geometry import Point

    pieces = list(getattr(free, "geoms", [free]))
    start, goal = Point(query.start), Point(query.goal)
    for piece in pieces:
        if piece.covers(start):
            if not piece.covers(goal):
                raise NoPathFound(_no_path_message(
                    query, piece, "the start and the goal lie in separate parts of the free "
                    "space"))
            return piece
    return None


def _way_exists(query: PathQuery) -> bool:
    """Whether the narrowest passage between start and goal lets one robot through."""
    from eflux_core.numerics.geometry import World
    from eflux_core.numerics.passage import narrowest_passage

    passage = narrowest_passage(World(query.workspace, query.obstacles), query.start, query.goal)
    return passage is not None and passage.width >= 2 * query.clearance


def _raise_if_only_out_of_budget(query: PathQuery, params: OmplSettings, spent: float) -> None:
    """When a route wide enough for one robot exists, the planners ran out of budget (a
    long maze of a map): say so, and how to give them more."""
    from eflux_core.numerics.geometry import World
    from eflux_core.numerics.passage import narrowest_passage

    passage = narrowest_passage(World(query.workspace, query.obstacles), query.start, query.goal)
    if passage is None or passage.width < 2 * query.clearance:
        return
    raise NoPathFound(
        f"no path found: the planners stopped after {params.iterations} iterations or "
        f"{spent:.2f} s, though a route exists whose narrowest passage ({passage.width:.2f} m "
        f"near ({passage.point[0]:.2f}, {passage.point[1]:.2f})) is wider than one robot "
        f"needs (2(r+δ) = {2 * query.clearance:.2f} m). Give them more: [plugins.ompl] "
        f"iterations = {4 * params.iterations} and time_budget = {max(4 * params.time_budget, 5.0):g} "
        f"in the scenario (or --option ompl.iterations=...), or another --seed.")


def _no_path_message(query: PathQuery, component, why: str) -> str:
    (sx, sy), (gx, gy) = query.start, query.goal
    return (f"no path: a single robot of radius r with margin δ (clearance r+δ = "
            f"{query.clearance:.3f} m) cannot get from the start ({sx:g}, {sy:g}) to the goal "
            f"({gx:g}, {gy:g}): {why}. Every passage between them is narrower than "
            f"2(r+δ) = {2 * query.clearance:.3f} m; widen one, or use smaller robots or margins.")


def _solve(query: PathQuery, free, params: OmplSettings, planner_name: str,
           budget: float) -> np.ndarray | None:
    """Plan and simplify with OMPL; the simplified vertices, or None without an exact path."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou
    from shapely import contains_xy

    ou.setLogLevel(ou.LOG_DEBUG if log.isEnabledFor(logging.DEBUG) else
                   ou.LOG_INFO if log.isEnabledFor(logging.INFO) else ou.LOG_NONE)
    _reseed(ou, params.seed)
    x0, y0, x1, y1 = query.workspace.bounds
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x0)
    bounds.setHigh(0, x1)
    bounds.setLow(1, y0)
    bounds.setHigh(1, y1)
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(lambda s: bool(contains_xy(free, s[0], s[1])))
    info = setup.getSpaceInformation()
    extent = max(x1 - x0, y1 - y0)
    info.setStateValidityCheckingResolution(max(query.clearance / 8, 0.005) / extent)
    start, goal = space.allocState(), space.allocState()
    start[0], start[1] = query.start
    goal[0], goal[1] = query.goal
    setup.setStartAndGoalStates(start, goal, 1e-6)
    objective = ob.PathLengthOptimizationObjective(info)
    straight = math.dist(query.start, query.goal)
    objective.setCostThreshold(ob.Cost(straight * params.cost_threshold))
    setup.setOptimizationObjective(objective)
    planner = getattr(og, PLANNERS[planner_name])(info)
    setup.setPlanner(planner)
    deadline = _cpu_budget(ob, budget)
    # a signal ends the search at once (OMPL polls this), then stops the run on return
    stopped = ob.PlannerTerminationCondition(lambda: interrupts.requested() is not None)
    deadline = ob.plannerOrTerminationCondition(stopped, deadline)
    with interrupts.native():
        if hasattr(planner, "numIterations"):
            limit = int(params.iterations)
            iterations = planner.numIterations
            enough = ob.PlannerTerminationCondition(lambda: iterations() >= limit)
            setup.solve(ob.plannerOrTerminationCondition(enough, deadline))
            del enough, iterations
            if planner.numIterations() < limit and not setup.haveExactSolutionPath():
                log.warning("the path planner hit its time cap (%.2f s) before %d iterations; "
                            "γ now depends on this machine's speed", budget, limit)
        else:
            setup.solve(deadline)
    points = None
    if setup.haveExactSolutionPath():
        if params.simplify_time > 0:
            with interrupts.native():
                setup.simplifySolution(ob.plannerOrTerminationCondition(
                    stopped, _cpu_budget(ob, params.simplify_time)))
        path = setup.getSolutionPath()
        points = np.array([(s[0], s[1]) for s in path.getStates()], dtype=float)
        del path
    del setup, planner, objective, info, space, bounds, start, goal, stopped, deadline
    return points


def _cpu_budget(ob, seconds: float):
    """A termination condition on this thread's CPU time: other processes' load does not
    shorten the search (OMPL evaluates it on the planning thread)."""
    limit = time.thread_time() + seconds
    return ob.PlannerTerminationCondition(lambda: time.thread_time() >= limit)


def _reseed(ou, seed: int) -> None:
    """Every query starts OMPL's seed generator afresh from the plan's seed (not 0), so a
    path depends on its query and seed alone, not on what was planned before in the
    process (a replan, another test). OMPL complains that sampling already started; the
    reseed takes effect all the same (for every RNG made after it), so the complaint is
    silenced."""
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) + 1)
    finally:
        ou.setLogLevel(level)


def resample(vertices: np.ndarray, turn_spacing: float, straight_spacing: float) -> np.ndarray:
    """Samples along the polyline: spaced `turn_spacing` at sharp turns, growing to
    `straight_spacing` away from them (the paper's adaptive densification at turns).
    Every vertex is kept."""
    v = _drop_duplicates(np.asarray(vertices, dtype=float))
    if len(v) < 2:
        return v
    seg = np.diff(v, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading))))          # at interior vertices
    sharpness = np.concatenate([[0.0], np.clip(turn / (math.pi / 2), 0.0, 1.0), [0.0]])
    window = 2.0 * straight_spacing

    def spacing(dist_to_vertex: float, sharp: float) -> float:
        fade = max(0.0, 1.0 - dist_to_vertex / window)
        return straight_spacing - (straight_spacing - turn_spacing) * sharp * fade

    out = [v[0]]
    for k in range(len(seg)):
        s, length = 0.0, lengths[k]
        while True:
            s += max(min(spacing(s, sharpness[k]), spacing(length - s, sharpness[k + 1])),
                     turn_spacing)
            if s >= length - 0.5 * turn_spacing:
                break
            out.append(v[k] + seg[k] * (s / length))
        out.append(v[k + 1])
    return np.array(out)


def _drop_duplicates(v: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.linalg.norm(np.diff(v, axis=0), axis=1) > 1e-9])
    return v[keep]
