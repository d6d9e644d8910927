"""`eflux launch`: the coordinator, one tracker per robot and the simulator, as separate
processes on this machine, started together and stopped together."""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from eflux_cli import bounds, common, network, ros2_options

#: Wall time the processes get to stop after SIGTERM before they are killed.
GRACE = 5.0


def add_to(subparsers) -> None:
    parser = subparsers.add_parser(
        "launch", help="run the coordinator, the trackers and the simulator as processes",
        description="Start `eflux coordinator`, `eflux sim` and the trackers of the scenario's "
                    "robots as separate processes on this machine, connected over Zenoh on a "
                    "free loopback port; show the coordinator's progress; stop them all when "
                    "the mission ends or on Ctrl-C. The robots are shared among as many tracker "
                    "processes as this machine has cores (--trackers). Everything is signed "
                    "with a team key made for the run (or the team's own keys, when `eflux "
                    "team init` made some). Prints the same summary as `eflux run` and exits "
                    "with the coordinator's code (0 success, 1 failed episode or no plan, 2 bad "
                    "input, 130 on Ctrl-C, 143 on SIGTERM). While it runs, `eflux goal`, `eflux formation`, "
                    "extra `eflux tracker`s and a restarted `eflux sim` can join with the "
                    "--connect endpoint and the --keys folder it prints. A simulator killed by "
                    "a signal does not stop the launch: the team holds until a world comes "
                    "back (or the coordinator's --state-timeout passes). The trackers' and the "
                    "simulator's output goes to log files (their folder is printed if "
                    "something fails). With --world ros2 there is no simulator: the trackers "
                    "drive ROS 2 robots over Zenoh (`eflux tracker --ros2`), real ones through "
                    "zenoh-bridge-ros2dds or `eflux sim --ros2`.",
        epilog=ros2_options.ROS2_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_scenario_argument(parser)
    parser.add_argument("--team", metavar="T",
                        help="the team name (default: launch-<pid>, so launches do not mix)")
    parser.add_argument("--trajectory-json", metavar="TRAJ.json", type=common.Path,
                        help="write the executed trajectories and metrics (as `eflux run`)")
    parser.add_argument("--real-time", action="store_true",
                        help="simulate at wall-clock speed (default: lock-step, faster; "
                             "always with --live)")
    parser.add_argument("--robot", action="append", default=[], metavar="ID@X,Y[,THETA]",
                        help="an extra robot parked in the simulator, to join later with "
                             "`eflux tracker --robot ID --connect ...` (repeatable)")
    parser.add_argument("--port", type=bounds.number("--port", minimum=0, maximum=65535,
                                                         integer=True), metavar="P",
                        help="the coordinator's loopback port (default: a free one)")
    parser.add_argument("--logs", metavar="DIR", type=Path,
                        help="where the processes' output goes (default: a temporary folder)")
    parser.add_argument("--trackers", type=bounds.number("--trackers", minimum=1, maximum=256,
                                                             integer=True), metavar="N",
                        help="tracker processes to share the robots among (default: the "
                             "cores this process may use, at most one per robot)")
    parser.add_argument("--lease", type=bounds.wait("--lease"), default=1.0, metavar="S",
                        help="the lease of every process: a hung one is declared gone, and "
                             "the team holds, after this long (default 1 s)")
    parser.add_argument("--priority", choices=("auto", "realtime", "high", "normal"),
                        default="auto",
                        help="scheduling of the coordinator, the trackers and the simulator: "
                             "realtime (SCHED_RR, falling back to high when not allowed), high "
                             "(niceness -10) or normal; auto (the default): real-time for the "
                             "coordinator and the trackers, and for the simulator with "
                             "--real-time (a lock-step simulator runs flat out, at normal "
                             "priority)")
    parser.add_argument("--keys", metavar="DIR", type=Path,
                        help="the team's key folder (default: the team's own, when `eflux "
                             "team init` made one, else keys made for this run in a private "
                             "temporary folder, removed when the launch ends)")
    parser.add_argument("--world", choices=("sim", "ros2"), default="sim",
                        help="sim: start `eflux sim` (default); ros2: the robots are ROS 2 "
                             "robots on Zenoh, started by you (docs/ros2.md)")
    common.add_recording_arguments(parser)
    common.add_live_argument(parser)
    common.add_stage_arguments(parser)
    common.add_planning_arguments(parser)
    ros2_options.add_ros2_arguments(parser, flag=False)
    parser.set_defaults(func=run)


def _die_with_parent() -> None:
    """In the child: SIGTERM when the launcher dies, however it dies (Linux)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class SimulatorDied(Exception):
    pass


class _Early(Exception):
    """The launch stops before the simulator and trackers were started."""


class Child:
    """One process of the launch and where its output goes."""

    def __init__(self, name: str, argv: list[str], log: Path | None, *, relay_stderr: bool) -> None:
        self.name = name
        self.log = log
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        out = open(log, "w", encoding="utf-8") if log is not None else None
        self._out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "eflux_cli.main", *argv], env=env, text=True,
            stdout=subprocess.PIPE if relay_stderr else out,
            stderr=subprocess.PIPE if relay_stderr else subprocess.STDOUT,
            start_new_session=True, preexec_fn=_die_with_parent)
        self.stdout: list[str] = []
        self._threads = []
        if relay_stderr:
            self._threads = [threading.Thread(target=self._pump, args=(self.proc.stderr, sys.stderr), daemon=True),
                             threading.Thread(target=self._collect, daemon=True)]
            for thread in self._threads:
                thread.start()

    def _pump(self, stream, to) -> None:
        for text in stream:
            print(text, end="", file=to, flush=True)

    def _collect(self) -> None:
        for text in self.proc.stdout:
            self.stdout.append(text)

    def drain(self) -> None:
        for thread in self._threads:
            thread.join(timeout=5)
        if self._out is not None:
            self._out.close()

    def tail(self, lines: int = 8) -> str:
        if self.log is None or not self.log.exists():
            return ""
        text = self.log.read_text(encoding="utf-8", errors="replace").splitlines()
        return "\n".join(f"    {t}" for t in text[-lines:])


def run(args) -> int:
    from eflux_core.kernel.errors import InputError
    from eflux_runtime.distributed.messages import Keys

    problem = common.load_problem(args)  # bad input fails here, before anything starts
    team = args.team or f"launch-{os.getpid()}"
    Keys(team)  # a bad team name fails here too
    from eflux_cli.sim_command import parse_extra

    parse_extra(args.robot, problem)  # and a bad --robot, before the world starts
    if args.world == "ros2":
        ros2_options.ros2_topics(args)
    from eflux_runtime.distributed.local import free_port

    port = args.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    logs = args.logs or Path(tempfile.mkdtemp(prefix="eflux-launch-"))
    try:
        logs.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--logs {logs}: cannot create it: {exc.strerror or exc}") from exc
    if not args.lease > 0:
        raise InputError(f"--lease must be positive, got {args.lease}")
    groups = tracker_groups(problem.team.robot_ids, args.trackers)
    keys, made = _run_keys(args, team)
    try:
        return _launch(args, problem, team, endpoint, logs, groups, keys)
    finally:
        if made:  # the run's secret team key goes with the run
            shutil.rmtree(keys, ignore_errors=True)


def _launch(args, problem, team: str, endpoint: str, logs: Path, groups, keys: Path) -> int:
    """The processes of a launch, supervised until the coordinator ends; its exit code."""
    from eflux_core.kernel.errors import PARTIAL_EXIT, ExecutionFailed

    joining = ["--team", team, "--connect", endpoint, "--keys", str(keys), "--lease",
               str(args.lease), "--priority", args.priority]
    shared = _planning_flags(args)
    coordinator_argv = ["coordinator", args.scenario, "--team", team, "--listen", endpoint,
                        "--keys", str(keys), "--lease", str(args.lease), "--priority",
                        args.priority, "--start-timeout", "120", *shared, *_recording_flags(args)]
    if args.quiet:
        coordinator_argv.append("-q")
    if args.verbose:
        coordinator_argv.append("-" + "v" * args.verbose)
    children: list[Child] = []
    code: int | None = None
    with network.stop_on_signals() as stop:
        try:
            coordinator = Child("coordinator", coordinator_argv, None, relay_stderr=True)
            children.append(coordinator)
            _wait_listening(endpoint, coordinator, stop)
            if coordinator.proc.poll() is not None or stop.is_set():
                raise _Early()
            sim_argv = _sim_argv(args, joining)
            if args.world == "sim":
                children.append(Child("sim", sim_argv, logs / "sim.log", relay_stderr=False))
            world = ros2_options.passed_on(args) if args.world == "ros2" else []
            for group in groups:
                children.append(Child(f"tracker {', '.join(group)}", [
                    "tracker", *joining, "--stay", *[f"--robot={r}" for r in group],
                    *[f"--use={u}" for u in args.use if u.startswith("tracking=")],
                    *[f"--option={o}" for o in args.option], *world],
                    logs / f"tracker-{'-'.join(group)}.log", relay_stderr=False))
            what = "sim" if args.world == "sim" else "ROS 2 robots"
            _note(args, f"launch: team {team} on {endpoint}: coordinator (pid "
                        f"{coordinator.proc.pid}), {what}, {len(groups)} tracker process(es) for "
                        f"{len(problem.team.robot_ids)} robots ({'; '.join(map(' '.join, groups))}); "
                        f"join with {' '.join(joining[:6])}; logs in {logs}")
            try:
                code = _supervise(children, stop, args, shlex.join(["eflux", *sim_argv]))
            except SimulatorDied as exc:
                raise ExecutionFailed(f"{exc} Logs in {logs}.") from None
        except _Early:
            pass  # the coordinator ended (bad input, say) or Ctrl-C came before the rest started
        finally:
            _stop_all(children)
    if code is None and coordinator.proc.returncode is not None:
        code = coordinator.proc.returncode
    coordinator.drain()
    sys.stdout.write("".join(coordinator.stdout))
    sys.stdout.flush()
    if stop.is_set():
        return network.exit_code(stop)
    if code is None:
        raise ExecutionFailed(f"the launch ended before the coordinator finished; logs in {logs}")
    if code not in (0, 1, 2, PARTIAL_EXIT, 130, 143):
        failed = [c for c in children if c.proc.returncode not in (0, None, -signal.SIGTERM, 128 + signal.SIGTERM)]
        details = "\n".join(f"  {c.name} (exit {c.proc.returncode}):\n{c.tail()}" for c in failed)
        common.err(f"eflux: the coordinator exited with {code}; logs in {logs}\n{details}")
    return code


def usable_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def tracker_groups(robots: tuple[str, ...], processes: int | None = None) -> list[tuple[str, ...]]:
    """The robots shared among tracker processes: as many as the cores (a process solves
    its robots' MPCs one after the other; processes run side by side), in contiguous
    groups of nearly equal size."""
    from eflux_core.kernel.errors import InputError

    if processes is not None and processes < 1:
        raise InputError(f"--trackers must be 1 or more, got {processes}")
    count = min(len(robots), processes or usable_cores()) or 1
    size, extra = divmod(len(robots), count)
    groups, start = [], 0
    for k in range(count):
        end = start + size + (1 if k < extra else 0)
        groups.append(tuple(robots[start:end]))
        start = end
    return [g for g in groups if g]


def _run_keys(args, team: str) -> tuple[Path, bool]:
    """The team's keys: --keys, the team's own folder, or new ones for this run in a
    private temporary folder (True: made here, to remove when the run ends)."""
    from eflux_runtime.distributed.keys import TEAM_KEY, default_folder, init_team

    if args.keys is not None:
        return args.keys, False
    own = default_folder(team)
    if (own / TEAM_KEY).exists():
        return own, False
    folder = Path(tempfile.mkdtemp(prefix="eflux-launch-keys-"))
    init_team(team, folder, force=True)
    return folder, True


def _sim_argv(args, joining: list[str]) -> list[str]:
    argv = ["sim", args.scenario, *joining, "--stay", *[f"--robot={r}" for r in args.robot]]
    if args.real_time or args.live is not None:  # a live view is watched in real time
        argv.append("--real-time")
    if args.seed is not None:
        argv += ["--seed", str(args.seed)]
    return argv


def _note(args, text: str) -> None:
    if not args.quiet:
        print(text, file=sys.stderr, flush=True)


def _planning_flags(args) -> list[str]:
    out = [f"--use={u}" for u in args.use] + [f"--option={o}" for o in args.option]
    if args.llm:
        out += ["--llm", args.llm]
    if args.replay:
        out += ["--replay", str(args.replay)]
    if args.seed is not None:
        out += ["--seed", str(args.seed)]
    if args.attempts is not None:
        out += ["--attempts", str(args.attempts)]
    if args.no_refine:
        out.append("--no-refine")
    return out


def _recording_flags(args) -> list[str]:
    out = []
    if args.output:
        out += ["-o", str(args.output)]
    if args.force:
        out.append("--force")
    if args.no_record:
        out.append("--no-record")
    if args.trajectory_json:
        out += ["--trajectory-json", str(args.trajectory_json)]
    if args.live is not None:
        out += ["--live", args.live]
    return out


def _wait_listening(endpoint: str, coordinator: Child, stop) -> None:
    from eflux_core.kernel.errors import ExecutionFailed
    from eflux_runtime.distributed.transport import probe

    deadline = time.monotonic() + 60.0
    while probe(endpoint):
        if coordinator.proc.poll() is not None or stop.is_set():
            return
        if time.monotonic() > deadline:
            raise ExecutionFailed(f"the coordinator did not start listening on {endpoint} "
                                  f"within 60 s")
        time.sleep(0.05)


def _supervise(children: list[Child], stop, args, restart: str) -> int | None:
    """Wait for the coordinator; report processes that end early. A simulator that
    fails on its own (an exit code) stops the launch; one killed by a signal leaves the
    team holding, for a world started again by hand (`restart`). The coordinator's code,
    or None if the launch was stopped first."""
    coordinator = children[0]
    sim = next((c for c in children if c.name == "sim"), None)
    reported: set[str] = set()
    while True:
        if stop.is_set():
            if coordinator.proc.poll() is None:
                coordinator.proc.send_signal(signal.SIGINT)  # it records "interrupted"
                try:
                    return coordinator.proc.wait(timeout=GRACE * 2)
                except subprocess.TimeoutExpired:
                    return None
            return coordinator.proc.returncode
        code = coordinator.proc.poll()
        if code is not None:
            return code
        for child in children[1:]:
            if child.name not in reported and child.proc.poll() is not None:
                reported.add(child.name)
                _note(args, f"launch: {child.name} exited with {child.proc.returncode}:\n"
                            f"{child.tail()}")
                if child is sim and child.proc.returncode < 0:
                    _note(args, f"launch: the team holds until a world comes back; start one "
                                f"again with:\n  {restart}")
                elif child is sim:
                    coordinator.proc.send_signal(signal.SIGINT)
                    coordinator.proc.wait()
                    raise SimulatorDied(f"the simulator exited with {child.proc.returncode} "
                                        f"before the mission ended:\n{child.tail()}")
        time.sleep(0.05)


def _stop_all(children: list[Child]) -> None:
    """SIGTERM to whatever still runs, then SIGKILL after the grace period: no orphans."""
    for child in children:
        if child.proc.poll() is None:
            child.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + GRACE
    for child in children:
        try:
            child.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            child.proc.kill()
            child.proc.wait()
    for child in children[1:]:
        child.drain()
