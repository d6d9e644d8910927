"""`eflux run`: plan a scenario with Algorithm 1, then execute the synchronized plan in the
kinematic simulator with one tracker per robot; or, with `--use navigation=ID`, run a
baseline navigator (vrb, sf, deform, orca) on the same simulator instead."""

from __future__ import annotations

import argparse
import sys

from eflux_cli import common, plan_command


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="plan a scenario, then execute it in the simulator and measure it",
        description="Plan a scenario exactly as `eflux plan` does, then execute the "
                    "synchronized reference trajectories in the kinematic simulator with one "
                    "tracker per robot (default: the `mpc` tracker). The recording holds the "
                    "planning events, robot states and tracker commands at the control rate, "
                    "the episode result, and a Foxglove scene. Prints the paper's metrics. "
                    "With --use navigation=vrb (or sf, deform, orca) a baseline navigator plans and "
                    "executes instead, on the same simulator, and is recorded the same way. "
                    "Exit 0 when the episode succeeds, 1 when it ends in contact, deadlock or "
                    "time-out or no admissible plan is found, 2 on bad input.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_scenario_argument(parser)
    parser.add_argument("--fail", action="append", default=[], metavar="ROBOT@SECONDS[:dead]",
                        help="robot ROBOT fails SECONDS into the execution (repeatable) and "
                             "brakes straight on at a_max, or with :dead stops dead: "
                             "the others brake, replan from where they stand with the failed "
                             "robot as an obstacle, and go on; exit 1 (saying why) when no "
                             "admissible motion is left for them")
    parser.add_argument("--trajectory-json", metavar="TRAJ.json", type=common.Path,
                        help="write the executed trajectories, the nominal offsets and the "
                             "metrics in the stable JSON form other tools read")
    common.add_recording_arguments(parser)
    parser.add_argument("--ros2-bag", metavar="BAG.mcap", type=common.Path,
                        help="also write the run's ROS 2 messages (Odometry, Path, TF) as a ROS 2 "
                             "bag: MCAP, profile ros2, CDR only, as rosbag2 writes it (the same "
                             "as `eflux export ros2 RUN.mcap -o BAG.mcap` afterwards)")
    common.add_live_argument(parser, pace=True)
    common.add_stage_arguments(parser)
    common.add_planning_arguments(parser)
    parser.set_defaults(func=run, opens_recording=True)


def run(args) -> int:
    from eflux_runtime.inprocess.runs import run_problem

    pace = common.pace_of(args)
    if args.ros2_bag is not None and args.no_record:
        from eflux_core.kernel.errors import InputError

        raise InputError("--ros2-bag is written from the run's recording; drop --no-record.")
    prep = plan_command.prepare(args, "run")
    problem, record_to = prep.problem, prep.record_to
    failures = failures_of(args.fail, problem)
    note_dead_spacing(failures, prep.stages, prep.reporter.line)
    live = common.live_view(args, f"eflux run {problem.name}")
    try:
        with plan_command.reporting_failures(record_to):
            done = run_problem(args.registry, problem, prep.stages, command="run",
                               observers=[prep.reporter, *([live] if live else [])],
                               record=record_to, on_progress=prep.reporter.progress,
                               say=prep.reporter.line, pace=pace, failures=failures)
    finally:
        if live is not None:
            live.close()
    if done.episode is not None and args.trajectory_json:
        write_trajectory_json(args.trajectory_json, problem, done, force=args.force)
    if args.ros2_bag is not None and done.recording is not None and done.episode is not None:
        from eflux_cli.export_command import export_ros2

        export_ros2(done.recording, args.ros2_bag, force=args.force, flag="--ros2-bag")
    print_run(problem, done, args)
    return done.exit_code


def failures_of(texts, problem):
    """The --fail specifications, each naming a robot of the team."""
    from eflux_core.kernel.errors import InputError
    from eflux_runtime.inprocess.failures import parse_failure

    failures = [parse_failure(text) for text in texts]
    robots = problem.team.robot_ids
    for f in failures:
        if f.robot not in robots:
            raise InputError(f"--fail {f.robot}@{f.t:g}: the team of {problem.name} has no robot "
                             f"{f.robot!r}; its robots are {', '.join(robots)}.")
    return failures


def note_dead_spacing(failures, stages, line) -> None:
    """A robot stopping dead under a timing spaced for robots that brake: one close behind
    it in file may not stop short of it (no hold can make up for a missing braking
    distance); say how to time the plan for it."""
    spacing = getattr(stages.settings_of("timing"), "failure_spacing", None)
    if spacing is None or "dead" in spacing or not any(f.model == "dead" for f in failures):
        return
    line(f"note: the plan is timed for failed robots that brake (failure_spacing={spacing}); "
         f"a robot close behind one that stops dead, in file, may not stop short of it. "
         f"Time it for both with --option time-optimal.failure_spacing=brake-or-dead.")


def print_run(problem, done, args) -> None:
    """What `eflux run` prints: the plan (or the navigator), the episode, what failed."""
    navigator = done.stages.get("navigation")
    if done.planning is not None:
        plan_command.print_summary(problem, done.planning, None if done.episode else
                                   done.recording, args)
    else:
        found = "" if done.episode is not None else " found no plan"
        print(f"{problem.name}: navigator {navigator.id}{found}", file=sys.stdout)
    if done.episode is None:
        common.err(f"eflux: {done.message}")
        return
    if done.planning is None and done.trajectory is not None:
        print(f"  trajectory: {done.trajectory.summary()}", file=sys.stdout)
    print_episode(done.episode, done.metrics, done.wall, done.recording, args)
    print_failures(args.fail, problem, done)
    if not done.success:
        common.err(f"eflux: the episode ended in {done.outcome.replace('_', ' ')}: "
                   f"{done.message}. The recording shows where; `eflux render` draws it.")


