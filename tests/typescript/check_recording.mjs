// Usage: node check_recording.mjs RUN.mcap  -> prints the profile, then {topic: messages decoded}; throws on any problem
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { FileHandleReadable } from "@mcap/nodejs";
import { open } from "fs/promises";
import protobuf from "protobufjs";
import descriptor from "protobufjs/ext/descriptor/index.js";
import { parse as parseRos } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import Ajv2020 from "ajv/dist/2020.js";

const handle = await open(process.argv[2], "r");
const reader = await McapIndexedReader.Initialize({ readable: new FileHandleReadable(handle), decompressHandlers: await loadDecompressHandlers() });
const decoders = new Map();
const ajv = new Ajv2020({ strict: false });
for (const channel of reader.channelsById.values()) {
  const schema = reader.schemasById.get(channel.schemaId);
  if (!schema) throw new Error(`no schema for ${channel.topic}`);
  const text = new TextDecoder().decode(schema.data);
  if (channel.messageEncoding === "json") {
    const validate = ajv.compile(JSON.parse(text));
    decoders.set(channel.id, (d) => { const m = JSON.parse(new TextDecoder().decode(d)); if (!validate(m)) throw new Error(channel.topic + JSON.stringify(validate.errors)); return m; });
  } else if (channel.messageEncoding === "protobuf") {
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    const type = root.lookupType(schema.name);
    decoders.set(channel.id, (d) => type.toObject(type.decode(d), { defaults: true }));
  } else if (channel.messageEncoding === "cdr") {
    const r = new MessageReader(parseRos(text, { ros2: true }));
    decoders.set(channel.id, (d) => r.readMessage(d));
  } else throw new Error("unknown encoding " + channel.messageEncoding);
}
const counts = {};
for await (const m of reader.readMessages()) {
  const ch = reader.channelsById.get(m.channelId);
  decoders.get(m.channelId)(m.data);
  counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
}
console.log(reader.header.profile);
console.log(JSON.stringify(Object.fromEntries(Object.entries(counts))));
await handle.close();
