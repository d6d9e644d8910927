"""`eflux sim`: the world process that stands in for the robots on the Zenoh network."""

from __future__ import annotations

import argparse

from eflux_cli import bounds, common, network, ros2_options


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "sim", help="simulate the robots of a scenario on the Zenoh network",
        description="Simulate the robots of a scenario for the distributed processes: "
                    "integrate the commands on eflux/T/robot/ID/cmd (unicycle kinematics, the "
                    "contact check of `eflux run`), publish every robot's state on "
                    "eflux/T/robot/ID/state, and contacts on eflux/T/contact. A robot without "
                    "a command brakes. Lock-step by default: each period waits for the "
                    "commands of every live tracker, and the clock stands while nothing "
                    "executes, so runs are fast and their simulated times do not depend on "
                    "the machine; --real-time runs at wall-clock speed instead. What a "
                    "command asks is limited as a robot's drive limits it (a_max from the "
                    "speed applied, v_max, ω_max). States are signed with the team key and "
                    "commands checked; a second world for the same team is refused. A robot "
                    "driver that publishes the same state messages replaces this process. "
                    "With --ros2 it plays a team of ROS 2 robots instead, in real time: each "
                    "publishes nav_msgs/msg/Odometry and takes geometry_msgs/msg/Twist over "
                    "Zenoh, as zenoh-bridge-ros2dds carries them (for `eflux tracker --ros2`; "
                    "ROS 2 messages are unsigned CDR, as a ROS 2 robot speaks them).",
        epilog=ros2_options.NETWORK_AND_ROS2_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_scenario_argument(parser)
    network.add_team_argument(parser)
    parser.add_argument("--real-time", action="store_true",
                        help="one control period per period of wall time")
    parser.add_argument("--robot", action="append", default=[], metavar="ID@X,Y[,THETA]",
                        help="an extra robot, parked at (X, Y) facing THETA (radians), which can "
                             "join the team when a tracker for it starts (repeatable)")
    parser.add_argument("--step-timeout", type=bounds.wait("--step-timeout"), default=1.0, metavar="S",
                        help="lock-step: wall time a period waits for the commands before the "
                             "missing ones brake (default 1 s)")
    parser.add_argument("--seed", type=bounds.number("--seed", minimum=0, maximum=bounds.MAX_SEED,
                                                        integer=True), help="seed of the noise (Θ.sim.seed)")
    network.add_lease_argument(parser, "a hung world is declared gone after this long; while "
                                       "it waits for commands it repeats its states every "
                                       "quarter lease")
    network.add_priority_argument(parser, 20, "realtime with --real-time; normal in lock-step, which runs flat out")
    network.add_keys_argument(parser)
    parser.add_argument("--ros2-rate", type=bounds.number("--ros2-rate", minimum=0.1, maximum=1000), default=20.0, metavar="HZ",
                        help="--ros2: how often each robot publishes its pose (default 20 Hz)")
    network.add_network_arguments(parser)
    ros2_options.add_ros2_arguments(parser)
    network.add_stay_argument(parser, "the simulator")
    parser.set_defaults(func=run)


def parse_extra(values, problem) -> dict:
    from eflux_core.inputs.names import check_name, parse_pose
    from eflux_core.kernel.errors import InputError

    out = {}
    for value in values:
        rid, sep, pose = value.strip().partition("@")
        if not sep:
            raise InputError(f"--robot {value[:80]!r}: write ID@X,Y or ID@X,Y,THETA, e.g. "
                             f"r5@1.0,1.0")
        check_name(rid, "--robot: the robot id")
        if rid in problem.team.robot_ids or rid in out:
            raise InputError(f"--robot {value[:80]!r}: robot {rid} is already in the world")
        out[rid] = parse_pose("--robot", pose)
    return out


def run(args) -> int:
    from eflux_core.kernel.errors import InputError
    from eflux_runtime.distributed.messages import Keys
    from eflux_runtime.distributed.presence import announce, refuse_second
    from eflux_runtime.distributed.simulated_world import SimulatedWorld, start_poses
    from eflux_runtime.distributed.transport import open_transport

    keys = Keys(args.team)
    problem = common.load_problem(args)
    if args.step_timeout <= 0:
        raise InputError(f"--step-timeout must be positive, got {args.step_timeout}")
    poses = start_poses(problem, parse_extra(args.robot, problem))
    options = network.network_options(args)
    line = network.say(args.quiet)
    network.set_priority(args, 20, line, "realtime" if args.real_time or args.ros2 else "normal")
    if args.ros2:
        return run_ros2(args, problem, poses, line)
    with network.stop_on_signals() as stop:
        transport = open_transport(options, "simulator", wait=line, stop=stop)
        try:
            refuse_second(transport, keys, "sim", "a simulator",
                          "Two worlds for one team would both move its robots; stop the other "
                          "one first, or give this one another --team.")
            transport.security = network.member_security(args, args.team, "world")
            announce(transport, keys, "sim", robots=tuple(poses), endpoints=())
            node = SimulatedWorld(transport, keys, problem, poses, real_time=args.real_time,
                                  step_timeout=args.step_timeout, lease=args.lease, say=line,
                                  end_with_mission=not args.stay)
            node.run(stop)
        finally:
            transport.close()
        line(f"world: stopped at t={node.t:.1f} s: {node.summary()}")
        return network.exit_code(stop)


def run_ros2(args, problem, poses, line) -> int:
    """The robots as ROS 2 robots, on the ROS 2 network (--ros2-connect ...) or the team's."""
    from eflux_core.kernel.errors import InputError
    from eflux_runtime.distributed.transport import open_transport
    from eflux_runtime.ros2.team import Ros2RobotTeam

    if not 0 < args.ros2_rate <= 1000:
        raise InputError(f"--ros2-rate must be between 0 and 1000 Hz, got {args.ros2_rate}")
    topics = ros2_options.ros2_topics(args)
    options = ros2_options.ros2_network(args) or network.network_options(args)
    with network.stop_on_signals() as stop:
        transport = open_transport(options, "ROS 2 robot team", wait=line, stop=stop)
        try:
            team = Ros2RobotTeam(transport, problem, {r: tuple(p) for r, p in poses.items()},
                                 topics, rate=args.ros2_rate, say=line)
            team.run(stop)
        finally:
            transport.close()
        line(f"ros2 world: stopped after {team.steps} steps")
        return network.exit_code(stop)
