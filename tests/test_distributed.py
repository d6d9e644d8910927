"""Distributed execution over Zenoh: the coordinator, one tracker per robot and the world
as real processes on 127.0.0.1 (free ports, real Zenoh), and online replanning when a
tracker dies, hangs or joins, and when an operator changes the goal or the formation.

The world runs lock-step, so where a trigger lands is set by simulated time: a test
waits for a world time in open space, pauses the world process (SIGSTOP), causes the
trigger, waits for the coordinator's `trigger` event on eflux/<team>/events, and lets
the world go on (SIGCONT). Recorded trajectories are checked independently (shapely
bodies, numpy metrics written here, not eflux_core's): the launch test with the very
check of `eflux run`'s tests, the replanning tests with one that allows for a team that
changes on the way.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, free_port, run_eflux
from distributed_harness import (
    OPEN_ROOM,
    ROBOTS,
    WAIT,
    Team,
    check_trajectories,
    eflux_process,
    first_after,
    plans,
    replanned,
    stood,
    team_keys,
)
from test_run_command import check_against_recomputation
from waiting import wait_until

from eflux_core.inputs import scenario
from eflux_recordings.reader import read
from eflux_runtime.distributed.local import team_processes
from eflux_runtime.distributed.messages import (
    Keys,
    RobotCommand,
)
from eflux_runtime.distributed.transport import NetworkOptions, open_transport

pytestmark = pytest.mark.slow

@pytest.fixture
def open_room(write_scenario) -> Path:
    return write_scenario(OPEN_ROOM, "open-room.toml")


@pytest.fixture
def team_of(tmp_path):
    started: list[Team] = []

    def make(scenario_file, **kwargs) -> Team:
        team = Team(tmp_path, scenario_file, **kwargs)
        started.append(team)
        return team

    yield make
    for team in started:
        team.close()


# ---- the whole team -------------------------------------------------------------------------


def own_team(name: str) -> str:
    """A team name no other test session on this machine uses at the same time, so the
    process check below sees only this launch's processes."""
    return f"{name}-{os.getpid()}"


def no_processes_of(team: str) -> list[str]:
    """Command lines of live processes that still belong to a launch's team."""
    return list(team_processes(team).values())


def test_launch_runs_the_team_as_processes_to_the_goal(tmp_path):
    recording, trajectory = tmp_path / "run.mcap", tmp_path / "traj.json"
    team = own_team("launched")
    result = run_eflux("launch", "corridor-1.2-square", "--team", team, "-o", recording,
                       "--trajectory-json", trajectory, "--logs", tmp_path / "logs", timeout=240)
    assert result.returncode == 0, result.stderr + result.stdout
    assert "corridor-1.2-square: admissible plan" in result.stdout
    assert "episode: success" in result.stdout and "T_tr" in result.stdout
    assert "MPC:" in result.stdout and f"recorded to {recording}" in result.stdout
    assert "coordinator" in result.stderr and "mission success" in result.stderr
    assert no_processes_of(team) == []
    trackers = "".join(p.read_text() for p in (tmp_path / "logs").glob("tracker-*.log"))
    for rid in ROBOTS:
        assert f"tracker {rid}: following plan 1" in trackers
    data = json.loads(trajectory.read_text())
    check_against_recomputation("corridor-1.2-square", data)  # the check of `eflux run`
    check_trajectories(data, scenario.load("corridor-1.2-square"), final_team=ROBOTS)
    run = read(recording)
    assert run.complete and run.eflux["command"] == "coordinator"
    plan, *resumed = plans(run)  # a loaded machine may hold the team and resume plan 1
    assert plan.plan_id == 1 and plan.robots == ROBOTS and plan.kind == "team"
    assert all(p.kind == "resume" and p.timed == plan.timed for p in resumed)
    assert {e.payload.robot for e in run.of_kind("reference")} == set(ROBOTS)
    assert {e.payload.robot for e in run.of_kind("robot_state")} == set(ROBOTS)
    assert {e.payload.robot for e in run.of_kind("robot_command")} == set(ROBOTS)
    assert {e.payload.robot for e in run.of_kind("membership") if e.payload.alive} == set(ROBOTS)
    assert run.last("episode").payload.outcome == "success"
    assert run.last("run_finished").payload.outcome == "success"


