//! OpenPose JSON 2D joint detections (`docs/formats.md`), one file a frame:
//! `{"version":1.3,"people":[{"person_id":[-1],"pose_keypoints_2d":[x0,y0,c0,...]}]}`.
//!
//! Only `pose_keypoints_2d` is read; face and hand keypoints and any other members are ignored.

use crate::error::InputResult;
use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The keypoint sets OpenPose writes; the reader tells them apart by the keypoint count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum KeypointLayout {
    #[default]
    Body25,
    Coco18,
}

const BODY25_NAMES: [&str; 25] = [
    "nose",
    "neck",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "mid_hip",
    "r_hip",
    "r_knee",
    "r_ankle",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_eye",
    "l_eye",
    "r_ear",
    "l_ear",
    "l_big_toe",
    "l_small_toe",
    "l_heel",
    "r_big_toe",
    "r_small_toe",
    "r_heel",
];

const COCO18_NAMES: [&str; 18] = [
    "nose",
    "neck",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_hip",
    "r_knee",
    "r_ankle",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_eye",
    "l_eye",
    "r_ear",
    "l_ear",
];

impl KeypointLayout {
    /// Keypoint names in file order (lower_snake, as in `docs/formats.md`).
    pub fn names(self) -> &'static [&'static str] {
        match self {
            KeypointLayout::Body25 => &BODY25_NAMES,
            KeypointLayout::Coco18 => &COCO18_NAMES,
        }
    }

    /// Number of keypoints (not floats) of the layout.
    pub fn count(self) -> usize {
        self.names().len()
    }

    /// The layout with `count` keypoints, if any.
    pub fn from_count(count: usize) -> Option<KeypointLayout> {
        [KeypointLayout::Body25, KeypointLayout::Coco18]
            .into_iter()
            .find(|l| l.count() == count)
    }

    /// Position of `name` in the layout.
    pub fn index_of(self, name: &str) -> Option<usize> {
        self.names().iter().position(|n| *n == name)
    }

    /// The layout's name as OpenPose spells it, for messages.
    pub fn label(self) -> &'static str {
        match self {
            KeypointLayout::Body25 => "BODY_25",
            KeypointLayout::Coco18 => "COCO-18",
        }
    }
}

/// One detected joint in colour-image pixels; `confidence` 0 means not detected.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Keypoint {
    pub x_px: f32,
    pub y_px: f32,
    pub confidence: f32,
}

/// One person's keypoints, in the order of the file's layout.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Person {
    pub keypoints: Vec<Keypoint>,
}

impl Person {
    /// The layout that matches the number of keypoints.
    pub fn layout(&self) -> Option<KeypointLayout> {
        KeypointLayout::from_count(self.keypoints.len())
    }

    /// The keypoint called `name` (a [`KeypointLayout::names`] entry), or None when the name is
    /// not in this person's layout or the joint was not detected.
    pub fn get(&self, name: &str) -> Option<Keypoint> {
        let index = self.layout()?.index_of(name)?;
        self.keypoints
            .get(index)
            .copied()
            .filter(|k| k.confidence > 0.0)
    }
}

/// The people detected in one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Detections {
    /// Shared by every person; [`KeypointLayout::Body25`] when nobody was detected.
    pub layout: KeypointLayout,
    pub people: Vec<Person>,
}

#[derive(Deserialize)]
struct FileIn {
    people: Vec<PersonIn>,
}

#[derive(Deserialize)]
struct PersonIn {
    /// f64 so that a value beyond f32 range is caught instead of silently becoming infinite.
    pose_keypoints_2d: Vec<f64>,
}

#[derive(Serialize)]
struct FileOut<'a> {
    version: f64,
    people: Vec<PersonOut<'a>>,
}

#[derive(Serialize)]
struct PersonOut<'a> {
    person_id: [i32; 1],
    pose_keypoints_2d: &'a [f32],
}

/// Reads one OpenPose JSON file.
pub fn read(path: &Path) -> Result<Detections> {
    read_unmarked(path).bad_input()
}

fn read_unmarked(path: &Path) -> Result<Detections> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    parse(&text).with_context(|| format!("{}", path.display()))
}

/// Writes one OpenPose JSON file atomically.
pub fn write(path: &Path, detections: &Detections) -> Result<()> {
    crate::io::atomic::write_bytes(path, to_string(detections).as_bytes())
}

/// Parses OpenPose JSON text.
pub fn parse(text: &str) -> Result<Detections> {
    let file: FileIn = serde_json::from_str(text).map_err(|e| anyhow!("not OpenPose JSON: {e}"))?;
    let mut layout: Option<KeypointLayout> = None;
    let mut people = Vec::with_capacity(file.people.len());
    for (p, person) in file.people.iter().enumerate() {
        let values = &person.pose_keypoints_2d;
        let this = values.len().is_multiple_of(3)
            .then(|| KeypointLayout::from_count(values.len() / 3))
            .flatten()
            .ok_or_else(|| {
                anyhow!(
                    "person {p}: {} pose_keypoints_2d values; expected 75 (BODY_25) or 54 (COCO-18)",
                    values.len()
                )
            })?;
        match layout {
            Some(l) if l != this => bail!(
                "person {p} has {} keypoints but person 0 has {} ({}): people in one file must share a layout",
                this.count(),
                l.count(),
                l.label()
            ),
            _ => layout = Some(this),
        }
        let mut keypoints = Vec::with_capacity(this.count());
        for (k, v) in values.chunks_exact(3).enumerate() {
            let name = this.names().get(k).copied().unwrap_or("?");
            let finite = |x: f64, what: &str| -> Result<f32> {
                let f = x as f32;
                if f.is_finite() {
                    Ok(f)
                } else {
                    bail!("person {p}, keypoint {k} ({name}): {what} {x} is not a finite f32")
                }
            };
            let (x, y, c) = match v {
                [x, y, c] => (*x, *y, *c),
                _ => bail!("person {p}, keypoint {k}: incomplete triple"),
            };
            keypoints.push(Keypoint {
                x_px: finite(x, "x")?,
                y_px: finite(y, "y")?,
                // Detectors occasionally overshoot [0, 1] by rounding; clamping keeps the
                // contract without dropping the detection.
                confidence: finite(c, "confidence")?.clamp(0.0, 1.0),
            });
        }
        people.push(Person { keypoints });
    }
    Ok(Detections {
        layout: layout.unwrap_or_default(),
        people,
    })
}

/// Formats detections as OpenPose JSON (version 1.3, person_id -1, shortest round-trip floats).
pub fn to_string(detections: &Detections) -> String {
    let flat: Vec<Vec<f32>> = detections
        .people
        .iter()
        .map(|p| {
            p.keypoints
                .iter()
                .flat_map(|k| [k.x_px, k.y_px, k.confidence])
                .collect()
        })
        .collect();
    let file = FileOut {
        version: 1.3,
        people: flat
            .iter()
            .map(|values| PersonOut {
                person_id: [-1],
                pose_keypoints_2d: values,
            })
            .collect(),
    };
    // serde_json cannot fail on these plain structs (a non-finite float becomes null, which the
    // reader then refuses); the fallback only avoids a panic path.
    serde_json::to_string(&file).unwrap_or_else(|_| String::from("{\"version\":1.3,\"people\":[]}"))
}
