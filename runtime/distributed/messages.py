"""What crosses Zenoh in distributed execution: the payloads and their key expressions.

Every payload is a frozen attrs class serialized with `eflux_core.kernel.codec` (JSON), and has
a JSON Schema under `schemas/messages/` generated from it. Everything of a team lives
under `eflux/<team>/`:

| key expression | payload | published by |
|---|---|---|
| `eflux/<team>/plan` | PlanMessage | the coordinator |
| `eflux/<team>/robot/<id>/reference` | RobotReference | the coordinator |
| `eflux/<team>/mission` | MissionState | the coordinator |
| `eflux/<team>/events` | an event (`schemas/events/`) | the coordinator |
| `eflux/<team>/robot/<id>/state` | RobotState | the world: `eflux sim` or the robot's driver |
| `eflux/<team>/contact` | Contact (`schemas/events/`) | `eflux sim` |
| `eflux/<team>/robot/<id>/cmd` | RobotCommand | the tracker of robot <id> |
| `eflux/<team>/alive/<id>/<session>` | liveliness token | the tracker of robot <id> |
| `eflux/<team>/node/<role>/<session>` | liveliness token, and a queryable answering NodeInfo | the coordinator (`coordinator`), `eflux sim` (`sim`), tracker processes (`tracker`) |
| `eflux/<team>/security/<role>` | SecurityNote | any team process that refused a message |
| `eflux/<team>/control/goal`, `.../control/formation` | query ControlRequest -> ControlReply | `eflux goal`, `eflux formation` |

Every payload is signed (`eflux_runtime.distributed.signing`: the sample's attachment).
Times are world times: the seconds of the clock the robot states are stamped with (the
simulator's clock, or the robots'). A plan's station times count from its `t0`.
"""

from __future__ import annotations

from typing import Literal, get_args

import attrs
import numpy as np
from attrs import field, frozen

from eflux_core.inputs.names import check_name
from eflux_core.model.execution import Pose
from eflux_core.model.plan import TimedPlan
from eflux_core.model.problem import Point, Problem, to_point, to_points
from eflux_core.numerics.replanning import Trigger

#: Team names are one key-expression chunk: no '/', '*', '$', '?', '#' or '@'.

PlanKind = Literal["team", "rendezvous", "resume"]
NodeCommandStatus = Literal["ok", "late", "failed", "hold", "idle"]
MissionMode = Literal["waiting", "executing", "hold", "done"]  # in the order a plan goes through them
ControlKind = Literal["goal", "formation"]


def _pose(value) -> Pose:
    x, y, theta = value
    return (float(x), float(y), float(theta))


@frozen
class PlanMessage:
    """A plan for the team: what every tracker needs to build its MPC (the problem:
    obstacles, a failed robot among them, Θ, robot radius) and the synchronized plan.
    Plan ids increase; trackers ignore a plan older than the one they follow."""

    team: str
    plan_id: int = field(metadata={"doc": "increases with every plan the coordinator publishes", "minimum": 1})
    kind: PlanKind = field(metadata={"doc": "team: the team's plan; rendezvous: only the joining robot moves, to meet the stopped team; resume: the previous plan, continued after a rejected request"})
    t0: float = field(metadata={"doc": "world time of the plan's time 0", "unit": "s"})
    robots: tuple[str, ...] = field(converter=tuple, metadata={"doc": "the robots that move in this plan; every other one holds"})
    problem: Problem = field(metadata={"doc": "the problem the plan solves"})
    timed: TimedPlan = field(metadata={"doc": "the synchronized reference trajectories"})
    trigger: Trigger | None = field(default=None, metadata={"doc": "why it was planned (none: the first plan)"})
    worlds: dict[str, str] = field(factory=dict, converter=dict, metadata={"doc": "robot -> the world (its session and clock epoch) whose states the plan starts from; a tracker whose robot is in another world does not follow it"})

    def summary(self) -> str:
        why = f" after {self.trigger.summary()}" if self.trigger is not None else ""
        return (f"plan {self.plan_id} ({self.kind}) for {', '.join(self.robots)} from "
                f"t={self.t0:.1f} s{why}: {self.timed.summary()}")


@frozen
class RobotReference:
    """One robot's reference trajectory of a plan: positions at station times."""

    team: str
    plan_id: int
    robot: str
    t0: float = field(metadata={"doc": "world time of time 0 of `times`", "unit": "s"})
    times: tuple[float, ...] = field(converter=lambda v: tuple(float(x) for x in v), metadata={"unit": "s"})
    positions: tuple[Point, ...] = field(converter=to_points, metadata={"doc": "[x, y] per time", "unit": "m"})

    def summary(self) -> str:
        return (f"reference of {self.robot} in plan {self.plan_id}: {len(self.times)} stations "
                f"over {self.times[-1] if self.times else 0.0:.1f} s from t={self.t0:.1f} s")


