//! `.calib` camera calibration files (the RGBDAcquisition text layout): one value per line, in
//! sections introduced by `%I`, `%D`, `%T`, `%R`, `%NF`, `%UNIT`, `%RT4*4`, `%Width`, `%Height`.
//! Numbers always use a dot as decimal separator; `f64::from_str` is locale-free, and a comma is
//! refused with a message rather than silently misread.

use crate::error::InputResult;
use crate::geom::camera::{Calibration, Intrinsics};
use crate::geom::transform;
use anyhow::{Context, Result, bail};
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::fmt::Write as _;
use std::path::Path;

/// Largest image side accepted: anything above is a corrupt file, not a camera.
pub const MAX_IMAGE_SIDE: u32 = 100_000;

/// The sections of the format and how many values each holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Section {
    Intrinsics,
    Distortion,
    Translation,
    Rotation,
    NearFar,
    Unit,
    Matrix,
    Width,
    Height,
}

impl Section {
    const ALL: [Section; 9] = [
        Section::Intrinsics,
        Section::Distortion,
        Section::Translation,
        Section::Rotation,
        Section::NearFar,
        Section::Unit,
        Section::Matrix,
        Section::Width,
        Section::Height,
    ];

    fn tag(self) -> &'static str {
        match self {
            Section::Intrinsics => "%I",
            Section::Distortion => "%D",
            Section::Translation => "%T",
            Section::Rotation => "%R",
            Section::NearFar => "%NF",
            Section::Unit => "%UNIT",
            Section::Matrix => "%RT4*4",
            Section::Width => "%Width",
            Section::Height => "%Height",
        }
    }

    fn count(self) -> usize {
        match self {
            Section::Intrinsics => 9,
            Section::Distortion => 5,
            Section::Translation | Section::Rotation => 3,
            Section::NearFar => 2,
            Section::Unit | Section::Width | Section::Height => 1,
            Section::Matrix => 16,
        }
    }

    fn from_tag(line: &str) -> Option<Section> {
        Section::ALL.into_iter().find(|s| s.tag() == line)
    }

    fn index(self) -> usize {
        Section::ALL.iter().position(|s| *s == self).unwrap_or(0)
    }
}

/// Parses one number, refusing commas and non-finite values with a message naming the line.
fn parse_number(token: &str, line_no: usize) -> Result<f64> {
    if token.contains(',') {
        bail!(
            "line {line_no}: '{token}' uses a comma; calib values use a dot as decimal separator"
        );
    }
    let v: f64 = token
        .parse()
        .map_err(|_| anyhow::anyhow!("line {line_no}: '{token}' is not a number"))?;
    if !v.is_finite() {
        bail!("line {line_no}: value '{token}' is not finite");
    }
    Ok(v)
}

/// An image side from a `%Width`/`%Height` value or an `%ImageWidth=` comment.
fn parse_side(v: f64, what: &str, line_no: usize) -> Result<u32> {
    if v.fract() != 0.0 || v < 1.0 || v > MAX_IMAGE_SIDE as f64 {
        bail!(
            "line {line_no}: image {what} {v} must be a whole number of pixels in 1..={MAX_IMAGE_SIDE}"
        );
    }
    Ok(v as u32)
}

/// Parses the text of a `.calib` file. Missing sections keep their defaults (the default sensor
/// of `Intrinsics::DEFAULT`, no distortion, reference camera, default near/far, unit 1 mm).
pub fn parse(text: &str) -> Result<Calibration> {
    let sections = read_sections(text)?;
    sections.check_complete()?;
    let (width, height) = sections.image_size()?;
    let intrinsics = sections.intrinsics(width, height)?;

    let mut calib = Calibration::new(intrinsics);
    if let Some((_, d)) = sections.get(Section::Distortion) {
        calib.distortion.copy_from_slice(d);
    }
    if let Some((l, nf)) = sections.get(Section::NearFar) {
        let (near, far) = (nf[0], nf[1]);
        if near < 0.0 || near >= far {
            bail!("section %NF (line {l}): near {near} mm must be >= 0 and below far {far} mm");
        }
        calib.near_mm = near;
        calib.far_mm = far;
    }
    if let Some((l, u)) = sections.get(Section::Unit) {
        if u[0] <= 0.0 {
            bail!(
                "section %UNIT (line {l}): depth unit {} mm must be > 0",
                u[0]
            );
        }
        calib.depth_unit_mm = u[0];
    }
    calib.camera_from_world = sections.extrinsic()?;
    Ok(calib)
}

