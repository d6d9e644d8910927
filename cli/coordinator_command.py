"""`eflux coordinator`: plan, publish, watch the team and replan online, over Zenoh."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

from eflux_cli import bounds, common, network, plan_command, run_command

EPISODE_OUTCOMES = ("success", "partial", "contact", "deadlock", "time_limit")


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "coordinator", help="plan a scenario and coordinate its execution over Zenoh",
        description="Plan a scenario as `eflux plan` does, then publish the plan on eflux/T/plan "
                    "and one reference per robot on eflux/T/robot/ID/reference, and watch the "
                    "team: the trackers' liveliness tokens, the robot states, contacts. It "
                    "judges the episode as `eflux run` does (success, contact, deadlock, time "
                    "limit) and replans online when a tracker disappears (the robot failed: it "
                    "stays where it stopped, as an obstacle), a new tracker appears (the robot "
                    "joins: it drives to a rendezvous behind the team, then the team replans "
                    "with it), or `eflux goal` / `eflux formation` ask. On each trigger it "
                    "holds the team, takes the replanning snapshot, replans, and publishes "
                    "the new plan with a higher plan id. Everything it sends and receives is "
                    "recorded to MCAP and its events go to eflux/T/events. It waits for a "
                    "tracker and a state of every robot before it plans. Everything it sends "
                    "is signed with the team key and everything it receives checked; a second "
                    "coordinator for the same team is refused. Prints the summary of "
                    "`eflux run`; exit 0 when the team reaches the goal, 1 when the episode "
                    "fails or no admissible plan is found, 2 on bad input, 130 on Ctrl-C, 143 on "
                    "SIGTERM.",
        epilog=network.NETWORK_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_scenario_argument(parser)
    network.add_team_argument(parser)
    parser.add_argument("--trajectory-json", metavar="TRAJ.json", type=common.Path,
                        help="write the executed trajectories and metrics in the stable form "
                             "of `eflux run --trajectory-json` (times from the first plan's "
                             "start; nominal_offsets of the final team)")
    group = parser.add_argument_group("coordination")
    group.add_argument("--lead", type=bounds.number("--lead", minimum=0, maximum=3600), default=0.5, metavar="S",
                       help="world time between publishing a plan and its start, for every "
                            "tracker to have it and be ready (default 0.5 s)")
    group.add_argument("--start-timeout", type=bounds.wait("--start-timeout"), metavar="S",
                       help="give up (exit 1) if the trackers and robot states have not all "
                            "appeared after this long (default: wait, saying what is missing)")
    group.add_argument("--state-timeout", type=bounds.wait("--state-timeout"), default=10.0, metavar="S",
                       help="end the mission when no robot state arrives for this long "
                            "(default 10 s)")
    network.add_lease_argument(group, "a hung coordinator is declared gone after this long, "
                                      "and the team holds when the world is silent this long")
    network.add_priority_argument(group, 10, "realtime, planning at normal priority")
    common.add_recording_arguments(parser)
    common.add_live_argument(parser)
    common.add_stage_arguments(parser)
    common.add_planning_arguments(parser)
    network.add_team_network_arguments(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.kernel.errors import InputError
    from eflux_core.kernel.events import new_run_id
    from eflux_core.kernel.session import Run
    from eflux_runtime.distributed.coordinator import Coordinator
    from eflux_runtime.distributed.messages import Keys
    from eflux_runtime.distributed.mission import CoordinatorOptions
    from eflux_runtime.distributed.presence import announce, refuse_second
    from eflux_runtime.distributed.priority import cap_memory
    from eflux_runtime.distributed.publisher import ZenohEventPublisher
    from eflux_runtime.inprocess.runs import observers_of

    keys = Keys(args.team)
    for flag, value in (("--lead", args.lead), ("--state-timeout", args.state_timeout),
                        ("--start-timeout", args.start_timeout)):
        if value is not None and value < 0:
            raise InputError(f"{flag} must be 0 or more, got {value}")
    net = network.network_options(args)
    prep = plan_command.prepare(args, "coordinator")
    problem, record_to = prep.problem, prep.record_to
    run_id = new_run_id()
    # the live view's threads start before the priority is taken: they stay at the normal one
    live = common.live_view(args, f"eflux coordinator {problem.name} (team {args.team})")
    network.set_priority(args, 10, prep.reporter.line)
    cap_memory()
    with network.stop_on_signals() as stop:
        transport = open_coordinator_transport(net, keys)
        try:
            refuse_second(transport, keys, "coordinator", "a coordinator",
                          "Two coordinators would split the team between them; stop the other "
                          "one first, or give this one another --team.")
            transport.security = network.member_security(args, args.team, "coordinator")
            announce(transport, keys, "coordinator")
            observers = observers_of(
                [prep.reporter, ZenohEventPublisher(transport, keys.events),
                 *([live] if live else [])], problem, prep.stages, "coordinator", run_id,
                record_to)
            with Run(args.registry, problem, command="coordinator", stages=prep.stages,
                     observers=observers, run_id=run_id) as session:
                coordinator = Coordinator(
                    problem, prep.stages, session.bus, transport, keys,
                    options=CoordinatorOptions(lead=args.lead, start_timeout=args.start_timeout,
                                               state_timeout=args.state_timeout,
                                               lease=args.lease),
                    line=prep.reporter.line, progress=prep.reporter.progress, stop=stop)
                try:
                    outcome = coordinator.run()
                except KeyboardInterrupt:
                    session.finish("interrupted", 130, "interrupted before the mission started")
                    common.err("eflux: interrupted before the mission started")
                    return 130
                code = finish(session, problem, outcome, coordinator, args)
        finally:
            transport.close()
            if live is not None:
                live.close()
    print_outcome(problem, outcome, coordinator, record_to, args)
    return code


def open_coordinator_transport(net, keys):
    """The coordinator's session; when it cannot listen because the endpoint is taken,
    the error names the coordinator of this team that holds it, if one does."""
    from eflux_core.kernel.errors import InputError
    from eflux_runtime.distributed.presence import listener_of
    from eflux_runtime.distributed.transport import open_transport, resolved

    try:
        return open_transport(net, "coordinator", rendezvous=True)
    except InputError as exc:
        listen = resolved(net, rendezvous=True).listen
        who = next(filter(None, (listener_of(e, keys) for e in listen)), "")
        if not who:
            raise
        raise InputError(f"a coordinator of team {keys.team} is already running: {who}. Two "
                         f"coordinators would split the team between them; stop the other one "
                         f"first, or give this one another --team and --listen.") from exc


def finish(session, problem, outcome, coordinator, args) -> int:
    from eflux_runtime.inprocess.runs import no_plan_message

    first = outcome.first
    if not first.admissible or first.timed is None:
        message = no_plan_message(first)
        session.finish("no_admissible_plan", 1, message, stage_times=first.stage_times,
                       metrics=first.metrics())
        return 1
    ended, message = coordinator.ended
    metrics = {**first.metrics(), **(outcome.result.metrics if outcome.result else {})}
    if args.trajectory_json and outcome.trajectory is not None:
        import attrs

        common.write_json(args.trajectory_json, _trajectory_data(
            attrs.evolve(outcome.trajectory, metrics=metrics)),  # with T_plan, N_att, V_1st
            force=args.force, flag="--trajectory-json")
    if ended == "success":
        code = 0
    elif ended == "partial":
        from eflux_core.kernel.errors import PARTIAL_EXIT

        code = PARTIAL_EXIT
    elif ended == "interrupted":
        code = network.exit_code(coordinator.stop) or 130
    else:
        code = 1
    run_outcome = ended if ended in EPISODE_OUTCOMES + ("interrupted", "no_admissible_plan") \
        else "time_limit"
    session.finish(run_outcome, code, "" if code == 0 else message,
                   stage_times=first.stage_times, metrics=metrics)
    return code


def _trajectory_data(trajectory):
    from eflux_core.kernel.codec import to_data

    return to_data(trajectory)


def print_outcome(problem, outcome, coordinator, record_to, args) -> None:
    from eflux_runtime.inprocess.runs import no_plan_message

    first = outcome.first
    if not first.admissible or first.timed is None:
        plan_command.print_summary(problem, first, record_to, args)
        common.err(f"eflux: {no_plan_message(first)}")
        return
    plan_command.print_summary(problem, first, None, args)
    ended, message = coordinator.ended
    for replan in outcome.replans:
        print(f"  replanned at {replan.line()}")
    for why in outcome.refused:
        print(f"  refused: {why}")
    if outcome.trajectory is not None and outcome.result.metrics:
        metrics = {**first.metrics(), **outcome.result.metrics}
        run_command.print_episode(SimpleNamespace(result=outcome.result), metrics,
                                  max(outcome.wall, 1e-9), record_to, args)
    else:
        print(f"  mission: {ended.replace('_', ' ')} at t={outcome.result.duration:.1f} s: {message}")
        if record_to is not None:
            print(f"  recorded to {record_to}")
    if ended == "interrupted":
        common.err("eflux: interrupted; the trackers hold and the recording keeps everything "
                   "up to now")
    elif ended != "success":
        common.err(f"eflux: the mission ended in {ended.replace('_', ' ')}: {message}. The "
                   f"recording shows where; `eflux inspect` lists what happened.")
