"""A team in real time, measured from outside: `eflux launch SCENARIO --real-time` in its
default configuration, watched by a Zenoh session of the benchmark's own, against the
in-process run (`eflux run`) of the same scenario in the same invocation; quiet, or
beside a process that keeps one core busy (started and stopped here).

Figures of one run:
- fallbacks: MPC fallbacks (late or failed solves), from the coordinator's metrics;
- state -> command latency: from a state's arrival at the watcher to the arrival of the
  command answering it (the watcher sits on the same loopback as the world); a state
  never answered counts as infinitely late (so more than 1 % unanswered makes the p99
  infinite), and how many there were is a figure of its own;
- coordinator lag: how long after their arrival the coordinator handled the states it
  judged the episode from, while the team executed (its metric coordinator_lag_max);
- closest approach: the smallest body-to-body gap between two robots (min_separation),
  as a ratio to the in-process run's;
- memory: the largest resident set of the tracker processes together, per robot, and of
  the whole launch (coordinator, world, trackers), per robot.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

HOG = "import os\nos.sched_setaffinity(0, {0})\nwhile True:\n    pass\n"


def in_process(scenario: str, folder: Path) -> dict:
    """`eflux run` of the scenario: its metrics."""
    out = folder / "inprocess.json"
    subprocess.run([sys.executable, "-m", "eflux_cli.main", "run", scenario, "--no-record",
                    "--trajectory-json", out, "-q"], check=True, capture_output=True)
    return json.loads(out.read_text())["metrics"]


def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def children_of(pid: int) -> dict[int, str]:
    """pid -> role ('coordinator', 'sim', 'tracker') of the launch's processes."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(stat[1]) != pid or b"eflux_cli.main" not in cmdline:
            continue
        words = [w.decode() for w in cmdline]
        role = words[words.index("eflux_cli.main") + 1]
        found[int(entry.name)] = role
    return found


class Watcher:
    """Arrival times of every state and command of a team, from a session of its own."""

    def __init__(self, endpoint: str, team: str) -> None:
        from eflux_runtime.distributed.transport import NetworkOptions, open_transport

        self.states: dict[tuple[str, float], float] = {}
        self.commands: dict[tuple[str, float], tuple[float, str]] = {}
        self.transport = open_transport(NetworkOptions(connect=[endpoint]), "bench watcher")
        self.transport.subscribe_raw(f"eflux/{team}/robot/*/state", self._state)
        self.transport.subscribe_raw(f"eflux/{team}/robot/*/cmd", self._command)

    def _state(self, data: bytes, key: str) -> None:
        now = time.monotonic()
        message = json.loads(data)
        self.states.setdefault((message["robot"], round(message["t"], 6)), now)

    def _command(self, data: bytes, key: str) -> None:
        now = time.monotonic()
        message = json.loads(data)
        self.commands.setdefault((message["robot"], round(message["t"], 6)),
                                 (now, message["status"]))

    def latencies(self) -> tuple[list[float], int]:
        """Latencies of the states answered while the team executed (an `ok`, `late` or
        `failed` command, or any command after the first of those), and how many such
        states got no answer at all (the last second is left out: the run ended)."""
        executing = [t for (r, t), (_, status) in self.commands.items()
                     if status in ("ok", "late", "failed")]
        if not executing:
            return [], 0
        start, end = min(executing), max(t for _, t in self.states) - 1.0
        out, missing = [], 0
        self.unanswered = []
        for (robot, t), seen in self.states.items():
            if not start <= t <= end:
                continue
            answer = self.commands.get((robot, t))
            if answer is None:
                missing += 1
                self.unanswered.append((robot, t))
            else:
                out.append(max(answer[0] - seen, 0.0))
        return out, missing

    def close(self) -> None:
        self.transport.close()


