"""What the coordinator takes in: robot states (and the worlds and clocks they come
from), the trackers' commands and tokens, operators' requests; and what it makes of them
(team samples, the episode's judgement, triggers, pauses).

A part of the coordinator, passed what it needs: the team view (`team_view.TeamView`:
states, worlds, the mission clock), the roster (`roster.Roster`: who serves which robot),
the link (to answer operators), the trigger queue it appends to, and the mission
(`Mission`: what it reads of the mission, and the two things it may do to it, end it or
set its mode). It owns the team's samples, the commands, the lags and the pause.

Worlds: a robot whose world changes (the simulator was restarted, a driver's clock went
back) is a `world_restarted` trigger: the team holds and replans in full from the new
world's states.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from eflux_core.model.execution import TeamState
from eflux_core.model.formations import TEMPLATES, count_rule, takes_count
from eflux_core.model.problem import Problem
from eflux_core.numerics.geometry import World
from eflux_core.numerics.replanning import Trigger
from eflux_core.numerics.simulator import arrived
from eflux_runtime.distributed.messages import (
    ControlReply,
    ControlRequest,
    Keys,
    Membership,
    PlanMessage,
    RobotCommand,
    RobotState,
)
from eflux_runtime.distributed.mission import CoordinatorOptions, TeamPlan
from eflux_runtime.distributed.robot_control import SELF_HOLD, SILENT
from eflux_runtime.distributed.roster import Roster
from eflux_runtime.distributed.signing import Refused, SecurityLog
from eflux_runtime.distributed.team_link import TeamLink
from eflux_runtime.distributed.team_view import TeamView

#: A robot whose latest command answers a state this many control periods older than its
#: latest state has missed its commands (a loaded machine): the team holds, then resumes.
BEHIND = 4

#: A trigger and who asked for it (an operator's (query, session); None: the team itself).
Triggers = deque[tuple[Trigger, Any]]


class Mission(Protocol):
    """What the intake reads of the mission, and may do to it (the coordinator)."""

    @property
    def mode(self) -> str: ...
    @property
    def plan_id(self) -> int: ...
    @property
    def first_t0(self) -> float | None: ...
    @property
    def ended(self) -> tuple[str, str] | None: ...
    @property
    def current(self) -> PlanMessage | None: ...
    @property
    def team_plan(self) -> TeamPlan | None: ...
    def end(self, outcome: str, message: str) -> None: ...
    def set_mode(self, mode: str, outcome: str = "", message: str = "") -> None: ...


class Intake:
    """The coordinator's intake: states, commands, tokens and requests in; samples, the
    judgement, triggers and pauses out."""

    def __init__(self, problem: Problem, options: CoordinatorOptions, keys: Keys,
                 view: TeamView, roster: Roster, link: TeamLink, security: SecurityLog,
                 triggers: Triggers, mission: Mission, emit: Callable[..., Any],
                 line: Callable[[str], None]) -> None:
        self.problem, self.options, self.keys = problem, options, keys
        self.view, self.roster, self.link, self.security = view, roster, link, security
        self.triggers, self.mission, self.emit, self.line = triggers, mission, emit, line
        self.samples: list[tuple[float, dict[str, tuple[float, float, float]]]] = []
        self.commands: list[RobotCommand] = []
        self._last_sample = -math.inf
        self._next_report = 0.0
        self.lags: deque[float] = deque(maxlen=200_000)
        self.published_wall = math.inf  # wall time of the latest plan
        self.published_mt = math.inf  # ... and its mission time
        self.pause: str | None = None  # why the team is held outside a trigger
        self.world_silent = False

    def plan_published(self, mission_t: float) -> None:
        """A plan went out now, at mission time `mission_t`."""
        self.published_wall, self.published_mt = time.monotonic(), mission_t

    def take_pause(self) -> str | None:
        """Why the team was held outside a trigger (None: it was not); the pause is over."""
        reason, self.pause = self.pause, None
        return reason

    # ---- states -------------------------------------------------------------------------

    def on_state(self, state: RobotState, world: str, received: float) -> None:
        if self.mission.mode == "executing" and received >= self.published_wall:
            self.lags.append(time.monotonic() - received)  # behind the world while it executes
        robot = state.robot
        if world in self.view.retired or not all(map(math.isfinite, (state.t, *state.pose))):
            return  # a world that was replaced, or nonsense
        mt = self.view.clock(world, state.t, self.mission.first_t0 is not None, self._dt)
        old = self.view.worlds.get(robot)
        if old == world and mt < self.view.state_mt.get(robot, -math.inf) - 1e-9:
            return  # older than what this robot reported already
        if old is not None and old != world:
            self.on_new_world(robot, old, world)
            self.view.moved_worlds.add(robot)
        self.view.take(state, world, mt)
        if self.world_silent:
            self.world_silent = False
            self.line("coordinator: the world speaks again")
        self.emit("robot_state", state)
        if self.mission.first_t0 is None:
            return  # team samples start with the mission, over a settled set of robots
        self.check_answered(robot, mt)
        fresh = {r: s for r, s in self.view.states.items() if self.view.fresh(r)}
        if not fresh:
            return
        t = min(self.view.state_mt[r] for r in fresh)
        if t > self._last_sample + 1e-9:
            self._last_sample = t
            self.sample(t, {r: s.pose for r, s in sorted(fresh.items())})

    @property
    def _dt(self) -> float:
        return 1.0 / self.problem.params.tracking.rate

    def on_new_world(self, robot: str, old: str, world: str) -> None:
        self.view.retired.add(old)
        if world in self.view.restarted:
            return
        self.view.restarted.add(world)
        self.line(f"coordinator: the world of {robot} restarted (world {old} -> {world}); "
                  f"holding the team to replan from the new world's states")
        if self.mission.first_t0 is not None and self.mission.ended is None:
            self.triggers.append((Trigger("world_restarted", robot=robot), None))

    def sample(self, t: float, poses: dict[str, tuple[float, float, float]]) -> None:
        """One sample of the whole team, when every robot has reported since the last."""
        self.emit("team_state", TeamState(t=t, robots=tuple(poses), poses=tuple(poses.values())))
        if self.mission.first_t0 is not None and t >= self.mission.first_t0 - 1e-6 and self.mission.ended is None:
            self.view.jumps += [(r, len(self.samples)) for r in sorted(self.view.moved_worlds & set(poses))]
            self.view.moved_worlds -= set(poses)
            self.samples.append((t, poses))
        if self.mission.mode == "executing" and self.mission.current is not None and \
                self.mission.current.kind in ("team", "resume") and self.mission.ended is None:
            self.judge(t, poses)

    def judge(self, t: float, poses) -> None:
        """Success, deadlock and the time limit, as the simulator defines them."""
        plan, sim = self.mission.team_plan, self.problem.params.sim
        if t < plan.t0 - 1e-9 or any(r not in poses for r in plan.robots):
            return
        p = np.array([poses[r] for r in plan.robots])
        centroid = p[:, :2].mean(axis=0)
        elapsed = t - self.mission.first_t0
        if arrived(p, plan.goal, plan.slots, sim):
            self.mission.end("success", f"the team reached the goal in its nominal formation at "
                                f"t={elapsed:.1f} s")
            return
        stalled = plan.progress.update(t - plan.t0, centroid)
        if stalled >= sim.deadlock_time and self.pause is None:
            # a team held for a pause is not stuck: it resumes on a new plan, or replans
            self.mission.end("deadlock", f"the centroid made no progress for {stalled:.1f} s (at "
                                 f"t={elapsed:.1f} s, {np.linalg.norm(centroid - plan.goal):.2f} m "
                                 f"from the goal)")
        elif elapsed >= sim.time_limit:
            self.mission.end("time_limit", f"the time limit of {sim.time_limit:g} s passed with the "
                                   f"centroid {np.linalg.norm(centroid - plan.goal):.2f} m from the goal")
        elif elapsed >= self._next_report:
            self._next_report = elapsed + self.options.progress_every
            self.line(f"{'execution':>10} . t={elapsed:.0f} s, centroid "
                      f"{np.linalg.norm(centroid - plan.goal):.1f} m from the goal")

    def end_without_states(self) -> bool:
        """Ends the mission when no robot state came for --state-timeout; whether it did."""
        quiet = time.monotonic() - self.view.last_state_wall
        if self.mission.ended is None and quiet > self.options.state_timeout:
            self.mission.end("no_states", f"no robot state arrived for {quiet:.0f} s: the simulator or "
                                  f"the robots' drivers stopped publishing")
            return True
        return False

    def check_states(self) -> None:
        """A world silent for a lease holds the team; for --state-timeout, ends the mission."""
        if self.end_without_states():
            return
        quiet = time.monotonic() - self.view.last_state_wall
        if quiet > self.options.lease and not self.world_silent and self.mission.mode == "executing":
            self.world_silent = True
            self.pause = self.pause or f"the world fell silent for {quiet:.1f} s"
            self.line(f"coordinator: no robot state for {quiet:.1f} s; holding the team")
            self.mission.set_mode("hold")

    def lag_metrics(self) -> dict[str, float]:
        """How far behind the world the coordinator handled its states while the team
        executed (wall time from a state's arrival to its handling)."""
        if not self.lags:
            return {}
        lags = np.array(self.lags)
        return {"coordinator_lag_p99": float(np.percentile(lags, 99)),
                "coordinator_lag_max": float(lags.max())}

    # ---- trackers -----------------------------------------------------------------------

    def check_answered(self, robot: str, mt: float) -> None:
        """Hold the team (then resume) when a robot of the plan has missed its commands."""
        plan, since = self.mission.team_plan, self.published_mt
        if self.mission.mode != "executing" or self.pause is not None or plan is None or \
                robot not in plan.robots or mt < since + 1.0:
            return
        behind = mt - max(self.roster.answered.get(robot, -math.inf), since)
        if behind > BEHIND * self._dt + 1e-6:
            self.pause = (f"the tracker of {robot} fell {behind:.1f} s behind its robot (its "
                          f"commands did not come: a loaded machine?)")
            self.line(f"coordinator: {self.pause}; holding the team, then resuming")

    def on_command(self, cmd: RobotCommand, key: str, envelope) -> None:
        if self.keys.robot_of(key) != cmd.robot:
            return
        if envelope is not None and envelope.sender != "tracker":
            self.security.refused(key, Refused(f"a command sent by a {envelope.sender}",
                                               envelope.sender))
            return
        session = envelope.session if envelope is not None else ""
        self.roster.heard_from(cmd.robot, session,
                               self.view.mission_time(cmd.t, cmd.robot),
                               cmd.plan_id == self.mission.plan_id)
        self.commands.append(cmd)
        self.emit("robot_command", cmd)
        self.roster.commanded(cmd.robot, session)
        if self.mission.mode == "executing" and cmd.plan_id == self.mission.plan_id and self.pause is None and \
                cmd.note.startswith(f"{SELF_HOLD}: {SILENT}"):
            self.pause = f"the tracker of {cmd.robot} held ({cmd.note})"
            self.line(f"coordinator: {self.pause}; holding the team to resume")

    def on_hello(self, info, key: str, envelope) -> None:
        """A tracker's signed NodeInfo: its robots' tokens of that session are genuine."""
        if envelope is None or envelope.sender != "tracker" or envelope.session != info.session \
                or self.keys.session_of(key) != info.session:
            return
        for robot in info.robots:
            self.roster.hello(robot, info.session)

    def membership(self, robot: str, alive: bool) -> None:
        """A robot gained or lost its (one) tracker: the event, and the trigger."""
        self.emit("membership", Membership(robot=robot, alive=alive, t=self.view.world_t))
        if self.mission.first_t0 is None or self.mission.ended is not None:
            return
        team = self.mission.team_plan.robots if self.mission.team_plan is not None else ()
        if not alive and robot in team:
            self.line(f"coordinator: the tracker of {robot} disappeared" if robot not in
                      self.roster.doubled else f"coordinator: {robot} leaves the team")
            self.triggers.append((Trigger("robot_failed", robot=robot), None))
        elif alive and robot not in team:
            self.line(f"coordinator: a tracker for {robot} appeared")
            self.triggers.append((Trigger("robot_joined", robot=robot), None))

    def stalled(self, gap: float) -> None:
        self.roster.stalled()
        if self.mission.first_t0 is not None and self.mission.ended is None:
            self.pause = self.pause or f"the coordinator itself stood still for {gap:.1f} s"
            self.line(f"coordinator: this process stood still for {gap:.1f} s; holding the "
                      f"team, then resuming")

    # ---- operators ----------------------------------------------------------------------

    def on_control(self, request: ControlRequest, query, envelope) -> None:
        self.emit("control_request", request)
        asker = (query, envelope.session if envelope is not None else "")
        why = self.refusal(request)
        if why:
            self.reply(asker, ControlReply(accepted=False, plan_id=0, message=why))
            return
        self.triggers.append((request.trigger(), asker))

    def refusal(self, request: ControlRequest) -> str:
        if self.mission.ended is not None or self.mission.team_plan is None:
            return "no mission is running (it has not started or has ended)"
        problem = self.mission.team_plan.problem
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
        n = len(self.mission.team_plan.robots)
        if not takes_count(name, n):
            return f"the {name} template takes {count_rule(name)} robots; the team has {n}"
        return ""

    def reply(self, asker, reply: ControlReply) -> None:
        """Answer an operator's request (triggers from the team itself have none)."""
        if asker is None:
            return
        query, session = asker
        self.emit("control_reply", reply)
        try:
            self.link.reply(query, reply, to=session)
        except Exception as exc:  # noqa: BLE001 - the asker may be gone
            self.line(f"coordinator: could not answer the request: {exc}")
