"""A tracker process and the coordinator's intake without processes around them: the real
objects (the `mpc` tracker, real keys, a real Zenoh session on loopback for what they
publish) fed messages directly, and property tests: no sequence of states (none, stale,
out of order, from restarted worlds, nonsense) makes them fail, and no command ever asks
more than the robot's limits from its measured speed."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import free_port, scenario_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eflux_core.inputs import scenario
from eflux_core.kernel.events import EventBus
from eflux_core.model.plan import TimedPlan, WaypointPlan
from eflux_core.numerics.reference import braking_time
from eflux_plugins.mpc_tracker import make_tracker
from eflux_runtime.distributed.inbox import (
    CommandSent,
    ContactReported,
    CoordinatorToken,
    MissionArrived,
    PlanArrived,
    ReferenceArrived,
    StateArrived,
    TokenChanged,
)
from eflux_runtime.distributed.keys import init_team, member_keys
from eflux_runtime.distributed.messages import (
    Keys,
    MissionState,
    PlanMessage,
    RobotCommand,
    RobotState,
    robot_reference,
)
from eflux_runtime.distributed.robot_control import SELF_HOLD, SILENT, RobotControl, within_limits
from eflux_runtime.distributed.signing import Envelope, Security, Signer, Verifier
from eflux_runtime.distributed.tracker import TrackerProcess
from eflux_runtime.distributed.transport import NetworkOptions, open_transport

PROBLEM = scenario.loads(scenario_text("open-room"))
LIMITS = PROBLEM.params.limits
DT = 1.0 / PROBLEM.params.tracking.rate
COORDINATOR = Envelope(sender="coordinator", session="c1", seq=1, signer="team")


def timed_plan(length: float = 1.0, duration: float = 2.0) -> TimedPlan:
    formation = PROBLEM.team.formation
    start = formation.placed((2.5, 4.0), 0.0)
    plan = WaypointPlan.from_array(formation.robot_ids, np.stack([start, start + [length, 0.0]]),
                                   [[formation.robot_ids]] * 2, times=[0.0, duration])
    return TimedPlan(plan=plan, duration=duration, peak_speed=length / duration, peak_turn_rate=0.0)


TIMED = timed_plan()
START = PROBLEM.team.formation.placed((2.5, 4.0), 0.0)


def message(plan_id: int, *, timed: TimedPlan = TIMED, worlds=None, robots=None) -> PlanMessage:
    return PlanMessage(team="unit", plan_id=plan_id, kind="team", t0=0.0,
                       robots=robots or PROBLEM.team.formation.robot_ids, problem=PROBLEM,
                       timed=timed, worlds=worlds or {})


def following(plan_id: int, robot: str = "r1", **kwargs) -> RobotControl:
    control = RobotControl(robot, make_tracker, say=lambda text: None)
    control.accept_plan(message(plan_id, **kwargs), frozenset())
    control.accept_reference(robot_reference("unit", plan_id, 0.0, robot, kwargs.get("timed", TIMED)),
                             "unit")
    return control


# ---- one robot ------------------------------------------------------------------------------


def test_a_robot_takes_its_own_newer_plans_and_holds_when_told():
    said: list[str] = []
    control = RobotControl("r1", make_tracker, say=said.append)
    control.accept_plan(message(2), frozenset({("r2", "s2")}))
    # the plan itself gives r1 its reference, the very one the coordinator sends
    assert control.tracker is not None
    assert control.reference == robot_reference("unit", 2, 0.0, "r1", TIMED)
    control.accept_reference(robot_reference("unit", 2, 0.0, "r2", TIMED), "unit")  # not r1's
    assert "refused" in said[-1] and "'r2'" in said[-1]
    control.accept_reference(robot_reference("unit", 2, 0.0, "r1", TIMED), "unit")
    assert control.tracker is not None and control.reference.plan_id == 2
    control.accept_plan(message(1), frozenset())  # older
    assert control.plan_id == 2 and "older than plan 2" in said[-1]
    control.accept_reference(robot_reference("unit", 1, 0.0, "r1", TIMED), "unit")
    assert control.reference.plan_id == 2 and control.rejected == 3
    state = RobotState(robot="r1", t=0.5, pose=(*START[0], 0.0))
    assert control.observe(state, "w.0")
    command = control.command(state, "w.0", {}, None)
    assert command.status == "ok" and command.plan_id == 2 and command.v > 0
    held = control.command(RobotState(robot="r1", t=0.6, pose=(*START[0], 0.0), v=0.5), "w.0",
                           {}, MissionState(team="unit", plan_id=2, mode="hold", t=0.5))
    limits = PROBLEM.params.limits
    assert held.status == "hold" and abs(held.v - 0.5) <= limits.a_max * DT + 1e-9
    # it brakes along the plan: its reference stops its own braking time after the hold
    # began (from 0.5 m/s at t = 0.5 s), where the plan would have been half that time later
    slowed, stop = control.tracker.reference, braking_time(0.5, limits.a_max)
    assert stop < limits.v_max / limits.a_max  # as hard as it can, not as from v_max
    assert slowed.times[-1] == pytest.approx(0.5 + stop, abs=0.05)
    assert np.allclose(slowed.positions[-1], START[0] + [min(0.5 * (0.5 + 0.5 * stop), 1.0), 0.0],
                       atol=0.03)
    control.halt(f"{SILENT} for 1.2 s")
    halted = control.command(state, "w.0", {}, None)
    assert halted.status == "hold" and halted.note.startswith(f"{SELF_HOLD}: {SILENT}")
    control.accept_plan(message(3), frozenset())
    control.accept_reference(robot_reference("unit", 3, 0.0, "r1", TIMED), "unit")
    assert control.command(state, "w.0", {}, None).status == "ok"
    control.forget()
    assert control.command(state, "w.0", {}, None).status == "idle" and control.plan_id == 0


def test_a_robot_in_another_world_than_the_plans_clock_waits_for_its_own_reference():
    """Its world's time 0 is the coordinator's to say (the plan's t0 is its first robot's)."""
    control = RobotControl("r2", make_tracker, say=lambda text: None)
    control.accept_plan(message(1, worlds={"r1": "a.0", "r2": "b.0"}), frozenset())
    assert control.tracker is None
    assert control.following(None) == "no reference"
    control.accept_reference(robot_reference("unit", 1, 3.0, "r2", TIMED), "unit")
    assert control.tracker is not None and control.reference.t0 == 3.0


def test_a_robot_keeps_clear_of_every_failed_teammates_lane_until_its_next_plan():
    """Two teammates of one tracker process fail together: the second lane is kept
    besides the first (the MPC's obstacle edges were replaced by the last one heard of)."""
    from eflux_core.numerics.reference import braking_lane

    control = following(1)
    plain = len(control.tracker.edges.rows)
    lanes = [braking_lane((x, 5.0, 0.0), 2.0, LIMITS.a_max, 0.15, f"where {r} brakes to rest")
             for x, r in ((4.0, "r2"), (6.0, "r3"))]
    control.avoid(lanes[:1])
    control.avoid(lanes[1:])
    control.avoid(lanes[1:])  # heard of twice: kept once
    assert [o.id for o in control.lanes] == [o.id for o in lanes]
    assert len(control.tracker.edges.rows) == plain + 8
    control.accept_plan(message(2), frozenset())
    control.accept_reference(robot_reference("unit", 2, 0.0, "r1", TIMED), "unit")
    assert control.lanes == [] and len(control.tracker.edges.rows) == plain


def test_a_plan_of_an_old_world_is_never_followed_in_a_new_one():
    control = following(1, worlds={"r1": "a.0"})
    assert control.observe(RobotState(robot="r1", t=5.0, pose=(*START[0], 0.0)), "a.0")
    control.command(RobotState(robot="r1", t=5.0, pose=(*START[0], 0.0)), "a.0", {}, None)
    restarted = RobotState(robot="r1", t=0.0, pose=(*START[0], 0.0))
    assert control.observe(restarted, "b.0")  # t went back, but in another world: answered
    command = control.command(restarted, "b.0", {}, None)
    assert command.status == "hold" and "another world" in command.note
    control.accept_plan(message(2, worlds={"r1": "b.0"}), frozenset())
    control.accept_reference(robot_reference("unit", 2, 0.0, "r1", TIMED), "unit")
    assert control.command(restarted, "b.0", {}, None).status == "ok"


@settings(max_examples=150, deadline=None)
@given(v=st.floats(-3.0, 3.0), omega=st.floats(-3.0, 3.0), measured=st.floats(-2.2, 2.2))
def test_limits_hold_for_any_command_and_measured_speed(v, omega, measured):
    new_v, new_omega, _ = within_limits(v, omega, measured, LIMITS, DT)
    assert abs(new_v) <= LIMITS.v_max + 1e-12 and abs(new_omega) <= LIMITS.omega_max + 1e-12
    assert abs(new_v - measured) <= LIMITS.a_max * DT + 1e-9
    nan_v, nan_omega, clipped = within_limits(math.nan, omega, measured, LIMITS, DT)
    assert clipped and nan_omega == 0.0 and abs(nan_v) <= abs(measured)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gaps=st.lists(st.tuples(st.floats(0.1, 3.0), st.floats(0.0, 2.2), st.floats(-2.0, 2.0),
                               st.floats(-1.0, 1.0)), min_size=1, max_size=8))
