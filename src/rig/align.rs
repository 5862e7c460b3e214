//! The scan before fitting: which components and holes it has, whether it stands in the avatar
//! frame in a T-pose, and its measurements (height, arm span, girths at landmark heights) that
//! start the template fit.
//!
//! Landmarks are fractions of the height above the floor, at the built-in body's proportions
//! (Drillis and Contini); the template is measured at the same fractions of its own height, so
//! the ratios match like with like even where a landmark misses the anatomical spot a little.

use crate::mesh::Mesh;
use anyhow::Result;
use nalgebra::{Point2, Point3};

/// What the scan's connectivity says, and which triangles the fit may trust.
#[derive(Debug, Clone)]
pub struct Inspection {
    /// Triangles of each connected component, largest first.
    pub components: Vec<usize>,
    /// Edges used by one triangle only: a watertight scan has none.
    pub boundary_edges: usize,
    /// Triangles of components large enough to be part of the body (at least 5% of the largest).
    pub body_triangles: Vec<bool>,
    pub warnings: Vec<String>,
}

/// Components smaller than this fraction of the largest are left out of the fit (still rigged).
const MIN_COMPONENT_FRACTION: f32 = 0.05;

/// Connected components (through shared vertices) and holes.
pub fn inspect(mesh: &Mesh) -> Result<Inspection> {
    if mesh.triangles.is_empty() {
        crate::bail_input!(
            "the scan has no triangles (a surface mesh is needed, not a point cloud)"
        );
    }
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let p = parent[i as usize];
            parent[i as usize] = parent[p as usize];
            i = p;
        }
        i
    }
    for t in &mesh.triangles {
        let a = find(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = find(&mut parent, v);
            if a != b {
                parent[b as usize] = a;
            }
        }
    }
    let mut count = std::collections::HashMap::<u32, usize>::new();
    let roots: Vec<u32> = mesh
        .triangles
        .iter()
        .map(|t| {
            let r = find(&mut parent, t[0]);
            *count.entry(r).or_default() += 1;
            r
        })
        .collect();
    let mut components: Vec<usize> = count.values().copied().collect();
    components.sort_unstable_by(|a, b| b.cmp(a));
    let largest = components[0];
    let min = (largest as f32 * MIN_COMPONENT_FRACTION).ceil() as usize;
    let body_triangles = roots.iter().map(|r| count[r] >= min).collect();
    let boundary_edges = mesh.topology().boundary_edges;
    let mut warnings = Vec::new();
    if components.len() > 1 {
        let small = components.iter().filter(|&&c| c < min).count();
        warnings.push(format!(
            "the scan has {} separate pieces (largest {} triangles{}); all are rigged, from the \
             closest point of the fitted template",
            components.len(),
            largest,
            if small > 0 {
                format!(", {small} too small to fit against")
            } else {
                String::new()
            }
        ));
    }
    if boundary_edges > 0 {
        warnings.push(format!(
            "the scan has holes ({boundary_edges} open edges); the fit ignores the missing surface"
        ));
    }
    Ok(Inspection {
        components,
        boundary_edges,
        body_triangles,
        warnings,
    })
}

/// A cross-section where a measurement is taken, in fractions of the height: horizontal slices
/// (`y` above the floor, the part between `lo` and `hi` across, from the body's centre line) and
/// vertical slices across an arm (`x` from the centre line, both arms averaged).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Landmark {
    Horizontal {
        y: f32,
        lo: f32,
        hi: f32,
    },
    /// Across both legs: the left one (x > centre) and the mirrored right one, averaged.
    Leg {
        y: f32,
    },
    Arm {
        x: f32,
    },
}

pub const CHEST: Landmark = Landmark::Horizontal {
    y: 0.72,
    lo: -0.16,
    hi: 0.16,
};
pub const WAIST: Landmark = Landmark::Horizontal {
    y: 0.625,
    lo: -0.16,
    hi: 0.16,
};
pub const BELLY: Landmark = Landmark::Horizontal {
    y: 0.575,
    lo: -0.16,
    hi: 0.16,
};
pub const HIPS: Landmark = Landmark::Horizontal {
    y: 0.50,
    lo: -0.16,
    hi: 0.16,
};
pub const NECK: Landmark = Landmark::Horizontal {
    y: 0.85,
    lo: -0.05,
    hi: 0.05,
};
pub const THIGH: Landmark = Landmark::Leg { y: 0.40 };
pub const CALF: Landmark = Landmark::Leg { y: 0.22 };
pub const UPPER_ARM: Landmark = Landmark::Arm { x: 0.19 };
pub const FOREARM: Landmark = Landmark::Arm { x: 0.34 };

/// Arm slices take what lies between these heights (fractions of the height): the arm, not the
/// shoulder or the hips below.
pub const ARM_BAND: (f32, f32) = (0.70, 0.93);

