"""The team's hold (`eflux_core.numerics.hold`): survivors stop together along the plan,
those that would close in on a failed robot's track brake as hard as they can."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eflux_core.numerics.hold import (
    failed_track,
    followed,
    hold_times,
    plan_hold,
    team_braking_time,
)
from eflux_core.numerics.reference import (
    Reference,
    braked,
    braking_time,
    held_speed,
    stopped_at_limit,
)

A_MAX, GAP = 1.0, 0.5


def straight(y: float, x0: float, speed: float) -> Reference:
    times = np.linspace(0.0, 10.0, 101)
    return Reference(times, np.column_stack([x0 + speed * times, np.full_like(times, y)]))


def test_a_file_behind_a_braking_robot_brakes_hard_and_the_row_beside_keeps_the_common_stop():
    # r1 fails at x = 5 going 1.5 m/s; r2 follows 0.7 m behind it in its file; r3 and r4
    # go side by side 2 m to its left, r4 the fastest of the team
    refs = {"r2": straight(0.0, -0.52, 1.5), "r3": straight(2.0, 0.0, 1.0),
            "r4": straight(2.6, 0.0, 1.8)}
    speeds = {"r2": 1.5, "r3": 1.0, "r4": 1.8}
    pose = (5.0, 0.0, 0.0)
    times = hold_times(refs, 3.333, speeds, [(pose, 1.5)], A_MAX, GAP)
    common = team_braking_time(speeds, A_MAX)
    assert common == pytest.approx(braking_time(1.8, A_MAX))
    assert times["r2"] == pytest.approx(braking_time(1.5, A_MAX))
    assert times["r2"] < common
    assert times["r3"] == times["r4"] == common
    # r2 keeps its distance to r1 braking straight on
    t = np.arange(0.0, 3.0, 0.05)
    gap = np.linalg.norm(braked(refs["r2"], 3.333, times["r2"]).position(3.333 + t)
                         - failed_track(pose, 1.5, A_MAX, t), axis=1).min()
    assert gap >= GAP


def test_a_robot_dead_in_the_way_is_a_standing_track():
    track = failed_track((1.0, 2.0, 0.3), 1.2, A_MAX, np.array([0.0, 1.0, 5.0]), model="dead")
    assert np.allclose(track, [[1.0, 2.0]] * 3)
    braking = failed_track((0.0, 0.0, 0.0), 1.0, A_MAX, np.array([0.0, 1.0, 5.0]))
    assert np.allclose(braking[:, 0], [0.0, 0.5, 0.5])


def accelerating(y: float, x0: float, speed: float, a: float = 1.0) -> Reference:
    times = np.linspace(0.0, 6.0, 121)
    return Reference(times, np.column_stack([x0 + speed * times + 0.5 * a * times ** 2,
                                             np.full_like(times, y)]))


def test_behind_a_failed_robot_while_the_plan_speeds_up_the_stop_is_at_a_max_along_the_path():
    """The plan speeds both robots of a file up at a_max when the leader fails: the team's
    slowed plan time would ask the follower to brake harder than a_max at the end (it
    would run 0.25 m past that stop and touch the leader); it brakes hard along its path
    instead, and keeps its distance to the leader braking straight on."""
    at, v = 1.0, 1.8
    follower = accelerating(0.0, -0.65, v - at)          # 0.65 m behind, v at `at`
    lead = (float(follower.position(at)[0]) + 0.65, 0.0, 0.0)
    common = braking_time(v, A_MAX)
    slowed = braked(follower, at, common)
    t = at + np.arange(0.0, 3.0, 0.05)
    overshoot = followed(slowed, at, v, A_MAX, t)[-1, 0] - slowed.position(t[-1])[0]
    assert overshoot > 0.1                               # the robot cannot keep to that stop
    hold = plan_hold({"r2": follower}, at, {"r2": v}, [(lead, v)], A_MAX, GAP)
    assert hold.hard == {"r2"}
    stop = stopped_at_limit(follower, at, v, A_MAX)
    run = stop.position(t[-1])[0] - follower.position(at)[0]
    assert run == pytest.approx(v * v / (2 * A_MAX), abs=1e-6)      # at a_max, from v
    apart = np.linalg.norm(stop.position(t) - failed_track(lead, v, A_MAX, t - at), axis=1)
    assert apart.min() >= 0.65 - 1e-6


def test_a_held_speed_follows_the_slowed_reference_as_far_as_a_max_allows():
    assert held_speed(1.85, 1.6, 1.8, A_MAX, 0.1) == pytest.approx(1.7)
    assert held_speed(1.85, 1.75, 1.8, A_MAX, 0.1) == pytest.approx(1.75)
    assert held_speed(1.2, 1.75, 1.8, A_MAX, 0.1) == pytest.approx(1.2)
    assert held_speed(-1.85, 1.6, -1.8, A_MAX, 0.1) == pytest.approx(-1.7)


def _drive(pose, speed, commands, dt):
    """A unicycle under (v, ω) commands, each limited as the simulator limits it."""
    x, y, th = pose
    v, path = speed, []
    for command in commands:
        v = float(np.clip(command[0], v - A_MAX * dt, v + A_MAX * dt))
        th += float(np.clip(command[1], -2.0, 2.0)) * dt
        x, y = x + v * np.cos(th) * dt, y + v * np.sin(th) * dt
        path.append((x, y))
    return np.array(path)


@settings(max_examples=40, deadline=None)
@given(speed=st.floats(0.85, 0.95), offset=st.floats(-0.05, 0.05), wall_side=st.sampled_from([-1, 1]))
def test_behind_a_robot_that_stops_dead_a_survivor_brakes_turning_aside_and_touches_nothing(
        speed, offset, wall_side):
    """In file 0.58 m behind a robot that stops dead (u-turn-12 met it at 0.96 m/s), braking
    straight on touches it; braking while turning away from it, and from a wall 0.6 m to
    one side, does not."""
    from eflux_core.numerics.hold import escape

    dt, radius = 0.1, 0.15
    dead = np.array([[0.58, offset]])
    wall_y = 0.6 * wall_side

    def clearance(points):
        return np.abs(np.asarray(points)[:, 1] - wall_y)

    straight_on = _drive((0.0, 0.0, 0.0), speed, [(0.0, 0.0)] * 30, dt)
    assert np.linalg.norm(straight_on - dead, axis=1).min() < 2 * radius
    pose, v, path = np.array([0.0, 0.0, 0.0]), speed, []
    for _ in range(30):
        command = escape(pose, v, (max(v - A_MAX * dt, 0.0), 0.0), dead, np.empty((0, 2)),
                         radius, A_MAX, 2.0, dt, clearance) or (max(v - A_MAX * dt, 0.0), 0.0)
        step = _drive(pose, v, [command], dt)[-1]
        v = float(np.clip(command[0], v - A_MAX * dt, v + A_MAX * dt))
        pose = np.array([*step, pose[2] + float(np.clip(command[1], -2.0, 2.0)) * dt])
        path.append(step)
    path = np.array(path)
    assert np.linalg.norm(path - dead, axis=1).min() >= 2 * radius
    assert np.abs(path[:, 1] - wall_y).min() >= radius


def test_an_escape_leaves_a_command_alone_that_stops_clear():
    from eflux_core.numerics.hold import escape

    far = np.array([[3.0, 0.0]])
    assert escape((0.0, 0.0, 0.0), 1.0, (0.9, 0.0), far, np.empty((0, 2)), 0.15, A_MAX, 2.0,
                  0.1) is None
