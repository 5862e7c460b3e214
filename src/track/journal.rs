//! The journal a recorded run keeps in its output folder, so that a run stopped at any moment
//! (killed, out of power) can be resumed (`avatar track --resume`) with the same result as a
//! run never stopped.
//!
//! One line per frame, handed to the system as soon as the frame is tracked (a killed process
//! loses nothing written) and synced to the disk once [`SYNC_EVERY`] has passed since the last
//! sync (a power cut loses at most that much; a sync every frame, 8-50 ms each on a loaded
//! machine, would cost a fast GPU run a large share of its frame time). A line holds what the
//! outputs need from the frame (the pose and joints, the summary's counts and warnings) and the
//! tracker's whole state after it (`Tracker::carried`). The state rides in the frame's own line
//! rather than in a checkpoint file beside it, so the two can never disagree: the last intact
//! line is both the last frame written and the state to continue from. Each line ends in a
//! checksum of its text; a line torn by the stop (no newline, or a checksum that does not
//! match) is dropped and that frame tracked again. Floats are stored as their bits, so a resumed
//! run writes the very numbers an unbroken one does.
//!
//! The first line says what the run belongs to (sequence, model, options); a resume against
//! anything else is refused, naming the difference. The journal is removed once the outputs
//! are written.

use super::options::TrackOptions;
use super::run::RunOptions;
use super::tracker::{Carried, FrameEstimate};
use crate::body::Model;
use crate::body::pose::{POSE_LEN, PoseVec};
use crate::geom::plane::Plane;
use crate::io::sequence::Sequence;
use anyhow::{Context, Result, bail};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The journal's name in the output folder.
pub const FILE: &str = "track.journal";

/// The longest a journalled frame waits to reach the disk.
pub const SYNC_EVERY: Duration = Duration::from_secs(1);

/// Bumped whenever a line's meaning changes, so an old journal is refused rather than misread.
const FORMAT: u32 = 1;

/// What a journal belongs to; a resumed run must match it field by field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Header {
    format: u32,
    /// The program's version: another build may track differently.
    avatar: String,
    /// The sequence folder (canonical).
    sequence: String,
    /// The frames' names and the calibration.
    sequence_digest: String,
    model_digest: String,
    options_digest: String,
    /// The scorer the device choice gave (`--device auto` may find another one).
    scorer: String,
    /// Frames to track (`--frames`).
    frames: usize,
    /// The detections folder (`--joints`, or the built-in detector's).
    joints: Option<String>,
    /// Every how many frames a log is written, when one is.
    log_every: Option<usize>,
    /// The frames a wrong pose is forced at (`--force-wrong-pose`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    wrong_pose_at: Vec<usize>,
}

impl Header {
    /// What a run of `seq` with these settings writes into its journal's first line.
    pub(crate) fn new(
        seq: &Sequence,
        model: &Model,
        options: &TrackOptions,
        scorer: &str,
        run: &RunOptions,
        frames: usize,
    ) -> Header {
        let canonical = |p: &Path| {
            std::fs::canonicalize(p)
                .unwrap_or_else(|_| p.to_path_buf())
                .display()
                .to_string()
        };
        Header {
            format: FORMAT,
            avatar: env!("CARGO_PKG_VERSION").to_string(),
            sequence: canonical(seq.dir()),
            sequence_digest: digest_of(&(seq.stems(), seq.calibration())),
            model_digest: digest_of(model),
            options_digest: digest_of(options),
            scorer: scorer.to_string(),
            frames,
            joints: run.joints_dir.as_deref().map(canonical),
            log_every: run.log.then_some(run.log_every.max(1)),
            wrong_pose_at: run.wrong_pose_at.clone(),
        }
    }

