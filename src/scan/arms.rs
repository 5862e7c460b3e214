//! Step 4e: arms that drifted between views. Nobody holds a T-pose identically four times: a
//! shoulder sags or swings by a few degrees, an elbow bends, and at arm's length that is several
//! centimetres, so a rigid fusion of the views lays two or three arms over each other and carves
//! the others away. Each view's arms are posed against the views fused before it (a turn of the
//! upper arm about the shoulder, of the forearm about the elbow, searched against what those
//! views saw and saw through), and the view is integrated through that pose: a voxel of the first
//! view's arm is looked up where the arm was in this view.

use super::global::point_agreement;
use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use nalgebra::{Matrix4, Point3, Rotation3, Vector3};
use rayon::prelude::*;

/// The largest drift searched (degrees) about each axis: a T-pose held again drifts by less.
pub const MAX_DRIFT_DEG: f32 = 12.0;
/// Search steps: coarse, then fine around the best.
const COARSE_DEG: f32 = 2.0;
const FINE_DEG: f32 = 0.5;
/// Agreement band (mm): half a coarse step at arm's length, and the fused sensor's noise.
const BAND_MM: f32 = 20.0;
/// Seen-through space counts against a pose only this far in front of a reading (mm): an arm's
/// edge, seen at a grazing angle from the front and from behind, sits a little off in each,
/// and a tighter margin pushes the back view's arms away from the front view's edges.
const FREE_MM: f32 = 40.0;
/// The hand's length (wrist to fingertip) as a fraction of the height (Drillis and Contini's
/// 0.108; MakeHuman's bodies have 0.099-0.123): the wrist lies this far in from the arm's tip.
const HAND: f32 = 0.108;
/// Where the elbow divides the shoulder-to-wrist line: halfway between the built-in bodies'
/// 0.56 (Drillis and Contini's upper arm and forearm, 0.186 and 0.146 of the height) and
/// MakeHuman's 0.512 (`rig::landmarks::ELBOW_SPLIT_ACROSS`, its fit set's): within 12 mm of
/// either family's elbow on a 0.47 m arm. A fixed fraction of the height (Drillis and Contini's
/// 0.186) would put MakeHuman's elbows 47-73 mm too far out (their upper arms are 0.14-0.15 of the height),
/// and search every forearm bend about the wrong point.
const ELBOW_SPLIT: f32 = 0.536;
/// The arm starts where the body's section at that width is this thin (fraction of the height):
/// the torso's is most of the trunk, an arm's its thickness.
const ARM_SECTION: f32 = 0.12;
/// The shoulder joint lies this far (fraction of the height) inside the armpit's line.
const SHOULDER_INSIDE_ARMPIT: f32 = 0.015;
/// An arm's region: this far (fraction of the height) about the line through the shoulder, the
/// arm's thickness and a margin.
const ARM_RADIUS: f32 = 0.06;
/// The blend across each joint (mm), so the warp leaves no seam.
const BLEND_MM: f32 = 40.0;
/// Arm samples per view and side.
const SAMPLES: usize = 300;
/// A pose must beat the straight arms by this much agreement (per sample) to be taken: where a
/// view hardly sees an arm (the far one from the side) any small turn fits as well as none.
const MIN_GAIN: f32 = 0.05;
/// The centre line's sections: their width along the arm (mm), the points one needs, and the
/// radii (mm) a fitted section may have to count as an arm's.
const CENTRE_BIN_MM: f32 = 20.0;
const CENTRE_MIN_POINTS: usize = 12;
const CENTRE_RADIUS_MM: (f32, f32) = (12.0, 80.0);
/// How much the centre lines' disagreement (per `BAND_MM`) weighs against the surface agreement.
pub const CENTRE_WEIGHT: f32 = 1.0;

/// One arm in the first view's stance (model frame, mm).
#[derive(Debug, Clone, Copy)]
pub struct Arm {
    pub shoulder: Point3<f32>,
    pub elbow: Point3<f32>,
    /// +1 for the subject's left (+x), -1 for the right.
    pub side: f32,
    /// The wrist's distance out from the shoulder (mm): the arm's centre line is traced to the
    /// wrist, not into the hand, whose flat section no circle fits.
    pub wrist_reach: f32,
    /// Lateral offset where the arm region starts, and the radius of its cylinder about the
    /// line through the shoulder along x: the trunk's sides below the shoulder stay out.
    pub region_x: f32,
    pub radius: f32,
}

