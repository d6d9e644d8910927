"""The world process (`eflux sim SCENARIO --team T`): the robots' bodies.

It integrates the commands it receives on eflux/<team>/robot/<id>/cmd with the same
unicycle kinematics and contact check as the in-process simulator
(`eflux_core.numerics.simulator`), and publishes every robot's state on
eflux/<team>/robot/<id>/state at the control rate. It stands in for real robots: a robot
driver that publishes the same RobotState messages and obeys the same commands replaces
it, and nothing else changes.

A robot without a command for a period (no tracker, a dead one, a late one) brakes at
a_max, and what a command asks is limited as a real robot's drive limits it: the speed
changes by at most a_max per second from the speed being applied, |v| <= v_max and
|ω| <= ω_max. States are signed with the team key, commands verified before they are
applied (a forged, altered or replayed one is refused and reported); a robot commanded
by two tracker sessions at once brakes until one of them is gone. Contacts are
published on eflux/<team>/contact as they begin.

Clock: lock-step by default. At every step the world publishes the states at time t and
waits for a command answering t from every robot whose tracker is alive (their
liveliness tokens), at most `step_timeout` of wall time; then it integrates one period.
When nothing is executing (every command is hold or idle and every robot stands) the
clock stops and the states are repeated, so planning and replanning take no simulated
time and a run's simulated times do not depend on the machine's speed; after a tracker
comes or goes, the clock waits a moment for every process to hear of it. While it
waits, it repeats the states every quarter lease, so that a slow tracker is not taken for
a hung world. With `real_time`, one period is integrated per period of wall time,
whatever has arrived.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping

import numpy as np

from eflux_core.model.execution import Pose
from eflux_core.model.problem import Problem
from eflux_core.numerics import metrics
from eflux_core.numerics.geometry import World
from eflux_core.numerics.simulator import NEAR, new_contacts, pair_gaps, unicycle_arcs
from eflux_runtime.distributed.messages import Keys, MissionState, RobotCommand, RobotState
from eflux_runtime.distributed.robot_control import within_limits
from eflux_runtime.distributed.signing import SecurityLog, said_and_published
from eflux_runtime.distributed.transport import Transport

#: While the clock is stopped, the states are repeated this often (wall time).
REPEAT = 0.05
#: Lock-step: wall time the clock waits after a tracker comes or goes, so that every
#: process has heard of it before the world moves on (the order in which processes learn
#: of a lost link is not fixed, and a lock-step world is faster than their reactions).
SETTLE = 0.1
#: Lock-step: a wait that overran its wake-up by more than this (wall time) means the
#: world process itself stood still; the step's deadline is moved on by as much.
STOOD_STILL = 0.25
#: Lock-step: after this many periods in a row without a command from a robot's live
#: tracker, the world stops waiting for it (its robot brakes and stands) until it speaks
#: again; a tracker stuck inside, its token alive, would otherwise hold every period up
#: by the step deadline.
GIVE_UP = 10


def start_poses(problem: Problem, extra: Mapping[str, Pose] = {}) -> dict[str, Pose]:
    """The team in its nominal formation at the start, facing the task's heading, and
    the extra robots where they were put."""
    heading = problem.task.initial_heading()
    xy = problem.start_positions()
    poses = {rid: (float(p[0]), float(p[1]), heading) for rid, p in zip(problem.team.robot_ids, xy)}
    poses.update({rid: tuple(map(float, pose)) for rid, pose in extra.items()})
    return poses


class SimulatedWorld:
    """Robots on the Zenoh network: commands in, states out."""

    def __init__(self, transport: Transport, keys: Keys, problem: Problem,
                 poses: Mapping[str, Pose], *, real_time: bool = False,
                 step_timeout: float = 1.0, lease: float = 1.0,
                 say: Callable[[str], None] = print, report_every: float = 10.0,
                 end_with_mission: bool = False) -> None:
        self.transport = transport
        self.keys = keys
        self.problem = problem
        self.robots = tuple(poses)
        self.index = {rid: i for i, rid in enumerate(self.robots)}
        self.poses = np.array([poses[r] for r in self.robots], dtype=float).reshape(-1, 3)
        self.controls = np.zeros((len(self.robots), 2))
        self.real_time = real_time
        self.step_timeout = step_timeout
        self.lease = lease
        self.say = say
        self.report_every = report_every
        self.world = World(problem.workspace, tuple(problem.obstacles))
        params = problem.params
        self.dt = 1.0 / params.tracking.rate
        self.limits = np.array([params.limits.v_max, params.limits.omega_max])
        self.rng = np.random.default_rng(params.sim.seed)
        self.alive: set[tuple[str, str]] = set()  # tracker tokens (robot, session)
        self.sources: dict[str, dict[str, float]] = {}  # robot -> tracker session -> wall time of its last command
        self.doubled: set[str] = set()  # robots commanded by two tracker sessions
        self.commands: dict[str, RobotCommand] = {}
        self.cond = threading.Condition()
        self.touching: set[tuple[str, str]] = set()
        self.contacts = 0
        self.k = 0
        self.settle_until = 0.0
        self._publishers: dict[str, Callable] = {}
        self.published_at: dict[int, float] = {}  # step -> wall time its states went out
        self.latencies: list[float] = []  # wall time from a state to the command answering it
        self.periods = 0  # robot-periods with a live tracker
        self.missing = 0  # ... of which no command answered in time
        self.misses: dict[str, int] = {}  # robot -> periods in a row it missed its command
        self.end_with_mission = end_with_mission
        self.done: dict[str, tuple] = {}  # coordinator session -> the mission it ended, its envelope
        self.ended: MissionState | None = None  # the mission this world ended with

    @property
    def t(self) -> float:
        return self.k * self.dt

    def start(self) -> None:
        k = self.keys
        notes = self.transport.publisher(k.security("world"))
        self.security = SecurityLog("world", said_and_published(self.say, "world", notes))
        self.transport.on_refused = self.security.refused
        self._publishers = {rid: self.transport.publisher(k.state(rid), qos="control")
                            for rid in self.robots}
        self._contact = self.transport.publisher(k.contact)
        self.transport.subscribe(k.cmd("*"), RobotCommand, self._on_command)
        self.transport.watch(k.alive(), self._on_alive)
        if self.end_with_mission:
            self.transport.subscribe(k.mission, MissionState, self._on_mission, latched=True)
            self.transport.watch(k.node("coordinator"), self._on_coordinator)

    def _on_mission(self, mission: MissionState, key: str, envelope) -> None:
        if envelope is not None and envelope.sender != "coordinator":
            return
        with self.cond:
            session = envelope.session if envelope is not None else ""
            ended = self.done.get(session)
            if mission.mode == "done":
                self.done[session] = (mission, envelope)
            elif ended is not None and mission.supersedes(ended[0], envelope, ended[1]):
                del self.done[session]  # it goes on after all (a stale message would not)

    def _on_coordinator(self, key: str, alive: bool) -> None:
        """The world ends once a coordinator that said its mission is done has left (it
        says done, brings the team to rest, then goes: the two never cross)."""
        session = Keys.session_of(key)
        with self.cond:
            ended = self.done.pop(session, None) or self.done.pop("", None)
            if alive or ended is None or self.ended is not None:
                return
            mission = ended[0]
            self.ended = mission
            self.cond.notify_all()
        outcome = f" ({mission.outcome})" if mission.outcome else ""
        self.say(f"world: the coordinator ended its mission{outcome} and left; exiting "
                 f"(--stay keeps the simulator up for the next mission)")

    def _on_command(self, cmd: RobotCommand, key: str, envelope) -> None:
        if cmd.robot not in self.index or self.keys.robot_of(key) != cmd.robot:
            return
        session = envelope.session if envelope is not None else ""
        with self.cond:
            previous = self.commands.get(cmd.robot)
            sent = self.published_at.get(round(cmd.t / self.dt))
            if sent is not None and (previous is None or previous.t != cmd.t):
                self.latencies.append(time.monotonic() - sent)
            sources = self.sources.setdefault(cmd.robot, {})
            sources[session] = time.monotonic()
            self._check_doubled(cmd.robot)
            self.misses.pop(cmd.robot, None)
            self.commands[cmd.robot] = cmd
            self.cond.notify_all()

    def _check_doubled(self, robot: str) -> None:
        """A robot whose commands come from two live tracker sessions within a lease
        brakes until one of them is gone (called with the lock held)."""
        now = time.monotonic()
        live = {s for s, wall in self.sources.get(robot, {}).items()
                if now - wall <= self.lease and (robot, s) in self.alive}
        if len(live) > 1 and robot not in self.doubled:
            self.doubled.add(robot)
            self.say(f"world: {robot} is commanded by {len(live)} trackers (sessions "
                     f"{', '.join(sorted(live))}); it brakes until only one is left")
        elif len(live) <= 1 and robot in self.doubled:
            self.doubled.discard(robot)
            self.say(f"world: {robot} has one tracker again")

    def _on_alive(self, key: str, alive: bool) -> None:
        robot, session = self.keys.robot_of(key), Keys.session_of(key)
        with self.cond:
            (self.alive.add if alive else self.alive.discard)((robot, session))
            if not alive:
                self.sources.get(robot, {}).pop(session, None)
                self._check_doubled(robot)
            self.settle_until = time.monotonic() + SETTLE
            self.cond.notify_all()

    def expected(self) -> set[str]:
        """The robots whose commands a lock-step period waits for: a live tracker token
        and signed commands from that tracker session (called with the lock held)."""
        return {r for r, s in self.alive if r in self.index and s in self.sources.get(r, {})
                and self.misses.get(r, 0) < GIVE_UP}

    # ---- the loop -----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        self.start()
        clock = "real time" if self.real_time else "lock-step"
        self.say(f"world of team {self.keys.team}: {len(self.robots)} robots "
                 f"({', '.join(self.robots)}), {clock}, {self.transport.options.describe()}")
        next_report = self.report_every
        while not stop.is_set() and self.ended is None:
            if not self.real_time and time.monotonic() < self.settle_until:
                stop.wait(self.settle_until - time.monotonic())
                continue
            began = time.monotonic()
            self.publish_states()
            received = self.collect(began, stop)
            if stop.is_set():
                break
            with self.cond:
                expected = self.expected()
            self.periods += len(expected)
            self.note_missing(expected - set(received))
            controls, active = self.controls_for(received)
            if not self.real_time and not active and not self.controls.any() and not controls.any():
                stop.wait(REPEAT)  # nothing executes: the clock stands
                continue
            self.advance(controls)
            if self.t >= next_report:
                next_report += self.report_every
                self.say(f"world: t={self.t:.0f} s, {len(self.expected())} robot(s) with a "
                         f"tracker, {self.contacts} contact(s)")
                self.security.flush()
            if self.real_time:
                stop.wait(max(began + self.dt - time.monotonic(), 0.0))

    def note_missing(self, robots: set[str]) -> None:
        """Count the robots advanced without a command (they brake); in lock-step, say so
        when a robot starts missing its commands, not at every period it goes on missing them."""
        self.missing += len(robots)
        for robot in sorted(robots):
            self.misses[robot] = self.misses.get(robot, 0) + 1
            if self.real_time:
                continue
            if self.misses[robot] == 1:
                self.say(f"world: t={self.t:.1f} s: no command from the tracker of {robot} "
                         f"within {self.step_timeout:g} s; {robot} brakes")
            elif self.misses[robot] == GIVE_UP:
                self.say(f"world: no command from the tracker of {robot} for {GIVE_UP} periods; "
                         f"not waiting for it until it speaks again")

    def summary(self) -> str:
        """What the world saw of its trackers, for the log."""
        text = (f"{self.periods} robot-periods with a tracker, {self.missing} without a command "
                f"in time")
        if self.latencies:
            lat = np.array(self.latencies) * 1e3
            text += (f"; state to command {np.median(lat):.1f} ms median, "
                     f"{np.percentile(lat, 99):.1f} ms p99, {lat.max():.1f} ms max")
        return text

    def publish_states(self) -> None:
        if self.k not in self.published_at:
            self.published_at[self.k] = time.monotonic()
            self.published_at.pop(self.k - 20, None)
        t = self.t
        sigma = self.problem.params.sim.sensing_noise
        for i, rid in enumerate(self.robots):
            x, y, theta = self.poses[i]
            if sigma > 0:
                x, y = np.array([x, y]) + self.rng.normal(0.0, sigma, 2)
            self._publishers[rid](RobotState(robot=rid, t=t, pose=(x, y, theta),
                                             v=float(self.controls[i, 0]),
                                             omega=float(self.controls[i, 1])))

    def collect(self, began: float, stop: threading.Event) -> dict[str, RobotCommand]:
        """The commands answering time t: every alive tracker's, or what came by the
        deadline."""
        t = self.t
        deadline = began + (self.dt if self.real_time else self.step_timeout)

        def answered() -> dict[str, RobotCommand]:
            return {r: c for r, c in self.commands.items()
                    if abs(c.t - t) < 1e-9 and r not in self.doubled}

        repeat = began + self.lease / 4
        woke = began
        with self.cond:
            while not stop.is_set():
                got = answered()
                now = time.monotonic()
                if not self.real_time and now - woke > STOOD_STILL:
                    # this process itself stood still (stopped, swapped out): that time is
                    # not the trackers' to answer in, and their commands are still queued
                    deadline += now - woke
                woke = now
                left = deadline - now
                if self.expected() - self.doubled <= set(got) or left <= 0:
                    return got
                if time.monotonic() >= repeat:  # still here: say so, with the same states
                    repeat = time.monotonic() + self.lease / 4
                    self.cond.release()
                    try:
                        self.publish_states()
                    finally:
                        self.cond.acquire()
                self.cond.wait(min(left, 0.05, max(repeat - time.monotonic(), 0.001)))
            return answered()

    def controls_for(self, received: Mapping[str, RobotCommand]) -> tuple[np.ndarray, bool]:
        """(v, ω) per robot for the next period, and whether any command executes a plan;
        a robot without a command brakes; what is applied stays within the drive's
        limits from the speed applied now."""
        limits = self.problem.params.limits
        a = limits.a_max * self.dt
        out = np.zeros_like(self.controls)
        active = False
        for i, rid in enumerate(self.robots):
            cmd = received.get(rid)
            if cmd is None:
                v = self.controls[i, 0]
                out[i] = (math.copysign(max(abs(v) - a, 0.0), v), 0.0)
            else:
                out[i] = (cmd.v, cmd.omega)
                active = active or cmd.active
        sigma = self.problem.params.sim.actuation_noise
        moving = np.abs(out).sum(axis=1) > 0
        if sigma > 0 and moving.any():
            out[moving] += self.rng.normal(0.0, 1.0, size=out[moving].shape) * sigma * self.limits
        for i in range(len(self.robots)):
            out[i, 0], out[i, 1], _ = within_limits(float(out[i, 0]), float(out[i, 1]),
                                                    float(self.controls[i, 0]), limits, self.dt)
        return out, active

    def advance(self, controls: np.ndarray) -> None:
        """Integrate one period exactly, with the contact check of the simulator."""
        sim = self.problem.params.sim
        radius = self.problem.team.robot_radius
        h = self.dt / sim.substeps
        path = unicycle_arcs(self.poses, controls, self.dt, sim.substeps)
        gaps, owners = metrics.body_clearances(self.world, path[..., :2], radius, NEAR)
        found = new_contacts(self.world, self.robots, self.t, h, path, gaps, owners,
                             pair_gaps(path[..., :2], radius), self.touching)
        for contact in found:
            self.contacts += 1
            self._contact(contact)
            self.say(f"world: contact: {contact.summary()}")
        self.poses = path[-1]
        self.controls = controls
        self.k += 1
