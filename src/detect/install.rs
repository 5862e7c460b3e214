//! `avatar detector install`: BlazePose's models come from MediaPipe's PyPI wheel (Apache-2.0),
//! the last release that ships them as files. They are rewritten into what tract loads, checked
//! against the TFLite interpreter's outputs on a built-in input, and cached, so the tool itself
//! carries no model and needs no Python at run time.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::error::InputResult;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use super::blazepose::{DETECTOR_FILE, LANDMARK_FILE};
use super::network::Network;
use super::tflite_rewrite::{RewriteStats, rewrite_tflite};
use super::verify;

/// The wheel that ships the models, and pip's arguments that fetch it on any platform.
pub const WHEEL_REQUIREMENT: &str = "mediapipe==0.10.14";
const PIP_ARGS: [&str; 8] = [
    "download",
    "--no-deps",
    "--only-binary=:all:",
    "--platform",
    "manylinux2014_x86_64",
    "--python-version",
    "3.11",
    WHEEL_REQUIREMENT,
];
/// The models' paths inside the wheel.
pub const WHEEL_DETECTOR: &str = "mediapipe/modules/pose_detection/pose_detection.tflite";
pub const WHEEL_LANDMARK: &str = "mediapipe/modules/pose_landmark/pose_landmark_full.tflite";
/// Written last, so a folder with it holds a complete, checked install.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Where the models come from.
#[derive(Clone, Debug)]
pub enum Source {
    /// `pip download` of [`WHEEL_REQUIREMENT`] from PyPI.
    Pip,
    /// A wheel file, or a folder holding the wheel or the two `.tflite` files.
    Path(PathBuf),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModelReport {
    pub file: String,
    pub source_bytes: usize,
    pub rewritten_bytes: usize,
    pub ops_in: usize,
    pub ops_out: usize,
    pub densified: usize,
    pub dequantized: usize,
    pub depth_to_space: usize,
    /// The largest difference from the TFLite interpreter's outputs on the built-in input,
    /// relative to the output's largest magnitude.
    pub max_relative_error: f32,
}

/// What `manifest.json` records.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub source: String,
    pub wheel: String,
    pub models: Vec<ModelReport>,
}

/// The cache folder: `$XDG_CACHE_HOME/avatar/blazepose` (else `~/.cache/...`).
pub fn default_models_dir() -> Result<PathBuf> {
    let base = match std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()) {
        Some(dir) => PathBuf::from(dir),
        None => {
            let home = std::env::var_os("HOME").filter(|v| !v.is_empty()).context(
                "neither XDG_CACHE_HOME nor HOME is set: pass --models DIR to say where the detector's models go",
            )?;
            PathBuf::from(home).join(".cache")
        }
    };
    Ok(base.join("avatar").join("blazepose"))
}

/// The models folder to use: the one given, else the cache.
pub fn models_dir(given: Option<&Path>) -> Result<PathBuf> {
    match given {
        Some(dir) => Ok(dir.to_path_buf()),
        None => default_models_dir(),
    }
}

/// The manifest of a complete install in `dir`, or None.
pub fn installed(dir: &Path) -> Option<Manifest> {
    let text = std::fs::read_to_string(dir.join(MANIFEST_FILE)).ok()?;
    let manifest: Manifest = serde_json::from_str(&text).ok()?;
    [DETECTOR_FILE, LANDMARK_FILE]
        .iter()
        .all(|f| dir.join(f).is_file())
        .then_some(manifest)
}

/// The two models' bytes, each with where it came from (for errors).
type Models = [(Vec<u8>, String); 2];

fn read_wheel(path: &Path) -> Result<Models> {
    let file = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    let mut zip = zip::ZipArchive::new(file)
        .with_context(|| format!("{}: not a wheel (zip) file", path.display()))?;
    let mut take = |name: &str| -> Result<Vec<u8>> {
        let mut entry = zip.by_name(name).with_context(|| {
            format!("{}: has no {name}; the models ship in {WHEEL_REQUIREMENT} (later releases have none)", path.display())
        })?;
        let mut bytes = Vec::with_capacity(entry.size() as usize);
        entry
            .read_to_end(&mut bytes)
            .with_context(|| format!("{}: reading {name}", path.display()))?;
        Ok(bytes)
    };
    let label = |name: &str| format!("{} ({name})", path.display());
    Ok([
        (take(WHEEL_DETECTOR)?, label(WHEEL_DETECTOR)),
        (take(WHEEL_LANDMARK)?, label(WHEEL_LANDMARK)),
    ])
}

fn find_wheel(dir: &Path) -> Result<Option<PathBuf>> {
    let mut wheels: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("mediapipe-") && n.ends_with(".whl"))
        })
        .collect();
    wheels.sort();
    Ok(wheels.pop())
}

fn read_source(path: &Path) -> Result<Models> {
    if path.is_file() {
        return read_wheel(path);
    }
    if !path.is_dir() {
        bail!("{}: no such wheel file or folder", path.display());
    }
    let names = [WHEEL_DETECTOR, WHEEL_LANDMARK];
    let loose: Vec<PathBuf> = names
        .iter()
        .map(|n| {
            let direct = path.join(Path::new(n).file_name().unwrap_or_default());
            if direct.is_file() {
                direct
            } else {
                path.join(n)
            }
        })
        .collect();
    if loose.iter().all(|p| p.is_file()) {
        let read = |p: &Path| -> Result<(Vec<u8>, String)> {
            Ok((
                std::fs::read(p).with_context(|| format!("{}", p.display()))?,
                p.display().to_string(),
            ))
        };
        return Ok([read(&loose[0])?, read(&loose[1])?]);
    }
    match find_wheel(path)? {
        Some(wheel) => read_wheel(&wheel),
        None => bail!(
            "{}: holds neither a mediapipe-*.whl nor pose_detection.tflite and pose_landmark_full.tflite",
            path.display()
        ),
    }
}

