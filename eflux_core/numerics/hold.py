"""The team's hold: how long each survivor's reference takes to slow to rest along its plan.

When the team must stop (a robot failed, the world fell silent, the coordinator holds)
the survivors come to rest together along their current plan: one team progress, slowed
to zero over the time the robot with the least braking room needs (the fastest one,
`team_braking_time`), so every pair keeps the separation the validator checked between
stations. The failed robots are moving obstacles predicted from their last state
(`failed_track`: braking straight on at a_max, or stopped dead). A survivor whose common
stop would bring it within the separation of a failed robot's track brakes as hard as it
can instead (at a_max along its path, `reference.stopped_at_limit`), and so does, in
turn, any survivor that would then close in on it (`plan_hold`). Each robot is predicted
as following its slowed reference no harder than a_max (`followed`): where the plan
speeds up, the slowed plan time asks for more at the end. Used by the in-process failures
and by the tracker processes alike. A survivor that would touch a robot stopped dead
brakes turning aside (`escape`; in process, where that failure model is simulated).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from attrs import frozen

from eflux_core.numerics.reference import Reference, braked, braking_time, stopped_at_limit

#: how a failed robot moves once nothing commands it
FAILURE_MODELS = ("brake", "dead")
STEP = 0.05  # s between the samples the hold is checked at
SLACK = 0.01  # m a pair may come closer under the hold than under the common stop


def team_braking_time(speeds: Mapping[str, float], a_max: float) -> float:
    """The common stop: as long as the fastest robot needs at a_max."""
    return max((braking_time(float(v), a_max) for v in speeds.values()), default=0.0)


def failed_track(pose, speed: float, a_max: float, times: np.ndarray,
                 model: str = "brake") -> np.ndarray:
    """Where a failed robot is at `times` (from its failure on): braking straight on at
    a_max from `speed` ("brake"), or standing where it failed ("dead")."""
    v = abs(float(speed)) if model == "brake" else 0.0
    tau = np.minimum(np.maximum(times, 0.0), v / a_max)
    run = v * tau - 0.5 * a_max * tau ** 2
    heading = math.copysign(1.0, float(speed) or 1.0) * np.array([math.cos(pose[2]),
                                                                   math.sin(pose[2])])
    return np.asarray(pose[:2], dtype=float) + run[:, None] * heading


@frozen
class Hold:
    """Each survivor's braking time, and those that brake as hard as they can along their
    path (`reference.stopped_at_limit`) rather than on the team's common stop."""

    durations: dict[str, float]
    hard: frozenset[str]


def hold_times(references: Mapping[str, Reference], at: float, speeds: Mapping[str, float],
               failed: Sequence[tuple[Sequence[float], float]], a_max: float, gap: float,
               model: str = "brake", common: float | None = None) -> dict[str, float]:
    """Each survivor's braking time (`plan_hold`)."""
    return plan_hold(references, at, speeds, failed, a_max, gap, model, common).durations


def plan_hold(references: Mapping[str, Reference], at: float, speeds: Mapping[str, float],
              failed: Sequence[tuple[Sequence[float], float]], a_max: float, gap: float,
              model: str = "brake", common: float | None = None) -> Hold:
    """The hold (see the module): the common stop (`common`, or the one `speeds` give)
    for each survivor, or its own, as hard as it can, where the common one would close in
    on a failed robot's track (poses (x, y, θ) and speeds in `failed`) or on a survivor
    that brakes on its own; `gap` is the team's separation. A robot is predicted to
    follow its slowed reference no harder than a_max (`followed`)."""
    robots = list(references)
    common = max(team_braking_time(speeds, a_max), common or 0.0)
    own = {r: braking_time(float(speeds[r]), a_max) for r in robots}
    durations = dict.fromkeys(robots, common)
    longest = max([common, *(abs(float(v)) / a_max for _, v in failed)], default=common)
    t = at + np.arange(0.0, longest + 2 * STEP, STEP)
    tracks = [failed_track(p, v, a_max, t - at, model) for p, v in failed]
    positions = {r: followed(braked(references[r], at, common), at, float(speeds[r]), a_max, t)
                 for r in robots}
    together = _pair_minima(positions, robots)

    hard: set[str] = set()

    def brake_hard(r: str) -> np.ndarray:
        durations[r] = own[r]
        hard.add(r)
        return stopped_at_limit(references[r], at, float(speeds[r]), a_max).position(t)

    for r in robots:
        if any(np.linalg.norm(positions[r] - f, axis=1).min() < gap for f in tracks):
            positions[r] = brake_hard(r)
    for _ in range(len(robots)):
        changed = False
        apart = _pair_minima(positions, robots)
        for (a, b), d in apart.items():
            if d >= min(gap, together[(a, b)]) - SLACK:
                continue
            for r in (a, b):
                if r not in hard:
                    positions[r], changed = brake_hard(r), True
        if not changed:
            break
    return Hold(durations, frozenset(hard))


