// Decode every message of an MCAP file with Foxglove's own parsers, as Foxglove does:
// @mcap/core reads the file (chunks decompressed by @mcap/support's handlers), @foxglove/rosmsg
// parses each ros2msg schema ({ros2: true}), @foxglove/rosmsg2-serialization decodes the CDR.
//
//   node decode_bag.js FILE.mcap   ->   JSON on stdout: per topic the schema, decoded count,
//                                      errors (and the first message), the first decoded message
'use strict';

const fs = require('node:fs/promises');
const { McapIndexedReader } = require('@mcap/core');
const { loadDecompressHandlers } = require('@mcap/support');
const { parse } = require('@foxglove/rosmsg');
const { MessageReader } = require('@foxglove/rosmsg2-serialization');

function plain(value) {
  // JSON for typed arrays and bigints, so the first message can be compared in Python.
  return JSON.parse(JSON.stringify(value, (_key, v) => {
    if (typeof v === 'bigint') return Number(v);
    if (ArrayBuffer.isView(v)) return Array.from(v);
    return v;
  }));
}

async function main(path) {
  const handle = await fs.open(path, 'r');
  const readable = {
    size: async () => BigInt((await handle.stat()).size),
    read: async (offset, size) => {
      const buf = Buffer.alloc(Number(size));
      await handle.read(buf, 0, Number(size), Number(offset));
      return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
    },
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
  const topics = {};
  const readers = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    const entry = { schema: schema ? schema.name : null, encoding: channel.messageEncoding, count: 0, errors: 0,
                    first_error: null, first: null };
    topics[channel.topic] = entry;
    try {
      if (!schema || schema.encoding !== 'ros2msg' || channel.messageEncoding !== 'cdr') {
        throw new Error(`not ros2msg/cdr: ${schema ? schema.encoding : 'no schema'}/${channel.messageEncoding}`);
      }
      readers.set(id, new MessageReader(parse(new TextDecoder().decode(schema.data), { ros2: true })));
    } catch (err) {
      entry.first_error = `schema: ${err.message}`;
    }
  }
  for await (const message of reader.readMessages()) {
    const entry = topics[reader.channelsById.get(message.channelId).topic];
    const msgReader = readers.get(message.channelId);
    try {
      if (!msgReader) throw new Error(entry.first_error);
      const decoded = msgReader.readMessage(message.data);
      if (entry.count === 0) entry.first = plain(decoded);
      entry.count += 1;
    } catch (err) {
      entry.errors += 1;
      if (!entry.first_error) entry.first_error = err.message;
    }
  }
  await handle.close();
  const metadata = [];
  for (const index of reader.metadataIndexes) metadata.push(index.name);
  process.stdout.write(JSON.stringify({ profile: reader.header.profile, library: reader.header.library, metadata,
                                        topics }) + '\n');
}

main(process.argv[2]).catch((err) => {
  process.stderr.write(`decode_bag.js: ${err.stack || err}\n`);
  process.exit(1);
});