    /// Why a run with `self`'s settings cannot continue the journal `was` written for: the
    /// first difference, in the user's words.
    fn mismatch(&self, was: &Header) -> Option<String> {
        let differs = |what: &str, a: &dyn std::fmt::Debug, b: &dyn std::fmt::Debug| {
            Some(format!("{what} (the journal's {a:?}, this run's {b:?})"))
        };
        if was.format != self.format || was.avatar != self.avatar {
            return differs(
                "it was written by another version of avatar",
                &(&was.avatar, was.format),
                &(&self.avatar, self.format),
            );
        }
        if was.sequence != self.sequence || was.sequence_digest != self.sequence_digest {
            return differs(
                "it belongs to another sequence",
                &was.sequence,
                &self.sequence,
            );
        }
        if was.model_digest != self.model_digest {
            return differs(
                "it was tracked with another model",
                &was.model_digest,
                &self.model_digest,
            );
        }
        if was.options_digest != self.options_digest {
            return Some(
                "it was tracked with other tracking options (particles, generations, weights, \
                 tile, seed, device or the ablation flags)"
                    .into(),
            );
        }
        if was.scorer != self.scorer {
            return differs("it was scored on another device", &was.scorer, &self.scorer);
        }
        if was.frames != self.frames {
            return differs(
                "it tracks another number of frames (--frames)",
                &was.frames,
                &self.frames,
            );
        }
        if was.joints != self.joints {
            return differs(
                "it read other detections (--joints)",
                &was.joints,
                &self.joints,
            );
        }
        if was.log_every != self.log_every {
            return differs(
                "it logged otherwise (--log, --log-every)",
                &was.log_every,
                &self.log_every,
            );
        }
        if was.wrong_pose_at != self.wrong_pose_at {
            return differs(
                "it forced wrong poses at other frames (--force-wrong-pose)",
                &was.wrong_pose_at,
                &self.wrong_pose_at,
            );
        }
        None
    }
}

/// How one frame ended, as the run's outputs and summary count it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Outcome {
    Tracked(Box<Tracked>),
    /// No detection and nothing to carry over.
    Untracked,
    /// The frame's depth could not be read.
    Unreadable,
}

/// A tracked frame's part of the outputs.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tracked {
    pub frame: u64,
    pub pose: [f32; POSE_LEN],
    pub joints: [Point3<f32>; 13],
    pub without_detections: bool,
    pub initialised: bool,
    pub lost: bool,
    pub unswapped: bool,
    pub evaluations: usize,
}

impl Tracked {
    pub(crate) fn of(frame: u64, e: &FrameEstimate) -> Tracked {
        Tracked {
            frame,
            pose: e.pose.to_vector(),
            joints: e.joints,
            without_detections: e.detected == 0,
            initialised: e.initialised,
            lost: e.lost,
            unswapped: e.unswapped.iter().any(|&u| u),
            evaluations: e.evaluations,
        }
    }
}

/// One frame's line.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Entry {
    /// The frame's place in the sequence (0 first).
    pub index: usize,
    pub outcome: Outcome,
    /// The warnings the frame added to the summary, in order.
    pub warnings: Vec<String>,
    /// Seconds spent tracking it (for the summary's fps over the whole run).
    pub tracking_s: f64,
    /// A wrong pose was forced on the tracker before it (`--force-wrong-pose`).
    pub forced_wrong_pose: bool,
    /// The tracker's state after it.
    pub state: Carried,
}

/// The journal open for appending.
pub(crate) struct Journal {
    path: PathBuf,
    file: File,
    synced: Instant,
}

impl Journal {
    /// A new journal for a run from its first frame, replacing any earlier one.
    pub(crate) fn create(path: &Path, header: &Header) -> Result<Journal> {
        let line = seal(&serde_json::to_string(header)?);
        crate::io::atomic::write_bytes(path, line.as_bytes())?;
        Journal::open(path)
    }

    /// The journal at `path` checked against `header`, cut back to its last intact line: the
    /// frames it holds, and the journal open to take the next.
    pub(crate) fn resume(path: &Path, header: &Header) -> Result<(Journal, Vec<Entry>)> {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                crate::bail_input!(
                    "{}: nothing to resume: there is no journal (the run finished, or was never \
                     started into this folder); run without --resume",
                    path.display()
                )
            }
            Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
        };
        let (was, entries, intact) = parse(&bytes).map_err(|e| {
            crate::error::bad_input(e.context(format!("{}: not a usable journal", path.display())))
        })?;
        if let Some(why) = header.mismatch(&was) {
            crate::bail_input!(
                "{}: cannot resume: {why}; resume with the same sequence, model and options, or \
                 run without --resume to start afresh",
                path.display()
            );
        }
        if entries.len() > header.frames {
            crate::bail_input!(
                "{}: holds {} frames, more than the {} this run tracks",
                path.display(),
                entries.len(),
                header.frames
            );
        }
        let file = OpenOptions::new()
            .write(true)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        // A torn last line goes, so the next frame's line follows the last intact one.
        file.set_len(intact as u64)
            .with_context(|| format!("cannot cut back {}", path.display()))?;
        drop(file);
        Ok((Journal::open(path)?, entries))
    }

    fn open(path: &Path) -> Result<Journal> {
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        Ok(Journal {
            path: path.to_path_buf(),
            file,
            synced: Instant::now(),
        })
    }

    /// Appends one frame's line (one unbuffered write), and syncs the journal to the disk when
    /// the last sync is [`SYNC_EVERY`] old.
    pub(crate) fn append(&mut self, entry: &Entry) -> Result<()> {
        let line = seal(&serde_json::to_string(&Line::from(entry))?);
        self.file
            .write_all(line.as_bytes())
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        if self.synced.elapsed() >= SYNC_EVERY {
            self.file
                .sync_data()
                .with_context(|| format!("cannot sync {}", self.path.display()))?;
            self.synced = Instant::now();
        }
        Ok(())
    }

    /// The run is complete and its outputs written: the journal goes.
    pub(crate) fn remove(self) -> Result<()> {
        drop(self.file);
        std::fs::remove_file(&self.path)
            .with_context(|| format!("cannot remove {}", self.path.display()))
    }
}