def test_after_any_gap_the_mpc_starts_from_the_measured_speed_and_keeps_the_limits(gaps):
    """A robot whose states stop for a while (a stalled tracker, lost states: the world
    braked it meanwhile) gets, whatever the gap, commands within a_max of its measured
    speed and within v_max, ω_max; here its reference runs 4 m ahead in 2 s."""
    control = following(1, timed=timed_plan(length=4.0, duration=2.0))
    t = 0.0
    for gap, v, omega, dx in gaps:
        t += gap
        state = RobotState(robot="r1", t=t, pose=(START[0][0] + dx, START[0][1], 0.0), v=v,
                           omega=omega)
        if not control.observe(state, "w.0"):
            continue
        command = control.command(state, "w.0", {}, None)
        assert abs(command.v - v) <= LIMITS.a_max * DT + 1e-9, (gap, v, command)
        assert abs(command.v) <= LIMITS.v_max + 1e-9 and abs(command.omega) <= LIMITS.omega_max + 1e-9


# ---- a tracker process ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def transport(tmp_path_factory):
    folder = tmp_path_factory.mktemp("keys")
    init_team("unit", folder)
    keys = member_keys("unit", folder)
    security = Security(Signer(keys.signing, "tracker"), Verifier(keys.team_public))
    t = open_transport(NetworkOptions(listen=[f"tcp/127.0.0.1:{free_port()}"]), "test",
                       security=security)
    yield t
    t.close()


