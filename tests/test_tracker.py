"""The `mpc` tracker with real CasADi: it follows straight and curved references, and a
failed, late or impossible solve falls back to braking instead of crashing."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from execution_fixtures import ONE_ROBOT, problem_from, timed_plan_along

from eflux_core.numerics.reference import Reference, robot_references
from eflux_core.numerics.simulator import integrate_unicycles, simulate
from eflux_plugins.mpc_tracker import make_tracker

# Stated tracking accuracy at the reference speed 1.1 m/s (half of v_max): while the
# reference accelerates from rest the robot may lag by up to 6 cm; from 1 s on it stays
# within 3 cm of its reference on a straight line and on a 4 m radius circle.
START_ERROR = 0.06
STEADY_ERROR = 0.03


def tracking_errors(problem, timed):
    episode = simulate(problem, timed, make_tracker)
    reference = robot_references(timed)["r1"]
    error = np.linalg.norm(episode.positions[:, 0] - reference.position(episode.times), axis=1)
    return episode, error


def test_follows_a_straight_reference():
    problem = problem_from(ONE_ROBOT)
    timed = timed_plan_along(problem, [(2.0, 15.0), (28.0, 15.0)])
    episode, error = tracking_errors(problem, timed)
    assert episode.result.outcome == "success"
    assert error.max() < START_ERROR
    assert error[episode.times >= 1.0].max() < STEADY_ERROR
    assert episode.result.metrics["fallbacks"] == 0
    # the robot drives forwards along the line, it does not wander sideways
    assert np.abs(episode.positions[:, 0, 1] - 15.0).max() < 0.01


def test_follows_a_curved_reference():
    problem = problem_from(ONE_ROBOT.replace("[2.0, 15.0]", "[15.0, 11.0]")
                           .replace("[28.0, 15.0]", "[11.0, 15.0]"))
    theta = np.linspace(-np.pi / 2, np.pi, 200)
    circle = np.column_stack([15 + 4 * np.cos(theta), 15 + 4 * np.sin(theta)])
    timed = timed_plan_along(problem, circle)
    episode, error = tracking_errors(problem, timed)
    assert episode.result.outcome == "success"
    assert error.max() < START_ERROR
    assert error[episode.times >= 1.0].max() < STEADY_ERROR
    # it turned three quarters of a circle, counter-clockwise
    assert episode.poses[-1, 0, 2] - episode.poses[0, 0, 2] == pytest.approx(1.5 * np.pi, abs=0.2)


def closed_loop(tracker, reference: Reference, steps: int, dt: float = 0.1, kick=None):
    """Run one tracker against the exact unicycle; `kick(k, state)` may disturb the state."""
    tracker.set_reference(reference.times, reference.positions)
    state = reference.initial_pose()
    commands = []
    for k in range(steps):
        if kick is not None:
            state = kick(k, state)
        command = tracker.step(k * dt, state, np.zeros((0, 2)))
        commands.append(command)
        state = integrate_unicycles(state[None], np.array([[command.v, command.omega]]), dt)[0]
    return commands


def straight_reference(problem) -> Reference:
    return robot_references(timed_plan_along(problem, [(2.0, 15.0), (28.0, 15.0)]))["r1"]


def test_a_solve_that_hits_its_iteration_limit_brakes_when_inexact_results_are_refused():
    """One SQP iteration is enough to follow a reference from a warm start, but not to
    recover from a 3 m jump: those solves fail and the robot brakes at a_max."""
    problem = problem_from(ONE_ROBOT, tracking={"max_iterations": 1, "accept_inexact": False})
    tracker = make_tracker("r1", problem)

    def jump(k, state):
        return state + np.array([0.0, 3.0, 2.0]) if k == 21 else state

    commands = closed_loop(tracker, straight_reference(problem), 30, kick=jump)
    assert all(c.status == "ok" for c in commands[:21])
    cruising = commands[20].v
    assert cruising > 1.0
    failed = commands[21:]
    assert [c.status for c in failed] == ["failed"] * len(failed)
    assert all("Maximum_Iterations" in c.note for c in failed)
    a_dt = problem.params.limits.a_max * 0.1
    speeds = [cruising] + [c.v for c in failed]
    assert np.allclose(np.diff(speeds), -a_dt)
    assert all(c.omega == 0.0 for c in failed)
    assert tracker.fallbacks == len(failed)


def test_an_inexact_solve_is_used_and_the_robot_recovers_from_a_large_error():
    """With the default, a solve that stops at its iteration limit still gives a feasible,
    improved control sequence: a robot knocked 3 m sideways and turned 2 rad drives back
    to its reference without braking."""
    problem = problem_from(ONE_ROBOT, tracking={"max_iterations": 3})
    tracker = make_tracker("r1", problem)
    reference = straight_reference(problem)
    states = []

    def jump(k, state):
        states.append(state)
        return state + np.array([-1.0, 3.0, 2.0]) if k == 21 else state

    commands = closed_loop(tracker, reference, 120, kick=jump)
    assert all(c.status == "ok" for c in commands)
    assert any(c.note == "Maximum_Iterations_Exceeded" for c in commands[21:])
    final = states[-1][:2]
    assert np.linalg.norm(final - reference.position(119 * 0.1)) < STEADY_ERROR


def test_a_non_finite_state_brakes_without_calling_the_solver():
    problem = problem_from(ONE_ROBOT)
    tracker = make_tracker("r1", problem)
    reference = straight_reference(problem)
    closed_loop(tracker, reference, 15)
    command = tracker.step(1.5, np.array([np.nan, 15.0, 0.0]), np.zeros((0, 2)))
    assert command.status == "failed" and command.note == "non-finite state"
    assert command.omega == 0.0 and 0.0 <= command.v < 1.1
    # and it recovers at the next sane state
    state = np.array([*reference.position(1.6), 0.0])
    assert tracker.step(1.6, state, np.zeros((0, 2))).status == "ok"


def test_a_late_solve_brakes_in_real_time_only():
    problem = problem_from(ONE_ROBOT, tracking={"late_after": 1e-9})
    tracker = make_tracker("r1", problem, real_time=True)
    commands = closed_loop(tracker, straight_reference(problem), 5)
    assert [c.status for c in commands] == ["late"] * 5
    assert all(c.v == 0.0 and c.omega == 0.0 for c in commands)  # braking from rest
    assert all(c.solve_time > 0 for c in commands)
    # lock-step (the simulator's default): the wall clock does not decide the command
    commands = closed_loop(make_tracker("r1", problem), straight_reference(problem), 5)
    assert [c.status for c in commands] == ["ok"] * 5


def test_commands_respect_the_limits_far_from_the_reference():
    problem = problem_from(ONE_ROBOT)
    tracker = make_tracker("r1", problem)
    limits = problem.params.limits

    def far(k, state):
        return np.array([state[0], state[1] - 6.0, state[2] + 2.5]) if k == 0 else state

    commands = closed_loop(tracker, straight_reference(problem), 40, kick=far)
    v = np.array([c.v for c in commands])
    omega = np.array([c.omega for c in commands])
    assert np.abs(v).max() <= limits.v_max + 1e-6
    assert np.abs(omega).max() <= limits.omega_max + 1e-6
    assert np.abs(np.diff(np.concatenate([[0.0], v]))).max() <= limits.a_max * 0.1 + 1e-6
    assert np.abs(omega).max() > 1.0  # it had to turn hard


def test_importing_the_plugin_does_not_import_casadi():
    code = "import sys, eflux_plugins.mpc_tracker; print('casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_reference_headings_follow_the_motion_and_turn_during_waits():
    ref = Reference.from_stations([0, 1, 2, 3, 3, 4, 5], [(0, 0), (0, 0), (1, 0), (1, 0), (1, 0),
                                                          (1, 1), (1, 1)])
    assert ref.heading(0.5) == pytest.approx(0.0)   # before the first motion: its heading
    assert ref.heading(2.5) == pytest.approx(np.pi / 2)  # a wait faces the next motion
    assert ref.heading(4.5) == pytest.approx(np.pi / 2)  # after the last: kept
    assert ref.heading(3.5) == pytest.approx(np.pi / 2)
    assert ref.speed(np.array([0.5, 1.5, 2.5, 3.5, 4.5, 9.0])) == pytest.approx([0, 1, 0, 1, 0, 0])
    assert ref.position(10.0) == pytest.approx([1.0, 1.0])
