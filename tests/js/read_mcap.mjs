// Read an MCAP file with Foxglove's own TypeScript reader (@mcap/core), both ways:
// McapIndexedReader (seeking, via the summary) and McapStreamReader (record by record).
// Prints one JSON object: what each reader saw, for tests/test_mcap_ts.py to compare.
import { readFile, open } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import zstd from "@foxglove/wasm-zstd";

await zstd.isLoaded;
const decompressHandlers = {
  zstd: (buffer, decompressedSize) => zstd.decompress(buffer, Number(decompressedSize)),
};

const path = process.argv[2];
const fh = await open(path, "r");
const size = BigInt((await fh.stat()).size);
const readable = {
  size: async () => size,
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    await fh.read(buf, 0, Number(length), Number(offset));
    return buf;
  },
};

const out = { indexed: {}, stream: {} };
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
out.indexed.schemas = [...reader.schemasById.values()].map((s) => `${s.name}:${s.encoding}`).sort();
out.indexed.topics = {};
out.indexed.log_times = {};
for await (const m of reader.readMessages()) {
  const topic = reader.channelsById.get(m.channelId).topic;
  out.indexed.topics[topic] = (out.indexed.topics[topic] ?? 0) + 1;
  (out.indexed.log_times[topic] ??= []).push(m.logTime.toString());
}
out.indexed.metadata = {};
for await (const md of reader.readMetadata()) {
  out.indexed.metadata[md.name] = Object.fromEntries(md.metadata);
}
await fh.close();

const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(await readFile(path));
const channels = new Map();
out.stream.topics = {};
for (let rec; (rec = stream.nextRecord()); ) {
  if (rec.type === "Channel") channels.set(rec.id, rec.topic);
  if (rec.type === "Message") {
    const t = channels.get(rec.channelId);
    out.stream.topics[t] = (out.stream.topics[t] ?? 0) + 1;
  }
}
out.stream.done = stream.done();
console.log(JSON.stringify(out));
