"""Distributed execution over Zenoh on loopback.

    python benchmarks/bench_distributed.py [--repeat 3] [--messages 200] [--team-runs 1]
        [--team SCENARIO] [--team-only] [--save F] [--baseline F]

Prints:
- plan-to-tracker latency: from the coordinator's put of a plan (the PlanMessage of
  corridor-1.2-square, about 11 KB of JSON) and of a robot's reference, signed, to their
  being verified and decoded by the codec in another process (median and p95 over
  --messages plans);
- failure-to-new-plan: a team of real processes (coordinator, lock-step world, four
  trackers) on the open room of tests/test_distributed.py; one tracker is killed with
  SIGKILL at world time 3 s; from the kill to the coordinator noticing it (its membership
  event; target 1 s) and to the new plan being published (target 2 s); the same with the
  world in real time (target 3 s: the robots first brake along the plan before the
  snapshot, from the time-optimal 2.2 m/s at 1 m/s^2, 2.2 s);
- a hung tracker (SIGSTOP): from the stop to the coordinator noticing, with the trackers'
  default lease of 1 s (target: the lease plus one keep-alive period, 1.25 s);
- a hung coordinator (SIGSTOP, real-time world): from the stop until every tracker
  commands its robot to hold (target 1.25 s); a hung world (SIGSTOP): until the
  coordinator holds the team (its mission event; target 1.25 s);
- eight robots in real time (`realtime_team.py`): challenge-square-8 with `eflux launch
  --real-time` in its default configuration against `eflux run` in the same invocation,
  quiet and beside a process that keeps one core busy (started and stopped here): MPC
  fallbacks, state-to-command latency (p99 < 50 ms), how far the coordinator fell behind
  the world (< one control period), the closest approach (within 20 % of the in-process
  run's) and the memory per robot. `--team-runs N` runs of each; `--team-only` skips the
  rest.

Cross-process times use the system clock of this one machine (time.time() for the event
stamps, CLOCK_MONOTONIC for the latency echo).
"""

from __future__ import annotations

import json
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from benchlib import Report, arguments, percentile

from eflux_runtime.distributed.local import free_port

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))

ECHO = textwrap.dedent("""\
    import sys, time, threading
    from eflux_runtime.distributed.keys import member_keys
    from eflux_runtime.distributed.messages import PlanMessage, RobotReference
    from eflux_runtime.distributed.signing import Security, Signer, Verifier
    from eflux_runtime.distributed.transport import NetworkOptions, open_transport
    keys = member_keys("bench", sys.argv[2])
    t = open_transport(NetworkOptions(connect=[sys.argv[1]]), "echo", security=Security(
        Signer(keys.signing, "tracker"), Verifier(keys.team_public)))
    def got(kind):
        def handle(message, key, envelope):
            t.put_raw("bench/ack", f"{kind} {message.plan_id} {time.monotonic_ns()}".encode())
        return handle
    t.subscribe("bench/plan", PlanMessage, got("plan"))
    t.subscribe("bench/reference", RobotReference, got("reference"))
    t.token("bench/echo")
    threading.Event().wait()
    """)


