// Validate a glTF 2.0 asset (.glb or .gltf) with the Khronos glTF-Validator; print the report JSON.
//
// Usage: node tools/validate-gltf.mjs FILE
// Exit status: 0 when the report has no errors, 1 when it has errors, 2 when FILE can't be read.
// External resources of a .gltf (buffers, images) are read relative to FILE.

import { readFile } from "node:fs/promises";
import path from "node:path";
import validator from "gltf-validator";

const file = process.argv[2];
if (!file) {
  console.error("usage: node tools/validate-gltf.mjs FILE.glb|FILE.gltf");
  process.exit(2);
}

let data;
try {
  data = new Uint8Array(await readFile(file));
} catch (e) {
  console.error(`${file}: ${e.message}`);
  process.exit(2);
}

const report = await validator.validateBytes(data, {
  uri: path.basename(file),
  maxIssues: 100,
  externalResourceFunction: async (uri) =>
    new Uint8Array(await readFile(path.resolve(path.dirname(file), decodeURIComponent(uri)))),
});
console.log(JSON.stringify(report, null, 2));
process.exit(report.issues.numErrors > 0 ? 1 : 0);