def held_reference(reference: Reference, at: float, speed: float, a_max: float,
                   duration: float, hard: bool) -> Reference:
    """A survivor's reference for the hold from `at`: as hard as it can along its path
    (`hard`), or its plan time slowed to a stop over `duration` (the common stop)."""
    if hard:
        return stopped_at_limit(reference, at, speed, a_max)
    return braked(reference, at, duration)


def followed(reference: Reference, at: float, speed: float, a_max: float,
             times: np.ndarray) -> np.ndarray:
    """Where a robot that follows `reference` from `speed` on, its speed changing by at
    most a_max, is at `times` (from `at` on): where the slowed plan time brakes harder
    than a_max (the plan speeds up there) the robot runs past the reference's stop."""
    arc = reference.arc
    goal = np.interp(times, reference.times, arc)
    out = np.empty(len(times))
    s, v = float(np.interp(at, reference.times, arc)), abs(float(speed))
    for k in range(len(times)):
        h = float(times[k] - times[k - 1]) if k else 0.0
        if h > 0:
            wanted = max((goal[k] - s) / h, 0.0)
            v = min(max(wanted, v - a_max * h), v + a_max * h)
            s += v * h
        out[k] = s
    return reference.at_arc(out, beyond=True)   # past the stop: straight on


def _pair_minima(positions: Mapping[str, np.ndarray], robots: list[str]) -> dict:
    if len(robots) < 2:
        return {}
    stack = np.stack([positions[r] for r in robots], axis=1)  # (T, N, 2)
    d = np.linalg.norm(stack[:, :, None] - stack[:, None], axis=-1).min(axis=0)
    return {(robots[i], robots[j]): float(d[i, j])
            for i in range(len(robots)) for j in range(i + 1, len(robots))}


#: constant turn rates (fractions of ω_max) an escape tries, braking at a_max meanwhile
ESCAPE_TURNS = np.linspace(-1.0, 1.0, 9)


def _braking_turn(pose, speed: float, turn: float, a_max: float, dt: float) -> np.ndarray:
    """Positions (K, 2) of a unicycle from `pose` at `speed`, braking at a_max to rest
    while it turns at `turn` rad/s, one per control period."""
    steps = int(math.ceil(abs(speed) / (a_max * dt))) + 1
    v = np.maximum(abs(speed) - a_max * dt * np.arange(1, steps + 1), 0.0)
    heading = pose[2] + turn * dt * np.arange(1, steps + 1)
    moves = (v * dt)[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return np.asarray(pose[:2], dtype=float) + np.cumsum(moves, axis=0)


def escape(pose, speed: float, command: tuple[float, float], standing: np.ndarray,
           others: np.ndarray, radius: float, a_max: float, omega_max: float, dt: float,
           clearance=None) -> tuple[float, float] | None:
    """The command (v, ω) for a survivor that would touch a failed robot standing at one
    of `standing` (M, 2) if it braked straight on after `command`: of the constant turns
    ESCAPE_TURNS, braking at a_max, the one that keeps most room from the failed robots,
    the others standing at `others` (K, 2) and obstacles (`clearance(points)`: distances
    to the nearest obstacle or the boundary). None where the command keeps clear, or no
    turn keeps more room: a robot in file behind one that stops dead cannot always stop
    short of it, and can often pass beside it."""
    if len(standing) == 0:
        return None
    v, omega = command
    first = (float(pose[0]) + v * dt * math.cos(pose[2]), float(pose[1]) + v * dt * math.sin(pose[2]),
             float(pose[2]) + omega * dt)

    def room(points: np.ndarray, bodies: np.ndarray) -> float:
        if len(bodies) == 0:
            return math.inf
        return float(np.linalg.norm(points[:, None] - bodies[None], axis=-1).min()) - 2 * radius

    ahead = np.vstack([np.asarray(first[:2])[None], _braking_turn(first, v, 0.0, a_max, dt)])
    if room(ahead, standing) >= 0.0:
        return None

    def margin(points: np.ndarray) -> float:
        walls = math.inf if clearance is None else float(np.min(clearance(points))) - radius
        return min(room(points, standing), room(points, others), walls)

    best, chosen = margin(ahead), None
    for turn in ESCAPE_TURNS * omega_max:
        m = margin(_braking_turn(pose, speed, turn, a_max, dt))
        if m > best + 1e-6:
            best, chosen = m, (max(abs(speed) - a_max * dt, 0.0), float(turn))
    return chosen
