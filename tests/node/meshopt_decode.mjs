// Decode EXT_meshopt_compression data with three.js's MeshoptDecoder (the decoder a web page uses).
// Usage: node tests/node/meshopt_decode.mjs <node_modules dir> <jobs.json>
// jobs.json: [{"data": <base64 compressed>, "count": n, "size": byteStride, "mode": "ATTRIBUTES", "filter": "NONE"}, ...]
// Prints one JSON array: [{"data": <base64 decoded>} or {"error": message}, ...] in job order.
import fs from 'node:fs';
import { meshoptDecoder } from './three_scene.mjs';

const [nodeModules, jobsFile] = process.argv.slice(2);
if (!nodeModules || !jobsFile) {
  console.error('usage: meshopt_decode.mjs <node_modules dir> <jobs.json>');
  process.exit(2);
}
const MeshoptDecoder = await meshoptDecoder(nodeModules);
const out = [];
for (const job of JSON.parse(fs.readFileSync(jobsFile, 'utf8'))) {
  const source = new Uint8Array(Buffer.from(job.data, 'base64'));
  const target = new Uint8Array(job.count * job.size);
  try {
    MeshoptDecoder.decodeGltfBuffer(target, job.count, job.size, source, job.mode, job.filter);
    out.push({ data: Buffer.from(target).toString('base64') });
  } catch (e) {
    out.push({ error: String(e.message || e) });
  }
}
console.log(JSON.stringify(out));