/// An arm's drift in one view against the first: turns about the model's axes at the shoulder
/// (raise: about z; swing: about y) and of the forearm about y at the elbow, degrees.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ArmPose {
    pub raise_deg: f32,
    pub swing_deg: f32,
    pub elbow_deg: f32,
}

/// An arm pose's rotations, worked out once for the many points a search moves through them.
#[derive(Debug, Clone, Copy)]
struct Turns {
    s: Rotation3<f32>,
    si: Rotation3<f32>,
    e: Rotation3<f32>,
    ei: Rotation3<f32>,
}

impl Turns {
    fn of(pose: &ArmPose) -> Turns {
        let (s, e) = (pose.shoulder_rotation(), pose.elbow_rotation());
        Turns {
            s,
            si: s.inverse(),
            e,
            ei: e.inverse(),
        }
    }
}

impl ArmPose {
    fn shoulder_rotation(&self) -> Rotation3<f32> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.swing_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::z_axis(), self.raise_deg.to_radians())
    }

    fn elbow_rotation(&self) -> Rotation3<f32> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.elbow_deg.to_radians())
    }

    pub fn is_straight(&self) -> bool {
        *self == ArmPose::default()
    }
}

impl Arm {
    /// How far along the arm (from the shoulder joint, mm) a first-stance point lies, if it is in
    /// the arm's region.
    fn reach(&self, x: &Point3<f32>) -> Option<f32> {
        self.reach_within(x, 0.0)
    }

    /// `reach`, the arm's cylinder widened into a cone that opens by `spread` (mm across per mm
    /// along): where a drifted arm's points may lie.
    fn reach_within(&self, x: &Point3<f32>, spread: f32) -> Option<f32> {
        let reach = self.side * (x.x - self.shoulder.x);
        let off = (x.y - self.shoulder.y).hypot(x.z - self.shoulder.z);
        (self.side * x.x > self.region_x && off < self.radius + spread * reach.max(0.0))
            .then_some(reach)
    }

    /// Where the first stance's point `x` lies with the arm posed as `pose` (model frame), if
    /// it is on the arm: the upper arm turned about the shoulder, the forearm about the elbow
    /// too, blended over `BLEND_MM` across each joint.
    pub fn warp(&self, pose: &ArmPose, x: &Point3<f32>) -> Option<Point3<f32>> {
        self.warp_by(&Turns::of(pose), x)
    }

    fn upper_len(&self) -> f32 {
        self.side * (self.elbow.x - self.shoulder.x)
    }

    fn warp_by(&self, t: &Turns, x: &Point3<f32>) -> Option<Point3<f32>> {
        let reach = self.reach(x)?;
        let blend = |at: f32| ((reach - at) / BLEND_MM + 0.5).clamp(0.0, 1.0);
        let (ws, we) = (blend(BLEND_MM / 2.0), blend(self.upper_len()));
        let shouldered = self.shoulder + t.s * (x - self.shoulder);
        let elbowed =
            self.shoulder + t.s * (self.elbow - self.shoulder) + t.s * (t.e * (x - self.elbow));
        let moved = x.coords * (1.0 - ws) + shouldered.coords * (ws - we) + elbowed.coords * we;
        Some(Point3::from(moved))
    }

    /// The first stance's point and normal for a point `p` (normal `n`) of the arm posed as `t`
    /// (no blend: the part is told by the distance from the shoulder, which the shoulder's turn
    /// keeps).
    fn unwarp_by(
        &self,
        t: &Turns,
        p: &Point3<f32>,
        n: &Vector3<f32>,
    ) -> (Point3<f32>, Vector3<f32>) {
        let back = self.shoulder + t.si * (p - self.shoulder);
        let nb = t.si * n;
        if (p - self.shoulder).norm() < self.upper_len() {
            (back, nb)
        } else {
            (self.elbow + t.ei * (back - self.elbow), t.ei * nb)
        }
    }

    /// A centre-line point of the arm posed as `t` brought back to the first stance.
    fn first_stance(&self, t: &Turns, c: &Point3<f32>) -> Point3<f32> {
        self.unwarp_by(t, c, &Vector3::zeros()).0
    }