def process(transport, robots=("r1", "r2")) -> TrackerProcess:
    return TrackerProcess(transport, Keys("unit"), robots, make_tracker, lease=1.0,
                          say=lambda text: None)


def plan_items(plan: PlanMessage, envelope: Envelope, robots=("r1", "r2")):
    items = [PlanArrived(plan, envelope, "eflux/unit/plan")]
    items += [ReferenceArrived(robot_reference("unit", plan.plan_id, 0.0, r, plan.timed), envelope,
                               f"eflux/unit/robot/{r}/reference") for r in robots]
    return items


def test_a_tracker_follows_one_coordinator_session_and_waits_for_its_token(transport):
    node = process(transport)
    for item in plan_items(message(1), COORDINATOR):
        node.handle(item)
    assert all(c.plan is None for c in node.controls.values())  # no token of c1 seen yet
    node.handle(CoordinatorToken("c1", True))
    assert all(c.plan_id == 1 and c.tracker is not None for c in node.controls.values())
    other = Envelope(sender="coordinator", session="c2", seq=9, signer="team")
    for item in plan_items(message(7), other):
        node.handle(item)
    assert all(c.plan_id == 1 for c in node.controls.values()) and node.security.total == 3
    node.handle(CoordinatorToken("c1", False))
    assert all(c.plan is None for c in node.controls.values()) and node.coordinator is None


