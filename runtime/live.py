"""The live view: a run served to the Foxglove app over its WebSocket protocol while it runs.

`LiveView` is an observer that never slows the run: its `eflux_event` only puts the event
on a bounded queue. A thread of its own turns the events into the recording's channels,
with the recording's own builders (the Foxglove scene, the ROS 2 motion, the JSON events),
and logs the bytes to a foxglove-sdk WebSocket server (`foxglove.start_server`) on a
context of its own. So the live view carries the same topics, schemas and messages as the
file. A client that subscribes late gets the latest message of the channel again (the
static layers: map, path, regions, plan), and the server tells clients the run's time
(`Capability.Time`) as the scene advances.

A subscriber can still miss that copy (seen on a loaded machine: the map logged three
times after a client's subscription was registered, none of them received), so the static
layers are also logged again every STATIC_REFRESH seconds while a client subscribes to
them. A copy repeats a message already sent (same bytes, same log time), which a viewer
takes as the same one.

When the queue is full (a thread starved of CPU) the oldest robot states are what is
dropped; planning events never are.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from typing import Any

from attrs import frozen

from eflux_core import __version__
from eflux_core.kernel.errors import InputError
from eflux_core.kernel.events import Event, event_kind
from eflux_core.kernel.hookspec import hookimpl
from eflux_recordings.channels import ChannelSchema
from eflux_recordings.foxglove import STATIC_TOPICS

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
QUEUE_SIZE = 20_000
DROPPABLE = frozenset({"team_state", "team_command", "robot_state", "robot_command"})
STATIC_REFRESH = 1.0  # s (wall clock) between copies of the static layers
_RESEND, _STOP = object(), object()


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

        self.context = foxglove.Context()
        self._queue: queue.Queue = queue.Queue(QUEUE_SIZE)
        self._channels: dict[str, Any] = {}
        self._latest: dict[int, tuple[bytes, int]] = {}   # channel id -> latest message
        self._time = 0
        self._broadcast = -1
        self._refresh = time.monotonic() + STATIC_REFRESH
        self.dropped = 0
        self._closed = False
        try:
            self.server = foxglove.start_server(
                name=name, host=address.host, port=address.port, context=self.context,
                capabilities=[Capability.Time], server_listener=_listener(self._queue))
        except Exception as exc:  # the SDK raises RuntimeError with the OS's reason
            raise InputError(f"cannot serve the live view on {address.url}: {exc}. Choose "
                             f"another address with --live HOST:PORT (port 0: any free one).") \
                from exc
        self.address = Address(address.host, self.server.port)
        self._builders = [FoxgloveScene(self), Ros2Motion(self)]
        self._thread = threading.Thread(target=self._serve, name="eflux-live", daemon=True)
        self._thread.start()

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
        self._thread.join(timeout)
        self.server.stop()
        if self.dropped:
            print(f"eflux: the live view dropped {self.dropped} robot state(s) it could not "
                  f"keep up with", file=sys.stderr)

    # ---- the serving thread ----------------------------------------------------------------

    def _serve(self) -> None:
        from eflux_recordings.writer import encode_event

        while True:
            try:
                item = self._queue.get(timeout=max(self._refresh - time.monotonic(), 0.0))
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            try:
                if time.monotonic() >= self._refresh:
                    self._refresh = time.monotonic() + STATIC_REFRESH
                    self._refresh_static()
                if item is None:
                    continue
                if isinstance(item, tuple) and item[0] is _RESEND:
                    self._resend(item[1])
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

    def _refresh_static(self) -> None:
        for topic in STATIC_TOPICS:
            channel = self._channels.get(topic)
            if channel is not None and channel.has_sinks():
                self._resend(channel.id())

    def write_raw(self, topic: str, schema: Any, data: bytes, log_time_ns: int,
                  sequence: int = 0) -> None:
        """The outlet of the builders: log `data` on the channel of `topic`."""
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = self._channel(topic, schema)
        channel.log(data, log_time=log_time_ns)
        self._latest[channel.id()] = (data, log_time_ns)
        self._time = max(self._time, log_time_ns)

    def _channel(self, topic: str, schema: Any):
        import foxglove

        from eflux_recordings.writer import event_channel_schema

        if not isinstance(schema, ChannelSchema):
            schema = event_channel_schema(schema)
        return foxglove.Channel(
            topic, schema=foxglove.Schema(name=schema.name, encoding=schema.encoding,
                                          data=schema.data),
            message_encoding=schema.message_encoding, context=self.context,
            metadata=schema.metadata or None)

    def _resend(self, channel_id: int) -> None:
        latest = self._latest.get(channel_id)
        channel = next((c for c in self._channels.values() if c.id() == channel_id), None)
        if latest is not None and channel is not None:
            channel.log(latest[0], log_time=latest[1])


def _listener(work: queue.Queue):
    """The server's callbacks (called on the SDK's threads; the others do nothing): a
    subscription asks the serving thread to send the channel's latest message again."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:
            try:
                work.put_nowait((_RESEND, channel.id))
            except queue.Full:
                pass

    return Listener()
