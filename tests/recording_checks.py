"""Reading a recording's channels the way outside tools do, by their encodings: JSON
against the JSON Schema in the channel (jsonschema), protobuf with the descriptor in the
channel (google.protobuf), CDR with rosbags. None of eflux's own reading code is used."""

from __future__ import annotations

import json
from collections import defaultdict

from mcap.reader import make_reader


def protobuf_class(schema):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def json_validator(schema):
    from jsonschema import Draft202012Validator
    from referencing import Registry, Resource

    contents = json.loads(schema.data)
    registry = Registry().with_resource(contents.get("$id", "urn:x"),
                                        Resource.from_contents(contents))
    return Draft202012Validator(contents, registry=registry)


def decode_all(path) -> tuple[dict[str, list], list[str]]:
    """topic -> its decoded messages (log time, message), and every problem found."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    decoders, out, problems = {}, defaultdict(list), []
    with open(path, "rb") as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            key = (channel.id, channel.message_encoding)
            if key not in decoders:
                decoders[key] = _decoder(schema, channel, store, problems)
            try:
                out[channel.topic].append((message.log_time, decoders[key](message.data)))
            except Exception as exc:  # noqa: BLE001 - a problem to report, not to raise
                problems.append(f"{channel.topic}: {exc}")
    return dict(out), problems


def _decoder(schema, channel, store, problems):
    encoding = channel.message_encoding
    if encoding == "json":
        if schema is None or schema.encoding != "jsonschema":
            problems.append(f"{channel.topic}: JSON without a JSON Schema")
        validator = json_validator(schema)

        def check(data):
            message = json.loads(data)
            errors = list(validator.iter_errors(message))
            if errors:
                raise ValueError(errors[0].message)
            return message
        return check
    if encoding == "protobuf":
        if schema.encoding != "protobuf":
            problems.append(f"{channel.topic}: protobuf with a {schema.encoding} schema")
        return protobuf_class(schema).FromString
    if encoding == "cdr":
        if schema.encoding != "ros2msg":
            problems.append(f"{channel.topic}: CDR with a {schema.encoding} schema")
        return lambda data: store.deserialize_cdr(data, schema.name)
    problems.append(f"{channel.topic}: unknown encoding {encoding}")
    return lambda data: data