/// A line as written: its text, a tab (which JSON escapes inside strings), its checksum.
fn seal(text: &str) -> String {
    format!("{text}\t{:016x}\n", fnv1a(text.as_bytes()))
}

/// The header, the frames in order, and the length of the intact part. Only the last line may
/// be damaged (the stop tore it); damage before an intact line is corruption and refused.
fn parse(bytes: &[u8]) -> Result<(Header, Vec<Entry>, usize)> {
    let mut lines = Vec::new();
    let mut at = 0;
    while let Some(n) = bytes[at..].iter().position(|&b| b == b'\n') {
        lines.push((at, &bytes[at..at + n]));
        at += n + 1;
    }
    let torn_tail = at < bytes.len();
    let Some(((_, first), rest)) = lines.split_first() else {
        bail!("no complete first line");
    };
    let header: Header = serde_json::from_str(unseal(first).context("its first line is damaged")?)
        .context("its first line is not a journal's header")?;
    let mut entries = Vec::with_capacity(rest.len());
    let mut intact = first.len() + 1;
    for (i, (start, line)) in rest.iter().enumerate() {
        let read = unseal(line).and_then(|text| {
            let l: Line = serde_json::from_str(text)?;
            l.entry()
        });
        match read {
            Ok(e) if e.index == entries.len() => {
                entries.push(e);
                intact = start + line.len() + 1;
            }
            Ok(e) => bail!(
                "line {} is frame {} where frame {} was due",
                i + 2,
                e.index,
                entries.len()
            ),
            Err(_) if i + 1 == rest.len() && !torn_tail => break,
            Err(e) => return Err(e.context(format!("line {} is damaged", i + 2))),
        }
    }
    Ok((header, entries, intact))
}

/// A line's text once its checksum has been checked.
fn unseal(line: &[u8]) -> Result<&str> {
    let line = std::str::from_utf8(line).context("not UTF-8")?;
    let (text, sum) = line.rsplit_once('\t').context("no checksum")?;
    if u64::from_str_radix(sum, 16).ok() != Some(fnv1a(text.as_bytes())) {
        bail!("its checksum does not match");
    }
    Ok(text)
}

/// FNV-1a, 64 bits: a torn line's checksum, and the digests of what a journal belongs to.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    h.feed(bytes);
    h.0
}

struct Fnv(u64);

impl Fnv {
    fn feed(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
}

impl std::fmt::Write for Fnv {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        self.feed(s.as_bytes());
        Ok(())
    }
}

/// A digest of everything `value` holds, streamed through its `Debug` form (every float
/// printed so that it reads back as itself, so two values share a digest only when equal).
pub(crate) fn digest_of(value: &dyn std::fmt::Debug) -> String {
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    let _ = write!(h, "{value:?}");
    format!("{:016x}", h.0)
}

/// Floats as the hex of their bits, 8 digits each: exact, and shorter than decimals.
fn hex_floats(values: impl IntoIterator<Item = f32>) -> String {
    let mut s = String::new();
    for v in values {
        let _ = write!(s, "{:08x}", v.to_bits());
    }
    s
}

fn floats_of(hex: &str, n: usize) -> Result<Vec<f32>> {
    if hex.len() != 8 * n || !hex.is_ascii() {
        bail!("expected {n} floats, found {} hex digits", hex.len());
    }
    (0..n)
        .map(|i| {
            u32::from_str_radix(&hex[8 * i..8 * i + 8], 16)
                .map(f32::from_bits)
                .context("not a hex float")
        })
        .collect()
}

fn pose_of(hex: &str) -> Result<PoseVec> {
    let v = floats_of(hex, POSE_LEN)?;
    let mut p = [0.0; POSE_LEN];
    p.copy_from_slice(&v);
    Ok(PoseVec(p))
}

