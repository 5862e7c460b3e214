//! A tracked run as joint angles: one row per frame (gaps held, as in the BVH), the root's
//! position and orientation in the export's world (+Y up, mm) and every angle of the pose vector
//! in degrees, named as `poses.csv` names them, so a spreadsheet or a robot's retargeting
//! script reads them without knowing the tracker.

use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::Path;

use super::bvh::{BvhReport, run_poses};
use crate::body::pose::ANGLE_NAMES;
use crate::io::tracker_csv::{self, PoseRow};

/// The header: frame, time, root, then `<angle>_deg` per angle.
pub fn header() -> Vec<String> {
    [
        "frame",
        "time_s",
        "root_x_mm",
        "root_y_mm",
        "root_z_mm",
        "root_qw",
        "root_qx",
        "root_qy",
        "root_qz",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain(ANGLE_NAMES.iter().map(|n| format!("{n}_deg")))
    .collect()
}

/// The CSV text (`;`-separated, shortest round-trip floats).
pub fn to_string(rows: &[PoseRow], fps: f32) -> Result<(String, BvhReport)> {
    let (seq, held) = run_poses(rows, fps)?;
    let first = rows.iter().map(|r| r.frame).min().unwrap_or(0);
    let mut s = header().join(";");
    s.push('\n');
    for (k, p) in seq.poses.iter().enumerate() {
        let q = p.orientation.quaternion();
        let _ = write!(
            s,
            "{};{};{};{};{};{};{};{};{}",
            first + k as u64,
            k as f32 / fps,
            p.root_mm.x,
            p.root_mm.y,
            p.root_mm.z,
            q.w,
            q.i,
            q.j,
            q.k
        );
        for a in &p.angles {
            let _ = write!(s, ";{}", a.to_degrees());
        }
        s.push('\n');
    }
    Ok((
        s,
        BvhReport {
            frames: seq.poses.len(),
            held,
            fps,
        },
    ))
}

/// Writes `out` (.csv) from the run folder's `poses.csv`.
pub fn export_run(run_dir: &Path, fps: f32, out: &Path) -> Result<BvhReport> {
    let rows = tracker_csv::read_poses(&run_dir.join("poses.csv"))?;
    let (text, report) = to_string(&rows, fps).with_context(|| format!("{}", run_dir.display()))?;
    crate::io::atomic::write_bytes(out, text.as_bytes())?;
    Ok(report)
}
