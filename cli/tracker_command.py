"""`eflux tracker`: the tracker process of one or more robots, on the Zenoh network."""

from __future__ import annotations

import argparse

from eflux_cli import common, network, ros2_options


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "tracker", help="run the trackers of one or more robots as a process on the Zenoh network",
        description="Run the trackers of one or more robots (default: the `mpc` tracker, the "
                    "same code as in `eflux run`) in one process. For each robot ID it "
                    "declares the liveliness token eflux/T/alive/ID/<session>, follows the "
                    "references the coordinator publishes for ID (signed with the team key; "
                    "it refuses anything else, references for another robot and plans older "
                    "than the one it follows), and answers every state of its robot on "
                    "eflux/T/robot/ID/state with a command on eflux/T/robot/ID/cmd at the "
                    "control rate, never asking more than the robot's limits from its measured "
                    "speed. It refuses to start when one of its robots already has a tracker. "
                    "Until a plan arrives it waits and says what it waits for. When the "
                    "coordinator falls silent for a lease, it holds its robots. Stop it with "
                    "Ctrl-C or SIGTERM; the coordinator then treats its robots as failed. "
                    "With --ros2 the robots are ROS 2 robots: their poses come from their "
                    "odometry topics and their commands go to their cmd_vel topics, over "
                    "Zenoh (no `eflux sim`).",
        epilog=ros2_options.NETWORK_AND_ROS2_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    network.add_team_argument(parser)
    parser.add_argument("--robot", action="append", required=True, metavar="ID",
                        help="a robot's id, e.g. r1; repeat it for several robots in this "
                             "process (--robot r1 --robot r2)")
    network.add_lease_argument(parser, "a hung tracker is declared gone after this long, and "
                                       "its robots hold when the coordinator is silent this long")
    parser.add_argument("--use", action="append", default=[], metavar="tracking=ID",
                        help="the tracker implementation (default: mpc; `eflux plugins`)")
    common.add_option_argument(parser)
    network.add_priority_argument(parser, 20, "realtime: a control loop must not wait behind other work")
    network.add_team_network_arguments(parser)
    ros2_options.add_ros2_arguments(parser)
    network.add_stay_argument(parser, "the tracker")
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.inputs.project import find_project
    from eflux_core.kernel.contracts import StageContext, TrackerRequest
    from eflux_core.kernel.errors import InputError
    from eflux_core.kernel.events import EventBus
    from eflux_runtime.distributed.messages import Keys, check_robot_id
    from eflux_runtime.distributed.presence import announce, refuse_served
    from eflux_runtime.distributed.tracker import TrackerProcess
    from eflux_runtime.distributed.transport import open_transport
    from eflux_runtime.selection import select_with

    keys = Keys(args.team)
    robots = tuple(check_robot_id(r) for r in args.robot)
    if len(set(robots)) != len(robots):
        raise InputError(f"--robot names a robot twice: {', '.join(robots)}")
    uses = common.parse_uses(args)
    if set(uses) - {"tracking"}:
        raise InputError(f"eflux tracker only takes --use tracking=ID, not "
                         f"{', '.join(sorted(set(uses) - {'tracking'}))}")
    options = network.network_options(args)
    if args.ros2_lease <= 0:
        raise InputError(f"--ros2-lease must be positive, got {args.ros2_lease}")
    topics = ros2_options.ros2_topics(args) if args.ros2 else None
    ros_network = ros2_options.ros2_network(args) if args.ros2 else None
    stages = select_with(args.registry, uses,
                         [find_project().settings, *common.option_layers(args)])
    impl = stages["tracking"]
    if impl is None:
        raise InputError("no tracker implementation is installed; see `eflux plugins`")
    bus = EventBus(lambda event: None)  # a tracker process records nothing itself

    def make_tracker(robot_id: str, problem):
        ctx = StageContext.for_stage(problem, stages, bus, "tracking")
        return impl.function(TrackerRequest(robot_id, problem, real_time=True), ctx)

    line = network.say(args.quiet)
    network.set_priority(args, 20, line)
    name = f"tracker {', '.join(robots)}"
    with network.stop_on_signals() as stop:
        transport = open_transport(options, name, wait=line, stop=stop)
        ros = world = None
        try:
            refuse_served(transport, keys, robots)
            transport.security = network.member_security(args, args.team, "tracker")
            announce(transport, keys, "tracker", robots=robots, endpoints=())
            if topics is not None:
                ros = transport if ros_network is None else open_transport(
                    ros_network, f"{name} (ROS 2)", wait=line, stop=stop)
                world = ros2_world(transport, ros, keys, robots, topics, args, line)
            node = TrackerProcess(transport, keys, robots, make_tracker, lease=args.lease,
                                  say=line, world=world, token=world is None,
                                  end_with_mission=not args.stay)
            node.run(stop)
        finally:
            if world is not None:
                world.close()
            if ros is not None and ros is not transport:
                ros.close()
            transport.close()
        line(f"{name}: stopped after {node.commands} commands ({node.skipped} states "
             f"skipped: a newer one came before they were answered)")
        return network.exit_code(stop)


def ros2_world(transport, ros, keys, robots, topics, args, line):
    """The world link of ROS 2 robots: each robot's poses and commands on `ros`."""
    from eflux_runtime.distributed.world_link import EfluxWorldLink
    from eflux_runtime.ros2.link import Ros2Link, Ros2World

    return Ros2World([Ros2Link(transport, ros, keys, r, topics, lease=args.ros2_lease, say=line)
                      for r in robots], EfluxWorldLink(transport, keys))
