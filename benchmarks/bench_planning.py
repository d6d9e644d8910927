"""Planning pipeline speed on the embedded default (no LLM).

    python benchmarks/bench_planning.py [--repeat 3] [--only NAME...] [--save F] [--baseline F]

For every built-in scenario: the median planning time T_plan and its split by stage,
the attempts used (N_att), the first attempt's blocking violations (V_1st) and the
refiner's share of T_plan. Targets on a 2-core machine: under 1 s per scenario, under
3 s with 8 robots (the paper's LLM pipeline takes about 430 s).
"""

from __future__ import annotations

import statistics

from benchlib import Report, arguments

from eflux_core.inputs import scenario
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_runtime.plugins import load_registry

STAGE_ORDER = ("path", "analysis", "validation", "scene", "strategy", "waypoints", "refine", "timing")


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="scenario names (default: all built-ins)")
    args = parser.parse_args()
    registry = load_registry(autoload=False)
    report = Report("planning pipeline, embedded default", args.baseline)
    names = args.only or scenario.builtin_names()
    print(f"{'scenario':26s} {'T_plan':>8s} " + " ".join(f"{s[:7]:>7s}" for s in STAGE_ORDER)
          + f" {'N_att':>5s} {'V_1st':>5s} {'refine%':>7s}")
    for name in names:
        problem = scenario.load(name)
        runs = []
        for _ in range(args.repeat):
            result = Planner(problem, registry.select({}), EventBus(lambda e: None)).run()
            runs.append(result)
        total = statistics.median(r.total_time for r in runs)
        stages = {s: statistics.median(r.stage_times.get(s, 0.0) for r in runs) for s in STAGE_ORDER}
        attempts = statistics.median(r.attempts for r in runs)
        first = statistics.median(r.first_blocking or 0 for r in runs)
        admissible = sum(r.admissible for r in runs)
        share = stages["refine"] / total if total else 0.0
        print(f"{name:26s} {total * 1000:7.0f}m " + " ".join(f"{stages[s] * 1000:6.0f}m" for s in STAGE_ORDER)
              + f" {attempts:5.1f} {first:5.1f} {share * 100:6.0f}%"
              + ("" if admissible == len(runs) else f"  only {admissible}/{len(runs)} admissible"))
        big = problem.team.formation.count >= 8
        report.add(f"{name}: T_plan", total, target=3.0 if big else 1.0)
    print()
    failed = report.print()
    report.save(args.save)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
