#!/usr/bin/env node
// A second, independent reader of the bench run logs: @mcap/core, the TypeScript MCAP
// library that Foxglove itself is built on. tests/test_runlog.py runs it on a log written
// by hil/runlog.py and compares what it prints with what the Python readers see.
//
//   node tools/mcap-js/count.js LOG.mcap
//
// Prints one JSON object:
//   indexed: through the summary (McapIndexedReader), or {error} when the file has none
//   stream:  a linear read (McapStreamReader); done=false when the file ends early
// each with, per topic: schema name and encodings, message count, messages whose JSON
// did not parse, first/last log time [ns, as a string].
"use strict";

const fs = require("node:fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const fzstd = require("fzstd");

const decompressHandlers = {
  zstd: (data, size) => fzstd.decompress(data, new Uint8Array(Number(size))),
};
const utf8 = new TextDecoder("utf-8", { fatal: true });

function tally(topics, channel, schema, message) {
  let t = topics[channel.topic];
  if (t === undefined) {
    t = topics[channel.topic] = {
      schema: schema ? schema.name : "",
      schema_encoding: schema ? schema.encoding : "",
      message_encoding: channel.messageEncoding,
      count: 0,
      bad_json: 0,
      first_log_time: null,
      last_log_time: null,
    };
  }
  t.count += 1;
  try {
    JSON.parse(utf8.decode(message.data));
  } catch {
    t.bad_json += 1;
  }
  const lt = message.logTime.toString();
  if (t.first_log_time === null) t.first_log_time = lt;
  t.last_log_time = lt;
}

async function readIndexed(path) {
  const fd = fs.openSync(path, "r");
  const readable = {
    size: async () => BigInt(fs.fstatSync(fd).size),
    read: async (offset, size) => {
      const buf = Buffer.alloc(Number(size));
      fs.readSync(fd, buf, 0, buf.length, Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
  try {
    const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
    const topics = {};
    for await (const message of reader.readMessages()) {
      const channel = reader.channelsById.get(message.channelId);
      tally(topics, channel, reader.schemasById.get(channel.schemaId), message);
    }
    const metadata = [];
    for await (const m of reader.readMetadata()) metadata.push(m.name);
    const attachments = [];
    for await (const a of reader.readAttachments()) attachments.push(a.name);
    return {
      profile: reader.header.profile,
      message_count: reader.statistics ? Number(reader.statistics.messageCount) : null,
      topics,
      metadata,
      attachments,
    };
  } catch (err) {
    return { error: String(err && err.message ? err.message : err) };
  } finally {
    fs.closeSync(fd);
  }
}

function readStream(path) {
  const reader = new McapStreamReader({ decompressHandlers });
  const schemas = new Map();
  const channels = new Map();
  const topics = {};
  const metadata = [];
  const attachments = [];
  let error = null;
  try {
    reader.append(new Uint8Array(fs.readFileSync(path)));
    for (let record; (record = reader.nextRecord()); ) {
      if (record.type === "Schema") schemas.set(record.id, record);
      else if (record.type === "Channel") channels.set(record.id, record);
      else if (record.type === "Metadata") metadata.push(record.name);
      else if (record.type === "Attachment") attachments.push(record.name);
      else if (record.type === "Message") {
        const channel = channels.get(record.channelId);
        tally(topics, channel, schemas.get(channel.schemaId), record);
      }
    }
  } catch (err) {
    error = String(err && err.message ? err.message : err);
  }
  return { done: reader.done(), error, topics, metadata, attachments };
}

async function main() {
  const path = process.argv[2];
  if (!path) {
    process.stderr.write("usage: node count.js LOG.mcap\n");
    process.exit(2);
  }
  const out = { indexed: await readIndexed(path), stream: readStream(path) };
  process.stdout.write(JSON.stringify(out) + "\n");
}

main().catch((err) => {
  process.stderr.write(String(err && err.stack ? err.stack : err) + "\n");
  process.exit(1);
});
