"""Who is there: each team process declares a liveliness token on its node key
(eflux/T/node/<role>/<session>) and answers queries there with its `NodeInfo`; a
process that must be unique for its team (a coordinator, a world, the tracker of a
robot) looks for another one before it starts, and refuses to start (exit 2) naming it.

Tokens are not signed (Zenoh's liveliness carries no payload); the information a
refusal prints comes from the other process's answer and is only shown, never acted on.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable

from eflux_core.kernel.errors import InputError
from eflux_runtime.distributed.messages import Keys, NodeInfo
from eflux_runtime.distributed.transport import Transport

#: How long a starting process waits for its first link before it looks (wall time; it
#: goes on at the first link, and a loaded machine can take seconds to make one).
CONNECT_WAIT = 15.0
#: How long it waits for the answers of a liveliness query.
QUERY_WAIT = 1.0
#: Liveliness queries a starting process makes before it takes "nobody" for an answer
#: (a loaded router may answer the first one, just after the link came up, without the
#: tokens it holds), and the pause between them.
QUERIES, QUERY_PAUSE = 3, 0.2
#: ... and for at least this many times as long as its first link took to come up, at most
#: QUERY_WINDOW s: a machine slow to make the link is slow to pass the tokens on, too.
LINK_FACTOR, QUERY_WINDOW = 3.0, 10.0


def announce(transport: Transport, keys: Keys, role: str, *, robots: tuple[str, ...] = (),
             endpoints: tuple[str, ...] | None = None) -> NodeInfo:
    """Declare this process's node token, answer queries on it with its NodeInfo, and
    publish that NodeInfo there, signed (a tracker's is how the coordinator knows that a
    token of one of its robots is genuine)."""
    session = transport.session_id
    info = NodeInfo(role=role, session=session, host=socket.gethostname(), pid=os.getpid(),
                    started=time.time(), robots=robots,
                    endpoints=transport.options.listen if endpoints is None else endpoints)
    key = keys.node(role, session)

    def answer(query) -> None:
        try:
            transport.reply(query, info)
        except Exception:  # noqa: BLE001 - the asker may be gone
            pass

    transport.serve(key, answer)
    transport.token(key)
    if transport.security is not None:  # signed, for those who act on who is there
        transport.publisher(key, qos="latched")(info)
    return info


def wait_connected(transport: Transport, timeout: float = CONNECT_WAIT) -> bool:
    """Whether a link came up within `timeout` (a process that only listens has none
    until someone connects: it returns False at once)."""
    if not transport.options.connect and not transport.options.config_file:
        return transport.connected()
    deadline = time.monotonic() + timeout
    while not transport.connected():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def others(transport: Transport, pattern: str, window: float = 0.0,
           wanted: Callable[[str], bool] | None = None) -> list[str]:
    """Live tokens matching `pattern` (and `wanted`) that are not this process's own,
    asked QUERIES times and for at least `window` seconds before "none" is the answer."""
    own = transport.session_id
    deadline = time.monotonic() + window
    attempt = 0
    while True:
        found = [k for k in transport.tokens(pattern, QUERY_WAIT) if Keys.session_of(k) != own
                 and (wanted is None or wanted(k))]
        attempt += 1
        if found or (attempt >= QUERIES and time.monotonic() >= deadline):
            return found
        time.sleep(QUERY_PAUSE)


def connected_window(transport: Transport) -> float:
    """Wait for the first link; how long to keep asking who else is there."""
    started = time.monotonic()
    wait_connected(transport)
    return min(QUERY_WINDOW, LINK_FACTOR * (time.monotonic() - started))


def info_of(transport: Transport, key: str) -> NodeInfo | None:
    """The NodeInfo another process answers on its node key (unverified: for messages)."""
    from eflux_core.kernel import codec

    try:
        for reply in transport.session.get(key, timeout=QUERY_WAIT):
            if reply.ok is not None:
                return codec.loads(NodeInfo, reply.ok.payload.to_bytes())
    except Exception:  # noqa: BLE001 - no answer is an answer here
        return None
    return None


def refuse_second(transport: Transport, keys: Keys, role: str, what: str, fix: str) -> None:
    """InputError naming the other live `role` of this team, if there is one."""
    found = others(transport, keys.node(role), connected_window(transport))
    if not found:
        return
    info = info_of(transport, found[0])
    who = info.describe() if info is not None else f"session {Keys.session_of(found[0])}"
    via = ", ".join(transport.options.connect) or ", ".join(transport.options.listen)
    raise InputError(f"{what} of team {keys.team} is already running: {who}, reached through "
                     f"{via}. {fix}")


def refuse_served(transport: Transport, keys: Keys, robots: tuple[str, ...]) -> None:
    """InputError when a robot of `robots` already has a live tracker."""
    # only these robots' tokens end the asking: an answer that holds other robots'
    # tokens but not yet the one a loaded router has still to pass on is no "none"
    served = others(transport, keys.alive(), connected_window(transport),
                    wanted=lambda key: keys.robot_of(key) in robots)
    for robot in robots:
        found = [k for k in served if keys.robot_of(k) == robot]
        if not found:
            continue
        info = None
        for key in others(transport, keys.node("tracker")):
            candidate = info_of(transport, key)
            if candidate is not None and robot in candidate.robots:
                info = candidate
                break
        who = info.describe() if info is not None else \
            f"tracker session {Keys.session_of(found[0])}"
        raise InputError(f"robot {robot} of team {keys.team} is already served by a tracker: "
                         f"{who}. Two trackers for one robot would both command it; stop the "
                         f"other one first (a robot may have only one tracker).")


def listener_of(endpoint: str, keys: Keys) -> str:
    """Who holds `endpoint`, when it is a coordinator of this team ('' otherwise)."""
    from eflux_runtime.distributed.transport import NetworkOptions, open_transport, probe

    if probe(endpoint):
        return ""
    try:
        transport = open_transport(NetworkOptions(connect=(endpoint,), listen=("tcp/127.0.0.1:0",)),
                                   "probe")
    except Exception:  # noqa: BLE001 - not a Zenoh endpoint, or not ours
        return ""
    try:
        wait_connected(transport, 1.0)
        found = transport.tokens(keys.node("coordinator"), QUERY_WAIT)
        if not found:
            return ""
        info = info_of(transport, found[0])
        return info.describe() if info is not None else f"session {Keys.session_of(found[0])} on {endpoint}"
    finally:
        transport.close()
