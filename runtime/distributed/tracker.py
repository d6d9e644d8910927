"""The tracker process (`eflux tracker --team T --robot ID [--robot ID ...]`): the
trackers of one or more robots.

It runs the same tracker as the in-process simulator (the `tracking` stage, default
`mpc`) for each of its robots (`RobotControl`); only the transport differs. Its two links:

- to the coordinator: the plan, the references of its robots and the mission state,
  signed with the team key and verified before anything is done with them. It follows
  one coordinator session at a time: the first live one whose messages arrive, until that
  coordinator's token disappears (then it stops its robots and forgets the plan, so a
  restarted coordinator may number its plans from 1 again). Anything else is refused and
  reported (a `SecurityNote` on eflux/T/security/tracker, which the coordinator records).
  The coordinator sends its mission state at least every quarter lease; when none has
  come for a lease, every robot holds until a new plan.
- to the world (`world_link.WorldLink`): its robots' states in and their commands out,
  and the neighbours' states. Each state is answered at once with a command; a state of
  a new world (the world restarted) is never answered with a plan of the old one.

It declares the liveliness token eflux/T/alive/<id>/<session> per robot (or its world
link does, `token=False`: a ROS 2 robot's link, once the robot's poses arrive), by which
the coordinator and the world see it come and go, and holds, without waiting for the
coordinator, as soon as the token of a teammate of its plan disappears.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from eflux_core.numerics.reference import braking_lane
from eflux_runtime.distributed.inbox import (
    CoordinatorToken,
    FromCoordinator,
    MissionArrived,
    PlanArrived,
    StateArrived,
    TokenChanged,
)
from eflux_runtime.distributed.messages import (
    Keys,
    MissionState,
    RobotState,
)
from eflux_runtime.distributed.priority import release_heap, settle_heap
from eflux_runtime.distributed.robot_control import SILENT, RobotControl, reported_speed
from eflux_runtime.distributed.signing import Refused, SecurityLog, said_and_published
from eflux_runtime.distributed.team_link import TeamLink
from eflux_runtime.distributed.transport import Transport, probe
from eflux_runtime.distributed.world_link import EfluxWorldLink, WorldLink

#: Coordinator sessions whose messages may wait for their token at once.
MAX_WAITING = 4


class TrackerProcess:
    """The trackers of `robots` on the Zenoh network."""

    def __init__(self, transport: Transport, keys: Keys, robots: Iterable[str],
                 make_tracker: Callable[[str, Any], Any], *, world: WorldLink | None = None,
                 lease: float = 1.0, say: Callable[[str], None] = print,
                 report_every: float = 5.0, token: bool = True,
                 end_with_mission: bool = False) -> None:
        self.transport = transport
        self.keys = keys
        self.robots = tuple(robots)
        self.controls = {r: RobotControl(r, make_tracker, say=say) for r in self.robots}
        self.world = world or EfluxWorldLink(transport, keys)
        self.link = TeamLink(transport, keys)
        self.lease = lease
        self.say = say
        self.report_every = report_every
        self.declares_tokens = token  # False: the world link declares them (eflux_runtime.ros2)
        self.inbox: queue.Queue = queue.Queue()
        self.mission: MissionState | None = None
        self.mission_envelope = None  # the signed envelope self.mission came in
        self.mission_wall = 0.0
        self.states: dict[str, tuple[RobotState, str]] = {}  # robot -> (latest state, world)
        self.coordinator: str | None = None  # the coordinator session followed
        self.coordinators: set[str] = set()  # live coordinator sessions (tokens)
        self.seen_coordinator = False  # one appeared (and may have finished) before
        self.end_with_mission = end_with_mission  # exit once the followed one says done and goes
        self.ended: MissionState | None = None  # the mission this process ended with
        self.waiting: dict[str, tuple[float, dict[str, FromCoordinator]]] = {}  # session -> (since, key -> item)
        self.members: set[tuple[str, str]] = set()  # live tracker tokens (robot, session)
        self.skipped = 0
        self.new_plan = False  # a plan came: settle the heap once its batch is answered
        self.security = SecurityLog(f"tracker {', '.join(self.robots)}",
                                    said_and_published(self.say, "tracker",
                                                       self.link.security_notes()))
        transport.on_refused = self.security.refused

    # ---- wiring -------------------------------------------------------------------------

    def start(self) -> None:
        self.link.follow_coordinator(self.inbox.put, self.robots)
        self.world.start(None, lambda state, world: self.inbox.put(StateArrived(state, world)))
        if self.declares_tokens:
            self.link.declare_tokens(self.robots)

    def run(self, stop: threading.Event) -> None:
        settle_heap()
        try:
            self._serve(stop)
        finally:
            release_heap()

    def _serve(self, stop: threading.Event) -> None:
        self.start()
        self.say(f"tracker of {', '.join(self.robots)} (team {self.keys.team}) is up "
                 f"({self.link.describe()}; {self.world.describe()}); waiting "
                 f"for a plan")
        next_report = time.monotonic() + min(2.0, self.report_every)
        while not stop.is_set() and self.ended is None:
            try:
                item = self.inbox.get(timeout=0.05)
            except queue.Empty:
                item = None
            due: dict[str, tuple[RobotState, str]] = {}
            while item is not None:
                answer = self.handle(item)
                if answer is not None:
                    if answer[0].robot in due:
                        self.skipped += 1  # a newer state came before this one was answered
                    due[answer[0].robot] = answer
                try:
                    item = self.inbox.get_nowait()
                except queue.Empty:
                    item = None
            # judged now, with every mission state that came meanwhile read: a stall of
            # this process (its commands, settling its heap) is not the coordinator's silence
            self.check_lease()
            for robot, (state, world) in sorted(due.items(), key=lambda kv: kv[1][0].t):
                control = self.controls[robot]
                self.world.send(control.command(state, world, self.states, self.mission))
            if self.new_plan:  # the team stands until the plan's lead has passed
                self.new_plan = False
                settle_heap()
            if time.monotonic() >= next_report:
                next_report = time.monotonic() + self.report_every
                self.report_waiting()
                self.security.flush()

    # ---- messages -----------------------------------------------------------------------

    def handle(self, item) -> tuple[RobotState, str] | None:
        """Act on one item; the (state, world) of an own robot to answer, if it is one."""
        match item:
            case StateArrived(state, world):
                if not all(map(math.isfinite, (state.t, *state.pose, state.v, state.omega))):
                    return None  # nonsense from the world: no command, so the robot brakes
                self.states[state.robot] = (state, world)
                control = self.controls.get(state.robot)
                if control is not None and control.observe(state, world):
                    return state, world
            case FromCoordinator():
                if self.admit(item):
                    self.act(item)
            case CoordinatorToken(session, alive):
                self.on_coordinator(session, alive)
            case TokenChanged(robot, session, alive):
                self.on_member(robot, session, alive)
        return None

    def admit(self, item: FromCoordinator) -> bool:
        """Whether a coordinator message comes from the coordinator session this process
        follows (binding to the first live one); one from a session whose token has not
        been seen yet waits for it."""
        envelope, key = item.envelope, item.key
        session = envelope.session if envelope is not None else ""
        if envelope is not None and envelope.sender != "coordinator":
            self.security.refused(key, Refused(f"sent by a {envelope.sender}, not the coordinator",
                                               envelope.sender))
            return False
        if self.coordinator is None and session in self.coordinators:
            self.coordinator = session
            self.say(f"tracker: following the coordinator of session {session}")
        if self.coordinator == session:
            return True
        if self.coordinator is None:
            if session not in self.waiting and len(self.waiting) >= MAX_WAITING:
                del self.waiting[min(self.waiting, key=lambda s: self.waiting[s][0])]
            self.waiting.setdefault(session, (time.monotonic(), {}))[1][key] = item
            return False
        self.security.refused(key, Refused(f"from coordinator session {session}, not the one "
                                           f"followed ({self.coordinator})", "coordinator"))
        return False

    def act(self, item: FromCoordinator) -> None:
        message = item.message
        if isinstance(item, MissionArrived):
            self.on_mission(message, item.envelope)
            return
        if message.team != self.keys.team:
            for control in self.controls.values():
                control.refuse(f"a {item.kind} for team {message.team!r} arrived on team "
                               f"{self.keys.team!r}'s key")
            return
        if isinstance(item, PlanArrived):
            members = frozenset(self.members)
            for control in self.controls.values():
                control.accept_plan(message, members)
            self.new_plan = True
        else:
            control = self.controls.get(message.robot)
            if control is None:
                self.controls[self.robots[0]].refuse(
                    f"a reference for robot {message.robot!r} arrived on another robot's key")
                return
            control.accept_reference(message, self.keys.team)

    def on_mission(self, mission: MissionState, envelope=None) -> None:
        self.mission_wall = time.monotonic()
        old = self.mission
        if not mission.supersedes(old, envelope, self.mission_envelope):
            return
        self.mission, self.mission_envelope = mission, envelope
        if (old is None or mission.mode != old.mode) and mission.mode in ("hold", "done"):
            self.say(f"tracker: {mission.mode} (plan {mission.plan_id}; sent at "
                     f"t={mission.t:.2f} s)")

    def on_coordinator(self, session: str, alive: bool) -> None:
        if alive:
            self.coordinators.add(session)
            self.seen_coordinator = True
            self.say(f"tracker: the coordinator of team {self.keys.team} is up (session {session})")
            for item in self.waiting.pop(session, (0.0, {}))[1].values():
                if self.admit(item):
                    self.act(item)
            return
        self.coordinators.discard(session)
        self.waiting.pop(session, None)
        if session == self.coordinator:
            if self.mission is not None and self.mission.mode == "done":
                self._mission_over(self.mission)
            else:
                self.say(f"tracker: the coordinator of team {self.keys.team} went away; holding")
            self.coordinator, self.mission, self.mission_envelope = None, None, None
            for control in self.controls.values():
                control.forget()

    def _mission_over(self, mission: MissionState) -> None:
        outcome = f" ({mission.outcome})" if mission.outcome else ""
        if self.end_with_mission:
            self.ended = mission
            self.say(f"tracker: the coordinator ended its mission{outcome} and left; exiting "
                     f"(--stay keeps the tracker up for the next mission)")
        else:
            self.say(f"tracker: the coordinator ended its mission{outcome} and left; staying "
                     f"for the next one")

    def on_member(self, robot: str, session: str, alive: bool) -> None:
        if alive:
            self.members.add((robot, session))
            if robot in self.controls and session != self.link.session_id:
                self.say(f"tracker {robot}: another tracker for {robot} appeared (session "
                         f"{session}); the coordinator will stop {robot}'s part of the mission")
            return
        self.members.discard((robot, session))
        for control in self.controls.values():
            plan = control.plan
            if plan is not None and robot in plan.robots and robot not in self.controls and \
                    (robot, session) in control.members:
                self._keep_clear(control, robot, plan.problem)
                control.halt(f"the tracker of {robot} disappeared")

    def _keep_clear(self, control: RobotControl, robot: str, problem) -> None:
        """Have `control`'s robot steer round where a robot whose tracker went comes to
        rest, braking straight on from its latest state (`reference.braking_lane`),
        unless it stops clear of it anyway (`RobotControl.clear_of_braking`)."""
        latest = self.states.get(robot)
        if latest is None:
            return
        state, limits = latest[0], problem.params.limits
        if control.clear_of_braking(state, problem.team.separation):
            self.say(f"tracker {control.robot}: it stops clear of where {robot} brakes to rest")
            return
        control.avoid([braking_lane(state.pose, abs(reported_speed(state.v, limits)), limits.a_max,
                                    problem.team.robot_radius, f"where {robot} brakes to rest")])

    def check_lease(self) -> None:
        """Hold every robot when the coordinator followed has said nothing for a lease;
        refuse what waited a lease for a coordinator token that never came."""
        now = time.monotonic()
        for session, (since, items) in list(self.waiting.items()):
            if now - since > self.lease:
                del self.waiting[session]
                for key in items:
                    self.security.refused(key, Refused(
                        f"from coordinator session {session}, which is not running (a replay "
                        f"of an earlier coordinator's message?)", "coordinator"))
        if self.coordinator is None or self.mission is None:
            return
        quiet = time.monotonic() - self.mission_wall
        if quiet > self.lease:
            for control in self.controls.values():
                if control.plan is not None and not control.following(self.mission):
                    control.halt(f"{SILENT} for {quiet:.1f} s")

    def report_waiting(self) -> None:
        for robot, control in self.controls.items():
            if control.plan is not None and control.own is not None:
                continue
            missing = []
            if not self.coordinators:
                why = "; ".join(filter(None, (probe(e) for e in self.transport.options.connect)))
                missing.append("the coordinator of the last mission has left; no new one yet"
                               if self.seen_coordinator else "the coordinator has not appeared"
                               + (f" ({why})" if why else ""))
            elif control.plan is None:
                missing.append("the coordinator has not sent a plan yet")
            if control.own is None:
                missing.append(f"no state of {robot} yet on {self.keys.state(robot)} "
                               f"(is `eflux sim` or the robot's driver running?)")
            self.say(f"tracker {robot}: still waiting: {'; '.join(missing)}")

    @property
    def commands(self) -> int:
        return sum(c.commands for c in self.controls.values())