def _normal() -> None:
    """In a child: the normal scheduling policy (the benchmark's watcher runs real-time)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


def world_figures(log: Path) -> dict:
    """What the world said of its trackers at the end (`eflux sim`'s last line)."""
    text = log.read_text() if log.exists() else ""
    periods = re.findall(r"(\d+) robot-periods with a tracker, (\d+) without a command in time", text)
    timing = re.findall(r"state to command ([\d.]+) ms median, ([\d.]+) ms p99, ([\d.]+) ms max", text)
    if not periods or not timing:
        return {}
    (total, missing), (median, p99, top) = periods[-1], timing[-1]
    return {"world_periods": int(total), "world_missing": int(missing),
            "world_latency_median": float(median) / 1e3, "world_latency_p99": float(p99) / 1e3,
            "world_latency_max": float(top) / 1e3}


def launch_run(scenario: str, folder: Path, *, loaded: bool, extra: tuple[str, ...] = ()) -> dict:
    """One `eflux launch --real-time` of the scenario; its figures."""
    from eflux_runtime.distributed.priority import take

    take("realtime", 20, lambda text: None)  # the watcher should not lag the team it times
    hog = subprocess.Popen([sys.executable, "-c", HOG], preexec_fn=_normal) if loaded else None
    trajectory = folder / "launch.json"
    launch = subprocess.Popen(
        [sys.executable, "-m", "eflux_cli.main", "launch", scenario, "--real-time", "--no-record",
         "--trajectory-json", trajectory, "--logs", folder / "logs", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_normal)
    watcher, peak = None, {"tracker": 0.0, "all": 0.0}
    done = threading.Event()
    try:
        for line in launch.stderr:
            found = re.search(r"launch: team (\S+) on (\S+):", line)
            if found:
                watcher = Watcher(found.group(2), found.group(1))
                break
        said: list[str] = []  # the coordinator's lines, for what a failed run says
        threading.Thread(target=lambda: said.extend(t for t in launch.stderr if "coordinator:" in t),
                         daemon=True).start()

        def sample() -> None:
            while not done.wait(0.5):
                sizes = {pid: (role, rss_mib(pid)) for pid, role in children_of(launch.pid).items()}
                peak["tracker"] = max(peak["tracker"], sum(m for r, m in sizes.values() if r == "tracker"))
                peak["all"] = max(peak["all"], sum(m for _, m in sizes.values()))

        threading.Thread(target=sample, daemon=True).start()
        launch.wait(timeout=600)
    finally:
        done.set()
        if launch.poll() is None:
            launch.send_signal(signal.SIGINT)
            launch.wait(timeout=30)
        if hog is not None:
            hog.kill()
            hog.wait()
    if watcher is None:
        raise RuntimeError(f"the launch did not start: exit {launch.returncode}")
    latencies, missing = watcher.latencies()
    watcher.close()
    unanswered = watcher.unanswered
    metrics = json.loads(trajectory.read_text())["metrics"] if trajectory.exists() else {}
    robots = len(json.loads(trajectory.read_text())["robots"]) if trajectory.exists() else 1
    answered = len(latencies)
    ordered = sorted(latencies) + [math.inf] * missing
    p99 = ordered[min(len(ordered) - 1, int(0.99 * (len(ordered) - 1)))] if ordered else math.inf
    world = world_figures(folder / "logs" / "sim.log")
    return {**world, "success": launch.returncode == 0,
            "fallbacks": metrics.get("fallbacks", math.nan),
            "latency_p99": p99, "latency_median": ordered[len(ordered) // 2] if ordered else math.inf,
            "unanswered": missing, "answered": answered,
            "coordinator_lag_max": metrics.get("coordinator_lag_max", math.nan),
            "min_separation": metrics.get("min_separation", math.nan),
            "tracker_mib_per_robot": peak["tracker"] / robots,
            "launch_mib_per_robot": peak["all"] / robots,
            "load": os.getloadavg()[0], "unanswered_at": sorted(unanswered, key=lambda e: e[1])[:300],
            "said": [t.strip() for t in said[-12:]]}
