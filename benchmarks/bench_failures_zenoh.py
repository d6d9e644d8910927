"""Robot failures over Zenoh with real processes, on seeded maps of named kinds.

    python benchmarks/bench_failures_zenoh.py [--kinds funnel,chicane] [--seeds 1] [--quick]
        [--maps funnel-1,...] [--timeout 240] [--keep DIR] [--save F.json] [--baseline F.json]

For each map (`eflux_core.inputs.map_kinds`, teams of 4 to 8): the scenario is written to
a temporary folder and run with `eflux launch FILE --real-time --trackers K` as a real
subprocess, watched by a Zenoh session of the benchmark's own. When the plan being
executed reaches a chosen fraction (25, 55 or 85 %) of its duration, one tracker process
is killed with SIGKILL: with K equal to the team's size it serves one robot, with fewer
it serves two or three, which then fail in the same instant. Each run is classified as
the in-process benchmark does (`eflux_runtime.bench.unseen`: arrived, partial, rightly
closed, contact, failed robot's contact, replan failed), judged independently: contacts
from the world's states (shapely bodies), and a way to the goal with `map_kinds.way_exists`
over where the failed robots and the survivors came to rest. Every run ends within
--timeout (the launch is stopped, then killed) and leaves no process behind.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from benchlib import Report, arguments, seed_list
from unseen_failures import print_kind_table

from eflux_core.inputs import map_kinds
from eflux_runtime.bench.unseen import OUTCOMES
from eflux_runtime.distributed.local import free_port, team_processes

KINDS = ("funnel", "chicane", "l-turn", "bypasses", "neck", "u-turn", "comb", "field")
FRACTIONS = (0.25, 0.55, 0.85)
#: robots per tracker process in the three runs of a map
LAYOUTS = (1, 2, 3)
NOT_RUN = "not run"  # the first plan never came (no admissible plan for the whole team)
ARRIVAL_SLACK = 0.5  # m beyond the goal area a survivor at rest counts as held away


class Watch:
    """A Zenoh session on the launch's network: the plans' times, the mission, every
    robot state; it kills `victim` (a pid) once plan time reaches `at`."""

    def __init__(self, endpoint: str, team: str) -> None:
        from eflux_runtime.distributed.messages import Keys, MissionState, PlanMessage, RobotState
        from eflux_runtime.distributed.transport import NetworkOptions, open_transport

        self.t0: dict[int, float] = {}
        self.duration = 0.0
        self.mission = None
        self.states: dict[float, dict[str, tuple[float, float]]] = {}
        self.victim: int | None = None
        self.at = math.inf
        self.killed_at: float | None = None
        self.killed_wall = math.inf
        self.gone_wall = math.inf  # the first of the victim's tokens seen to go, here
        self.hold_wall = math.inf  # the coordinator's first hold after the kill
        self.group: tuple[str, ...] = ()
        self.lock = threading.Lock()
        keys = Keys(team)
        self.session = open_transport(NetworkOptions(connect=[endpoint]), "bench")
        self.session.subscribe(keys.plan, PlanMessage, self._plan, latched=True)
        self.session.subscribe(keys.mission, MissionState, self._mission, latched=True)
        self.session.subscribe(keys.state(), RobotState, self._state)
        self.session.watch(keys.alive(), self._token)

    def _token(self, key: str, alive: bool) -> None:
        robot = key.split("/")[-2]
        if not alive and robot in self.group and self.gone_wall == math.inf and \
                self.killed_wall < math.inf:  # not a token that flapped before the kill
            self.gone_wall = time.monotonic()

    def _plan(self, plan, key, envelope=None) -> None:
        with self.lock:
            self.t0[plan.plan_id] = plan.t0
            if plan.kind == "team" and not self.duration:
                self.duration = plan.timed.duration

    def _mission(self, mission, key, envelope=None) -> None:
        self.mission = mission
        if mission.mode == "hold" and self.hold_wall == math.inf and \
                self.killed_wall < math.inf:
            self.hold_wall = time.monotonic()

    def _state(self, state, key, envelope=None) -> None:
        with self.lock:
            self.states.setdefault(round(state.t, 3), {})[state.robot] = tuple(state.pose[:2])
            mission = self.mission
            if (self.victim is None or self.killed_at is not None or mission is None
                    or mission.mode != "executing" or mission.plan_id not in self.t0):
                return
            if state.t - self.t0[mission.plan_id] >= self.at:
                os.kill(self.victim, signal.SIGKILL)  # at once, on Zenoh's thread
                self.killed_wall = time.monotonic()
                self.killed_at = state.t - self.t0[mission.plan_id]

    def close(self) -> None:
        self.session.close()


def wait_for(condition, deadline: float, launch: subprocess.Popen, interval: float = 0.05):
    """The first truthy value of condition() before `deadline` (monotonic) while the
    launch runs; None otherwise."""
    while time.monotonic() < deadline and launch.poll() is None:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    return None


def stop(launch: subprocess.Popen, team: str) -> int:
    """End the launch (SIGTERM to its group, SIGKILL after a grace) and every process of
    its team; how many had to be killed by pid afterwards."""
    for sig, grace in ((signal.SIGTERM, 20.0), (signal.SIGKILL, 5.0)):
        if launch.poll() is None:
            try:
                os.killpg(launch.pid, sig)
                launch.wait(timeout=grace)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
    left = team_processes(team)
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return len(left)


def one_run(kind_map, per_process: int, which: int, fraction: float, timeout: float,
            keep: Path | None = None) -> dict:
    """Launch the map, kill tracker process `which` (0 first, 1 middle, 2 last) at
    `fraction` of the plan, judge the outcome: a row."""
    from eflux_cli.launch_command import tracker_groups
    from eflux_runtime.distributed.keys import init_team

    problem = map_kinds.problem(kind_map)
    robots = problem.team.robot_ids
    trackers = math.ceil(len(robots) / per_process)
    groups = tracker_groups(robots, trackers)
    group = groups[(0, len(groups) // 2, len(groups) - 1)[which]]
    row = {"map": kind_map.name, "kind": kind_map.kind, "count": len(robots),
           "trackers": len(groups), "failed": "+".join(group), "fraction": fraction}
    team = f"bfz-{os.getpid()}-{kind_map.name}-{which}{per_process}"
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench-failures-zenoh-") as tmp:
        folder = Path(tmp)
        scenario_file = folder / f"{kind_map.name}.toml"
        scenario_file.write_text(kind_map.text)
        init_team(team, folder / "keys")
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        trajectory = folder / "traj.json"
        launch = subprocess.Popen(
            [sys.executable, "-m", "eflux_cli.main", "launch", str(scenario_file), "--real-time",
             "--team", team, "--port", endpoint.rsplit(":", 1)[1], "--keys", str(folder / "keys"),
             "--trackers", str(len(groups)), "--logs", str(folder / "logs"), "--no-record",
             "--trajectory-json", str(trajectory)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        out: dict[str, str] = {}
        readers = [threading.Thread(target=lambda s=s, k=k: out.__setitem__(k, s.read()),
                                    daemon=True)
                   for k, s in (("stdout", launch.stdout), ("stderr", launch.stderr))]
        for reader in readers:
            reader.start()
        deadline = start + timeout
        watch = None
        try:
            watch = _watch(endpoint, team, deadline, launch)
            victim = wait_for(lambda: _tracker_pid(team, group), deadline, launch)
            if watch is not None and victim is not None:
                watch.victim, watch.group = victim, group
                if wait_for(lambda: watch.duration, deadline, launch):
                    watch.at = fraction * watch.duration
            code = launch.wait(timeout=max(deadline - time.monotonic(), 1.0))
        except subprocess.TimeoutExpired:
            code = None
        finally:
            left = stop(launch, team)
            for reader in readers:
                reader.join(timeout=10)
            if watch is not None:
                watch.close()
        row.update(seconds=time.monotonic() - start, code=code, left_behind=left,
                   killed_at=None if watch is None else watch.killed_at,
                   duration=0.0 if watch is None else watch.duration,
                   token_ms=_after(watch, "gone_wall"), hold_ms=_after(watch, "hold_wall"))
        label, message = judge(problem, watch, group, code, out.get("stdout", ""),
                               out.get("stderr", ""))
        if keep is not None:
            _keep(keep / f"{kind_map.name}-{row['failed']}-{fraction:.0%}", folder, out)
    row.update({"class": label, "message": message})
    return row


def _after(watch: Watch | None, what: str) -> float | None:
    """Milliseconds from the kill to `what` (None: not seen)."""
    if watch is None or not math.isfinite(getattr(watch, what) - watch.killed_wall):
        return None
    return 1000 * (getattr(watch, what) - watch.killed_wall)


def _keep(where: Path, folder: Path, out: dict) -> None:
    import shutil

    shutil.copytree(folder / "logs", where, dirs_exist_ok=True)
    for name, text in out.items():
        (where / f"launch.{name}").write_text(text)
    if (folder / "traj.json").exists():
        shutil.copy(folder / "traj.json", where)


def _watch(endpoint: str, team: str, deadline: float, launch) -> Watch | None:
    from eflux_runtime.distributed.transport import probe

    if wait_for(lambda: not probe(endpoint), deadline, launch) is None:
        return None
    return Watch(endpoint, team)


def _tracker_pid(team: str, group: tuple[str, ...]) -> int | None:
    wanted = " ".join(f"--robot={r}" for r in group)
    return next((pid for pid, line in team_processes(team).items()
                 if " tracker " in line and wanted in line), None)


def judge(problem, watch: Watch | None, failed, code, stdout: str, stderr: str) -> tuple[str, str]:
    """One of OUTCOMES (or NOT_RUN) for a launch: survivors' contacts from the world's
    states, then the coordinator's end, then `way_exists` over where everyone rested."""
    ended = re.search(r"episode: \w+[^\n]*", stdout)
    lines = (stdout + stderr).strip().splitlines()
    said = ended.group(0) if ended else (lines[-1] if lines else "")
    if code is None:
        return "replan failed", f"timeout: {said}"
    if watch is None or watch.killed_at is None:
        return NOT_RUN, f"exit {code}, no tracker killed: {said}"
    touches = contacts(problem, watch.states)
    survivors = [c for c in touches if c[1] not in failed or (c[3] and c[3] not in failed)]
    mission = watch.mission
    outcome = mission.outcome if mission is not None and mission.mode == "done" else ""
    if survivors:
        t, robot, other, _ = survivors[0]
        return "contact", f"{robot} touches {other} at t={t:.1f} s ({len(survivors)} samples)"
    if code == 0 and outcome == "success":
        return "arrived", said
    last = {r: p for t in sorted(watch.states) for r, p in watch.states[t].items()}
    rest = [last[r] for r in failed if r in last]
    if code == 3 or outcome == "partial":  # right only if those held have no way either
        ways = map_kinds.way_exists(problem, rest, held_away(problem, last, failed))
        if not any(ways.values()):
            return "partial", said
        return "replan failed", f"partial, though {sum(ways.values())} of {len(ways)} held " \
                                f"have a way: {said}"
    if outcome == "contact":
        if touches:
            t, robot, other, _ = touches[0]
            return "failed robot's contact", f"{robot} touches {other} at t={t:.1f} s: {said}"
        return "contact", f"the coordinator says contact: {mission.message[:200]}"
    ways = map_kinds.way_exists(problem, rest, {r: p for r, p in last.items() if r not in failed})
    if outcome == "no_admissible_plan" and not any(ways.values()):
        return "rightly closed", mission.message[:200]
    why = mission.message if mission is not None else said
    return "replan failed", (f"{outcome or f'exit {code}'}: {sum(ways.values())} of {len(ways)} "
                             f"have a way: {why[:200]}")


