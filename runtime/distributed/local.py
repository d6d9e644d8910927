"""This machine's side of a team's processes: a free TCP port on 127.0.0.1 for a Zenoh
endpoint, and the live `eflux` processes of a team (what a launch left running)."""

from __future__ import annotations

import socket
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that no one listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def team_processes(team: str) -> dict[int, str]:
    """pid -> command line of the live `eflux` processes started for `team` (Linux /proc)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                line = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if "eflux_cli.main" in line and f"--team {team} " in line + " ":
                found[int(entry.name)] = line
    return found
