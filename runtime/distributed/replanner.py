"""The coordinator's online replanning: on a trigger, hold the team, take the snapshot,
replan, publish; a joining robot's rendezvous; the `resume` plan after a refused request
or a pause; the full replan after the world restarted.

A part of the coordinator, passed what it needs: the team view and the roster (read),
the intake (its pause, its answers to operators), the trigger queue, and the mission
(`Steering`: plan, publish, hold and end it, wait on the inbox). It owns the wait for a
silent tracker (`silent_since`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import attrs
import numpy as np

from eflux_core.kernel.errors import PlanningFailed
from eflux_core.kernel.pipeline import PlanningResult
from eflux_core.model.path import CentroidPath
from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Obstacle, Problem
from eflux_core.numerics.reference import robot_references
from eflux_core.numerics.replanning import (
    Snapshot,
    Trigger,
    cut_off,
    no_way_through,
    rendezvous,
    rendezvous_problem,
    replanning_problems,
    resized_team,
    take_snapshot,
    without_robots,
)
from eflux_runtime.distributed.intake import BEHIND, Intake, Mission, Triggers
from eflux_runtime.distributed.messages import ControlReply, Keys, PlanMessage
from eflux_runtime.distributed.mission import CoordinatorOptions, MissionOutcome, Replan
from eflux_runtime.distributed.roster import Roster
from eflux_runtime.distributed.team_view import STALE, TeamView

#: Rendezvous plans a joining robot gets before the team goes on without it.
RENDEZVOUS_TRIES = 3
#: World time past a rendezvous plan's end after which the robot has missed it.
RENDEZVOUS_SLACK = 3.0


class Steering(Mission, Protocol):
    """What the replanner does to the mission (the coordinator), beyond the intake's."""

    @property
    def outcome(self) -> MissionOutcome | None: ...
    def plan(self, problem: Problem, path: CentroidPath | None = None) -> PlanningResult: ...
    def publish(self, kind: str, problem: Problem, timed: TimedPlan, robots: Iterable[str],
                trigger: Trigger | None, path: CentroidPath | None, *,
                t0: float | None = None) -> PlanMessage: ...
    def wait_until(self, done: Callable[[], bool], timeout: float) -> bool: ...
    def pump(self, timeout: float) -> None: ...


