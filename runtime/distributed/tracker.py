"""The tracker process of one robot (`eflux tracker --team T --robot ID`).

It runs the same tracker as the in-process simulator (the `tracking` stage, default
`mpc`); only the transport differs. It receives its reference and the plan it belongs to
from the coordinator, its own state and the neighbours' states from the world (the
simulator or the robots' drivers), and answers every state of its robot with a command.
It declares the liveliness token eflux/<team>/alive/<id>, by which the coordinator sees
it come and go.

What it accepts: a plan newer than the one it follows (plan ids increase; an older or
repeated one is ignored) and, for that plan, a reference for its own robot id (one for
another robot, or for another team, is refused). It holds when the coordinator says hold and,
without waiting for the coordinator, as soon as the token of a robot of its plan
disappears (the team stops where the failure happened; the coordinator's next plan moves
it again): its reference slows to a stop along the plan's path in v_max / a_max from the
moment the hold began (`reference.braked`), so a team braking from full speed keeps its
validated formation instead of every robot running straight on for up to 2.4 m; once
stopped it stands. It brakes straight to a stop at a_max when the coordinator says done
and when the plan in force does not move it. It is idle until it has a plan at all, and again when the coordinator's token
disappears: a new coordinator may then start its plan ids afresh.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from eflux_core.model.params import Params
from eflux_runtime.distributed.messages import (
    Keys,
    MissionState,
    PlanMessage,
    RobotCommand,
    RobotReference,
    RobotState,
)
from eflux_runtime.distributed.transport import Transport, probe

log = logging.getLogger("eflux.tracker")

#: Neighbour states older than this (world time) are not passed to the MPC.
NEIGHBOUR_AGE = 1.0
#: A robot slower than this has stopped (m/s).
STANDING = 0.02


def brake(v: float, a_max: float, dt: float) -> float:
    """The speed after one period of braking at a_max (never past zero)."""
    return math.copysign(max(abs(v) - a_max * dt, 0.0), v)


class TrackerNode:
    """One robot's tracker on the Zenoh network."""

    def __init__(self, transport: Transport, keys: Keys, robot: str,
                 make_tracker: Callable[[str, Any], Any], *,
                 say: Callable[[str], None] = print, report_every: float = 5.0,
                 token: bool = True) -> None:
        self.transport = transport
        self.keys = keys
        self.robot = robot
        self.make_tracker = make_tracker
        self.say = say
        self.report_every = report_every
        self.declares_token = token  # False: the world link declares it (eflux_runtime.ros2)
        self.inbox: queue.Queue = queue.Queue()
        self.plan: PlanMessage | None = None
        self.reference: RobotReference | None = None
        self.tracker = None
        self.mission: MissionState | None = None
        self.own: RobotState | None = None
        self.neighbours: dict[str, RobotState] = {}
        self.pending: dict[int, RobotReference] = {}
        self.coordinator_alive = False
        self.halted_at: int | None = None  # plan id during which a teammate disappeared
        self.hold_began: float | None = None  # world time the hold of the plan in force began
        self._braking: tuple[float, Any] | None = None  # (hold began, the slowed reference)
        self.commands = 0
        self.rejected = 0
        self._answered_t = -math.inf
        self._params = Params()
        self._publish = transport.publisher(keys.cmd(robot))

    # ---- wiring -------------------------------------------------------------------------

    def start(self) -> None:
        put = self.inbox.put
        k = self.keys
        self.transport.subscribe(k.plan, PlanMessage, lambda m, key: put(("plan", m)))
        self.transport.subscribe(k.reference(self.robot), RobotReference,
                                 lambda m, key: put(("reference", m)))
        self.transport.subscribe(k.mission, MissionState, lambda m, key: put(("mission", m)))
        self.transport.subscribe(k.state("*"), RobotState, lambda m, key: put(("state", m, key)))
        self.transport.watch(k.node("coordinator"), lambda key, alive: put(("coordinator", alive)))
        self.transport.watch(k.alive("*"), lambda key, alive: put(("member", k.robot_of(key), alive)))
        if self.declares_token:
            self.transport.token(k.alive(self.robot))

    def run(self, stop: threading.Event) -> None:
        self.start()
        self.say(f"tracker {self.robot} of team {self.keys.team} is up "
                 f"({self.transport.options.describe()}); waiting for a plan")
        next_report = time.monotonic() + min(2.0, self.report_every)
        while not stop.is_set():
            try:
                item = self.inbox.get(timeout=0.2)
            except queue.Empty:
                item = None
            own_state = None
            while item is not None:
                own_state = self.handle(item) or own_state
                try:
                    item = self.inbox.get_nowait()
                except queue.Empty:
                    item = None
            if own_state is not None:
                self.answer(own_state)
            if time.monotonic() >= next_report:
                next_report = time.monotonic() + self.report_every
                self.report_waiting()

    # ---- messages -----------------------------------------------------------------------

    def handle(self, item) -> RobotState | None:
        kind = item[0]
        if kind == "state":
            state, key = item[1], item[2]
            if self.keys.robot_of(key) != state.robot:
                return None  # a state published under another robot's key
            if state.robot == self.robot:
                self.own = state
                return state
            self.neighbours[state.robot] = state
        elif kind == "plan":
            self.on_plan(item[1])
        elif kind == "reference":
            self.on_reference(item[1])
        elif kind == "mission":
            self.on_mission(item[1])
        elif kind == "coordinator":
            if item[1] != self.coordinator_alive:
                self.coordinator_alive = item[1]
                self.say(f"tracker {self.robot}: the coordinator of team {self.keys.team} "
                         f"{'is up' if item[1] else 'went away; holding'}")
                if not item[1]:
                    self.forget()
        elif kind == "member":
            robot, alive = item[1], item[2]
            if not alive and robot != self.robot and self.plan is not None and \
                    robot in self.plan.robots and self.halted_at != self.plan_id:
                self.halted_at = self.plan_id
                self._hold_from(self.own.t if self.own is not None else None)
                self.say(f"tracker {self.robot}: the tracker of {robot} disappeared; holding "
                         f"until a new plan")
        return None

    def forget(self) -> None:
        """Without a coordinator: stop, and accept the plans of the next one from id 1."""
        self.plan, self.reference, self.tracker, self.mission = None, None, None, None
        self.pending.clear()
        self.halted_at = None
        self.hold_began, self._braking = None, None

    @property
    def plan_id(self) -> int:
        return self.plan.plan_id if self.plan is not None else 0

    def on_plan(self, plan: PlanMessage) -> None:
        if plan.team != self.keys.team:
            self.refuse(f"a plan for team {plan.team!r} arrived on team {self.keys.team!r}'s key")
            return
        if plan.plan_id <= self.plan_id:
            if plan.plan_id < self.plan_id:
                self.refuse(f"plan {plan.plan_id} is older than plan {self.plan_id}, which it follows")
            return
        self.plan = plan
        self._params = plan.problem.params
        self.tracker, self.reference = None, None
        self.hold_began, self._braking = None, None
        for old in [p for p in self.pending if p < plan.plan_id]:
            del self.pending[old]
        if self.robot in plan.robots:
            reference = self.pending.pop(plan.plan_id, None)
            if reference is not None:
                self.install(reference)
        else:
            self.say(f"tracker {self.robot}: plan {plan.plan_id} ({plan.kind}) does not move "
                     f"{self.robot}; holding")

    def on_reference(self, reference: RobotReference) -> None:
        if reference.robot != self.robot or reference.team != self.keys.team:
            self.refuse(f"a reference for robot {reference.robot!r} of team {reference.team!r} "
                        f"arrived on {self.robot}'s key")
            return
        if reference.plan_id < self.plan_id:
            self.refuse(f"the reference of plan {reference.plan_id} is older than plan "
                        f"{self.plan_id}, which it follows")
            return
        if reference.plan_id > self.plan_id:
            self.pending[reference.plan_id] = reference  # its plan comes next
            return
        if self.plan is not None and self.robot in self.plan.robots and self.tracker is None:
            self.install(reference)

    def install(self, reference: RobotReference) -> None:
        start = time.perf_counter()
        self.tracker = self.make_tracker(self.robot, self.plan.problem)
        self.tracker.set_reference(np.asarray(reference.times), np.asarray(reference.positions))
        self.reference = reference
        self.say(f"tracker {self.robot}: following plan {reference.plan_id} ({self.plan.kind}, "
                 f"{len(self.plan.robots)} robot(s), {reference.times[-1]:.1f} s from "
                 f"t={reference.t0:.1f} s; MPC ready in {time.perf_counter() - start:.2f} s)")

    def on_mission(self, mission: MissionState) -> None:
        if mission.team != self.keys.team:
            return
        if self.mission is None or mission.plan_id >= self.mission.plan_id:
            changed = self.mission is None or mission.mode != self.mission.mode
            self.mission = mission
            if changed and mission.mode == "hold" and mission.plan_id >= self.plan_id:
                self._hold_from(mission.t)
            if changed and mission.mode in ("hold", "done"):
                here = f", own state at t={self.own.t:.2f} s" if self.own is not None else ""
                self.say(f"tracker {self.robot}: {mission.mode} (plan {mission.plan_id}; sent at "
                         f"t={mission.t:.2f} s{here})")

    def _hold_from(self, t: float | None) -> None:
        if self.hold_began is None and t is not None:
            self.hold_began = t

    def refuse(self, why: str) -> None:
        self.rejected += 1
        self.say(f"tracker {self.robot}: refused: {why}")

    # ---- commands -----------------------------------------------------------------------

    def holding(self) -> bool:
        if self.halted_at is not None and self.halted_at >= self.plan_id:
            return True
        m = self.mission
        return m is not None and m.mode in ("hold", "done") and m.plan_id >= self.plan_id

    def answer(self, state: RobotState) -> None:
        last = self._answered_t
        if state.t < last - 1e-9:
            return  # an old state that arrived late
        if last + 1e-9 < state.t < last + 0.9 / self._params.tracking.rate:
            return  # states faster than the control rate: answer at the control rate
        self._answered_t = state.t
        self._publish(self.command(state))
        self.commands += 1

    def command(self, state: RobotState) -> RobotCommand:
        params = self._params
        dt = 1.0 / params.tracking.rate
        if self.tracker is None or self.holding():
            along = self.brake_along_plan(state) if self.tracker is not None else None
            if along is not None:
                return along
            status = "idle" if self.plan is None else "hold"
            return RobotCommand(robot=self.robot, plan_id=self.plan_id, t=state.t,
                                v=brake(state.v, params.limits.a_max, dt), omega=0.0,
                                status=status)
        return self.track(state, status=None)

    def track(self, state: RobotState, status: str | None) -> RobotCommand:
        """The tracker's command for `state` (under `status`, or the tracker's own)."""
        neighbours = [s.position_at(state.t) for rid, s in self.neighbours.items()
                      if state.t - s.t <= NEIGHBOUR_AGE]
        neighbours = np.array(neighbours, dtype=float).reshape(-1, 2)
        cmd = self.tracker.step(state.t - self.reference.t0, np.asarray(state.pose), neighbours)
        return RobotCommand(robot=self.robot, plan_id=self.plan_id, t=state.t, v=cmd.v,
                            omega=cmd.omega, status=status or cmd.status,
                            solve_time=cmd.solve_time, iterations=cmd.iterations, note=cmd.note)

    def brake_along_plan(self, state: RobotState) -> RobotCommand | None:
        """While holding: the tracker's command on the reference slowed to a stop along the
        plan's path from when the hold began; None once stopped (or with no hold to brake
        from: done, or a plan that does not move this robot)."""
        if self.hold_began is None or self.reference is None:
            return None
        limits = self._params.limits
        if self._braking is None or self._braking[0] != self.hold_began:
            from eflux_core.numerics.reference import Reference, braked

            own = Reference.from_stations(self.reference.times, self.reference.positions)
            duration = limits.v_max / limits.a_max
            slowed = braked(own, self.hold_began - self.reference.t0, duration)
            self.tracker.set_reference(slowed.times, slowed.positions)
            self._braking = (self.hold_began, slowed)
        slowed = self._braking[1]
        if abs(state.v) <= STANDING and slowed.speed(state.t - self.reference.t0) <= STANDING:
            return None  # stopped where the reference stops (or never moved): stand
        return self.track(state, status="hold")

    def report_waiting(self) -> None:
        if self.plan is not None and self.own is not None:
            return
        missing = []
        if not self.coordinator_alive:
            why = "; ".join(filter(None, (probe(e) for e in self.transport.options.connect)))
            missing.append("the coordinator has not appeared" + (f" ({why})" if why else ""))
        elif self.plan is None:
            missing.append("the coordinator has not sent a plan yet")
        if self.own is None:
            missing.append(f"no state of {self.robot} yet on {self.keys.state(self.robot)} "
                           f"(is `eflux sim` or the robot's driver running?)")
        self.say(f"tracker {self.robot}: still waiting: {'; '.join(missing)}")
