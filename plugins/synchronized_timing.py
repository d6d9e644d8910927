"""Time parameterization plugin `synchronized`: station times for the admissible plan at
the cruise pace (the default until issue 16; the baselines still move at this pace; the
default is now `time-optimal`, plugins/time_optimal_timing.py).

All robots reach each station together. A segment takes at least as long as its
longest robot move at the cruise speed (Θ.limits.cruise_fraction of v_max) and its
sharpest turn at the cruise turn rate; the team's progress speed then starts and ends
at rest and changes by at most a_max between stations (a forward and a backward pass
over the stations, as for a trapezoidal profile).
"""

from __future__ import annotations

import numpy as np

from eflux_core.kernel.contracts import Registration, StageContext, TimingRequest
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.plan import TimedPlan, WaypointPlan

MIN_SEGMENT_TIME = 0.05  # s, so station times always increase


@hookimpl
def eflux_register_time_parameterizers() -> list[Registration]:
    return [Registration("synchronized", parameterize,
                         "synchronized stations at the cruise pace (Θ.limits.cruise_fraction of "
                         "v_max and ω_max), segment by segment: the baselines' pace")]


def parameterize(request: TimingRequest, ctx: StageContext) -> TimedPlan:
    plan = request.plan
    limits = ctx.params.limits
    times = station_times(plan.array, limits.v_max * limits.cruise_fraction,
                          limits.omega_max * limits.cruise_fraction, limits.a_max)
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


def turn_angles(x: np.ndarray) -> np.ndarray:
    """(S-1, N): how much each robot turns at the start of each segment (0 for the first)."""
    step = np.diff(x, axis=0)
    moving = np.linalg.norm(step, axis=-1) > 1e-6
    heading = np.arctan2(step[..., 1], step[..., 0])
    turn = np.zeros(step.shape[:2])
    if len(step) > 1:
        change = np.abs(np.angle(np.exp(1j * np.diff(heading, axis=0))))
        turn[1:] = np.where(moving[1:] & moving[:-1], change, 0.0)
    return turn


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


def rest_to_rest(length: np.ndarray, cap: np.ndarray, a: float) -> np.ndarray:
    """Time of each segment started and ended at rest: accelerate at a to a peak (at most
    `cap`), cruise, brake. No segment needs longer: a long move between two slow stations
    (a short replanned plan whose next segment turns sharply) would otherwise creep at
    their mean speed."""
    peak = np.minimum(cap, np.sqrt(a * length))
    cruise = np.maximum(length - peak ** 2 / a, 0.0) / np.maximum(peak, 1e-9)
    return np.where(peak > 1e-9, 2 * peak / a + cruise, 0.0)