def print_failures(texts, problem, done) -> None:
    """Each --fail: where the robot stopped; and how often the others replanned."""
    if not texts or not done.stretches:
        return
    import numpy as np

    from eflux_runtime.inprocess.runs import stitched

    times, robots, poses = stitched(done.stretches)
    for f in failures_of(texts, problem):
        if f.robot not in robots or not len(times) or f.t > times[-1]:
            print(f"  failure: {f.robot} did not fail (the episode ended at t={times[-1]:.1f} s)"
                  if len(times) else f"  failure: {f.robot} did not fail", file=sys.stdout)
            continue
        at = min(int(np.searchsorted(times, f.t)), len(times) - 1)
        x, y = poses[at, robots.index(f.robot), :2]
        rx, ry = poses[-1, robots.index(f.robot), :2]
        how = "stopped dead" if f.model == "dead" else "braked straight on"
        print(f"  failure: {f.robot} failed at t={f.t:g} s at ({x:.2f}, {y:.2f}) m and {how} "
              f"to rest at ({rx:.2f}, {ry:.2f}) m", file=sys.stdout)
    replans = int(done.metrics.get("replans", 0))
    team = done.formation
    after = f", going on as {team.count} robots in a {team.name}" if team is not None else ""
    print(f"  replans: {replans}{after}", file=sys.stdout)


def write_trajectory_json(path, problem, done, *, force: bool = False) -> None:
    """The executed trajectories of every stretch of `done` (a run with failures has
    several; `runs.stitched`), the nominal offsets of the formation it ended in and the
    metrics; the outcome is the last stretch's."""
    import numpy as np

    from eflux_core.kernel.codec import to_data
    from eflux_core.model.execution import TrajectoryFile
    from eflux_runtime.inprocess.runs import stitched

    times, robots, poses = stitched(done.stretches)
    samples = np.concatenate([np.repeat(times[:, None, None], len(robots), 1), poses], axis=2)
    formation = done.formation or problem.team.formation
    last = done.stretches[-1]
    data = to_data(TrajectoryFile(
        scenario=problem.name, success=last.result.success, outcome=last.result.outcome,
        dt=last.dt, robots={rid: [tuple(row) for row in samples[:, i].tolist()]
                            for i, rid in enumerate(robots)},
        nominal_offsets=dict(zip(formation.robot_ids, map(tuple, formation.array.tolist()))),
        metrics={k: float(v) for k, v in done.metrics.items()}))
    common.write_json(path, data, force=force, flag="--trajectory-json")


def print_episode(episode, metrics, wall, record_to, args) -> None:
    out = sys.stdout
    result = episode.result
    speed = result.duration / wall if wall > 0 else float("inf")
    print(f"  episode: {result.outcome} at t={result.duration:.1f} s "
          f"(simulated in {wall:.2f} s, {speed:.0f}x real time)", file=out)
    if "T_tr" in metrics:
        print(f"  T_tr {metrics['T_tr']:.1f} s, e_sim {metrics['e_sim']:.4f}, "
              f"L_total {metrics['L_total']:.2f} m", file=out)
    else:
        print(f"  e_sim {metrics['e_sim']:.4f}, L_total {metrics['L_total']:.2f} m (no T_tr: "
              f"the episode failed)", file=out)
    if "T_tr_ratio" in metrics:
        print(f"  T_tr / single-disc bound {metrics['T_tr_ratio']:.2f} (bound "
              f"{metrics['T_bound']:.2f} s: the {metrics['L_disc']:.2f} m shortest path of one "
              f"r+δ disc at v_max)", file=out)
        print(f"  T_tr / rest-to-rest bound {metrics['T_tr_rest_ratio']:.2f} (bound "
              f"{metrics['T_rest']:.2f} s: that disc from rest to rest under v_max and a_max)",
              file=out)
    elif "T_bound" in metrics:
        print(f"  single-disc bound {metrics['T_bound']:.2f} s, rest-to-rest bound "
              f"{metrics['T_rest']:.2f} s (the {metrics['L_disc']:.2f} m shortest path of one "
              f"r+δ disc at v_max; from rest to rest under v_max and a_max)", file=out)
    separation = metrics.get("min_separation")
    between = f", min separation {separation:.3f} m" if separation is not None else ""
    print(f"  contacts {metrics['contacts']:.0f}, min clearance {metrics['min_clearance']:.3f} m"
          f"{between} (body to body)", file=out)
    print(f"  MPC: {metrics['robot_steps']:.0f} robot-steps, solve median "
          f"{metrics['solve_ms_median']:.2f} ms, p95 {metrics['solve_ms_p95']:.2f} ms, "
          f"fallbacks {metrics['fallbacks']:.0f}", file=out)
    if result.outcome != "success":
        print(f"  {result.message}", file=out)
    common.print_written(out, record_to, "trajectories", getattr(args, "trajectory_json", None))
    if getattr(args, "ros2_bag", None):
        print(f"  ROS 2 bag written to {args.ros2_bag}", file=out)
