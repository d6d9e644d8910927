"""Traversal time against the single-disc bound, and the tracking margin, measured.

    python benchmarks/bench_timing.py [--trials 3] [-j 2] [--only NAME...]
        [--fractions 0.8 0.9 0.95 1.0] [--no-margin] [-o DIR] [--save F] [--baseline F]
        [--kinds [KIND ...]] [--seeds N] [--option ID.KEY=VALUE ...]

With --kinds, seeded maps of other kinds (`timing_maps.py`: funnel, chicane, L-turn,
bypasses, field, narrow line; seeds 1..N each, written to DIR/maps) are measured too.

1. The bound. For every built-in scenario (and every trial's jittered start): the exact
   shortest path of one disc of radius r + δ from the start to the goal through the
   obstacles (`eflux_core.numerics.shortest_path`, a tangent visibility graph), divided
   by v_max. No robot of the team can arrive sooner; nor sooner than that disc from
   rest to rest under v_max and a_max (L/v_max + v_max/a_max, the rest-to-rest bound,
   the column /rest).
2. T_tr / bound of EFLUX's executed episodes with the old parameterization (`--use
   timing=synchronized`: cruise at Θ.limits.cruise_fraction of the limits, segment by
   segment) and the default (`time-optimal`), episodes exactly as `eflux bench` runs them
   (trial k: seed 1 + k, actuation noise 0.02, start jitter 0.2 m, a fresh process each),
   beside L_total / (N x shortest path), how close the robots' paths come to the
   disc's. Averages over the successful trials; the target is T_tr <= 1.5 x bound.
3. The tracking margin. EFLUX with the setting time-optimal.reference_fraction = f (the
   fraction of v_max, a_max and ω_max the references use; --option) for every candidate
   f on every built-in scenario: the largest f at which every episode succeeds, no MPC
   solve falls back and the executed clearance stays above δ/2 (body to obstacle, that
   is r + δ/2 from the centre) is the one to use; it is printed beside the default.

Episodes are cached under DIR/cache (default eflux-bench/timing/) like `eflux bench`'s,
so a second run prints at once. The machine's load changes no figure (simulated time).
"""

from __future__ import annotations

import math
import statistics
from functools import cache
from pathlib import Path

import attrs
import timing_maps
from benchlib import Report, arguments

from eflux_core.inputs import scenario
from eflux_core.numerics.shortest_path import rest_to_rest_time, shortest_disc_path
from eflux_plugins.time_optimal_timing import PLUGIN_ID, TimeOptimalSettings
from eflux_runtime.bench import episodes as bench
from eflux_runtime.bench.runner import Cache, Runner
from eflux_runtime.plugins import load_registry

FRACTIONS = (0.8, 0.85, 0.9, 0.95, 1.0)
TARGET = 1.5
REST_TARGET = 1.2


def specs(names, trials: int) -> list[bench.EpisodeSpec]:
    return [bench.EpisodeSpec("main", name, "", "eflux", k, 1 + k, name)
            for k in range(trials) for name in names]


@cache
def disc_length(name: str, start: tuple[float, float]) -> float:
    problem = bench.base_scenario(name)
    path = shortest_disc_path(problem.workspace, problem.obstacles, start, problem.task.goal,
                              problem.team.clearance)
    return math.inf if path is None else path.length


def bound_of(spec: bench.EpisodeSpec, settings: bench.Settings) -> tuple[float, float]:
    """(shortest disc path, its time at v_max) from the episode's own jittered start."""
    problem = bench.episode_problem(spec, settings)
    length = disc_length(spec.scenario, tuple(problem.task.start))
    return length, length / problem.params.limits.v_max


def rest_bound_of(spec: bench.EpisodeSpec, settings: bench.Settings) -> float:
    """The rest-to-rest bound from the episode's own jittered start."""
    limits = bench.episode_problem(spec, settings).params.limits
    return rest_to_rest_time(bound_of(spec, settings)[0], limits.v_max, limits.a_max)


def run(registry, settings, names, trials, jobs, cache):
    runner = Runner(registry, settings, cache, jobs,
                    on_progress=lambda p, r: print(f"\r  {p.done}/{p.total} episodes",
                                                   end="", flush=True))
    records = runner.run(specs(names, trials))
    print("\r", end="")
    return records