/// A frame's line as JSON.
#[derive(Serialize, Deserialize)]
struct Line {
    index: usize,
    /// "tracked", "untracked" or "unreadable".
    outcome: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tracked: Option<TrackedLine>,
    warnings: Vec<String>,
    tracking_s: f64,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    forced_wrong_pose: bool,
    state: StateLine,
}

#[derive(Serialize, Deserialize)]
struct TrackedLine {
    frame: u64,
    pose: String,
    joints: String,
    without_detections: bool,
    initialised: bool,
    lost: bool,
    unswapped: bool,
    evaluations: usize,
}

#[derive(Serialize, Deserialize)]
struct StateLine {
    /// Normal then offset.
    floor: Option<String>,
    floor_tried: bool,
    previous: Option<String>,
    history: Vec<String>,
    lost: bool,
    misses: usize,
    swap_runs: [usize; 2],
    /// The E_D level's frames (hex floats, oldest first); absent in journals written before
    /// the depth half of the loss test.
    #[serde(default)]
    depth_fits: String,
    /// Frames in a row E_D stayed raised (absent before the drift test: 0).
    #[serde(default)]
    depth_raised: usize,
}

impl From<&Entry> for Line {
    fn from(e: &Entry) -> Line {
        let (outcome, tracked) = match &e.outcome {
            Outcome::Tracked(t) => (
                "tracked",
                Some(TrackedLine {
                    frame: t.frame,
                    pose: hex_floats(t.pose),
                    joints: hex_floats(t.joints.iter().flat_map(|p| [p.x, p.y, p.z])),
                    without_detections: t.without_detections,
                    initialised: t.initialised,
                    lost: t.lost,
                    unswapped: t.unswapped,
                    evaluations: t.evaluations,
                }),
            ),
            Outcome::Untracked => ("untracked", None),
            Outcome::Unreadable => ("unreadable", None),
        };
        let s = &e.state;
        Line {
            index: e.index,
            outcome: outcome.into(),
            tracked,
            warnings: e.warnings.clone(),
            tracking_s: e.tracking_s,
            forced_wrong_pose: e.forced_wrong_pose,
            state: StateLine {
                floor: s
                    .floor
                    .map(|f| hex_floats([f.normal.x, f.normal.y, f.normal.z, f.offset])),
                floor_tried: s.floor_tried,
                previous: s.previous.map(|p| hex_floats(p.0)),
                history: s.history.iter().map(|p| hex_floats(p.0)).collect(),
                lost: s.lost,
                misses: s.misses,
                swap_runs: s.swap_runs,
                depth_fits: hex_floats(s.depth_fits.iter().copied()),
                depth_raised: s.depth_raised,
            },
        }
    }
}

