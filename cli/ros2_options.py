"""The arguments of the ROS 2 world, shared by `eflux tracker --ros2`, `eflux sim --ros2` and
`eflux launch --world ros2`: topics, message types, key convention, frames, the network."""

from __future__ import annotations

import argparse

from eflux_cli import bounds
from eflux_cli.network import NETWORK_HELP, add_endpoint_arguments

ROS2_HELP = """\
ROS 2 world:
  Robots running ROS 2 are reached over Zenoh with the keys of zenoh-bridge-ros2dds (the
  topic without its leading slash, CDR payloads): by default each robot publishes
  nav_msgs/msg/Odometry on /{robot}/odom and takes geometry_msgs/msg/Twist on
  /{robot}/cmd_vel. With no --ros2-connect/--ros2-listen/--ros2-zenoh-config the ROS 2
  keys travel on the team's own Zenoh network; with them, on a session of their own (to
  the robots' bridges). docs/ros2.md has a worked example.
"""

#: The epilog of a command that speaks to the team over Zenoh and may reach ROS 2 robots.
NETWORK_AND_ROS2_HELP = NETWORK_HELP + "\n" + ROS2_HELP


def add_ros2_arguments(parser: argparse.ArgumentParser, *, flag: bool = True) -> None:
    group = parser.add_argument_group("ROS 2 world")
    if flag:
        group.add_argument("--ros2", action="store_true",
                           help="the world is ROS 2 robots: poses and commands as ROS 2 "
                                "messages over Zenoh (see below and docs/ros2.md)")
    group.add_argument("--ros2-pose-topic", default="/{robot}/odom", metavar="PATTERN",
                       help="each robot's pose topic; {robot} is its id (default /{robot}/odom)")
    group.add_argument("--ros2-cmd-topic", default="/{robot}/cmd_vel", metavar="PATTERN",
                       help="each robot's velocity command topic (default /{robot}/cmd_vel)")
    group.add_argument("--ros2-pose-type", choices=("odometry", "pose"), default="odometry",
                       help="nav_msgs/msg/Odometry (default) or geometry_msgs/msg/PoseStamped")
    group.add_argument("--ros2-cmd-type", choices=("twist", "twist-stamped"), default="twist",
                       help="geometry_msgs/msg/Twist (default) or TwistStamped")
    group.add_argument("--ros2-keys", choices=("bridge", "rmw_zenoh"), default="bridge",
                       help="Zenoh key convention: zenoh-bridge-ros2dds (default: the topic "
                            "name) or rmw_zenoh (DOMAIN/topic/type/RIHS01 hash)")
    group.add_argument("--ros2-domain", type=bounds.number("--ros2-domain", minimum=0, maximum=232,
                                                               integer=True), default=0, metavar="ID",
                       help="the ROS domain id, for --ros2-keys rmw_zenoh (default 0)")
    group.add_argument("--ros2-offset", action="append", default=[], metavar="ID=X,Y[,THETA]",
                       help="robot ID's pose frame (its odom frame) sits at X, Y facing THETA "
                            "in the scenario's frame (repeatable; default: the same frame)")
    group.add_argument("--ros2-lease", type=bounds.wait("--ros2-lease"), default=1.0, metavar="S",
                       help="a robot whose poses stop for this long is treated as failed "
                            "(default 1 s)")
    add_endpoint_arguments(
        group, prefix="ros2-",
        connect_help="reach the robots on this Zenoh endpoint, e.g. a bridge's "
                     "tcp/192.168.1.21:7447 (repeatable)",
        listen_help="let the robots' bridges connect here (repeatable)",
        config_help="a Zenoh JSON5 config for the session to the robots")


def ros2_topics(args):
    from eflux_runtime.ros2.topics import Ros2Topics, parse_offset

    return Ros2Topics(pose_topic=args.ros2_pose_topic, cmd_topic=args.ros2_cmd_topic,
                      pose_type=args.ros2_pose_type, cmd_type=args.ros2_cmd_type,
                      keys=args.ros2_keys, domain=args.ros2_domain,
                      offsets=dict(parse_offset(o) for o in args.ros2_offset))


def ros2_network(args):
    """The NetworkOptions of a session of its own to the robots, or None (the team's)."""
    from pathlib import Path

    from eflux_core.kernel.errors import InputError
    from eflux_runtime.distributed.transport import NetworkOptions, check_endpoints

    if not (args.ros2_connect or args.ros2_listen or args.ros2_zenoh_config):
        return None
    if args.ros2_zenoh_config and not Path(args.ros2_zenoh_config).is_file():
        raise InputError(f"--ros2-zenoh-config {args.ros2_zenoh_config}: no such file")
    return NetworkOptions(connect=check_endpoints(args.ros2_connect, "--ros2-connect"),
                          listen=check_endpoints(args.ros2_listen, "--ros2-listen"),
                          config_file=args.ros2_zenoh_config)


def passed_on(args) -> list[str]:
    """The ROS 2 arguments as `eflux launch` hands them to its trackers (--ros2-listen is
    not: several trackers cannot listen on one endpoint)."""
    out = ["--ros2", f"--ros2-pose-topic={args.ros2_pose_topic}",
           f"--ros2-cmd-topic={args.ros2_cmd_topic}", f"--ros2-pose-type={args.ros2_pose_type}",
           f"--ros2-cmd-type={args.ros2_cmd_type}", f"--ros2-keys={args.ros2_keys}",
           f"--ros2-domain={args.ros2_domain}", f"--ros2-lease={args.ros2_lease}"]
    out += [f"--ros2-offset={o}" for o in args.ros2_offset]
    out += [f"--ros2-connect={e}" for e in args.ros2_connect]
    if args.ros2_zenoh_config:
        out.append(f"--ros2-zenoh-config={args.ros2_zenoh_config}")
    return out
