//! A simulated 2D joint detector that errs the way OpenPose-style CNN detectors do, so the tracker
//! is tested against realistic detections rather than perfect projections.
//!
//! Defaults and their sources:
//! - Pixel noise grows towards the extremities (wrists, ankles), as CNN keypoint errors do under
//!   motion blur and self-occlusion; the per-joint scales follow the ordering of the COCO keypoint
//!   sigmas (Ronchi and Perona 2017) with the extremities raised, at about 1% of the person's
//!   image height for the torso and 2% for the wrists.
//! - The detector's hips sit about 3 cm outwards and 2 cm up from the hip joint centres:
//!   Needham et al. 2021 ("The accuracy of several pose estimation methods for 3D joint centre
//!   localisation", Scientific Reports 11) found OpenPose's hip keypoints the most biased of all
//!   joints, by several centimetres, mostly systematically.
//! - Missing joints (3%, and half of the occluded ones), left/right swaps of a limb (1% of frames),
//!   outliers (1% of joints, 30-80 px away) with middling confidence; otherwise a confidence that
//!   falls as the error grows.

use crate::body::Skeleton;
use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use crate::io::openpose::{Detections, Keypoint, KeypointLayout, Person};
use nalgebra::{Matrix4, Point3, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

/// Knobs of the simulated detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorModel {
    /// Multiplies every joint's pixel noise (0 = exact projections).
    pub noise_scale: f32,
    pub missing: f32,
    pub occluded_missing: f32,
    pub swap: f32,
    pub outlier: f32,
    /// Outwards, upwards and forwards offset of the detected hips from the joint centres (mm).
    pub hip_offset_mm: Vector3<f32>,
}

impl Default for DetectorModel {
    fn default() -> Self {
        DetectorModel {
            noise_scale: 1.0,
            missing: 0.03,
            occluded_missing: 0.5,
            swap: 0.01,
            outlier: 0.01,
            hip_offset_mm: Vector3::new(30.0, 20.0, 0.0),
        }
    }
}

impl DetectorModel {
    /// A perfect detector: exact projections, nothing missing, hips on the joint centres.
    pub fn perfect() -> Self {
        DetectorModel {
            noise_scale: 0.0,
            missing: 0.0,
            occluded_missing: 0.0,
            swap: 0.0,
            outlier: 0.0,
            hip_offset_mm: Vector3::zeros(),
        }
    }
}

/// Pixel noise per BODY_25 keypoint as a fraction of the person's image height.
const NOISE_FRACTION: [f32; 25] = [
    0.006, 0.008, 0.009, 0.014, 0.020, 0.009, 0.014, 0.020, 0.010, 0.012, 0.014, 0.018, 0.012,
    0.014, 0.018, 0.006, 0.006, 0.008, 0.008, 0.018, 0.018, 0.018, 0.018, 0.018, 0.018,
];

/// Left/right BODY_25 limb pairs that a swap exchanges together.
const LIMB_PAIRS: [&[(usize, usize)]; 2] = [
    &[(2, 5), (3, 6), (4, 7)],
    &[(9, 12), (10, 13), (11, 14), (19, 22), (20, 23), (21, 24)],
];