def plan_latency(count: int) -> dict[str, list[float]]:
    from eflux_core.inputs import scenario
    from eflux_core.kernel import codec
    from eflux_core.kernel.events import EventBus
    from eflux_core.kernel.pipeline import Planner
    from eflux_runtime.distributed.messages import PlanMessage, robot_reference
    from eflux_runtime.distributed.transport import NetworkOptions, open_transport
    from eflux_runtime.plugins import load_registry

    problem = scenario.load("corridor-1.2-square")
    timed = Planner(problem, load_registry(autoload=False).select({}), EventBus(lambda e: None)).run().timed
    from eflux_runtime.distributed.keys import init_team, member_keys
    from eflux_runtime.distributed.signing import Security, Signer, Verifier

    folder = Path(tempfile.mkdtemp(prefix="eflux-bench-keys-"))
    init_team("bench", folder / "keys")
    keys = member_keys("bench", folder / "keys")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    transport = open_transport(NetworkOptions(listen=[endpoint]), "bench", security=Security(
        Signer(keys.signing, "coordinator"), Verifier(keys.team_public)))
    acks: dict[tuple[str, int], int] = {}
    transport.subscribe_raw("bench/ack", lambda data, key: acks.__setitem__(
        (data.split()[0].decode(), int(data.split()[1])), int(data.split()[2])))
    seen: list[bool] = []
    transport.watch("bench/echo", lambda key, alive: seen.append(alive))
    echo = subprocess.Popen([sys.executable, "-c", ECHO, endpoint, str(folder / "keys")])
    out = {"plan": [], "reference": []}
    try:
        while not seen:
            time.sleep(0.01)
        time.sleep(0.5)
        size = len(codec.dumps(PlanMessage("bench", 1, "team", 0.0, problem.team.robot_ids, problem, timed)))
        print(f"plan message: {size} bytes of JSON")
        for plan_id in range(1, count + 1):
            message = PlanMessage("bench", plan_id, "team", 0.0, problem.team.robot_ids, problem, timed)
            reference = robot_reference("bench", plan_id, 0.0, "r1", timed)
            for kind, key, payload in (("plan", "bench/plan", message),
                                       ("reference", "bench/reference", reference)):
                sent = time.monotonic_ns()
                transport.put(key, payload)
                deadline = time.monotonic() + 5
                while (kind, plan_id) not in acks and time.monotonic() < deadline:
                    time.sleep(0.0002)
                if (kind, plan_id) in acks:
                    out[kind].append((acks[(kind, plan_id)] - sent) / 1e9)
    finally:
        echo.kill()
        echo.wait()
        transport.close()
    return out




def eflux(*args, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "eflux_cli.main", *map(str, args)],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT, cwd=REPO)


def failure_run(folder: Path, *, real_time: bool, how: int, victim: str = "tracker") -> dict[str, float]:
    """One team (coordinator, world, a tracker process per robot); at world time 3 s the
    victim (tracker r2, the coordinator or the world) gets `how` (SIGKILL or SIGSTOP)."""
    from test_distributed import OPEN_ROOM as room

    from eflux_runtime.distributed.keys import init_team
    from eflux_runtime.distributed.messages import Keys, RobotState
    from eflux_runtime.distributed.transport import NetworkOptions, open_transport, probe

    scenario_file = folder / "open-room.toml"
    scenario_file.write_text(room)
    team, keys = "bench", Keys("bench")
    init_team(team, folder / "keys")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    joining = ["--team", team, "--keys", folder / "keys"]
    coordinator = eflux("coordinator", scenario_file, *joining, "--listen", endpoint,
                        "--no-record", log=folder / "coordinator.log")
    while probe(endpoint):
        time.sleep(0.05)
    sim = eflux("sim", scenario_file, *joining, "--connect", endpoint,
                *(["--real-time"] if real_time else []), log=folder / "sim.log")
    trackers = {r: eflux("tracker", *joining, "--robot", r, "--connect", endpoint,
                         log=folder / f"tracker-{r}.log") for r in ("r1", "r2", "r3", "r4")}
    watch = open_transport(NetworkOptions(connect=[endpoint]), "bench")
    world = [0.0]
    events: list[dict] = []
    held: dict[str, float] = {}  # robot -> wall time (time.time) its commands began to hold
    watch.subscribe(keys.state("r1"), RobotState, lambda m, k, e: world.__setitem__(0, max(world[0], m.t)))
    watch.subscribe_raw(keys.events, lambda data, key: events.append(json.loads(data)))

    def command(data: bytes, key: str) -> None:
        message = json.loads(data)
        if message["status"] in ("hold", "idle"):
            held.setdefault(message["robot"], time.time())
        else:
            held.pop(message["robot"], None)

    watch.subscribe_raw(keys.cmd("*"), command)
    target = {"tracker": trackers["r2"], "coordinator": coordinator, "sim": sim}[victim]
    try:
        while world[0] < 3.0:
            if coordinator.poll() is not None:
                raise RuntimeError((folder / "coordinator.log").read_text())
            time.sleep(0.002)
        acted = time.time()
        target.send_signal(how)

        def first(kind, where):
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                for e in list(events):
                    if e["kind"] == kind and e["time"] >= acted and where(e["payload"]):
                        return e["time"] - acted
                time.sleep(0.002)
            import shutil

            kept = Path(tempfile.mkdtemp(prefix="eflux-bench-failure-"))
            shutil.copytree(folder, kept, dirs_exist_ok=True)
            (kept / "events.json").write_text(json.dumps(events))
            raise RuntimeError(f"no {kind} event; the processes' logs are in {kept}; the "
                               f"coordinator's ends with:\n"
                               + (folder / "coordinator.log").read_text()[-1500:])

        if victim == "coordinator":
            deadline = time.monotonic() + 30
            while len(held) < 4 and time.monotonic() < deadline:
                time.sleep(0.002)
            result = {"braking": max(held.values()) - acted}
            target.send_signal(signal.SIGCONT)
        elif victim == "sim":
            result = {"holding": first("mission", lambda p: p["mode"] == "hold")}
            target.send_signal(signal.SIGCONT)
        else:
            result = {"noticed": first("membership", lambda p: p["robot"] == "r2" and not p["alive"]),
                      "published": first("plan_published", lambda p: p["plan_id"] == 2)}
        coordinator.wait(timeout=120)
        return result
    finally:
        watch.close()
        for p in (coordinator, sim, *trackers.values()):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
            p.wait()