/// The scan's measurements (mm, avatar frame).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Measurements {
    /// Lowest point: the soles.
    pub floor_y_mm: f32,
    pub height_mm: f32,
    /// Fingertip to fingertip.
    pub arm_span_mm: f32,
    /// Centre of the hips' cross-section (the body's centre line), x and z.
    pub centre_x_mm: f32,
    pub centre_z_mm: f32,
    /// Width of the hips' cross-section.
    pub hip_width_mm: f32,
    pub chest_girth_mm: f32,
    pub waist_girth_mm: f32,
    pub belly_girth_mm: f32,
    pub neck_girth_mm: f32,
    pub thigh_girth_mm: f32,
    pub calf_girth_mm: f32,
    pub upper_arm_girth_mm: f32,
    pub forearm_girth_mm: f32,
}

/// Points where a plane `p[axis] = value` cuts the edges of the chosen triangles.
pub(super) fn cut(mesh: &Mesh, use_tri: &[bool], axis: usize, value: f32) -> Vec<Point3<f32>> {
    cut_segments(mesh, use_tri, axis, value)
        .into_iter()
        .flatten()
        .collect()
}

/// The segments where a plane `p[axis] = value` cuts the chosen triangles: a triangle the plane
/// crosses has exactly two edges whose ends lie on either side.
pub(super) fn cut_segments(
    mesh: &Mesh,
    use_tri: &[bool],
    axis: usize,
    value: f32,
) -> Vec<[Point3<f32>; 2]> {
    let mut out = Vec::new();
    for (t, &keep) in mesh.triangles.iter().zip(use_tri) {
        if !keep {
            continue;
        }
        let p = t.map(|i| mesh.positions[i as usize]);
        let mut cut = [Point3::origin(); 2];
        let mut found = 0;
        for k in 0..3 {
            let (a, b) = (p[k], p[(k + 1) % 3]);
            let (da, db) = (a[axis] - value, b[axis] - value);
            if (da < 0.0) != (db < 0.0) && found < 2 {
                cut[found] = a + (b - a) * (da / (da - db));
                found += 1;
            }
        }
        if found == 2 {
            out.push(cut);
        }
    }
    out
}

/// Perimeter of the convex hull (a tape measure round the section), mm; 0 for fewer than three
/// points.
pub fn hull_perimeter(points: &[Point2<f32>]) -> f32 {
    let mut p: Vec<Point2<f32>> = points.to_vec();
    if p.len() < 3 {
        return 0.0;
    }
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: &Point2<f32>, a: &Point2<f32>, b: &Point2<f32>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f32>> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f32>>> = if pass == 0 {
            Box::new(p.iter())
        } else {
            Box::new(p.iter().rev())
        };
        for q in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0
            {
                hull.pop();
            }
            hull.push(*q);
        }
        hull.pop();
    }
    let n = hull.len();
    (0..n).map(|i| (hull[(i + 1) % n] - hull[i]).norm()).sum()
}

/// The scan's body points and their bounding box.
struct BodyPoints {
    /// The body's vertices, then samples of its surface (see `body_points`).
    pts: Vec<Point3<f32>>,
    lo: Point3<f32>,
    hi: Point3<f32>,
    /// The height, `hi.y - lo.y`.
    h: f32,
}

impl BodyPoints {
    /// A height as a fraction of the body's, from the floor.
    fn frac(&self, y: f32) -> f32 {
        (y - self.lo.y) / self.h
    }
}

/// The centre line and width from the hips' section.
struct HipSection {
    cx: f32,
    cz: f32,
    width: f32,
}

/// Measures the scan and checks that it stands in the avatar frame (mm, +Y up, facing +Z) in a
/// T-pose; the error says what is wrong.
pub fn measure(mesh: &Mesh, inspection: &Inspection) -> Result<Measurements> {
    let use_tri = &inspection.body_triangles;
    let body = body_points(mesh, use_tri);
    let (lo, hi, h) = (body.lo, body.hi, body.h);
    check_upright_t_pose(&body)?;
    check_hands_level(&body)?;
    let hips = hip_section(mesh, use_tri, &body)?;
    check_arms_level(&body, hips.cx)?;
    check_legs_apart(&body, hips.cx)?;
    check_facing(&body, hips.cz)?;

    let floor = lo.y;
    let ctx = SliceContext {
        mesh,
        use_tri,
        floor,
        h,
        cx: hips.cx,
        cz: hips.cz,
    };
    Ok(Measurements {
        floor_y_mm: floor,
        height_mm: h,
        arm_span_mm: hi.x - lo.x,
        centre_x_mm: hips.cx,
        centre_z_mm: hips.cz,
        hip_width_mm: hips.width,
        chest_girth_mm: ctx.girth(CHEST),
        waist_girth_mm: ctx.girth(WAIST),
        belly_girth_mm: ctx.girth(BELLY),
        neck_girth_mm: ctx.girth(NECK),
        thigh_girth_mm: ctx.girth(THIGH),
        calf_girth_mm: ctx.girth(CALF),
        upper_arm_girth_mm: ctx.girth(UPPER_ARM),
        forearm_girth_mm: ctx.girth(FOREARM),
    })
}

