"""The live view: a run served to the Foxglove app over its WebSocket protocol while it runs.

`LiveView` is an observer that never slows the run: its `eflux_event` only puts the event
on a bounded queue. A thread of its own turns the events into the recording's channels,
with the recording's own builders (the Foxglove scene, the ROS 2 motion, the JSON events),
and logs the bytes to a foxglove-sdk WebSocket server (`foxglove.start_server`, subprotocol
`foxglove.sdk.v1`) on a context of its own. So the live view carries the same topics,
schemas and messages as the file, each once. Every message goes to each subscribed client
alone (`sink_id`), from the serving thread, in one order with the subscriptions: the SDK's
subscribe callback only queues the subscription; the serving thread then sends the client
what the channel carried before (the last HISTORY messages of each) and, from then on,
each new message. A message is never both sent live and resent, and a client that connects
late, or whose subscription came after a channel's first messages, still gets every
message once. The server tells clients the run's time (`Capability.Time`) as the scene
advances. When the
run ends, the server lingers LINGER seconds before it stops (the SDK drops what is still
queued), so `run_finished` reaches the clients. The SDK's own log lines (a client refused, a
handshake failed) go to the `eflux.live` logger at debug level (`-vv`), not to the
terminal.

When the queue is full (a thread starved of CPU) the oldest robot states are what is
dropped; planning events never are.
"""

from __future__ import annotations

import logging
import queue
import re
import sys
import threading
import time
import weakref
from collections import deque
from typing import Any

from attrs import frozen

from eflux_core import __version__
from eflux_core.kernel.errors import InputError
from eflux_core.kernel.events import Event, event_kind
from eflux_core.kernel.hookspec import hookimpl
from eflux_recordings.channels import ChannelSchema

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
QUEUE_SIZE = 20_000
DROPPABLE = frozenset({"team_state", "team_command", "robot_state", "robot_command"})
HISTORY = 5_000  # messages per channel kept for clients that subscribe late
LINGER = 0.5  # s that a closing server gives the last subscriptions and its clients' queues
_STOP = object()
log = logging.getLogger("eflux.live")


@frozen
class Address:
    host: str
    port: int

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"


def parse_address(text: str | None) -> Address:
    """HOST:PORT, :PORT, HOST or PORT; empty: ws://127.0.0.1:8765. Port 0: any free one."""
    if not text:
        return Address(DEFAULT_HOST, DEFAULT_PORT)
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = (DEFAULT_HOST, text) if text.isdigit() else (text, str(DEFAULT_PORT))
    host = host.strip("[]") or DEFAULT_HOST
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputError(f"--live {text}: the port must be a number from 0 to 65535 (HOST:PORT, "
                         f"for example 127.0.0.1:8765)")
    return Address(host, int(port))