def executing_plan_1(node: TrackerProcess) -> None:
    """`node` follows coordinator c1, executing its plan 1 beside r3's tracker."""
    node.handle(CoordinatorToken("c1", True))
    node.handle(TokenChanged("r3", "s3", True))
    for item in plan_items(message(1), COORDINATOR):
        node.handle(item)
    node.handle(MissionArrived(MissionState(team="unit", plan_id=1, mode="executing", t=0.0),
                               COORDINATOR, "eflux/unit/mission"))


def test_a_tracker_holds_when_its_coordinator_falls_silent_or_a_teammate_goes(transport):
    node = process(transport)
    executing_plan_1(node)
    state = RobotState(robot="r1", t=0.5, pose=(*START[0], 0.0))
    assert node.controls["r1"].command(state, "w.0", {}, node.mission).status == "ok"
    node.handle(TokenChanged("r4", "rogue", False))  # a token that was never there
    assert node.controls["r1"].command(state, "w.0", {}, node.mission).status == "ok"
    node.mission_wall = time.monotonic() - 2.0
    node.check_lease()
    held = node.controls["r1"].command(state, "w.0", {}, node.mission)
    assert held.status == "hold" and SILENT in held.note
    for item in plan_items(message(2), Envelope("coordinator", "c1", 5, "team")):
        node.handle(item)
    node.mission_wall = time.monotonic()
    assert node.controls["r1"].command(state, "w.0", {}, node.mission).status == "ok"
    node.handle(TokenChanged("r3", "s3", False))  # a teammate of plan 2 disappears
    assert node.controls["r2"].command(state, "w.0", {}, node.mission).status == "hold"


def test_a_teammate_that_goes_reporting_an_absurd_speed_holds_the_others_in_bounds(transport):
    """A driver's state beyond v_max (here 1e12 m/s, and the robot's own too) sized the
    braking check's and the hold's samples by it: 2e13 of them. The speeds are held to
    v_max first, so the others hold as usual."""
    node = process(transport)
    executing_plan_1(node)
    node.handle(StateArrived(RobotState(robot="r3", t=0.5, pose=(*START[2], 0.0), v=1e12), "w.0"))
    state = RobotState(robot="r1", t=0.5, pose=(*START[0], 0.0), v=1e12)
    node.handle(StateArrived(state, "w.0"))
    node.handle(TokenChanged("r3", "s3", False))
    command = node.controls["r1"].command(state, "w.0", node.states, node.mission)
    assert command.status == "hold" and abs(command.v) <= LIMITS.v_max


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(states=st.lists(st.tuples(st.sampled_from(["r1", "r2", "r3", "x"]),
                                 st.one_of(st.floats(-5.0, 60.0), st.just(math.nan)),
                                 st.sampled_from(["a.0", "a.1", "b.0"]),
                                 st.one_of(st.floats(-50.0, 50.0), st.just(math.nan)), st.floats(-3.0, 3.0)),
                       max_size=40))
def test_no_sequence_of_states_breaks_a_tracker_or_its_limits(transport, states):
    node = process(transport)
    node.handle(CoordinatorToken("c1", True))
    for item in plan_items(message(1), COORDINATOR):
        node.handle(item)
    for robot, t, world, x, v in states:
        answer = node.handle(StateArrived(RobotState(robot=robot, t=t, pose=(x, 4.0, 0.0), v=v),
                                          world))
        if answer is not None:
            command = node.controls[robot].command(*answer, node.states, node.mission)
            assert abs(command.v) <= LIMITS.v_max + 1e-9 and abs(command.omega) <= LIMITS.omega_max
            if math.isfinite(v) and abs(v) <= LIMITS.v_max:
                assert abs(command.v - v) <= LIMITS.a_max * DT + 1e-9


# ---- the coordinator's intake ---------------------------------------------------------------


