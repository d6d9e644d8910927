"""Zenoh sessions for the distributed processes: configuration from `--connect`,
`--listen` and a Zenoh config file, JSON payloads through the codec, liveliness.

Defaults work on one machine without multicast: every process is a Zenoh peer with
multicast scouting off; the coordinator listens on tcp/127.0.0.1:7447, every other
process connects there and listens on an ephemeral loopback port, and gossip connects
the peers with one another. A config file (`--zenoh-config FILE`, JSON5) replaces these
defaults entirely (mode, scouting, authentication, access control, TLS); `--connect` and
`--listen` still override its endpoints. See docs/distributed.md.

zenoh is imported only when a session is opened, so `eflux --help` stays fast.
"""

from __future__ import annotations

import json
import logging
import re
import socket
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from attrs import field, frozen

from eflux_core.kernel import codec
from eflux_core.kernel.errors import ExecutionFailed, InputError

T = TypeVar("T")
log = logging.getLogger("eflux.transport")

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
EPHEMERAL_ENDPOINT = "tcp/127.0.0.1:0"
ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream)/[^\s]+")


def _endpoints(values: Iterable[str] | None) -> tuple[str, ...]:
    return tuple(str(v) for v in values or ())


@frozen
class NetworkOptions:
    """How a process joins the Zenoh network."""

    connect: tuple[str, ...] = field(default=(), converter=_endpoints)
    listen: tuple[str, ...] = field(default=(), converter=_endpoints)
    config_file: str | None = None
    lease: float | None = field(default=None, metadata={"doc": "transport/link/tx/lease of this process", "unit": "s"})

    def describe(self) -> str:
        parts = []
        if self.config_file:
            parts.append(f"config {self.config_file}")
        if self.connect:
            parts.append("connect " + ", ".join(self.connect))
        if self.listen:
            parts.append("listen " + ", ".join(self.listen))
        return "; ".join(parts) or "the defaults"


def check_endpoints(values: Iterable[str], flag: str) -> tuple[str, ...]:
    out = []
    for value in values:
        if not ENDPOINT.fullmatch(value):
            raise InputError(f"{flag} {value!r} is not a Zenoh endpoint: write it as "
                             f"PROTOCOL/ADDRESS:PORT, e.g. tcp/127.0.0.1:7447 or "
                             f"tls/robot1.local:7447.")
        out.append(value)
    return tuple(out)


def resolved(options: NetworkOptions, *, rendezvous: bool) -> NetworkOptions:
    """The options with the one-machine defaults filled in (no config file): the
    rendezvous process (the coordinator) listens on tcp/127.0.0.1:7447, the others
    connect there; everyone else listens on an ephemeral loopback port for gossip."""
    if options.config_file:
        return options
    connect, listen = options.connect, options.listen
    if not connect and not listen:
        if rendezvous:
            listen = (DEFAULT_ENDPOINT,)
        else:
            connect = (DEFAULT_ENDPOINT,)
    if not listen:
        listen = (EPHEMERAL_ENDPOINT,)
    return NetworkOptions(connect=connect, listen=listen, config_file=None, lease=options.lease)


def zenoh_config(options: NetworkOptions):
    """A zenoh.Config for these (resolved) options."""
    import zenoh

    if options.config_file:
        path = Path(options.config_file)
        if not path.is_file():
            raise InputError(f"--zenoh-config {path}: no such file. Give a Zenoh JSON5 "
                             f"configuration (examples in docs/zenoh/).")
        try:
            config = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise InputError(f"--zenoh-config {path} is not a valid Zenoh configuration: "
                             f"{_short(exc)}. See docs/zenoh/ for working examples.") from exc
    else:
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
    try:
        if options.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
        if options.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
        if options.lease is not None:
            config.insert_json5("transport/link/tx/lease", str(int(round(options.lease * 1000))))
    except zenoh.ZError as exc:
        raise InputError(f"cannot use the Zenoh endpoints ({options.describe()}): "
                         f"{_short(exc)}") from exc
    return config


def _short(exc: BaseException) -> str:
    """A Zenoh error without the Rust source location."""
    text = str(exc).split(" at /")[0].strip()
    return text.rstrip(".") or type(exc).__name__


def probe(endpoint: str, timeout: float = 0.3) -> str:
    """'' when a TCP or TLS endpoint accepts connections, else why not (for messages
    that tell the user what a process is waiting for)."""
    match = re.fullmatch(r"(tcp|tls)/\[?([^\]]+?)\]?:(\d+)", endpoint)
    if not match:
        return ""
    host, port = match.group(2), int(match.group(3))
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return ""
    except OSError as exc:
        return f"{endpoint} does not answer ({exc.strerror or exc})"


