"""Replanning after a robot failure, at many moments: how often the survivors reach the goal.

    python benchmarks/bench_failures.py [--scenario NAME|FILE ...] [--robots r1,r2] [--moments 10]

Each scenario is planned once; then each robot in turn fails at `--moments` moments
spread over the plan (5 %, 15 %, ... 95 % of its duration), in one process, as
`eflux run --fail ROBOT@T` does: the team brakes, the survivors replan from where they
stand and execute. Every run ends in one of: success (the survivors at the goal without
contact), a closed passage (exit 1: "no admissible motion exists", the failed robot
blocks a survivor's only way), a replan that found no admissible plan although a way may
exist, or a contact. The last two are what to drive to zero; the table lists them.

--save writes the counts as JSON; --baseline compares the success counts with a saved run.

    python benchmarks/bench_failures.py --unseen [--seeds 1,2 or 13-18] [--kinds funnel,neck]
        [--quick] [--save F] [--baseline F]

runs the failures on seeded maps of named kinds instead (`unseen_failures.py`, with an
independent check of whether a way exists); --quick fails each robot at 55 % only. With
--unseen, --baseline takes a saved --unseen run: the counts side by side, and every run
(map, failed robots, moment) whose class changed.
"""

from __future__ import annotations

import time

from benchlib import Report, arguments

from eflux_core.inputs import scenario
from eflux_core.kernel.contracts import StageContext
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_runtime.inprocess.failures import Failure, execute_with_failures, trackers_of
from eflux_runtime.plugins import load_registry
from eflux_runtime.selection import select_with, settings_options

SCENARIOS = ("challenge-square", "corridor-0.7-square")
CLOSED = "no admissible motion exists"


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--scenario", nargs="+", default=list(SCENARIOS))
    parser.add_argument("--robots", help="comma-separated robots to fail (default: every one)")
    parser.add_argument("--moments", type=int, default=10)
    parser.add_argument("--unseen", action="store_true", help="seeded maps of named kinds")
    parser.add_argument("--seeds", default="1,2", help="--unseen: seeds per kind, e.g. 13-18 or 1,4")
    parser.add_argument("--kinds", help="--unseen: comma-separated kinds (default: every one)")
    parser.add_argument("--quick", action="store_true", help="--unseen: one moment, no pair")
    parser.add_argument("--workers", type=int, default=2, help="--unseen: processes")
    parser.add_argument("--option", action="append", default=[], metavar="ID.KEY=VALUE",
                        help="a plugin's setting, e.g. time-optimal.failure_spacing=off")
    args = parser.parse_args()
    import unseen_failures

    if args.unseen:
        return unseen_failures.run(args)
    registry = load_registry()
    report = Report("replanning after a failure at many moments", args.baseline)
    totals: dict[str, int] = {}
    for name in args.scenario:
        problem = scenario.load(name)
        stages = select_with(registry, {}, settings_options(unseen_failures.options(args)))
        bus = EventBus(lambda e: None)
        result = Planner(problem, stages, bus).run()
        if not result.admissible or result.timed is None:
            print(f"{name}: no admissible plan to fail robots in")
            return 1
        robots = args.robots.split(",") if args.robots else list(problem.team.robot_ids)
        for robot in robots:
            for k in range(args.moments):
                fraction = (k + 0.5) / args.moments
                t = round(fraction * result.timed.duration, 3)
                start = time.perf_counter()
                run = _fail(problem, stages, bus, result, Failure(robot, t))
                outcome = _outcome(run)
                totals[outcome] = totals.get(outcome, 0) + 1
                if outcome not in ("success", "partial", "closed passage"):
                    print(f"  {name} {robot}@{t:.2f} s ({fraction:.0%}): {outcome}: "
                          f"{run.message[:160]}")
                print(f"{name:22s} {robot} {fraction:4.0%} {outcome:16s} "
                      f"{time.perf_counter() - start:5.1f} s", flush=True)
    for outcome in ("success", "partial", "closed passage", "replan failed", "contact"):
        report.add(f"runs: {outcome}", float(totals.get(outcome, 0)))
    failed = report.print(unit="runs", scale=1.0)
    report.save(args.save)
    return failed


def _fail(problem, stages, bus, result, failure: Failure):
    trackers = trackers_of(stages, lambda p: StageContext.for_stage(p, stages, bus, "tracking"))
    return execute_with_failures(problem, stages, bus, result, [failure], trackers)


def _outcome(run) -> str:
    if run.success:
        return "success"
    if run.outcome == "no_admissible_plan":
        return "closed passage" if CLOSED in run.message else "replan failed"
    return "contact" if run.outcome == "contact" else run.outcome


if __name__ == "__main__":
    raise SystemExit(main())