TEAM_TARGETS = {"fallbacks": 0.0, "latency_p99": 0.050, "coordinator_lag_max": 0.100,
                "closest_ratio": 1.2, "tracker_mib_per_robot": 40.0}


def team_figures(scenario: str, runs: int, extra: tuple[str, ...] = ()) -> tuple[dict, list[dict]]:
    """The in-process metrics and one row per launch (quiet and loaded, `runs` each)."""
    from realtime_team import in_process, launch_run

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        base = in_process(scenario, Path(tmp))
        for k in range(runs):
            for loaded in (False, True):
                folder = Path(tmp) / f"{'loaded' if loaded else 'quiet'}-{k}"
                folder.mkdir()
                row = launch_run(scenario, folder, loaded=loaded, extra=extra)
                row["loaded"] = loaded
                row["closest_ratio"] = (base["min_separation"] / row["min_separation"]
                                        if row["min_separation"] > 0 else float("inf"))
                rows.append(row)
    return base, rows


def print_team(scenario: str, base: dict, rows: list[dict]) -> int:
    print(f"# {scenario} in real time: eflux launch (default configuration) against eflux run")
    print(f"in-process: min separation {base['min_separation']:.3f} m, fallbacks "
          f"{base['fallbacks']:.0f}, T_tr {base['T_tr']:.1f} s")
    print(f"{'run':8s} {'ok':>3s} {'fallb.':>6s} {'lat med':>8s} {'lat p99':>8s} {'unans.':>6s} "
          f"{'world p99':>9s} {'late':>5s} {'coord lag':>9s} {'closest':>8s} {'ratio':>6s} "
          f"{'trk MiB/r':>9s} {'all MiB/r':>9s} {'load':>5s} {'meets':>5s}")
    failed = 0
    for row in rows:
        world_p99 = row.get("world_latency_p99", float("inf"))
        if row.get("world_missing", 0) > 0.01 * row.get("world_periods", 1):
            world_p99 = float("inf")  # more than 1 % never answered in time
        meets = (row["success"] and row["fallbacks"] <= TEAM_TARGETS["fallbacks"]
                 and row["latency_p99"] < TEAM_TARGETS["latency_p99"]
                 and world_p99 < TEAM_TARGETS["latency_p99"]
                 and row["coordinator_lag_max"] <= TEAM_TARGETS["coordinator_lag_max"]
                 and row["closest_ratio"] <= TEAM_TARGETS["closest_ratio"]
                 and row["tracker_mib_per_robot"] <= TEAM_TARGETS["tracker_mib_per_robot"])
        failed += not meets
        print(f"{'loaded' if row['loaded'] else 'quiet':8s} {'yes' if row['success'] else 'NO':>3s} "
              f"{row['fallbacks']:6.0f} {row['latency_median'] * 1e3:7.1f}ms "
              f"{row['latency_p99'] * 1e3:7.1f}ms {row['unanswered']:6d} "
              f"{world_p99 * 1e3:7.1f}ms {row.get('world_missing', -1):5d} "
              f"{row['coordinator_lag_max'] * 1e3:7.1f}ms {row['min_separation']:7.3f}m "
              f"{row['closest_ratio']:6.2f} {row['tracker_mib_per_robot']:9.1f} "
              f"{row['launch_mib_per_robot']:9.1f} {row['load']:5.1f} {'yes' if meets else 'NO':>5s}")
    for row in rows:
        if not row["success"]:
            print(f"a {'loaded' if row['loaded'] else 'quiet'} run failed; its coordinator said:\n  "
                  + "\n  ".join(row.get("said", [])))
    print("lat: state to command as a watcher of the network sees it (unans.: states never "
          "answered while the team executed); world p99 / late: as the world saw it (from its "
          "state out to the command in; late: robot-periods without a command in time)")
    print("targets: no fallback, latency p99 < 50 ms, coordinator lag <= 100 ms (one control "
          "period), closest approach within 20 % of the in-process run's (ratio <= 1.2), "
          "trackers' memory per robot <= 40 MiB (was 80-99); load = 1-min load average at "
          "the end (the machine is shared)")
    return failed


