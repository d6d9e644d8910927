"""Distributed execution as a hostile or unlucky user meets it, with real processes on
loopback (free ports, real Zenoh, real keys): a rogue process that re-publishes captured
team traffic, a second coordinator, world or tracker, a simulator killed and started
again, a stalled tracker, a hung coordinator. `eflux launch` runs in its default
configuration unless a test says otherwise; the executed trajectories are checked
independently (`test_distributed.check_trajectories`)."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO
from distributed_harness import OPEN_ROOM, ROBOTS, WAIT, check_trajectories, plans
from waiting import wait_until

from eflux_core.inputs import scenario
from eflux_recordings.reader import read
from eflux_runtime.distributed.messages import Keys, PlanMessage, RobotCommand

pytestmark = pytest.mark.slow


class Launch:
    """`eflux launch` as a process, its progress lines read as they come."""

    def __init__(self, tmp_path: Path, scenario_file, *extra: str) -> None:
        self.tmp = tmp_path
        self.recording, self.trajectory = tmp_path / "run.mcap", tmp_path / "traj.json"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "eflux_cli.main", "launch", str(scenario_file), "-o",
             str(self.recording), "--trajectory-json", str(self.trajectory), "--logs",
             str(tmp_path / "logs"), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: list[str] = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stderr),
                                       daemon=True)
        self.reader.start()
        found = self.wait_line(r"launch: team (\S+) on (\S+):.* --keys (\S+?);")
        self.team, self.endpoint = found.group(1), found.group(2)
        self.keys = Path(found.group(3))  # made for the run, removed when it ends

    def wait_line(self, pattern: str) -> re.Match:
        def seen():
            for line in list(self.lines):
                match = re.search(pattern, line)
                if match:
                    return match
            assert self.proc.poll() is None or self.reader.is_alive(), "".join(self.lines)
            return None

        return wait_until(seen, WAIT, what=f"a line {pattern!r}", interval=0.02)

    def child(self, role: str) -> int:
        """The pid of the launch's process of `role` (sim, coordinator, tracker)."""
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit():
                try:
                    words = (entry / "cmdline").read_bytes().decode().split("\0")
                except OSError:
                    continue
                if "eflux_cli.main" in words and role in words and \
                        f"{self.team}" in words and int(entry.name) != self.proc.pid:
                    return int(entry.name)
        raise AssertionError(f"no {role} process of {self.team}")

    def finish(self) -> tuple[int, str]:
        # not communicate(): it would also read stderr, racing the reader for its lines
        chunks: list[str] = []
        reading = threading.Thread(target=lambda: chunks.append(self.proc.stdout.read()),
                                   daemon=True)
        reading.start()
        self.proc.wait(timeout=WAIT)
        reading.join(timeout=10)
        self.reader.join(timeout=10)
        out = "".join(chunks)
        text = out + "".join(self.lines)
        (self.tmp / "launch.txt").write_text(text)  # for a failure's post-mortem
        return self.proc.returncode, text

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def open_room(write_scenario) -> Path:
    return write_scenario(OPEN_ROOM, "open-room.toml")


@pytest.fixture
def launch(tmp_path):
    started: list[Launch] = []

    def make(*args) -> Launch:
        started.append(Launch(tmp_path, *args))
        return started[-1]

    yield make
    for one in started:
        one.close()


def eflux(*args, timeout: float = WAIT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eflux_cli.main", *map(str, args)],
                          capture_output=True, text=True, cwd=REPO, timeout=timeout)


# ---- authenticity ---------------------------------------------------------------------------


