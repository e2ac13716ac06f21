// Validate glTF files with the Khronos glTF-Validator; print one JSON report per file (one line each).
// Usage: node tests/node/validate.mjs <node_modules dir> file.glb [file.gltf ...]
// Exit status 0 when every file has 0 errors, 1 otherwise, 2 on usage errors.
import { createRequire } from 'node:module';
import fs from 'node:fs';
import path from 'node:path';

const [nodeModules, ...files] = process.argv.slice(2);
if (!nodeModules || files.length === 0) {
  console.error('usage: validate.mjs <node_modules dir> <file>...');
  process.exit(2);
}
const require = createRequire(path.join(path.resolve(nodeModules), 'index.js'));
const validator = require('gltf-validator');

async function check(file) {
  const dir = path.dirname(path.resolve(file));
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
    uri: path.basename(file),
    maxIssues: 0,
    writeTimestamp: false,
    externalResourceFunction: (uri) =>
      new Promise((resolve, reject) =>
        fs.readFile(path.resolve(dir, decodeURIComponent(uri)), (err, data) =>
          err ? reject(err.toString()) : resolve(new Uint8Array(data)))),
  });
  const issues = report.issues;
  console.log(JSON.stringify({
    file,
    validatorVersion: report.validatorVersion,
    numErrors: issues.numErrors,
    numWarnings: issues.numWarnings,
    numInfos: issues.numInfos,
    numHints: issues.numHints,
    messages: issues.messages.map((m) => ({ code: m.code, severity: m.severity, pointer: m.pointer || '', message: m.message })),
  }));
  return issues.numErrors;
}

let errors = 0;
for (const file of files) errors += await check(file);
process.exitCode = errors ? 1 : 0;  // not process.exit: a piped stdout drains first (QA Q4: cut at 64 KiB)
