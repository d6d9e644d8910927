"""`eflux run`: plan a scenario with Algorithm 1, then execute the synchronized plan in the
kinematic simulator with one tracker per robot; or, with `--use navigation=ID`, run a
baseline navigator (vrb, sf, deform) on the same simulator instead."""

from __future__ import annotations

import argparse
import sys
import time

from eflux_cli import common, plan_command


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="plan a scenario, then execute it in the simulator and measure it",
        description="Plan a scenario exactly as `eflux plan` does, then execute the "
                    "synchronized reference trajectories in the kinematic simulator with one "
                    "tracker per robot (default: the `mpc` tracker). The recording holds the "
                    "planning events, robot states and tracker commands at the control rate, "
                    "the episode result, and a Foxglove scene. Prints the paper's metrics. "
                    "With --use navigation=vrb (or sf, deform) a baseline navigator plans and "
                    "executes instead, on the same simulator, and is recorded the same way. "
                    "Exit 0 when the episode succeeds, 1 when it ends in contact, deadlock or "
                    "time-out or no admissible plan is found, 2 on bad input.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_scenario_argument(parser)
    parser.add_argument("--trajectory-json", metavar="TRAJ.json", type=common.Path,
                        help="write the executed trajectories, the nominal offsets and the "
                             "metrics in the stable JSON form other tools read")
    common.add_recording_arguments(parser)
    common.add_stage_arguments(parser)
    common.add_planning_arguments(parser)
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.kernel.errors import PlanningFailed
    from eflux_core.kernel.pipeline import Planner
    from eflux_core.kernel.session import Run

    options = common.plugin_options(args)  # before the recorder opens its file
    prep = plan_command.prepare(args, "run")
    navigator = prep.stages.get("navigation")
    if navigator is not None and navigator.id != "eflux":
        return run_baseline(args, prep, options)
    problem, record_to = prep.problem, prep.record_to
    with Run(args.registry, problem, command="run", stages=prep.stages,
             observers=prep.observers, run_id=prep.run_id) as session:
        planner = Planner(problem, prep.stages, session.bus, options=options,
                          on_progress=prep.reporter.progress)
        try:
            result = planner.run()
        except PlanningFailed:
            if record_to is not None:
                common.err(f"recorded to {record_to}")
            raise
        if not result.admissible or result.timed is None:
            message = plan_command.no_plan_message(result)
            session.finish("no_admissible_plan", 1, message, stage_times=result.stage_times,
                           metrics=result.metrics())
            plan_command.print_summary(problem, result, record_to, args)
            common.err(f"eflux: {message}")
            return 1
        episode, wall = execute(planner, session.bus, prep.reporter)
        outcome = episode.result
        stage_times = {**result.stage_times, "tracking": wall}
        metrics = {**result.metrics(), **outcome.metrics}
        metrics.update(bound_metrics(problem, metrics))
        if args.trajectory_json:
            write_trajectory_json(args.trajectory_json, problem, episode, metrics)
        code = 0 if outcome.success else 1
        session.finish(outcome.outcome, code, "" if outcome.success else outcome.message,
                       stage_times=stage_times, metrics=metrics)
    plan_command.print_summary(problem, result, None, args)
    print_episode(episode, metrics, wall, record_to, args)
    if not outcome.success:
        common.err(f"eflux: the episode ended in {outcome.outcome.replace('_', ' ')}: "
                   f"{outcome.message}. The recording shows where; `eflux render` draws it.")
    return code


def run_baseline(args, prep, options) -> int:
    """One episode of a navigator other than `eflux`, through `navigation.navigate`'s
    contract; the output, recording and exit codes are those of the eflux path."""
    from eflux_runtime.inprocess.navigation import navigation_context, run_navigator
    from eflux_core.kernel.session import Run

    problem, record_to = prep.problem, prep.record_to
    navigator = prep.stages["navigation"]
    with Run(args.registry, problem, command="run", stages=prep.stages,
             observers=prep.observers, run_id=prep.run_id) as session:
        ctx = navigation_context(problem, prep.stages, session.bus, options=options,
                                 on_progress=prep.reporter.progress)
        prep.reporter.line(f"{'navigation':>10} . navigator {navigator.id}: "
                           f"{navigator.description}")
        outcome = run_navigator(ctx)
        wall = outcome.metrics.get("T_wall", 0.0)
        if outcome.status == "no_plan" or not ctx.episodes:
            session.finish("no_admissible_plan", 1, outcome.message,
                           stage_times={"navigation": wall}, metrics=outcome.metrics)
            print(f"{problem.name}: navigator {navigator.id} found no plan", file=sys.stdout)
            common.err(f"eflux: {outcome.message}")
            return 1
        episode = ctx.episodes[-1]
        metrics = dict(outcome.metrics)
        metrics.update(bound_metrics(problem, metrics))
        if args.trajectory_json:
            write_trajectory_json(args.trajectory_json, problem, episode, metrics)
        code = 0 if outcome.success else 1
        session.finish(outcome.status, code, "" if outcome.success else outcome.message,
                       stage_times={"navigation": wall}, metrics=metrics)
    trajectory = session.bus.last("trajectory")
    print(f"{problem.name}: navigator {navigator.id}", file=sys.stdout)
    if trajectory is not None:
        print(f"  trajectory: {trajectory.payload.summary()}", file=sys.stdout)
    print_episode(episode, metrics, wall, record_to, args)
    if not outcome.success:
        common.err(f"eflux: the episode ended in {outcome.status.replace('_', ' ')}: "
                   f"{outcome.message}. The recording shows where; `eflux render` draws it.")
    return code