@frozen
class RobotState:
    """Where a robot is and how it moves, as the world (simulator or driver) reports it."""

    robot: str
    t: float = field(metadata={"doc": "world time of the measurement", "unit": "s"})
    pose: Pose = field(converter=_pose, metadata={"doc": "[x, y, θ]", "unit": "m, m, rad"})
    v: float = field(default=0.0, metadata={"doc": "linear speed being applied", "unit": "m/s"})
    omega: float = field(default=0.0, metadata={"doc": "turn rate being applied", "unit": "rad/s"})

    @property
    def moving(self) -> bool:
        return abs(self.v) > 1e-3 or abs(self.omega) > 1e-3

    def position_at(self, t: float) -> np.ndarray:
        """The position extrapolated to world time t along the current heading."""
        x, y, theta = self.pose
        ahead = self.v * max(t - self.t, 0.0)
        return np.array([x + ahead * np.cos(theta), y + ahead * np.sin(theta)])

    def summary(self) -> str:
        x, y, theta = self.pose
        return f"{self.robot} at t={self.t:.2f} s: ({x:.2f}, {y:.2f}, {theta:.2f}), v={self.v:.2f} m/s"


@frozen
class RobotCommand:
    """A tracker's command, answering the state of its robot at world time `t`."""

    robot: str
    plan_id: int = field(metadata={"doc": "the plan followed (0: none yet)"})
    t: float = field(metadata={"doc": "world time of the state it answers", "unit": "s"})
    v: float = field(metadata={"unit": "m/s"})
    omega: float = field(metadata={"unit": "rad/s"})
    status: NodeCommandStatus = field(metadata={"doc": "ok, late, failed: from the MPC (late and failed brake); hold: braking or standing by order of the coordinator; idle: no plan for this robot"})
    solve_time: float = field(default=0.0, metadata={"unit": "s"})
    iterations: int = 0
    note: str = ""

    @property
    def active(self) -> bool:
        """Part of executing a plan (the world's clock must run for it)."""
        return self.status in ("ok", "late", "failed")

    def summary(self) -> str:
        why = f" ({self.note})" if self.note else ""
        return (f"{self.robot} at t={self.t:.2f} s: v={self.v:.2f} m/s ω={self.omega:.2f} rad/s, "
                f"{self.status}{why}")


@frozen
class MissionState:
    """What the coordinator wants the team to do now."""

    team: str
    plan_id: int = field(metadata={"doc": "the latest plan published (0: none yet)"})
    mode: MissionMode = field(metadata={"doc": "waiting: for trackers and states; executing: follow the plan; hold: stop and stand; done: the mission ended"})
    t: float = field(metadata={"doc": "world time it was decided", "unit": "s"})
    outcome: str = field(default="", metadata={"doc": "when done: success, contact, deadlock, time_limit, no_admissible_plan, interrupted"})
    message: str = ""

    def summary(self) -> str:
        tail = f" ({self.outcome}: {self.message})" if self.outcome else ""
        return f"{self.mode} with plan {self.plan_id} at t={self.t:.1f} s{tail}"

    def supersedes(self, old: MissionState | None, envelope=None, old_envelope=None) -> bool:
        """Whether this mission state is newer than `old` of the same coordinator: Zenoh
        may deliver one publisher's messages out of order (a hold, then the execution it
        stopped). By the signed sequence numbers of one session; unsigned, by plan id,
        then by mode, in the order a plan goes through them (a plan is executed, may be
        held, and only a new plan executes again)."""
        if old is None:
            return True
        if envelope is not None and old_envelope is not None and envelope.session == old_envelope.session:
            return envelope.seq > old_envelope.seq
        if self.plan_id != old.plan_id:
            return self.plan_id > old.plan_id
        order = get_args(MissionMode)
        return order.index(self.mode) >= order.index(old.mode)


@frozen
class ControlRequest:
    """An operator's request to the coordinator: a new goal or a formation switch."""

    kind: ControlKind
    goal: Point | None = field(default=None, converter=attrs.converters.optional(to_point))
    formation: str | None = field(default=None, metadata={"doc": "a formation template name"})
    sender: str = field(default="", metadata={"doc": "who asks (for the recording)"})

    def trigger(self) -> Trigger:
        if self.kind == "goal":
            return Trigger("goal_changed", goal=self.goal)
        return Trigger("formation_changed", formation=self.formation)

    def summary(self) -> str:
        what = f"goal {self.goal}" if self.kind == "goal" else f"formation {self.formation}"
        return f"{self.sender or 'operator'} asks for {what}"


@frozen
class ControlReply:
    """The coordinator's answer to a ControlRequest, sent once the new plan is out (or
    the request is refused)."""

    accepted: bool
    plan_id: int = field(metadata={"doc": "the plan published for it (0 when refused)"})
    message: str

    def summary(self) -> str:
        return ("accepted" if self.accepted else "refused") + f": {self.message}"