    /// A first-stance point and normal carried into the pose `t` (unchanged off the arm).
    fn carry(&self, t: &Turns, x: &Point3<f32>, n: &Vector3<f32>) -> (Point3<f32>, Vector3<f32>) {
        match self.reach(x) {
            Some(r) => {
                let q = self.warp_by(t, x).unwrap_or(*x);
                let qn = if r > self.upper_len() {
                    t.s * (t.e * n)
                } else {
                    t.s * n
                };
                (q, qn)
            }
            None => (*x, *n),
        }
    }
}

/// Both arms of the first stance, where they were found.
#[derive(Debug, Clone, Default)]
pub struct Arms {
    pub arms: Vec<Arm>,
}

impl Arms {
    /// A view's vertex and normal maps (camera frame) with its arms' points brought back to the
    /// first stance (through `model_from_camera` and the view's arm `poses`).
    pub fn unwarp_maps(
        &self,
        maps: &super::fuse::VertexNormalMaps,
        model_from_camera: &Matrix4<f32>,
        poses: &[ArmPose],
    ) -> super::fuse::VertexNormalMaps {
        let Some(camera_from_model) = model_from_camera.try_inverse() else {
            return maps.clone();
        };
        let spread = MAX_DRIFT_DEG.to_radians().tan();
        let turns: Vec<Turns> = poses.iter().map(Turns::of).collect();
        let (points, normals) = maps;
        points
            .par_iter()
            .zip(normals.par_iter())
            .map(|(p, n)| {
                let (Some(p), Some(n)) = (p, n) else {
                    return (*p, *n);
                };
                let q = model_from_camera.transform_point(p);
                let qn = model_from_camera.transform_vector(n);
                for (arm, t) in self.arms.iter().zip(&turns) {
                    if arm.reach_within(&q, spread).is_some() {
                        let (c, cn) = arm.unwarp_by(t, &q, &qn);
                        return (
                            Some(camera_from_model.transform_point(&c)),
                            Some(camera_from_model.transform_vector(&cn)),
                        );
                    }
                }
                (Some(*p), Some(*n))
            })
            .unzip()
    }
}

/// Finds the arms of a T-pose from the subject's points (model frame): walking out
/// from the middle, the arm starts where the body's vertical section over the upper half
/// becomes thinner than `ARM_SECTION` of the height.
pub fn find_arms(points: &[Point3<f32>], height: f32) -> Arms {
    let upper: Vec<&Point3<f32>> = points.iter().filter(|p| p.y > 0.55 * height).collect();
    let mut arms = Vec::new();
    for side in [1.0f32, -1.0] {
        let bin = 10.0;
        let (mut lo, mut hi) = (vec![f32::INFINITY; 200], vec![f32::NEG_INFINITY; 200]);
        for p in &upper {
            let lateral = side * p.x;
            if (0.0..2000.0).contains(&lateral) {
                let b = (lateral / bin) as usize;
                lo[b] = lo[b].min(p.y);
                hi[b] = hi[b].max(p.y);
            }
        }
        // The first bin from 5 cm out whose section is thin, with a bin beyond it that holds
        // points (an arm, not the end of the body).
        let start = (50.0 / bin) as usize;
        let Some(armpit) = (start..199).find(|&b| {
            hi[b] > lo[b] && hi[b] - lo[b] < ARM_SECTION * height && hi[b + 1] > lo[b + 1]
        }) else {
            continue;
        };
        let tip = (armpit..200)
            .take_while(|&b| hi[b] > lo[b])
            .last()
            .unwrap_or(armpit);
        let armpit_x = armpit as f32 * bin;
        if (tip - armpit) as f32 * bin < 0.2 * height {
            continue; // no arm out to the side: not a T-pose
        }
        let near: Vec<&&Point3<f32>> = upper
            .iter()
            .filter(|p| {
                let l = side * p.x;
                l > armpit_x && l < armpit_x + 100.0
            })
            .collect();
        if near.is_empty() {
            continue;
        }
        let c = near.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / near.len() as f32;
        let shoulder_x = armpit_x - SHOULDER_INSIDE_ARMPIT * height;
        let shoulder = Point3::new(side * shoulder_x, c.y, c.z);
        let tip_x = (tip + 1) as f32 * bin;
        let wrist_reach = tip_x - HAND * height - shoulder_x;
        let elbow = Point3::new(side * (shoulder_x + ELBOW_SPLIT * wrist_reach), c.y, c.z);
        arms.push(Arm {
            shoulder,
            elbow,
            side,
            wrist_reach,
            region_x: shoulder_x,
            radius: ARM_RADIUS * height,
        });
    }
    Arms { arms }
}