def held_away(problem, last: dict, failed) -> dict:
    """Survivors that rested outside the goal area (`map_kinds.goal_reach`) by more than
    ARRIVAL_SLACK."""
    reach = map_kinds.goal_reach(problem) + ARRIVAL_SLACK
    return {r: p for r, p in last.items()
            if r not in failed and math.dist(p, problem.task.goal) > reach}


def contacts(problem, states: dict) -> list[tuple[float, str, str, str]]:
    """(t, robot, what, the other robot or '') of every body that touches the boundary,
    an obstacle or another body at a sample of the world's states where every robot is
    known: shapely bodies."""
    import numpy as np
    import shapely

    r = problem.team.robot_radius
    room = shapely.Polygon(problem.workspace.boundary)
    blocked = {o.id: shapely.Polygon(o.vertices, o.holes) for o in problem.obstacles}
    robots = problem.team.robot_ids
    found = []
    for t in sorted(states):
        here = states[t]
        if len(here) < len(robots):
            continue
        xy = np.array([here[k] for k in robots])
        bodies = shapely.buffer(shapely.points(xy), r, quad_segs=16)
        for i, body in enumerate(bodies):
            if not room.contains(body):
                found.append((t, robots[i], "the boundary", ""))
            found += [(t, robots[i], name, "") for name, o in blocked.items() if body.intersects(o)]
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(robots)) * 1e3
        found += [(t, robots[i], f"robot {robots[j]}", robots[j]) for i, j in zip(*np.nonzero(gaps < 2 * r))
                  if i < j]
    return found


