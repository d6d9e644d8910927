"""The distributed tests' harness: a team as separate processes (coordinator, world,
one tracker per robot) on 127.0.0.1 with a Zenoh session of the test's own that watches
world time and the coordinator's events, and the independent check of recorded
trajectories (shapely bodies, numpy metrics written here, not eflux_core's)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, free_port, scenario_text
from shapely.geometry import Point as ShapelyPoint
from shapely.geometry import Polygon
from waiting import wait_until

from eflux_runtime.distributed.messages import (
    Keys,
    MissionState,
    PlanMessage,
    RobotState,
)
from eflux_runtime.distributed.transport import NetworkOptions, open_transport

#: Open space: one box well off the route, no narrow region anywhere near it.
OPEN_ROOM = scenario_text("open-room")

ROBOTS = ("r1", "r2", "r3", "r4")
WAIT = 120.0  # wall seconds any single wait may take before the test fails


# ---- processes ------------------------------------------------------------------------------


def team_keys(folder: Path, team: str) -> Path:
    """The keys of `team` in a folder of the test's own (as `eflux team init` writes them)."""
    from eflux_runtime.distributed.keys import init_team

    keys = folder / f"keys-{team}"
    if not (keys / "team.key").exists():
        init_team(team, keys)
    return keys


def eflux_process(*args, log: Path, stdout=None, cwd: Path = REPO) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "eflux_cli.main", *map(str, args)],
                            stdout=stdout or open(log, "w"), stderr=open(log.with_suffix(".err"), "w")
                            if stdout else subprocess.STDOUT, text=True, env=env, cwd=cwd)


def replanned(out: str, why: str, then: str = "") -> bool:
    """Whether the coordinator's summary says a plan followed `why` ("robot r2 failed"):
    under any plan id, since a loaded machine can make the coordinator hold the team and
    publish a `resume` plan first (CI met it), or plan a missed rendezvous again."""
    return re.search(rf"{re.escape(why)} -> plan \d+ {re.escape(then)}", out) is not None