@pytest.fixture(scope="module")
def planned():
    from eflux_core.kernel.pipeline import Planner
    from eflux_runtime.plugins import load_registry

    stages = load_registry(autoload=False).select({})
    result = Planner(PROBLEM, stages, EventBus(lambda e: None)).run()
    return stages, result


def coordinator(transport, planned, publishers):
    from eflux_runtime.distributed.coordinator import Coordinator

    stages, result = planned
    c = Coordinator(PROBLEM, stages, EventBus(lambda e: None), transport, Keys("unit"),
                    line=lambda text: None)
    c.link.publishers = publishers  # one set of latched publishers for every example
    for rid, p in zip(PROBLEM.team.robot_ids, PROBLEM.start_positions()):
        c.handle(StateArrived(RobotState(robot=rid, t=0.0, pose=(*p, 0.0)), "a.0", time.monotonic()))
    c.publish("team", PROBLEM, result.timed, PROBLEM.team.robot_ids, None, result.path)
    return c


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(items=st.lists(st.one_of(
    st.tuples(st.just("state"), st.sampled_from(["r1", "r2", "r3", "r4", "r9"]),
              st.one_of(st.floats(-5.0, 80.0), st.just(math.nan), st.just(math.inf)),
              st.sampled_from(["a.0", "a.1", "b.0"]), st.one_of(st.floats(-10.0, 30.0), st.just(math.nan))),
    st.tuples(st.just("alive"), st.sampled_from(["r1", "r2", "r5"]),
              st.sampled_from(["s1", "s2"]), st.booleans()),
    st.tuples(st.just("cmd"), st.sampled_from(["r1", "r2", "r5"]), st.sampled_from(["s1", "s2"]),
              st.floats(0.0, 60.0))), max_size=60))
def test_no_sequence_of_states_and_tokens_breaks_the_coordinator(transport, planned, items):
    c = coordinator(transport, planned, publishers := {})
    del publishers
    for item in items:
        if item[0] == "state":
            _, robot, t, world, x = item
            c.handle(StateArrived(RobotState(robot=robot, t=t, pose=(x, 4.0, 0.0)), world,
                                  time.monotonic()))
        elif item[0] == "alive":
            _, robot, session, alive = item
            c.handle(TokenChanged(robot, session, alive, time.monotonic()))
        else:
            _, robot, session, t = item
            c.handle(CommandSent(RobotCommand(robot=robot, plan_id=1, t=t, v=0.1, omega=0.0,
                                              status="ok"), f"eflux/unit/robot/{robot}/cmd",
                                 Envelope("tracker", session, 1, "team")))
        c.intake.check_states()
    times = [t for t, _ in c.intake.samples]
    assert all(b > a for a, b in zip(times, times[1:])) and math.isfinite(c.view.now)
    kinds = [trigger.kind for trigger, _ in c.triggers]
    assert set(kinds) <= {"robot_failed", "robot_joined", "world_restarted"}


def every_robot_tracked(c) -> None:
    """Each robot's tracker token and a first signed command, as the link delivers them."""
    for robot in PROBLEM.team.robot_ids:
        c.handle(TokenChanged(robot, f"s-{robot}", True, time.monotonic()))
        c.handle(CommandSent(RobotCommand(robot=robot, plan_id=1, t=0.1, v=0.0, omega=0.0,
                                          status="ok"), f"eflux/unit/robot/{robot}/cmd",
                             Envelope("tracker", f"s-{robot}", 1, "team")))


