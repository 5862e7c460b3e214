//! Evaluation joints as semicolon-separated text (`docs/formats.md`): the per-frame
//! `groundTruth.csv` (`frame;neck_x;neck_y;neck_z;...;l_ankle_z`, camera frame, mm) that the
//! tracker's `joints.csv` shares, and the rest-pose `joint;x;y;z` files (`person.joints.csv`,
//! `groundTruthJoints.csv`).
//!
//! Columns are found by header name, so extra columns (anywhere) are ignored; numbers use a dot
//! as decimal separator whatever the locale.

use crate::body::pose::EVAL_JOINTS;
use crate::error::InputResult;
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Point3;
use std::fmt::Write as _;
use std::path::Path;

/// The 13 evaluation joints of one frame, in [`EVAL_JOINTS`] order; None where the joint is
/// unknown (an empty or `nan` field).
pub type JointSet = [Option<Point3<f32>>; 13];

/// Per-frame evaluation joints, sorted by frame number, each frame once.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointTrack {
    pub frames: Vec<(u64, JointSet)>,
}

impl JointTrack {
    /// Sorts `frames` by frame number and refuses duplicates, establishing the order that
    /// [`JointTrack::get`] relies on.
    pub fn from_frames(mut frames: Vec<(u64, JointSet)>) -> Result<JointTrack> {
        frames.sort_by_key(|(f, _)| *f);
        if let Some(w) = frames.windows(2).find(|w| w[0].0 == w[1].0) {
            bail!("frame {} appears twice", w[0].0);
        }
        Ok(JointTrack { frames })
    }

    /// The joints of `frame` (binary search: `frames` must be sorted, as the reader leaves it).
    pub fn get(&self, frame: u64) -> Option<&JointSet> {
        self.frames
            .binary_search_by_key(&frame, |(f, _)| *f)
            .ok()
            .and_then(|i| self.frames.get(i))
            .map(|(_, j)| j)
    }
}

/// The header of `groundTruth.csv` / `joints.csv`: `frame`, then x, y, z of each joint.
pub fn column_names() -> Vec<String> {
    let mut names = vec![String::from("frame")];
    for j in EVAL_JOINTS {
        for axis in ["x", "y", "z"] {
            names.push(format!("{j}_{axis}"));
        }
    }
    names
}

/// Non-blank lines with their 1-based line numbers, a leading byte-order mark removed.
pub(crate) fn numbered_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty())
}

/// A row's fields, trimmed.
pub(crate) fn fields(line: &str) -> Vec<&str> {
    line.split(';').map(str::trim).collect()
}

/// The header position of each `wanted` column (ASCII case ignored). Every missing column is
/// named in the error, so a user sees at once which export went wrong.
pub(crate) fn locate(header: &[&str], wanted: &[String], line: usize) -> Result<Vec<usize>> {
    let mut found = Vec::with_capacity(wanted.len());
    let mut missing = Vec::new();
    for w in wanted {
        let mut hits = header
            .iter()
            .enumerate()
            .filter(|(_, h)| h.eq_ignore_ascii_case(w))
            .map(|(i, _)| i);
        match (hits.next(), hits.next()) {
            (Some(i), None) => found.push(i),
            (Some(_), Some(_)) => bail!("line {line}: header column '{w}' appears twice"),
            (None, _) => missing.push(w.as_str()),
        }
    }
    if !missing.is_empty() {
        const SHOWN: usize = 12;
        let mut list = missing
            .iter()
            .take(SHOWN)
            .copied()
            .collect::<Vec<_>>()
            .join(", ");
        if missing.len() > SHOWN {
            let _ = write!(list, " and {} more", missing.len() - SHOWN);
        }
        bail!("line {line}: header lacks column(s) {list}");
    }
    Ok(found)
}

/// The field at `index`, or an error saying the row is short.
pub(crate) fn field<'a>(
    row: &[&'a str],
    index: usize,
    line: usize,
    need: usize,
) -> Result<&'a str> {
    row.get(index).copied().ok_or_else(|| {
        anyhow!(
            "line {line}: {} fields, but the header needs at least {need}",
            row.len()
        )
    })
}

/// A finite f32 from a field, or an error naming the line and column.
pub(crate) fn number(text: &str, line: usize, column: &str) -> Result<f32> {
    let v: f32 = text
        .parse()
        .map_err(|_| anyhow!("line {line}, column {column}: '{text}' is not a number"))?;
    if !v.is_finite() {
        bail!("line {line}, column {column}: '{text}' is not a finite number");
    }
    Ok(v)
}

/// A frame number (the frame's file stem as a number).
pub(crate) fn frame_number(text: &str, line: usize) -> Result<u64> {
    text.parse()
        .map_err(|_| anyhow!("line {line}, column frame: '{text}' is not a frame number"))
}

/// Reads `groundTruth.csv` or the tracker's `joints.csv`.
pub fn read(path: &Path) -> Result<JointTrack> {
    read_unmarked(path).bad_input()
}

fn read_unmarked(path: &Path) -> Result<JointTrack> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    parse(&text).with_context(|| format!("{}", path.display()))
}