class Replanner:
    """Replanning steps of the coordinator."""

    def __init__(self, problem: Problem, options: CoordinatorOptions, keys: Keys,
                 view: TeamView, roster: Roster, intake: Intake, triggers: Triggers,
                 stop: threading.Event, mission: Steering, emit: Callable[..., Any],
                 line: Callable[[str], None]) -> None:
        self.problem, self.options, self.keys = problem, options, keys
        self.view, self.roster, self.intake, self.triggers = view, roster, intake, triggers
        self.stop, self.mission, self.emit, self.line = stop, mission, emit, line
        self.silent_since: float | None = None  # wall time a live tracker went unanswering

    def handle_trigger(self, trigger: Trigger, asker) -> None:
        began = self.roster.noticed.pop(trigger.robot, None) if trigger.kind == "robot_failed" else None
        began = began or time.monotonic()
        team = self.mission.team_plan
        if trigger.kind == "robot_joined" and (trigger.robot in team.robots or
                                               trigger.robot not in self.roster.trackers()):
            return  # it left again, or is a member already
        if trigger.kind == "robot_failed" and (trigger.robot not in team.robots or
                                               trigger.robot in self.roster.trackers()):
            return  # it left the team already, or its tracker is back (a link that flapped)
        trigger_event = self.emit("trigger", trigger)
        self.line(f"coordinator: trigger: {trigger.summary()}; holding the team")
        self.intake.pause = None
        involved = set(team.robots) | set(self.mission.current.robots)
        if trigger.robot is not None and trigger.robot in self.view.states:
            involved.add(trigger.robot)
        poses = self.hold(involved)
        if poses is None:
            return
        t_plan = max(self.view.now - team.t0, 0.0)
        if trigger.kind == "robot_joined":
            self.join(trigger, asker, poses, t_plan, trigger_event.seq, began)
            return
        base = self.new_world_problem(team.problem) if trigger.kind == "world_restarted" \
            else team.problem
        together = self.failed_together(trigger, team.robots, poses)
        if together:  # one tracker process served them all, say: one replan for them all
            base, poses = without_robots(base, together, poses)
            self.line(f"coordinator: {', '.join(together)} failed with {trigger.robot}; "
                      f"they stand as obstacles too")
        left = [r for r in team.robots if r in poses and r != trigger.robot]
        if not left or (trigger.kind == "robot_failed" and len(team.robots) <= 1):
            self.mission.end("no_admissible_plan", f"{trigger.summary()} and no robot of the team is "
                                           f"left with a tracker and a state")
            return
        snapshot = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        stuck = cut_off(base, snapshot)
        if stuck and len(stuck) < len(left):  # some can go on: a partial arrival
            self.mission.outcome.cut_off.update(
                dict.fromkeys(stuck, no_way_through(base, snapshot) or "cut off"))
            self.line(f"coordinator: {', '.join(stuck)} cannot reach the goal and hold where "
                      f"{'it stands' if len(stuck) == 1 else 'they stand'}; the others go on")
            base, poses = without_robots(base, stuck, poses)
            snapshot = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        snap_event = self.emit("snapshot", snapshot, (trigger_event.seq,))
        if self.replan(base, snapshot, snap_event.seq, began, asker):
            return
        if trigger.kind == "robot_failed":
            self.mission.end("no_admissible_plan",
                     f"no admissible plan for the team without "
                     f"{', '.join([trigger.robot, *together])} from where "
                     f"it stopped (t={t_plan:.1f} s of plan {team.message.plan_id}); a "
                     f"failure inside a narrow region or between split subgroups may leave "
                     f"no room to re-form")
        elif trigger.kind == "world_restarted":
            self.mission.end("no_admissible_plan", "no admissible plan from where the robots stand "
                                           "in the restarted world")
        else:
            self.refuse(asker, f"no admissible plan for {trigger.summary()} from where the "
                               f"team stopped; resuming plan {team.message.plan_id}")

    def failed_together(self, trigger: Trigger, robots: Iterable[str], poses) -> list[str]:
        """The team's other robots whose tracker has gone too by the time the team stood
        (their own robot_failed triggers queued behind this one): replanning for the
        team without the trigger's robot alone would plan for robots nobody drives."""
        if trigger.kind != "robot_failed":
            return []
        queued = {t.robot for t, _ in self.triggers if t.kind == "robot_failed"}
        live = self.roster.trackers()
        return [r for r in robots if r != trigger.robot and r in queued and r not in live
                and r in poses]

    def hold(self, involved: set[str]) -> dict[str, tuple[float, float, float]] | None:
        """Stop the team; the stopped poses of the involved robots (None: the mission ended)."""
        self.mission.set_mode("hold")
        since = self.view.now

        # every robot's pose comes from a state sent since the hold, stale ones too: states
        # lost while this process stood still leave a robot's latest state seconds old,
        # wherever the robot is by now. Not waited for: a failed robot (no tracker) last
        # seen at rest, which nothing commands to move (its driver may have gone with it)
        driven = self.roster.driven()
        waited_for = sorted(r for r in involved if r in self.view.states and
                            (r in driven or self.view.states[r].moving))

        def stopped() -> bool:
            return all(self.view.state_mt[r] >= since and not self.view.states[r].moving
                       for r in waited_for)

        if not self.mission.wait_until(stopped, self.options.stop_timeout):
            if self.mission.ended is not None or self.stop.is_set():
                return None
            unknown = [r for r in waited_for if self.view.state_mt[r] < since]
            where = f" ({', '.join(unknown)} sent none since)" if unknown else ""
            self.line(f"coordinator: the team did not stop within {self.options.stop_timeout:g} s"
                      f"{where}; replanning from the latest states")
        return {r: self.view.states[r].pose for r in involved if r in self.view.states}

    def replan(self, problem: Problem, snapshot: Snapshot, parent: int, began: float,
               asker) -> bool:
        for candidate, path in replanning_problems(problem, snapshot):
            try:
                result = self.mission.plan(candidate, path)
            except (PlanningFailed, ValueError, MemoryError) as exc:
                why = "it ran out of memory" if isinstance(exc, MemoryError) else \
                    getattr(exc, "message", exc)
                self.line(f"coordinator: a replanning candidate failed: {why}")
                continue
            if result.admissible and result.timed is not None:
                message = self.mission.publish("team", candidate, result.timed, candidate.team.robot_ids,
                                       snapshot.trigger, result.path)
                self.mission.outcome.replans.append(Replan(
                    trigger=snapshot.trigger, t=self.view.now - (self.mission.first_t0 or 0.0),
                    plan_id=message.plan_id, robots=len(message.robots),
                    formation=candidate.team.formation.name, seconds=time.monotonic() - began))
                self.intake.reply(asker, ControlReply(accepted=True, plan_id=message.plan_id,
                                               message=message.summary()))
                return True
        return False

    def new_world_problem(self, problem: Problem) -> Problem:
        """The team's problem in a restarted world: the robots that are not in the team
        are obstacles where the new world has them (the failed ones of the old world
        stood elsewhere)."""
        team = set(problem.team.robot_ids)
        r = problem.team.robot_radius
        kept = tuple(o for o in problem.obstacles if not o.id.startswith("failed-"))
        others = tuple(Obstacle.from_circle(f"failed-{rid}", s.pose[:2], r)
                       for rid, s in sorted(self.view.states.items())
                       if rid not in team and self.view.now - self.view.state_mt[rid] <= STALE)
        return attrs.evolve(problem, obstacles=kept + others)

    def refuse(self, asker, why: str) -> None:
        self.mission.outcome.refused.append(why)
        self.line(f"coordinator: refused: {why}")
        self.intake.reply(asker, ControlReply(accepted=False, plan_id=0, message=why))
        self.resume()

    def resume(self) -> None:
        """Continue the team plan from where the team stands: its t0 moved so that the
        reference is at its point nearest to the stopped robots."""
        team = self.mission.team_plan
        refs = robot_references(team.timed)
        here = np.array([self.view.states[r].pose[:2] for r in team.robots])
        grid = np.arange(0.0, team.timed.duration + 1e-9, 0.05)
        ahead = np.stack([refs[r].position(grid) for r in team.robots], axis=1)  # (G, N, 2)
        tau = float(grid[np.argmin(np.linalg.norm(ahead - here, axis=-1).mean(axis=1))])
        self.mission.publish("resume", team.problem, team.timed, team.robots, None, team.path,
                     t0=self.view.now + self.options.lead - tau)

    def recover(self) -> None:
        """After a pause (the world or this process stood still, a tracker held on its
        own): once the world speaks and the trackers are back, stop the team where it is
        and resume the plan."""
        if self.intake.world_silent or self.roster.recovering():
            self.mission.pump(0.1)
            self.intake.check_states()
            if self.roster.provisional and not self.roster.recovering():
                # a tracker whose token went while this process stood still is gone,
                # whether or not the world speaks: settled here, its trigger is not held
                # up until the world comes back
                self.roster.settle_provisional()
            return
        if self.mission.mode != "hold":
            self.mission.set_mode("hold")
        self.roster.settle_provisional()
        if self.triggers:
            return
        team = self.mission.team_plan
        behind = BEHIND / self.problem.params.tracking.rate
        if any(r not in self.view.states or self.view.now - self.view.state_mt[r] > STALE or
               self.view.now - self.roster.heard.get(r, -math.inf) > behind for r in team.robots):
            self.mission.pump(0.1)  # a robot without states, or whose tracker does not answer yet
            self.intake.check_states()
            self.give_up_on_silent(team.robots, behind)
            return
        self.silent_since = None
        reason = self.intake.take_pause()
        if self.hold(set(team.robots)) is None:
            return
        self.line(f"coordinator: resuming plan {team.message.plan_id} after the pause ({reason})")
        self.resume()

    def give_up_on_silent(self, robots, behind: float) -> None:
        """A robot whose states come but whose tracker, its token alive, has answered none
        of them for answer_timeout (a tracker stuck inside, not gone) is taken for failed,
        as if the token had gone: the team replans without it, and it stands where the
        world braked it, as an obstacle; should the tracker speak again, it joins.
        Otherwise the team would hold for as long as the token lives."""
        live = self.roster.trackers()
        silent = [r for r in robots if r in self.view.states and r in live and
                  self.view.now - self.view.state_mt[r] <= STALE and
                  self.view.now - self.roster.heard.get(r, -math.inf) > behind]
        if not silent:
            self.silent_since = None
            return
        now = time.monotonic()
        if self.silent_since is None:
            self.silent_since = now
        if now - self.silent_since < self.options.answer_timeout:
            return
        self.silent_since = None
        for robot in silent:
            self.line(f"coordinator: the tracker of {robot} is alive but has not answered its "
                      f"robot for {self.options.answer_timeout:g} s; taking {robot} for failed")
            for session in sorted(self.roster.confirmed.get(robot, set())):
                self.roster.drop_tracker(robot, session, now)

    def go_to_rendezvous(self, base: Problem, poses, robot: str, meet, trigger: Trigger) -> str:
        """One rendezvous plan for `robot` from where it stands to `meet`, followed until it
        is there ('met'), the world's clock has run RENDEZVOUS_SLACK past the plan's end
        without it ('missed': a loaded machine, a hold), the world stood still for the
        join timeout ('stuck'), its tracker left ('gone') or the mission ended."""
        sub = rendezvous_problem(base, poses, robot, meet)
        try:
            result = self.mission.plan(sub)
        except PlanningFailed as exc:
            result = None
            self.line(f"coordinator: no path for {robot} to the team: {exc.message}")
        if result is None or not result.admissible or result.timed is None:
            return "no path"
        t0 = self.view.now + self.options.lead
        self.mission.publish("rendezvous", sub, result.timed, (robot,), trigger, result.path, t0=t0)
        goal = np.asarray(meet)
        end_t = t0 + result.timed.duration
        tolerance = self.problem.params.sim.slot_tolerance

        def there() -> bool:
            s = self.view.states.get(robot)
            return s is not None and self.view.state_mt[robot] >= end_t and not s.moving and \
                np.linalg.norm(np.array(s.pose[:2]) - goal) <= tolerance

        def over() -> bool:
            return robot not in self.roster.trackers() or there() or self.view.now > end_t + RENDEZVOUS_SLACK

        if not self.wait_while_world_runs(over, self.options.join_timeout):
            return "stuck" if self.mission.ended is None and not self.stop.is_set() else "ended"
        if robot not in self.roster.trackers():
            return "gone"
        return "met" if there() else "missed"

    def wait_while_world_runs(self, done, stand: float) -> bool:
        """`wait_until` done, for as long as the world's clock moves: False once it has
        stood still for `stand` seconds of wall time (or the mission ended)."""
        while True:
            seen = self.view.now
            if self.mission.wait_until(lambda seen=seen: done() or self.view.now > seen, stand) and done():
                return True
            if self.view.now <= seen:
                return False

    def join(self, trigger: Trigger, asker, poses, t_plan: float, parent: int,
             began: float) -> None:
        robot, team = trigger.robot, self.mission.team_plan
        if robot not in self.view.states and not self.mission.wait_until(lambda: robot in self.view.states, 5.0):
            self.refuse(asker, f"a tracker for {robot} appeared but no state of {robot} is "
                               f"published on {self.keys.state(robot)}")
            return
        poses[robot] = self.view.states[robot].pose
        # a robot that failed earlier and comes back is no obstacle any more
        base = attrs.evolve(team.problem, obstacles=tuple(
            o for o in team.problem.obstacles if o.id != f"failed-{robot}"))
        first = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        first_event = self.emit("snapshot", first, (parent,))
        bigger = resized_team(base.team, list(team.robots) + [robot])
        meet = rendezvous(bigger, first, robot)
        for attempt in range(RENDEZVOUS_TRIES):
            outcome = self.go_to_rendezvous(base, poses, robot, meet, trigger)
            if outcome != "missed" or attempt == RENDEZVOUS_TRIES - 1:
                break
            self.line(f"coordinator: {robot} did not reach its rendezvous by the end of its "
                      f"plan; planning it again from where it stops")
            stopped = self.hold(set(team.robots) | {robot})
            if stopped is None:
                return
            poses[robot] = stopped[robot]
        if outcome != "met" or robot not in self.roster.trackers():
            if self.mission.ended is None:
                self.refuse(asker, {
                    "no path": f"{robot} cannot reach its rendezvous "
                               f"{tuple(round(v, 2) for v in meet)} behind the team",
                    "missed": f"{robot} did not reach its rendezvous in {RENDEZVOUS_TRIES} tries",
                    "stuck": f"{robot} did not reach its rendezvous (the world stood still for "
                             f"{self.options.join_timeout:g} s)",
                }.get(outcome, f"{robot} did not reach its rendezvous (its tracker left)"))
            return
        poses = self.hold(set(team.robots) | {robot})
        if poses is None:
            return
        snapshot = take_snapshot(trigger, t_plan, poses, team.path, team.timed)
        snap_event = self.emit("snapshot", snapshot, (first_event.seq,))
        if not self.replan(base, snapshot, snap_event.seq, began, asker):
            self.refuse(asker, f"no admissible plan for the team with {robot}; resuming without it")
