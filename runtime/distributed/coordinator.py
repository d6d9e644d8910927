"""The coordinator process (`eflux coordinator SCENARIO --team T`).

It plans with Algorithm 1 (the same Planner as `eflux plan`), publishes the plan and one
reference per robot, watches the team (trackers' liveliness tokens, robot states,
contacts), judges the episode with the simulator's own definitions of success and
deadlock, and replans online on a trigger, as the paper's replanning paragraph says:

1. trigger: a tracker's token disappears (robot failed), a new tracker appears (robot
   joins), an operator asks for a new goal or a formation switch;
2. pause: mission `hold`; every tracker brakes to a stop;
3. snapshot: the stopped states, γ_rem and Π_rem (`eflux_core.numerics.replanning`);
4. replan: in full from the team's centroid for a new goal, over γ_rem with the updated
   team or template otherwise; the new plan starts exactly at the stopped positions, so
   the validator checks the transition into it;
5. publish it with a higher plan id; the team moves again.

A joining robot first drives alone to its rendezvous behind the stopped team (a plan of
kind `rendezvous`), then the team replans with it. A refused request (no admissible
plan for the new goal) resumes the previous plan from where the team stopped.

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
from eflux_core.kernel.errors import ExecutionFailed, PlanningFailed
from eflux_core.kernel.pipeline import Planner, PlanningResult
from eflux_core.model.execution import Contact, TeamState
from eflux_core.model.formations import TEMPLATES, allowed_counts
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Problem, Task
from eflux_core.numerics.geometry import World
from eflux_core.numerics.reference import robot_references
from eflux_core.numerics.replanning import (
    Snapshot,
    Trigger,
    rendezvous,
    rendezvous_problem,
    replanning_problems,
    resized_team,
    take_snapshot,
)
from eflux_core.numerics.simulator import arrived
from eflux_runtime.distributed.messages import (
    ControlReply,
    ControlRequest,
    Keys,
    Membership,
    MissionState,
    PlanMessage,
    RobotCommand,
    RobotState,
    robot_reference,
)
from eflux_runtime.distributed.mission import (
    CoordinatorOptions,
    MissionOutcome,
    Replan,
    TeamPlan,
    measured_episode,
)
from eflux_runtime.distributed.transport import Transport

#: A robot whose latest state is older than this (world time) is not waited for.
STALE = 1.0


class Coordinator:
    def __init__(self, problem: Problem, stages: Selection, bus, transport: Transport,
                 keys: Keys, *, options: CoordinatorOptions | None = None,
                 line: Callable[[str], None] = print,
                 progress: Callable[[str, str], None] | None = None,
                 stop: threading.Event | None = None) -> None:
        self.problem = problem
        self.stages = stages
        self.bus = bus
        self.transport = transport
        self.keys = keys
        self.options = options or CoordinatorOptions()
        self.line = line
        self.progress_cb = progress
        self.stop = stop or threading.Event()
        self.inbox: queue.Queue = queue.Queue()
        self.states: dict[str, RobotState] = {}
        self.alive: set[str] = set()
        self.triggers: deque = deque()
        self.plan_id = 0
        self.current: PlanMessage | None = None
        self.team_plan: TeamPlan | None = None
        self.history: list[TeamPlan] = []
        self.mode = "waiting"
        self.world_t = 0.0
        self.first_t0: float | None = None
        self.samples: list[tuple[float, dict[str, tuple[float, float, float]]]] = []
        self._last_sample = -math.inf
        self._next_report = 0.0
        self.commands: list[RobotCommand] = []
        self.contacts: list[Contact] = []
        self.ended: tuple[str, str] | None = None
        self.last_state_wall = time.monotonic()
        self.noticed: dict[str, float] = {}  # robot -> wall time its token went
        self.outcome: MissionOutcome | None = None

    # ---- wiring -------------------------------------------------------------------------

    def start(self) -> None:
        put, k, t = self.inbox.put, self.keys, self.transport
        t.subscribe(k.state("*"), RobotState, lambda m, key: put(("state", m, key)))
        t.subscribe(k.cmd("*"), RobotCommand, lambda m, key: put(("cmd", m, key)))
        t.subscribe(k.contact, Contact, lambda m, key: put(("contact", m)))
        t.watch(k.alive("*"), lambda key, alive: put(("alive", k.robot_of(key), alive, time.monotonic())))
        for kind in ("goal", "formation"):
            t.queryable(k.control(kind), ControlRequest, lambda m, q: put(("control", m, q)))
        t.token(k.node("coordinator"))

    def emit(self, kind: str, payload, derived: tuple[int, ...] = ()):
        return self.bus.emit(kind, payload, plugin="coordinator", derived_from=derived)

    def send(self, key: str, kind: str, payload, derived: tuple[int, ...] = ()):
        self.transport.put(key, payload)
        return self.emit(kind, payload, derived)

    # ---- the mission --------------------------------------------------------------------

    def run(self) -> MissionOutcome:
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
        for robot in sorted(self.alive - set(self.problem.team.robot_ids)):
            self.triggers.append((Trigger("robot_joined", robot=robot), None))
        while self.ended is None:
            if self.stop.is_set():
                self.end("interrupted", "the coordinator was interrupted")
                break
            if self.triggers and self.mode == "executing":
                self.handle_trigger(*self.triggers.popleft())
                continue
            self.pump(0.1)
            self.check_states()
        self.finish_episode()
        self.outcome.wall = time.monotonic() - began
        return self.outcome

    def wait_for_team(self) -> None:
        team = self.problem.team.robot_ids
        started = time.monotonic()
        next_note = started + 2.0
        while not self.stop.is_set():
            missing = [r for r in team if r not in self.alive]
            silent = [r for r in team if r not in self.states]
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
                    f"({self.transport.options.describe()}).")
            self.pump(0.1)
        raise KeyboardInterrupt

    def from_where_they_stand(self) -> Problem:
        """The scenario, or, when the robots (real ones, say) are not in the start
        formation, the scenario from where they stand: the plan must start there."""
        problem = self.problem
        team = problem.team.robot_ids
        here = np.array([self.states[r].pose[:2] for r in team])
        if np.abs(here - problem.start_positions()).max() <= problem.params.sim.slot_tolerance:
            return problem
        headings = [self.states[r].pose[2] for r in team]
        heading = math.atan2(np.mean(np.sin(headings)), np.mean(np.cos(headings)))
        self.line(f"coordinator: the robots are not in the start formation of {problem.name}; "
                  f"planning from where they stand")
        task = Task(start=tuple(here.mean(axis=0)), goal=problem.task.goal, heading=heading,
                    positions={r: tuple(p) for r, p in zip(team, here)})
        return attrs.evolve(problem, task=task)

    def plan(self, problem: Problem, path: CentroidPath | None = None) -> PlanningResult:
        return Planner(problem, self.stages, self.bus, on_progress=self.progress_cb,
                       path=path).run()

    def publish(self, kind: str, problem: Problem, timed: TimedPlan, robots, trigger,
                path: CentroidPath | None, *, t0: float | None = None) -> PlanMessage:
        self.plan_id += 1
        t0 = self.world_t + self.options.lead if t0 is None else t0
        message = PlanMessage(team=self.keys.team, plan_id=self.plan_id, kind=kind, t0=t0,
                              robots=tuple(robots), problem=problem, timed=timed,
                              trigger=trigger)
        trajectory = self.bus.last("trajectory")
        event = self.send(self.keys.plan, "plan_published", message,
                          (trajectory.seq,) if trajectory is not None and kind != "resume" else ())
        for robot in message.robots:
            self.send(self.keys.reference(robot), "reference",
                      robot_reference(self.keys.team, self.plan_id, t0, robot, timed),
                      (event.seq,))
        self.current = message
        if kind in ("team", "resume"):
            self.team_plan = TeamPlan.for_message(message, path)
            self.history.append(self.team_plan)
            if self.first_t0 is None:
                self.first_t0 = t0
        self.set_mode("executing")
        return message

    def set_mode(self, mode: str, outcome: str = "", message: str = "") -> None:
        self.mode = mode
        self.send(self.keys.mission, "mission", MissionState(
            team=self.keys.team, plan_id=self.plan_id, mode=mode, t=self.world_t,
            outcome=outcome, message=message))

    def end(self, outcome: str, message: str) -> None:
        if self.ended is not None:
            return
        self.ended = (outcome, message)
        self.set_mode("done", outcome, message)
        self.line(f"coordinator: mission {outcome}: {message}")

    # ---- receiving ----------------------------------------------------------------------

    def pump(self, timeout: float) -> None:
        """Handle what has arrived; return as soon as a trigger is queued, so the team
        is held at once (states keep coming while the world runs)."""
        try:
            item = self.inbox.get(timeout=timeout)
        except queue.Empty:
            return
        while item is not None:
            self.handle(item)
            if self.triggers:
                return
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                item = None

    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not done():
            if self.ended is not None or self.stop.is_set() or time.monotonic() > deadline:
                return False
            self.pump(0.05)
        return True

    def handle(self, item) -> None:
        kind = item[0]
        if kind == "state":
            self.on_state(item[1], item[2])
        elif kind == "cmd":
            if self.keys.robot_of(item[2]) == item[1].robot:
                self.commands.append(item[1])
                self.emit("robot_command", item[1])
        elif kind == "alive":
            self.on_alive(item[1], item[2], item[3])
        elif kind == "contact":
            self.contacts.append(item[1])
            self.emit("contact", item[1])
            if self.problem.params.sim.stop_on_contact and self.first_t0 is not None:
                self.end("contact", item[1].summary())
        elif kind == "control":
            self.on_control(item[1], item[2])

    def on_state(self, state: RobotState, key: str) -> None:
        if self.keys.robot_of(key) != state.robot:
            return
        self.emit("robot_state", state)
        self.states[state.robot] = state
        self.world_t = max(self.world_t, state.t)
        self.last_state_wall = time.monotonic()
        if self.first_t0 is None:
            return  # team samples start with the mission, over a settled set of robots
        fresh = {r: s for r, s in self.states.items() if self.world_t - s.t <= STALE}
        t = min(s.t for s in fresh.values())
        if t > self._last_sample + 1e-9:
            self._last_sample = t
            self.sample(t, {r: s.pose for r, s in sorted(fresh.items())})

    def sample(self, t: float, poses: dict[str, tuple[float, float, float]]) -> None:
        """One sample of the whole team, when every robot has reported since the last."""
        self.emit("team_state", TeamState(t=t, robots=tuple(poses), poses=tuple(poses.values())))
        if self.first_t0 is not None and t >= self.first_t0 - 1e-6 and self.ended is None:
            self.samples.append((t, poses))
        if self.mode == "executing" and self.current is not None and \
                self.current.kind in ("team", "resume") and self.ended is None:
            self.judge(t, poses)

    def judge(self, t: float, poses) -> None:
        """Success, deadlock and the time limit, as the simulator defines them."""
        plan, sim = self.team_plan, self.problem.params.sim
        if t < plan.t0 - 1e-9 or any(r not in poses for r in plan.robots):
            return
        p = np.array([poses[r] for r in plan.robots])
        centroid = p[:, :2].mean(axis=0)
        elapsed = t - self.first_t0
        if arrived(p, plan.goal, plan.slots, sim):
            self.end("success", f"the team reached the goal in its nominal formation at "
                                f"t={elapsed:.1f} s")
            return
        stalled = plan.progress.update(t - plan.t0, centroid)
        if stalled >= sim.deadlock_time:
            self.end("deadlock", f"the centroid made no progress for {stalled:.1f} s (at "
                                 f"t={elapsed:.1f} s, {np.linalg.norm(centroid - plan.goal):.2f} m "
                                 f"from the goal)")
        elif elapsed >= sim.time_limit:
            self.end("time_limit", f"the time limit of {sim.time_limit:g} s passed with the "
                                   f"centroid {np.linalg.norm(centroid - plan.goal):.2f} m from the goal")
        elif elapsed >= self._next_report:
            self._next_report = elapsed + self.options.progress_every
            self.line(f"{'execution':>10} . t={elapsed:.0f} s, centroid "
                      f"{np.linalg.norm(centroid - plan.goal):.1f} m from the goal")

    def on_alive(self, robot: str, alive: bool, wall: float) -> None:
        if alive == (robot in self.alive):
            return
        (self.alive.add if alive else self.alive.discard)(robot)
        self.emit("membership", Membership(robot=robot, alive=alive, t=self.world_t))
        if self.first_t0 is None:
            return
        team = self.team_plan.robots if self.team_plan is not None else ()
        if not alive and robot in team:
            self.noticed[robot] = wall
            self.line(f"coordinator: the tracker of {robot} disappeared")
            self.triggers.append((Trigger("robot_failed", robot=robot), None))
        elif alive and robot not in team:
            self.line(f"coordinator: a tracker for {robot} appeared")
            self.triggers.append((Trigger("robot_joined", robot=robot), None))

    def on_control(self, request: ControlRequest, query) -> None:
        self.emit("control_request", request)
        why = self.refusal(request)
        if why:
            self.reply(query, ControlReply(accepted=False, plan_id=0, message=why))
            return
        self.triggers.append((request.trigger(), query))

    def refusal(self, request: ControlRequest) -> str:
        if self.ended is not None or self.team_plan is None:
            return "no mission is running (it has not started or has ended)"
        problem = self.team_plan.problem
        if request.kind == "goal":
            if request.goal is None:
                return "a goal request needs a goal [x, y]"
            world = World(problem.workspace, problem.obstacles)
            clearance, _ = world.clearance(np.array([request.goal]))
            if clearance[0] < problem.team.clearance:
                return (f"the goal {request.goal} is outside the workspace or closer than "
                        f"r+δ = {problem.team.clearance:.2f} m to an obstacle or the boundary")
            return ""
        name = request.formation or ""
        if name not in TEMPLATES:
            return f"unknown formation {name!r}; the templates are {', '.join(TEMPLATES)}"
        counts = allowed_counts(name)
        n = len(self.team_plan.robots)
        if counts is not None and n not in counts:
            return (f"the {name} template takes {' or '.join(map(str, counts))} robots; the "
                    f"team has {n}")
        return ""

    def reply(self, query, reply: ControlReply) -> None:
        """Answer an operator's request (triggers from the team itself have none)."""
        if query is not None:
            self.emit("control_reply", reply)
            try:
                self.transport.reply(query, reply)
            except Exception as exc:  # noqa: BLE001 - the asker may be gone
                self.line(f"coordinator: could not answer the request: {exc}")

    def check_states(self) -> None:
        quiet = time.monotonic() - self.last_state_wall
        if self.ended is None and quiet > self.options.state_timeout:
            self.end("no_states", f"no robot state arrived for {quiet:.0f} s: the simulator or "
                                  f"the robots' drivers stopped publishing")

    # ---- replanning ---------------------------------------------------------------------

    def handle_trigger(self, trigger: Trigger, query) -> None:
        began = self.noticed.pop(trigger.robot, None) if trigger.kind == "robot_failed" else None
        began = began or time.monotonic()
        team = self.team_plan
        if trigger.kind == "robot_joined" and (trigger.robot in team.robots or
                                               trigger.robot not in self.alive):
            return  # it left again, or is a member already
        trigger_event = self.emit("trigger", trigger)
        self.line(f"coordinator: trigger: {trigger.summary()}; holding the team")
        involved = set(team.robots) | set(self.current.robots)
        if trigger.robot is not None and trigger.robot in self.states:
            involved.add(trigger.robot)
        poses = self.hold(involved)
        if poses is None:
            return
        t_plan = max(self.world_t - team.t0, 0.0)
        if trigger.kind == "robot_joined":
            self.join(trigger, query, poses, t_plan, trigger_event.seq, began)
            return
        snapshot = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        snap_event = self.emit("snapshot", snapshot, (trigger_event.seq,))
        if trigger.kind == "robot_failed" and len(team.robots) <= 1:
            self.end("no_admissible_plan", f"{trigger.summary()} and no robot is left")
            return
        done = self.replan(team.problem, snapshot, snap_event.seq, began, query)
        if not done:
            if trigger.kind == "robot_failed":
                self.end("no_admissible_plan",
                         f"no admissible plan for the team without {trigger.robot} from where "
                         f"it stopped (t={t_plan:.1f} s of plan {team.message.plan_id}); a "
                         f"failure inside a narrow region or between split subgroups may leave "
                         f"no room to re-form")
            else:
                self.refuse(query, f"no admissible plan for {trigger.summary()} from where the "
                                   f"team stopped; resuming plan {team.message.plan_id}")

    def hold(self, involved: set[str]) -> dict[str, tuple[float, float, float]] | None:
        """Stop the team; the stopped poses of the involved robots (None: the mission ended)."""
        self.set_mode("hold")
        since = self.world_t

        def stopped() -> bool:
            return all(r in self.states and self.states[r].t >= since and
                       not self.states[r].moving for r in involved
                       if r in self.states and self.world_t - self.states[r].t <= STALE)

        if not self.wait_until(stopped, self.options.stop_timeout):
            if self.ended is not None or self.stop.is_set():
                return None
            self.line(f"coordinator: the team did not stop within {self.options.stop_timeout:g} s; "
                      f"replanning from the latest states")
        return {r: self.states[r].pose for r in involved if r in self.states}

    def replan(self, problem: Problem, snapshot: Snapshot, parent: int, began: float,
               query) -> bool:
        for candidate, path in replanning_problems(problem, snapshot):
            try:
                result = self.plan(candidate, path)
            except (PlanningFailed, ValueError) as exc:
                self.line(f"coordinator: a replanning candidate failed: {getattr(exc, 'message', exc)}")
                continue
            if result.admissible and result.timed is not None:
                message = self.publish("team", candidate, result.timed, candidate.team.robot_ids,
                                       snapshot.trigger, result.path)
                self.outcome.replans.append(Replan(
                    trigger=snapshot.trigger, t=self.world_t - (self.first_t0 or 0.0),
                    plan_id=message.plan_id, robots=len(message.robots),
                    formation=candidate.team.formation.name, seconds=time.monotonic() - began))
                self.reply(query, ControlReply(accepted=True, plan_id=message.plan_id,
                                               message=message.summary()))
                return True
        return False

    def refuse(self, query, why: str) -> None:
        self.outcome.refused.append(why)
        self.line(f"coordinator: refused: {why}")
        self.reply(query, ControlReply(accepted=False, plan_id=0, message=why))
        self.resume()

    def resume(self) -> None:
        """Continue the team plan from where the team stands: its t0 moved so that the
        reference is at its point nearest to the stopped robots."""
        team = self.team_plan
        refs = robot_references(team.timed)
        here = np.array([self.states[r].pose[:2] for r in team.robots])
        grid = np.arange(0.0, team.timed.duration + 1e-9, 0.05)
        ahead = np.stack([refs[r].position(grid) for r in team.robots], axis=1)  # (G, N, 2)
        tau = float(grid[np.argmin(np.linalg.norm(ahead - here, axis=-1).mean(axis=1))])
        self.publish("resume", team.problem, team.timed, team.robots, None, team.path,
                     t0=self.world_t + self.options.lead - tau)

    def join(self, trigger: Trigger, query, poses, t_plan: float, parent: int,
             began: float) -> None:
        robot, team = trigger.robot, self.team_plan
        if robot not in self.states and not self.wait_until(lambda: robot in self.states, 5.0):
            self.refuse(query, f"a tracker for {robot} appeared but no state of {robot} is "
                               f"published on {self.keys.state(robot)}")
            return
        poses[robot] = self.states[robot].pose
        # a robot that failed earlier and comes back is no obstacle any more
        base = attrs.evolve(team.problem, obstacles=tuple(
            o for o in team.problem.obstacles if o.id != f"failed-{robot}"))
        first = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        first_event = self.emit("snapshot", first, (parent,))
        bigger = resized_team(base.team, list(team.robots) + [robot])
        meet = rendezvous(bigger, first, robot)
        sub = rendezvous_problem(base, poses, robot, meet)
        try:
            result = self.plan(sub)
        except PlanningFailed as exc:
            result = None
            self.line(f"coordinator: no path for {robot} to the team: {exc.message}")
        if result is None or not result.admissible or result.timed is None:
            self.refuse(query, f"{robot} cannot reach its rendezvous {tuple(round(v, 2) for v in meet)} "
                               f"behind the team")
            return
        message = self.publish("rendezvous", sub, result.timed, (robot,), trigger, result.path)
        goal = np.asarray(meet)
        end_t = message.t0 + result.timed.duration
        tolerance = self.problem.params.sim.slot_tolerance

        def met() -> bool:
            s = self.states.get(robot)
            return robot not in self.alive or (
                s is not None and s.t >= end_t and not s.moving and
                np.linalg.norm(np.array(s.pose[:2]) - goal) <= tolerance)

        if not self.wait_until(met, self.options.join_timeout) or robot not in self.alive:
            if self.ended is None:
                self.refuse(query, f"{robot} did not reach its rendezvous (its tracker "
                                   f"{'left' if robot not in self.alive else 'was too slow'})")
            return
        poses = self.hold(set(team.robots) | {robot})
        if poses is None:
            return
        snapshot = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        snap_event = self.emit("snapshot", snapshot, (first_event.seq,))
        if not self.replan(base, snapshot, snap_event.seq, began, query):
            self.refuse(query, f"no admissible plan for the team with {robot}; resuming without it")

    # ---- the episode --------------------------------------------------------------------

    def finish_episode(self) -> None:
        """The episode's result, metrics and trajectories (`measured_episode`)."""
        result, trajectory, as_episode = measured_episode(
            self.problem, self.ended, self.samples, self.history, self.commands, self.contacts,
            self.first_t0, self.outcome.replans)
        self.outcome.result, self.outcome.trajectory = result, trajectory
        if as_episode:
            self.emit("episode", result)