def cases(kinds, seeds, quick: bool) -> list[tuple]:
    """(map, robots per process, which process, fraction): three runs per map, each
    layout once, the moments and the killed process rotating over the maps."""
    maps = [m for kind in kinds for seed in seeds
            if 4 <= (m := map_kinds.generate(kind, seed)).count <= 8]
    out = []
    for i, m in enumerate(maps):
        for j, per_process in enumerate(LAYOUTS[1:2] if quick else LAYOUTS):
            k = (i + j) % 3
            out.append((m, per_process, k, 0.55 if quick else FRACTIONS[k]))
    return out


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.add_argument("--kinds", default=",".join(KINDS))
    parser.add_argument("--seeds", default="1")
    parser.add_argument("--quick", action="store_true",
                        help="funnel and chicane only, two robots per process, at 55 %%")
    parser.add_argument("--timeout", type=float, default=240.0, help="wall seconds per run")
    parser.add_argument("--keep", type=Path, help="copy each run's logs into this folder")
    parser.add_argument("--maps", help="comma-separated map names (kind-seed) to run only")
    args = parser.parse_args()
    kinds = ("funnel", "chicane") if args.quick else tuple(args.kinds.split(","))
    rows = []
    for kind_map, per_process, which, fraction in cases(kinds, seed_list(args.seeds),
                                                        args.quick):
        if args.maps and kind_map.name not in args.maps.split(","):
            continue
        row = one_run(kind_map, per_process, which, fraction, args.timeout, args.keep)
        rows.append(row)
        print(f"{row['map']:14s} N={row['count']} K={row['trackers']} {row['failed']:10s} "
              f"{fraction:4.0%} {row['class']:22s} {row['seconds']:5.1f} s "
              f"{_ms(row.get('token_ms'))} {_ms(row.get('hold_ms'))}"
              + ("" if row["class"] == "arrived" else f"  {row['message'][:200]}"), flush=True)
    counts = Counter(r["class"] for r in rows)
    report = Report("failures over Zenoh: tracker processes killed under eflux launch "
                    "--real-time", args.baseline)
    for outcome in (*OUTCOMES, NOT_RUN):
        report.add(f"runs: {outcome}", float(counts.get(outcome, 0)))
    report.add("runs: several robots failed at once",
               float(sum("+" in r["failed"] and r["class"] != NOT_RUN for r in rows)))
    report.add("processes left behind", float(sum(r["left_behind"] for r in rows)))
    for name, what in (("token seen gone after the kill", "token_ms"),
                       ("coordinator's hold after the kill", "hold_ms")):
        seen = sorted(r[what] for r in rows if r.get(what) is not None)
        if seen:
            report.add(f"{name}: median ms", seen[len(seen) // 2])
            report.add(f"{name}: max ms", seen[-1])
    print()
    report.print(unit="runs", scale=1.0)
    print_kind_table(rows)
    report.save(args.save)
    if args.save:  # every run too, beside the figures a --baseline compares
        saved = json.loads(args.save.read_text())
        args.save.write_text(json.dumps({**saved, "runs": rows}, indent=1))
    return int(any(counts.get(o, 0) for o in ("contact", "failed robot's contact",
                                               "replan failed")))


def _ms(value: float | None) -> str:
    return f"{'-' if value is None else f'{value:.0f}':>5s} ms"


if __name__ == "__main__":
    raise SystemExit(main())