def ratios(records, settings) -> dict[str, dict[str, float]]:
    """Per scenario: SR, the mean bound, and the means of `figures` over the successes."""
    out: dict[str, dict[str, float]] = {}
    for name in dict.fromkeys(r.spec.scenario for r in records):
        rs = [r for r in records if r.spec.scenario == name]
        n = bench.base_scenario(name).team.formation.count
        row = {"SR": 100.0 * sum(r.outcome.success for r in rs) / len(rs),
               "bound": statistics.mean(bound_of(r.spec, settings)[1] for r in rs),
               "rest_bound": statistics.mean(rest_bound_of(r.spec, settings) for r in rs)}
        per_episode = [figures(r.outcome.metrics, *bound_of(r.spec, settings), n)
                       | {"rest": r.outcome.metrics["T_tr"] / rest_bound_of(r.spec, settings)}
                       for r in rs if r.outcome.success]
        for key in dict.fromkeys(k for f in per_episode for k in f):
            row[key] = statistics.mean(f[key] for f in per_episode if key in f)
        out[name] = row
    return out


def figures(metrics, length: float, seconds: float, robots: int) -> dict[str, float]:
    """One successful episode's T_tr, T_tr / bound, L_total / (N x disc path) and, where
    the navigator reports them, T_ref / bound and L_lead / disc path."""
    out = {"T_tr": metrics["T_tr"], "ratio": metrics["T_tr"] / seconds,
           "paths": metrics["L_total"] / (robots * length)}
    if "T_ref" in metrics:
        out["reference"] = metrics["T_ref"] / seconds
    if "L_lead" in metrics:
        out["lead"] = metrics["L_lead"] / length
    return out


def print_bound_table(old, new) -> None:
    """Per scenario: the bound, T_tr / bound before and after, and what the rest is made
    of: L_lead / sp (the synchronized team's pace-setting path against the disc's) and
    T_ref / bound (the reference itself, before tracking and the arrival tolerance)."""
    print(f"{'scenario':24s} {'bound':>6s} {'rest':>6s} {'T_tr old':>8s} {'/bound':>6s} "
          f"{'T_tr new':>8s} {'/bound':>6s} {'/rest':>6s} {'SR new':>6s} {'L_total/(N sp)':>14s} "
          f"{'L_lead/sp':>9s} {'T_ref/bound':>11s}")
    for name, row in new.items():
        before = old.get(name, {})
        print(f"{Path(name).stem:24s} {row['bound']:5.2f}s {row['rest_bound']:5.2f}s "
              f"{_f(before.get('T_tr'), 7, 's')} {_f(before.get('ratio'), 6)} "
              f"{_f(row.get('T_tr'), 7, 's')} {_f(row.get('ratio'), 6)} "
              f"{_f(row.get('rest'), 6)} {row['SR']:5.0f}% {_f(row.get('paths'), 14)} "
              f"{_f(row.get('lead'), 9)} {_f(row.get('reference'), 11)}")


