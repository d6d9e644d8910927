"""`eflux diff`: where two recorded runs part ways."""

from __future__ import annotations

import argparse
import json
import sys

from eflux_cli import common


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "diff", help="compare two recordings stage by stage; name the first difference",
        description="Compare two recorded runs in Algorithm 1's order: scenario, Θ and "
                    "plugins; γ; the narrow regions B; the scene context C; the strategy per "
                    "region A; the attempts and their verdicts; the final plan (deviation per "
                    "robot); the episode. Prints the first stage where they differ and how, "
                    "then every stage. Exit 0 when no stage differs, 1 when one does, 2 when a "
                    "recording cannot be read.",
        epilog="example:\n  eflux diff eflux-runs/before.mcap eflux-runs/after.mcap",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("first", metavar="A.mcap", type=common.Path)
    parser.add_argument("second", metavar="B.mcap", type=common.Path)
    parser.add_argument("--json", action="store_true", help="the comparison as JSON")
    parser.set_defaults(func=run)


def run(args) -> int:
    from eflux_core.kernel.codec import to_data
    from eflux_recordings.reader import read
    from eflux_runtime.offline.compare import compare, first_difference

    a, b = read(args.first, args.registry.kinds), read(args.second, args.registry.kinds)
    for path, recording in ((args.first, a), (args.second, b)):
        if not recording.complete:
            common.err(f"eflux: warning: {path} is incomplete ({recording.damage}); comparing "
                       f"what it holds.")
    diffs = compare(a, b)
    first = first_difference(diffs)
    if args.json:
        print(json.dumps({"first_difference": first.stage if first else None,
                          "stages": to_data(diffs)}, indent=1, ensure_ascii=False))
    else:
        if first is None:
            print(f"{args.first} and {args.second}: no stage differs")
        else:
            print(f"first difference: {first.stage}: {first.details[0]}")
        for diff in diffs:
            print(f"  {diff.stage:9s} {'same' if diff.same else 'DIFFERS'}")
            for line in diff.details:
                print(f"            {line}")
    sys.stdout.flush()
    return 0 if first is None else 1