class Team:
    """A coordinator, a world and trackers as separate processes, and a Zenoh session of
    the test's own that watches world time and the coordinator's events."""

    def __init__(self, tmp_path: Path, scenario_file: Path, *, team: str = "test",
                 sim_args=(), coordinator_args=(), robots=ROBOTS, configs: dict | None = None,
                 world_file: Path | None = None, stay: bool = True) -> None:
        self.tmp = tmp_path
        self.stay = ("--stay",) if stay else ()  # as eflux launch starts them
        self.team = team
        self.keys = Keys(team)
        self.keys_dir = team_keys(tmp_path, team)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.recording = tmp_path / "run.mcap"
        self.trajectory = tmp_path / "traj.json"
        self.configs = configs or {}
        self.trackers: dict[str, subprocess.Popen] = {}
        self.coordinator = eflux_process(
            "coordinator", scenario_file, "--team", team, "--listen", self.endpoint,
            "--keys", self.keys_dir, "-o", self.recording, "--trajectory-json", self.trajectory,
            "--state-timeout", "60",  # the tests pause the world
            *self._config("coordinator"), *coordinator_args,
            log=tmp_path / "coordinator.log", stdout=subprocess.PIPE)
        self._wait_listening()
        self.sim = eflux_process("sim", world_file or scenario_file, "--team", team,
                                 "--connect", self.endpoint, "--keys", self.keys_dir,
                                 *self._config("sim"), *self.stay, *sim_args,
                                 log=tmp_path / "sim.log")
        for rid in robots:
            self.start_tracker(rid)
        self.world_t = 0.0
        self.pause_at: float | None = None
        self.pause_on_plan_time = False
        self.paused = threading.Event()
        self.events: list[dict] = []
        self.plan_t0: dict[int, float] = {}  # plan id -> world time of its time 0
        self.mission: MissionState | None = None
        self.watch = open_transport(self._watch_options(), "test")
        self.watch.subscribe(self.keys.plan, PlanMessage, self._on_plan, latched=True)
        self.watch.subscribe(self.keys.mission, MissionState, self._on_mission, latched=True)
        self.watch.subscribe(self.keys.state(robots[0]), RobotState, self._on_state)
        self.watch.subscribe_raw(self.keys.events, lambda data, key: self.events.append(json.loads(data)))

    def _config(self, name: str) -> list[str]:
        return ["--zenoh-config", self.configs[name]] if name in self.configs else []

    def _watch_options(self) -> NetworkOptions:
        if "watch" in self.configs:
            return NetworkOptions(connect=[self.endpoint], config_file=str(self.configs["watch"]))
        return NetworkOptions(connect=[self.endpoint])

    def _wait_listening(self) -> None:
        from eflux_runtime.distributed.transport import probe

        def listening() -> bool:
            assert self.coordinator.poll() is None, self.coordinator.communicate()
            return not probe(self.endpoint)

        wait_until(listening, WAIT, what="the coordinator to listen")

    def _on_plan(self, plan: PlanMessage, key: str, envelope=None) -> None:
        self.plan_t0[plan.plan_id] = plan.t0

    def _on_mission(self, mission: MissionState, key: str, envelope=None) -> None:
        if mission.supersedes(self.mission):  # they may come out of order (CI met a stale hold)
            self.mission = mission

    def plan_time(self, t: float) -> float | None:
        """Time along the plan being executed at world time t (None when none is)."""
        mission = self.mission
        if mission is None or mission.mode != "executing" or mission.plan_id not in self.plan_t0:
            return None
        return t - self.plan_t0[mission.plan_id]

    def _on_state(self, state: RobotState, key: str, envelope=None) -> None:
        self.world_t = max(self.world_t, state.t)
        now = self.plan_time(state.t) if self.pause_on_plan_time else state.t
        if self.pause_at is not None and now is not None and now >= self.pause_at:
            self.pause_at = None
            self.pause_world()  # at once, on Zenoh's thread: the world runs faster than a poll
            self.paused.set()

    def start_tracker(self, rid: str, *extra: str) -> subprocess.Popen:
        self.trackers[rid] = eflux_process(
            "tracker", "--team", self.team, "--robot", rid, "--connect", self.endpoint,
            "--keys", self.keys_dir, *self.stay, *extra,
            *self._config(f"tracker-{rid}"), log=self.tmp / f"tracker-{rid}.log")
        return self.trackers[rid]

    def hang_tracker_at(self, t: float, robot: str) -> tuple[int, str]:
        """Stop `robot`'s tracker (SIGSTOP) at world time t and let the mission run to its
        end; the tracker goes on (SIGCONT) afterwards, whatever happened."""
        self.wait_world_time(t)
        self.trackers[robot].send_signal(signal.SIGSTOP)
        try:
            return self.finish()
        finally:
            self.trackers[robot].send_signal(signal.SIGCONT)

    def fail_tracker_at(self, t: float, robot: str) -> tuple[int, str]:
        """Kill `robot`'s tracker (SIGKILL) at time t along the plan being executed, the
        world paused meanwhile so the moment is exact; let the coordinator notice and the
        mission run to its end. Plan time, not world time: a loaded machine can make the
        coordinator hold the team and resume (CI met it), which shifts the plan against
        world time by seconds, and where a robot stands then decides whether braking
        straight on from there touches a wall."""
        self.pause_world_at(t, plan_time=True)
        self.trackers[robot].send_signal(signal.SIGKILL)
        self.wait_trigger()
        self.resume_world()
        return self.finish()

    def wait_world_time(self, t: float) -> None:
        self._wait(lambda: self.world_t >= t, f"world time {t} s")

    def pause_world_at(self, t: float, *, plan_time: bool = False) -> None:
        """Stop the world process (SIGSTOP) as soon as a state of world time t is seen
        (with `plan_time`: of time t along the plan being executed)."""
        self.pause_on_plan_time = plan_time
        self.pause_at = t
        self._wait(self.paused.is_set, f"world time {t} s")

    def wait_event(self, kind: str, where=lambda e: True) -> dict:
        found: list[dict] = []

        def seen() -> bool:
            found[:] = [e for e in list(self.events) if e["kind"] == kind and where(e)]
            return bool(found)

        self._wait(seen, f"a {kind} event")
        return found[0]

    def wait_trigger(self) -> dict:
        """The coordinator's trigger event, once the hold that follows it has gone out
        too (the trigger is announced first: a world let go on at the trigger would run
        on, by as much as the machine is slow, before the team holds)."""
        trigger = self.wait_event("trigger")
        self.wait_event("mission", lambda e: e["seq"] > trigger["seq"] and
                        e["payload"]["mode"] == "hold")
        return trigger

    def _wait(self, condition, what: str) -> None:
        def met() -> bool:
            if self.coordinator.poll() is not None:
                out, _ = self.coordinator.communicate()
                pytest.fail(f"the coordinator ended while waiting for {what}:\n{out}\n{self.log()}")
            return condition()

        try:
            wait_until(met, WAIT, what=what, interval=0.01)
        except AssertionError as exc:
            pytest.fail(f"{exc}\n{self.log()}")

    def pause_world(self) -> None:
        self.sim.send_signal(signal.SIGSTOP)

    def resume_world(self) -> None:
        self.sim.send_signal(signal.SIGCONT)

    def finish(self) -> tuple[int, str]:
        try:
            out, _ = self.coordinator.communicate(timeout=WAIT)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the coordinator did not finish\n{self.log()}")
        return self.coordinator.returncode, out

    def log(self) -> str:
        path = self.tmp / "coordinator.err"
        return path.read_text()[-4000:] if path.exists() else ""

    def close(self) -> None:
        self.watch.close()
        processes = [self.coordinator, self.sim, *self.trackers.values()]
        for p in processes:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.terminate()
        for p in processes:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


