"""Runs the hostile corpus (benchmarks/hostile/make_corpus.py) through `eflux scenario
check`, `eflux plan` and `eflux check-plan` under a memory cap and prints what went
wrong: internal errors, tracebacks, warnings that leak to the terminal, hangs (a time
limit per command), deaths by signal or memory, and scenarios where check and plan
disagree about whether the input is valid (exit 2).

    python benchmarks/hostile_inputs.py [--memory-gb 6] [--timeout 180] [--jobs 2] [--keep DIR]

Exit 0 when every file got a clean answer (0, 1 or 2 with one paragraph) and check agrees
with plan on every scenario; 1 otherwise.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent / "hostile"))
import make_corpus  # noqa: E402

BAD_MARKS = ("internal error", "Traceback", "Warning:", "MemoryError", "Segmentation")


def run(cmd: list[str], memory_gb: float, timeout: float) -> dict:
    limit = ["prlimit", f"--as={int(memory_gb * 2**30)}", "--"]
    start = time.monotonic()
    try:
        done = subprocess.run(limit + cmd, capture_output=True, text=True, timeout=timeout,
                              errors="replace")
        rc, out, err = done.returncode, done.stdout, done.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out, err = "timeout", str(exc.stdout or ""), str(exc.stderr or "")
    return {"cmd": cmd, "rc": rc, "out": out, "err": err, "wall": time.monotonic() - start}


def problems(result: dict) -> list[str]:
    found = []
    if result["rc"] == "timeout":
        found.append("hang (time limit)")
    elif result["rc"] not in (0, 1, 2):
        found.append(f"exit {result['rc']}")
    for mark in BAD_MARKS:
        if mark in result["err"] or mark in result["out"]:
            found.append(mark)
    if result["rc"] == 2 and len(result["err"].strip().splitlines()) > 3:
        found.append("error longer than a paragraph")
    return found


def hostile_parser(doc: str, timeout: float) -> argparse.ArgumentParser:
    """The options every hostile harness takes: the memory cap, the time limit, the jobs."""
    parser = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    parser.add_argument("--memory-gb", type=float, default=6.0,
                        help="address-space cap of each command (default 6)")
    parser.add_argument("--timeout", type=float, default=timeout,
                        help=f"time limit of each command in seconds (default {timeout:g})")
    parser.add_argument("--jobs", type=int, default=2, help="commands run at once (default 2)")
    parser.add_argument("--keep", type=Path, help="write the inputs here and keep them")
    return parser


def main() -> int:
    parser = hostile_parser(__doc__, timeout=180.0)
    parser.add_argument("-k", help="only files whose name contains this")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="eflux-hostile-"))
    make_corpus.main(root)
    eflux = str(Path(sys.executable).parent / "eflux")
    reference = root / "open-room.toml"
    reference.write_text(make_corpus.BASE.format(name="open-room"))
    scenarios = sorted((root / "scenarios").glob("*.toml"))
    plans = sorted((root / "plans").glob("*.json"))
    if args.k:
        scenarios = [p for p in scenarios if args.k in p.name]
        plans = [p for p in plans if args.k in p.name]
    jobs = []
    for path in scenarios:
        jobs.append(("check", path, [eflux, "scenario", "check", str(path)]))
        jobs.append(("plan", path, [eflux, "plan", str(path), "--no-record", "-q"]))
        jobs.append(("check-plan", path, [eflux, "check-plan", str(path),
                                          str(root / "plans" / "ok.json")]))
    for path in plans:
        jobs.append(("check-plan", path, [eflux, "check-plan", str(reference), str(path)]))
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda job: (job[0], job[1],
                                             run(job[2], args.memory_gb, args.timeout)), jobs))
    failures, by_scenario = 0, {}
    for command, path, result in results:
        found = problems(result)
        by_scenario.setdefault(path, {})[command] = result["rc"]
        if found:
            failures += 1
            tail = (result["err"].strip().splitlines() or [""])[-1][:300]
            print(f"FAIL {command:10s} {path.parent.name}/{path.name}: {', '.join(found)} "
                  f"(exit {result['rc']}, {result['wall']:.1f} s): {tail}")
    disagreements = 0
    for path, rcs in by_scenario.items():
        if path.parent.name != "scenarios":
            continue
        valid = {c: rc != 2 for c, rc in rcs.items() if rc in (0, 1, 2)}
        if len(set(valid.values())) > 1:
            disagreements += 1
            print(f"DISAGREE {path.name}: " + ", ".join(f"{c} exit {rc}" for c, rc in rcs.items()))
    codes: dict = {}
    for _, _, result in results:
        codes[result["rc"]] = codes.get(result["rc"], 0) + 1
    walls = sorted(r["wall"] for _, _, r in results)
    print(f"# hostile corpus: {len(scenarios)} scenarios, {len(plans)} plans, {len(results)} "
          f"commands under a {args.memory_gb:g} GB cap; exit codes "
          f"{dict(sorted(codes.items(), key=str))}; {failures} bad answers, {disagreements} "
          f"check/plan disagreements; slowest {walls[-1]:.1f} s, median {walls[len(walls) // 2]:.1f} s")
    return 1 if failures or disagreements else 0


if __name__ == "__main__":
    raise SystemExit(main())
