"""One robot's part of a tracker process: the plan it follows, its MPC and its commands.

What it accepts: a plan newer than the one it follows (plan ids increase; an older or
repeated one is ignored) and, for that plan, a reference for its own robot id. It holds
when the coordinator says hold, and on the process's word (a teammate disappeared, the
coordinator fell silent) until a newer plan: its reference slows to a stop along the
plan's path from the moment the hold began (`reference.braked`), over the time the
team's fastest robot needs (`numerics.hold`, from the plan's own speeds, so every tracker
finds the same), so a team braking from full speed keeps its validated formation instead
of every robot running straight on (up to 2.4 m at the time-optimal 2.2 m/s); a robot
that would so close in on a failed teammate brakes as hard as it can. Once stopped it
stands. It brakes
straight at a_max to a stop when the coordinator says done, when the plan in force does
not move it or was made for another world (the world restarted). It is idle until it has
a plan.

Every solve starts from the measured state, speed and turn rate included (after a gap
the robot is not moving as last commanded), and every command is kept within the
limits from that measured speed: |v - v_measured| <= a_max / rate, |v| <= v_max,
|ω| <= ω_max, whatever the tracker plugin returns.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from attrs import evolve

from eflux_core.model.params import Params
from eflux_runtime.distributed.messages import (
    MissionState,
    PlanMessage,
    RobotCommand,
    RobotReference,
    RobotState,
    robot_reference,
)

#: Neighbour states older than this (world time) are not passed to the MPC.
NEIGHBOUR_AGE = 1.0
#: The note of a command held on the tracker's own decision (the coordinator resumes
#: the team when it sees one while it thinks the team executes).
SELF_HOLD = "held by the tracker"
#: Why a tracker holds when the coordinator it follows falls silent.
SILENT = "no word from the coordinator"
#: A robot slower than this has stopped (m/s).
STANDING = 0.02


def brake(v: float, a_max: float, dt: float) -> float:
    """The speed after one period of braking at a_max (never past zero)."""
    return math.copysign(max(abs(v) - a_max * dt, 0.0), v)


def reported_speed(v: float, limits) -> float:
    """A reported speed held within ±v_max: a driver's figure beyond it is no speed the
    robot can have, and a braking time or lane sized from it would be unbounded."""
    return min(max(v, -limits.v_max), limits.v_max)


def within_limits(v: float, omega: float, measured_v: float, limits, dt: float
                  ) -> tuple[float, float, bool]:
    """(v, ω) clipped to what the robot can do in one period from its measured speed,
    and whether anything was clipped."""
    if not (math.isfinite(v) and math.isfinite(omega)):
        return brake(measured_v, limits.a_max, dt), 0.0, True
    step = limits.a_max * dt
    low = max(measured_v - step, -limits.v_max)
    high = min(measured_v + step, limits.v_max)
    if low > high:  # measured beyond v_max (a noisy driver): the speed limit comes first
        low = high = math.copysign(limits.v_max, measured_v)
    new_v = min(max(v, low), high)
    new_omega = min(max(omega, -limits.omega_max), limits.omega_max)
    return new_v, new_omega, (new_v != v or new_omega != omega)


class RobotControl:
    """The tracker of one robot inside a tracker process."""

    def __init__(self, robot: str, make_tracker: Callable[[str, Any], Any], *,
                 say: Callable[[str], None] = print) -> None:
        self.robot = robot
        self.make_tracker = make_tracker
        self.say = say
        self.plan: PlanMessage | None = None
        self.reference: RobotReference | None = None
        self.tracker = None
        self.pending: dict[int, RobotReference] = {}
        self.halted_at: int | None = None  # plan id during which the process said hold
        self.hold_note = ""
        self.hold_began: float | None = None  # world time the hold of the plan in force began
        self._braking: tuple[float, Any] | None = None  # (hold began, the slowed reference)
        self.brake_hard = False  # its common stop would close in on a failed teammate
        self.lanes: list = []  # what the tracker keeps clear of besides the plan's obstacles
        self.stopping: tuple[Any, RobotReference, Any] | None = None  # a forgotten plan's
        self.world: str | None = None
        self.own: RobotState | None = None
        self.answered: tuple[str, float] | None = None  # (world, t) of the last state answered
        self.members: frozenset[tuple[str, str]] = frozenset()  # tokens at the plan's install
        self.commands = 0
        self.rejected = 0
        self.params = Params()

    @property
    def plan_id(self) -> int:
        return self.plan.plan_id if self.plan is not None else 0

    # ---- what the coordinator sends -----------------------------------------------------

    def accept_plan(self, plan: PlanMessage, members: frozenset[tuple[str, str]]) -> None:
        if plan.plan_id <= self.plan_id:
            if plan.plan_id < self.plan_id:
                self.refuse(f"plan {plan.plan_id} is older than plan {self.plan_id}, which it follows")
            return
        self.plan, self.members = plan, members
        self.params = plan.problem.params
        self.tracker, self.reference = None, None
        self.hold_began, self._braking, self.stopping, self.brake_hard = None, None, None, False
        for old in [p for p in self.pending if p < plan.plan_id]:
            del self.pending[old]
        if self.robot in plan.robots:
            reference = self.pending.pop(plan.plan_id, None) or self.own_reference(plan)
            if reference is not None:
                self.install(reference)
        else:
            self.say(f"tracker {self.robot}: plan {plan.plan_id} ({plan.kind}) does not move "
                     f"{self.robot}; holding")

    def own_reference(self, plan: PlanMessage) -> RobotReference | None:
        """The robot's reference computed from the plan itself, as the coordinator computes
        the one it sends, where the robot shares the plan's clock (the world of its first
        robot): the robot never stands without a reference while its team executes the
        plan because that message came late. A robot in another world waits for its own."""
        if plan.worlds.get(self.robot) != plan.worlds.get(plan.robots[0]):
            return None
        return robot_reference(plan.team, plan.plan_id, plan.t0, self.robot, plan.timed)

    def accept_reference(self, reference: RobotReference, team: str) -> None:
        if reference.robot != self.robot or reference.team != team:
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
        self.tracker, self.lanes = self.make_tracker(self.robot, self.plan.problem), []
        self.tracker.set_reference(np.asarray(reference.times), np.asarray(reference.positions))
        self.reference = reference
        self.say(f"tracker {self.robot}: following plan {reference.plan_id} ({self.plan.kind}, "
                 f"{len(self.plan.robots)} robot(s), {reference.times[-1]:.1f} s from "
                 f"t={reference.t0:.1f} s; MPC ready in {time.perf_counter() - start:.2f} s)")

    def forget(self) -> None:
        """Without a coordinator: stop, and accept the plans of the next one from id 1. A
        robot under way still brakes along the plan it followed (`stopping`), so the team
        stops on its validated paths."""
        stopping = None
        if self.tracker is not None and self.reference is not None:
            self.hold_from(self.own.t if self.own is not None else None)
            if self.hold_began is not None:
                self.slow_down()
                stopping = (self.tracker, self.reference, self._braking)
        self.plan, self.reference, self.tracker = None, None, None
        self.pending.clear()
        self.halted_at, self.hold_note = None, ""
        self.hold_began, self._braking, self.brake_hard = None, None, False
        self.stopping = stopping

    def avoid(self, obstacles) -> None:
        """Have the tracker keep clear of `obstacles` found during the plan (where a
        teammate whose tracker went brakes to rest), if it can, besides those found
        before (two teammates of one tracker process fail together)."""
        avoid = getattr(self.tracker, "avoid", None)
        if obstacles and avoid is not None:
            new = {o.id for o in obstacles}
            self.lanes = [o for o in self.lanes if o.id not in new] + list(obstacles)
            avoid(self.lanes)
            self.say(f"tracker {self.robot}: keeping clear of "
                     f"{', '.join(o.id for o in obstacles)} while it holds")

    def clear_of_braking(self, failed: RobotState, gap: float) -> bool:
        """Whether this robot, slowed to a stop on its reference from the failed robot's
        latest state on, keeps `gap` from it braking straight on from there
        (`reference.clear_of_braking`): then it need not steer round where it stops."""
        if self.reference is None or self.own is None:
            return False
        from eflux_core.numerics.hold import plan_hold
        from eflux_core.numerics.reference import Reference, clear_of_braking

        limits = self.params.limits
        own = Reference.from_stations(self.reference.times, self.reference.positions)
        at, speed = failed.t - self.reference.t0, reported_speed(self.own.v, limits)
        held = plan_hold({self.robot: own}, at, {self.robot: speed},
                         [(failed.pose, reported_speed(failed.v, limits))], limits.a_max, gap,
                         common=self.common_stop(at))
        if self.robot not in held.hard:
            return True  # the team's common stop keeps it clear (`numerics.hold`)
        self.brake_hard, self._braking = True, None
        return clear_of_braking(own, failed.t - self.reference.t0,
                                reported_speed(self.own.v, limits), failed.pose,
                                reported_speed(failed.v, limits), limits.a_max, gap)

    def halt(self, note: str) -> None:
        """Hold until a newer plan (the process's own decision)."""
        if self.plan is not None and self.halted_at != self.plan_id:
            self.halted_at, self.hold_note = self.plan_id, note
            self.hold_from(self.own.t if self.own is not None else None)
            self.say(f"tracker {self.robot}: {note}; holding until a new plan")

    def hold_from(self, t: float | None) -> None:
        """The hold of the plan in force began at world time t (the first word counts)."""
        if self.hold_began is None and t is not None and math.isfinite(t):
            self.hold_began = t

    def refuse(self, why: str) -> None:
        self.rejected += 1
        self.say(f"tracker {self.robot}: refused: {why}")

    # ---- states and commands ------------------------------------------------------------

    def observe(self, state: RobotState, world: str) -> bool:
        """Take the robot's own state; whether it is one to answer (new, at the control
        rate, in the robot's current world)."""
        if self.world is not None and world != self.world:
            self.say(f"tracker {self.robot}: the world restarted ({self.world} -> {world}); "
                     f"holding until a plan for the new world")
        self.world, self.own = world, state
        last = self.answered
        if last is not None and last[0] == world:
            if state.t < last[1] - 1e-9:
                return False  # an old state that arrived late
            if last[1] + 1e-9 < state.t < last[1] + 0.9 / self.params.tracking.rate:
                return False  # states faster than the control rate: answer at the control rate
        return True  # a new state, or the same one again (a standing world asks again)

    def following(self, mission: MissionState | None) -> str:
        """'' when the robot executes its plan, else why not (the command's status
        follows from it)."""
        if self.plan is None:
            return "idle"
        if self.tracker is None:
            return "no reference" if self.robot in self.plan.robots else "not moved by this plan"
        world = self.plan.worlds.get(self.robot)
        if world is not None and world != self.world:
            return f"plan {self.plan_id} is for another world"
        if self.halted_at is not None and self.halted_at >= self.plan_id:
            return f"{SELF_HOLD}: {self.hold_note}"
        if mission is not None and mission.mode in ("hold", "done") and \
                mission.plan_id >= self.plan_id:
            return f"mission {mission.mode}"
        return ""

    def command(self, state: RobotState, world: str, neighbours: dict[str, tuple[RobotState, str]],
                mission: MissionState | None) -> RobotCommand:
        self.answered = (world, state.t)
        self.commands += 1
        params = self.params
        dt = 1.0 / params.tracking.rate
        why = self.following(mission)
        if not why:
            return self.track(state, world, neighbours)
        if why == "idle" and self.stopping is not None:
            along = self.stop_along(state, world, neighbours, *self.stopping, status="idle")
            if along is not None:
                return along
            self.stopping = None
        note = "" if why in ("idle", "mission hold", "mission done") else why
        if why == "mission hold" and mission is not None:
            self.hold_from(mission.t)
        if why == "mission hold" or why.startswith(SELF_HOLD):
            along = self.brake_along_plan(state, world, neighbours, note)
            if along is not None:
                return along
        v, _, _ = within_limits(brake(state.v, params.limits.a_max, dt), 0.0, state.v,
                                params.limits, dt)
        return RobotCommand(robot=self.robot, plan_id=self.plan_id, t=state.t, v=v, omega=0.0,
                            status="idle" if why == "idle" else "hold", note=note)

    def track(self, state: RobotState, world: str, neighbours: dict[str, tuple[RobotState, str]],
              *, status: str | None = None, note: str = "", tracker=None,
              reference: RobotReference | None = None) -> RobotCommand:
        """The tracker's command for `state` (under `status`, or the tracker's own), within
        the limits from the measured speed."""
        tracker, reference = tracker or self.tracker, reference or self.reference
        params = self.params
        dt = 1.0 / params.tracking.rate
        others = [s.position_at(state.t) for rid, (s, w) in neighbours.items()
                  if rid != self.robot and w == world and state.t - s.t <= NEIGHBOUR_AGE]
        measured = np.array([*state.pose, state.v, state.omega], dtype=float)
        cmd = tracker.step(state.t - reference.t0, measured,
                           np.array(others, dtype=float).reshape(-1, 2))
        v, omega, clipped = within_limits(float(cmd.v), float(cmd.omega), state.v,
                                          params.limits, dt)
        note = "; ".join(filter(None, (note, cmd.note, "limited" if clipped else "")))
        return RobotCommand(robot=self.robot, plan_id=self.plan_id, t=state.t, v=v,
                            omega=omega, status=status or cmd.status, solve_time=cmd.solve_time,
                            iterations=cmd.iterations, note=note)

    def brake_along_plan(self, state: RobotState, world: str,
                         neighbours: dict[str, tuple[RobotState, str]], note: str
                         ) -> RobotCommand | None:
        """While holding: the tracker's command on the reference slowed to a stop along the
        plan's path from when the hold began; None once stopped (or with no hold to brake
        from)."""
        if self.hold_began is None or self.reference is None or self.tracker is None:
            return None
        self.slow_down()
        return self.stop_along(state, world, neighbours, self.tracker, self.reference,
                               self._braking, status="hold", note=note)

    def common_stop(self, at: float) -> float:
        """The team's common braking time from plan time `at`: what its fastest robot
        needs at a_max, from the plan's own speeds (every tracker finds the same)."""
        from eflux_core.numerics.hold import team_braking_time
        from eflux_core.numerics.reference import robot_references

        if self.plan is None:
            return 0.0
        speeds = {r: float(ref.speed(at)) for r, ref in robot_references(self.plan.timed).items()}
        return team_braking_time(speeds, self.params.limits.a_max)

    def slow_down(self) -> None:
        """Give the tracker its reference slowed to a stop from when the hold began."""
        if self._braking is not None and self._braking[0] == self.hold_began:
            return
        from eflux_core.numerics.hold import held_reference
        from eflux_core.numerics.reference import Reference, braking_time

        limits = self.params.limits
        own = Reference.from_stations(self.reference.times, self.reference.positions)
        speed = reported_speed(self.own.v, limits) if self.own is not None else limits.v_max
        at = self.hold_began - self.reference.t0
        # as hard as it can along its path, or with the team over the fastest robot's stop
        slowed = held_reference(own, at, speed, limits.a_max,
                                max(braking_time(speed, limits.a_max), self.common_stop(at)),
                                self.brake_hard)
        self.tracker.set_reference(slowed.times, slowed.positions)
        self._braking = (self.hold_began, slowed)

    def stop_along(self, state: RobotState, world: str, neighbours, tracker, reference,
                   braking, *, status: str, note: str = "") -> RobotCommand | None:
        """The command on a slowed reference, never faster than it where a_max allows
        (`reference.held_speed`); None once the robot stands where it stops."""
        from eflux_core.numerics.reference import held_speed

        slowed = braking[1]
        if abs(state.v) <= STANDING and slowed.speed(state.t - reference.t0) <= STANDING:
            return None  # stopped where the reference stops (or never moved): stand
        cmd = self.track(state, world, neighbours, status=status, note=note, tracker=tracker,
                         reference=reference)
        dt = 1.0 / self.params.tracking.rate
        v = held_speed(cmd.v, float(slowed.speed(state.t - reference.t0 + dt)), state.v,
                       self.params.limits.a_max, dt)
        return cmd if v == cmd.v else evolve(cmd, v=v)
