"""Start-up time of the eflux command (heavy dependencies load only when a stage needs them).

    python benchmarks/bench_cli.py [--repeat 5] [--save F] [--baseline F]

Median wall time of `eflux --help`, `eflux plugins` and `eflux scenario check` in fresh
processes; target: well under a second.
"""

from __future__ import annotations

import subprocess
import sys

from benchlib import Report, arguments, median_time

COMMANDS = {
    "eflux --help": ["--help"],
    "eflux plugins": ["plugins"],
    "eflux scenario check corridor-0.7-square": ["scenario", "check", "corridor-0.7-square"],
}


def main() -> int:
    args = arguments(__doc__.splitlines()[0]).parse_args()
    report = Report("command start-up", args.baseline)
    for name, argv in COMMANDS.items():
        def run(argv: list[str] = argv) -> None:
            subprocess.run([sys.executable, "-m", "eflux_cli.main", *argv], check=True,
                           capture_output=True)
        report.add(name, median_time(run, args.repeat), target=0.5)
    failed = report.print()
    report.save(args.save)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