/// A view as the arm search sees it: its rigid stance, its fused depth and subject mask, and a
/// sample of each arm's points (model frame, in the view's own stance) with outward normals.
pub struct ArmView<'a> {
    pub camera_from_model: Matrix4<f32>,
    pub depth: &'a DepthFrame,
    pub mask: &'a [bool],
    pub samples: Vec<Vec<(Point3<f32>, Vector3<f32>)>>,
    /// Each arm's centre line as this view saw it (model frame, its own stance): section by
    /// section along the arm, the centre of the circle through the section's points. A front
    /// and a back view see opposite halves of an arm, which no surface point of one matches in
    /// the other (each hides the other's), but both halves have the same axis.
    pub centres: Vec<Vec<Point3<f32>>>,
    pub poses: Vec<ArmPose>,
}

impl<'a> ArmView<'a> {
    /// `points`/`normals`: the view's subject vertex and normal maps (camera frame).
    pub fn new(
        arms: &Arms,
        camera_from_model: Matrix4<f32>,
        depth: &'a DepthFrame,
        mask: &'a [bool],
        points: &[Option<Point3<f32>>],
        normals: &[Option<Vector3<f32>>],
    ) -> Option<ArmView<'a>> {
        let model_from_camera = camera_from_model.try_inverse()?;
        let mut centres = Vec::new();
        let samples = arms
            .arms
            .iter()
            .map(|arm| {
                let all: Vec<(Point3<f32>, Vector3<f32>)> = points
                    .iter()
                    .zip(normals)
                    .filter_map(|(p, n)| {
                        let (p, n) = ((*p)?, (*n)?);
                        let q = model_from_camera.transform_point(&p);
                        // A margin inside the region: the drifted arm may have left it a bit.
                        let beyond = arm.side * q.x > arm.region_x + BLEND_MM;
                        let spread = MAX_DRIFT_DEG.to_radians().tan();
                        (beyond && arm.reach_within(&q, spread).is_some())
                            .then(|| (q, model_from_camera.transform_vector(&n)))
                    })
                    .collect();
                centres.push(centre_line(arm, &all));
                let stride = all.len().div_ceil(SAMPLES).max(1);
                all.into_iter().step_by(stride).collect()
            })
            .collect();
        Some(ArmView {
            camera_from_model,
            depth,
            mask,
            samples,
            centres,
            poses: vec![ArmPose::default(); arms.arms.len()],
        })
    }

    fn agreement(&self, q_model: &Point3<f32>, n_model: &Vector3<f32>, k: &Intrinsics) -> f32 {
        let q = self.camera_from_model.transform_point(q_model);
        let n = self.camera_from_model.transform_vector(n_model);
        point_agreement(&q, &n, self.depth, self.mask, k, BAND_MM, FREE_MM)
    }
}

/// An arm's centre line from its points (model frame): sections [`CENTRE_BIN_MM`] wide from
/// the region's start to the wrist, each the centre of the least-squares circle (Kasa's fit)
/// through its points across the arm (y, z), where it has enough points and an arm's radius.
fn centre_line(arm: &Arm, points: &[(Point3<f32>, Vector3<f32>)]) -> Vec<Point3<f32>> {
    let start = arm.region_x + BLEND_MM - arm.side * arm.shoulder.x;
    let end = arm.wrist_reach;
    if end <= start {
        return Vec::new();
    }
    let bins = ((end - start) / CENTRE_BIN_MM).ceil() as usize;
    let mut sections: Vec<Vec<Point3<f32>>> = vec![Vec::new(); bins];
    for (p, _) in points {
        let reach = arm.side * (p.x - arm.shoulder.x) - start;
        if reach >= 0.0 && reach < end - start {
            sections[((reach / CENTRE_BIN_MM) as usize).min(bins - 1)].push(*p);
        }
    }
    sections
        .iter()
        .filter(|s| s.len() >= CENTRE_MIN_POINTS)
        .filter_map(|s| {
            let (c, r) = circle_through(s)?;
            (CENTRE_RADIUS_MM.0..CENTRE_RADIUS_MM.1)
                .contains(&r)
                .then_some(c)
        })
        .collect()
}

