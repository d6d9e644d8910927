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
import signal
import socket
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from attrs import field, frozen

from eflux_core.kernel import codec
from eflux_core.kernel.errors import ExecutionFailed, InputError
from eflux_core.kernel.interrupts import Interrupted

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
        # a link lost (a peer that hung past its lease) comes back within a second
        config.insert_json5("connect/retry", "{period_init_ms: 200, period_max_ms: 1000, "
                                             "period_increase_factor: 2}")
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


#: Quality of service of a publisher: `control` for states and commands (the control
#: loop: high priority, sent at once, not dropped when the machine is too busy to send
#: within a millisecond, which Zenoh's default does), `latched` for
#: the plan, references and mission (reliable, blocking on congestion rather than dropping,
#: the last sample kept for subscribers that start or reconnect late), `data` for the rest.
QOS = ("control", "latched", "data")


class Transport:
    """One Zenoh session of a process, with JSON payloads through the codec. With
    `security`, everything it puts is signed and everything it subscribes to is verified
    first: a message that fails is dropped and given to `on_refused(key, Refused)`."""

    def __init__(self, session, options: NetworkOptions, role: str, *, security=None,
                 on_refused: Callable[[str, Any], None] | None = None) -> None:
        self.session = session
        self.options = options
        self.role = role
        self.security = security
        self.on_refused = on_refused or (lambda key, refusal: log.warning(
            "refused a message on %s: %s", key, refusal.reason))
        self._keep: list[Any] = []  # subscribers, tokens, queryables: alive with the session
        self._warned: set[str] = set()
        self._lock = threading.Lock()
        self.closed = False

    @property
    def session_id(self) -> str:
        """This process's signing session ('' without security)."""
        return self.security.signer.session if self.security is not None else ""

    # ---- publishing ---------------------------------------------------------------------

    def _seal(self, key: str, data: bytes, to: str = "") -> bytes | None:
        return self.security.signer.seal(key, data, to=to) if self.security is not None else None

    def put(self, key: str, obj: Any) -> None:
        self.put_raw(key, codec.dumps(obj))

    def put_raw(self, key: str, data: bytes) -> None:
        self.session.put(key, data, attachment=self._seal(key, data))

    def publisher(self, key: str, qos: str = "data") -> Callable[[Any], None]:
        """A put function for one key expression (a declared publisher: the hot paths)."""
        import zenoh

        if qos == "latched":
            import zenoh.ext as ze

            pub = ze.declare_advanced_publisher(
                self.session, key, cache=ze.CacheConfig(max_samples=1),
                publisher_detection=True,
                sample_miss_detection=ze.MissDetectionConfig(heartbeat=0.5, sporadic_heartbeat=None),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE, priority=zenoh.Priority.DATA_HIGH)
        elif qos == "control":
            pub = self.session.declare_publisher(
                key, priority=zenoh.Priority.INTERACTIVE_HIGH, express=True,
                congestion_control=zenoh.CongestionControl.BLOCK)
        else:
            pub = self.session.declare_publisher(key)
        self._keep.append(pub)

        def put(obj: Any) -> None:
            data = codec.dumps(obj)
            pub.put(data, attachment=self._seal(key, data))

        return put

    def raw_publisher(self, key: str) -> Callable[[bytes], None]:
        """A put function of raw bytes for one key expression (ROS 2 CDR, say)."""
        pub = self.session.declare_publisher(key)
        self._keep.append(pub)
        return pub.put

    # ---- receiving ----------------------------------------------------------------------

    def _open(self, key: str, payload: bytes, attachment, signers=("team",)):
        """(True, envelope) for a message to act on, (False, None) otherwise."""
        if self.security is None:
            return True, None
        from eflux_runtime.distributed.signing import Refused

        try:
            envelope = self.security.verifier.open(
                key, payload, attachment.to_bytes() if attachment is not None else None,
                signers=signers)
        except Refused as refusal:
            self.on_refused(key, refusal)
            return False, None
        return envelope is not None, envelope

    def subscribe(self, key: str, cls: type[T], handler: Callable[[T, str, Any], None], *,
                  latched: bool = False, signers: tuple[str, ...] = ("team",)) -> None:
        """handler(message, key, envelope) for every genuine, well-formed message on
        `key`, on a Zenoh thread (envelope: who signed it; None without security);
        malformed ones are logged once per key and dropped. `latched`: also the last
        sample a latched publisher sent before this subscriber started."""

        def callback(sample) -> None:
            key_expr, payload = str(sample.key_expr), sample.payload.to_bytes()
            ok, envelope = self._open(key_expr, payload, sample.attachment, signers)
            if not ok:
                return
            try:
                message = codec.loads(cls, payload)
            except Exception as exc:  # noqa: BLE001 - any malformed payload
                self._warn(key_expr, f"a malformed {cls.__name__} on {key_expr} was ignored: "
                           f"{codec.describe_error(exc)}")
                return
            handler(message, key_expr, envelope)

        if latched:
            import zenoh.ext as ze

            self._keep.append(ze.declare_advanced_subscriber(
                self.session, key, callback,
                history=ze.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=ze.RecoveryConfig(periodic_queries=None, heartbeat=True)))
        else:
            self._keep.append(self.session.declare_subscriber(key, callback))

    def subscribe_raw(self, key: str, handler: Callable[[bytes, str], None]) -> None:
        """Every sample on `key`, unverified (for watchers and tools that act on nothing)."""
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

    def tokens(self, pattern: str, timeout: float = 1.0) -> list[str]:
        """The live tokens matching `pattern` now (a liveliness query)."""
        replies = self.session.liveliness().get(pattern, timeout=timeout)
        return sorted({str(r.ok.key_expr) for r in replies if r.ok is not None})

    def connected(self) -> bool:
        """Whether this session has a link to another one."""
        info = self.session.info
        return bool(info.peers_zid() or info.routers_zid())

    # ---- queries ------------------------------------------------------------------------

    def queryable(self, key: str, cls: type[T], handler: Callable[[T, Any, Any], None], *,
                  signers: tuple[str, ...] = ("operator",)) -> None:
        """handler(request, query, envelope) for every genuine query on `key`; answer
        later with `reply`. A request not addressed to this session (the envelope's
        `to`) is refused: it was meant for another coordinator, or is a replay."""

        def callback(query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            key_expr = str(query.key_expr)
            ok, envelope = self._open(key_expr, payload, query.attachment, signers)
            if ok and envelope is not None and envelope.to != self.session_id:
                from eflux_runtime.distributed.signing import Refused

                self.on_refused(key_expr, Refused(
                    f"addressed to session {envelope.to or 'none'}, not this one "
                    f"({self.session_id})", envelope.sender))
                ok = False
            if not ok:
                query.reply_err(b"refused: the request is not signed by an authorized "
                                b"operator of this team, or is not new")
                query.drop()
                return
            try:
                request = codec.loads(cls, payload)
            except Exception as exc:  # noqa: BLE001
                query.reply_err(f"not a {cls.__name__}: {codec.describe_error(exc)}".encode())
                query.drop()
                return
            handler(request, query, envelope)

        self._keep.append(self.session.declare_queryable(key, callback))

    def serve(self, key: str, answer: Callable[[Any], None]) -> None:
        """answer(query) for every query on `key`, unverified (public information)."""
        self._keep.append(self.session.declare_queryable(key, answer))

    def reply(self, query, obj: Any, to: str = "") -> None:
        try:
            data = codec.dumps(obj)
            key = str(query.key_expr)
            query.reply(query.key_expr, data, attachment=self._seal(key, data, to))
        finally:
            query.drop()

    def ask(self, key: str, request: Any, reply_cls: type[T], timeout: float, *,
            to: str = "", signers: tuple[str, ...] = ("team",)) -> T | None:
        """Send a query (signed, addressed to session `to`) and wait for the first
        genuine reply addressed to this session (None when nobody answers in time). A
        query sent before this session has learnt of the queryable finds nobody and
        returns at once, so it is sent again until the time is up."""
        import time

        deadline = time.monotonic() + timeout
        data = codec.dumps(request)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            for reply in self.session.get(key, payload=data, timeout=left,
                                          attachment=self._seal(key, data, to)):
                if reply.ok is None:
                    raise ExecutionFailed(f"the query on {key} was refused: "
                                          f"{reply.err.payload.to_string()}")
                payload = reply.ok.payload.to_bytes()
                ok, envelope = self._open(str(reply.ok.key_expr), payload,
                                          reply.ok.attachment, signers)
                if ok and (envelope is None or envelope.to == self.session_id):
                    return codec.loads(reply_cls, payload)
            time.sleep(min(0.2, max(deadline - time.monotonic(), 0.0)))

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for entity in reversed(self._keep):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - already gone with a broken session
                pass
        self._keep.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 - closing a broken session
            pass


def open_transport(options: NetworkOptions, role: str, *, rendezvous: bool = False,
                   wait: Callable[[str], None] | None = None,
                   stop: threading.Event | None = None, security=None,
                   on_refused: Callable[[str, Any], None] | None = None) -> Transport:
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
            return Transport(session, options, role, security=security, on_refused=on_refused)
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
            wait(f"{role}: still waiting: the coordinator has not appeared (no Zenoh router "
                 f"answers: {options.describe()}: {text}); retrying")
        if stop is not None and stop.wait(1.0):
            # the signal that set `stop` decides the exit code (143 for SIGTERM)
            raise Interrupted(getattr(stop, "signal", None) or signal.SIGINT)
        if stop is None:
            time.sleep(1.0)
