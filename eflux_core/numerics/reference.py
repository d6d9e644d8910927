"""A robot's reference trajectory, sampled from a time-parameterized plan.

The synchronized plan gives every robot a position at every station time; between
stations the reference moves in a straight line, at constant speed or, where the plan
records the team's progress σ(t) (`TimedPlan.progress`), as those samples say (linear in
time between them). The heading of the
reference is the direction of that motion; where a robot waits (a segment of zero
length) it keeps the heading of its last motion, and before its first motion it already
has the heading of that motion.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from attrs import field, frozen

from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Obstacle

#: Segments shorter than this are waits: they have no direction of their own.
STILL = 1e-9


def _as_times(value) -> np.ndarray:
    return np.asarray(value, dtype=float).reshape(-1)


def _as_positions(value) -> np.ndarray:
    return np.asarray(value, dtype=float).reshape(-1, 2)


@frozen(eq=False)
class Reference:
    """Positions (S, 2) at strictly increasing times (S,), piecewise linear in between and
    held constant before the first and after the last time."""

    times: np.ndarray = field(converter=_as_times)
    positions: np.ndarray = field(converter=_as_positions)

    def __attrs_post_init__(self) -> None:
        if len(self.times) != len(self.positions) or len(self.times) == 0:
            raise ValueError(f"a reference needs one position per time, got {len(self.times)} "
                             f"times and {len(self.positions)} positions")
        if len(self.times) > 1 and not np.all(np.diff(self.times) > 0):
            raise ValueError("reference times must be strictly increasing")
        if not (np.isfinite(self.times).all() and np.isfinite(self.positions).all()):
            raise ValueError("a reference must be finite")

    @classmethod
    def from_stations(cls, times, positions) -> Reference:
        """A reference from station times that may repeat (a station reached at the same
        time as the previous one): the later of equal-time stations is kept."""
        t = _as_times(times)
        p = _as_positions(positions)
        keep = np.append(np.diff(t) > 0, True)
        return cls(t[keep], p[keep])

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Heading (S-1,) and speed (S-1,) of every segment; a wait takes the heading of
        the next motion after it, so a robot at rest turns in place towards where it goes
        next (at a cusp the timing rests the team for that turn), and one after the last
        motion keeps its heading."""
        if len(self.times) < 2:
            return np.zeros(1), np.zeros(1)
        d = np.diff(self.positions, axis=0)
        length = np.linalg.norm(d, axis=1)
        speed = length / np.diff(self.times)
        moving = length > STILL
        heading = np.arctan2(d[:, 1], d[:, 0])
        if not moving.any():
            return np.zeros(len(d)), speed
        last = np.maximum.accumulate(np.where(moving, np.arange(len(d)), -1))
        following = np.where(moving, np.arange(len(d)), len(d))
        following = np.minimum.accumulate(following[::-1])[::-1]  # next moving one at or after
        index = np.where(following < len(d), following, last)
        return np.unwrap(heading[moving])[np.searchsorted(np.flatnonzero(moving), index)], speed

    def segment_of(self, t: np.ndarray) -> np.ndarray:
        if len(self.times) < 2:
            return np.zeros(np.shape(t), dtype=int)
        k = np.searchsorted(self.times, t, side="right") - 1
        return np.clip(k, 0, len(self.times) - 2)

    @cached_property
    def arc(self) -> np.ndarray:
        """(S,): the path's length from its start to each of its positions."""
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.positions, axis=0),
                                                              axis=1))])

    def at_arc(self, s, beyond: bool = False) -> np.ndarray:
        """Positions (K, 2) at arc lengths s (K,) along the path; past its end held there,
        or with `beyond` straight on along its last piece."""
        s = np.asarray(s, dtype=float).reshape(-1)
        keep = np.concatenate([[True], np.diff(self.arc) > STILL])
        arc, points = self.arc[keep], self.positions[keep]
        out = np.column_stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])])
        if not beyond or len(points) < 2:
            return out
        last = (points[-1] - points[-2]) / max(float(arc[-1] - arc[-2]), 1e-12)
        return out + np.maximum(s - arc[-1], 0.0)[:, None] * last

    def position(self, t) -> np.ndarray:
        """Positions (..., 2) at times t (...)."""
        t = np.asarray(t, dtype=float)
        x = np.interp(t, self.times, self.positions[:, 0])
        y = np.interp(t, self.times, self.positions[:, 1])
        return np.stack([x, y], axis=-1)

    def heading(self, t) -> np.ndarray:
        heading, _ = self._segments
        return heading[self.segment_of(np.asarray(t, dtype=float))]

    def speed(self, t) -> np.ndarray:
        """Speed of the reference at times t: zero before the start and after the end."""
        t = np.asarray(t, dtype=float)
        _, speed = self._segments
        inside = (t >= self.times[0]) & (t < self.times[-1])
        return np.where(inside, speed[self.segment_of(t)], 0.0)

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (..., 2), headings (...), speeds (...)) at times t."""
        return self.position(t), self.heading(t), self.speed(t)

    @cached_property
    def _segment_table(self) -> np.ndarray:
        heading, speed = self._segments
        return np.column_stack([np.cos(heading), np.sin(heading), speed])

    def table(self, t) -> np.ndarray:
        """Rows (K, 5) of [x, y, cos θ, sin θ, speed] at times t (K,), in one pass (the
        trackers sample their horizon with it at every control step)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        if len(self.times) < 2:
            return np.tile([*self.positions[0], 1.0, 0.0, 0.0], (len(t), 1))
        k = self.segment_of(t)
        start = self.times[k]
        f = np.clip((t - start) / (self.times[k + 1] - start), 0.0, 1.0)[:, None]
        position = self.positions[k] + f * (self.positions[k + 1] - self.positions[k])
        rows = self._segment_table[k]
        inside = (t >= self.times[0]) & (t < self.times[-1])
        return np.column_stack([position, rows[:, :2], np.where(inside, rows[:, 2], 0.0)])

    def initial_pose(self) -> np.ndarray:
        """(x, y, θ) at the start: the first position, facing the first motion."""
        x, y = self.positions[0]
        return np.array([x, y, float(self.heading(self.times[0]))])