def test_two_trackers_for_one_robot_stop_its_part_until_one_is_gone(transport, planned):
    c = coordinator(transport, planned, {})
    lines: list[str] = []
    c.line = lines.append
    every_robot_tracked(c)
    assert c.roster.trackers() == set(PROBLEM.team.robot_ids) and not c.triggers
    c.handle(TokenChanged("r2", "second", True, time.monotonic()))  # a token alone: nothing
    assert c.roster.trackers() == set(PROBLEM.team.robot_ids) and not c.triggers
    c.handle(CommandSent(RobotCommand(robot="r2", plan_id=1, t=0.2, v=0.0, omega=0.0, status="ok"),
                         "eflux/unit/robot/r2/cmd", Envelope("tracker", "second", 1, "team")))
    assert [(t.kind, t.robot) for t, _ in c.triggers] == [("robot_failed", "r2")]
    assert "r2" not in c.roster.trackers() and any("two trackers serve r2" in line for line in lines)
    c.handle(TokenChanged("r2", "second", False, time.monotonic()))
    assert "r2" in c.roster.trackers() and any("one tracker again" in line for line in lines)


def test_a_failed_robots_own_contact_is_recorded_and_a_survivors_ends_the_mission(
        transport, planned):
    from eflux_core.model.execution import Contact

    c = coordinator(transport, planned, {})
    lines: list[str] = []
    c.line = lines.append
    every_robot_tracked(c)
    c.handle(TokenChanged("r2", "s-r2", False, time.monotonic()))  # r2's tracker is killed
    wall = Contact(t=1.0, kind="boundary", robot="r2", other="boundary", gap=-0.01,
                   position=(3.0, 0.1))
    c.handle(ContactReported(wall))
    assert c.ended is None and c.failed_contacts == [wall] and c.contacts == []
    assert any("the failed t=1.00 s: r2 touches boundary" in line for line in lines)
    c.handle(ContactReported(Contact(t=1.2, kind="robot", robot="r1", other="r2", gap=-0.01,
                                     position=(3.0, 0.4))))
    assert c.ended is not None and c.ended[0] == "contact"  # a survivor touched the failed r2


@pytest.mark.parametrize("silent", [None, "r2"])
def test_a_robot_whose_commands_stop_coming_holds_the_team(transport, planned, silent):
    """A loaded machine: r2's states come but its tracker's answers do not (or all do)."""
    c = coordinator(transport, planned, {})
    lines: list[str] = []
    c.line = lines.append
    first = c.first_t0 if c.first_t0 is not None else 0.0
    for k in range(1, 25):
        t = first + k * DT
        for robot, p in zip(PROBLEM.team.robot_ids, PROBLEM.start_positions()):
            c.handle(StateArrived(RobotState(robot=robot, t=t, pose=(*p, 0.0)), "a.0",
                                  time.monotonic()))
            if robot != silent:
                c.handle(CommandSent(RobotCommand(robot=robot, plan_id=c.plan_id, t=t, v=0.0,
                                                  omega=0.0, status="ok"),
                                     f"eflux/unit/robot/{robot}/cmd",
                                     Envelope("tracker", f"s-{robot}", k, "team")))
    if silent is None:
        assert c.intake.pause is None, lines
    else:
        assert c.intake.pause is not None and f"the tracker of {silent} fell" in c.intake.pause
        assert any("holding the team, then resuming" in line for line in lines)


def test_a_robot_whose_coordinator_goes_brakes_along_its_plan_then_stands():
    control = following(2)
    state = RobotState(robot="r1", t=0.5, pose=(*START[0], 0.0), v=0.5)
    assert control.observe(state, "w.0") and control.command(state, "w.0", {}, None).status == "ok"
    control.forget()  # the coordinator's token went: plans from id 1 again, but no swerve
    assert control.plan_id == 0 and control.stopping is not None
    stopping = control.command(RobotState(robot="r1", t=0.6, pose=(START[0][0] + 0.05, START[0][1], 0.0),
                                          v=0.5), "w.0", {}, None)
    assert stopping.status == "idle" and abs(stopping.v - 0.5) <= LIMITS.a_max * DT + 1e-9
    end = control.stopping[2][1].positions[-1]  # where the slowed reference stops
    stands = control.command(RobotState(robot="r1", t=9.0, pose=(*end, 0.0), v=0.0), "w.0", {}, None)
    assert stands.status == "idle" and stands.v == 0.0 and control.stopping is None
    control.accept_plan(message(1), frozenset())  # the next coordinator's plan 1
    assert control.plan_id == 1 and control.stopping is None
