"""The stream schedule (`eflux_core.numerics.streams.schedule`) on paths made by hand: a
robot whose way to its goal passes one that has already arrived, closer than the
separation the schedule prefers but no closer than the least it allows, must still get
there (it waited for ever, and the stream's end was drawn as a straight dash to the goal
through the others)."""

from __future__ import annotations

import numpy as np

from eflux_core.numerics.streams import RobotPath, schedule


def straight(a, b, spacing: float = 0.05) -> RobotPath:
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    u = np.linspace(0.0, length, int(np.ceil(length / spacing)) + 1)
    return RobotPath(u=u, points=a + (u / length)[:, None] * (b - a))


def closest_pair(positions: np.ndarray) -> float:
    d = np.linalg.norm(positions[:, 0] - positions[:, 1], axis=1)
    swept = np.linalg.norm(0.5 * (positions[1:, 0] + positions[:-1, 0])
                           - 0.5 * (positions[1:, 1] + positions[:-1, 1]), axis=1)
    return float(min(d.min(), swept.min()))


def test_a_robot_passes_an_arrived_one_at_the_lesser_gap_and_arrives():
    first = straight((-3.0, 0.0), (0.0, 0.0))
    # ends 0.52 m from the first's goal: inside the preferred 0.55 m, outside the least 0.5 m
    second = straight((-3.0, 2.0), (0.0, 0.52))
    plan = schedule([first, second], [0, 1], step=0.2, separation=0.55, least=0.5)
    assert plan.arrived.all()
    np.testing.assert_allclose(plan.positions[-1], [[0.0, 0.0], [0.0, 0.52]], atol=1e-9)
    assert closest_pair(plan.positions) >= 0.5 - 1e-9


def test_a_robot_still_waits_while_the_one_ahead_is_on_its_way():
    # the same lane: the second must keep the preferred gap behind the first, not the least
    first = straight((0.0, 0.0), (6.0, 0.0))
    second = straight((-0.6, 0.0), (5.4, 0.0))
    plan = schedule([first, second], [0, 1], step=0.2, separation=0.55, least=0.5)
    assert plan.arrived.all()
    assert closest_pair(plan.positions) >= 0.55 - 1e-9


def test_a_robot_whose_way_passes_just_inside_the_lesser_gap_moves_on_and_arrives():
    """maze-32-4: one robot's way to its slot passed 0.487 m from a neighbour already in
    its own, 1.3 cm inside the least gap. It waited there for good, and four others
    behind it. Past its patience it now passes a few centimetres short (the refiner
    mends that), never closer than least - SHORTFALL."""
    from eflux_core.numerics.streams import SHORTFALL

    first = straight((-3.0, 0.0), (0.0, 0.0))
    second = straight((-6.0, 0.487), (2.0, 0.487))
    plan = schedule([first, second], [0, 1], step=0.2, separation=0.55, least=0.5)
    assert plan.arrived.all()
    assert 0.5 - SHORTFALL <= closest_pair(plan.positions) < 0.5
