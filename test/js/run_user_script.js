// Run the user scripts of a Foxglove layout on a bag, as Foxglove's player feeds them: every message of
// the script's inputs in log-time order, decoded by Foxglove's parsers; the TypeScript is compiled with tsc.
//
//   node run_user_script.js LAYOUT.json FILE.mcap   ->   JSON on stdout, per script: its output topic and,
//   per output, the header stamps of the state (the event) and of the latest reference, and the output
'use strict';

const fs = require('node:fs');
const ts = require('typescript');
const { openBag, plain } = require('./bag_reader');

function compile(source) {
  const js = ts.transpileModule(source, {
    compilerOptions: { module: ts.ModuleKind.CommonJS, target: ts.ScriptTarget.ES2020, strict: true },
    reportDiagnostics: true,
  });
  if (js.diagnostics && js.diagnostics.length) {
    throw new Error(js.diagnostics.map((d) => ts.flattenDiagnosticMessageText(d.messageText, '\n')).join('; '));
  }
  const module = { exports: {} };
  new Function('module', 'exports', 'require', js.outputText)(module, module.exports, () => ({}));
  return module.exports;
}

const stampNs = (m) => (m && m.header ? m.header.stamp.sec * 1e9 + m.header.stamp.nanosec : null);

async function main(layoutPath, bagPath) {
  const layout = JSON.parse(fs.readFileSync(layoutPath, 'utf8'));
  const { reader, decoders, close } = await openBag(bagPath);
  const result = {};
  for (const node of Object.values(layout.userNodes || {})) {
    const script = compile(node.sourceCode);
    const latest = {};
    const outputs = [];
    for await (const message of reader.readMessages({ topics: script.inputs })) {
      const topic = reader.channelsById.get(message.channelId).topic;
      const decoded = decoders.get(message.channelId).readMessage(message.data);
      latest[topic] = decoded;
      const out = script.default({ topic, receiveTime: message.logTime, message: decoded });
      if (out !== undefined) {
        const inputs = Object.fromEntries(script.inputs.map((t) => [t, stampNs(latest[t])]));
        outputs.push({ event: topic, stamps: inputs, output: plain(out) });
      }
    }
    result[node.name] = { inputs: script.inputs, output: script.output, outputs };
  }
  await close();
  process.stdout.write(JSON.stringify(result) + '\n');
}

main(process.argv[2], process.argv[3]).catch((err) => {
  process.stderr.write(`run_user_script.js: ${err.stack || err}\n`);
  process.exit(1);
});