/// Runs `pip download` into `dir`; errors say what to do when pip or PyPI is not there.
fn pip_download(dir: &Path) -> Result<PathBuf> {
    let candidates: [(&str, &[&str]); 3] =
        [("python3", &["-m", "pip"]), ("pip3", &[]), ("pip", &[])];
    let mut last_error = String::new();
    for (program, prefix) in candidates {
        let output = Command::new(program)
            .args(prefix)
            .args(PIP_ARGS)
            .arg("-d")
            .arg(dir)
            .arg("--quiet")
            .output();
        let output = match output {
            Ok(o) => o,
            Err(e) => {
                last_error = format!("{program}: {e}");
                continue;
            }
        };
        if output.status.success() {
            return find_wheel(dir)?
                .with_context(|| format!("pip ran but left no wheel in {}", dir.display()));
        }
        let stderr = String::from_utf8_lossy(&output.stderr);
        if stderr.contains("No module named pip") {
            last_error = format!("{program}: no pip module");
            continue;
        }
        let tail: Vec<&str> = stderr.lines().rev().take(6).collect();
        bail!(
            "pip could not download {WHEEL_REQUIREMENT} (is PyPI reachable?):\n  {}\n\
             On a machine that reaches PyPI run `pip {}` and pass the wheel with --from",
            tail.into_iter().rev().collect::<Vec<_>>().join("\n  "),
            PIP_ARGS.join(" ")
        );
    }
    bail!(
        "no pip found ({last_error}). Install Python's pip, or on another machine run `pip {}` \
         and pass the wheel with --from",
        PIP_ARGS.join(" ")
    )
}

fn unique_temp_dir(parent: &Path, what: &str) -> Result<PathBuf> {
    let dir = parent.join(format!(".{what}.partial-{}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("{}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    Ok(dir)
}

/// Rewrites one model and checks it against the interpreter's reference outputs.
fn rewrite_and_check(
    bytes: &[u8],
    source: &str,
    file: &str,
    reference: &verify::Reference,
) -> Result<(Vec<u8>, ModelReport)> {
    let (out, stats): (Vec<u8>, RewriteStats) = rewrite_tflite(bytes)
        .with_context(|| format!("{source}: rewriting it"))
        .bad_input()?;
    let network = Network::from_tflite(&out)
        .with_context(|| format!("{source}: loading the rewritten model"))?;
    let max_relative_error = verify::check(&network, reference)
        .with_context(|| format!("{source}: checking the rewritten model"))?;
    let report = ModelReport {
        file: file.to_string(),
        source_bytes: bytes.len(),
        rewritten_bytes: out.len(),
        ops_in: stats.ops_in,
        ops_out: stats.ops_out,
        densified: stats.densified,
        dequantized: stats.dequantized,
        depth_to_space: stats.depth_to_space,
        max_relative_error,
    };
    Ok((out, report))
}

/// Installs the models into `dir`: fetch, rewrite, check, then one rename makes them visible,
/// so an interrupted install leaves the old one (or none), never half of one.
pub fn install(source: &Source, dir: &Path, log: &mut dyn FnMut(&str)) -> Result<Manifest> {
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)
        .with_context(|| format!("cannot create {}", parent.display()))?;
    let dir_name = dir
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("models")
        .to_string();
    let staging = unique_temp_dir(parent, &dir_name)?;
    let result = (|| -> Result<Manifest> {
        let (wheel, [detector, landmark]) = match source {
            Source::Pip => {
                log(&format!(
                    "downloading {WHEEL_REQUIREMENT} from PyPI with pip (35 MB)"
                ));
                let download = staging.join("download");
                std::fs::create_dir_all(&download)?;
                let wheel = pip_download(&download)?;
                let models = read_wheel(&wheel)?;
                let name = wheel
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                std::fs::remove_dir_all(&download)?;
                (name, models)
            }
            Source::Path(path) => {
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                (name, read_source(path).bad_input()?)
            }
        };
        let mut models = Vec::new();
        for ((bytes, from), file, reference) in [
            (&detector, DETECTOR_FILE, &verify::DETECTOR),
            (&landmark, LANDMARK_FILE, &verify::LANDMARK),
        ] {
            log(&format!("rewriting {from} for tract and checking it"));
            let (out, report) = rewrite_and_check(bytes, from, file, reference)?;
            std::fs::write(staging.join(file), &out)
                .with_context(|| format!("writing {}", staging.join(file).display()))?;
            models.push(report);
        }
        let manifest = Manifest {
            source: match source {
                Source::Pip => "pip".into(),
                Source::Path(p) => p.display().to_string(),
            },
            wheel,
            models,
        };
        std::fs::write(
            staging.join(MANIFEST_FILE),
            serde_json::to_string_pretty(&manifest)?,
        )?;
        Ok(manifest)
    })();
    let manifest = match result {
        Ok(m) => m,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    if dir.exists() {
        let old = parent.join(format!(".{dir_name}.old-{}", std::process::id()));
        std::fs::rename(dir, &old)
            .with_context(|| format!("cannot move the old {} aside", dir.display()))?;
        let _ = std::fs::remove_dir_all(&old);
    }
    std::fs::rename(&staging, dir)
        .with_context(|| format!("cannot rename {} to {}", staging.display(), dir.display()))?;
    Ok(manifest)
}
