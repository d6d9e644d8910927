"""What a channel of a recording (or of the live view) carries, and where it goes.

A `ChannelSchema` names a channel's schema and both encodings: JSON events with their JSON
Schema, Foxglove scenes in the SDK's protobuf, ROS 2 messages in CDR with their `ros2msg`
definition. An *outlet* takes encoded messages on topics: the MCAP recorder
(`McapRecorder.write_raw`) is one, the live view another, so the observers that build
messages (the Foxglove scene, the ROS 2 motion) write the same bytes to either.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, Protocol

from attrs import field, frozen


def _metadata(value: Mapping[str, str] | None) -> tuple[tuple[str, str], ...]:
    return tuple(sorted((str(k), str(v)) for k, v in (value or {}).items()))


@frozen
class ChannelSchema:
    """A channel's schema (name, encoding, definition) and its messages' encoding."""

    name: str
    encoding: str  # jsonschema, protobuf, ros2msg
    data: bytes
    message_encoding: str  # json, protobuf, cdr
    channel_metadata: tuple[tuple[str, str], ...] = field(default=(), converter=_metadata)

    @classmethod
    def json(cls, name: str, schema: Mapping[str, Any]) -> ChannelSchema:
        return cls(name, "jsonschema", json.dumps(schema).encode(), "json")

    @classmethod
    def of_foxglove(cls, message_type: Any) -> ChannelSchema:
        """The schema of a foxglove-sdk message class (`foxglove.messages.SceneUpdate`)."""
        schema = message_type.get_schema()
        return cls(schema.name, schema.encoding, bytes(schema.data), schema.encoding)

    @property
    def metadata(self) -> dict[str, str]:
        return dict(self.channel_metadata)


class Outlet(Protocol):
    """Where encoded messages go: `topic`, its schema, the bytes, the log time (ns)."""

    def write_raw(self, topic: str, schema: Any, data: bytes, log_time_ns: int,
                  sequence: int = 0) -> None: ...