/// Kasa's circle fit in the (y, z) plane: the centre (at the points' mean x) and radius of
/// the circle `y^2 + z^2 + D y + E z + F = 0` that fits the points best algebraically.
fn circle_through(points: &[Point3<f32>]) -> Option<(Point3<f32>, f32)> {
    let n = points.len() as f64;
    let (my, mz, mx) = points.iter().fold((0.0f64, 0.0f64, 0.0f64), |a, p| {
        (a.0 + p.y as f64, a.1 + p.z as f64, a.2 + p.x as f64)
    });
    let (my, mz, mx) = (my / n, mz / n, mx / n);
    let (mut a, mut b) = (
        nalgebra::Matrix3::<f64>::zeros(),
        nalgebra::Vector3::<f64>::zeros(),
    );
    for p in points {
        let (y, z) = (p.y as f64 - my, p.z as f64 - mz);
        let row = nalgebra::Vector3::new(y, z, 1.0);
        a += row * row.transpose();
        b -= row * (y * y + z * z);
    }
    let sol = a.lu().solve(&b)?;
    let (cy, cz) = (-sol.x / 2.0, -sol.y / 2.0);
    let r2 = cy * cy + cz * cz - sol.z;
    (r2 > 0.0).then(|| {
        (
            Point3::new(mx as f32, (cy + my) as f32, (cz + mz) as f32),
            r2.sqrt() as f32,
        )
    })
}

/// How far (mm, mean) `mine` (a centre line in its view's stance, posed as `t`) lies from
/// `theirs` (another view's, already brought back to the first stance by [`Arm::first_stance`]),
/// compared section by section at the same reach, after their mean offset across the arm is
/// taken out: an arm's section is not round, and the circles through its front and back
/// halves sit a few millimetres apart along the whole arm, which says nothing of its turn.
/// `None` when fewer than three sections meet.
fn centre_disagreement(
    arm: &Arm,
    mine: &[Point3<f32>],
    t: &Turns,
    theirs: &[Point3<f32>],
) -> Option<f32> {
    let pairs: Vec<Vector3<f32>> = mine
        .iter()
        .filter_map(|c| {
            let m = arm.first_stance(t, c);
            let o = theirs
                .iter()
                .min_by(|a, b| (a.x - m.x).abs().total_cmp(&(b.x - m.x).abs()))?;
            ((o.x - m.x).abs() <= CENTRE_BIN_MM / 2.0)
                .then(|| Vector3::new(0.0, m.y - o.y, m.z - o.z))
        })
        .collect();
    if pairs.len() < 3 {
        return None;
    }
    let mean = pairs.iter().sum::<Vector3<f32>>() / pairs.len() as f32;
    Some(pairs.iter().map(|d| (d - mean).norm()).sum::<f32>() / pairs.len() as f32)
}