@frozen
class Membership:
    """A tracker's liveliness token appeared or disappeared."""

    robot: str
    alive: bool
    t: float = field(metadata={"doc": "world time of the latest state when it was seen", "unit": "s"})

    def summary(self) -> str:
        return f"tracker of {self.robot} {'appeared' if self.alive else 'disappeared'} (t={self.t:.2f} s)"


@frozen
class SecurityNote:
    """Messages a team process refused: forged, altered, unsigned, replayed, or from a
    session it does not follow."""

    node: str = field(metadata={"doc": "the process that refused them (coordinator, world, tracker <ids>)"})
    key: str = field(metadata={"doc": "the key expression they came on"})
    reason: str
    sender: str = field(default="", metadata={"doc": "who the message claimed to be from"})
    count: int = field(default=1, metadata={"doc": "messages refused for this reason since the last note"})
    t: float = field(default=0.0, metadata={"doc": "wall-clock time, seconds since the Unix epoch", "unit": "s"})

    def summary(self) -> str:
        who = f" (claiming to be {self.sender})" if self.sender else ""
        return f"{self.node} refused {self.count} message(s) on {self.key}{who}: {self.reason}"


@frozen
class NodeInfo:
    """Who a team process is, as it answers a query on its node key."""

    role: str
    session: str
    host: str
    pid: int
    started: float = field(metadata={"doc": "wall-clock time it started, seconds since the Unix epoch", "unit": "s"})
    endpoints: tuple[str, ...] = field(default=(), converter=tuple, metadata={"doc": "where it listens"})
    robots: tuple[str, ...] = field(default=(), converter=tuple, metadata={"doc": "the robots it serves (trackers)"})

    def describe(self) -> str:
        where = f", listening on {', '.join(self.endpoints)}" if self.endpoints else ""
        robots = f" for {', '.join(self.robots)}" if self.robots else ""
        return f"{self.role}{robots} (pid {self.pid} on {self.host}{where}, session {self.session})"


# ---- key expressions ------------------------------------------------------------------------


@frozen
class Keys:
    """The key expressions of one team."""

    team: str

    def __attrs_post_init__(self) -> None:
        check_name(self.team, "--team: the team name")

    @property
    def root(self) -> str:
        return f"eflux/{self.team}"

    @property
    def plan(self) -> str:
        return f"{self.root}/plan"

    @property
    def mission(self) -> str:
        return f"{self.root}/mission"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    @property
    def contact(self) -> str:
        return f"{self.root}/contact"

    def reference(self, robot: str) -> str:
        return f"{self.root}/robot/{robot}/reference"

    def state(self, robot: str = "*") -> str:
        return f"{self.root}/robot/{robot}/state"

    def cmd(self, robot: str = "*") -> str:
        return f"{self.root}/robot/{robot}/cmd"

    def alive(self, robot: str = "*", session: str = "*") -> str:
        return f"{self.root}/alive/{robot}/{session}"

    def node(self, role: str, session: str = "*") -> str:
        return f"{self.root}/node/{role}/{session}"

    def security(self, role: str = "*") -> str:
        return f"{self.root}/security/{role}"

    def control(self, kind: str) -> str:
        return f"{self.root}/control/{kind}"

    def robot_of(self, key: str) -> str:
        """The robot id in robot/<id>/... or alive/<id>/<session>."""
        rest = str(key)[len(self.root) + 1:].split("/")
        return rest[1] if len(rest) > 1 else ""

    @staticmethod
    def session_of(key: str) -> str:
        """The last chunk of alive/<id>/<session> or node/<role>/<session>."""
        return str(key).rsplit("/", 1)[-1]


def check_robot_id(robot: str) -> str:
    return check_name(robot, "--robot: the robot id")


# ---- schemas --------------------------------------------------------------------------------

#: The payloads with a schema under schemas/messages/ (the events on eflux/<team>/events and
#: the contacts use the event schemas).
MESSAGE_CLASSES = (PlanMessage, RobotReference, RobotState, RobotCommand, MissionState,
                   ControlRequest, ControlReply, SecurityNote, NodeInfo)


def schema_file(cls: type) -> str:
    return f"messages/{cls.__name__}.v1.schema.json"


def message_schemas() -> dict[str, dict]:
    """Relative path under `schemas/` -> JSON Schema, for every Zenoh payload class."""
    from eflux_core.kernel.schema import schema_for

    return {schema_file(cls): schema_for(cls, schema_id=schema_file(cls),
                                         title=f"EFLUX Zenoh payload {cls.__name__} (v1)",
                                         require_all=False)
            for cls in MESSAGE_CLASSES}


def robot_reference(team: str, plan_id: int, t0: float, robot: str, timed: TimedPlan) -> RobotReference:
    """The reference of one robot of a timed plan (equal-time stations collapsed)."""
    from eflux_core.numerics.reference import robot_references

    ref = robot_references(timed)[robot]
    return RobotReference(team=team, plan_id=plan_id, robot=robot, t0=t0,
                          times=ref.times.tolist(), positions=ref.positions.tolist())