def main() -> int:
    parser = arguments(__doc__.splitlines()[0])
    parser.set_defaults(repeat=3)
    parser.add_argument("--messages", type=int, default=200, help="plans sent for the latency")
    parser.add_argument("--team", default="challenge-square-8", metavar="SCENARIO",
                        help="the scenario of the real-time team runs")
    parser.add_argument("--team-runs", type=int, default=1, metavar="N",
                        help="real-time team runs, quiet and loaded each (0: none)")
    parser.add_argument("--team-only", action="store_true",
                        help="only the real-time team runs")
    parser.add_argument("--team-launch", action="append", default=[], metavar="ARG",
                        help="an extra argument of those launches, e.g. --team-launch=--priority"
                             " --team-launch=normal (default: none, the default configuration)")
    args = parser.parse_args()
    team_failed = 0
    if args.team_runs:
        base, rows = team_figures(args.team, args.team_runs, tuple(args.team_launch))
        team_failed = print_team(args.team, base, rows)
        if args.save:
            args.save.with_suffix(".team.json").write_text(json.dumps(
                {"in_process": base, "runs": rows}, indent=1, default=str))
    if args.team_only:
        return 1 if team_failed else 0
    report = Report("distributed execution over Zenoh (loopback)", args.baseline)
    latency = plan_latency(args.messages)
    for kind in ("plan", "reference"):
        values = latency[kind]
        report.add(f"{kind} to tracker, decoded: median", statistics.median(values))
        report.add(f"{kind} to tracker, decoded: p95", percentile(values, 95))
    runs = {"lock-step": [], "real time": [], "hung": [], "hung coordinator": [],
            "hung world": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeat):
            for name, real_time, how, victim in (
                    ("lock-step", False, signal.SIGKILL, "tracker"),
                    ("real time", True, signal.SIGKILL, "tracker"),
                    ("hung", False, signal.SIGSTOP, "tracker"),
                    ("hung coordinator", True, signal.SIGSTOP, "coordinator"),
                    ("hung world", True, signal.SIGSTOP, "sim")):
                folder = Path(tmp) / f"{name}-{k}".replace(" ", "-")
                folder.mkdir()
                runs[name].append(failure_run(folder, real_time=real_time, how=how,
                                              victim=victim))
    for name in ("lock-step", "real time"):
        noticed = [r["noticed"] for r in runs[name]]
        published = [r["published"] for r in runs[name]]
        report.add(f"kill -9 -> noticed ({name} world): median", statistics.median(noticed), 1.0)
        report.add(f"kill -9 -> noticed ({name} world): max", max(noticed))
        report.add(f"kill -9 -> new plan out ({name} world): median", statistics.median(published),
                   2.0 if name == "lock-step" else 3.0)
        report.add(f"kill -9 -> new plan out ({name} world): max", max(published))
    hung = [r["noticed"] for r in runs["hung"]]
    report.add("SIGSTOP -> noticed (lease 1 s): median", statistics.median(hung), 1.25)
    report.add("SIGSTOP -> noticed (lease 1 s): max", max(hung))
    braking = [r["braking"] for r in runs["hung coordinator"]]
    report.add("coordinator SIGSTOP -> every tracker brakes: median", statistics.median(braking), 1.25)
    report.add("coordinator SIGSTOP -> every tracker brakes: max", max(braking))
    holding = [r["holding"] for r in runs["hung world"]]
    report.add("world SIGSTOP -> the coordinator holds: median", statistics.median(holding), 1.25)
    report.add("world SIGSTOP -> the coordinator holds: max", max(holding))
    failed = report.print()
    report.save(args.save)
    return 1 if failed or team_failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