/// The BODY_25 keypoints of a posed tracker skeleton in the camera frame: joints where the
/// skeleton has them, face and foot points at average offsets from the head, ankle and toe
/// joints (scaled to the skeleton's height), the hips where a detector puts them.
pub fn body25_points(
    skeleton: &Skeleton,
    globals: &[Matrix4<f32>],
    hip_offset_mm: &Vector3<f32>,
) -> Option<[Point3<f32>; 25]> {
    let rest = skeleton.rest_positions();
    let j = |name: &str| skeleton.find(name);
    let head = j("head")?;
    let h = rest[head].y / 0.885;
    // A point given in the rest pose, carried by joint `k`.
    let carried = |k: usize, rest_point: Point3<f32>| -> Point3<f32> {
        let local = rest_point - rest[k];
        globals[k].transform_point(&Point3::from(local))
    };
    let joint = |k: usize| carried(k, rest[k]);
    let hc = rest[head] + Vector3::new(0.0, 0.05 * h, 0.006 * h);
    let (la, ra, lt, rt) = (j("l_ankle")?, j("r_ankle")?, j("l_toe")?, j("r_toe")?);
    let toe_tip = |ankle: usize, toe: usize, medial: f32| {
        let z = rest[ankle].z - 0.03 * h + 0.15 * h;
        carried(toe, Point3::new(rest[toe].x + medial, 0.012 * h, z))
    };
    let heel = |ankle: usize| {
        carried(
            ankle,
            Point3::new(rest[ankle].x, 0.012 * h, rest[ankle].z - 0.028 * h),
        )
    };
    let hip = |k: usize, side: f32| {
        carried(
            k,
            rest[k] + Vector3::new(side * hip_offset_mm.x, hip_offset_mm.y, hip_offset_mm.z),
        )
    };
    let (lh, rh) = (j("l_hip")?, j("r_hip")?);
    let l_hip = hip(lh, 1.0);
    let r_hip = hip(rh, -1.0);
    let s = 0.0165 * h;
    let mut p = [Point3::origin(); 25];
    p[0] = carried(head, hc + Vector3::new(0.0, -0.004 * h, 0.065 * h));
    p[1] = joint(j("neck")?);
    p[2] = joint(j("r_shoulder")?);
    p[3] = joint(j("r_elbow")?);
    p[4] = joint(j("r_wrist")?);
    p[5] = joint(j("l_shoulder")?);
    p[6] = joint(j("l_elbow")?);
    p[7] = joint(j("l_wrist")?);
    p[8] = Point3::from((l_hip.coords + r_hip.coords) / 2.0);
    p[9] = r_hip;
    p[10] = joint(j("r_knee")?);
    p[11] = joint(ra);
    p[12] = l_hip;
    p[13] = joint(j("l_knee")?);
    p[14] = joint(la);
    p[15] = carried(head, hc + Vector3::new(-s, 0.008 * h, 0.05 * h));
    p[16] = carried(head, hc + Vector3::new(s, 0.008 * h, 0.05 * h));
    p[17] = carried(head, hc + Vector3::new(-0.044 * h, 0.0, -0.004 * h));
    p[18] = carried(head, hc + Vector3::new(0.044 * h, 0.0, -0.004 * h));
    p[19] = toe_tip(la, lt, -0.012 * h);
    p[20] = toe_tip(la, lt, 0.02 * h);
    p[21] = heel(la);
    p[22] = toe_tip(ra, rt, 0.012 * h);
    p[23] = toe_tip(ra, rt, -0.02 * h);
    p[24] = heel(ra);
    Some(p)
}

impl DetectorModel {
    /// Detections of one person from its 3D keypoints (camera frame), judging occlusion against
    /// the rendered depth of the whole scene.
    pub fn detect<R: Rng>(
        &self,
        points: &[Point3<f32>; 25],
        intrinsics: &Intrinsics,
        scene_depth: Option<&DepthFrame>,
        rng: &mut R,
    ) -> Detections {
        let px: Vec<Option<(f32, f32)>> = points
            .iter()
            .map(|p| intrinsics.project(p).map(|q| (q.x, q.y)))
            .collect();
        let ys: Vec<f32> = px.iter().flatten().map(|q| q.1).collect();
        let person_px = ys.iter().cloned().fold(f32::NEG_INFINITY, f32::max)
            - ys.iter().cloned().fold(f32::INFINITY, f32::min);
        let mut kps = vec![
            Keypoint {
                x_px: 0.0,
                y_px: 0.0,
                confidence: 0.0
            };
            25
        ];
        for (k, q) in px.iter().enumerate() {
            // Draw every random number whatever happens, so one joint's fate never shifts
            // another's noise.
            let g: [f32; 2] = [StandardNormal.sample(rng), StandardNormal.sample(rng)];
            let miss: f32 = rng.random();
            let out: f32 = rng.random();
            let out_dir: f32 = rng.random::<f32>() * std::f32::consts::TAU;
            let out_len: f32 = 30.0 + 50.0 * rng.random::<f32>();
            let conf_jitter: f32 = rng.random::<f32>() * 0.1 - 0.05;
            let Some((u, v)) = *q else { continue };
            let inside =
                u >= 0.0 && v >= 0.0 && u < intrinsics.width as f32 && v < intrinsics.height as f32;
            if !inside {
                continue;
            }
            let occluded = scene_depth.is_some_and(|d| {
                let z = d.at(u.round() as u32, v.round() as u32);
                z > 0.0 && z < points[k].z - 150.0
            });
            let p_miss = if occluded {
                self.occluded_missing
            } else {
                self.missing
            };
            if miss < p_miss {
                continue;
            }
            let sigma = NOISE_FRACTION[k] * person_px * self.noise_scale;
            let (mut x, mut y) = (u + g[0] * sigma, v + g[1] * sigma);
            let mut conf;
            if out < self.outlier {
                x += out_len * out_dir.cos();
                y += out_len * out_dir.sin();
                conf = 0.45;
            } else {
                let err = (g[0] * g[0] + g[1] * g[1]).sqrt();
                conf = 0.95 - 0.15 * err;
                if occluded {
                    conf -= 0.25;
                }
            }
            conf = (conf + conf_jitter).clamp(0.05, 1.0);
            kps[k] = Keypoint {
                x_px: x,
                y_px: y,
                confidence: conf,
            };
        }
        for pairs in LIMB_PAIRS {
            let s: f32 = rng.random();
            if s < self.swap {
                for &(a, b) in pairs {
                    kps.swap(a, b);
                }
            }
        }
        Detections {
            layout: KeypointLayout::Body25,
            people: vec![Person { keypoints: kps }],
        }
    }
}
