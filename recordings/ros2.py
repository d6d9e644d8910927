"""The executed motion as ROS 2 messages, written next to the events of a recording.

`Ros2Motion` is an observer, like the Foxglove scene: it turns the robots' states and the
plans into ROS 2 messages (CDR, by rosbags) on channels that follow the MCAP `ros2`
profile (a `ros2msg` schema, `cdr` messages, the offered QoS in the channel metadata), so
rosbags and the ROS 2 tools read them from the same file as the events:

    /<robot>/odom   nav_msgs/msg/Odometry       the robot's pose, and the command in force
    /<robot>/plan   nav_msgs/msg/Path           its synchronized reference (every station)
    /tf             tf2_msgs/msg/TFMessage      world -> <robot>/base_link, every robot

The stamps (and the log times) are those of the Foxglove scene: an in-process episode's
start plus its simulated time, or, for the robot states a coordinator receives, the time
it received them. The frame is the scene's, `world`.

The message types and their CDR come from rosbags' ROS 2 Humble store; the same helpers
serve the ROS 2 world link (`eflux_runtime.ros2`).
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import numpy as np

from eflux_core import __version__
from eflux_core.kernel.hookspec import hookimpl
from eflux_recordings.channels import ChannelSchema, Outlet

FRAME = "world"
ODOMETRY = "nav_msgs/msg/Odometry"
PATH = "nav_msgs/msg/Path"
TF = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"


def odom_topic(robot: str) -> str:
    return f"/{robot}/odom"


def plan_topic(robot: str) -> str:
    return f"/{robot}/plan"


def base_frame(robot: str) -> str:
    return f"{robot}/base_link"


# ---- types, schemas and CDR ------------------------------------------------------------------


@cache
def typestore():
    """rosbags' store of the ROS 2 Humble message types (no ROS install needed)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def message_type(typename: str):
    return typestore().types[typename]


@cache
def ros2_schema(typename: str, latched: bool = False) -> ChannelSchema:
    """The channel of a ROS 2 message type: its definition as rosbag2 writes it, CDR, and
    the offered QoS (reliable, keep last 10; transient local when `latched`)."""
    text, _ = typestore().generate_msgdef(typename, ros_version=2)
    return ChannelSchema(typename, "ros2msg", text.encode(), "cdr",
                         {"offered_qos_profiles": offered_qos(latched)})


@cache
def offered_qos(latched: bool = False) -> str:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2.metadata import dump_qos_v8

    forever = QosTime(2147483647, 4294967295)
    durability = QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE
    return dump_qos_v8([Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, durability,
                            forever, forever, QosLiveliness.AUTOMATIC, forever, False)])


def encode(message: Any, typename: str) -> bytes:
    """CDR, little endian, with its encapsulation header (00 01 00 00)."""
    return bytes(typestore().serialize_cdr(message, typename))


def decode(data: bytes, typename: str) -> Any:
    return typestore().deserialize_cdr(data, typename)


