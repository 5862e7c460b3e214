//! RGBD sequences (`color/`, `depth/`, `dnnOut/`, calibrations, `groundTruth.csv`) and scan
//! folders (`view0/`..`viewN/` sharing one calibration), read lazily one frame at a time so a
//! long run can report a bad frame and go on; and writers that build such folders beside the
//! target and rename them into place only when complete.

use crate::error::InputResult;
use crate::geom::camera::Calibration;
use crate::io::depth::DepthFrame;
use crate::io::ground_truth::{self, JointSet, JointTrack};
use crate::io::openpose::{self, Detections};
use crate::io::{atomic, calib, depth};
use anyhow::{Context, Result, bail};
use image::RgbImage;
use nalgebra::Point3;
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One frame of a sequence, as read from its files.
#[derive(Debug, Clone)]
pub struct RgbdFrame {
    /// Position in the sequence's frame order.
    pub index: usize,
    pub stem: String,
    /// `None` when the frame has no colour file.
    pub color: Option<RgbImage>,
    pub depth: DepthFrame,
    /// `None` when the frame has no `dnnOut/` file.
    pub detections: Option<Detections>,
    /// `None` without `groundTruth.csv`, or when it has no row for this frame.
    pub ground_truth: Option<JointSet>,
}

/// An RGBD recording folder. Opening lists the files; `frame` reads one frame's files.
#[derive(Debug)]
pub struct Sequence {
    dir: PathBuf,
    calibration: Calibration,
    /// The colour camera's own calibration when `color.calib` describes another camera than
    /// `depth.calib` (an unregistered sensor).
    color_calibration: Option<Calibration>,
    /// Set when `depth.calib` has lens distortion: depth is resampled onto the pinhole grid.
    depth_undistorter: Option<crate::geom::registration::DepthUndistorter>,
    stems: Vec<String>,
    depth_paths: Vec<PathBuf>,
    color_paths: Vec<Option<PathBuf>>,
    detection_paths: Vec<Option<PathBuf>>,
    ground_truth: Option<JointTrack>,
    /// Per frame, how many frame numbers are missing between it and the one before (a depth
    /// file lost or never written), when the frames are numbered one by one.
    missing_before: Vec<u64>,
    warnings: Vec<String>,
    frame_size: OnceLock<(u32, u32)>,
}

/// Files of one folder by stem, keeping those whose extension (lowercase) is in `exts`; hidden
/// files (temporaries of atomic writes) are skipped. Two files for one stem are an error.
fn list_by_stem(dir: &Path, exts: &[&str]) -> Result<BTreeMap<String, PathBuf>> {
    let mut out: BTreeMap<String, PathBuf> = BTreeMap::new();
    let entries = fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for entry in entries {
        let entry = entry.with_context(|| format!("cannot list {}", dir.display()))?;
        let path = entry.path();
        if !path.is_file() {
            continue;
        }
        let (Some(stem), Some(ext)) = (path.file_stem(), path.extension()) else {
            continue;
        };
        let stem = stem.to_string_lossy().into_owned();
        let ext = ext.to_string_lossy().to_ascii_lowercase();
        if stem.starts_with('.') || !exts.contains(&ext.as_str()) {
            continue;
        }
        if let Some(other) = out.get(&stem) {
            let (a, b) = if *other < path {
                (other.clone(), path)
            } else {
                (path, other.clone())
            };
            bail!(
                "frame '{stem}' has two files: {} and {}",
                a.display(),
                b.display()
            );
        }
        out.insert(stem, path);
    }
    Ok(out)
}

