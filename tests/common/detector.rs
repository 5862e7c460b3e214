//! The built-in detector's models for tests: installed once per test binary from the
//! mediapipe==0.10.14 wheel (`AVATAR_MEDIAPIPE_WHEEL`, or `.ci/tools/mediapipe/*.whl`, which
//! `.ci/run` downloads). Without the wheel the tests that need it skip, except on CI.

use avatar::detect::install::{self, Source};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

pub fn wheel() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("AVATAR_MEDIAPIPE_WHEEL") {
        return Some(PathBuf::from(p));
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/tools/mediapipe");
    let found = std::fs::read_dir(&dir).ok().and_then(|entries| {
        entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| p.extension().is_some_and(|x| x == "whl"))
    });
    if found.is_none() && std::env::var_os("CI").is_some() {
        panic!(
            "the detector tests are required on CI: pip download --no-deps --only-binary=:all: \
             --platform manylinux2014_x86_64 --python-version 3.11 mediapipe==0.10.14 -d \
             .ci/tools/mediapipe (or set AVATAR_MEDIAPIPE_WHEEL)"
        );
    }
    found
}

/// The models installed once from the wheel into a folder of this test run.
pub fn models() -> Option<&'static (tempfile::TempDir, PathBuf, install::Manifest)> {
    static M: OnceLock<Option<(tempfile::TempDir, PathBuf, install::Manifest)>> = OnceLock::new();
    M.get_or_init(|| {
        let wheel = wheel()?;
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("blazepose");
        let manifest = install::install(&Source::Path(wheel), &dir, &mut |_| {}).unwrap();
        Some((tmp, dir, manifest))
    })
    .as_ref()
}
