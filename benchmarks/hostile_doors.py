"""Runs the hostile inputs of every door (benchmarks/hostile/doors.py: maps, --param,
--option, eflux.toml, [plugins.<id>], numeric flags, seeds, names, key files, special
files, recordings) under a memory cap and prints the unclean outcomes by door: internal
errors, tracebacks, warnings on the terminal, hangs, deaths by signal or memory, errors
longer than a paragraph, and peaks above --peak-mb for these few-KB inputs.

    python benchmarks/hostile_doors.py [--memory-gb 6] [--timeout 120] [--jobs 2]
        [--seed 1] [--sample N] [-k TEXT] [--keep DIR] [--eflux PATH]

A process that serves (coordinator, sim, tracker, launch) and is still running at the
time limit was given valid flags: it counts as "ran", not as a hang. Exit 0 when every
case is clean.
"""

from __future__ import annotations

import os
import random
import resource
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "hostile"))
sys.path.insert(0, str(Path(__file__).parent))
import doors  # noqa: E402
from hostile_inputs import hostile_parser, problems  # noqa: E402

SERVING = ("coordinator", "sim", "tracker", "launch")


def run(argv: list[str], cwd, memory_gb: float, timeout: float, home: Path,
        eflux: str) -> dict:
    cmd = ["prlimit", f"--as={int(memory_gb * 2**30)}", "--", "/usr/bin/time", "-f",
           "PEAK_KB=%M", eflux, *argv]
    env = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
           "PYTHONWARNINGS": "default"}
    start = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            errors="replace", cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # eflux itself, not only prlimit's /usr/bin/time
        out, err = proc.communicate()
        rc = "timeout"
    peak = 0
    lines = []
    for line in err.splitlines():
        if line.startswith("PEAK_KB="):
            peak = int(line.split("=")[1])
        elif not line.startswith("Command exited with non-zero status"):
            lines.append(line)
    return {"argv": argv, "rc": rc, "out": out, "err": "\n".join(lines), "peak_mb": peak / 1024,
            "wall": time.monotonic() - start}


def verdict(door: str, result: dict, peak_mb: float) -> list[str]:
    if result["rc"] == "timeout" and result["argv"][0] in SERVING:
        return []  # serving with valid flags
    found = problems(result)
    if result["peak_mb"] > peak_mb:
        found.append(f"peak {result['peak_mb']:.0f} MB")
    return found


def main() -> int:
    parser = hostile_parser(__doc__, timeout=120.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sample", type=int, help="only this many cases, drawn at random")
    parser.add_argument("--peak-mb", type=float, default=1500.0)
    parser.add_argument("-k", help="only cases whose door or name contains this")
    parser.add_argument("--eflux", default=str(Path(sys.executable).parent / "eflux"),
                        help="the eflux to run (e.g. another checkout's, for a baseline)")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="eflux-doors-"))
    root.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    cases = doors.cases(root, rng)
    if args.k:
        cases = [c for c in cases if args.k in c[0] or args.k in c[1]]
    if args.sample and args.sample < len(cases):
        cases = rng.sample(cases, args.sample)
    home = root / "home"
    home.mkdir(exist_ok=True)
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))

    def one(case):
        door, name, argv, cwd = case
        return case, run(argv, cwd, args.memory_gb, args.timeout, home, args.eflux)

    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(one, cases))
    bad, total = Counter(), Counter()
    for (door, name, _, _), result in results:
        total[door] += 1
        found = verdict(door, result, args.peak_mb)
        if found:
            bad[door] += 1
            tail = (result["err"].strip().splitlines() or [""])[-1][:240]
            print(f"FAIL {door:13s} {name[:48]!s:48s} {', '.join(found)} (exit {result['rc']}, "
                  f"{result['wall']:.1f} s, {result['peak_mb']:.0f} MB): {tail}")
    for door in sorted(total):
        print(f"# {door:13s} {total[door] - bad[door]:4d} clean of {total[door]:4d}")
    peaks = sorted(r["peak_mb"] for _, r in results)
    walls = sorted(r["wall"] for _, r in results)
    print(f"# every door: {len(results) - sum(bad.values())} clean of {len(results)} under a "
          f"{args.memory_gb:g} GB cap; slowest {walls[-1]:.1f} s, largest peak "
          f"{peaks[-1]:.0f} MB, median {peaks[len(peaks) // 2]:.0f} MB")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