/// The frame a detection file's stem names: OpenPose writes `<video>_000000000012_keypoints`
/// for frame 12 (its `--write_json`), this project's tools `000012`. `None`: the stem is
/// neither, and only a frame of that exact stem matches it.
fn detection_frame_number(stem: &str) -> Option<u64> {
    if let Ok(n) = stem.parse() {
        return Some(n);
    }
    let body = stem.strip_suffix("_keypoints")?;
    let digits = body.rsplit('_').next()?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The detection files of a folder (OpenPose JSON), matched to frames: by stem, or for numbered
/// frames by the frame number the file's name gives (OpenPose's own `*_keypoints.json` names
/// included). Two files for one frame are an error naming both.
pub fn list_detections(dir: &Path) -> Result<BTreeMap<String, PathBuf>> {
    let files = list_by_stem(dir, &["json"])?;
    let mut out: BTreeMap<String, PathBuf> = BTreeMap::new();
    let mut by_number: BTreeMap<u64, PathBuf> = BTreeMap::new();
    for (stem, path) in files {
        match detection_frame_number(&stem) {
            Some(n) => {
                if let Some(other) = by_number.get(&n) {
                    bail!(
                        "frame {n} has two detection files: {} and {}",
                        other.display(),
                        path.display()
                    );
                }
                by_number.insert(n, path);
            }
            None => {
                out.insert(stem, path);
            }
        }
    }
    for (n, path) in by_number {
        out.insert(format!("#{n}"), path);
    }
    Ok(out)
}

/// Takes the detection file of the frame with `stem` out of a [`list_detections`] map.
pub fn take_detection(files: &mut BTreeMap<String, PathBuf>, stem: &str) -> Option<PathBuf> {
    if let Some(p) = files.remove(stem) {
        return Some(p);
    }
    let n: u64 = stem.parse().ok()?;
    files.remove(&format!("#{n}"))
}

/// Frame order: numeric when every stem is a number, else lexicographic.
fn sort_stems(stems: &mut [String]) {
    let numbers: Option<Vec<u64>> = stems.iter().map(|s| s.parse().ok()).collect();
    if numbers.is_some() {
        stems.sort_by_key(|s| (s.parse::<u64>().unwrap_or(u64::MAX), s.clone()));
    } else {
        stems.sort();
    }
}

/// Per stem (sorted), the frame numbers skipped since the one before: zeros unless every stem
/// is a number and most steps are 1 (frames numbered one by one, so a larger step is a lost
/// frame, not timestamps or every n-th frame kept).
fn numbering_gaps(stems: &[String]) -> Vec<u64> {
    let none = vec![0; stems.len()];
    let Some(numbers) = stems
        .iter()
        .map(|s| s.parse::<u64>().ok())
        .collect::<Option<Vec<u64>>>()
    else {
        return none;
    };
    let steps: Vec<u64> = numbers.windows(2).map(|w| w[1] - w[0]).collect();
    if steps.is_empty() || 2 * steps.iter().filter(|&&d| d == 1).count() <= steps.len() {
        return none;
    }
    std::iter::once(0)
        .chain(steps.iter().map(|d| d.saturating_sub(1)))
        .collect()
}

impl Sequence {
    /// Opens a recording folder with its own calibration (`depth.calib`/`color.calib`, or the
    /// default sensor, with a warning).
    pub fn open(dir: &Path) -> Result<Sequence> {
        Self::open_unmarked(dir).bad_input()
    }

    fn open_unmarked(dir: &Path) -> Result<Sequence> {
        if !dir.is_dir() {
            bail!("{}: no such folder", dir.display());
        }
        // A TUM folder also has depth/, but in its own units and with colour paired by time.
        if crate::io::tum::is_tum(dir) && !dir.join("depth.calib").is_file() {
            bail!(
                "{}: a TUM RGB-D recording, not a sequence folder: turn it into one with `avatar import {} -o SEQ`",
                dir.display(),
                dir.display()
            );
        }
        let (calibration, warning) = calib::load_or_default(dir)?;
        let mut seq = Sequence::open_with_calibration(dir, calibration)?;
        seq.warnings.splice(0..0, warning);
        seq.color_calibration = calib::load_unregistered_color(dir)?;
        if let Some(w) = seq.color_size_warning() {
            seq.warnings.push(w);
        }
        Ok(seq)
    }

    /// Opens a recording folder with a calibration given by the caller (the views of a scan
    /// share the scan's top-level calibration).
    pub fn open_with_calibration(dir: &Path, calibration: Calibration) -> Result<Sequence> {
        Self::open_with_calibration_unmarked(dir, calibration).bad_input()
    }

    fn open_with_calibration_unmarked(dir: &Path, calibration: Calibration) -> Result<Sequence> {
        let depth_dir = dir.join("depth");
        if !depth_dir.is_dir() {
            bail!(
                "{}: no such folder (depth frames expected there)",
                depth_dir.display()
            );
        }
        let depth_files = list_by_stem(&depth_dir, &["png", "exr"])?;
        if depth_files.is_empty() {
            bail!(
                "{}: holds no .png or .exr depth frames",
                depth_dir.display()
            );
        }
        let optional = |name: &str, exts: &[&str]| -> Result<BTreeMap<String, PathBuf>> {
            let d = dir.join(name);
            if d.is_dir() {
                list_by_stem(&d, exts)
            } else {
                Ok(BTreeMap::new())
            }
        };
        let mut color_files = optional("color", &["png", "jpg", "jpeg"])?;
        let dnn = dir.join("dnnOut");
        let mut detection_files = if dnn.is_dir() {
            list_detections(&dnn)?
        } else {
            BTreeMap::new()
        };

        let mut stems: Vec<String> = depth_files.keys().cloned().collect();
        sort_stems(&mut stems);
        let mut depth_paths = Vec::with_capacity(stems.len());
        let mut color_paths = Vec::with_capacity(stems.len());
        let mut detection_paths = Vec::with_capacity(stems.len());
        for stem in &stems {
            depth_paths.push(depth_files.get(stem).cloned().unwrap_or_default());
            color_paths.push(color_files.remove(stem));
            detection_paths.push(take_detection(&mut detection_files, stem));
        }

        let mut warnings = Vec::new();
        let missing_before = numbering_gaps(&stems);
        let missing: u64 = missing_before.iter().sum();
        if let Some(i) = missing_before.iter().position(|&m| m > 0) {
            warnings.push(format!(
                "{missing} frame(s) are missing from the numbering (no depth file), the first \
                 just before {}: the track carries over them",
                depth_paths[i].display()
            ));
        }
        for (what, left) in [("colour", &color_files), ("detection", &detection_files)] {
            if let Some(first) = left.values().next() {
                warnings.push(format!(
                    "{} {what} file(s) have no depth frame and are ignored (e.g. {})",
                    left.len(),
                    first.display()
                ));
            }
        }

        // Evaluation only: a broken ground truth must not stop tracking, so it is a warning.
        let gt_path = dir.join("groundTruth.csv");
        let ground_truth = if gt_path.is_file() {
            match ground_truth::read(&gt_path) {
                Ok(t) => Some(t),
                Err(e) => {
                    warnings.push(format!("{e:#}; ground truth ignored"));
                    None
                }
            }
        } else {
            None
        };

        let depth_undistorter = crate::geom::registration::DepthUndistorter::new(&calibration);
        Ok(Sequence {
            dir: dir.to_path_buf(),
            calibration,
            color_calibration: None,
            depth_undistorter,
            stems,
            depth_paths,
            color_paths,
            detection_paths,
            ground_truth,
            missing_before,
            warnings,
            frame_size: OnceLock::new(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Colour images whose size is not the colour camera's: its intrinsics are scaled to them
    /// (the same lens at another resolution), which is wrong if the images come from another
    /// mode's crop; a registered sensor whose colour has another shape than its depth is most
    /// likely not registered at all.
    fn color_size_warning(&self) -> Option<String> {
        let path = (0..self.len()).find_map(|i| self.color_path(i))?;
        let (w, h) = image::image_dimensions(path).ok()?;
        let (cw, ch, what) = match &self.color_calibration {
            Some(c) => (c.intrinsics.width, c.intrinsics.height, "color.calib"),
            None => (
                self.calibration.intrinsics.width,
                self.calibration.intrinsics.height,
                "the depth calibration (colour registered to depth)",
            ),
        };
        let aspect = |a: u32, b: u32| a as f64 / b.max(1) as f64;
        let same_shape = (aspect(w, h) / aspect(cw, ch) - 1.0).abs() < 0.01;
        if (w, h) == (cw, ch) || (self.color_calibration.is_none() && same_shape) {
            return None;
        }
        Some(format!(
            "{}: colour images are {w}x{h} but {what} says {cw}x{ch}{}",
            path.display(),
            if same_shape {
                ": its intrinsics are scaled to the images"
            } else {
                ": another shape, so detections will not land on the person; give the colour \
                 camera its own color.calib (intrinsics, distortion, extrinsic)"
            }
        ))
    }

    /// The colour camera's calibration when it is not the depth camera's (`color.calib` with
    /// its own intrinsics, distortion or extrinsic); None for a registered sensor.
    pub fn color_calibration(&self) -> Option<&Calibration> {
        self.color_calibration.as_ref()
    }

    /// How this sequence's colour pixels (detections) reach its depth image.
    pub fn color_to_depth(&self) -> crate::geom::registration::ColorToDepth {
        let size = (0..self.len())
            .find_map(|i| self.color_path(i))
            .and_then(|p| image::image_dimensions(p).ok());
        crate::geom::registration::ColorToDepth::new(
            &self.calibration,
            self.color_calibration(),
            size,
        )
    }

    pub fn len(&self) -> usize {
        self.stems.len()
    }

    /// Always false for an opened sequence (opening refuses an empty `depth/`).
    pub fn is_empty(&self) -> bool {
        self.stems.is_empty()
    }

    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// Frame stems in frame order.
    pub fn stems(&self) -> &[String] {
        &self.stems
    }

    /// Frame numbers missing from the numbering before frame `end` (a gap between two depth
    /// files: a dropped or lost frame), when the frames are numbered one by one.
    pub fn missing_frames_before(&self, end: usize) -> u64 {
        self.missing_before[..end.min(self.missing_before.len())]
            .iter()
            .sum()
    }

    /// Things the user should be told: default calibration used, colour and depth not
    /// registered, files without a depth frame, an unreadable ground truth.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Whether any frame has a colour file.
    pub fn has_color(&self) -> bool {
        self.color_paths.iter().any(Option::is_some)
    }

    /// Number of frames with a detections file.
    pub fn detections_count(&self) -> usize {
        self.detection_paths.iter().filter(|p| p.is_some()).count()
    }

    pub fn has_ground_truth(&self) -> bool {
        self.ground_truth.is_some()
    }

    pub fn ground_truth(&self) -> Option<&JointTrack> {
        self.ground_truth.as_ref()
    }

    pub fn depth_path(&self, i: usize) -> Option<&Path> {
        self.depth_paths.get(i).map(PathBuf::as_path)
    }

    pub fn color_path(&self, i: usize) -> Option<&Path> {
        self.color_paths.get(i).and_then(|p| p.as_deref())
    }

    pub fn detections_path(&self, i: usize) -> Option<&Path> {
        self.detection_paths.get(i).and_then(|p| p.as_deref())
    }

    /// Width and height of the first depth frame, from its header (read once).
    pub fn frame_size(&self) -> Result<(u32, u32)> {
        if let Some(size) = self.frame_size.get() {
            return Ok(*size);
        }
        let path = self.depth_paths.first().context("sequence has no frames")?;
        let size = depth::read_size(path)?;
        Ok(*self.frame_size.get_or_init(|| size))
    }

    /// Reads frame `i` (depth, and colour, detections and ground truth where they exist).
    /// Errors name the file; a depth frame of another size than the calibration is an error.
    pub fn frame(&self, i: usize) -> Result<RgbdFrame> {
        let (Some(stem), Some(_)) = (self.stems.get(i), self.depth_paths.get(i)) else {
            bail!(
                "{}: frame {i} out of range ({} frames)",
                self.dir.display(),
                self.len()
            );
        };
        let depth = self.read_depth(i)?;
        let color = self
            .color_paths
            .get(i)
            .and_then(|p| p.as_deref())
            .map(depth::read_color)
            .transpose()?;
        let detections = match self.detection_paths.get(i).and_then(|p| p.as_deref()) {
            Some(p) => Some(openpose::read(p)?),
            None => None,
        };
        let ground_truth = match (&self.ground_truth, stem.parse::<u64>()) {
            (Some(track), Ok(n)) => track.get(n).copied(),
            _ => None,
        };
        Ok(RgbdFrame {
            index: i,
            stem: stem.clone(),
            color,
            depth,
            detections,
            ground_truth,
        })
    }

    /// Frame `i`'s depth: checked against the calibration's size, and on the pinhole grid (a
    /// distorted depth lens resampled, `geom::registration::DepthUndistorter`).
    pub fn read_depth(&self, i: usize) -> Result<DepthFrame> {
        let Some(depth_path) = self.depth_paths.get(i) else {
            bail!(
                "{}: frame {i} out of range ({} frames)",
                self.dir.display(),
                self.len()
            );
        };
        let depth = depth::read(depth_path, self.calibration.depth_unit_mm)?;
        let k = &self.calibration.intrinsics;
        if (depth.width, depth.height) != (k.width, k.height) {
            bail!(
                "{}: depth frame is {}x{} but the calibration says {}x{}",
                depth_path.display(),
                depth.width,
                depth.height,
                k.width,
                k.height
            );
        }
        Ok(match &self.depth_undistorter {
            Some(u) => u.apply(depth),
            None => depth,
        })
    }

    /// All frames in order, read lazily: one frame in memory at a time, and a bad frame is an
    /// `Err` item the caller can report and skip.
    pub fn frames(&self) -> impl Iterator<Item = Result<RgbdFrame>> + '_ {
        (0..self.len()).map(move |i| self.frame(i))
    }
}

/// Joints by name, camera frame of view0, mm (`groundTruthJoints.csv`).
pub type NamedJoints = Vec<(String, Point3<f32>)>;

/// A scan recording: views `view0`..`viewN` of a static subject, one calibration for all.
#[derive(Debug)]
pub struct ScanFolder {
    pub dir: PathBuf,
    pub calibration: Calibration,
    /// The colour camera's own calibration (`color.calib` differing from `depth.calib`: an
    /// unregistered sensor); `None` when colour is registered to depth.
    pub color_calibration: Option<Calibration>,
    pub views: Vec<Sequence>,
    /// As for `Sequence::warnings`, for the top-level calibration and every view.
    pub warnings: Vec<String>,
}

impl ScanFolder {
    /// Opens a scan folder; the views must be `view0`, `view1`, ... without gaps.
    pub fn open(dir: &Path) -> Result<ScanFolder> {
        Self::open_unmarked(dir).bad_input()
    }

    fn open_unmarked(dir: &Path) -> Result<ScanFolder> {
        if !dir.is_dir() {
            bail!("{}: no such folder", dir.display());
        }
        let (calibration, warning) = calib::load_or_default(dir)?;
        let mut warnings: Vec<String> = warning.into_iter().collect();
        let mut numbers = Vec::new();
        let entries =
            fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
        for entry in entries {
            let entry = entry.with_context(|| format!("cannot list {}", dir.display()))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(n) = name
                .strip_prefix("view")
                .and_then(|n| n.parse::<usize>().ok())
                && name == format!("view{n}")
                && entry.path().is_dir()
            {
                numbers.push(n);
            }
        }
        numbers.sort_unstable();
        if numbers.is_empty() {
            bail!(
                "{}: no view0 folder (a scan needs view0, view1, ...)",
                dir.display()
            );
        }
        if let Some(gap) = (0..numbers.len()).find(|&i| numbers[i] != i) {
            bail!(
                "{}: view{gap} is missing (views must be view0, view1, ... without gaps; found {})",
                dir.display(),
                numbers
                    .iter()
                    .map(|n| format!("view{n}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        let mut views = Vec::with_capacity(numbers.len());
        for n in numbers {
            let view = Sequence::open_with_calibration(
                &dir.join(format!("view{n}")),
                calibration.clone(),
            )?;
            warnings.extend(view.warnings().iter().cloned());
            views.push(view);
        }
        Ok(ScanFolder {
            dir: dir.to_path_buf(),
            calibration,
            color_calibration: calib::load_unregistered_color(dir)?,
            views,
            warnings,
        })
    }

    /// `groundTruth.ply` (evaluation only), when there is one.
    pub fn ground_truth_ply(&self) -> Option<PathBuf> {
        let p = self.dir.join("groundTruth.ply");
        p.is_file().then_some(p)
    }

    /// `groundTruthJoints.csv` (evaluation only), when there is one.
    pub fn ground_truth_joints(&self) -> Result<Option<NamedJoints>> {
        let p = self.dir.join("groundTruthJoints.csv");
        if !p.is_file() {
            return Ok(None);
        }
        Ok(Some(ground_truth::read_named_joints(&p)?))
    }
}

/// A folder built under a temporary name beside its target and renamed into place on
/// `commit`; removed if dropped before that. Shared by the sequence and scan writers.
#[derive(Debug)]
struct AtomicFolder {
    target: PathBuf,
    tmp: PathBuf,
    overwrite: bool,
    committed: bool,
}

impl AtomicFolder {
    fn create(target: &Path, overwrite: bool) -> Result<AtomicFolder> {
        if target.exists() && !overwrite {
            crate::bail_input!(
                "{} already exists; refusing to overwrite it",
                target.display()
            );
        }
        let tmp = atomic::temporary_name(target);
        if tmp.exists() {
            fs::remove_dir_all(&tmp)
                .with_context(|| format!("cannot remove stale {}", tmp.display()))?;
        }
        fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        Ok(AtomicFolder {
            target: target.to_path_buf(),
            tmp,
            overwrite,
            committed: false,
        })
    }

    fn path(&self, relative: impl AsRef<Path>) -> PathBuf {
        self.tmp.join(relative)
    }

    /// Renames the finished folder onto the target; an existing target is removed only now,
    /// and only when the folder was created to overwrite.
    fn commit(&mut self) -> Result<PathBuf> {
        if self.target.exists() {
            if !self.overwrite {
                crate::bail_input!(
                    "{} already exists; refusing to overwrite it",
                    self.target.display()
                );
            }
            let removed = if self.target.is_dir() {
                fs::remove_dir_all(&self.target)
            } else {
                fs::remove_file(&self.target)
            };
            removed.with_context(|| format!("cannot remove old {}", self.target.display()))?;
        }
        fs::rename(&self.tmp, &self.target).with_context(|| {
            format!(
                "cannot rename {} to {}",
                self.tmp.display(),
                self.target.display()
            )
        })?;
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for AtomicFolder {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.tmp);
        }
    }
}

fn stem(index: usize) -> String {
    format!("{index:06}")
}

/// Refuses a depth frame of another size than the calibration's.
pub(crate) fn check_frame_size(calibration: &Calibration, depth: &DepthFrame) -> Result<()> {
    let k = &calibration.intrinsics;
    if (depth.width, depth.height) != (k.width, k.height) {
        bail!(
            "depth frame is {}x{} but the calibration says {}x{}",
            depth.width,
            depth.height,
            k.width,
            k.height
        );
    }
    Ok(())
}

/// Writes one frame's depth PNG and colour PNG under `base` (a sequence or a view folder).
fn write_images(
    base: &Path,
    calibration: &Calibration,
    index: usize,
    color: Option<&RgbImage>,
    depth: &DepthFrame,
) -> Result<()> {
    check_frame_size(calibration, depth)?;
    let s = stem(index);
    depth::write_png(
        &base.join("depth").join(format!("{s}.png")),
        depth,
        calibration.depth_unit_mm,
    )?;
    if let Some(c) = color {
        depth::write_color_png(&base.join("color").join(format!("{s}.png")), c)?;
    }
    Ok(())
}

fn write_calibrations(folder: &AtomicFolder, calibration: &Calibration) -> Result<()> {
    calib::write(&folder.path("depth.calib"), calibration)?;
    calib::write(&folder.path("color.calib"), calibration)
}

/// Writes an RGBD sequence folder; nothing appears at the target until `finish`.
#[derive(Debug)]
pub struct SequenceWriter {
    folder: AtomicFolder,
    calibration: Calibration,
    /// `color.calib` when the colour camera is its own (else the depth calibration).
    color_calibration: Option<Calibration>,
    frames: usize,
}

impl SequenceWriter {
    /// Refuses a target that already exists (now, and again at `finish`).
    pub fn create(dir: &Path, calibration: &Calibration) -> Result<SequenceWriter> {
        Self::new(dir, calibration, false)
    }

    /// Replaces an existing target, removing it only at the moment of the final rename.
    pub fn create_overwrite(dir: &Path, calibration: &Calibration) -> Result<SequenceWriter> {
        Self::new(dir, calibration, true)
    }

    fn new(dir: &Path, calibration: &Calibration, overwrite: bool) -> Result<SequenceWriter> {
        let folder = AtomicFolder::create(dir, overwrite)?;
        fs::create_dir_all(folder.path("depth"))
            .with_context(|| format!("cannot create {}", folder.path("depth").display()))?;
        Ok(SequenceWriter {
            folder,
            calibration: calibration.clone(),
            color_calibration: None,
            frames: 0,
        })
    }

    /// The colour camera's own calibration (an unregistered sensor), written as `color.calib`.
    pub fn set_color_calibration(&mut self, color: Calibration) {
        self.color_calibration = Some(color);
    }

    /// Writes frame `index` (stem `{index:06}`): depth PNG, colour PNG, OpenPose JSON.
    pub fn write_frame(
        &mut self,
        index: usize,
        color: Option<&RgbImage>,
        depth: &DepthFrame,
        detections: Option<&Detections>,
    ) -> Result<()> {
        write_images(&self.folder.tmp, &self.calibration, index, color, depth)
            .with_context(|| format!("frame {index} of {}", self.folder.target.display()))?;
        if let Some(d) = detections {
            let path = self
                .folder
                .path("dnnOut")
                .join(format!("{}.json", stem(index)));
            openpose::write(&path, d)?;
        }
        self.frames += 1;
        Ok(())
    }

    /// Writes the calibrations and ground truth, then moves the folder into place.
    pub fn finish(mut self, ground_truth: Option<&JointTrack>) -> Result<PathBuf> {
        if self.frames == 0 {
            bail!("{}: no frames written", self.folder.target.display());
        }
        write_calibrations(&self.folder, &self.calibration)?;
        if let Some(c) = &self.color_calibration {
            calib::write(&self.folder.path("color.calib"), c)?;
        }
        if let Some(gt) = ground_truth {
            ground_truth::write(&self.folder.path("groundTruth.csv"), gt)?;
        }
        self.folder.commit()
    }
}

/// Writes a scan folder (`view0`..`viewN`, one calibration); nothing appears until `finish`.
#[derive(Debug)]
pub struct ScanWriter {
    folder: AtomicFolder,
    calibration: Calibration,
    /// `color.calib` when the colour camera is its own.
    color_calibration: Option<Calibration>,
    /// Frames written per view.
    views: BTreeMap<usize, usize>,
    /// Other files of the folder (name, bytes), written at `finish`.
    extra: Vec<(String, Vec<u8>)>,
}

impl ScanWriter {
    /// Refuses a target that already exists (now, and again at `finish`).
    pub fn create(dir: &Path, calibration: &Calibration) -> Result<ScanWriter> {
        Self::new(dir, calibration, false)
    }

    /// Replaces an existing target, removing it only at the moment of the final rename.
    pub fn create_overwrite(dir: &Path, calibration: &Calibration) -> Result<ScanWriter> {
        Self::new(dir, calibration, true)
    }

    fn new(dir: &Path, calibration: &Calibration, overwrite: bool) -> Result<ScanWriter> {
        Ok(ScanWriter {
            folder: AtomicFolder::create(dir, overwrite)?,
            calibration: calibration.clone(),
            color_calibration: None,
            views: BTreeMap::new(),
            extra: Vec::new(),
        })
    }

    /// The colour camera's own calibration (an unregistered sensor), written as `color.calib`.
    pub fn set_color_calibration(&mut self, color: Calibration) {
        self.color_calibration = Some(color);
    }

    /// Another file of the folder (e.g. a generator's truth), written at `finish`.
    pub fn add_file(&mut self, name: &str, bytes: &[u8]) {
        self.extra.push((name.to_string(), bytes.to_vec()));
    }

    /// Writes frame `index` of view `view` (`view{view}/depth/{index:06}.png`, colour alike).
    pub fn write_frame(
        &mut self,
        view: usize,
        index: usize,
        color: Option<&RgbImage>,
        depth: &DepthFrame,
    ) -> Result<()> {
        let base = self.folder.path(format!("view{view}"));
        write_images(&base, &self.calibration, index, color, depth).with_context(|| {
            format!(
                "view {view} frame {index} of {}",
                self.folder.target.display()
            )
        })?;
        *self.views.entry(view).or_default() += 1;
        Ok(())
    }

    /// Writes the calibrations and the optional ground truth (PLY bytes as given; joints as
    /// `joint;x;y;z`), then moves the folder into place. Views must be 0..N without gaps.
    pub fn finish(
        mut self,
        ground_truth_ply_bytes: Option<&[u8]>,
        joints: Option<&[(String, Point3<f32>)]>,
    ) -> Result<PathBuf> {
        let target = self.folder.target.display().to_string();
        if self.views.is_empty() {
            bail!("{target}: no frames written");
        }
        if let Some(gap) = self
            .views
            .keys()
            .enumerate()
            .find(|(i, v)| i != *v)
            .map(|(i, _)| i)
        {
            bail!("{target}: view{gap} has no frames (views must be 0..N without gaps)");
        }
        write_calibrations(&self.folder, &self.calibration)?;
        if let Some(c) = &self.color_calibration {
            calib::write(&self.folder.path("color.calib"), c)?;
        }
        if let Some(bytes) = ground_truth_ply_bytes {
            atomic::write_bytes(&self.folder.path("groundTruth.ply"), bytes)?;
        }
        if let Some(joints) = joints {
            check_joint_names(joints)?;
            ground_truth::write_named_joints(&self.folder.path("groundTruthJoints.csv"), joints)?;
        }
        for (name, bytes) in &self.extra {
            atomic::write_bytes(&self.folder.path(name), bytes)?;
        }
        self.folder.commit()
    }
}

/// Joint names that the `joint;x;y;z` reader reads back: non-empty, no separator or line break,
/// each once.
fn check_joint_names(joints: &[(String, Point3<f32>)]) -> Result<()> {
    let mut seen = std::collections::HashSet::new();
    for (name, _) in joints {
        if name.trim().is_empty() || name.contains([';', '\n', '\r']) {
            bail!("joint name {name:?} cannot be written to a ';' separated file");
        }
        if !seen.insert(name.as_str()) {
            bail!("joint name {name:?} appears twice");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_in_a_one_by_one_numbering_are_lost_frames() {
        let stems = |n: &[&str]| n.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let gaps = numbering_gaps(&stems(&["000000", "000001", "000004", "000005", "000006"]));
        assert_eq!(gaps, vec![0, 0, 2, 0, 0]);
        // Timestamps, every 3rd frame kept, names: no gaps to speak of.
        assert_eq!(
            numbering_gaps(&stems(&["100", "133", "166", "200"])),
            vec![0; 4]
        );
        assert_eq!(
            numbering_gaps(&stems(&["0", "3", "6", "9", "10"])),
            vec![0; 5]
        );
        assert_eq!(numbering_gaps(&stems(&["a", "b"])), vec![0; 2]);
        assert_eq!(numbering_gaps(&stems(&["7"])), vec![0]);
    }

    #[test]
    fn openpose_file_names_name_their_frame() {
        assert_eq!(detection_frame_number("000012"), Some(12));
        assert_eq!(
            detection_frame_number("walk_000000000012_keypoints"),
            Some(12)
        );
        assert_eq!(detection_frame_number("a_b_7_keypoints"), Some(7));
        assert_eq!(detection_frame_number("walk_keypoints"), None);
        assert_eq!(detection_frame_number("frame_a"), None);
        let dir = tempfile::tempdir().unwrap();
        for name in [
            "clip_000000000000_keypoints.json",
            "clip_000000000002_keypoints.json",
            "x.json",
        ] {
            std::fs::write(dir.path().join(name), "{}").unwrap();
        }
        let mut files = list_detections(dir.path()).unwrap();
        assert!(take_detection(&mut files, "000000").is_some());
        assert!(take_detection(&mut files, "000001").is_none());
        assert!(take_detection(&mut files, "2").is_some());
        assert!(take_detection(&mut files, "x").is_some());
        assert!(files.is_empty());
        // Two files for one frame: an error naming both.
        std::fs::write(dir.path().join("000002.json"), "{}").unwrap();
        let e = list_detections(dir.path()).unwrap_err().to_string();
        assert!(e.contains("frame 2") && e.contains("000002.json"), "{e}");
    }

    #[test]
    fn stems_sort_numerically_only_when_all_are_numbers() {
        let mut a: Vec<String> = ["10", "9", "100", "0"].map(String::from).to_vec();
        sort_stems(&mut a);
        assert_eq!(a, ["0", "9", "10", "100"]);
        let mut b: Vec<String> = ["10", "9", "x"].map(String::from).to_vec();
        sort_stems(&mut b);
        assert_eq!(b, ["10", "9", "x"]);
    }
}
