//! The tracker's per-frame output (`docs/formats.md`, "Pose vector").
//!
//! `poses.csv`: `frame;x;y;z;qx;qy;qz;qw;<29 angle names>`, one row per tracked frame, the 36-D
//! pose vector (mm, unit quaternion, radians). Columns are found by header name; extra columns
//! are ignored.
//!
//! `joints.csv` has the ground-truth layout, so that `avatar eval` compares it with
//! `groundTruth.csv` directly: read and write it with [`crate::io::ground_truth::read`] and
//! [`crate::io::ground_truth::write`].

use crate::body::pose::{ANGLE_NAMES, POSE_LEN, ROOT_NAMES};
use crate::error::InputResult;
use crate::io::ground_truth::{field, fields, frame_number, locate, number, numbered_lines};
use anyhow::{Context, Result, anyhow, bail};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;

/// One tracked frame: the frame number (file stem) and the pose vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseRow {
    pub frame: u64,
    pub values: [f32; POSE_LEN],
}

/// The header of `poses.csv`: `frame`, [`ROOT_NAMES`], then [`ANGLE_NAMES`].
pub fn pose_column_names() -> Vec<String> {
    std::iter::once("frame")
        .chain(ROOT_NAMES)
        .chain(ANGLE_NAMES)
        .map(String::from)
        .collect()
}

/// Reads `poses.csv`.
pub fn read_poses(path: &Path) -> Result<Vec<PoseRow>> {
    read_poses_unmarked(path).bad_input()
}

fn read_poses_unmarked(path: &Path) -> Result<Vec<PoseRow>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    parse_poses(&text).with_context(|| format!("{}", path.display()))
}

/// Writes `poses.csv` atomically.
pub fn write_poses(path: &Path, rows: &[PoseRow]) -> Result<()> {
    crate::io::atomic::write_bytes(path, poses_to_string(rows).as_bytes())
}

/// Parses `poses.csv`, keeping the file's row order. Every value must be a finite number and
/// each frame appear once.
pub fn parse_poses(text: &str) -> Result<Vec<PoseRow>> {
    let mut lines = numbered_lines(text);
    let (header_line, header) = lines
        .next()
        .ok_or_else(|| anyhow!("empty file: no header row"))?;
    let names = pose_column_names();
    let columns = locate(&fields(header), &names, header_line)?;
    let need = columns.iter().max().map_or(0, |m| m + 1);
    let frame_column = columns.first().copied().unwrap_or(0);
    let mut out = Vec::new();
    let mut seen: HashMap<u64, usize> = HashMap::new();
    for (line, text) in lines {
        let row = fields(text);
        let frame = frame_number(field(&row, frame_column, line, need)?, line)?;
        let mut values = [0.0f32; POSE_LEN];
        for ((value, &index), name) in values
            .iter_mut()
            .zip(columns.iter().skip(1))
            .zip(names.iter().skip(1))
        {
            *value = number(field(&row, index, line, need)?, line, name)?;
        }
        if let Some(first) = seen.insert(frame, line) {
            bail!("line {line}: frame {frame} appears twice (also on line {first})");
        }
        out.push(PoseRow { frame, values });
    }
    Ok(out)
}

/// Formats `poses.csv` with shortest round-trip floats.
pub fn poses_to_string(rows: &[PoseRow]) -> String {
    let mut s = pose_column_names().join(";");
    s.push('\n');
    for r in rows {
        let _ = write!(s, "{}", r.frame);
        for v in &r.values {
            let _ = write!(s, ";{v}");
        }
        s.push('\n');
    }
    s
}