def test_a_rogue_republishing_captured_traffic_moves_no_robot(launch, open_room):
    team = launch(open_room)
    rogue = subprocess.Popen([sys.executable, str(REPO / "tests" / "rogue.py"), team.team,
                              team.endpoint, "60"], stdout=subprocess.PIPE, text=True)
    try:
        team.wait_line(r"plan 1 \(team\)")
        late = late_subscriber(team)  # a process that starts after the plan still gets it
        code, out = team.finish()
    finally:
        rogue.kill()
        rogue.wait()
    assert code == 0, out
    assert "episode: success" in out and "security:" in out
    data = json.loads(team.trajectory.read_text())
    check_trajectories(data, scenario.load(open_room), final_team=ROBOTS)
    run = read(team.recording)
    # the team's own plan only (a loaded machine may also hold the team and resume it)
    assert [p.plan_id for p in plans(run) if p.kind != "resume"] == [1]
    refused = run.of_kind("security")
    reasons = " ".join(e.payload.reason for e in refused)
    assert "not signed" in reasons and "forged or altered" in reasons and "replay" in reasons
    assert {e.payload.node.split(" ")[0] for e in refused} >= {"coordinator", "tracker", "world"}
    trackers = "".join(p.read_text() for p in (team.tmp / "logs").glob("tracker-*.log"))
    assert "following plan 1 " in trackers and "following plan 101" not in trackers
    assert late() == 1


def late_subscriber(team: Launch):
    """Subscribe to the plan as a tracker does, with the team's keys, after it was sent;
    a function that waits for the plan id it got."""
    from eflux_runtime.distributed.keys import member_keys
    from eflux_runtime.distributed.signing import Security, Signer, Verifier
    from eflux_runtime.distributed.transport import NetworkOptions, open_transport

    keys = member_keys(team.team, team.keys)
    transport = open_transport(NetworkOptions(connect=[team.endpoint]), "late",
                               security=Security(Signer(keys.signing, "tracker"),
                                                 Verifier(keys.team_public)),
                               on_refused=lambda key, refusal: None)
    got: list[PlanMessage] = []
    transport.subscribe(Keys(team.team).plan, PlanMessage,
                        lambda m, key, e: got.append(m) if e.sender == "coordinator" else None,
                        latched=True)

    def plan_id() -> int:
        try:
            return wait_until(lambda: got and got[0].plan_id, WAIT, what="the plan, late")
        finally:
            transport.close()

    return plan_id


# ---- one of each ----------------------------------------------------------------------------


def test_a_second_coordinator_world_or_tracker_for_a_team_is_refused(launch, open_room):
    team = launch(open_room, "--real-time")
    team.wait_line(r"execution \. t=0 s")
    common = ["--team", team.team, "--connect", team.endpoint, "--keys", str(team.keys)]
    tries = {name: subprocess.Popen([sys.executable, "-m", "eflux_cli.main", *argv],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    cwd=REPO)
             for name, argv in (("coordinator", ["coordinator", str(open_room), *common, "--no-record"]),
                                ("sim", ["sim", str(open_room), *common]),
                                ("tracker", ["tracker", *common, "--robot", "r3"]))}
    results = {name: (p.wait(timeout=WAIT), p.communicate()[1]) for name, p in tries.items()}
    for name, (code, err) in results.items():
        assert code == 2 and "Traceback" not in err, (name, err)
    assert f"a coordinator of team {team.team} is already running" in results["coordinator"][1]
    assert team.endpoint in results["coordinator"][1]
    assert f"a simulator of team {team.team} is already running" in results["sim"][1]
    assert f"robot r3 of team {team.team} is already served by a tracker" in results["tracker"][1]
    code, out = team.finish()
    assert code == 0 and "episode: success" in out, out
    check_trajectories(json.loads(team.trajectory.read_text()), scenario.load(open_room),
                       final_team=ROBOTS)


# ---- restarts, stalls, hangs ----------------------------------------------------------------


def test_a_killed_and_restarted_simulator_ends_in_a_held_team_and_a_replan(launch, open_room):
    team = launch(open_room, "--real-time")  # lock-step can finish before its t=5 s line
    team.wait_line(r"execution \. t=5 s")  # well under way
    os.kill(team.child("sim"), signal.SIGKILL)
    team.wait_line(r"start one again with:")
    command = team.wait_line(r"^\s+(eflux sim .*)$").group(1)
    world = subprocess.Popen([sys.executable, "-m", "eflux_cli.main", *shlex.split(command)[1:]],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=REPO)
    try:
        code, out = team.finish()
    finally:
        world.terminate()
        world.wait(timeout=30)
    assert code == 0, out
    assert "the world of r" in out and "restarted" in out and "episode: success" in out
    run = read(team.recording)
    trigger = next(e for e in run.of_kind("trigger") if e.payload.kind == "world_restarted")
    held = [e for e in run.of_kind("mission") if e.seq > trigger.seq]
    assert held[0].payload.mode == "hold"
    replan = [p for p in plans(run) if p.trigger is not None and p.trigger.kind == "world_restarted"]
    assert len(replan) == 1 and set(replan[0].worlds) == set(ROBOTS)
    new_world, old_world = set(replan[0].worlds.values()), set(plans(run)[0].worlds.values())
    assert len(new_world) == 1 and new_world != old_world
    data = json.loads(team.trajectory.read_text())
    check_trajectories(data, scenario.load(open_room), final_team=ROBOTS, restarts=1)