#: a held robot's reference slows to rest in this share of the time a_max takes from its
#: speed: its tracker (whose commands are bounded by a_max) then brakes at a_max from the
#: first step, not lagging behind a reference that brakes exactly as hard as a failed
#: robot ahead of it, which brakes straight on at a_max
BRAKING_SHARE = 0.85
MIN_BRAKING = 0.5  # s, the shortest slowing of a reference to rest


def braking_time(speed: float, a_max: float) -> float:
    """Seconds over which a held robot's reference slows to rest from `speed`: each robot
    as hard as a_max allows, never softer. A common time for the whole team (set by its
    fastest robot) would keep the formation while it brakes, but let a slower robot close
    in on a failed one ahead of it that brakes at a_max."""
    return max(BRAKING_SHARE * abs(speed) / a_max, MIN_BRAKING)


def held_speed(v: float, reference_speed: float, last_speed: float, a_max: float,
               dt: float) -> float:
    """A held robot's commanded speed `v`, at most its slowed reference's speed over the
    next step, or, where braking at a_max from `last_speed` cannot get down to that, what
    that braking can: a tracker that weighs the stop against its other costs (an MPC
    warm-started while it accelerated) would brake a step or two late and close in on a
    failed robot ahead of it, which brakes straight on at a_max from the first instant."""
    bound = max(abs(reference_speed), abs(last_speed) - a_max * dt, 0.0)
    return math.copysign(min(abs(v), bound), v)


def braked(reference: Reference, at: float, duration: float, step: float = 0.05) -> Reference:
    """The same path with its progress slowed linearly to a stop over `duration` from time
    `at`, sampled every `step` seconds and at the reference's own times: the reference's
    own time runs at the rate 1 - (t - at) / duration, so it stops where the plan would
    have been duration / 2 later. Robots that all brake this way from the same time keep their synchronized formation on the validated paths."""
    before = reference.times[reference.times < at]
    # every `step`, and exactly when the slowed time passes one of the reference's
    # own times (its corners stay corners: a chord across one could cut into the clearance)
    passed = reference.times[(reference.times >= at) & (reference.times < at + duration / 2)]
    corners = duration * (1.0 - np.sqrt(1.0 - 2.0 * (passed - at) / duration))
    s = np.union1d(np.arange(0.0, duration + step / 2, step), corners)
    s = s[np.concatenate([[True], np.diff(s) > 1e-9])]
    own = at + s - s ** 2 / (2 * duration)
    times = np.concatenate([before, at + s])
    return Reference(times, reference.position(np.concatenate([before, own])))