/// Writes the per-frame joint layout atomically.
pub fn write(path: &Path, track: &JointTrack) -> Result<()> {
    crate::io::atomic::write_bytes(path, to_string(track).as_bytes())
}

/// Parses the per-frame joint layout; rows come out sorted by frame.
pub fn parse(text: &str) -> Result<JointTrack> {
    let mut lines = numbered_lines(text);
    let (header_line, header) = lines
        .next()
        .ok_or_else(|| anyhow!("empty file: no header row"))?;
    let names = column_names();
    let columns = locate(&fields(header), &names, header_line)?;
    let need = columns.iter().max().map_or(0, |m| m + 1);
    let frame_column = columns.first().copied().unwrap_or(0);
    let mut rows: Vec<(u64, usize, JointSet)> = Vec::new();
    for (line, text) in lines {
        let row = fields(text);
        let frame = frame_number(field(&row, frame_column, line, need)?, line)?;
        let mut joints: JointSet = [None; 13];
        for (j, joint) in joints.iter_mut().enumerate() {
            let mut xyz = [0.0f32; 3];
            let mut known = true;
            for (a, value) in xyz.iter_mut().enumerate() {
                let c = 1 + 3 * j + a;
                let (Some(&index), Some(name)) = (columns.get(c), names.get(c)) else {
                    bail!("internal: column {c} not located");
                };
                let f = field(&row, index, line, need)?;
                if f.is_empty() || f.eq_ignore_ascii_case("nan") {
                    known = false;
                } else {
                    *value = number(f, line, name)?;
                }
            }
            if known {
                *joint = Some(Point3::from(xyz));
            }
        }
        rows.push((frame, line, joints));
    }
    rows.sort_by_key(|(f, l, _)| (*f, *l));
    if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
        bail!(
            "line {}: frame {} appears twice (also on line {})",
            w[1].1,
            w[1].0,
            w[0].1
        );
    }
    Ok(JointTrack {
        frames: rows.into_iter().map(|(f, _, j)| (f, j)).collect(),
    })
}

/// Formats the per-frame joint layout; unknown joints are written as empty fields.
pub fn to_string(track: &JointTrack) -> String {
    let mut s = column_names().join(";");
    s.push('\n');
    for (frame, joints) in &track.frames {
        let _ = write!(s, "{frame}");
        for j in joints {
            match j {
                Some(p) => {
                    let _ = write!(s, ";{};{};{}", p.x, p.y, p.z);
                }
                None => s.push_str(";;;"),
            }
        }
        s.push('\n');
    }
    s
}

/// Reads a rest-pose `joint;x;y;z` file.
pub fn read_named_joints(path: &Path) -> Result<Vec<(String, Point3<f32>)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    parse_named_joints(&text).with_context(|| format!("{}", path.display()))
}

/// Writes a rest-pose `joint;x;y;z` file atomically.
pub fn write_named_joints(path: &Path, joints: &[(String, Point3<f32>)]) -> Result<()> {
    crate::io::atomic::write_bytes(path, named_joints_to_string(joints).as_bytes())
}

/// Parses `joint;x;y;z` rows. The header row is optional (a first field `joint` marks it, and
/// then columns are found by name); every coordinate must be a finite number and each joint
/// name appear once.
pub fn parse_named_joints(text: &str) -> Result<Vec<(String, Point3<f32>)>> {
    let mut lines = numbered_lines(text).peekable();
    let wanted: Vec<String> = ["joint", "x", "y", "z"].map(String::from).to_vec();
    let mut columns = vec![0, 1, 2, 3];
    if let Some(&(line, first)) = lines.peek() {
        let header = fields(first);
        if header
            .first()
            .is_some_and(|f| f.eq_ignore_ascii_case("joint"))
        {
            columns = locate(&header, &wanted, line)?;
            lines.next();
        }
    }
    let need = columns.iter().max().map_or(0, |m| m + 1);
    let mut out: Vec<(String, Point3<f32>)> = Vec::new();
    let mut seen = std::collections::HashMap::new();
    for (line, text) in lines {
        let row = fields(text);
        let get = |c: usize| -> Result<&str> {
            let index = columns.get(c).copied().unwrap_or(c);
            field(&row, index, line, need)
        };
        let name = get(0)?;
        if name.is_empty() {
            bail!("line {line}, column joint: empty joint name");
        }
        let x = number(get(1)?, line, "x")?;
        let y = number(get(2)?, line, "y")?;
        let z = number(get(3)?, line, "z")?;
        if let Some(first) = seen.insert(name.to_string(), line) {
            bail!("line {line}: joint '{name}' appears twice (also on line {first})");
        }
        out.push((name.to_string(), Point3::new(x, y, z)));
    }
    Ok(out)
}

/// Formats `joint;x;y;z` rows under a header row.
pub fn named_joints_to_string(joints: &[(String, Point3<f32>)]) -> String {
    let mut s = String::from("joint;x;y;z\n");
    for (name, p) in joints {
        let _ = writeln!(s, "{name};{};{};{}", p.x, p.y, p.z);
    }
    s
}
