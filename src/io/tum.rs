//! TUM RGB-D benchmark folders (the dataset of Sturm et al., and what many RGB-D tools record
//! into): `rgb.txt` and `depth.txt` list `timestamp filename` per frame (`#` comments), depth is
//! 16-bit PNG at 5000 counts per metre, colour is registered to depth by the Kinect's driver.
//! The two streams run on their own clocks, so frames are paired by timestamp.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

use crate::geom::{Calibration, Intrinsics};
use crate::io::depth;
use crate::io::recording::{RecordedFrame, Recording, RecordingHeader};

/// Depth counts per millimetre in TUM's PNGs: 5000 per metre.
pub const DEPTH_UNIT_MM: f64 = 0.2;
/// Colour and depth frames further apart than this are not a pair (TUM's associate.py: 0.02 s).
pub const MAX_PAIR_GAP_S: f64 = 0.02;

/// One entry of `rgb.txt` or `depth.txt`.
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped {
    pub time_s: f64,
    pub path: PathBuf,
}

/// A TUM folder's frames: every depth frame, with the colour frame paired to it (if any).
#[derive(Debug, Clone)]
pub struct TumRecording {
    pub dir: PathBuf,
    pub frames: Vec<(Stamped, Option<Stamped>)>,
    /// Colour frames no depth frame was paired with.
    pub unpaired_color: usize,
    pub calibration: Calibration,
    /// Where the calibration came from (the dataset's published values for the sensor the
    /// folder's name gives, or the ROS default).
    pub calibration_source: String,
}

/// Whether `dir` looks like a TUM RGB-D folder.
pub fn is_tum(dir: &Path) -> bool {
    dir.join("rgb.txt").is_file() && dir.join("depth.txt").is_file()
}

/// Reads one `timestamp filename` list; errors name the file and the line.
pub fn read_list(path: &Path) -> Result<Vec<Stamped>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(t), Some(name)) = (parts.next(), parts.next()) else {
            bail!(
                "{}:{}: expected `timestamp filename`, found {line:?}",
                path.display(),
                i + 1
            );
        };
        let time_s: f64 = t
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .with_context(|| format!("{}:{}: {t:?} is not a timestamp", path.display(), i + 1))?;
        out.push(Stamped {
            time_s,
            path: dir.join(name),
        });
    }
    out.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    Ok(out)
}