/// The values of each section as read, with the line each section started on (for error
/// messages), and the image size `%ImageWidth=` / `%ImageHeight=` comments give.
struct Sections {
    values: [Option<(usize, Vec<f64>)>; 9],
    comment_width: Option<u32>,
    comment_height: Option<u32>,
}

fn read_sections(text: &str) -> Result<Sections> {
    let mut sections = Sections {
        values: Default::default(),
        comment_width: None,
        comment_height: None,
    };
    let mut current: Option<Section> = None;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(comment) = line.strip_prefix('%') {
            current = Section::from_tag(line);
            if let Some(s) = current {
                sections.values[s.index()] = Some((line_no, Vec::with_capacity(s.count())));
            } else if let Some((key, value)) = comment.split_once('=') {
                sections.read_size_comment(key, value, line_no)?;
            }
            continue;
        }
        let Some(section) = current else {
            bail!("line {line_no}: value '{line}' outside any section");
        };
        let Some((_, list)) = sections.values[section.index()].as_mut() else {
            bail!("line {line_no}: value '{line}' outside any section");
        };
        for token in line.split_whitespace() {
            let v = parse_number(token, line_no)?;
            if list.len() == section.count() {
                bail!(
                    "line {line_no}: section {} takes {} values, found more",
                    section.tag(),
                    section.count()
                );
            }
            list.push(v);
        }
    }
    Ok(sections)
}

impl Sections {
    /// A `%key=value` comment; only the image size ones are read, other comments are free text.
    fn read_size_comment(&mut self, key: &str, value: &str, line_no: usize) -> Result<()> {
        let key = key.trim();
        let is_width = key.eq_ignore_ascii_case("ImageWidth");
        let is_height = key.eq_ignore_ascii_case("ImageHeight");
        if is_width || is_height {
            let what = if is_width { "width" } else { "height" };
            let side = parse_side(parse_number(value.trim(), line_no)?, what, line_no)?;
            if is_width {
                self.comment_width = Some(side);
            } else {
                self.comment_height = Some(side);
            }
        }
        Ok(())
    }

    fn check_complete(&self) -> Result<()> {
        for s in Section::ALL {
            if let Some((line_no, list)) = &self.values[s.index()]
                && list.len() < s.count()
            {
                bail!(
                    "section {} (line {line_no}) has {} values, needs {}",
                    s.tag(),
                    list.len(),
                    s.count()
                );
            }
        }
        Ok(())
    }

    fn get(&self, s: Section) -> Option<(usize, &[f64])> {
        self.values[s.index()]
            .as_ref()
            .map(|(l, v)| (*l, v.as_slice()))
    }

    /// `%Width` and `%Height`, else the size comments, else the default sensor's.
    fn image_size(&self) -> Result<(u32, u32)> {
        let width = match self.get(Section::Width) {
            Some((l, v)) => parse_side(v[0], "width", l)?,
            None => self.comment_width.unwrap_or(Intrinsics::DEFAULT.width),
        };
        let height = match self.get(Section::Height) {
            Some((l, v)) => parse_side(v[0], "height", l)?,
            None => self.comment_height.unwrap_or(Intrinsics::DEFAULT.height),
        };
        Ok((width, height))
    }

    fn intrinsics(&self, width: u32, height: u32) -> Result<Intrinsics> {
        Ok(match self.get(Section::Intrinsics) {
            Some((l, k)) => {
                let (fx, fy) = (k[0], k[4]);
                if fx <= 0.0 || fy <= 0.0 {
                    bail!("section %I (line {l}): focal lengths fx = {fx}, fy = {fy} must be > 0");
                }
                // A principal point half an image outside the image is no lens any sensor has:
                // most often the values of another resolution, or columns swapped.
                let (w, h) = (width as f64, height as f64);
                if !(-0.5 * w..=1.5 * w).contains(&k[2]) || !(-0.5 * h..=1.5 * h).contains(&k[5]) {
                    bail!(
                        "section %I (line {l}): principal point ({}, {}) lies far outside the {width}x{height} image",
                        k[2],
                        k[5]
                    );
                }
                Intrinsics {
                    width,
                    height,
                    fx,
                    fy,
                    cx: k[2],
                    cy: k[5],
                }
            }
            // The default sensor, rescaled when the file names another image size.
            None if (width, height) == (Intrinsics::DEFAULT.width, Intrinsics::DEFAULT.height) => {
                Intrinsics::DEFAULT
            }
            None => Intrinsics::DEFAULT.scaled_to(width, height),
        })
    }

