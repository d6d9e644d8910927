"""Arguments and steps the distributed commands share: the team, the Zenoh endpoints and
config file, and signal handling for long-running processes."""

from __future__ import annotations

import argparse
import signal
import threading
from contextlib import contextmanager
from pathlib import Path

from eflux_cli import bounds

DEFAULT_TEAM = "default"

NETWORK_HELP = """\
network:
  Every process joins Zenoh as a peer with multicast scouting off. By default the
  coordinator listens on tcp/127.0.0.1:7447 and every other process connects there, which
  works on one machine with no configuration. On several machines, give the coordinator
  --listen tcp/0.0.0.0:7447 (or a TLS endpoint) and the others --connect tcp/HOST:7447, or
  a Zenoh config file (--zenoh-config) with authentication, access control and TLS: see
  docs/distributed.md and docs/zenoh/.

keys:
  Every message of a team is signed with the team's Ed25519 key and checked by its
  receivers; anything else is refused. `eflux team init T` writes the keys of team T to
  ~/.config/eflux/teams/T (or $EFLUX_KEYS/T, or --keys DIR); every process of the team
  reads them from there. `eflux launch` makes keys of its own for its run.
"""


def add_team_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--team", default=DEFAULT_TEAM, metavar="T",
                        help=f"the team: every key expression is under eflux/T/ (default: "
                             f"{DEFAULT_TEAM})")


def add_keys_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--keys", metavar="DIR", type=Path,
                        help="the folder of the team's keys (default: $EFLUX_KEYS/T or "
                             "~/.config/eflux/teams/T; `eflux team init T` makes it)")


def add_lease_argument(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--lease", type=bounds.wait("--lease"), default=1.0, metavar="S",
                        help=f"Zenoh lease of this process (transport/link/tx/lease; it "
                             f"overrides the value of --zenoh-config): {what} (default 1 s)")


def add_team_network_arguments(parser: argparse.ArgumentParser) -> None:
    """--keys, then the network group: what every process of a team takes."""
    add_keys_argument(parser)
    add_network_arguments(parser)


def add_endpoint_arguments(group, *, prefix: str = "", connect_help: str, listen_help: str,
                           config_help: str) -> None:
    """--connect, --listen and --zenoh-config (with a prefix such as 'ros2-')."""
    group.add_argument(f"--{prefix}connect", action="append", default=[], metavar="ENDPOINT",
                       help=connect_help)
    group.add_argument(f"--{prefix}listen", action="append", default=[], metavar="ENDPOINT",
                       help=listen_help)
    group.add_argument(f"--{prefix}zenoh-config", metavar="FILE", help=config_help)


def add_network_arguments(parser: argparse.ArgumentParser) -> None:
    add_endpoint_arguments(
        parser.add_argument_group("network (Zenoh)"),
        connect_help="connect to this Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)",
        listen_help="listen on this Zenoh endpoint, e.g. tcp/0.0.0.0:7447 (repeatable)",
        config_help="a Zenoh JSON5 config file (mode, authentication, access control, TLS); "
                    "replaces the one-machine defaults, --connect/--listen still override its "
                    "endpoints")


def network_options(args, *, lease: float | None = None):
    from eflux_core.kernel.errors import InputError
    from eflux_runtime.distributed.transport import NetworkOptions, check_endpoints

    lease = getattr(args, "lease", None) if lease is None else lease
    if lease is not None and not lease > 0:
        raise InputError(f"--lease must be positive, got {lease}")
    if args.zenoh_config and not Path(args.zenoh_config).is_file():
        raise InputError(f"--zenoh-config {args.zenoh_config}: no such file. Give a Zenoh JSON5 "
                         f"configuration (examples in docs/zenoh/).")
    if args.zenoh_config:
        from eflux_core.inputs.files import check_regular

        check_regular(args.zenoh_config, "Zenoh config")  # Zenoh would read a giant whole
    return NetworkOptions(connect=check_endpoints(args.connect, "--connect"),
                          listen=check_endpoints(args.listen, "--listen"),
                          config_file=args.zenoh_config, lease=lease)


def add_priority_argument(parser: argparse.ArgumentParser, level: int, auto: str) -> None:
    parser.add_argument("--priority", choices=("auto", "realtime", "high", "normal"),
                        default="auto",
                        help=f"scheduling of this process: realtime (SCHED_RR level {level}, "
                             f"falling back to high when the system does not allow it; needs "
                             f"CAP_SYS_NICE or an rtprio limit), high (niceness -10) or normal; "
                             f"auto (the default): {auto}")


def set_priority(args, level: int, say, auto: str = "realtime") -> str:
    """Take the --priority of a process before its network threads start (they inherit
    it); `auto` is what the process takes by default."""
    from eflux_runtime.distributed.priority import take

    return take(auto if args.priority == "auto" else args.priority, level, say)


def member_security(args, team: str, role: str):
    """The signing and checking of a team process (coordinator, tracker, world), from
    the team's key folder."""
    from eflux_runtime.distributed.keys import member_keys
    from eflux_runtime.distributed.signing import Security, Signer, Verifier

    keys = member_keys(team, args.keys)
    return Security(Signer(keys.signing, role), Verifier(keys.team_public, keys.operators))


def operator_security(args, team: str):
    from eflux_runtime.distributed.keys import fingerprint, operator_keys
    from eflux_runtime.distributed.signing import Security, Signer, Verifier

    keys = operator_keys(team, args.keys)
    signer = Signer(keys.operator, "operator",
                    signer=f"operator:{fingerprint(keys.operator.public_key())}")
    return Security(signer, Verifier(keys.team_public))


@contextmanager
def stop_on_signals():
    """A threading.Event set by SIGINT or SIGTERM (long-running processes shut down
    cleanly instead of dying mid-write); `.signal` says which came."""
    stop = threading.Event()
    stop.signal = None  # type: ignore[attr-defined]

    def handler(signum, frame) -> None:
        stop.signal = signum  # type: ignore[attr-defined]
        stop.set()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def exit_code(stop) -> int:
    """128 + the signal that stopped the process (130 for Ctrl-C, 143 for SIGTERM), as
    every eflux command exits; 0 when none came."""
    received = getattr(stop, "signal", None)
    return 128 + int(received) if received else 0


def say(quiet: bool):
    import sys
    import time

    started = time.monotonic()

    def line(text: str) -> None:
        if not quiet:
            print(f"[{time.monotonic() - started:6.2f}s] {text}", file=sys.stderr, flush=True)

    return line


def add_stay_argument(parser, what: str) -> None:
    parser.add_argument("--stay", action="store_true",
                        help=f"keep {what} up after its coordinator ends the mission and leaves, "
                             f"for the next one (default: exit 0 then; eflux launch passes it "
                             f"and stops its processes itself)")
