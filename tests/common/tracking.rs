//! Helpers shared by the tracker tests (CPU and GPU): the bodies, synthetic sequences, and a
//! frame's depth target around the true pose.

use avatar::body::Model;
use avatar::body::builtin::{BodyField, Preset, Style};
use avatar::body::human::Pose;
use avatar::body::motion::Procedural;
use avatar::geom::Calibration;
use avatar::io::sequence::Sequence;
use avatar::io::tracker_csv;
use avatar::models::{BuildBody, BuildOptions};
use avatar::render::BatchRenderer;
use avatar::synth::seq::{MotionSource, SeqOptions, motion_poses, write_sequence};
use avatar::track::observation::{DepthTarget, PixelBox, depth_target};
use std::path::Path;
use std::sync::OnceLock;

/// A preset's body at full resolution (for the data) and its tracking model (decimated to 1500
/// triangles), built once per test binary.
pub fn bodies(preset: Preset) -> &'static (Model, Model) {
    static CACHE: [OnceLock<(Model, Model)>; 4] = [const { OnceLock::new() }; 4];
    let i = Preset::ALL.iter().position(|p| *p == preset).unwrap();
    CACHE[i].get_or_init(|| {
        let field = BodyField::new(&preset.shape(), Style::Smooth).unwrap();
        let full = field.build(&BuildOptions::default()).unwrap();
        let small = field
            .build(&BuildOptions {
                grid_mm: 12.0,
                triangles: Some(1500),
            })
            .unwrap();
        (full, small)
    })
}

/// How a synthetic sequence is filmed.
#[derive(Debug, Clone, Copy)]
pub struct Filming {
    pub seed: u64,
    /// No sensor noise.
    pub clean: bool,
    /// A detector without noise, misses, swaps or outliers.
    pub exact_detector: bool,
}

/// Writes `frames` frames of `person` performing `motion` to `path`.
pub fn write_seq(person: &Model, path: &Path, motion: Procedural, frames: usize, how: Filming) {
    let mut options = SeqOptions {
        frames: Some(frames),
        seed: how.seed,
        clean: how.clean,
        ..SeqOptions::default()
    };
    if how.exact_detector {
        options.detector.noise_scale = 0.0;
        options.detector.missing = 0.0;
        options.detector.occluded_missing = 0.0;
        options.detector.swap = 0.0;
        options.detector.outlier = 0.0;
    }
    let (poses, _) = motion_poses(person, &MotionSource::Procedural(motion), &options).unwrap();
    write_sequence(
        person,
        &poses,
        path,
        &Calibration::default(),
        &options,
        &|_, _| {},
    )
    .unwrap();
}

/// The true poses of a synthetic sequence (`groundTruthPoses.csv`).
pub fn true_poses(seq: &Path) -> Vec<Pose> {
    tracker_csv::read_poses(&seq.join("groundTruthPoses.csv"))
        .unwrap()
        .iter()
        .map(|r| Pose::from_vector(&r.values).unwrap())
        .collect()
}

/// Frame `index` of a sequence as the tracker's depth target, with box B around `pose` as
/// `model` renders it (the box the tracker would make around a good solution).
pub fn target_around(seq: &Sequence, index: usize, model: &Model, pose: &Pose) -> DepthTarget {
    let frame = seq.frame(index).unwrap();
    let calib = seq.calibration().clone();
    let k = calib.intrinsics;
    let mut verts = Vec::new();
    BatchRenderer::new(model)
        .unwrap()
        .posed_vertices(pose, &mut verts);
    let b = PixelBox::of(
        verts
            .iter()
            .filter_map(|p| k.project(p))
            .map(|q| (q.x, q.y)),
    )
    .unwrap();
    depth_target(
        &frame.depth,
        &calib,
        b,
        pose.root_mm.z,
        avatar::track::tracker::estimate_floor(&frame.depth, &calib).as_ref(),
        &Default::default(),
    )
    .unwrap()
}

/// Films `poses` of `person` as a sequence at `path` (the renderer, sensor and detector models
/// as `how` says).
pub fn write_poses(person: &Model, path: &Path, poses: Vec<Pose>, how: Filming) {
    let options = SeqOptions {
        frames: Some(poses.len()),
        seed: how.seed,
        clean: how.clean,
        ..SeqOptions::default()
    };
    let motion = avatar::body::motion::PoseSequence { fps: 30.0, poses };
    write_sequence(
        person,
        &motion,
        path,
        &Calibration::default(),
        &options,
        &|_, _| {},
    )
    .unwrap();
}

/// The first pose of a procedural motion on `person`.
pub fn first_pose(person: &Model, motion: Procedural) -> Pose {
    let (poses, _) = motion_poses(
        person,
        &MotionSource::Procedural(motion),
        &SeqOptions {
            frames: Some(1),
            ..SeqOptions::default()
        },
    )
    .unwrap();
    poses.poses[0]
}
