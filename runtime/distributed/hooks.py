"""The event kinds of distributed execution over Zenoh, as a plugin named
`eflux-distributed`: what the coordinator sends, receives and decides."""

from __future__ import annotations

from eflux_core.kernel.events import EventKind
from eflux_core.kernel.hookspec import hookimpl
from eflux_core.model.execution import Contact
from eflux_core.numerics.replanning import Snapshot, Trigger
from eflux_runtime.distributed.messages import (
    ControlReply,
    ControlRequest,
    Membership,
    MissionState,
    PlanMessage,
    RobotCommand,
    RobotReference,
    RobotState,
    SecurityNote,
)

PLUGIN_NAME = "eflux-distributed"


@hookimpl
def eflux_event_kinds() -> list[EventKind]:
    return [
        EventKind("trigger", Trigger, "replanning", title="Replanning trigger"),
        EventKind("snapshot", Snapshot, "replanning", title="Replanning snapshot"),
        EventKind("plan_published", PlanMessage, "coordinator", title="Plan published to the team"),
        EventKind("reference", RobotReference, "coordinator", title="Reference sent to a robot"),
        EventKind("mission", MissionState, "coordinator", title="Mission state sent to the team"),
        EventKind("membership", Membership, "coordinator", title="Tracker appeared or disappeared"),
        EventKind("control_request", ControlRequest, "coordinator", title="Operator request"),
        EventKind("control_reply", ControlReply, "coordinator", title="Answer to an operator request"),
        EventKind("robot_state", RobotState, "world", title="Robot state received"),
        EventKind("robot_command", RobotCommand, "tracking", title="Tracker command received"),
        EventKind("contact", Contact, "world", title="Contact reported by the world"),
        EventKind("security", SecurityNote, "coordinator",
                  title="Messages refused: forged, altered, replayed or from another session"),
    ]