/// The vertices of the chosen triangles, their bounding box, and samples of their surface.
fn body_points(mesh: &Mesh, use_tri: &[bool]) -> BodyPoints {
    let mut used = vec![false; mesh.positions.len()];
    for (t, &k) in mesh.triangles.iter().zip(use_tri) {
        if k {
            t.iter().for_each(|&v| used[v as usize] = true);
        }
    }
    let mut pts: Vec<Point3<f32>> = mesh
        .positions
        .iter()
        .zip(&used)
        .filter(|(_, u)| **u)
        .map(|(p, _)| *p)
        .collect();
    let (mut lo, mut hi) = (pts[0], pts[0]);
    for p in &pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let h = hi.y - lo.y;
    // The checks below count surface, not vertices: add samples so that a coarse mesh (few
    // vertices on long triangles) reads like a dense one.
    if h > 0.0 {
        let body = Mesh {
            positions: mesh.positions.clone(),
            triangles: mesh
                .triangles
                .iter()
                .zip(use_tri)
                .filter(|(_, k)| **k)
                .map(|(t, _)| *t)
                .collect(),
            ..Mesh::default()
        };
        pts.extend(crate::mesh::distance::sample_surface(
            &body,
            (0.006 * h).max(1.0),
        ));
    }
    BodyPoints { pts, lo, hi, h }
}

/// A person's height along +Y, arms out along X.
fn check_upright_t_pose(body: &BodyPoints) -> Result<()> {
    let (lo, hi, h) = (body.lo, body.hi, body.h);
    if !(800.0..=2500.0).contains(&h) {
        crate::bail_input!(
            "the scan is {h:.0} mm tall along +Y; a person of 0.8-2.5 m is expected, in \
             millimetres, +Y up (the avatar frame that `avatar scan` writes)"
        );
    }
    let span_x = hi.x - lo.x;
    let span_z = hi.z - lo.z;
    if span_x < 0.75 * h {
        if span_z >= 0.75 * h {
            crate::bail_input!(
                "the arms lie along Z: the subject faces +-X, but the avatar frame has the \
                 subject facing +Z with +X to the subject's left"
            );
        }
        crate::bail_input!(
            "not a T-pose: the scan is {span_x:.0} mm wide for a height of {h:.0} mm (arms \
             held out to the sides span about the height); are the arms down?"
        );
    }
    Ok(())
}

/// Hands at the sides at shoulder height.
fn check_hands_level(body: &BodyPoints) -> Result<()> {
    let (lo, hi, h) = (body.lo, body.hi, body.h);
    for (side, sign, edge) in [("left", 1.0f32, hi.x), ("right", -1.0, lo.x)] {
        let tip: Vec<f32> = body
            .pts
            .iter()
            .filter(|p| sign * (p.x - edge) > -0.03 * h)
            .map(|p| body.frac(p.y))
            .collect();
        let y = tip.iter().sum::<f32>() / tip.len().max(1) as f32;
        if !(0.66..=0.95).contains(&y) {
            let hint = if y < 0.34 {
                " (upside down? the avatar frame has +Y up)"
            } else {
                ""
            };
            crate::bail_input!(
                "not a T-pose: the {side} extremity is at {:.0}% of the height, but hands held \
                 out level with the shoulders are at about 81%{hint}",
                100.0 * y
            );
        }
    }
    Ok(())
}