class Transport:
    """One Zenoh session of a process, with JSON payloads through the codec."""

    def __init__(self, session, options: NetworkOptions, role: str) -> None:
        self.session = session
        self.options = options
        self.role = role
        self._keep: list[Any] = []  # subscribers, tokens, queryables: alive with the session
        self._warned: set[str] = set()
        self._lock = threading.Lock()
        self.closed = False

    # ---- publishing ---------------------------------------------------------------------

    def put(self, key: str, obj: Any) -> None:
        self.session.put(key, codec.dumps(obj))

    def put_raw(self, key: str, data: bytes) -> None:
        self.session.put(key, data)

    def publisher(self, key: str) -> Callable[[Any], None]:
        """A put function for one key expression (a declared publisher: the hot paths)."""
        pub = self.session.declare_publisher(key)
        self._keep.append(pub)
        return lambda obj: pub.put(codec.dumps(obj))

    def raw_publisher(self, key: str) -> Callable[[bytes], None]:
        """A put function of raw bytes for one key expression (ROS 2 CDR, say)."""
        pub = self.session.declare_publisher(key)
        self._keep.append(pub)
        return pub.put

    # ---- receiving ----------------------------------------------------------------------

    def subscribe(self, key: str, cls: type[T], handler: Callable[[T, str], None]) -> None:
        """handler(message, key) for every well-formed message on `key`, on a Zenoh thread;
        malformed ones are logged once per key and dropped."""

        def callback(sample) -> None:
            try:
                message = codec.loads(cls, sample.payload.to_bytes())
            except Exception as exc:  # noqa: BLE001 - any malformed payload
                self._warn(str(sample.key_expr), f"a malformed {cls.__name__} on "
                           f"{sample.key_expr} was ignored: {codec.describe_error(exc)}")
                return
            handler(message, str(sample.key_expr))

        self._keep.append(self.session.declare_subscriber(key, callback))

    def subscribe_raw(self, key: str, handler: Callable[[bytes, str], None]) -> None:
        self._keep.append(self.session.declare_subscriber(
            key, lambda sample: handler(sample.payload.to_bytes(), str(sample.key_expr))))

    def _warn(self, key: str, message: str) -> None:
        with self._lock:
            if key in self._warned:
                return
            self._warned.add(key)
        log.warning(message)

    # ---- liveliness ---------------------------------------------------------------------

    def token(self, key: str) -> Any:
        """Declare a liveliness token; it lives with the session unless `withdraw`n."""
        token = self.session.liveliness().declare_token(key)
        self._keep.append(token)
        return token

    def withdraw(self, token: Any) -> None:
        """Undeclare a token declared with `token`: watchers see it disappear."""
        if token in self._keep:
            self._keep.remove(token)
            token.undeclare()

    def watch(self, pattern: str, handler: Callable[[str, bool], None]) -> None:
        """handler(key, alive) for every token matching `pattern`: those already there,
        then every appearance and disappearance."""
        import zenoh

        def callback(sample) -> None:
            handler(str(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)

        self._keep.append(self.session.liveliness().declare_subscriber(
            pattern, callback, history=True))

    # ---- queries ------------------------------------------------------------------------

    def queryable(self, key: str, cls: type[T], handler: Callable[[T, Any], None]) -> None:
        """handler(request, query) for every query on `key`; answer later with `reply`."""

        def callback(query) -> None:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                request = codec.loads(cls, payload)
            except Exception as exc:  # noqa: BLE001
                query.reply_err(f"not a {cls.__name__}: {codec.describe_error(exc)}".encode())
                query.drop()
                return
            handler(request, query)

        self._keep.append(self.session.declare_queryable(key, callback))

    @staticmethod
    def reply(query, obj: Any) -> None:
        try:
            query.reply(query.key_expr, codec.dumps(obj))
        finally:
            query.drop()

    def ask(self, key: str, request: Any, reply_cls: type[T], timeout: float) -> T | None:
        """Send a query and wait for the first reply (None when nobody answers in time).
        A query sent before this session has learnt of the queryable finds nobody and
        returns at once, so it is sent again until the time is up."""
        import time

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            for reply in self.session.get(key, payload=codec.dumps(request), timeout=left):
                if reply.ok is not None:
                    return codec.loads(reply_cls, reply.ok.payload.to_bytes())
                raise ExecutionFailed(f"the query on {key} was refused: "
                                      f"{reply.err.payload.to_string()}")
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0.0)))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._keep.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 - closing a broken session
            pass


def open_transport(options: NetworkOptions, role: str, *, rendezvous: bool = False,
                   wait: Callable[[str], None] | None = None,
                   stop: threading.Event | None = None) -> Transport:
    """A session for a process (`role` names it in messages). A client whose router
    does not answer yet fails at once, unless `wait` is given: long-running processes
    keep trying (every second, saying so every few seconds) until `stop` is set."""
    import time

    import zenoh

    options = resolved(options, rendezvous=rendezvous)
    next_note = 0.0
    while True:
        try:
            session = zenoh.open(zenoh_config(options))
            return Transport(session, options, role)
        except zenoh.ZError as exc:
            text = _short(exc)
            unreachable = "Unable to connect" in text
            if not unreachable:
                raise InputError(
                    f"the {role} cannot open its Zenoh session ({options.describe()}): {text}. "
                    f"Check --listen/--connect (a port in use? another coordinator on the same "
                    f"port?) and the --zenoh-config file.") from exc
            if wait is None:
                raise ExecutionFailed(
                    f"the {role} cannot reach the Zenoh network ({options.describe()}): {text}. "
                    f"Is the coordinator running, and do --connect and the config file name "
                    f"its endpoint?") from exc
        now = time.monotonic()
        if now >= next_note:
            next_note = now + 5.0
            wait(f"{role}: waiting for the network ({options.describe()}): {text}; retrying")
        if stop is not None and stop.wait(1.0):
            raise KeyboardInterrupt
        if stop is None:
            time.sleep(1.0)