def test_ctrl_c_stops_a_launch_with_every_process_and_a_finished_recording(tmp_path, open_room):
    recording, team = tmp_path / "run.mcap", own_team("interrupted")
    launch = subprocess.Popen(
        [sys.executable, "-m", "eflux_cli.main", "launch", open_room, "--team", team,
         "--real-time", "-o", recording, "--logs", tmp_path / "logs"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(launch.stderr), daemon=True)
    reader.start()
    try:
        def executing() -> bool:
            assert launch.poll() is None, "".join(lines)
            return any("execution . t=0 s" in line for line in lines)

        wait_until(executing, WAIT, what="the mission to execute")
        launch.send_signal(signal.SIGINT)
        out, _ = launch.communicate(timeout=WAIT)
    finally:
        if launch.poll() is None:
            launch.kill()
    reader.join(timeout=10)
    assert launch.returncode == 130, out + "".join(lines)
    assert "mission: interrupted" in out and "interrupted" in "".join(lines)
    assert no_processes_of(team) == []
    run = read(recording)
    assert run.complete and run.last("run_finished").payload.outcome == "interrupted"
    assert run.last("mission").payload.mode == "done"  # the trackers were told to hold
    assert run.of_kind("episode") == []


def test_a_killed_tracker_leaves_a_three_robot_team_that_replans_and_arrives(team_of, open_room):
    team = team_of(open_room)
    code, out = team.fail_tracker_at(3.0, "r2")
    assert code == 0, out + team.log()
    assert "replanned at" in out and replanned(out, "robot r2 failed", "(3 robots, triangle)")
    # each of the others either steered round where r2 braked to rest or found that it
    # stops clear of it anyway, and did not predict r2 to move on with the team
    for robot in ("r1", "r3", "r4"):
        said = (team.tmp / f"tracker-{robot}.log").read_text()
        assert ("keeping clear of where r2 brakes to rest while it holds" in said) != \
            (f"tracker {robot}: it stops clear of where r2 brakes to rest" in said), said
    run = read(team.recording)
    trigger = run.of_kind("trigger")[0]
    assert (trigger.payload.kind, trigger.payload.robot) == ("robot_failed", "r2")
    gone = [e for e in run.of_kind("membership") if not e.payload.alive]
    assert gone[0].payload.robot == "r2" and gone[0].seq < trigger.seq
    snapshot = first_after(run, "snapshot", trigger.seq)
    new_plan = first_after(run, "plan_published", snapshot.seq)
    assert snapshot.derived_from == (trigger.seq,)
    assert set(snapshot.payload.poses) == set(ROBOTS)
    assert snapshot.payload.remaining_path.length < 12.5
    plan = new_plan.payload
    assert plan.robots == ("r1", "r3", "r4") and plan.trigger == trigger.payload
    assert plan.problem.team.formation.name == "triangle"
    failed = plan.problem.obstacle("failed-r2")
    assert np.allclose(failed.center, snapshot.payload.poses["r2"][:2])
    first = plan.timed.plan.array[0]  # the new plan starts where the robots stopped
    assert np.allclose(first, [snapshot.payload.poses[r][:2] for r in plan.robots], atol=1e-6)
    data = json.loads(team.trajectory.read_text())
    problem = scenario.load(open_room)
    check_trajectories(data, problem, final_team=("r1", "r3", "r4"),
                       stopped={"r2": stood(run, snapshot, "r2")})
    assert run.last("run_finished").payload.outcome == "success"


def test_a_tracker_killed_while_the_coordinator_stood_still_is_noticed_while_the_world_is_silent(
        team_of, open_room):
    """A token that goes while the coordinator stands still is only provisionally gone (it
    may come back). It was settled only once the world spoke again, so a world silent
    meanwhile (here paused until the trigger; CI met it once on corridor-0.7) held the
    team for the whole state timeout."""
    team = team_of(open_room)
    team.pause_world_at(2.0)
    team.coordinator.send_signal(signal.SIGSTOP)
    team.trackers["r2"].send_signal(signal.SIGKILL)
    time.sleep(1.0)  # the fault itself: the coordinator stands still for a second
    team.coordinator.send_signal(signal.SIGCONT)
    team.wait_trigger()
    team.resume_world()
    code, out = team.finish()
    assert code == 0, out + team.log()
    assert replanned(out, "robot r2 failed") and "this process stood still" in team.log()


@pytest.mark.slow
@pytest.mark.parametrize("name, t", [("challenge-square", 4.7), ("challenge-square", 16.3),
                                     ("corridor-0.7-square", 1.1), ("corridor-0.7-square", 7.9)])
def test_a_tracker_killed_along_a_built_in_scenario_leaves_survivors_that_arrive(team_of, name, t):
    """Over Zenoh, as in process (tests/test_failures.py, benchmarks/bench_failures.py): r2
    dies split round the block, past the 1.2 m corridor, before and past the 0.7 m one;
    the three others stop, replan from where they stand, and reach the goal untouched."""
    team = team_of(name)
    code, out = team.fail_tracker_at(t, "r2")
    assert code == 0, out + team.log()
    assert replanned(out, "robot r2 failed", "(3 robots"), out + team.log()
    run = read(team.recording)
    snapshot = run.of_kind("snapshot")[0]
    data = json.loads(team.trajectory.read_text())
    check_trajectories(data, scenario.load(name), final_team=("r1", "r3", "r4"),
                       stopped={"r2": stood(run, snapshot, "r2")})
    assert run.last("run_finished").payload.outcome == "success"


def test_robots_away_from_the_start_get_a_first_plan_from_where_they_stand(team_of, open_room,
                                                                          write_scenario):
    elsewhere = write_scenario(OPEN_ROOM.replace("start = [2.5, 4.0]", "start = [4.0, 3.0]"),
                               "elsewhere.toml")
    team = team_of(open_room, world_file=elsewhere)
    code, out = team.finish()
    assert code == 0, out + team.log()
    assert "planning from where they stand" in team.log()
    plan = plans(read(team.recording))[0]
    assert np.allclose(plan.timed.plan.array[0], scenario.load(elsewhere).start_positions())
    check_trajectories(json.loads(team.trajectory.read_text()), scenario.load(open_room),
                       final_team=ROBOTS)


def test_a_hung_tracker_is_dropped_after_its_lease(team_of, open_room):
    team = team_of(open_room)
    code, out = team.hang_tracker_at(3.0, "r3")
    assert code == 0, out + team.log()
    assert replanned(out, "robot r3 failed", "(3 robots"), out
    run = read(team.recording)
    assert plans(run)[-1].robots == ("r1", "r2", "r4")


def test_a_tracker_alive_but_silent_is_taken_for_failed_before_its_lease(team_of, open_room):
    """r3's tracker stops (SIGSTOP) with a Zenoh lease of 300 s: its token lives on, so
    the team, held because r3's commands stopped, would wait for it that long, and the
    lock-step world would wait a step deadline for it every period. The world stops
    waiting after 10 periods; once r3's tracker has answered none of its states for
    answer_timeout, r3 is taken for failed and the others go on without it."""
    team = team_of(open_room, robots=("r1", "r2", "r4"))
    team.start_tracker("r3", "--lease", "300")
    code, out = team.hang_tracker_at(3.0, "r3")
    assert code == 0, out + team.log()
    assert "the tracker of r3 is alive but has not answered its robot" in out + team.log()
    assert "not waiting for it" in (team.tmp / "sim.log").read_text()
    assert replanned(out, "robot r3 failed", "(3 robots"), out
    run = read(team.recording)
    assert plans(run)[-1].robots == ("r1", "r2", "r4")


def test_a_robot_that_joins_meets_the_team_then_counts(team_of, open_room):
    team = team_of(open_room, sim_args=("--robot", "r5@1.0,1.0,0.0"))
    team.pause_world_at(3.0)
    team.start_tracker("r5")
    team.wait_trigger()
    team.resume_world()
    code, out = team.finish()
    assert code == 0, out + team.log()
    assert replanned(out, "robot r5 joined", "(5 robots, wedge)")
    run = read(team.recording)
    trigger = run.of_kind("trigger")[0]
    assert (trigger.payload.kind, trigger.payload.robot) == ("robot_joined", "r5")
    *between, joined = plans(run)[1:]  # a rendezvous missed on a slow machine is planned again
    # and a loaded machine may also hold the team and resume a plan meanwhile
    assert all(m.kind in ("rendezvous", "resume") for m in between), [m.kind for m in between]
    meets = [m for m in between if m.kind == "rendezvous"]
    assert 1 <= len(meets) <= 3
    assert all(m.robots == ("r5",) for m in meets)
    assert joined.kind == "team" and joined.robots == (*ROBOTS, "r5")
    meet = meets[-1]
    snapshots = [e.payload for e in run.of_kind("snapshot")]
    assert len(snapshots) == 2 and "r5" in snapshots[-1].poses
    end = meet.timed.plan.array[-1, 0]  # r5 was where the rendezvous plan ends before it counted
    assert np.linalg.norm(np.array(snapshots[-1].poses["r5"][:2]) - end) <= 0.3
    data = json.loads(team.trajectory.read_text())
    check_trajectories(data, scenario.load(open_room), final_team=(*ROBOTS, "r5"))


def test_a_world_that_stops_for_good_while_a_robot_joins_ends_the_mission_on_the_state_timeout(
        team_of, open_room):
    """The world stops at 3 s and never comes back; r5's tracker appears meanwhile. The
    hold that the join begins with waits for states that never come: the mission ends
    there on --state-timeout (5 s), not after the hold's own 10 s and a rendezvous."""
    team = team_of(open_room, sim_args=("--robot", "r5@1.0,1.0,0.0"),
                   coordinator_args=("--state-timeout", "5"))
    team.pause_world_at(3.0)
    team.start_tracker("r5")
    code, out = team.finish()
    assert code == 1, out + team.log()
    assert "no robot state arrived" in out
    assert [p.kind for p in plans(read(team.recording))] == ["team"]


def test_a_new_goal_replans_in_full_from_where_the_team_stopped(team_of, open_room):
    team = team_of(open_room)
    team.pause_world_at(3.0)
    ask = eflux_process("goal", "--team", team.team, "--connect", team.endpoint, "--keys",
                        team.keys_dir, "12", "5.5",
                        log=team.tmp / "goal.log", stdout=subprocess.PIPE)
    team.wait_trigger()
    team.resume_world()
    answer, _ = ask.communicate(timeout=WAIT)
    assert ask.returncode == 0, answer + (team.tmp / "goal.err").read_text()
    assert re.match(r"plan \d+ \(team\)", answer) and "new goal (12.0, 5.5)" in answer
    code, out = team.finish()
    assert code == 0, out + team.log()
    run = read(team.recording)
    request = run.of_kind("control_request")[0].payload
    assert request.kind == "goal" and request.goal == (12.0, 5.5)
    trigger = run.of_kind("trigger")[0]
    assert trigger.payload.kind == "goal_changed"
    snapshot = first_after(run, "snapshot", trigger.seq)
    plan = first_after(run, "plan_published", snapshot.seq).payload
    assert plan.problem.task.goal == (12.0, 5.5)
    path_events = [e for e in run.of_kind("path") if e.seq > snapshot.seq]
    assert path_events[0].plugin != "given"  # planned anew, not γ_rem
    assert run.of_kind("control_reply")[0].payload.accepted
    data = json.loads(team.trajectory.read_text())
    check_trajectories(data, scenario.load(open_room), final_team=ROBOTS, goal=(12.0, 5.5))


def test_a_formation_switch_reuses_the_path_and_arrives_in_the_new_shape(team_of, open_room):
    team = team_of(open_room)
    team.pause_world_at(3.0)
    refused = run_eflux("formation", "--team", team.team, "--connect", team.endpoint,
                        "--keys", team.keys_dir,
                        "hexagon", "--timeout", "20")
    assert refused.returncode == 1 and "refused" in refused.stderr and "hexagon" in refused.stderr
    ask = eflux_process("formation", "--team", team.team, "--connect", team.endpoint,
                        "--keys", team.keys_dir, "diamond",
                        log=team.tmp / "formation.log", stdout=subprocess.PIPE)
    team.wait_trigger()
    team.resume_world()
    answer, _ = ask.communicate(timeout=WAIT)
    assert ask.returncode == 0 and "switch to the diamond formation" in answer
    code, out = team.finish()
    assert code == 0, out + team.log()
    run = read(team.recording)
    assert [e.payload.accepted for e in run.of_kind("control_reply")] == [False, True]
    trigger = run.of_kind("trigger")[0]
    snapshot = first_after(run, "snapshot", trigger.seq)
    assert first_after(run, "path", snapshot.seq).plugin == "given"  # γ_rem reused
    plan = plans(run)[-1]
    assert plan.problem.team.formation.name == "diamond" and plan.robots == ROBOTS
    data = json.loads(team.trajectory.read_text())
    diamond = np.array([data["nominal_offsets"][r] for r in ROBOTS])
    assert np.allclose(diamond, plan.problem.team.formation.array)
    check_trajectories(data, scenario.load(open_room), final_team=ROBOTS)


# ---- trackers on their own ------------------------------------------------------------------


def test_a_tracker_without_a_coordinator_keeps_waiting_and_says_so(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "tracker.log"
    tracker = eflux_process("tracker", "--team", "lonely", "--robot", "r1", "--connect",
                            endpoint, "--keys", team_keys(tmp_path, "lonely"), log=log)
    try:
        def waiting() -> bool:
            assert tracker.poll() is None, log.read_text()
            return "still waiting" in log.read_text()

        wait_until(waiting, WAIT, what="the tracker to say it is still waiting")
        text = log.read_text()
        assert "the coordinator has not appeared" in text and endpoint in text
        tracker.send_signal(signal.SIGTERM)
        assert tracker.wait(timeout=20) == 128 + signal.SIGTERM
    finally:
        if tracker.poll() is None:
            tracker.kill()


def test_clients_of_a_router_that_is_not_there_wait_or_say_so_and_stop_on_sigterm(eflux, tmp_path):
    """With a Zenoh client config (the deployment of docs/zenoh/) and no router up, the
    session itself cannot open: a tracker keeps trying, says what it waits for and exits
    143 on SIGTERM; `eflux goal` exits 1 saying no coordinator answered."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "client.json5"
    config.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [endpoint]},
                                  "scouting": {"multicast": {"enabled": False}}}))
    keys = team_keys(tmp_path, "routed")
    log = tmp_path / "tracker.log"
    tracker = eflux_process("tracker", "--team", "routed", "--robot", "r1", "--zenoh-config",
                            config, "--keys", keys, log=log)
    try:
        def waiting() -> bool:
            assert tracker.poll() is None, log.read_text()
            return "still waiting" in log.read_text()

        wait_until(waiting, WAIT, what="the tracker to say it is still waiting")
        assert "the coordinator has not appeared" in log.read_text()
        tracker.send_signal(signal.SIGTERM)
        assert tracker.wait(timeout=20) == 128 + signal.SIGTERM
    finally:
        if tracker.poll() is None:
            tracker.kill()
    nobody = eflux("goal", "--team", "routed", "--zenoh-config", config, "--keys", keys,
                   "3", "3", "--timeout", "1")
    assert nobody.returncode == 1, nobody.stderr
    assert "no coordinator of team 'routed' answered" in nobody.stderr
    assert "Traceback" not in nobody.stderr


def test_bad_input_and_unreachable_coordinators_are_one_paragraph(eflux, tmp_path):
    bad_team = eflux("tracker", "--team", "a/b", "--robot", "r1")
    assert bad_team.returncode == 2 and "team name" in bad_team.stderr
    bad_endpoint = eflux("sim", "corridor-1.2-square", "--connect", "127.0.0.1:7447")
    assert bad_endpoint.returncode == 2 and "not a Zenoh endpoint" in bad_endpoint.stderr
    missing = eflux("coordinator", "corridor-1.2-square", "--zenoh-config", tmp_path / "none.json5",
                    "--no-record")
    assert missing.returncode == 2 and "no such file" in missing.stderr
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = team_keys(tmp_path, "t")
    nobody = eflux("goal", "--team", "t", "--connect", endpoint, "--keys", keys, "3", "3",
                   "--timeout", "1")
    assert nobody.returncode == 1 and "no coordinator of team 't' answered" in nobody.stderr
    assert endpoint in nobody.stderr
    unknown = eflux("formation", "--team", "t", "blob")
    assert unknown.returncode == 2 and "unknown formation 'blob'" in unknown.stderr
    alone = eflux("coordinator", "corridor-1.2-square", "--team", "t", "--listen", endpoint,
                  "--keys", keys, "--start-timeout", "1", "--no-record")
    assert alone.returncode == 1 and "no tracker for r1, r2, r3, r4" in alone.stderr
    for result in (bad_team, bad_endpoint, missing, nobody, unknown, alone):
        assert "Traceback" not in result.stderr
        errors = [line for line in result.stderr.splitlines() if line.startswith("eflux: error")]
        assert len(errors) == 1


# ---- security: the example configs ----------------------------------------------------------

ZENOH_DOCS = REPO / "docs" / "zenoh"
#: The configs name their files relative to the repository root; a session opened by the
#: test itself (whatever its working directory) gets the absolute path.
USERS = {"transport/auth/usrpwd/dictionary_file": str(ZENOH_DOCS / "example-users.txt")}


def example_config(name: str, **overrides):
    import zenoh

    config = zenoh.Config.from_file(str(ZENOH_DOCS / f"{name}.json5"))
    for key, value in overrides.items():
        config.insert_json5(key, json.dumps(value))
    return config


def test_every_example_config_loads_in_zenoh():
    import zenoh

    files = sorted(ZENOH_DOCS.glob("*.json5"))
    assert {f.stem for f in files} >= {"coordinator", "sim", "operator", *[f"tracker-{r}" for r in ROBOTS]}
    for path in files:
        zenoh.Config.from_file(str(path))
    users = (ZENOH_DOCS / "example-users.txt").read_text().split()
    assert {u.split(":")[0] for u in users} >= {"coordinator", "sim", "operator", "tracker-r1"}


def test_the_example_acl_lets_only_the_coordinator_plan_and_each_tracker_command_its_robot(tmp_path):
    import zenoh

    port = free_port()
    router = zenoh.open(example_config("coordinator", **{"listen/endpoints": [f"tcp/127.0.0.1:{port}"]},
                                       **USERS))
    connect = {"connect/endpoints": [f"tcp/127.0.0.1:{port}"]}
    received: list[str] = []
    try:
        # the router's own session is the coordinator: its plans reach every client
        watcher = zenoh.open(example_config("operator", **connect))
        tracker = zenoh.open(example_config("tracker-r1", **connect))
        keys = Keys("default")
        for key in (keys.plan, keys.cmd("*"), keys.reference("*"), keys.mission):
            watcher.declare_subscriber(key, lambda s: received.append(f"{s.key_expr}={s.payload.to_string()}"))
        router_got: list[str] = []
        router.declare_subscriber(keys.cmd("*"), lambda s: router_got.append(str(s.key_expr)))

        def through() -> bool:
            # the forged puts go first on the tracker's session: were any let through, they
            # would arrive before its own command does
            tracker.put(keys.cmd("r2"), "forged")
            tracker.put(keys.plan, "forged")
            tracker.put(keys.reference("r1"), "forged")
            tracker.put(keys.cmd("r1"), "own")
            router.put(keys.plan, "coordinator")
            return {f"{keys.cmd('r1')}=own", f"{keys.plan}=coordinator"} <= set(received)

        wait_until(through, WAIT, what="the allowed puts to arrive", interval=0.1)
        assert sorted(set(received)) == sorted([f"{keys.cmd('r1')}=own", f"{keys.plan}=coordinator"])
        assert set(router_got) == {keys.cmd("r1")}
        with pytest.raises(zenoh.ZError):
            zenoh.open(example_config("tracker-r2", **connect, **{"transport/auth/usrpwd/password": "wrong"}))
        tracker.close()
        watcher.close()
    finally:
        router.close()


def test_a_mission_runs_under_the_example_authentication_and_acl(team_of, open_room, tmp_path):
    configs = {name: ZENOH_DOCS / f"{name}.json5" for name in
               ("coordinator", "sim", *[f"tracker-{r}" for r in ROBOTS])}
    configs["watch"] = ZENOH_DOCS / "operator.json5"
    team = team_of(open_room, team="default", configs=configs)
    code, out = team.finish()
    assert code == 0, out + team.log()
    assert "episode: success" in out


def _openssl(*args, cwd):
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


@pytest.mark.skipif(not any((Path(p) / "openssl").exists() for p in os.environ.get("PATH", "").split(":")),
                    reason="needs the openssl command to make test certificates")
def test_tls_links_with_certificates_made_as_the_docs_say(tmp_path):
    import zenoh

    # the commands of docs/distributed.md, with the host name of this test
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca-key.pem", "-out",
             "ca.pem", "-days", "2", "-subj", "/CN=eflux-test-ca", cwd=tmp_path)
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "coordinator-key.pem", "-out",
             "coordinator.csr", "-subj", "/CN=localhost", cwd=tmp_path)
    (tmp_path / "san.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "coordinator.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
             "-CAcreateserial", "-out", "coordinator.pem", "-days", "2", "-extfile", "san.ext",
             cwd=tmp_path)
    port = free_port()
    router = zenoh.open(example_config("coordinator", **{
        "listen/endpoints": [f"tls/localhost:{port}"],
        "transport/link/tls/listen_private_key": str(tmp_path / "coordinator-key.pem"),
        "transport/link/tls/listen_certificate": str(tmp_path / "coordinator.pem"),
        "transport/link/tls/root_ca_certificate": str(tmp_path / "ca.pem")}, **USERS))
    try:
        got: list[str] = []
        router.declare_subscriber("eflux/default/robot/*/cmd", lambda s: got.append(s.payload.to_string()))
        tracker = zenoh.open(example_config("tracker-r1", **{
            "connect/endpoints": [f"tls/localhost:{port}"],
            "transport/link/tls/root_ca_certificate": str(tmp_path / "ca.pem")}))
        def delivered() -> bool:
            tracker.put("eflux/default/robot/r1/cmd", "over tls")
            return bool(got)

        wait_until(delivered, 30, what="a put over TLS", interval=0.1)
        assert set(got) == {"over tls"}
        tracker.close()
        with pytest.raises(zenoh.ZError):  # without the CA the coordinator is not trusted
            zenoh.open(example_config("tracker-r1", **{
                "connect/endpoints": [f"tls/localhost:{port}"],
                "transport/link/tls/root_ca_certificate": str(tmp_path / "coordinator.pem")}))
    finally:
        router.close()


# ---- transport ------------------------------------------------------------------------------


def test_payloads_cross_zenoh_through_the_codec_and_malformed_ones_are_dropped(caplog):
    port = free_port()
    a = open_transport(NetworkOptions(listen=[f"tcp/127.0.0.1:{port}"]), "a")
    b = open_transport(NetworkOptions(connect=[f"tcp/127.0.0.1:{port}"]), "b")
    try:
        got: list = []
        gone: list = []
        a.subscribe("x/cmd", RobotCommand, lambda m, key, e: got.append((m, key)))
        a.watch("x/alive/*", lambda key, alive: gone.append((key, alive)))
        b.token("x/alive/r9")
        command = RobotCommand(robot="r9", plan_id=3, t=1.5, v=0.2, omega=-0.1, status="ok")
        ready = RobotCommand(robot="r9", plan_id=0, t=0.0, v=0.0, omega=0.0, status="ok")
        wait_until(lambda: b.put("x/cmd", ready) or got, 30, what="the subscription to reach b")
        got.clear()
        b.put("x/cmd", command)
        b.put_raw("x/cmd", b'{"robot": "r9"}')
        b.put("x/cmd", command)
        wait_until(lambda: sum(m == command for m, _ in got) >= 2, 10, what="two commands")
        # (a `ready` still in flight may arrive too; the malformed payload never does)
        assert [(m, key) for m, key in got if m != ready] == [(command, "x/cmd")] * 2
        assert "malformed RobotCommand" in caplog.text
        b.close()
        wait_until(lambda: ("x/alive/r9", False) in gone, 10, what="the token to go")
        assert gone == [("x/alive/r9", True), ("x/alive/r9", False)]
    finally:
        a.close()
        b.close()
