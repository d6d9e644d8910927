"""`eflux tracker`: the tracker process of one robot, on the Zenoh network."""

from __future__ import annotations

import argparse

from eflux_cli import common, network, ros2_options


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "tracker", help="run one robot's tracker as a process on the Zenoh network",
        description="Run the tracker of one robot (default: the `mpc` tracker, the same code "
                    "as in `eflux run`). It declares the liveliness token eflux/T/alive/ID, "
                    "follows the references the coordinator publishes for ID (refusing ones "
                    "for another robot and plans older than the one it follows), and answers "
                    "every state of its robot on eflux/T/robot/ID/state with a command on "
                    "eflux/T/robot/ID/cmd at the control rate. Until a plan arrives it waits "
                    "and says what it waits for. Stop it with Ctrl-C or SIGTERM; the "
                    "coordinator then treats the robot as failed. With --ros2 the robot is a "
                    "ROS 2 robot: its poses come from its odometry topic and its commands go "
                    "to its cmd_vel topic, over Zenoh (no `eflux sim`).",
        epilog=network.NETWORK_HELP + "\n" + ros2_options.ROS2_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    network.add_team_argument(parser)
    parser.add_argument("--robot", required=True, metavar="ID", help="the robot's id, e.g. r1")
    parser.add_argument("--lease", type=float, default=1.0, metavar="S",
                        help="Zenoh lease of this process (transport/link/tx/lease): a hung "
                             "tracker is declared gone after this long (default 1 s; it "
                             "overrides the value of --zenoh-config)")
    parser.add_argument("--use", action="append", default=[], metavar="tracking=ID",
                        help="the tracker implementation (default: mpc; `eflux plugins`)")
    common.add_option_argument(parser)
    network.add_network_arguments(parser)
    ros2_options.add_ros2_arguments(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.inputs.project import find_project
    from eflux_core.kernel.contracts import StageContext, TrackerRequest
    from eflux_core.kernel.errors import InputError
    from eflux_core.kernel.events import EventBus
    from eflux_runtime.distributed.messages import Keys, check_robot_id
    from eflux_runtime.distributed.tracker import TrackerNode
    from eflux_runtime.distributed.transport import open_transport
    from eflux_runtime.selection import select_with


    keys = Keys(args.team)
    robot = check_robot_id(args.robot)
    uses = common.parse_uses(args)
    if set(uses) - {"tracking"}:
        raise InputError(f"eflux tracker only takes --use tracking=ID, not "
                         f"{', '.join(sorted(set(uses) - {'tracking'}))}")
    if args.lease <= 0:
        raise InputError(f"--lease must be positive, got {args.lease}")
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
    with network.stop_on_signals() as stop:
        transport = open_transport(network.network_options(args, lease=args.lease),
                                   f"tracker {robot}", wait=line, stop=stop)
        ros = link = None
        try:
            if topics is not None:
                from eflux_runtime.ros2.link import Ros2Link

                ros = transport if ros_network is None else open_transport(
                    ros_network, f"tracker {robot} (ROS 2)", wait=line, stop=stop)
                link = Ros2Link(transport, ros, keys, robot, topics, lease=args.ros2_lease,
                                say=line)
                link.start()
            node = TrackerNode(transport, keys, robot, make_tracker, say=line,
                               token=link is None)
            node.run(stop)
        finally:
            if link is not None:
                link.close()
            if ros is not None and ros is not transport:
                ros.close()
            transport.close()
        line(f"tracker {robot}: stopped after {node.commands} commands")
        return network.exit_code(stop)