/// Poses the arms of `view` against the views `before` it (already posed): for each arm, the
/// shoulder's raise and swing and the elbow's bend that best explain both ways round (this view's
/// arm points brought into the others' stances, theirs into this one's).
pub fn pose_arms(arms: &Arms, view: &mut ArmView, before: &[&ArmView], k: &Intrinsics) {
    for (ai, arm) in arms.arms.iter().enumerate() {
        let theirs: Vec<Turns> = before.iter().map(|o| Turns::of(&o.poses[ai])).collect();
        // The other views' centre lines stay put while this view's pose is searched.
        let their_lines: Vec<Vec<Point3<f32>>> = before
            .iter()
            .zip(&theirs)
            .map(|(o, t)| {
                o.centres[ai]
                    .iter()
                    .map(|c| arm.first_stance(t, c))
                    .collect()
            })
            .collect();
        let score = |pose: &ArmPose| -> f32 {
            let mine = Turns::of(pose);
            let (mut sum, mut n) = (0.0f32, 0usize);
            for (other, t) in before.iter().zip(&theirs) {
                for (p, nn) in &view.samples[ai] {
                    let (c, cn) = arm.unwarp_by(&mine, p, nn);
                    let (q, qn) = arm.carry(t, &c, &cn);
                    sum += other.agreement(&q, &qn, k);
                    n += 1;
                }
                for (p, nn) in &other.samples[ai] {
                    let (c, cn) = arm.unwarp_by(t, p, nn);
                    let (q, qn) = arm.carry(&mine, &c, &cn);
                    sum += view.agreement(&q, &qn, k);
                    n += 1;
                }
            }
            let surface = sum / n.max(1) as f32;
            let (mut off, mut m) = (0.0f32, 0usize);
            for line in &their_lines {
                if let Some(d) = centre_disagreement(arm, &view.centres[ai], &mine, line) {
                    off += d;
                    m += 1;
                }
            }
            if m == 0 {
                surface
            } else {
                surface - CENTRE_WEIGHT * off / m as f32 / BAND_MM
            }
        };
        let grid = |centre: ArmPose, step: f32, half: i32| -> Vec<ArmPose> {
            let mut out = Vec::new();
            for i in -half..=half {
                for j in -half..=half {
                    for l in -half..=half {
                        let p = ArmPose {
                            raise_deg: centre.raise_deg + i as f32 * step,
                            swing_deg: centre.swing_deg + j as f32 * step,
                            elbow_deg: centre.elbow_deg + l as f32 * step,
                        };
                        let limit = MAX_DRIFT_DEG + 1e-3;
                        if p.raise_deg.abs() <= limit
                            && p.swing_deg.abs() <= limit
                            && p.elbow_deg.abs() <= limit
                        {
                            out.push(p);
                        }
                    }
                }
            }
            out
        };
        let best_of = |cands: Vec<ArmPose>| -> (ArmPose, f32) {
            cands.par_iter().map(|p| (*p, score(p))).reduce(
                || (ArmPose::default(), f32::NEG_INFINITY),
                |a, b| if b.1 > a.1 { b } else { a },
            )
        };
        let straight = score(&ArmPose::default());
        let half = (MAX_DRIFT_DEG / COARSE_DEG).round() as i32;
        let (coarse, _) = best_of(grid(ArmPose::default(), COARSE_DEG, half));
        let fine_half = (COARSE_DEG / FINE_DEG).round() as i32;
        let (best, s) = best_of(grid(coarse, FINE_DEG, fine_half));
        view.poses[ai] = if s > straight + MIN_GAIN {
            best
        } else {
            ArmPose::default()
        };
    }
}

/// The warp of the first stance into one view's arm poses, for the integration.
pub struct ArmWarp {
    parts: Vec<(Arm, Turns)>,
}