    /// The `%RT4*4` matrix, else one from `%T` and `%R` (Rodrigues), else none (the
    /// reference camera).
    fn extrinsic(&self) -> Result<Option<Matrix4<f64>>> {
        if let Some((l, m)) = self.get(Section::Matrix) {
            let m = Matrix4::from_row_slice(m);
            check_rigid(&m, l)?;
            return Ok(Some(m));
        }
        let t = self
            .get(Section::Translation)
            .map(|(_, t)| Vector3::new(t[0], t[1], t[2]));
        let r = self
            .get(Section::Rotation)
            .map(|(_, r)| Vector3::new(r[0], r[1], r[2]));
        if t.is_none() && r.is_none() {
            return Ok(None);
        }
        let rot = transform::rotation_from_rodrigues(r.unwrap_or_else(Vector3::zeros));
        let m = transform::from_rotation_translation(&rot, &t.unwrap_or_else(Vector3::zeros));
        check_rigid(&m, self.get(Section::Translation).map_or(0, |(l, _)| l))?;
        Ok(Some(m))
    }
}

/// Cameras of one sensor, or of one room, are rigidly placed within metres of each other.
const MAX_BASELINE_MM: f64 = 100_000.0;

/// An extrinsic maps points into the camera: a collapsed or mirrored 3x3 part, or a last row
/// that is not (0 0 0 1), maps none the way a camera sees them (a general matrix is kept:
/// some tools fold a scale into it).
fn check_rigid(m: &Matrix4<f64>, line_no: usize) -> Result<()> {
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let det = r.determinant();
    let bottom = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if det <= 1e-9 || bottom != [0.0, 0.0, 0.0, 1.0] {
        bail!(
            "the extrinsic (line {line_no}) maps no camera: its 3x3 part has determinant {det:.3e} (collapsed or mirrored) or its last row {bottom:?} is not 0 0 0 1; %RT4*4 is row-major"
        );
    }
    let t = m.fixed_view::<3, 1>(0, 3).norm();
    if t > MAX_BASELINE_MM {
        bail!(
            "the extrinsic (line {line_no}) places the camera {:.0} m away: the translation is in mm",
            t / 1000.0
        );
    }
    Ok(())
}

/// Reads and parses a `.calib` file; errors name the file.
pub fn read(path: &Path) -> Result<Calibration> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    std::str::from_utf8(&bytes)
        .map_err(|e| anyhow::anyhow!("not UTF-8 text ({e})"))
        .and_then(parse)
        .with_context(|| format!("{}", path.display()))
        .bad_input()
}

/// The `.calib` text of a calibration: shortest round-tripping decimals, so parse(to_string(c))
/// gives back `c` exactly (extrinsics through %T/%R to ~1e-12).
pub fn to_string(calib: &Calibration) -> String {
    let mut s = String::from("% Calibration written by avatar (lengths in mm)\n");
    let k = &calib.intrinsics;
    let mut section = |tag: &str, vals: &[f64]| {
        let _ = writeln!(s, "{tag}");
        for v in vals {
            let _ = writeln!(s, "{v}");
        }
    };
    section("%Width", &[k.width as f64]);
    section("%Height", &[k.height as f64]);
    section("%I", &[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]);
    section("%D", &calib.distortion);
    if let Some(m) = &calib.camera_from_world {
        if transform::is_rigid(m, 1e-9) {
            let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
            let rv = transform::rodrigues_from_rotation(&r);
            section("%T", &[m[(0, 3)], m[(1, 3)], m[(2, 3)]]);
            section("%R", &[rv.x, rv.y, rv.z]);
        } else {
            let rows: Vec<f64> = (0..4)
                .flat_map(|r| (0..4).map(move |c| (r, c)))
                .map(|(r, c)| m[(r, c)])
                .collect();
            section("%RT4*4", &rows);
        }
    }
    section("%NF", &[calib.near_mm, calib.far_mm]);
    section("%UNIT", &[calib.depth_unit_mm]);
    s
}

