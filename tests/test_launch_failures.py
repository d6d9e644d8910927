"""Several robots failing at once under `eflux launch --real-time`: a tracker process that
serves two robots is killed (SIGKILL) mid-mission; the two survivors replan once, for the
team without both, and arrive, and no body touches anything (the trajectories checked
independently, with shapely, by `distributed_harness.check_trajectories`)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest
from conftest import free_port
from distributed_harness import OPEN_ROOM, WAIT, check_trajectories, plans, stood, team_keys
from waiting import wait_until

from eflux_core.inputs import scenario
from eflux_recordings.reader import read
from eflux_runtime.distributed.local import team_processes
from eflux_runtime.distributed.messages import Keys, MissionState, PlanMessage, RobotState
from eflux_runtime.distributed.transport import NetworkOptions, open_transport, probe

pytestmark = pytest.mark.slow

#: where along the first plan the tracker process is killed (open space, moving at speed)
FRACTION = 0.4


class PlanClock:
    """Time along the plan being executed, from the team's own messages (a loaded machine
    may hold the team and resume its plan with another time 0)."""

    def __init__(self, endpoint: str, team: str) -> None:
        self.t0: dict[int, float] = {}
        self.duration = 0.0
        self.mission: MissionState | None = None
        self.now: float | None = None
        keys = Keys(team)
        self.session = open_transport(NetworkOptions(connect=[endpoint]), "test")
        self.session.subscribe(keys.plan, PlanMessage, self._plan, latched=True)
        self.session.subscribe(keys.mission, MissionState, self._mission, latched=True)
        self.session.subscribe(keys.state("r3"), RobotState, self._state)

    def _plan(self, plan, key, envelope=None) -> None:
        self.t0[plan.plan_id] = plan.t0
        self.duration = self.duration or plan.timed.duration

    def _mission(self, mission, key, envelope=None) -> None:
        if mission.supersedes(self.mission):  # they may arrive out of order
            self.mission = mission

    def _state(self, state, key, envelope=None) -> None:
        mission = self.mission
        if mission is not None and mission.mode == "executing" and mission.plan_id in self.t0:
            self.now = state.t - self.t0[mission.plan_id]


def launch_and_kill(tmp_path, room, trackers: int, robots: tuple[str, ...], fraction: float,
                    stall: float = 0.0):
    """`eflux launch ROOM --real-time --trackers K`, the tracker process serving `robots`
    killed with SIGKILL at `fraction` of the first plan (with `stall`: while the
    coordinator stands still, SIGSTOP, for that long); (exit code, output, recording,
    trajectory file) once the launch has ended, every process of the team gone."""
    team = f"kill-{os.getpid()}-{'-'.join(robots)}"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    recording, trajectory = tmp_path / "run.mcap", tmp_path / "traj.json"
    launch = subprocess.Popen(
        [sys.executable, "-m", "eflux_cli.main", "launch", str(room), "--real-time",
         "--trackers", str(trackers), "--team", team, "--port", str(port),
         "--keys", str(team_keys(tmp_path, team)), "--logs", str(tmp_path / "logs"),
         "-o", str(recording), "--trajectory-json", str(trajectory)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    clock = None
    try:
        wait_until(lambda: launch.poll() is not None or not probe(endpoint), WAIT,
                   what="the coordinator to listen")
        assert launch.poll() is None, launch.communicate()[0]
        clock = PlanClock(endpoint, team)

        def served() -> int | None:
            return next((pid for pid, line in team_processes(team).items()
                         if " tracker " in line
                         and tuple(re.findall(r"--robot=(\S+)", line)) == robots), None)

        victim = wait_until(served, WAIT, what=f"the tracker process of {', '.join(robots)}")
        wait_until(lambda: launch.poll() is not None or (
            clock.duration and clock.now is not None and clock.now >= fraction * clock.duration),
            WAIT, what=f"{fraction:.0%} of the plan", interval=0.01)
        assert launch.poll() is None, launch.communicate()[0]
        if stall:
            coordinator = next(pid for pid, line in team_processes(team).items()
                               if " coordinator " in line)
            os.kill(coordinator, signal.SIGSTOP)
            try:
                os.kill(victim, signal.SIGKILL)
                time.sleep(stall)  # the fault itself: the coordinator stands still meanwhile
            finally:
                os.kill(coordinator, signal.SIGCONT)
        else:
            os.kill(victim, signal.SIGKILL)
        out, _ = launch.communicate(timeout=WAIT)
    finally:
        if clock is not None:
            clock.session.close()
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGTERM)
            launch.wait(timeout=30)
    assert team_processes(team) == {}
    return launch.returncode, out, recording, trajectory


def test_a_tracker_process_of_two_robots_killed_mid_mission_leaves_survivors_that_arrive(
        tmp_path, write_scenario):
    room = write_scenario(OPEN_ROOM, "open-room.toml")
    code, out, recording, trajectory = launch_and_kill(tmp_path, room, 2, ("r1", "r2"), FRACTION)
    assert code == 0, out
    run = read(recording)
    failed = [e.payload.robot for e in run.of_kind("trigger")
              if e.payload.kind == "robot_failed"]
    assert failed and set(failed) <= {"r1", "r2"}, failed
    replanned = [p for p in plans(run) if p.kind == "team" and p.trigger is not None]
    # one replan for both: no plan after the failure drives a robot nobody commands
    assert replanned and all(p.robots == ("r3", "r4") for p in replanned), \
        [(p.plan_id, p.robots) for p in replanned]
    last = replanned[-1]
    assert {"failed-r1", "failed-r2"} <= {o.id for o in last.problem.obstacles}
    check_trajectories(json.loads(trajectory.read_text()), scenario.load(room),
                       final_team=("r3", "r4"))
    assert run.last("run_finished").payload.outcome == "success"


def test_a_robot_lost_in_a_corridor_cuts_off_those_behind_and_the_others_arrive(tmp_path):
    """corridor-0.7-square in single file, r2's tracker killed mid-corridor: the robots
    ahead of it go on to the goal, those behind hold where they stopped, and the launch
    ends a partial arrival (exit 3) that names them and says why."""
    from eflux_core.kernel.errors import PARTIAL_EXIT

    code, out, recording, trajectory = launch_and_kill(tmp_path, "corridor-0.7-square", 4,
                                                       ("r2",), 0.5)
    assert code == PARTIAL_EXIT, out
    said = re.search(r"a partial arrival: ([\w, ]+) reached the goal; ([\w, ]+) held where "
                     r"\w+ stopped, cut off: no admissible motion exists", out)
    assert said, out
    arrived, held = (tuple(said.group(k).split(", ")) for k in (1, 2))
    assert "r2" not in arrived + held and sorted(arrived + held) == ["r1", "r3", "r4"]
    run = read(recording)
    last = [p for p in plans(run) if p.kind == "team"][-1]
    assert last.robots == arrived
    assert {f"failed-{r}" for r in ("r2", *held)} <= {o.id for o in last.problem.obstacles}
    assert run.last("run_finished").payload.outcome == "partial"
    check_trajectories(json.loads(trajectory.read_text()), scenario.load("corridor-0.7-square"),
                       final_team=arrived, goal=last.problem.task.goal)


def test_a_tracker_killed_while_the_coordinator_stood_still_replans_from_where_the_robots_are(
        tmp_path, write_scenario):
    """A coordinator that stands still past its lease can lose the states sent meanwhile
    (its links go and come back; a lock-step world running on made its latest state of a
    robot seconds old, and the survivors drove into the failed robot). The snapshot it
    replans from holds, for every robot, a state at rest sent since the hold."""
    room = write_scenario(OPEN_ROOM, "open-room.toml")
    code, out, recording, trajectory = launch_and_kill(tmp_path, room, 4, ("r2",), FRACTION,
                                                       stall=1.5)
    assert code == 0, out
    run = read(recording)
    trigger = run.of_kind("trigger")[0]
    assert (trigger.payload.kind, trigger.payload.robot) == ("robot_failed", "r2")
    held = next(e for e in run.of_kind("mission")
                if e.seq > trigger.seq and e.payload.mode == "hold")
    snapshot = next(e for e in run.of_kind("snapshot") if e.seq > trigger.seq)
    for robot, pose in snapshot.payload.poses.items():
        latest = [e.payload for e in run.of_kind("robot_state")
                  if e.seq < snapshot.seq and e.payload.robot == robot][-1]
        assert latest.pose == pose and not latest.moving and latest.t >= held.payload.t - 1e-9, \
            (robot, latest, held.payload)
    check_trajectories(json.loads(trajectory.read_text()), scenario.load(room),
                       final_team=("r1", "r3", "r4"), stopped={"r2": stood(run, snapshot, "r2")})
    assert run.last("run_finished").payload.outcome == "success"