/// The centre line and width from the hips' section.
fn hip_section(mesh: &Mesh, use_tri: &[bool], body: &BodyPoints) -> Result<HipSection> {
    let (lo, hi, h) = (body.lo, body.hi, body.h);
    let hips_y = lo.y + HIPS_Y * h;
    let hips: Vec<Point3<f32>> = cut(mesh, use_tri, 1, hips_y)
        .into_iter()
        .filter(|p| (p.x - (lo.x + hi.x) / 2.0).abs() < 0.2 * h)
        .collect();
    if hips.len() < 8 {
        crate::bail_input!("the scan has no closed cross-section at hip height");
    }
    let (mut hx0, mut hx1, mut hz0, mut hz1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for p in &hips {
        hx0 = hx0.min(p.x);
        hx1 = hx1.max(p.x);
        hz0 = hz0.min(p.z);
        hz1 = hz1.max(p.z);
    }
    Ok(HipSection {
        cx: (hx0 + hx1) / 2.0,
        cz: (hz0 + hz1) / 2.0,
        width: hx1 - hx0,
    })
}

/// Arms level: the mean height of each arm between a fifth and two fifths of the height out.
fn check_arms_level(body: &BodyPoints, cx: f32) -> Result<()> {
    let h = body.h;
    for (side, sign) in [("left", 1.0f32), ("right", -1.0)] {
        let band: Vec<f32> = body
            .pts
            .iter()
            .filter(|p| {
                let x = sign * (p.x - cx);
                (0.2 * h..0.4 * h).contains(&x) && body.frac(p.y) > 0.45
            })
            .map(|p| body.frac(p.y))
            .collect();
        if band.is_empty() {
            crate::bail_input!(
                "not a T-pose: nothing of the {side} arm between a fifth and two fifths of the \
                 height out from the centre line, above the hips"
            );
        }
        let y = band.iter().sum::<f32>() / band.len() as f32;
        if !(0.72..=0.90).contains(&y) {
            crate::bail_input!(
                "not a T-pose: the {side} arm is not held out level (its middle is at {:.0}% of \
                 the height, the shoulders at about 81%)",
                100.0 * y
            );
        }
    }
    Ok(())
}

/// Legs apart below the knees.
fn check_legs_apart(body: &BodyPoints, cx: f32) -> Result<()> {
    let h = body.h;
    let shins: Vec<&Point3<f32>> = body
        .pts
        .iter()
        .filter(|p| (0.12..0.30).contains(&body.frac(p.y)))
        .collect();
    let between = shins
        .iter()
        .filter(|p| (p.x - cx).abs() < 0.012 * h)
        .count();
    if shins.is_empty() || between as f32 > 0.01 * shins.len() as f32 {
        crate::bail_input!(
            "not a T-pose: the legs touch or cross between the ankles and the knees; the scan \
             needs the feet apart"
        );
    }
    Ok(())
}

/// Facing: the feet point forwards.
fn check_facing(body: &BodyPoints, cz: f32) -> Result<()> {
    let feet: Vec<f32> = body
        .pts
        .iter()
        .filter(|p| body.frac(p.y) < 0.03)
        .map(|p| p.z - cz)
        .collect();
    let toes = feet.iter().sum::<f32>() / feet.len().max(1) as f32;
    if toes < 0.0 {
        crate::bail_input!(
            "the scan faces -Z (the feet point backwards); the avatar frame has the subject \
             facing +Z: turn it 180 degrees about Y"
        );
    }
    Ok(())
}

/// Height (fraction) of the hips' section that defines the centre line and the hip width.
pub const HIPS_Y: f32 = 0.50;

struct SliceContext<'a> {
    mesh: &'a Mesh,
    use_tri: &'a [bool],
    floor: f32,
    h: f32,
    cx: f32,
    cz: f32,
}

impl SliceContext<'_> {
    fn girth(&self, l: Landmark) -> f32 {
        let h = self.h;
        match l {
            Landmark::Horizontal { y, lo, hi } => {
                let pts: Vec<Point2<f32>> = cut(self.mesh, self.use_tri, 1, self.floor + y * h)
                    .into_iter()
                    .filter(|p| (lo * h..=hi * h).contains(&(p.x - self.cx)))
                    .map(|p| Point2::new(p.x, p.z - self.cz))
                    .collect();
                hull_perimeter(&pts)
            }
            Landmark::Leg { y } => {
                let pts = cut(self.mesh, self.use_tri, 1, self.floor + y * h);
                let side = |sign: f32| {
                    let s: Vec<Point2<f32>> = pts
                        .iter()
                        .filter(|p| (0.0..0.2 * h).contains(&(sign * (p.x - self.cx))))
                        .map(|p| Point2::new(p.x, p.z))
                        .collect();
                    hull_perimeter(&s)
                };
                (side(1.0) + side(-1.0)) / 2.0
            }
            Landmark::Arm { x } => {
                let side = |sign: f32| {
                    let s: Vec<Point2<f32>> =
                        cut(self.mesh, self.use_tri, 0, self.cx + sign * x * h)
                            .into_iter()
                            .filter(|p| {
                                let f = (p.y - self.floor) / h;
                                (ARM_BAND.0..ARM_BAND.1).contains(&f)
                            })
                            .map(|p| Point2::new(p.y, p.z))
                            .collect();
                    hull_perimeter(&s)
                };
                (side(1.0) + side(-1.0)) / 2.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_perimeter_of_a_square_with_inner_points() {
        let pts: Vec<Point2<f32>> = [
            (0.0, 0.0),
            (10.0, 0.0),
            (10.0, 10.0),
            (0.0, 10.0),
            (5.0, 5.0),
            (2.0, 7.0),
            (5.0, 0.0),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        assert!((hull_perimeter(&pts) - 40.0).abs() < 1e-4);
    }
}
