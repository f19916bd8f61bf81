// An MCAP bag read and decoded as Foxglove does: @mcap/core reads the file (chunks decompressed by
// @mcap/support's handlers), @foxglove/rosmsg parses each ros2msg schema ({ros2: true}),
// @foxglove/rosmsg2-serialization decodes the CDR.
'use strict';

const fs = require('node:fs/promises');
const { McapIndexedReader } = require('@mcap/core');
const { loadDecompressHandlers } = require('@mcap/support');
const { parse } = require('@foxglove/rosmsg');
const { MessageReader } = require('@foxglove/rosmsg2-serialization');

// Open `path`; returns the reader, a MessageReader per channel id (or the schema error) and close().
async function openBag(path) {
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
  const decoders = new Map();
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    try {
      if (!schema || schema.encoding !== 'ros2msg' || channel.messageEncoding !== 'cdr') {
        throw new Error(`not ros2msg/cdr: ${schema ? schema.encoding : 'no schema'}/${channel.messageEncoding}`);
      }
      decoders.set(id, new MessageReader(parse(new TextDecoder().decode(schema.data), { ros2: true })));
    } catch (err) {
      decoders.set(id, err);
    }
  }
  return { reader, decoders, close: () => handle.close() };
}

// JSON for typed arrays and bigints.
function plain(value) {
  return JSON.parse(JSON.stringify(value, (_key, v) => {
    if (typeof v === 'bigint') return Number(v);
    if (ArrayBuffer.isView(v)) return Array.from(v);
    return v;
  }));
}

module.exports = { openBag, plain };
