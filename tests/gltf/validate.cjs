// Validates glTF/GLB files with the Khronos glTF-Validator. Prints one JSON line per file and exits
// non-zero when any file has errors. Usage: node validate.cjs FILE.glb [FILE.glb ...]
'use strict';
const fs = require('fs');
const path = require('path');
const validator = require('gltf-validator');

async function main() {
  const files = process.argv.slice(2);
  if (files.length === 0) {
    console.error('usage: node validate.cjs FILE.glb [...]');
    process.exit(2);
  }
  let failed = 0;
  for (const file of files) {
    const bytes = new Uint8Array(fs.readFileSync(file));
    const report = await validator.validateBytes(bytes, {
      uri: path.basename(file),
      maxIssues: 100,
    });
    const issues = report.issues;
    const errors = issues.messages.filter((m) => m.severity === 0);
    console.log(JSON.stringify({
      file,
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      infos: issues.numInfos,
      first_errors: errors.slice(0, 10),
      first_warnings: issues.messages.filter((m) => m.severity === 1).slice(0, 5),
    }));
    if (issues.numErrors > 0) failed += 1;
  }
  process.exit(failed > 0 ? 1 : 0);
}

main().catch((e) => {
  console.error(`validator crashed: ${e && e.stack ? e.stack : e}`);
  process.exit(3);
});
