"""Example EFLUX plugin (docs/plugins.md walks through it): a centroid path planner
`straight`, the straight segment from start to goal when a single robot with its margin
clears it; its settings; an event of its own; and an `eflux straight` command."""

from __future__ import annotations

import numpy as np
from attrs import frozen

from eflux_core.kernel.contracts import PathQuery, Registration, StageContext
from eflux_core.kernel.errors import NoPathFound
from eflux_core.kernel.events import EventKind
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.params import param
from eflux_core.model.path import CentroidPath
from eflux_core.numerics.geometry import World


@frozen
class StraightSettings:
    """The straight-line path planner."""

    samples: int = param(20, "points of γ along the segment", minimum=2)
    margin: float = param(0.0, "clearance kept beyond r+δ", unit="m", minimum=0)


@frozen
class SegmentCheck:
    """What the planner found along the segment (its event `straight_check`)."""

    clearance: float = param(0.0, "the segment's smallest clearance to an obstacle or the "
                                  "boundary", unit="m")
    required: float = param(0.0, "the clearance it needs: r+δ plus the margin", unit="m")

    def summary(self) -> str:
        return f"segment clearance {self.clearance:.2f} m (needs {self.required:.2f} m)"


@hookimpl
def eflux_register_path_planners():
    return [Registration("straight", straight_path, "the straight segment, if it is clear")]


@hookimpl
def eflux_plugin_settings():
    return {"straight": StraightSettings}


@hookimpl
def eflux_event_kinds():
    return [EventKind("straight_check", SegmentCheck, "path", title="Straight segment check")]


def straight_path(query: PathQuery, ctx: StageContext) -> CentroidPath:
    check, path = segment(query, ctx.settings)
    ctx.emit("straight_check", check)
    if path is None:
        raise NoPathFound(f"the straight segment passes {check.clearance:.2f} m from an "
                          f"obstacle or the boundary; use the ompl planner")
    return path


def segment(query: PathQuery, settings: StraightSettings):
    """The check of the straight segment, and γ along it (None when it is not clear)."""
    world = World(query.workspace, query.obstacles)
    clearance, _ = world.segment_clearance(np.array([query.start]), np.array([query.goal]))
    check = SegmentCheck(float(clearance[0]), query.clearance + settings.margin)
    if check.clearance < check.required:
        return check, None
    points = np.linspace(query.start, query.goal, settings.samples)
    return check, CentroidPath.from_points(points, planner="straight", clearance=query.clearance)


@hookimpl
def eflux_add_commands(subparsers):
    parser = subparsers.add_parser("straight", help="is the straight start-goal segment clear?")
    parser.add_argument("scenario")
    parser.set_defaults(func=run)


def run(args):
    from eflux_core.inputs import scenario

    problem = scenario.load(args.scenario)
    check, path = segment(PathQuery.for_centroid(problem), StraightSettings())
    if path is None:
        print(f"blocked: {check.summary()}")
        return 1
    print(f"clear: {path.length:.2f} m")
    return 0