/// Pairs every depth frame with the nearest unused colour frame within `max_gap_s`, nearest
/// pairs first (as TUM's associate.py does).
pub fn associate(depth: &[Stamped], color: &[Stamped], max_gap_s: f64) -> Vec<Option<usize>> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (di, d) in depth.iter().enumerate() {
        let start = color.partition_point(|c| c.time_s < d.time_s - max_gap_s);
        for (ci, c) in color.iter().enumerate().skip(start) {
            if c.time_s > d.time_s + max_gap_s {
                break;
            }
            candidates.push(((c.time_s - d.time_s).abs(), di, ci));
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut pair = vec![None; depth.len()];
    let mut used = vec![false; color.len()];
    for (_, di, ci) in candidates {
        if pair[di].is_none() && !used[ci] {
            pair[di] = Some(ci);
            used[ci] = true;
        }
    }
    pair
}

/// The dataset's published intrinsics for its three Kinects (colour, to which depth is
/// registered), chosen by the `freiburgN` in the folder's name; else ROS's default.
pub fn calibration_for(dir: &Path) -> (Calibration, String) {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let (fx, fy, cx, cy, d, what) = if name.contains("freiburg1") {
        (
            517.3,
            516.5,
            318.6,
            255.3,
            [0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
            "TUM freiburg1",
        )
    } else if name.contains("freiburg2") {
        (
            520.9,
            521.0,
            325.1,
            249.7,
            [0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
            "TUM freiburg2",
        )
    } else if name.contains("freiburg3") {
        (535.4, 539.2, 320.1, 247.6, [0.0; 5], "TUM freiburg3")
    } else {
        (
            525.0,
            525.0,
            319.5,
            239.5,
            [0.0; 5],
            "ROS default (no freiburgN in the folder's name)",
        )
    };
    let mut c = Calibration::new(Intrinsics {
        width: 640,
        height: 480,
        fx,
        fy,
        cx,
        cy,
    });
    c.distortion = d;
    c.depth_unit_mm = DEPTH_UNIT_MM;
    (c, what.to_string())
}

/// Opens a TUM folder: both lists read, frames paired, the calibration chosen (`calibration`
/// overrides it, e.g. from a `.calib` file).
pub fn open(dir: &Path, calibration: Option<Calibration>) -> Result<TumRecording> {
    if !is_tum(dir) {
        bail!(
            "{}: not a TUM RGB-D folder (rgb.txt and depth.txt expected)",
            dir.display()
        );
    }
    let depth = read_list(&dir.join("depth.txt"))?;
    let color = read_list(&dir.join("rgb.txt"))?;
    if depth.is_empty() {
        bail!("{}: lists no depth frames", dir.join("depth.txt").display());
    }
    let pairs = associate(&depth, &color, MAX_PAIR_GAP_S);
    let paired = pairs.iter().flatten().count();
    let frames = depth
        .into_iter()
        .zip(pairs)
        .map(|(d, c)| (d, c.map(|ci| color[ci].clone())))
        .collect();
    let (calibration, calibration_source) = match calibration {
        Some(mut c) => {
            c.depth_unit_mm = DEPTH_UNIT_MM;
            (c, "given".to_string())
        }
        None => calibration_for(dir),
    };
    Ok(TumRecording {
        dir: dir.to_path_buf(),
        frames,
        unpaired_color: color.len() - paired,
        calibration,
        calibration_source,
    })
}

/// A TUM folder read frame by frame through [`Recording`].
pub struct TumReader {
    rec: TumRecording,
    header: RecordingHeader,
    next: usize,
    warnings: Vec<String>,
}

impl TumReader {
    pub fn new(rec: TumRecording) -> TumReader {
        let header = RecordingHeader {
            depth: rec.calibration.clone(),
            color: None,
            frames_hint: Some(rec.frames.len()),
            source: "TUM RGB-D folder".to_string(),
            calibration_source: rec.calibration_source.clone(),
        };
        let warnings = if rec.unpaired_color > 0 {
            vec![format!(
                "{} colour frames have no depth frame within {MAX_PAIR_GAP_S} s",
                rec.unpaired_color
            )]
        } else {
            Vec::new()
        };
        TumReader {
            rec,
            header,
            next: 0,
            warnings,
        }
    }
}

impl Recording for TumReader {
    fn header(&self) -> &RecordingHeader {
        &self.header
    }

    fn next_frame(&mut self) -> Option<Result<RecordedFrame>> {
        let (d, c) = self.rec.frames.get(self.next)?.clone();
        self.next += 1;
        let depth = match depth::read(&d.path, DEPTH_UNIT_MM) {
            Ok(f) => f,
            Err(e) => return Some(Err(e)),
        };
        let color = c.and_then(|c| match depth::read_color(&c.path) {
            Ok(img) => Some((img, c.time_s)),
            Err(e) => {
                self.warnings.push(format!(
                    "{e:#}: frame {} kept without colour",
                    self.next - 1
                ));
                None
            }
        });
        Some(Ok(RecordedFrame::new(depth, d.time_s, color)))
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t: f64) -> Stamped {
        Stamped {
            time_s: t,
            path: PathBuf::from(format!("{t}.png")),
        }
    }

    #[test]
    fn frames_pair_nearest_first_and_a_far_one_stays_alone() {
        let depth = [s(1.000), s(1.033), s(1.066), s(2.0)];
        let color = [s(1.010), s(1.030), s(1.070), s(1.5)];
        let p = associate(&depth, &color, 0.02);
        assert_eq!(p, vec![Some(0), Some(1), Some(2), None]);
        // Two depth frames near one colour frame: the nearer gets it.
        let p = associate(&[s(1.000), s(1.012)], &[s(1.010)], 0.02);
        assert_eq!(p, vec![None, Some(0)]);
    }

    #[test]
    fn the_sensor_comes_from_the_folder_name() {
        let (c, what) = calibration_for(Path::new("/data/rgbd_dataset_freiburg3_walking_xyz"));
        assert_eq!((c.intrinsics.fx, what.as_str()), (535.4, "TUM freiburg3"));
        assert_eq!(c.depth_unit_mm, 0.2);
        let (c, _) = calibration_for(Path::new("/data/mine"));
        assert_eq!(c.intrinsics.fx, 525.0);
    }
}