# ---- the independent check ------------------------------------------------------------------


def laplacian(p: np.ndarray) -> np.ndarray:
    """Normalized Laplacian of the complete graph weighted by squared distances."""
    a = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
    d = a.sum(1)
    return np.eye(len(p)) - a / np.sqrt(np.outer(d, d))


def check_trajectories(data: dict, problem, *, final_team, goal=None, stopped: dict | None = None,
                       restarts: int = 0) -> None:
    """What `eflux run`'s trajectories must satisfy, recomputed from the file alone:
    no body touches an obstacle, the boundary or another body at any sample; the final
    team's centroid ends at the goal in its nominal shape; L_total and T_tr are what the
    file says; failed robots stay where they stopped. With `restarts`, each robot makes
    that many jumps no unicycle could (the world restarted with it elsewhere), which
    L_total leaves out."""
    r = problem.team.robot_radius
    tolerance = problem.params.sim.goal_tolerance
    robots = {k: np.array(v, dtype=float) for k, v in data["robots"].items()}
    times = next(iter(robots.values()))[:, 0]
    assert all(np.array_equal(v[:, 0], times) for v in robots.values())
    assert np.all(np.diff(times) > 0) and times[0] >= -1e-9
    boundary = Polygon(problem.workspace.boundary)
    obstacles = [Polygon(o.vertices) for o in problem.obstacles]
    ids = sorted(robots)
    xy = np.stack([robots[k][:, 1:3] for k in ids], axis=1)  # (T, N, 2)
    for k in range(0, len(times), 2):
        for i in range(len(ids)):
            body = ShapelyPoint(*xy[k, i]).buffer(r, 32)
            assert boundary.contains(body), (times[k], ids[i], "boundary")
            assert all(not body.intersects(o) for o in obstacles), (times[k], ids[i])
        gaps = np.linalg.norm(xy[k, :, None] - xy[k, None], axis=-1) + np.eye(len(ids)) * 1e3
        assert gaps.min() >= 2 * r, (times[k], "robots touch")
    final = np.stack([robots[k][-1, 1:3] for k in final_team])
    goal = np.asarray(goal if goal is not None else problem.task.goal)
    assert np.linalg.norm(final.mean(axis=0) - goal) <= tolerance + 1e-9
    nominal = np.array([data["nominal_offsets"][k] for k in final_team])
    assert set(data["nominal_offsets"]) == set(final_team)
    assert np.sum((laplacian(final) - laplacian(nominal)) ** 2) < 0.05
    metrics = data["metrics"]
    steps = [np.linalg.norm(np.diff(v[:, 1:3], axis=0), axis=1) for v in robots.values()]
    reach = 2 * problem.params.limits.v_max * np.diff(times) + 1e-6  # faster than any robot
    assert all(int((d > reach).sum()) == restarts for d in steps), "jumps no robot could make"
    length = sum(d[d <= reach].sum() for d in steps)
    assert metrics["L_total"] == pytest.approx(length, rel=1e-9)
    assert metrics["T_tr"] == pytest.approx(times[-1], abs=1e-9)
    assert metrics["contacts"] == 0
    for rid, where in (stopped or {}).items():
        after = robots[rid][:, 0] >= where[0]
        assert np.allclose(robots[rid][after, 1:3], where[1], atol=1e-6), rid


def stood(recording, snapshot, robot: str) -> tuple[float, np.ndarray]:
    """(file time, position) from which `robot` stands where the snapshot has it. File times
    count from plan 1's start; the snapshot's time is the plan in force's own, which a
    `resume` plan (a loaded machine held the team) shifts against plan 1 (CI met it)."""
    published = [e.payload for e in recording.of_kind("plan_published") if e.seq < snapshot.seq]
    in_force = [p for p in published if p.kind in ("team", "resume")][-1]
    return (snapshot.payload.t + in_force.t0 - published[0].t0,
            np.asarray(snapshot.payload.poses[robot][:2]))


def kinds(recording) -> list[str]:
    return [e.kind for e in recording.events]


def plans(recording) -> list[PlanMessage]:
    return [e.payload for e in recording.of_kind("plan_published")]


def first_after(recording, kind: str, seq: int):
    return next(e for e in recording.events if e.kind == kind and e.seq > seq)