/// Writes a `.calib` file atomically.
pub fn write(path: &Path, calib: &Calibration) -> Result<()> {
    crate::io::atomic::write_bytes(path, to_string(calib).as_bytes())
}

/// The calibration of a recording folder: `depth.calib`, else `color.calib` (registered
/// cameras), else the default sensor. The message, when there is one, is a warning for the user:
/// defaults were used, or colour and depth are not registered (depth's calibration is returned).
/// `color.calib` when both files exist and describe different cameras (an unregistered
/// sensor: the tracker then maps detections through both), else None.
pub fn load_unregistered_color(dir: &Path) -> Result<Option<Calibration>> {
    let (depth_path, color_path) = (dir.join("depth.calib"), dir.join("color.calib"));
    if !(depth_path.is_file() && color_path.is_file()) {
        return Ok(None);
    }
    let (d, c) = (read(&depth_path)?, read(&color_path)?);
    Ok((d != c).then_some(c))
}

pub fn load_or_default(dir: &Path) -> Result<(Calibration, Option<String>)> {
    let depth_path = dir.join("depth.calib");
    let color_path = dir.join("color.calib");
    let depth = depth_path
        .is_file()
        .then(|| read(&depth_path))
        .transpose()?;
    let color = color_path
        .is_file()
        .then(|| read(&color_path))
        .transpose()?;
    Ok(match (depth, color) {
        (Some(d), Some(c)) => {
            let warning =
                (d.intrinsics != c.intrinsics || d.distortion != c.distortion).then(|| {
                    format!(
                        "{} and {} differ: colour and depth are not registered; the depth camera \
                     is the reference and detections are carried into it through both",
                        color_path.display(),
                        depth_path.display()
                    )
                });
            (d, warning)
        }
        (Some(d), None) => (d, None),
        (None, Some(c)) => (c, None),
        (None, None) => {
            let k = Intrinsics::DEFAULT;
            let warning = format!(
                "no depth.calib or color.calib in {}: using the default calibration \
                 ({}x{}, fx = fy = {}, cx = {}, cy = {})",
                dir.display(),
                k.width,
                k.height,
                k.fx,
                k.cx,
                k.cy
            );
            (Calibration::default(), Some(warning))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn impossible_cameras_are_refused_with_the_section() {
        let base = "%I\n500 0 320\n0 500 240\n0 0 1\n";
        assert!(parse(base).is_ok());
        let far = "%I\n500 0 1500\n0 500 240\n0 0 1\n";
        let e = parse(far).unwrap_err().to_string();
        assert!(e.contains("principal point"), "{e}");
        let mirrored = format!("{base}%RT4*4\n-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
        let e = parse(&mirrored).unwrap_err().to_string();
        assert!(e.contains("maps no camera"), "{e}");
        let column_major = format!("{base}%RT4*4\n1 0 0 0\n0 1 0 0\n0 0 1 0\n25 0 0 1\n");
        let e = parse(&column_major).unwrap_err().to_string();
        assert!(e.contains("row-major"), "{e}");
        let metres_as_mm = format!("{base}%T\n25000000\n0\n0\n");
        let e = parse(&metres_as_mm).unwrap_err().to_string();
        assert!(e.contains("in mm"), "{e}");
        let fine = format!("{base}%T\n25\n0\n0\n%R\n0\n0.02\n0\n");
        assert!(parse(&fine).unwrap().camera_from_world.is_some());
    }

    #[test]
    fn empty_text_gives_the_default_calibration() {
        assert_eq!(parse("").unwrap(), Calibration::default());
        assert_eq!(
            parse("%just a comment\n\n").unwrap(),
            Calibration::default()
        );
    }

    #[test]
    fn written_text_starts_with_a_comment_and_parses_back() {
        let c = Calibration::default();
        let s = to_string(&c);
        assert!(s.starts_with("% "), "{s}");
        assert_eq!(parse(&s).unwrap(), c);
    }
}