def margin_study(registry, settings, names, trials, jobs, cache, fractions):
    """Per candidate fraction: every episode's outcome, fallbacks, clearances."""
    rows = []
    for f in fractions:
        print(f"  reference_fraction {f:g}:")
        with_f = attrs.evolve(settings, options=(f"{PLUGIN_ID}.reference_fraction={f!r}",))
        records = run(registry, with_f, names, trials, jobs, cache)
        metrics = [r.outcome.metrics for r in records]
        ok = [r for r in records if r.outcome.success]
        # body clearance above δ/2 of its scenario: the slack is what is left beyond that
        slack = min((r.outcome.metrics.get("min_clearance", math.inf)
                     - bench.base_scenario(r.spec.scenario).team.safety_margin / 2
                     for r in records), default=math.inf)
        worst = min((m.get("min_clearance", math.inf) for m in metrics), default=math.inf)
        rows.append({
            "f": f, "episodes": len(records), "successes": len(ok),
            "fallbacks": int(sum(m.get("fallbacks", 0) for m in metrics)),
            "clearance": worst, "slack": slack,
            "separation": min((m.get("min_separation", math.inf) for m in metrics),
                              default=math.inf),
            "ratio": statistics.median(r.outcome.metrics["T_tr"] / bound_of(r.spec, settings)[1]
                                       for r in ok) if ok else math.nan,
            "failed": sorted({f"{r.spec.scenario} (seed {r.spec.seed}): {r.outcome.status}"
                              for r in records if not r.outcome.success})})
    print(f"{'fraction':>8s} {'episodes':>8s} {'success':>7s} {'fallbacks':>9s} "
          f"{'min clearance':>13s} {'min separation':>14s} {'median T_tr/bound':>17s}  ok")
    chosen = None
    for row in rows:
        good = row["successes"] == row["episodes"] and row["fallbacks"] == 0 and row["slack"] > 0
        chosen = row["f"] if good else chosen
        print(f"{row['f']:8.2f} {row['episodes']:8d} {row['successes']:7d} {row['fallbacks']:9d} "
              f"{row['clearance']:12.3f}m {row['separation']:13.3f}m {row['ratio']:17.3f}  "
              f"{'yes' if good else 'NO'}")
        for line in row["failed"]:
            print(f"{'':10s}{line}")
    return rows, chosen


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3, help="trials per scenario (seeds 1..N)")
    parser.add_argument("-j", "--jobs", type=int, default=2, help="episodes run at once")
    parser.add_argument("--only", nargs="*", help="built-in scenario names (default: all)")
    parser.add_argument("--fractions", type=float, nargs="*", default=FRACTIONS,
                        help="candidate values of the setting time-optimal.reference_fraction")
    parser.add_argument("--no-margin", action="store_true", help="skip the margin study")
    parser.add_argument("-o", "--out", type=Path, default=Path("eflux-bench") / "timing",
                        help="folder of the episode cache")
    parser.add_argument("--kinds", nargs="*", choices=timing_maps.KINDS,
                        help="seeded maps of these kinds too (default, without names: all)")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per kind (1..N)")
    parser.add_argument("--option", action="append", default=[], metavar="ID.KEY=VALUE",
                        help="a plugin's setting for the time-optimal runs, TOML-valued, e.g. "
                        "\"time-optimal.failure_spacing='off'\"")
    args = parser.parse_args()
    names = args.only or list(scenario.builtin_names())
    if args.kinds is not None:
        names += timing_maps.write(args.out / "maps", args.kinds or timing_maps.KINDS,
                                   range(1, args.seeds + 1))
    registry = load_registry(autoload=False)
    cache = Cache(args.out / "cache")
    settings = bench.Settings(trials=args.trials, options=tuple(args.option))
    old_settings = bench.Settings(trials=args.trials, uses={"timing": "synchronized"})
    report = Report("traversal time against the single-disc bound", args.baseline)

    print(f"# {len(names)} scenarios x {args.trials} trial(s): `synchronized` (before)")
    old = ratios(run(registry, old_settings, names, args.trials, args.jobs, cache), old_settings)
    print("# the same with the default `time-optimal` (after)")
    new = ratios(run(registry, settings, names, args.trials, args.jobs, cache), settings)
    print_bound_table(old, new)
    for name, row in new.items():
        label = Path(name).stem
        report.add(f"{label}: T_tr / single-disc bound", row.get("ratio", math.inf),
                   target=TARGET)
        report.add(f"{label}: T_tr / rest-to-rest bound", row.get("rest", math.inf),
                   target=REST_TARGET)
    if not args.no_margin:
        print(f"\n# tracking margin: every scenario x {args.trials} trial(s) per fraction; "
              f"required: all succeed, no fallbacks, body clearance > δ/2")
        _, chosen = margin_study(registry, settings, names, args.trials, args.jobs, cache,
                                 args.fractions)
        default = TimeOptimalSettings().reference_fraction
        print(f"largest admissible fraction: {chosen}; "
              f"the default of {PLUGIN_ID}.reference_fraction: {default:g}")
        report.add("chosen reference_fraction", chosen if chosen is not None else math.nan)
    print()
    failed = report.print(unit="x", scale=1.0)
    report.save(args.save)
    return 1 if failed else 0


def _f(value, width: int, unit: str = "") -> str:
    return f"{'--':>{width + len(unit)}s}" if value is None else f"{value:{width}.2f}{unit}"


if __name__ == "__main__":
    raise SystemExit(main())
