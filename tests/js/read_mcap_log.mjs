// Reads an episode's log.mcap with the stock TypeScript MCAP reader (@mcap/core), as Foxglove
// does, record by record with CRC checks. Usage: node read_mcap_log.mjs LOG
// Prints one JSON line: whether the reader reached the end of the file, whether it saw a footer,
// and the messages per topic. Exits non-zero if the reader throws (a cut or damaged file).
import { McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { readFileSync } from "node:fs";

const decompressHandlers = await loadDecompressHandlers();
const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
reader.append(readFileSync(process.argv[2]));
const channels = new Map();
const topics = {};
let footer = false;
for (let record; (record = reader.nextRecord()); ) {
  if (record.type === "Channel") channels.set(record.id, record.topic);
  if (record.type === "Message") {
    const topic = channels.get(record.channelId);
    topics[topic] = (topics[topic] ?? 0) + 1;
  }
  if (record.type === "Footer") footer = true;
}
console.log(JSON.stringify({ done: reader.done(), footer, topics }));
process.exit(reader.done() ? 0 : 1);
