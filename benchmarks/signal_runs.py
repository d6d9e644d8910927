"""Signals at random moments of a run: every one must end the command with 130 (SIGINT)
or 143 (SIGTERM) within about a second, and leave a recording that `eflux audit` reads
whole (not truncated, not tampered) and whose last event says the run was interrupted.

    python benchmarks/signal_runs.py [--runs 12] [--signal INT] [--scenario challenge-square]
                                     [--command run] [--seed 7]

The moments are drawn uniformly over the run's duration (measured once first, without a
signal), from a seeded generator, so a failure can be repeated. Prints one line per run
and the stop latencies (median, max). Exit 1 if any run failed.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EFLUX = [sys.executable, "-m", "eflux_cli.main"]


def audit(path: Path) -> dict:
    done = subprocess.run(EFLUX + ["audit", str(path), "--json"], capture_output=True,
                          text=True, timeout=300)
    try:
        return json.loads(done.stdout)[0]
    except (ValueError, IndexError, KeyError):
        return {"status": f"unreadable (exit {done.returncode}): {done.stderr.strip()[-200:]}"}


def last_outcome(path: Path) -> str:
    done = subprocess.run(EFLUX + ["inspect", str(path), "--json", "--kind", "run_finished"],
                          capture_output=True, text=True, timeout=300)
    try:
        return json.loads(done.stdout)[-1]["payload"]["outcome"]
    except (ValueError, IndexError, KeyError, TypeError):
        return ""


def one_run(args, where: Path, delay: float, signum: int, index: int) -> dict:
    path = where / f"run-{index}.mcap"
    command = EFLUX + [args.command, args.scenario, "-o", str(path), "-q"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    if proc.poll() is not None:  # it finished first: nothing to interrupt
        proc.communicate()
        return {"delay": delay, "rc": proc.returncode, "finished": True}
    sent = time.monotonic()
    proc.send_signal(signum)
    try:
        out, err = proc.communicate(timeout=30)
        latency = time.monotonic() - sent
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        latency = float("inf")
    result = {"delay": delay, "rc": proc.returncode, "latency": latency,
              "stderr": err.strip().splitlines()[-1:] if err.strip() else []}
    if path.exists():
        report = audit(path)
        result["audit"] = report.get("status")
        result["complete"] = report.get("complete")
        result["outcome"] = last_outcome(path)
    else:
        result["audit"] = "no recording"
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=12)
    parser.add_argument("--signal", choices=("INT", "TERM"), default="INT")
    parser.add_argument("--scenario", default="challenge-square")
    parser.add_argument("--command", default="run")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    signum = getattr(signal, "SIG" + args.signal)
    expected = 128 + signum
    rng = random.Random(args.seed)
    with tempfile.TemporaryDirectory(prefix="eflux-signals-") as tmp:
        where = Path(tmp)
        started = time.monotonic()
        subprocess.run(EFLUX + [args.command, args.scenario, "-o", str(where / "full.mcap"), "-q"],
                       capture_output=True, timeout=900)
        duration = time.monotonic() - started
        print(f"# {args.command} {args.scenario} takes {duration:.1f} s here; "
              f"{args.runs} x SIG{args.signal} at random moments (seed {args.seed})")
        failures, latencies = 0, []
        for index in range(args.runs):
            delay = rng.uniform(0.3, duration)
            r = one_run(args, where, delay, signum, index)
            if r.get("finished"):
                print(f"skip at {delay:6.2f} s: it had finished (exit {r['rc']})")
                continue
            recording_ok = r["audit"] == "clean" and r.get("complete") and \
                r.get("outcome") == "interrupted"
            no_recording_yet = r["audit"] == "no recording" and delay < 1.0
            ok = r["rc"] == expected and r["latency"] < 2.0 and (recording_ok or no_recording_yet)
            failures += not ok
            latencies.append(r["latency"])
            print(f"{'ok  ' if ok else 'FAIL'} at {delay:6.2f} s: exit {r['rc']}, stopped in "
                  f"{r['latency']:.2f} s, audit {r['audit']}, complete {r.get('complete')}, "
                  f"outcome {r.get('outcome')} {' '.join(r['stderr'])}")
        print(f"# {len(latencies) - failures}/{len(latencies)} interrupted runs ok; stop latency median "
              f"{statistics.median(latencies or [0.0]):.2f} s, max {max(latencies or [0.0]):.2f} s")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