def yaw_of(q) -> float:
    """The yaw of a quaternion message (rotation about z; roll and pitch ignored)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# ---- message pieces --------------------------------------------------------------------------


def stamp(ns: int):
    return message_type("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000),
                                                      nanosec=int(ns % 1_000_000_000))


def header(ns: int, frame: str = FRAME):
    return message_type("std_msgs/msg/Header")(stamp=stamp(ns), frame_id=frame)


def quaternion(yaw: float):
    return message_type("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                        w=math.cos(yaw / 2))


def pose(x: float, y: float, yaw: float = 0.0):
    point = message_type("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0)
    return message_type("geometry_msgs/msg/Pose")(position=point, orientation=quaternion(yaw))


def vector(x: float = 0.0, y: float = 0.0, z: float = 0.0):
    return message_type("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def twist(v: float, omega: float):
    return message_type(TWIST)(linear=vector(v), angular=vector(z=omega))


def odometry(robot: str, ns: int, xy_yaw, v: float = 0.0, omega: float = 0.0,
             frame: str = FRAME, child: str | None = None):
    x, y, yaw = xy_yaw
    covariance = np.zeros(36, dtype=np.float64)
    return message_type(ODOMETRY)(
        header=header(ns, frame), child_frame_id=child or base_frame(robot),
        pose=message_type("geometry_msgs/msg/PoseWithCovariance")(pose=pose(x, y, yaw),
                                                                   covariance=covariance),
        twist=message_type("geometry_msgs/msg/TwistWithCovariance")(twist=twist(v, omega),
                                                                     covariance=covariance.copy()))


def pose_stamped(ns: int, x: float, y: float, yaw: float = 0.0, frame: str = FRAME):
    return message_type(POSE_STAMPED)(header=header(ns, frame), pose=pose(x, y, yaw))


def path(ns: int, times, positions: np.ndarray):
    """A nav_msgs/Path of positions (K, 2), each pose stamped `ns` + its time (s), facing
    the next station."""
    xy = np.asarray(positions, dtype=float).reshape(-1, 2)
    ahead = np.diff(xy, axis=0, append=xy[-1:] + (xy[-1:] - xy[-2:-1] if len(xy) > 1 else 0))
    headings = np.arctan2(ahead[:, 1], ahead[:, 0])
    poses = [pose_stamped(ns + int(round(float(t) * 1e9)), x, y, th)
             for t, (x, y), th in zip(times, xy, headings)]
    return message_type(PATH)(header=header(ns), poses=poses)


def transforms(ns: int, robots, poses: np.ndarray):
    """One TFMessage: world -> <robot>/base_link for every robot."""
    stamped = message_type("geometry_msgs/msg/TransformStamped")
    transform = message_type("geometry_msgs/msg/Transform")
    items = [stamped(header=header(ns), child_frame_id=base_frame(rid),
                     transform=transform(translation=vector(x, y), rotation=quaternion(th)))
             for rid, (x, y, th) in zip(robots, poses)]
    return message_type(TF)(transforms=items)


# ---- the observer ----------------------------------------------------------------------------


class Ros2Motion:
    """Writes the executed motion and the plans of a run as ROS 2 messages to `outlet`."""

    version = __version__

    def __init__(self, outlet: Outlet) -> None:
        self.outlet = outlet
        self.episode_start_ns: int | None = None
        self.episode_t0 = 0.0
        self.from_robot_states = False  # a coordinator: odometry from each robot's states
        self.timed = None               # the synchronized plan, until the episode starts
        self.speeds: dict[str, tuple[float, float]] = {}   # the command in force, per robot

    @hookimpl
    def eflux_event(self, event) -> None:
        handler = getattr(self, f"on_{event.kind}", None)
        if handler is not None:
            handler(event.payload, int(event.time * 1e9))

    def write(self, topic: str, message: Any, typename: str, ns: int, latched: bool = False) -> None:
        self.outlet.write_raw(topic, ros2_schema(typename, latched), encode(message, typename), ns)

    def write_plan(self, timed, ns: int) -> None:
        plan = timed.plan
        times = plan.times
        if times is None or not plan.stations:
            return
        xy = plan.array
        for k, rid in enumerate(plan.robots):
            self.write(plan_topic(rid), path(ns, times, xy[:, k]), PATH, ns, latched=True)

    def write_states(self, ns: int, robots, poses: np.ndarray) -> None:
        for rid, p in zip(robots, poses):
            v, omega = self.speeds.get(rid, (0.0, 0.0))
            self.write(odom_topic(rid), odometry(rid, ns, p, v, omega), ODOMETRY, ns)
        self.write("/tf", transforms(ns, robots, poses), TF, ns)

    # ---- in-process runs: the plan, then the episode ----------------------------------------

    def on_trajectory(self, payload, ns: int) -> None:
        self.timed = payload
        self.write_plan(payload, ns)

    def on_team_state(self, payload, ns: int) -> None:
        if self.from_robot_states:
            return
        if self.episode_start_ns is None:
            self.episode_start_ns, self.episode_t0 = ns, payload.t
            if self.timed is not None:  # the plan again, stamped from the episode's start
                self.write_plan(self.timed, ns)
        at = self.episode_start_ns + int(round((payload.t - self.episode_t0) * 1e9))
        self.write_states(at, payload.robots, np.asarray(payload.poses, dtype=float).reshape(-1, 3))

    def on_team_command(self, payload, ns: int) -> None:
        for rid, command in zip(payload.robots, payload.commands):
            self.speeds[rid] = (command.v, command.omega)

    # ---- a coordinator: plans published, states received -----------------------------------

    def on_plan_published(self, payload, ns: int) -> None:
        self.write_plan(payload.timed, ns)

    def on_robot_state(self, payload, ns: int) -> None:
        self.from_robot_states = True
        self.speeds[payload.robot] = (payload.v, payload.omega)
        pose_now = np.asarray(payload.pose, dtype=float)
        self.write(odom_topic(payload.robot),
                   odometry(payload.robot, ns, pose_now, payload.v, payload.omega), ODOMETRY, ns)
        self.write("/tf", transforms(ns, (payload.robot,), pose_now[None]), TF, ns)