def test_after_a_stalled_tracker_no_command_exceeds_the_limits(launch, open_room):
    team = launch(open_room, "--real-time", "--trackers", "4")
    team.wait_line(r"execution \. t=0 s")
    time.sleep(1.5)  # the team is under way
    tracker = team.child("--robot=r2")
    os.kill(tracker, signal.SIGSTOP)
    try:
        time.sleep(0.5)  # the stall: the world brakes r2 meanwhile (below the 1 s lease)
    finally:
        os.kill(tracker, signal.SIGCONT)
    code, out = team.finish()
    assert code == 0, out
    run = read(team.recording)
    limits = scenario.load(open_room).params.limits
    dt = 0.1
    states = {(e.payload.robot, round(e.payload.t, 6)): e.payload for e in run.of_kind("robot_state")}
    checked = 0
    for event in run.of_kind("robot_command"):
        command: RobotCommand = event.payload
        state = states.get((command.robot, round(command.t, 6)))
        if state is None:
            continue
        checked += 1
        assert abs(command.v - state.v) <= limits.a_max * dt + 1e-9, (command, state)
        assert abs(command.omega) <= limits.omega_max + 1e-9
    assert checked > 200
    for robot in ROBOTS:  # what the world applied, sample to sample (a loaded recorder may skip one)
        t, speeds = np.array([(t, s.v) for (r, t), s in sorted(states.items()) if r == robot]).T
        assert (np.abs(np.diff(speeds)) <= limits.a_max * np.diff(t) + 1e-9).all(), robot
    r2 = sorted((t, s.v) for (r, t), s in states.items() if r == "r2")
    assert min(np.diff([v for _, v in r2])) < -0.5 * limits.a_max * dt  # the stall braked it
    check_trajectories(json.loads(team.trajectory.read_text()), scenario.load(open_room),
                       final_team=ROBOTS)


def test_a_hung_coordinator_makes_the_trackers_brake_and_the_team_resumes(launch, open_room):
    from eflux_runtime.distributed.transport import NetworkOptions, open_transport

    team = launch(open_room, "--real-time")
    team.wait_line(r"execution \. t=0 s")
    watch = open_transport(NetworkOptions(connect=[team.endpoint]), "watch")
    seen: dict[str, tuple] = {}  # robot -> (state, the latest command's status), during the hang
    statuses: dict[str, str] = {}
    watch.subscribe_raw(Keys(team.team).cmd("*"), lambda data, key: statuses.__setitem__(
        json.loads(data)["robot"], json.loads(data)["status"]))
    watch.subscribe_raw(Keys(team.team).state("*"), lambda data, key: seen.__setitem__(
        json.loads(data)["robot"], (json.loads(data)["v"], statuses.get(json.loads(data)["robot"]))))
    try:
        wait_until(lambda: len(seen) == len(ROBOTS) and all(v > 0.3 for v, _ in seen.values()),
                   WAIT, what="the team under way")
        coordinator = team.child("coordinator")
        os.kill(coordinator, signal.SIGSTOP)
        try:  # without a word from the coordinator, every tracker brakes its robot to a stop
            wait_until(lambda: all(v == 0.0 and status in ("hold", "idle")
                                   for v, status in seen.values()), WAIT,
                       what="every robot to brake to a stop")
        finally:
            os.kill(coordinator, signal.SIGCONT)
    finally:
        watch.close()
    code, out = team.finish()
    assert code == 0, out
    assert "stood still" in out and "resuming plan 1 after the pause" in out
    run = read(team.recording)
    assert [p.kind for p in plans(run)] == ["team", "resume"]
    check_trajectories(json.loads(team.trajectory.read_text()), scenario.load(open_room),
                       final_team=ROBOTS)
