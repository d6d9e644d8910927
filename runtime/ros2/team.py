"""`eflux sim --ros2`: a team of simulated ROS 2 robots, as the ROS 2 world link sees real ones.

Each robot is a unicycle that takes `geometry_msgs/msg/Twist` (or TwistStamped) on its
command topic and publishes `nav_msgs/msg/Odometry` (or PoseStamped) on its pose topic,
over Zenoh with the keys of zenoh-bridge-ros2dds (or rmw_zenoh), in CDR, stamped with
this machine's clock, in real time. A robot applies the latest command for at most half
a second, within the scenario's limits (speed, turn rate, acceleration), and brakes when
none comes. It knows nothing of EFLUX: it is what `eflux tracker --ros2` is tested against.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from eflux_core.model.problem import Problem
from eflux_core.numerics.simulator import integrate_unicycles
from eflux_recordings import ros2 as msgs
from eflux_runtime.distributed.transport import Transport
from eflux_runtime.ros2.topics import Ros2Topics, from_map, read_command

#: How long a robot applies a command before it brakes.
COMMAND_HOLD = 0.5


class Ros2RobotTeam:
    """The robots `poses` (id -> map pose) of `problem`, on `transport`."""

    def __init__(self, transport: Transport, problem: Problem, poses: dict, topics: Ros2Topics,
                 *, rate: float = 20.0, say: Callable[[str], None] = print) -> None:
        self.transport, self.problem, self.topics, self.say = transport, problem, topics, say
        self.robots = tuple(poses)
        self.poses = np.array([poses[r] for r in self.robots], dtype=float).reshape(-1, 3)
        self.speeds = np.zeros((len(self.robots), 2))
        self.period = 1.0 / rate
        self._commands: dict[str, tuple[float, float, float]] = {}  # v, omega, wall time
        self._lock = threading.Lock()
        self._publish: list[Callable[[bytes], None]] = []
        self.steps = 0

    def start(self) -> None:
        for rid in self.robots:
            self._publish.append(self.transport.raw_publisher(self.topics.pose_key(rid)))
            self.transport.subscribe_raw(self.topics.cmd_key(rid, subscribing=True),
                                         lambda data, key, rid=rid: self.on_command(rid, data))
        self.say(f"ros2 world: {len(self.robots)} robots ({', '.join(self.robots)}): poses on "
                 f"{self.topics.pose_key(self.robots[0])} ..., commands on "
                 f"{self.topics.cmd_key(self.robots[0])} ...")

    def on_command(self, rid: str, data: bytes) -> None:
        try:
            v, omega = read_command(data, self.topics.cmd_typename)
        except Exception:  # noqa: BLE001 - a malformed command is no command
            return
        if math.isfinite(v) and math.isfinite(omega):
            with self._lock:
                self._commands[rid] = (v, omega, time.monotonic())

    def run(self, stop: threading.Event) -> None:
        self.start()
        next_tick = time.monotonic()
        while not stop.is_set():
            self.step(self.period)
            next_tick += self.period
            stop.wait(max(next_tick - time.monotonic(), 0.0))

    def step(self, dt: float) -> None:
        """Apply the commands within the limits, integrate, publish every robot's pose."""
        limits = self.problem.params.limits
        now = time.monotonic()
        with self._lock:
            wanted = np.array([self._commands.get(r, (0.0, 0.0, -math.inf)) for r in self.robots])
        stale = now - wanted[:, 2] > COMMAND_HOLD
        target = np.where(stale[:, None], 0.0, wanted[:, :2])
        target[:, 0] = np.clip(target[:, 0], -limits.v_max, limits.v_max)
        target[:, 1] = np.clip(target[:, 1], -limits.omega_max, limits.omega_max)
        dv = np.clip(target[:, 0] - self.speeds[:, 0], -limits.a_max * dt, limits.a_max * dt)
        self.speeds = np.column_stack([self.speeds[:, 0] + dv, target[:, 1]])
        self.poses = integrate_unicycles(self.poses, self.speeds, dt)
        self.steps += 1
        stamp = time.time_ns()
        for k, rid in enumerate(self.robots):
            self._publish[k](self.pose_message(rid, self.poses[k], self.speeds[k], stamp))

    def pose_message(self, rid: str, pose, speeds, stamp: int) -> bytes:
        local = from_map(pose, self.topics.offset(rid))
        typename = self.topics.pose_typename
        if typename == msgs.ODOMETRY:
            message = msgs.odometry(rid, stamp, local, float(speeds[0]), float(speeds[1]),
                                    frame=f"{rid}/odom")
        else:
            message = msgs.pose_stamped(stamp, *local, frame=f"{rid}/odom")
        return msgs.encode(message, typename)
