"""First plans on seeded maps of named kinds: does the pipeline plan a map no one tuned on?

    python benchmarks/bench_first_plans.py [--kinds maze,neck] [--seeds 1-20] [--workers 2]
        [--save F.json] [--baseline F.json]

Each map of `eflux_core.inputs.map_kinds` is planned once with the default stages, in a
pool of `--workers` processes (one map a process). Prints one row a map (team size,
planned or not, T_plan, T_tr, and why not) and the count planned per kind. Exit 1 if any
map has no plan: every kind's maps are drawn so that one connected way exists.
--save writes the rows as JSON; --baseline compares with a saved run: maps planned in one
and not the other, and every T_tr that changed by more than 0.05 s.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from collections import Counter
from pathlib import Path

from benchlib import seed_list

from eflux_core.inputs import map_kinds
from eflux_core.kernel.errors import EfluxError
from eflux_core.kernel.events import EventBus
from eflux_core.kernel.pipeline import Planner
from eflux_runtime.plugins import load_registry
from eflux_runtime.selection import select_with, settings_options


def _one_map(job: tuple[str, int]) -> dict:
    kind, seed = job
    kind_map = map_kinds.generate(kind, seed)
    stages = select_with(load_registry(), {}, settings_options({}))
    start = time.perf_counter()
    row = {"map": kind_map.name, "kind": kind, "count": kind_map.count}
    try:
        result = Planner(map_kinds.problem(kind_map), stages, EventBus(lambda event: None)).run()
    except EfluxError as error:
        return {**row, "planned": False, "seconds": time.perf_counter() - start,
                "why": " ".join(str(error).split())}
    timed = result.timed
    if not result.admissible or timed is None:
        return {**row, "planned": False, "seconds": time.perf_counter() - start,
                "why": result.final.summary() if result.final else "no plan"}
    return {**row, "planned": True, "seconds": result.total_time, "duration": timed.duration}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kinds", help="comma-separated kinds (default: every one)")
    parser.add_argument("--seeds", default="1-10", help="seeds, e.g. 1-20 or 3,7,9-12")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--save", type=Path, help="write the rows as JSON")
    parser.add_argument("--baseline", type=Path, help="compare with rows saved by --save")
    args = parser.parse_args()
    kinds = args.kinds.split(",") if args.kinds else list(map_kinds.KINDS)
    jobs = [(kind, seed) for seed in seed_list(args.seeds) for kind in kinds]
    load_registry()  # import every module before the pool forks
    planned: Counter[str] = Counter()
    rows = []
    with multiprocessing.get_context("fork").Pool(args.workers, maxtasksperchild=1) as pool:
        for row in pool.imap_unordered(_one_map, jobs):
            rows.append(row)
            planned[row["kind"]] += row["planned"]
            tail = (f"T_tr {row['duration']:5.1f} s" if row["planned"]
                    else f"no plan: {row['why'][:160]}")
            print(f"{row['map']:16s} N={row['count']:<3d} {row['seconds']:6.1f} s  {tail}",
                  flush=True)
    print(f"\n# first plans: {sum(planned.values())} of {len(rows)} maps planned")
    for kind in kinds:
        total = sum(1 for row in rows if row["kind"] == kind)
        print(f"{kind:16s} {planned[kind]:3d} / {total}")
    if args.save:
        args.save.write_text(json.dumps(rows, indent=1))
    if args.baseline:
        compare(rows, json.loads(args.baseline.read_text()))
    return int(sum(planned.values()) < len(rows))


def compare(rows: list[dict], baseline: list[dict]) -> None:
    before = {row["map"]: row for row in baseline}
    common = [row for row in rows if row["map"] in before]
    print(f"\n# against the baseline ({len(common)} maps in both): planned "
          f"{sum(before[r['map']]['planned'] for r in common)} -> {sum(r['planned'] for r in common)}")
    for row in sorted(common, key=lambda r: r["map"]):
        old = before[row["map"]]
        if old["planned"] != row["planned"]:
            print(f"{row['map']:16s} {'now planned' if row['planned'] else 'no longer planned'}")
        elif row["planned"] and abs(row["duration"] - old["duration"]) > 0.05:
            print(f"{row['map']:16s} T_tr {old['duration']:5.1f} -> {row['duration']:5.1f} s")


if __name__ == "__main__":
    raise SystemExit(main())