class LiveView:
    """Serves the events of a run, as Foxglove channels, on `address`."""

    version = __version__

    def __init__(self, address: Address, *, name: str = "eflux") -> None:
        import foxglove
        from foxglove.websocket import Capability

        from eflux_recordings.foxglove import FoxgloveScene
        from eflux_recordings.ros2 import Ros2Motion

        quiet_sdk_logging()
        self.context = foxglove.Context()
        self._queue: queue.Queue = queue.Queue(QUEUE_SIZE)
        self._channels: dict[str, Any] = {}
        self._schemas: dict[str, ChannelSchema] = {}
        self._topics: dict[int, str] = {}  # channel id -> topic (ids change on re-advertising)
        #: topic -> (count logged, the last HISTORY (index, data, log time))
        self._history: dict[str, tuple[int, deque]] = {}
        #: (client, topic) -> the index of the next message of the topic the client needs
        #: (kept over a re-advertisement, so nothing is sent twice)
        self._next: dict[tuple[int, str], int] = {}
        self._live: dict[str, set[int]] = {}  # topic -> the clients sent its new messages
        self._time = 0
        self._broadcast = -1
        self.dropped = 0
        self._closed = False
        try:
            self.server = foxglove.start_server(
                name=name, host=address.host, port=address.port, context=self.context,
                capabilities=[Capability.Time], server_listener=_listener(self))
        except Exception as exc:  # the SDK raises RuntimeError with the OS's reason
            raise InputError(f"cannot serve the live view on {address.url}: {exc}. Choose "
                             f"another address with --live HOST:PORT (port 0: any free one).") \
                from exc
        self.address = Address(address.host, self.server.port)
        self._builders = [FoxgloveScene(self), Ros2Motion(self)]
        self._thread = threading.Thread(target=self._serve, name="eflux-live", daemon=True)
        self._thread.start()
        _VIEWS.add(self)

    # ---- the observer: nothing but a queue put ---------------------------------------------

    @hookimpl
    def eflux_event(self, event: Event) -> None:
        try:
            self._queue.put_nowait(event)
        except queue.Full:
            if event.kind in DROPPABLE:
                self.dropped += 1
            else:
                self._queue.put(event)  # a planning event waits for room

    def close(self, timeout: float = 5.0) -> None:
        """Serve what is queued (at most `timeout` seconds), then stop the server."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout + LINGER)
        self.server.stop()
        _VIEWS.discard(self)
        if self.dropped:
            print(f"eflux: the live view dropped {self.dropped} robot state(s) it could not "
                  f"keep up with", file=sys.stderr)

    # ---- the serving thread ----------------------------------------------------------------

    def _serve(self) -> None:
        from eflux_recordings.writer import encode_event

        until = None  # after the run: LINGER seconds for the last subscriptions and sends
        while until is None or time.monotonic() < until:
            try:
                item = self._queue.get(timeout=None if until is None else
                                       max(until - time.monotonic(), 0.001))
            except queue.Empty:
                return
            if item is _STOP:
                if not any(c.has_sinks() for c in self._channels.values()):
                    return
                until = time.monotonic() + LINGER
                continue
            try:
                if isinstance(item, tuple):
                    item[0](*item[1:])
                    continue
                self.write_raw(item.channel, event_kind(item.kind), encode_event(item),
                               int(item.time * 1e9))
                for builder in self._builders:
                    builder.eflux_event(item)
                if self._time != self._broadcast:  # the time, once per step of the scene
                    self._broadcast = self._time
                    self.server.broadcast_time(self._time)
            except Exception as exc:  # a viewer's trouble must never end the run
                print(f"eflux: live view: {type(exc).__name__}: {exc}", file=sys.stderr)

    def write_raw(self, topic: str, schema: Any, data: bytes, log_time_ns: int,
                  sequence: int = 0) -> None:
        """The outlet of the builders: log `data` on the channel of `topic`."""
        channel = self._channels.get(topic)
        if channel is None:
            if not isinstance(schema, ChannelSchema):
                from eflux_recordings.writer import event_channel_schema

                schema = event_channel_schema(schema)
            self._schemas[topic] = schema
            channel = self._advertise(topic)
        count, kept = self._history.setdefault(topic, (0, deque(maxlen=HISTORY)))
        kept.append((count, data, log_time_ns))
        self._history[topic] = (count + 1, kept)
        for client in self._live.get(topic, ()):
            channel.log(data, log_time=log_time_ns, sink_id=client)
            self._next[(client, topic)] = count + 1
        self._time = max(self._time, log_time_ns)

    def _advertise(self, topic: str):
        import foxglove

        schema = self._schemas[topic]
        channel = self._channels[topic] = foxglove.Channel(
            topic, schema=foxglove.Schema(name=schema.name, encoding=schema.encoding,
                                          data=schema.data),
            message_encoding=schema.message_encoding, context=self.context,
            metadata=schema.metadata or None)
        self._topics[channel.id()] = topic
        return channel

    # ---- the SDK's callbacks (its threads) and what they ask the serving thread ------------

    def subscribed(self, client_id: int, channel_id: int) -> None:
        """A client subscribed (the SDK's thread): the serving thread takes it from here."""
        self._ask(self._join, client_id, channel_id)

    def unsubscribed(self, client_id: int, channel_id: int) -> None:
        self._ask(self._leave, client_id, channel_id)

    def refused(self, channel_id: int) -> None:
        """The SDK refused a subscription to a channel it had just advertised (it
        advertises a new channel a moment before it knows it for every client): advertise
        the topic again under a new id, so the client subscribes again."""
        self._ask(self._readvertise, channel_id)

    def _ask(self, *item) -> None:
        try:
            self._queue.put(item, timeout=1.0)
        except queue.Full:
            log.debug("live view: no room in the queue for %s", item[0].__name__)

    def _current(self, channel_id: int) -> str | None:
        """The topic of a channel that is still advertised under this id."""
        topic = self._topics.get(channel_id)
        if topic is None or self._channels[topic].id() != channel_id:
            return None
        return topic

    def _join(self, client_id: int, channel_id: int) -> None:
        """Send the client what the topic carried that it has not had, then its news."""
        topic = self._current(channel_id)
        if topic is None:
            return
        channel = self._channels[topic]
        start = self._next.get((client_id, topic), 0)
        count, kept = self._history.get(topic, (0, ()))
        for index, data, log_time in kept:
            if index >= start:
                channel.log(data, log_time=log_time, sink_id=client_id)
        self._next[(client_id, topic)] = count
        self._live.setdefault(topic, set()).add(client_id)

    def _leave(self, client_id: int, channel_id: int) -> None:
        topic = self._current(channel_id)
        if topic is not None:
            self._live.get(topic, set()).discard(client_id)

    def _readvertise(self, channel_id: int) -> None:
        topic = self._current(channel_id)
        if topic is None:
            return  # advertised again already
        self._live.pop(topic, None)  # they subscribe to the new channel and rejoin
        self._channels[topic].close()
        self._advertise(topic)


def quiet_sdk_logging() -> None:
    """The SDK logs through Python's logging (`foxglove.*`): to eflux.live at debug level,
    not to the terminal, where a refused client would print a line per attempt. A
    subscription it refuses to a channel it has just advertised is handed to the views,
    which advertise that channel again."""
    sdk = logging.getLogger("foxglove")
    if getattr(sdk, "_eflux_routed", False):
        return
    sdk.propagate = False
    sdk.setLevel(logging.DEBUG)

    class Routed(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            text = record.getMessage()
            log.debug("foxglove-sdk %s: %s", record.levelname.lower(), text)
            found = REFUSED.search(text)
            if found:
                for view in list(_VIEWS):
                    view.refused(int(found.group(1)))

    sdk.addHandler(Routed())
    sdk._eflux_routed = True  # type: ignore[attr-defined]


REFUSED = re.compile(r"subscribe to unknown channel:\s*(\d+)")
_VIEWS: weakref.WeakSet = weakref.WeakSet()


def _listener(view: LiveView):
    """The server's callbacks (called on the SDK's threads; the others do nothing)."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:
            view.subscribed(client.id, channel.id)

        def on_unsubscribe(self, client, channel) -> None:
            view.unsubscribed(client.id, channel.id)

    return Listener()
