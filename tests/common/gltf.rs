//! The Khronos glTF validator (npm `gltf-validator`, installed by `.ci/run` into `.ci/tools`):
//! every `.glb` the tool writes must pass it.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The validator's node module, if installed and `node` runs (`AVATAR_GLTF_VALIDATOR` names
/// another module path).
fn validator() -> Option<PathBuf> {
    let path = match std::env::var_os("AVATAR_GLTF_VALIDATOR") {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/tools/node_modules/gltf-validator"),
    };
    // `require` resolves a relative name as a package, not a path.
    let path = std::path::absolute(&path).ok()?;
    let node_runs = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    (path.exists() && node_runs).then_some(path)
}

const VALIDATE_JS: &str = r#"
const validator = require(process.argv[1]);
const fs = require('fs');
validator
  .validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])),
                 { writeTimestamp: false, maxIssues: 0 })
  .then((report) => console.log(JSON.stringify(report)))
  .catch((error) => { console.error('validation failed: ' + error); process.exit(2); });
"#;

/// The validator's report on `file`; `None` (with a message) where it is not installed, which
/// fails on CI.
pub fn validate(file: &Path) -> Option<Value> {
    let Some(validator) = validator() else {
        if std::env::var_os("CI").is_some() {
            panic!(
                "the Khronos glTF validator is required on CI: run `npm install --prefix .ci/tools \
                 gltf-validator` (or set AVATAR_GLTF_VALIDATOR to its module path)"
            );
        }
        println!(
            "skipping the Khronos validator: not installed (npm install --prefix .ci/tools gltf-validator)"
        );
        return None;
    };
    let out = Command::new("node")
        .arg("-e")
        .arg(VALIDATE_JS)
        .arg(&validator)
        .arg(file)
        .output()
        .expect("run node");
    assert!(
        out.status.success(),
        "validator on {}: {}",
        file.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    Some(serde_json::from_slice(&out.stdout).expect("validator report is JSON"))
}
