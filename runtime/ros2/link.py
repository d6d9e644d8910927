"""A tracker's world link to ROS 2 robots: their poses in, their commands out, over Zenoh.

The tracker (`eflux_runtime.distributed.tracker.TrackerProcess`) is unchanged: it gets
its robots' states and sends their commands through a `world_link.WorldLink`.
`Ros2World` is that link for ROS 2 robots; it plays each robot's driver
(docs/distributed.md): every pose message of the robot (Odometry or PoseStamped, in CDR)
becomes a `RobotState`, in the map frame and stamped with the robot's clock, published
signed on eflux/T/robot/ID/state, so the tracker, its neighbours and the coordinator see
it as they see `eflux sim`; every command of the tracker is published signed on
eflux/T/robot/ID/cmd (the coordinator watches them) and becomes a Twist (or TwistStamped)
on the robot's command topic.

The ROS 2 side is unsigned: a ROS 2 robot speaks plain CDR and knows no team key, as any
ROS 2 robot does. What reaches it is only what this process decided from verified team
messages; what it hears from it (odometry) can be forged by anyone on the ROS 2 network
(docs/distributed.md, Security: keep that network to the robot, or behind the bridge's
access control).

Safety, as with the simulator:
- the tracker's liveliness token (eflux/T/alive/ID/<session>) is declared here, once the
  robot's poses arrive, and withdrawn when none has come for `lease` seconds: the
  coordinator then treats the robot as failed (and sees it join again if its poses come
  back);
- when the coordinator goes, the robot brakes along the plan it followed, then stands,
  as every tracker's robot does (`robot_control.RobotControl.forget`): the link passes on
  the tracker's commands, which brake within a_max, rather than a zero velocity that would
  ask a robot at 2.2 m/s to stop at once;
- without fresh poses, or when the tracker's commands stop for three control periods,
  the robot is sent zero velocity, every control period (its tracker can no longer brake
  it along anything).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable

from eflux_runtime.distributed.messages import Keys, RobotCommand, RobotState
from eflux_runtime.distributed.transport import Transport
from eflux_runtime.distributed.world_link import EfluxWorldLink, OnState
from eflux_runtime.ros2.topics import Ros2Topics, command_bytes, read_pose, to_map, wrap

log = logging.getLogger("eflux.ros2")

#: Control periods without a command from the tracker before the robot is stopped.
SILENT_PERIODS = 3


class Ros2World:
    """The world link of a tracker process whose robots are ROS 2 robots: one `Ros2Link`
    per robot; the neighbours' states, as every tracker's, from the team's messages."""

    def __init__(self, links: Iterable[Ros2Link], team: EfluxWorldLink) -> None:
        self.links = {link.robot: link for link in links}
        self.team = team

    def start(self, robots: Iterable[str] | None, on_state: OnState) -> None:
        for link in self.links.values():
            link.start()
        self.team.start(robots, on_state)

    def send(self, command: RobotCommand) -> None:
        link = self.links.get(command.robot)
        if link is not None:
            self.team.send(command)  # signed, for the coordinator
            link.on_command(command)

    def describe(self) -> str:
        return "ROS 2 robots " + ", ".join(
            f"{r} ({link.topics.pose_name(r)} in, {link.topics.cmd_name(r)} out)"
            for r, link in self.links.items())

    def close(self) -> None:
        for link in self.links.values():
            link.close()