def stopped_at_limit(reference: Reference, at: float, speed: float, a_max: float,
                     step: float = 0.05) -> Reference:
    """The same path from where the reference is at `at`, slowing from `speed` to rest at
    exactly a_max by arc length: what a robot braking as hard as it can along its path
    does (a slowed plan time, `braked`, brakes harder than a_max where the plan itself
    speeds up, and the robot overshoots its stop). Sampled every `step` seconds and where
    the path has corners."""
    before = reference.times[reference.times < at]
    arc = reference.arc
    start = float(np.interp(at, reference.times, arc))
    v = abs(float(speed))
    stop = v / a_max
    reach = min(v * v / (2.0 * a_max), float(arc[-1]) - start)
    corners = arc[(arc > start) & (arc < start + reach)] - start
    tau = np.union1d(np.arange(0.0, stop + step / 2, step),
                     (v - np.sqrt(np.maximum(v * v - 2.0 * a_max * corners, 0.0))) / a_max)
    tau = tau[np.concatenate([[True], np.diff(tau) > 1e-9])]
    braking = np.minimum(tau, stop)
    moved = reference.at_arc(start + np.minimum(v * braking - 0.5 * a_max * braking ** 2,
                                                reach))
    return Reference(np.concatenate([before, at + tau]),
                     np.concatenate([reference.position(before).reshape(-1, 2), moved]))


def robot_references(timed: TimedPlan) -> dict[str, Reference]:
    """Every robot's reference from the synchronized plan: at the station times, and at
    the samples of the team's progress where the plan has them."""
    times, xy = _sampled(timed)
    return {rid: Reference.from_stations(times, xy[:, i, :])
            for i, rid in enumerate(timed.plan.robots)}


def _sampled(timed: TimedPlan) -> tuple[np.ndarray, np.ndarray]:
    """Times (T,) and every robot's positions (T, N, 2): the stations, and in between the
    points the progress samples put them at (each robot linear in σ between stations)."""
    stations = timed.plan.times
    if stations is None:
        raise ValueError("the plan has no station times; time-parameterize it first")
    xy = timed.plan.array
    if not timed.progress or len(stations) < 2:
        return stations, xy
    table = np.asarray(timed.progress, dtype=float)
    times = np.union1d(table[:, 0], stations)
    sigma = np.interp(times, table[:, 0], table[:, 1])
    sigma[np.searchsorted(times, stations)] = np.arange(len(stations))  # corners stay exact
    k = np.clip(np.floor(sigma).astype(int), 0, len(stations) - 2)
    f = np.clip(sigma - k, 0.0, 1.0)[:, None, None]
    return times, xy[k] + f * (xy[k + 1] - xy[k])


def centroid_reference(timed: TimedPlan) -> Reference:
    """The team centroid's reference: the mean of the robots' station positions."""
    return Reference.from_stations(timed.plan.times, timed.plan.array.mean(axis=1))


def clear_of_braking(reference: Reference, at: float, speed: float, pose, failed_speed: float,
                     a_max: float, gap: float, step: float = 0.05) -> bool:
    """Whether a robot on `reference`, moving at `speed` at time `at` and slowed to a stop
    along it, keeps `gap` from a failed robot braking straight on from `pose` at
    `failed_speed` all the while: slowed as its hold slows it (`braking_time`) and as
    gently as a_max forces, since it may lag that reference (behind the failed robot the
    gentle stop comes closer, ahead of it the hard one). A robot close behind a failed one
    that brakes as hard as it does, in its file, never closes in: where the failed robot
    comes to rest is no obstacle for it (steering round that lane instead pushed it into
    its neighbours)."""
    stop = abs(failed_speed) / a_max
    heading = math.copysign(1.0, failed_speed) * np.array([math.cos(pose[2]), math.sin(pose[2])])
    for duration in (braking_time(speed, a_max), max(abs(speed) / a_max, MIN_BRAKING)):
        slow = braked(reference, at, duration)
        t = np.arange(at, max(float(slow.times[-1]), at + stop) + step, step)
        tau = np.minimum(t - at, stop)
        run = abs(failed_speed) * tau - 0.5 * a_max * tau ** 2
        where = np.asarray(pose[:2], dtype=float) + run[:, None] * heading
        if np.linalg.norm(slow.position(t) - where, axis=1).min() < gap:
            return False
    return True


def braking_lane(pose, speed: float, a_max: float, radius: float, name: str) -> Obstacle:
    """The ground a failed robot covers while it brakes straight on to rest (a disc of
    radius r swept over v²/(2 a_max)), as an obstacle for the others' trackers: a robot
    following close behind a fast one cannot always brake as short as it stops, and
    must steer round it; trackers that predicted it to move on with the team would
    not."""
    heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
    side = np.array([-heading[1], heading[0]]) * radius
    back = np.asarray(pose[:2], dtype=float) - radius * heading
    front = back + (speed * speed / (2.0 * a_max) + 2.0 * radius) * heading
    return Obstacle.from_polygon(name,
                                 [back - side, front - side, front + side, back + side])