def execute(planner, bus, reporter):
    """Run one episode of the planner's synchronized plan; (episode, wall seconds)."""
    from eflux_runtime.inprocess.navigation import run_episode

    tracker_impl = planner.require("tracking")
    trajectory = bus.last("trajectory")
    parents = (trajectory.seq,) if trajectory is not None else ()
    ctx = planner.context("tracking", parents)
    problem, timed = planner.problem, planner.result.timed
    trackers = {rid: tracker_impl.function(rid, problem, ctx) for rid in timed.plan.robots}

    def progress(t: float, message: str) -> None:
        reporter.line(f"{'simulation':>10} . {message}")

    start = time.perf_counter()
    reporter.line(f"{'simulation':>10} . executing {timed.duration:.1f} s of synchronized "
                  f"trajectories with {len(trackers)} {tracker_impl.id} trackers")
    episode = run_episode(problem, timed, trackers, bus, parents=parents,
                          commander=(tracker_impl.id, tracker_impl.version), on_progress=progress)
    return episode, time.perf_counter() - start


def bound_metrics(problem, metrics) -> dict[str, float]:
    """The single-disc bound: L_disc, the shortest path of one disc of radius r + δ from
    the start to the goal; T_bound, its time at v_max; T_tr_ratio = T_tr / T_bound where
    the episode succeeded. Empty when no such path exists."""
    import math

    from eflux_core.numerics.shortest_path import traversal_bound

    length, seconds = traversal_bound(problem)
    if not math.isfinite(seconds) or seconds <= 0:
        return {}
    out = {"L_disc": length, "T_bound": seconds}
    if "T_tr" in metrics:
        out["T_tr_ratio"] = metrics["T_tr"] / seconds
    return out


def write_trajectory_json(path, problem, episode, metrics) -> None:
    import numpy as np

    from eflux_core.kernel.codec import to_data
    from eflux_core.model.execution import TrajectoryFile

    formation = problem.team.formation
    offsets = dict(zip(formation.robot_ids, formation.array.tolist()))
    samples = np.concatenate([np.repeat(episode.times[:, None, None], len(episode.robots), 1),
                              episode.poses], axis=2)  # (T, N, 4): t, x, y, θ
    data = to_data(TrajectoryFile(
        scenario=problem.name, success=episode.result.success, outcome=episode.result.outcome,
        dt=episode.dt,
        robots={rid: [tuple(row) for row in samples[:, i].tolist()]
                for i, rid in enumerate(episode.robots)},
        nominal_offsets={rid: tuple(offsets[rid]) for rid in episode.robots},
        metrics={k: float(v) for k, v in metrics.items()}))
    common.write_json(path, data)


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
    elif "T_bound" in metrics:
        print(f"  single-disc bound {metrics['T_bound']:.2f} s (the {metrics['L_disc']:.2f} m "
              f"shortest path of one r+δ disc at v_max)", file=out)
    separation = metrics.get("min_separation")
    between = f", min separation {separation:.3f} m" if separation is not None else ""
    print(f"  contacts {metrics['contacts']:.0f}, min clearance {metrics['min_clearance']:.3f} m"
          f"{between} (body to body)", file=out)
    print(f"  MPC: {metrics['robot_steps']:.0f} robot-steps, solve median "
          f"{metrics['solve_ms_median']:.2f} ms, p95 {metrics['solve_ms_p95']:.2f} ms, "
          f"fallbacks {metrics['fallbacks']:.0f}", file=out)
    if result.outcome != "success":
        print(f"  {result.message}", file=out)
    if record_to is not None:
        print(f"  recorded to {record_to} (see it: eflux render {record_to} -o run.png)",
              file=out)
    if getattr(args, "trajectory_json", None):
        print(f"  trajectories written to {args.trajectory_json}", file=out)
