"""Planning pipeline speed on the embedded default (no LLM).

    python benchmarks/bench_planning.py [--repeat 3] [--only NAME...] [--save F] [--baseline F]
    python benchmarks/bench_planning.py --robots [4,6,8,12,16,24,32] [--repeat 3]
    python benchmarks/bench_planning.py --large [128,256] [--repeat 1]

For every built-in scenario: the median planning time T_plan and its split by stage,
the attempts used (N_att), the first attempt's blocking violations (V_1st) and the
refiner's share of T_plan. Targets on a 2-core machine: under 1 s per scenario, under
3 s with 8 robots (the paper's LLM pipeline takes about 430 s).

With --robots: the curve T_plan(N) on challenge-square with N robots on the
scalability suite's square footprint (`eflux bench --suite scalability`), with the cost
per robot, T_plan(N) / T_plan(smallest N) measured in the same run, and the peak memory
resident memory of a fresh process that plans that team once (imports included) and
per robot (the growth over the smallest N, divided by the robots added). Target: N = 32
under 10 s.

With --large: teams of 128 and 256 on a grid 2(r+δ) apart on the challenge map (a 256 grid
does not fit its 8 m; 196 is the largest that does), in a hall (a wall with two 1.5 m doors),
in a field of obstacles 1.2 m apart and on MRPB's shopping mall scaled to hold the grid
(`large_team_maps.py`, sized to the team): T_plan,
its split, whether the plan is admissible, peak memory and memory per robot (peak over
the imports' own, measured in a process that plans 4 robots on the same map, divided by
N). Targets: 128 robots under 10 s, 256 under 60 s.

With --halls: the hall family, seeded (`large_team_maps.hall(count, seed)`: the wall's
thickness, where its doors are and how high the start and goal lie, so γ crosses the wall
at a slant), for teams of 49 to 128 robots: which halls plan admissibly (target: all).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from benchlib import Report, arguments
from large_team_maps import MAPS, hall

from eflux_core.inputs import scenario
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_runtime.bench.episodes import (
    FOOTPRINT,
    ROBOT_COUNTS,
    SCALABILITY_SCENARIO,
    start_is_clear,
    with_team_size,
)
from eflux_runtime.plugins import load_registry

STAGE_ORDER = ("path", "analysis", "validation", "scene", "strategy", "waypoints", "refine", "timing")


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="scenario names (default: all built-ins)")
    parser.add_argument("--robots", nargs="?", const=",".join(map(str, ROBOT_COUNTS)),
                        help="the curve T_plan(N) on challenge-square for these team sizes "
                             "(default 4,6,8,12,16,24,32) instead of the scenarios")
    parser.add_argument("--large", nargs="?", const="128,256",
                        help="teams of these sizes (default 128,256) on the challenge map, "
                             "in a hall, a field and MRPB's mall instead of the scenarios")
    parser.add_argument("--halls", nargs="?", const="49,56,64,72,80,96,112,128",
                        help="seeded halls (large_team_maps.hall: doors and ends drawn per "
                             "seed) for these team sizes: which plan admissibly")
    parser.add_argument("--seeds", default="0,1,2,3", help="--halls: seeds (0: the plain hall)")
    args = parser.parse_args()
    registry = load_registry(autoload=False)
    if args.halls:
        return halls(registry, [int(n) for n in args.halls.split(",")],
                     [int(k) for k in args.seeds.split(",")], args)
    if args.large:
        return large(registry, [int(n) for n in args.large.split(",")], args)
    if args.robots:
        return scaling(registry, [int(n) for n in args.robots.split(",")], args)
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


def plan_once(registry, problem):
    return Planner(problem, registry.select({}), EventBus(lambda e: None)).run()


def peak_memory(n: int, kind: str = "challenge") -> float:
    """Peak resident memory (bytes) of a fresh process that plans a team of n once on
    `kind` (challenge-square or a map of large_team_maps): what planning that team costs,
    imports included. Read from /proc's VmHWM, the high-water mark of the process's own
    memory: Linux carries ru_maxrss across fork and exec, so a child of this benchmark
    reported at least this process's own peak (every map after the first came out at
    the challenge-128 peak)."""
    code = ("import sys; sys.argv = ['x']; import bench_planning as b; "
            "from eflux_runtime.plugins import load_registry; "
            f"b.plan_once(load_registry(autoload=False), b.large_problem({kind!r}, {n})); "
            "print(open('/proc/self/status').read().split('VmHWM:')[1].split()[0])")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=Path(__file__).parent, check=True)
    return float(done.stdout.split()[-1]) * 1024  # VmHWM is in kB


def large_problem(kind: str, n: int):
    """n robots on `kind`: challenge-square on the scalability suite's footprint, or a
    map of large_team_maps sized to the team."""
    if kind == "challenge":
        return with_team_size(scenario.load(SCALABILITY_SCENARIO), n, FOOTPRINT)
    return scenario.loads(MAPS[kind](n))


def large(registry, counts: list[int], args) -> int:
    """T_plan, its split and memory per robot for large teams on every kind of map."""
    report = Report("planning pipeline, large teams", args.baseline)
    print(f"{'map':>9s} {'N':>4s} {'T_plan':>8s} {'valid.':>7s} {'waypts':>7s} {'refine':>7s} "
          f"{'N_att':>5s} {'stations':>8s} {'peak MB':>8s} {'MB/robot':>8s} ok")
    for kind in ("challenge", *MAPS):
        floor = peak_memory(4, kind) / 2 ** 20
        for n in counts:
            problem = large_problem(kind, n)
            if not start_is_clear(problem):
                print(f"{kind:>9s} {n:4d}  -- the team does not fit at its start")
                continue
            runs = [plan_once(registry, problem) for _ in range(args.repeat)]
            total = statistics.median(r.total_time for r in runs)
            stage = {s: statistics.median(r.stage_times.get(s, 0.0) for r in runs)
                     for s in ("validation", "waypoints", "refine")}
            memory = peak_memory(n, kind) / 2 ** 20
            stations = runs[0].final.plan.array.shape[0] if runs[0].final is not None else 0
            print(f"{kind:>9s} {n:4d} {total:7.2f}s {stage['validation']:6.2f}s "
                  f"{stage['waypoints']:6.2f}s {stage['refine']:6.2f}s "
                  f"{statistics.median(r.attempts for r in runs):5.1f} {stations:8d} "
                  f"{memory:8.1f} {(memory - floor) / n:8.2f} "
                  f"{sum(r.admissible for r in runs)}/{len(runs)}")
            report.add(f"{kind}, N={n}: T_plan", total, target=10.0 if n <= 128 else 60.0)
            report.add(f"{kind}, N={n}: MB per robot", (memory - floor) / n)
    print()
    failed = report.print(unit="s", scale=1.0)
    report.save(args.save)
    return 1 if failed else 0


def halls(registry, counts: list[int], seeds: list[int], args) -> int:
    """Every seeded hall of `counts` robots planned once: CPU time, attempts, admissible;
    the count of halls without an admissible plan against a target of none."""
    report = Report("planning pipeline, seeded halls", args.baseline)
    print(f"{'seed':>4s} {'N':>4s} {'CPU s':>7s} {'N_att':>5s} admissible")
    missed = 0
    for seed in seeds:
        for n in counts:
            started = time.process_time()
            result = plan_once(registry, scenario.loads(hall(n, seed)))
            missed += not result.admissible
            print(f"{seed:4d} {n:4d} {time.process_time() - started:7.1f} {result.attempts:5d} "
                  f"{'yes' if result.admissible else 'NO'}", flush=True)
    report.add("halls without an admissible plan", float(missed), target=0.0)
    print()
    failed = report.print(unit="halls", scale=1.0)
    report.save(args.save)
    return 1 if failed else 0


def scaling(registry, counts: list[int], args) -> int:
    report = Report("planning pipeline, T_plan(N) on challenge-square", args.baseline)
    base = scenario.load(SCALABILITY_SCENARIO)
    print(f"{'N':>3s} {'formation':>9s} {'T_plan':>8s} {'per robot':>9s} {'ratio':>6s} "
          f"{'waypts':>7s} {'refine':>7s} {'N_att':>5s} {'V_1st':>5s} {'stations':>8s} "
          f"{'peak MB':>8s} {'MB/robot':>8s} ok")
    first = floor = None
    for n in counts:
        problem = with_team_size(base, n, FOOTPRINT)
        runs = [plan_once(registry, problem) for _ in range(args.repeat)]
        total = statistics.median(r.total_time for r in runs)
        first = first or total
        stages = {s: statistics.median(r.stage_times.get(s, 0.0) for r in runs)
                  for s in ("waypoints", "refine")}
        memory = peak_memory(n) / 2 ** 20
        floor = floor if floor is not None else (memory, n)
        per_robot = (memory - floor[0]) / (n - floor[1]) if n > floor[1] else float("nan")
        admissible = sum(r.admissible for r in runs)
        stations = runs[0].final.plan.array.shape[0] if runs[0].final is not None else 0
        print(f"{n:3d} {problem.team.formation.name:>9s} {total:7.2f}s {total / n * 1000:7.0f}ms "
              f"{total / first:6.2f} {stages['waypoints']:6.2f}s {stages['refine']:6.2f}s "
              f"{statistics.median(r.attempts for r in runs):5.1f} "
              f"{statistics.median(r.first_blocking or 0 for r in runs):5.1f} {stations:8d} "
              f"{memory:8.1f} {per_robot:8.2f} {admissible}/{len(runs)}")
        report.add(f"N={n}: T_plan", total, target=10.0 if n == 32 else None)
        report.add(f"N={n}: T_plan per robot", total / n)
    return report.finish(args.save)


if __name__ == "__main__":
    raise SystemExit(main())
