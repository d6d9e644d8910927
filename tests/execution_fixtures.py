"""Hand-made synchronized plans for the execution tests: a centroid polyline, the nominal
formation carried along it (turned with the path), and station times from a trapezoidal
speed profile. Built from the plan classes directly, so the tracker and simulator can be
tested without the planning stages."""

from __future__ import annotations

import math

import numpy as np
from conftest import scenario_text

from eflux_core.inputs import scenario
from eflux_core.model.plan import TimedPlan, WaypointPlan


def problem_from(text: str, **overrides):
    """A Problem from scenario text, with Θ overrides given as section={field: value}."""
    problem = scenario.loads(text)
    params = problem.params
    for section, values in overrides.items():
        params = params.override(section, **values)
    return problem.with_params(params)


def trapezoid_times(s: np.ndarray, speed: float, accel: float) -> np.ndarray:
    """Times at arc lengths s (increasing, from 0) for a rest-to-rest trapezoidal profile."""
    length = float(s[-1])
    ramp = min(speed / accel, math.sqrt(length / accel))
    top = accel * ramp
    ramp_s = 0.5 * accel * ramp ** 2
    cruise = max(length - 2 * ramp_s, 0.0) / top
    t = np.where(s < ramp_s, np.sqrt(2 * s / accel),
                 np.where(s <= length - ramp_s, ramp + (s - ramp_s) / top,
                          2 * ramp + cruise - np.sqrt(2 * np.maximum(length - s, 0.0) / accel)))
    return np.maximum.accumulate(t)


def timed_plan_along(problem, points, *, speed: float = 1.1, accel: float = 1.0,
                     spacing: float = 0.2, heading: float | None = None) -> TimedPlan:
    """The nominal formation carried along the centroid polyline `points`, facing along
    it (or with a fixed `heading`)."""
    formation = problem.team.formation
    xy = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, arc[-1], max(int(math.ceil(arc[-1] / spacing)), 1) + 1)
    centres = np.column_stack([np.interp(s, arc, xy[:, 0]), np.interp(s, arc, xy[:, 1])])
    k = np.clip(np.searchsorted(arc, s, side="right") - 1, 0, len(seg) - 1)
    d = xy[k + 1] - xy[k]
    headings = np.arctan2(d[:, 1], d[:, 0]) if heading is None else np.full(len(s), heading)
    positions = np.stack([formation.placed(c, h) for c, h in zip(centres, headings)])
    times = trapezoid_times(s, speed, accel)
    plan = WaypointPlan.from_array(formation.robot_ids, positions,
                                   [[formation.robot_ids]] * len(s), times=times)
    return TimedPlan(plan=plan, duration=float(times[-1]), peak_speed=speed, peak_turn_rate=0.0)


def timed_plan_of(problem, robot_paths: dict, times) -> TimedPlan:
    """A plan from explicit per-robot station positions (S, 2) at shared times (S,)."""
    robots = problem.team.robot_ids
    positions = np.stack([np.asarray(robot_paths[r], dtype=float) for r in robots], axis=1)
    plan = WaypointPlan.from_array(robots, positions, [[robots]] * len(times), times=times)
    return TimedPlan(plan=plan, duration=float(times[-1]), peak_speed=0.0, peak_turn_rate=0.0)


ONE_ROBOT = scenario_text("one-robot")

TWO_ROBOTS = scenario_text("two-robots")

WALL = scenario_text("wall-ahead")

SQUARE_OPEN = scenario_text("square-open")
