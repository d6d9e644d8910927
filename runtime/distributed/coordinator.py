"""The coordinator process (`eflux coordinator SCENARIO --team T`).

It plans with Algorithm 1 (the same Planner as `eflux plan`), publishes the plan and one
reference per robot, watches the team (trackers' liveliness tokens and signed commands,
robot states, contacts), judges the episode with the simulator's own definitions of
success and deadlock, and replans online on a trigger, as the paper's replanning
paragraph says:

1. trigger: a tracker's token disappears (robot failed; also when two trackers serve
   one robot), a new tracker appears (robot joins), an operator asks for a new goal or
   a formation switch, the world restarts;
2. pause: mission `hold`; every tracker brakes to a stop;
3. snapshot: the stopped states, γ_rem and Π_rem (`eflux_core.numerics.replanning`);
4. replan: in full from the team's centroid for a new goal or a new world, over γ_rem
   with the updated team or template otherwise; the new plan starts exactly at the
   stopped positions, so the validator checks the transition into it;
5. publish it with a higher plan id; the team moves again.

Everything it publishes is signed with the team key (`eflux_runtime.distributed.signing`)
and everything it receives verified; refused messages are `security` events. Its mission
state goes out at least every quarter lease, so trackers stop when it falls silent. When
the world falls silent for a lease it holds the team, and resumes when states come back.

Times: the coordinator keeps a mission clock, the world's clock shifted so that it runs
on across restarts of the world (`team_view.TeamView`); plans and references carry world
times.

Everything it sends and receives is an event on the run's bus, so the MCAP recorder
writes it and the Zenoh event publisher forwards it; stage plugins never see the network.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from collections.abc import Callable

import attrs
import numpy as np

from eflux_core.kernel.contracts import Selection
from eflux_core.kernel.errors import ExecutionFailed
from eflux_core.kernel.pipeline import Planner, PlanningResult
from eflux_core.model.execution import Contact
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Problem, Task
from eflux_core.numerics.replanning import Trigger, partial_arrival
from eflux_runtime.distributed.inbox import (
    CommandSent,
    ContactReported,
    ControlAsked,
    SecurityNoted,
    StateArrived,
    TokenChanged,
    TrackerHello,
)
from eflux_runtime.distributed.intake import Intake
from eflux_runtime.distributed.messages import (
    Keys,
    MissionState,
    PlanMessage,
    SecurityNote,
    robot_reference,
)
from eflux_runtime.distributed.mission import (
    CoordinatorOptions,
    MissionOutcome,
    TeamPlan,
    measured_episode,
)
from eflux_runtime.distributed.priority import normal_while, release_heap, settle_heap
from eflux_runtime.distributed.replanner import Replanner
from eflux_runtime.distributed.roster import Roster
from eflux_runtime.distributed.signing import SecurityLog
from eflux_runtime.distributed.team_link import TeamLink
from eflux_runtime.distributed.team_view import TeamView
from eflux_runtime.distributed.transport import Transport
from eflux_runtime.distributed.world_link import EfluxWorldLink, WorldLink


class Coordinator:
    """The mission (plan, publish, pump the inbox, hold, end) over its parts: the team
    view, the roster, the intake and the replanner, each passed what it needs."""

    def __init__(self, problem: Problem, stages: Selection, bus, transport: Transport,
                 keys: Keys, *, options: CoordinatorOptions | None = None,
                 line: Callable[[str], None] = print,
                 progress: Callable[[str, str], None] | None = None,
                 stop: threading.Event | None = None, world: WorldLink | None = None) -> None:
        self.problem = problem
        self.stages = stages
        self.bus = bus
        self.transport = transport
        self.keys = keys
        self.options = options or CoordinatorOptions()
        self.line = line
        self.progress_cb = progress
        self.stop = stop or threading.Event()
        self.world = world or EfluxWorldLink(transport, keys)
        self.link = TeamLink(transport, keys)
        self.inbox: queue.Queue = queue.Queue()
        self.triggers: deque = deque()
        self.plan_id = 0
        self.current: PlanMessage | None = None
        self.team_plan: TeamPlan | None = None
        self.history: list[TeamPlan] = []
        self.mode = "waiting"
        self.mission: MissionState | None = None
        self.first_t0: float | None = None
        self.contacts: list[Contact] = []
        self.failed_contacts: list[Contact] = []  # failed robots' own: not the outcome
        self.ended: tuple[str, str] | None = None
        self.outcome: MissionOutcome | None = None
        self.security = SecurityLog("coordinator", self._on_security)
        self.last_tick = time.monotonic()
        self.view = TeamView()
        self.roster = Roster(self.options.lease, self._say,
                             lambda robot, alive: self.intake.membership(robot, alive))
        self.intake = Intake(problem, self.options, keys, self.view, self.roster, self.link,
                             self.security, self.triggers, self, self.emit, self._say)
        self.replanner = Replanner(problem, self.options, keys, self.view, self.roster,
                                   self.intake, self.triggers, self.stop, self, self.emit,
                                   self._say)

    # ---- wiring -------------------------------------------------------------------------

    def start(self) -> None:
        self.transport.on_refused = self.security.refused
        self.world.start(None, lambda s, w: self.inbox.put(StateArrived(s, w, time.monotonic())))
        self.link.serve_coordinator(self.inbox.put, self.problem.team.robot_ids, time.monotonic)
        threading.Thread(target=self._heartbeat, name="mission-heartbeat", daemon=True).start()

    def emit(self, kind: str, payload, derived: tuple[int, ...] = ()):
        return self.bus.emit(kind, payload, plugin="coordinator", derived_from=derived)

    def send(self, kind: str, payload, derived: tuple[int, ...] = ()):
        self.link.publish(payload)
        return self.emit(kind, payload, derived)

    def _say(self, text: str) -> None:
        self.line(text)  # late: `line` may be replaced after construction

    def _on_security(self, note: SecurityNote) -> None:
        self.inbox.put(SecurityNoted(note))

    def _heartbeat(self) -> None:
        """The mission state again every quarter lease while the main loop lives (a
        coordinator stuck for a lease goes quiet, and the trackers stop)."""
        every = self.options.lease / 4
        while not self.stop.wait(every) and not self.link.closed:
            mission = self.mission
            if mission is None or self.ended is not None:
                continue
            if time.monotonic() - self.last_tick > self.options.lease and mission.mode == "executing":
                continue
            try:
                self.link.publish(mission)
            except Exception:  # noqa: BLE001 - the session is closing
                return

    # ---- the mission --------------------------------------------------------------------

    def run(self) -> MissionOutcome:
        try:
            return self._mission()
        finally:
            release_heap()  # frozen by `publish`

    def _mission(self) -> MissionOutcome:
        began = time.monotonic()
        self.start()
        self.set_mode("waiting")
        self.wait_for_team()
        problem = self.from_where_they_stand()
        first = self.plan(problem)
        self.outcome = MissionOutcome(first=first)
        if not first.admissible or first.timed is None:
            return self.outcome
        self.publish("team", problem, first.timed, problem.team.robot_ids, None, first.path)
        settle_heap()  # the team stands for the plan's lead: now, not while it moves
        for robot in sorted(self.roster.trackers() - set(self.problem.team.robot_ids)):
            self.triggers.append((Trigger("robot_joined", robot=robot), None))
        while self.ended is None:
            if self.stop.is_set():
                self.end("interrupted", "the coordinator was interrupted")
                break
            if self.triggers and self.mode in ("executing", "hold"):
                self.replanner.handle_trigger(*self.triggers.popleft())
                settle_heap()  # held, or a new plan's lead ahead
                continue
            if self.intake.pause is not None and self.ended is None:
                self.replanner.recover()
                continue
            self.pump(0.1)
            self.intake.check_states()
            if self.roster.provisional and not self.roster.recovering():
                self.roster.settle_provisional()
        self.come_to_rest()
        self.finish_episode()
        self.outcome.wall = time.monotonic() - began
        return self.outcome

    def wait_for_team(self) -> None:
        team = self.problem.team.robot_ids
        started = time.monotonic()
        next_note = started + 2.0
        while not self.stop.is_set():
            missing = [r for r in team if r not in self.roster.trackers()]
            silent = [r for r in team if r not in self.view.states]
            if not missing and not silent:
                self.line(f"coordinator: all {len(team)} trackers and robot states are there")
                return
            now = time.monotonic()
            if now >= next_note:
                next_note = now + 5.0
                self.line("coordinator: waiting for " + "; ".join(filter(None, [
                    f"the trackers of {', '.join(missing)} (eflux tracker --team "
                    f"{self.keys.team} --robot ID)" if missing else "",
                    f"the states of {', '.join(silent)} (eflux sim, or the robots' drivers, "
                    f"on {self.keys.state('<id>')})" if silent else ""])))
            limit = self.options.start_timeout
            if limit is not None and now - started > limit:
                raise ExecutionFailed(
                    f"the team did not assemble within {limit:g} s: no tracker for "
                    f"{', '.join(missing) or 'none'}, no state for {', '.join(silent) or 'none'}. "
                    f"Start `eflux tracker --team {self.keys.team} --robot ID` for each robot "
                    f"and `eflux sim` (or the drivers), connected to this coordinator "
                    f"({self.link.describe()}) with the team's keys.")
            self.pump(0.1)
        raise KeyboardInterrupt

    def from_where_they_stand(self, problem: Problem | None = None) -> Problem:
        """The scenario, or, when the robots (real ones, say) are not in the start
        formation, the scenario from where they stand: the plan must start there."""
        problem = problem or self.problem
        team = problem.team.robot_ids
        here = np.array([self.view.states[r].pose[:2] for r in team])
        if np.abs(here - problem.start_positions()).max() <= problem.params.sim.slot_tolerance:
            return problem
        headings = [self.view.states[r].pose[2] for r in team]
        heading = math.atan2(np.mean(np.sin(headings)), np.mean(np.cos(headings)))
        self.line(f"coordinator: the robots are not in the start formation of {problem.name}; "
                  f"planning from where they stand")
        task = Task(start=tuple(here.mean(axis=0)), goal=problem.task.goal, heading=heading,
                    positions={r: tuple(p) for r, p in zip(team, here)})
        return attrs.evolve(problem, task=task)

    def plan(self, problem: Problem, path: CentroidPath | None = None) -> PlanningResult:
        """Algorithm 1, at normal priority (the team stands while it plans)."""
        try:
            with normal_while():
                return Planner(problem, self.stages, self.bus, on_progress=self.progress_cb,
                               path=path).run()
        finally:
            self.last_tick = time.monotonic()  # planning is not standing still

    def publish(self, kind: str, problem: Problem, timed: TimedPlan, robots, trigger,
                path: CentroidPath | None, *, t0: float | None = None) -> PlanMessage:
        """Plan `plan_id + 1`: t0 (mission time) `lead` from now unless given (now: the
        states that came while it planned are taken first; a real-time world went on).
        The heap is settled first, while no tracker follows this plan yet: its full
        collection can stall this process past the trackers' lease on a loaded machine,
        and trackers that hold on their own at different moments are a danger to each
        other (`settle_heap` after the publish is then cheap)."""
        settle_heap()
        self.last_tick = time.monotonic()  # nor is settling before the plan goes out
        self.catch_up()
        self.plan_id += 1
        t0 = self.view.now + self.options.lead if t0 is None else t0
        robots = tuple(robots)
        worlds = {r: self.view.worlds[r] for r in robots if r in self.view.worlds}
        message = PlanMessage(team=self.keys.team, plan_id=self.plan_id, kind=kind,
                              t0=self.view.world_time(t0, robots[0]), robots=robots,
                              problem=problem, timed=timed, trigger=trigger, worlds=worlds)
        self.link.declare(robots)
        trajectory = self.bus.last("trajectory")
        event = self.send("plan_published", message,
                          (trajectory.seq,) if trajectory is not None and kind != "resume" else ())
        for robot in message.robots:
            self.send("reference", robot_reference(self.keys.team, self.plan_id,
                                                   self.view.world_time(t0, robot), robot, timed),
                      (event.seq,))
        self.current = message
        self.intake.plan_published(self.view.now)
        if kind in ("team", "resume"):
            self.team_plan = TeamPlan.for_message(message, path, t0=t0)
            self.history.append(self.team_plan)
            if self.first_t0 is None:
                self.first_t0 = t0
        self.set_mode("executing")
        return message

    def set_mode(self, mode: str, outcome: str = "", message: str = "") -> None:
        self.mode = mode
        self.mission = MissionState(team=self.keys.team, plan_id=self.plan_id, mode=mode,
                                    t=self.view.world_t, outcome=outcome, message=message)
        self.send("mission", self.mission)

    def end(self, outcome: str, message: str) -> None:
        if self.ended is not None:
            return
        cut_off = self.outcome.cut_off if self.outcome is not None else {}
        if outcome == "success" and cut_off and self.current is not None:
            outcome, message = "partial", partial_arrival(self.current.robots, cut_off)
        self.ended = (outcome, message)
        self.set_mode("done", outcome, message)
        self.line(f"coordinator: mission {outcome}: {message}")

    # ---- receiving ----------------------------------------------------------------------

    def pump(self, timeout: float) -> None:
        """Handle what has arrived; return as soon as a trigger is queued, so the team
        is held at once (states keep coming while the world runs)."""
        self.tick()
        try:
            item = self.inbox.get(timeout=timeout)
        except queue.Empty:
            self.tick()
            return
        while item is not None:
            self.tick()  # before each item: a put that blocked makes what came meanwhile provisional
            self.handle(item)
            if self.triggers:
                return
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                item = None

    def catch_up(self) -> None:
        """Handle everything that has arrived, without waiting (triggers only queue)."""
        while True:
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            self.handle(item)

    def tick(self) -> None:
        """Notice that this process itself stood still for a lease (stopped, swapped
        out): what the network said meanwhile about the trackers is then provisional."""
        now = time.monotonic()
        if now - self.last_tick > self.options.lease / 2:  # the links go after about a lease
            self.intake.stalled(now - self.last_tick)
        self.last_tick = now

    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool:
        """Pump until `done`; False at the timeout or when the mission ends, which it does
        here too when the world stays silent for --state-timeout (a hold or a rendezvous
        would otherwise wait out its own timeouts first)."""
        deadline = time.monotonic() + timeout
        while not done():
            if self.ended is not None or self.stop.is_set() or time.monotonic() > deadline:
                return False
            self.pump(0.05)
            self.intake.end_without_states()
        return True

    def handle(self, item) -> None:
        match item:
            case StateArrived(state, world, received):
                self.intake.on_state(state, world, received)
            case CommandSent(command, key, envelope):
                self.intake.on_command(command, key, envelope)
            case TrackerHello(info, key, envelope):
                self.intake.on_hello(info, key, envelope)
            case TokenChanged(robot, session, alive, wall):
                self.roster.on_alive(robot, session, alive, wall)
            case ContactReported(contact) if self.failed_robots_own(contact):
                self.failed_contacts.append(contact)
                self.emit("failed_robot_contact", contact)
                self.line(f"coordinator: the failed {contact.summary()} at "
                          f"({contact.position[0]:.2f}, {contact.position[1]:.2f}): recorded; "
                          f"the survivors go on")
            case ContactReported(contact):
                self.contacts.append(contact)
                self.emit("contact", contact)
                if self.problem.params.sim.stop_on_contact and self.first_t0 is not None:
                    self.end("contact", contact.summary())
            case ControlAsked(request, query, envelope):
                self.intake.on_control(request, query, envelope)
            case SecurityNoted(note):
                self.emit("security", note)
                self.line(f"coordinator: security: {note.summary()}")

    def failed_robots_own(self, contact) -> bool:
        """Whether a contact is a failed robot's own, with an obstacle, the boundary or
        another failed robot (its tracker is gone for good, not provisionally): recorded,
        not the mission's end, which is the survivors' (as in process)."""
        live = self.roster.trackers()
        return self.first_t0 is not None and contact.robot not in live and (
            contact.kind != "robot" or contact.other not in live)

    # ---- the episode --------------------------------------------------------------------

    def come_to_rest(self) -> None:
        """Once the team has arrived, let it brake to a stop (its trackers brake at a_max
        when the mission says done) before the coordinator goes, for at most stop_timeout:
        a team arrives within the slot tolerance still moving, and a launch that stopped
        its trackers then would leave the robots running on their last command. The
        recording ends with the team standing; the episode's samples end at arrival."""
        if self.ended is None or self.ended[0] != "success":
            return
        team = self.problem.team.robot_ids if self.team_plan is None else self.team_plan.robots
        deadline = time.monotonic() + self.options.stop_timeout
        while not self.stop.is_set() and time.monotonic() < deadline:
            latest = [self.view.states.get(r) for r in team]
            if all(s is not None and not s.moving for s in latest):
                return
            try:
                item = self.inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            match item:
                case StateArrived(state, world) if world == self.view.worlds.get(state.robot):
                    self.view.states[state.robot] = state
                    self.emit("robot_state", state)
                case StateArrived():
                    pass
                case _:
                    self.handle(item)

    def finish_episode(self) -> None:
        """The episode's result, metrics and trajectories (`measured_episode`)."""
        self.security.flush()
        while True:  # the last security notes, into the recording
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                break
            if isinstance(item, SecurityNoted):
                self.handle(item)
        result, trajectory, as_episode = measured_episode(
            self.problem, self.ended, self.intake.samples, self.history, self.intake.commands,
            self.contacts, self.first_t0, self.outcome.replans,
            {**self.intake.lag_metrics(), "failed_robot_contacts": float(len(self.failed_contacts))},
            self.view.jumps)
        self.outcome.result, self.outcome.trajectory = result, trajectory
        if as_episode:
            self.emit("episode", result)