impl ArmWarp {
    pub fn new(arms: &Arms, poses: &[ArmPose]) -> ArmWarp {
        ArmWarp {
            parts: arms
                .arms
                .iter()
                .zip(poses)
                .filter(|(_, p)| !p.is_straight())
                .map(|(a, p)| (*a, Turns::of(p)))
                .collect(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.parts.is_empty()
    }

    /// Where a first-stance point stood in the view; `None` off the drifted arms.
    pub fn apply(&self, x: &Point3<f32>) -> Option<Point3<f32>> {
        self.parts.iter().find_map(|(arm, t)| arm.warp_by(t, x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn left_arm() -> Arm {
        Arm {
            shoulder: Point3::new(180.0, 1450.0, -20.0),
            elbow: Point3::new(500.0, 1450.0, -20.0),
            side: 1.0,
            wrist_reach: 600.0,
            region_x: 180.0,
            radius: 100.0,
        }
    }

    /// The half of a round arm (radius 40 mm) facing `toward` (+1: the front, +z; -1: the back)
    /// along its axis at the first stance, then posed as `pose`; 2 mm rings.
    fn half_arm(arm: &Arm, toward: f32, pose: &ArmPose) -> Vec<(Point3<f32>, Vector3<f32>)> {
        let mut out = Vec::new();
        let mut reach = 230.0;
        while reach < 540.0 {
            for k in 0..=24 {
                let a = std::f32::consts::PI * k as f32 / 24.0;
                let (y, z) = (40.0 * a.cos(), toward * 40.0 * a.sin());
                let x = Point3::new(
                    arm.shoulder.x + reach,
                    arm.shoulder.y + y,
                    arm.shoulder.z + z,
                );
                let n = Vector3::new(0.0, y, z) / 40.0;
                out.push((arm.warp(pose, &x).unwrap(), n));
            }
            reach += 2.0;
        }
        out
    }

    /// An arm's front and back halves (what a front and a back view see: no point of one lies
    /// on the other) give one centre line, to a millimetre; the back view's arm swung by 6
    /// degrees is 20 mm off it until the swing is undone.
    #[test]
    fn the_front_and_back_halves_of_an_arm_share_its_centre_line() {
        let arm = left_arm();
        let straight = ArmPose::default();
        let swung = ArmPose {
            swing_deg: 6.0,
            ..straight
        };
        let front = centre_line(&arm, &half_arm(&arm, 1.0, &straight));
        let back = centre_line(&arm, &half_arm(&arm, -1.0, &swung));
        assert!(
            front.len() >= 12 && back.len() >= 12,
            "{} and {} sections",
            front.len(),
            back.len()
        );
        for c in &front {
            assert!(
                (c.y - arm.shoulder.y).abs() < 0.5 && (c.z - arm.shoulder.z).abs() < 0.5,
                "{c:?}"
            );
        }
        // The front view's arm is straight: its centre line is already in the first stance.
        let (t0, t1) = (Turns::of(&straight), Turns::of(&swung));
        let right = centre_disagreement(&arm, &back, &t1, &front).unwrap();
        let wrong = centre_disagreement(&arm, &back, &t0, &front).unwrap();
        assert!(right < 1.0, "undone: {right:.2} mm");
        assert!(wrong > 8.0, "kept: {wrong:.2} mm");
    }

    /// Off the blends, bringing a posed arm's point back undoes the pose: to a micrometre on the
    /// upper arm and the forearm, with the normal turned alike.
    #[test]
    fn unwarping_a_posed_point_gives_the_first_stance_back() {
        let arm = left_arm();
        let pose = ArmPose {
            raise_deg: 8.0,
            swing_deg: -6.0,
            elbow_deg: 10.0,
        };
        let t = Turns::of(&pose);
        for x in [
            Point3::new(330.0, 1480.0, 10.0),
            Point3::new(700.0, 1420.0, -50.0),
        ] {
            let n = Vector3::new(0.0, 0.6, 0.8);
            let q = arm.warp(&pose, &x).unwrap();
            assert!((q - x).norm() > 10.0, "the pose moves {x:?}");
            let qn = arm.carry(&t, &x, &n).1;
            let (back, bn) = arm.unwarp_by(&t, &q, &qn);
            assert!((back - x).norm() < 1e-3, "{x:?} -> {q:?} -> {back:?}");
            assert!((bn - n).norm() < 1e-5);
        }
        // Off the arm nothing moves; the straight pose moves nothing.
        assert!(arm.warp(&pose, &Point3::new(100.0, 1450.0, 0.0)).is_none());
        assert!(arm.warp(&pose, &Point3::new(300.0, 1100.0, 0.0)).is_none());
        let x = Point3::new(600.0, 1460.0, 0.0);
        assert!((arm.warp(&ArmPose::default(), &x).unwrap() - x).norm() < 1e-4);
    }

    /// A T-posed body's arms are found where they leave the trunk.
    #[test]
    fn a_t_poses_arms_are_found_beside_the_trunk() {
        let mut pts = Vec::new();
        // Trunk: 340 mm wide from 0.55 to 0.85 of 1700 mm; arms: 100 mm thick at 1450, out
        // to 850 mm.
        for i in -17..=17 {
            for j in 0..60 {
                pts.push(Point3::new(i as f32 * 10.0, 935.0 + j as f32 * 8.0, 0.0));
            }
        }
        for i in 17..=85 {
            for j in 0..10 {
                for s in [1.0, -1.0] {
                    pts.push(Point3::new(
                        s * i as f32 * 10.0,
                        1400.0 + j as f32 * 10.0,
                        0.0,
                    ));
                }
            }
        }
        let arms = find_arms(&pts, 1700.0);
        assert_eq!(arms.arms.len(), 2);
        for a in &arms.arms {
            let armpit = 180.0;
            let want = armpit - SHOULDER_INSIDE_ARMPIT * 1700.0;
            assert!((a.side * a.shoulder.x - want).abs() < 11.0, "{a:?}");
            assert!((a.shoulder.y - 1445.0).abs() < 5.0, "{a:?}");
            // The tip at 850 mm, the wrist a hand's length in, the elbow on the way there.
            let wrist = 860.0 - HAND * 1700.0;
            assert!(
                (a.side * a.shoulder.x + a.wrist_reach - wrist).abs() < 1e-3,
                "{a:?}"
            );
            let upper = a.side * (a.elbow.x - a.shoulder.x);
            assert!((upper - ELBOW_SPLIT * a.wrist_reach).abs() < 1e-3, "{a:?}");
        }
    }
}
