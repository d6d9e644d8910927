"""Time parameterization plugin `synchronized`: station times for the admissible plan at
the cruise pace (the default until issue 16; the baselines still move at this pace; the
default is now `time-optimal`, plugins/time_optimal_timing.py).

All robots reach each station together. A segment takes at least as long as its
longest robot move at the cruise speed (Θ.limits.cruise_fraction of v_max) and its
sharpest turn at the cruise turn rate; the team's progress speed then starts and ends
at rest and changes by at most a_max between stations (a forward and a backward pass
over the stations, as for a trapezoidal profile). Where the formation changes shape a robot
other than the lead may speed up faster than the lead does: the segments around such a
station are stretched until every robot stays within a_max.
"""

from __future__ import annotations

import numpy as np

from eflux_core.kernel.contracts import Registration, StageContext, TimingRequest
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.plan import TimedPlan, WaypointPlan
from eflux_core.numerics.dynamics import station_accelerations, turn_angles

MIN_SEGMENT_TIME = 0.05  # s, so station times always increase
STRETCH_ROUNDS = 50  # local stretches of segments before the whole plan is slowed down


@hookimpl
def eflux_register_time_parameterizers() -> list[Registration]:
    return [Registration("synchronized", parameterize,
                         "synchronized stations at the cruise pace (Θ.limits.cruise_fraction of "
                         "v_max and ω_max), segment by segment: the baselines' pace")]


def parameterize(request: TimingRequest, ctx: StageContext) -> TimedPlan:
    plan = request.plan
    limits = ctx.params.limits
    times = within_acceleration(plan.array, station_times(
        plan.array, limits.v_max * limits.cruise_fraction,
        limits.omega_max * limits.cruise_fraction, limits.a_max), limits.a_max)
    step = np.diff(plan.array, axis=0)
    dt = np.diff(times)
    speed = np.linalg.norm(step, axis=-1) / dt[:, None]
    turn = turn_angles(plan.array)
    turn_rate = turn / dt[:, None] if len(dt) else np.zeros((0, plan.array.shape[1]))
    timed = WaypointPlan.from_array(plan.robots, plan.array, [s.groups for s in plan.stations],
                                    times=times.round(6), attempt=plan.attempt, note=plan.note)
    return TimedPlan(plan=timed, duration=round(float(times[-1]), 6),
                     peak_speed=round(float(speed.max(initial=0.0)), 6),
                     peak_turn_rate=round(float(turn_rate.max(initial=0.0)), 6))


def station_times(x: np.ndarray, v: float, omega: float, a: float) -> np.ndarray:
    """Times (S,) of synchronized stations x (S, N, 2)."""
    if len(x) < 2:
        return np.zeros(len(x))
    length = np.linalg.norm(np.diff(x, axis=0), axis=-1)          # (S-1, N)
    lead = length.max(axis=1)                                      # the longest move
    least = np.maximum(np.maximum(lead / v, turn_angles(x).max(axis=1) / omega), MIN_SEGMENT_TIME)
    cap = lead / least                                             # fastest progress per segment
    speed = np.zeros(len(x))
    speed[1:-1] = np.minimum(cap[:-1], cap[1:])
    for k in range(len(x) - 1):                                    # accelerate from rest
        speed[k + 1] = min(speed[k + 1], np.sqrt(speed[k] ** 2 + 2 * a * lead[k]))
    for k in range(len(x) - 2, -1, -1):                            # brake to rest
        speed[k] = min(speed[k], np.sqrt(speed[k + 1] ** 2 + 2 * a * lead[k]))
    mean = 0.5 * (speed[:-1] + speed[1:])
    dt = np.where(mean > 1e-9, lead / np.maximum(mean, 1e-9), least)
    dt = np.maximum(np.minimum(dt, rest_to_rest(lead, cap, a)), least)
    return np.concatenate([[0.0], np.cumsum(dt)])


def within_acceleration(x: np.ndarray, times: np.ndarray, a: float) -> np.ndarray:
    """`times` with the two segments around every station where some robot accelerates
    faster than `a` stretched (a stretch by f divides that acceleration by f²), until no
    robot does; slower everywhere at once as a last resort."""
    if len(x) < 2:
        return times
    for _ in range(STRETCH_ROUNDS):
        peak = station_accelerations(x, times).max(axis=1)            # (S,)
        over = np.flatnonzero(peak > a)
        if not len(over):
            return times
        dt = np.diff(times)
        stretch = np.ones(len(dt))
        factor = np.sqrt(peak[over] / a) * 1.0001
        before, after = over - 1, over
        np.maximum.at(stretch, before[before >= 0], factor[before >= 0])
        np.maximum.at(stretch, after[after < len(dt)], factor[after < len(dt)])
        times = np.concatenate([[0.0], np.cumsum(dt * stretch)])
    peak = float(station_accelerations(x, times).max())
    return times * max(np.sqrt(peak / a) * 1.0001, 1.0)


def rest_to_rest(length: np.ndarray, cap: np.ndarray, a: float) -> np.ndarray:
    """Time of each segment started and ended at rest: accelerate at a to a peak (at most
    `cap`), cruise, brake. No segment needs longer: a long move between two slow stations
    (a short replanned plan whose next segment turns sharply) would otherwise creep at
    their mean speed."""
    peak = np.minimum(cap, np.sqrt(a * length))
    cruise = np.maximum(length - peak ** 2 / a, 0.0) / np.maximum(peak, 1e-9)
    return np.where(peak > 1e-9, 2 * peak / a + cruise, 0.0)