impl Line {
    fn entry(self) -> Result<Entry> {
        let outcome = match (self.outcome.as_str(), self.tracked) {
            ("tracked", Some(t)) => {
                let j = floats_of(&t.joints, 39)?;
                Outcome::Tracked(Box::new(Tracked {
                    frame: t.frame,
                    pose: pose_of(&t.pose)?.0,
                    joints: std::array::from_fn(|i| {
                        Point3::new(j[3 * i], j[3 * i + 1], j[3 * i + 2])
                    }),
                    without_detections: t.without_detections,
                    initialised: t.initialised,
                    lost: t.lost,
                    unswapped: t.unswapped,
                    evaluations: t.evaluations,
                }))
            }
            ("untracked", None) => Outcome::Untracked,
            ("unreadable", None) => Outcome::Unreadable,
            (other, _) => bail!("frame outcome {other:?} does not fit its fields"),
        };
        let s = self.state;
        let floor = match s.floor {
            Some(h) => {
                let f = floats_of(&h, 4)?;
                Some(Plane {
                    normal: Vector3::new(f[0], f[1], f[2]),
                    offset: f[3],
                })
            }
            None => None,
        };
        Ok(Entry {
            index: self.index,
            outcome,
            warnings: self.warnings,
            tracking_s: self.tracking_s,
            forced_wrong_pose: self.forced_wrong_pose,
            state: Carried {
                floor,
                floor_tried: s.floor_tried,
                previous: s.previous.as_deref().map(pose_of).transpose()?,
                history: s
                    .history
                    .iter()
                    .map(|h| pose_of(h))
                    .collect::<Result<_>>()?,
                lost: s.lost,
                misses: s.misses,
                swap_runs: s.swap_runs,
                depth_fits: floats_of(&s.depth_fits, s.depth_fits.len() / 8)?,
                depth_raised: s.depth_raised,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            format: FORMAT,
            avatar: "0".into(),
            sequence: "/seq".into(),
            sequence_digest: "a".into(),
            model_digest: "m".into(),
            options_digest: "o".into(),
            scorer: "cpu".into(),
            frames: 5,
            joints: None,
            log_every: None,
            wrong_pose_at: Vec::new(),
        }
    }

    fn entry(index: usize) -> Entry {
        let pose = PoseVec(std::array::from_fn(|i| i as f32 * 0.1 + index as f32));
        Entry {
            index,
            outcome: if index == 1 {
                Outcome::Unreadable
            } else {
                Outcome::Tracked(Box::new(Tracked {
                    frame: 10 + index as u64,
                    pose: pose.0,
                    joints: std::array::from_fn(|i| Point3::new(i as f32, 1.0 / 3.0, -0.0)),
                    without_detections: false,
                    initialised: index == 0,
                    lost: false,
                    unswapped: true,
                    evaluations: 1234,
                }))
            },
            warnings: vec![format!("frame {index}: a \"quoted\"\tword")],
            tracking_s: 0.25,
            forced_wrong_pose: index == 2,
            state: Carried {
                floor: Some(Plane {
                    normal: Vector3::new(0.0, -1.0, f32::MIN_POSITIVE),
                    offset: 1234.567,
                }),
                floor_tried: true,
                previous: Some(pose),
                history: vec![pose, PoseVec([f32::EPSILON; POSE_LEN])],
                lost: index == 2,
                misses: 1,
                swap_runs: [0, 3],
                depth_fits: vec![21.5, f32::MAX, 0.1],
                depth_raised: 2,
            },
        }
    }

    #[test]
    fn frames_read_back_bit_for_bit_and_a_torn_last_line_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE);
        let mut j = Journal::create(&path, &header()).unwrap();
        for i in 0..3 {
            j.append(&entry(i)).unwrap();
        }
        drop(j);
        let whole = std::fs::read(&path).unwrap();
        // Torn anywhere inside the last line: frames 0 and 1 survive, and the journal is cut
        // back to them.
        let last_start = whole[..whole.len() - 1]
            .iter()
            .rposition(|&b| b == b'\n')
            .unwrap()
            + 1;
        for cut in [last_start + 1, whole.len() - 5, whole.len() - 1] {
            std::fs::write(&path, &whole[..cut]).unwrap();
            let (_, entries) = Journal::resume(&path, &header()).unwrap();
            assert_eq!(entries, vec![entry(0), entry(1)], "cut at {cut}");
            assert_eq!(std::fs::read(&path).unwrap(), &whole[..last_start]);
        }
        // A complete last line with a wrong checksum is torn too (its bytes reached the disk
        // out of order).
        let mut bad = whole.clone();
        bad[last_start + 3] ^= 1;
        std::fs::write(&path, &bad).unwrap();
        let (mut j, entries) = Journal::resume(&path, &header()).unwrap();
        assert_eq!(entries.len(), 2);
        j.append(&entry(2)).unwrap();
        drop(j);
        assert_eq!(std::fs::read(&path).unwrap(), whole);
        let (_, entries) = Journal::resume(&path, &header()).unwrap();
        assert_eq!(entries, (0..3).map(entry).collect::<Vec<_>>());
    }

    #[test]
    fn damage_before_the_last_line_and_another_run_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE);
        let mut j = Journal::create(&path, &header()).unwrap();
        for i in 0..3 {
            j.append(&entry(i)).unwrap();
        }
        drop(j);
        let whole = std::fs::read(&path).unwrap();
        let second = whole.iter().position(|&b| b == b'\n').unwrap() + 1;
        let mut bad = whole.clone();
        bad[second + 3] ^= 1;
        std::fs::write(&path, &bad).unwrap();
        let e = Journal::resume(&path, &header()).err().unwrap();
        assert!(crate::error::is_bad_input(&e));
        assert!(format!("{e:#}").contains("line 2 is damaged"), "{e:#}");
        std::fs::write(&path, &whole).unwrap();
        let other = Header {
            model_digest: "n".into(),
            ..header()
        };
        let e = Journal::resume(&path, &other).err().unwrap();
        assert!(crate::error::is_bad_input(&e));
        let msg = format!("{e:#}");
        assert!(msg.contains(FILE) && msg.contains("another model"), "{msg}");
        let forced = Header {
            wrong_pose_at: vec![3],
            ..header()
        };
        let e = Journal::resume(&path, &forced).err().unwrap();
        assert!(format!("{e:#}").contains("--force-wrong-pose"), "{e:#}");
        let e = Journal::resume(&dir.path().join("none"), &header())
            .err()
            .unwrap();
        assert!(format!("{e:#}").contains("nothing to resume"), "{e:#}");
    }
}
