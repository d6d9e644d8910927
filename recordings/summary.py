"""The summary section of a finished recording, laid out so that rosbags reads it.

A recording mixes JSON (events), protobuf (the Foxglove scene) and CDR (the ROS 2 motion)
channels. Indexed readers (the Foxglove app's @mcap/core, the `mcap` Python reader, the C++
reader of rosbag2) read the whole summary section into maps before they look anything up,
so the order of its records does not matter to them. rosbags (0.11) reads it record by
record, fails on a schema that is not ROS's (`jsonschema`: unknown encoding; protobuf:
binary data), and stops at the first Summary Offset record. So, once the writer has
finished, the summary section is rewritten as

    ROS 2 schemas | ROS 2 channels | statistics, indexes |
    a Summary Offset record (of the next group) | the other schemas | the other channels

followed by the usual Summary Offset section, one record per group. rosbags then sees a
ROS 2 bag (only the ROS 2 channels), and every other reader sees what it saw before. The
data section is not touched.
"""

from __future__ import annotations

import struct
import zlib
from io import BytesIO
from typing import IO

ROS_SCHEMA_ENCODINGS = ("ros2msg", "ros2idl")
_FOOTER_AND_MAGIC = 1 + 8 + 8 + 8 + 4 + 8


def put_ros_schemas_first(handle: IO[bytes]) -> None:
    """Rewrite the summary section of the finished MCAP file open in `handle` (r+b)."""
    from mcap.data_stream import RecordBuilder
    from mcap.opcode import Opcode
    from mcap.records import Channel, Footer, Schema, SummaryOffset
    from mcap.stream_reader import StreamReader
    from mcap.writer import MCAP0_MAGIC

    handle.seek(-_FOOTER_AND_MAGIC, 2)
    _, _, summary_start, _, _ = struct.unpack("<BQQQI", handle.read(_FOOTER_AND_MAGIC - 8))
    if summary_start == 0:
        return
    handle.seek(summary_start)
    tail = handle.read()  # summary, summary offsets, footer, magic
    records = [r for r in StreamReader(BytesIO(tail), skip_magic=True).records
               if not isinstance(r, SummaryOffset | Footer)]
    schemas = [r for r in records if isinstance(r, Schema)]
    ros = {r.id for r in schemas if r.encoding in ROS_SCHEMA_ENCODINGS}
    channels = [r for r in records if isinstance(r, Channel)]
    ros_channels = [r for r in channels if r.schema_id in ros]
    rest = [r for r in records if not isinstance(r, Schema | Channel)]
    front = [(Opcode.SCHEMA, [r for r in schemas if r.id in ros]), (Opcode.CHANNEL, ros_channels)]
    front += [(_opcode(r), [r]) for r in rest]
    hidden = [(Opcode.SCHEMA, [r for r in schemas if r.id not in ros]),
              (Opcode.CHANNEL, [r for r in channels if r.schema_id not in ros])]

    builder = RecordBuilder()
    offsets: list = []
    _write_groups(builder, front, summary_start, offsets)
    if any(group for _, group in hidden):  # behind a Summary Offset, where rosbags stops
        opcode, first = next((opcode, group) for opcode, group in hidden if group)
        stopper = SummaryOffset(group_opcode=opcode, group_start=0, group_length=len(_built(first)))
        stopper.group_start = summary_start + builder.count + len(_built([stopper]))
        stopper.write(builder)
        _write_groups(builder, hidden, summary_start, offsets)
    offset_start = summary_start + builder.count
    for offset in offsets:
        offset.write(builder)
    summary = builder.end()
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offset_start),
                     zlib.crc32(summary))
    Footer(summary_start=summary_start, summary_offset_start=offset_start,
           summary_crc=crc).write(builder)
    handle.seek(summary_start)
    handle.write(summary + builder.end() + MCAP0_MAGIC)
    handle.truncate()


def _write_groups(builder, groups, summary_start: int, offsets: list) -> None:
    """Write each group's records, and its Summary Offset (adjacent groups of one opcode
    are one group) to `offsets`."""
    from mcap.records import SummaryOffset

    for opcode, group in groups:
        if not group:
            continue
        start = builder.count
        for record in group:
            record.write(builder)
        if offsets and offsets[-1].group_opcode == opcode and \
                offsets[-1].group_start + offsets[-1].group_length == summary_start + start:
            offsets[-1].group_length += builder.count - start
        else:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=builder.count - start))


def _built(records) -> bytes:
    from mcap.data_stream import RecordBuilder

    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


def _opcode(record) -> int:
    from mcap.opcode import Opcode

    return int(getattr(Opcode, _OPCODES[type(record).__name__]))


_OPCODES = {"Statistics": "STATISTICS", "ChunkIndex": "CHUNK_INDEX",
            "AttachmentIndex": "ATTACHMENT_INDEX", "MetadataIndex": "METADATA_INDEX"}
