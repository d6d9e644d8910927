"""`bench_failures.py --unseen`: failures on seeded maps of named kinds no one tuned on.

The failures and their classification are `eflux_runtime.bench.unseen`'s (also `eflux bench
--suite unseen`); this script runs them in process, a pool of `--workers`, and prints
every run.
"""

from __future__ import annotations

import json
import multiprocessing
from collections import Counter

from benchlib import changed_runs, seed_list

from eflux_core.inputs import map_kinds
from eflux_runtime.bench.unseen import (
    FRACTIONS,
    NOT_PLANNED,
    OUTCOMES,
    QUICK_FRACTIONS,
    fail_robots,
)
from eflux_runtime.plugins import load_registry
from eflux_runtime.selection import select_with, settings_options


def run(args) -> int:
    seeds = seed_list(args.seeds)
    kinds = args.kinds.split(",") if args.kinds else list(map_kinds.KINDS)
    maps = [(kind, seed) for seed in seeds for kind in kinds]
    fractions = QUICK_FRACTIONS if args.quick else FRACTIONS
    load_registry()  # import every module before the pool forks
    jobs = [(kind, seed, fractions, args.quick, options(args)) for kind, seed in maps]
    rows: list[dict] = []
    context = multiprocessing.get_context("fork")
    with context.Pool(args.workers, maxtasksperchild=1) as pool:
        for found in pool.imap_unordered(_one_map, jobs):
            for row in found:
                rows.append(row)
                print(f"{row['map']:16s} N={row['count']:<3d} {row['failed']:8s} "
                      f"{row['fraction']:4.0%} {row['class']:24s} {row['seconds']:5.1f} s"
                      + (f"  {row['message'][:150]}" if row["class"] not in
                         ("arrived", "rightly closed") else ""), flush=True)
    counts = Counter(r["class"] for r in rows)
    print(f"\n# failures on unseen maps: {len(rows)} runs on {len(maps)} maps")
    for outcome in (*OUTCOMES, NOT_PLANNED):
        print(f"{outcome:28s} {counts.get(outcome, 0):5d}")
    print_kind_table(rows)
    if args.baseline:
        compare(rows, counts, json.loads(args.baseline.read_text()))
    if args.save:
        args.save.write_text(json.dumps({"counts": dict(counts), "runs": rows}, indent=1))
    return int(counts.get("contact", 0) + counts.get("replan failed", 0)
               + counts.get("failed robot's contact", 0) > 0)


def compare(rows: list[dict], counts: Counter, baseline: dict) -> None:
    """The counts beside a saved run's (--save), and every run whose class changed."""
    before = baseline.get("counts", {})
    print(f"\n# against the baseline\n{'outcome':28s} {'now':>5s} {'before':>7s}")
    for outcome in (*OUTCOMES, NOT_PLANNED):
        print(f"{outcome:28s} {counts.get(outcome, 0):5d} {before.get(outcome, 0):7d}")
    changed = changed_runs(rows, baseline, ("map", "failed", "fraction"))
    print("\n".join(changed) if changed else "no run changed its class")


def _one_map(job) -> list[dict]:
    kind, seed, fractions, quick, options = job
    kind_map = map_kinds.generate(kind, seed)
    base = {"map": kind_map.name, "kind": kind, "count": kind_map.count}
    stages = select_with(load_registry(), {}, settings_options(options))
    rows = fail_robots(map_kinds.problem(kind_map), stages, fractions, pair=not quick)
    return [{**base, **row} for row in rows]


def options(args) -> dict[str, dict]:
    """The plugins' settings --option ID.KEY=VALUE gives, as {id: {key: value}}."""
    out: dict[str, dict] = {}
    for text in args.option:
        key, _, value = text.partition("=")
        plugin, _, name = key.partition(".")
        out.setdefault(plugin, {})[name] = _value(value)
    return out


def _value(text: str):
    """A setting's value as --option writes it: a number where it reads as one."""
    try:
        return float(text)
    except ValueError:
        return text


def print_kind_table(rows) -> None:
    """The outcomes per map kind, as a Markdown table."""
    by_kind: dict[str, Counter] = {}
    for r in rows:
        by_kind.setdefault(r["kind"], Counter())[r["class"]] += 1
    print("\n| kind | " + " | ".join(OUTCOMES) + " |\n|---|" + "---:|" * len(OUTCOMES))
    for kind, c in by_kind.items():
        print(f"| {kind} | " + " | ".join(str(c.get(o, 0)) for o in OUTCOMES) + " |")
