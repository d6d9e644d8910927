"""Throughput of `eflux bench`: episodes per second, and what a process per episode costs.

    python benchmarks/bench_episodes.py [--repeat 1] [--trials 2] [-j N] [--save F] [--baseline F]

Runs `eflux bench --suite main --fresh` on every navigator x the five scenarios x the
triangle formation into a temporary directory, with -j 1 and with -j N (default: the
number of cores), and reports per navigator the median episode wall time (T_wall, inside
the episode's process) and, per run, the wall time per episode and the overhead of the
fresh processes ((wall x jobs - sum of T_wall) / episodes). The full main comparison is
800 episodes; its target is 30 minutes on 2 cores, 4.5 s of wall time per episode per core.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import Report, arguments

SCENARIOS = "corridor-1.2,corridor-0.7,large-obstacle,sparse-field,dense-field"


def bench_once(out: Path, trials: int, jobs: int) -> tuple[float, dict]:
    argv = [sys.executable, "-m", "eflux_cli.main", "bench", "--suite", "main", "--fresh",
            "--no-plots", "-q", "--scenarios", SCENARIOS, "--formations", "triangle",
            "--trials", str(trials), "-j", str(jobs), "-o", str(out)]
    start = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True)
    return time.perf_counter() - start, json.loads((out / "bench.json").read_text())


def main() -> int:
    import os

    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2, help="trials per cell")
    parser.add_argument("-j", "--jobs", type=int, default=os.cpu_count() or 1)
    parser.set_defaults(repeat=1)
    args = parser.parse_args()
    report = Report("eflux bench throughput", args.baseline)
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in sorted({1, args.jobs}):
            walls, data = [], None
            for k in range(args.repeat):
                wall, data = bench_once(Path(tmp) / f"j{jobs}-{k}", args.trials, jobs)
                walls.append(wall)
            wall = statistics.median(walls)
            records = data["records"]
            inside = sum(r["outcome"]["metrics"].get("T_wall", 0.0) for r in records)
            n = len(records)
            report.add(f"-j {jobs}: wall per episode ({n} episodes)", wall / n,
                       target=4.5 / jobs if jobs > 1 else None)
            report.add(f"-j {jobs}: process overhead per episode", max(wall * jobs - inside, 0) / n)
            print(f"-j {jobs}: {n / wall:.2f} episodes/s", file=sys.stderr)
            if jobs == 1:
                methods: dict[str, list[float]] = {}
                for r in records:
                    methods.setdefault(r["spec"]["method"], []).append(
                        r["outcome"]["metrics"].get("T_wall", 0.0))
                for method, times in sorted(methods.items()):
                    report.add(f"{method}: median episode T_wall", statistics.median(times))
    failed = report.print(unit="s", scale=1.0)
    report.save(args.save)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
