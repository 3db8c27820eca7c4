// Validates a .glb with the Khronos glTF validator and prints its issue counts and
// messages as one JSON object; exits 1 when there are errors.
const fs = require("fs");
const validator = require("gltf-validator");

const path = process.argv[2];
const bytes = new Uint8Array(fs.readFileSync(path));
validator
  .validateBytes(bytes, { maxIssues: 100 })
  .then((report) => {
    const issues = report.issues;
    console.log(JSON.stringify({
      errors: issues.numErrors,
      warnings: issues.numWarnings,
      infos: issues.numInfos,
      messages: issues.messages.map((m) => `${m.severity} ${m.code} ${m.pointer || ""}: ${m.message}`),
    }));
    process.exit(issues.numErrors > 0 ? 1 : 0);
  })
  .catch((error) => {
    console.error(`${path}: ${error}`);
    process.exit(2);
  });