class Ros2Link:
    """The ROS 2 robot `robot`, reached on `ros` (a Zenoh session: the team's own, or one
    to the robots' bridges), linked to the tracker on `eflux`."""

    def __init__(self, eflux: Transport, ros: Transport, keys: Keys, robot: str,
                 topics: Ros2Topics, *, lease: float = 1.0, rate: float = 10.0,
                 say: Callable[[str], None] = print) -> None:
        self.eflux, self.ros, self.keys, self.robot = eflux, ros, keys, robot
        self.topics, self.lease, self.period, self.say = topics, lease, 1.0 / rate, say
        self._lock = threading.Lock()
        self._token = None
        self._last_pose: tuple[float, float, tuple] | None = None  # wall, stamp, pose
        self._last_command = -math.inf
        self._stop = threading.Event()
        self._bad_payloads = 0
        self.poses = 0
        self.commands = 0
        self.zeros = 0

    # ---- wiring ----------------------------------------------------------------------------

    def start(self) -> None:
        k, rid = self.keys, self.robot
        self._publish_state = self.eflux.publisher(k.state(rid), qos="control")
        self._put_command = self.ros.raw_publisher(self.topics.cmd_key(rid))
        self.ros.subscribe_raw(self.topics.pose_key(rid, subscribing=True), self.on_pose)
        threading.Thread(target=self._watch, name=f"ros2-link-{rid}", daemon=True).start()
        self.say(f"ros2 {rid}: poses from {self.topics.pose_name(rid)} "
                 f"({self.topics.pose_typename}, key {self.topics.pose_key(rid)}), commands to "
                 f"{self.topics.cmd_name(rid)} ({self.topics.cmd_typename}, key "
                 f"{self.topics.cmd_key(rid)}); lease {self.lease:g} s")

    def close(self) -> None:
        self._stop.set()
        self.send(0.0, 0.0)  # leave the robot standing

    # ---- poses in --------------------------------------------------------------------------

    def on_pose(self, data: bytes, key: str) -> None:
        try:
            stamp, pose, v, omega = read_pose(data, self.topics.pose_typename)
        except Exception as exc:  # noqa: BLE001 - any malformed payload
            self._bad_payloads += 1
            if self._bad_payloads == 1:
                self.say(f"ros2 {self.robot}: a payload on {key} is not a "
                         f"{self.topics.pose_typename} in CDR ({type(exc).__name__}); ignored")
            return
        now = time.monotonic()
        if stamp <= 0.0:  # no stamp: the robot's clock is this machine's
            stamp = time.time()
        pose = to_map(pose, self.topics.offset(self.robot))
        with self._lock:
            previous = self._last_pose
            if previous is not None and stamp <= previous[1]:
                return  # old or repeated
            if v is None:
                v, omega = _speeds(previous, stamp, pose)
            self._last_pose = (now, stamp, pose)
            self.poses += 1
            fresh = self._token is None
            if fresh:
                self._token = self.eflux.token(self.keys.alive(self.robot,
                                                               self.eflux.session_id))
        if fresh:
            self.say(f"ros2 {self.robot}: poses arrive (t={stamp:.2f} s at ({pose[0]:.2f}, "
                     f"{pose[1]:.2f}, {pose[2]:.2f})); the tracker is up")
        # to the tracker of this process too: a session hears its own publications
        self._publish_state(RobotState(robot=self.robot, t=stamp, pose=pose, v=v, omega=omega))

    # ---- commands out ----------------------------------------------------------------------

    def on_command(self, command: RobotCommand) -> None:
        if command.robot != self.robot:
            return
        with self._lock:
            self._last_command = time.monotonic()
            allowed = self._fresh()  # without a coordinator too: the tracker brakes along its plan
        if allowed:
            self.send(command.v, command.omega)
            self.commands += 1


    def send(self, v: float, omega: float) -> None:
        frame = f"{self.robot}/base_link"
        self._put_command(command_bytes(v, omega, self.topics.cmd_typename, time.time_ns(), frame))

    def _fresh(self) -> bool:
        return self._last_pose is not None and time.monotonic() - self._last_pose[0] <= self.lease

    def _watch(self) -> None:
        """Every control period: withdraw the token of a robot whose poses stopped, and
        stop a robot that has no fresh pose or no commands."""
        while not self._stop.wait(self.period):
            with self._lock:
                fresh = self._fresh()
                lost = self._token is not None and not fresh
                if lost:
                    self.eflux.withdraw(self._token)
                    self._token = None
                silent = time.monotonic() - self._last_command > SILENT_PERIODS * self.period
                stop = not fresh or silent
            if lost:
                self.say(f"ros2 {self.robot}: no pose for {self.lease:g} s: the robot is treated "
                         f"as failed (its tracker token is withdrawn) and sent zero velocity")
            if stop:
                self.send(0.0, 0.0)
                self.zeros += 1


def _speeds(previous, stamp: float, pose) -> tuple[float, float]:
    """Speed and turn rate between two poses (a PoseStamped carries none)."""
    if previous is None or stamp - previous[1] <= 0:
        return 0.0, 0.0
    dt = stamp - previous[1]
    (x0, y0, th0), (x1, y1, th1) = previous[2], pose
    heading = wrap(th0 + 0.5 * wrap(th1 - th0))
    v = ((x1 - x0) * math.cos(heading) + (y1 - y0) * math.sin(heading)) / dt
    return v, wrap(th1 - th0) / dt
