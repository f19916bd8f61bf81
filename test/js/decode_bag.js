// Decode every message of an MCAP file with Foxglove's own parsers (see bag_reader.js).
//
//   node decode_bag.js FILE.mcap   ->   JSON on stdout: per topic the schema, decoded count,
//                                      errors (and the first message), the first decoded message
'use strict';

const { openBag, plain } = require('./bag_reader');

async function main(path) {
  const { reader, decoders, close } = await openBag(path);
  const topics = {};
  for (const [id, channel] of reader.channelsById) {
    const schema = reader.schemasById.get(channel.schemaId);
    const failed = decoders.get(id) instanceof Error ? `schema: ${decoders.get(id).message}` : null;
    topics[channel.topic] = { schema: schema ? schema.name : null, encoding: channel.messageEncoding, count: 0,
                              errors: 0, first_error: failed, first: null };
  }
  for await (const message of reader.readMessages()) {
    const entry = topics[reader.channelsById.get(message.channelId).topic];
    const decoder = decoders.get(message.channelId);
    try {
      if (decoder instanceof Error) throw decoder;
      const decoded = decoder.readMessage(message.data);
      if (entry.count === 0) entry.first = plain(decoded);
      entry.count += 1;
    } catch (err) {
      entry.errors += 1;
      if (!entry.first_error) entry.first_error = err.message;
    }
  }
  await close();
  const metadata = reader.metadataIndexes.map((index) => index.name);
  process.stdout.write(JSON.stringify({ profile: reader.header.profile, library: reader.header.library, metadata,
                                        topics }) + '\n');
}

main(process.argv[2]).catch((err) => {
  process.stderr.write(`decode_bag.js: ${err.stack || err}\n`);
  process.exit(1);
});
