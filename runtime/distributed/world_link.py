"""The seam between a tracker's control loop and the world its robots live in.

A tracker process (and the coordinator, for what it watches) gets its robots' states and
sends their commands through a `WorldLink`. The control loop does not know where states
come from: `EfluxWorldLink` speaks the team's own signed messages (`RobotState` on
eflux/T/robot/<id>/state, `RobotCommand` on eflux/T/robot/<id>/cmd), as `eflux sim` and
EFLUX robot drivers do; another link (a ROS 2 robot's odometry and velocity commands,
say) implements the same three methods and plugs in beside it. Security (which
coordinator is followed), leases and the grouping of robots stay in the loop.

A link also says which *world* each state comes from: a string that changes when the
world restarts, so that the loop never mixes the clocks of two worlds. `WorldEpochs`
makes it from the source's session (the signing session of the world process, for
`EfluxWorldLink`) and the clock: a clock that goes back within one session starts a new
epoch too (`<session>.<epoch>`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import Protocol

from eflux_runtime.distributed.messages import Keys, RobotCommand, RobotState
from eflux_runtime.distributed.transport import Transport

#: A state handler: (state, world id).
OnState = Callable[[RobotState, str], None]

#: A clock that goes back by more than this within one session is a new world epoch.
CLOCK_BACK = 1e-6


class WorldLink(Protocol):
    """Where a process's robot states come from and where its commands go."""

    def start(self, robots: Iterable[str] | None, on_state: OnState) -> None:
        """Call on_state(state, world) for every state of `robots` (None: every robot),
        from any thread, in the order each robot's states were measured."""

    def send(self, command: RobotCommand) -> None:
        """Deliver one robot's command to the world."""

    def describe(self) -> str:
        """Where states come from, for messages."""


class WorldEpochs:
    """World ids per robot from (source session, time): `observe` returns the id of the
    world a state belongs to, new when the source's session changes or its clock goes
    back."""

    def __init__(self) -> None:
        self._seen: dict[str, tuple[str, int, float]] = {}  # robot -> (source, epoch, last t)
        self._lock = threading.Lock()

    def observe(self, robot: str, source: str, t: float) -> str:
        with self._lock:
            known = self._seen.get(robot)
            if known is None or known[0] != source:
                epoch = 0
            elif t < known[2] - CLOCK_BACK:
                epoch = known[1] + 1
            else:
                epoch = known[1]
            self._seen[robot] = (source, epoch, t)
        return f"{source}.{epoch}"


class EfluxWorldLink:
    """States and commands as the team's signed messages on Zenoh."""

    def __init__(self, transport: Transport, keys: Keys) -> None:
        self.transport = transport
        self.keys = keys
        self.epochs = WorldEpochs()
        self._publishers: dict[str, Callable[[RobotCommand], None]] = {}

    def start(self, robots: Iterable[str] | None, on_state: OnState) -> None:
        def handle(state: RobotState, key: str, envelope) -> None:
            if self.keys.robot_of(key) != state.robot:
                return  # a state published under another robot's key
            source = envelope.session if envelope is not None else "unsigned"
            on_state(state, self.epochs.observe(state.robot, source, state.t))

        for pattern in ([self.keys.state(r) for r in robots] if robots is not None
                        else [self.keys.state("*")]):
            self.transport.subscribe(pattern, RobotState, handle)

    def send(self, command: RobotCommand) -> None:
        put = self._publishers.get(command.robot)
        if put is None:
            put = self._publishers[command.robot] = self.transport.publisher(
                self.keys.cmd(command.robot), qos="control")
        put(command)

    def describe(self) -> str:
        return f"EFLUX states on {self.keys.state('<id>')}"
