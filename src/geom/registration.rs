//! Colour pixels into the depth camera. A registered sensor (one camera, or colour resampled to
//! depth) needs only the ratio of the image sizes; an unregistered one (its own colour camera
//! beside the depth camera, its own lens) needs both intrinsics, the lens distortion and the
//! extrinsic, and, because the cameras sit apart, the depth of the point: the same colour
//! pixel lands on different depth pixels for a near and a far point (parallax).

use image::RgbImage;
use nalgebra::{Matrix3, Matrix4, Point2, Point3, Vector3};

use super::camera::{Calibration, Intrinsics};
use crate::geom::DepthFrame;

/// OpenCV's five-coefficient model (k1 k2 p1 p2 k3) on normalised image coordinates.
pub fn distort(x: f64, y: f64, k: &[f64; 5]) -> (f64, f64) {
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
    let xd = x * radial + 2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x);
    let yd = y * radial + k[2] * (r2 + 2.0 * y * y) + 2.0 * k[3] * x * y;
    (xd, yd)
}

/// The inverse of [`distort`] by fixed-point iteration (as OpenCV's undistortPoints), which
/// converges for the mild distortion of depth-sensor lenses inside their field of view.
pub fn undistort(xd: f64, yd: f64, k: &[f64; 5]) -> (f64, f64) {
    if k.iter().all(|c| *c == 0.0) {
        return (xd, yd);
    }
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
        let dx = 2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x);
        let dy = k[2] * (r2 + 2.0 * y * y) + 2.0 * k[3] * x * y;
        let (nx, ny) = ((xd - dx) / radial, (yd - dy) / radial);
        let done = (nx - x).abs() < 1e-12 && (ny - y).abs() < 1e-12;
        (x, y) = (nx, ny);
        if done {
            break;
        }
    }
    (x, y)
}

/// How colour pixels reach the depth image.
#[derive(Debug, Clone, PartialEq)]
pub enum ColorToDepth {
    /// The same camera at another resolution: scale by the image sizes.
    Scaled { sx: f32, sy: f32 },
    /// A camera of its own: undistort, cast the ray, meet the depth, reproject.
    Unregistered(Box<CameraPair>),
}

/// The two cameras of an unregistered sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraPair {
    pub color: Intrinsics,
    pub color_distortion: [f64; 5],
    pub depth: Intrinsics,
    /// Rotation and translation (mm) taking colour-camera points into the depth camera.
    pub depth_from_color_r: Matrix3<f64>,
    pub depth_from_color_t: Vector3<f64>,
}

/// Half side of the window the depth of a mapped joint is read from (pixels).
const DEPTH_WINDOW: i64 = 3;
/// A joint's own depth is used when within this of the frame's median joint depth; further
/// off (a joint over the background, or a hole) the median stands in (mm).
const DEPTH_AGREEMENT_MM: f32 = 400.0;
/// Depth assumed before any reading (mm): the middle of the tracker's working range.
const DEFAULT_DEPTH_MM: f32 = 3000.0;

impl ColorToDepth {
    /// The mapping for a sequence: `color` is the colour camera's calibration when it has its
    /// own (`color.calib` differing from `depth.calib`), `color_size` the colour images' size.
    pub fn new(
        depth: &Calibration,
        color: Option<&Calibration>,
        color_size: Option<(u32, u32)>,
    ) -> Self {
        let k = depth.intrinsics;
        // A registered sensor with a distorted lens: its depth is undistorted on reading
        // (`DepthUndistorter`), so its detections must be too, through the same camera.
        let distorted_registered =
            (color.is_none_or(|c| same_camera(depth, c)) && has_distortion(depth)).then_some(depth);
        match color
            .filter(|c| !same_camera(depth, c))
            .or(distorted_registered)
        {
            Some(c) => {
                let mut ci = c.intrinsics;
                if let Some((w, h)) = color_size
                    && (w, h) != (ci.width, ci.height)
                    && w > 0
                    && h > 0
                {
                    ci = ci.scaled_to(w, h);
                }
                // camera_from_world of colour takes depth-camera (reference) points into it.
                let color_from_depth = c.camera_from_world.unwrap_or_else(Matrix4::identity);
                let depth_from_world = depth.camera_from_world.unwrap_or_else(Matrix4::identity);
                let depth_from_color = depth_from_world
                    * color_from_depth
                        .try_inverse()
                        .unwrap_or_else(Matrix4::identity);
                ColorToDepth::Unregistered(Box::new(CameraPair {
                    color: ci,
                    color_distortion: c.distortion,
                    depth: k,
                    depth_from_color_r: depth_from_color.fixed_view::<3, 3>(0, 0).into_owned(),
                    depth_from_color_t: depth_from_color.fixed_view::<3, 1>(0, 3).into_owned(),
                }))
            }
            None => {
                let (cw, ch) = color_size.unwrap_or((k.width, k.height));
                if cw == 0 || ch == 0 {
                    return ColorToDepth::Scaled { sx: 1.0, sy: 1.0 };
                }
                ColorToDepth::Scaled {
                    sx: k.width as f32 / cw as f32,
                    sy: k.height as f32 / ch as f32,
                }
            }
        }
    }

    pub fn is_registered(&self) -> bool {
        matches!(self, ColorToDepth::Scaled { .. })
    }

    /// The factor the tracker scales detections by: the image-size ratio of a registered sensor;
    /// 1 for an unregistered one, whose detections are carried into depth pixels beforehand.
    pub fn detection_scale(&self) -> (f32, f32) {
        match self {
            ColorToDepth::Scaled { sx, sy } => (*sx, *sy),
            ColorToDepth::Unregistered(_) => (1.0, 1.0),
        }
    }

    /// The depth pixel of colour pixel `uv` for a point `depth_mm` in front of the depth camera
    /// (along its +Z). None when the ray does not reach that depth.
    pub fn map_at_depth(&self, uv: Point2<f32>, depth_mm: f32) -> Option<Point2<f32>> {
        match self {
            ColorToDepth::Scaled { sx, sy } => Some(Point2::new(uv.x * sx, uv.y * sy)),
            ColorToDepth::Unregistered(pair) => {
                let CameraPair {
                    color,
                    color_distortion,
                    depth,
                    depth_from_color_r,
                    depth_from_color_t,
                } = pair.as_ref();
                let xd = (uv.x as f64 - color.cx) / color.fx;
                let yd = (uv.y as f64 - color.cy) / color.fy;
                let (x, y) = undistort(xd, yd, color_distortion);
                let ray = depth_from_color_r * Vector3::new(x, y, 1.0);
                if ray.z.abs() < 1e-9 {
                    return None;
                }
                let s = (depth_mm as f64 - depth_from_color_t.z) / ray.z;
                if s <= 0.0 {
                    return None;
                }
                let p = ray * s + depth_from_color_t;
                depth.project(&Point3::new(p.x as f32, p.y as f32, p.z as f32))
            }
        }
    }

    /// The colour image as the depth camera sees it: each depth pixel with a reading takes the
    /// colour where its point lies in the colour camera (nearest pixel, through the colour
    /// lens), so colour and depth share one grid for the scanner's vertex colours and the
    /// per-frame log; a pixel without a reading has no colour (black). A registered sensor's
    /// image is only resized.
    pub fn color_in_depth_grid(&self, depth: &DepthFrame, color: &RgbImage) -> RgbImage {
        let (w, h) = (depth.width, depth.height);
        match self {
            ColorToDepth::Scaled { .. } => {
                if color.dimensions() == (w, h) {
                    color.clone()
                } else {
                    image::imageops::resize(color, w, h, image::imageops::FilterType::Nearest)
                }
            }
            ColorToDepth::Unregistered(pair) => {
                let CameraPair {
                    color: kc,
                    color_distortion,
                    depth: kd,
                    depth_from_color_r,
                    depth_from_color_t,
                } = pair.as_ref();
                let color_from_depth_r = depth_from_color_r.transpose();
                let (cw, ch) = color.dimensions();
                let mut out = RgbImage::new(w, h);
                for (v, row) in out.rows_mut().enumerate() {
                    for (u, px) in row.enumerate() {
                        let z = depth.at(u as u32, v as u32) as f64;
                        if z <= 0.0 {
                            continue;
                        }
                        let p = Vector3::new(
                            (u as f64 - kd.cx) / kd.fx * z,
                            (v as f64 - kd.cy) / kd.fy * z,
                            z,
                        );
                        let c = color_from_depth_r * (p - depth_from_color_t);
                        if c.z <= 1e-6 {
                            continue;
                        }
                        let (xd, yd) = distort(c.x / c.z, c.y / c.z, color_distortion);
                        let (uc, vc) = ((kc.fx * xd + kc.cx).round(), (kc.fy * yd + kc.cy).round());
                        if uc >= 0.0 && vc >= 0.0 && uc < cw as f64 && vc < ch as f64 {
                            *px = *color.get_pixel(uc as u32, vc as u32);
                        }
                    }
                }
                out
            }
        }
    }

    /// Colour pixels of one person's joints into depth pixels, each at the depth the depth image
    /// reads there (two rounds: the first lands near enough to read it), the joints' median
    /// depth standing in where a joint's own reading is missing or far from the others'.
    pub fn map_joints(
        &self,
        uvs: &[Option<Point2<f32>>],
        frame: &DepthFrame,
    ) -> Vec<Option<Point2<f32>>> {
        if self.is_registered() {
            return uvs
                .iter()
                .map(|uv| uv.and_then(|p| self.map_at_depth(p, DEFAULT_DEPTH_MM)))
                .collect();
        }
        let mut depths: Vec<f32> = vec![DEFAULT_DEPTH_MM; uvs.len()];
        let mut out: Vec<Option<Point2<f32>>> = vec![None; uvs.len()];
        for _round in 0..2 {
            for (i, uv) in uvs.iter().enumerate() {
                out[i] = uv.and_then(|p| self.map_at_depth(p, depths[i]));
            }
            let readings: Vec<Option<f32>> = out
                .iter()
                .map(|p| p.and_then(|p| window_depth(frame, p)))
                .collect();
            let mut valid: Vec<f32> = readings.iter().flatten().copied().collect();
            if valid.is_empty() {
                break;
            }
            valid.sort_by(f32::total_cmp);
            let median = valid[valid.len() / 2];
            for (d, r) in depths.iter_mut().zip(&readings) {
                *d = match r {
                    Some(z) if (z - median).abs() <= DEPTH_AGREEMENT_MM => *z,
                    _ => median,
                };
            }
        }
        for (i, uv) in uvs.iter().enumerate() {
            out[i] = uv.and_then(|p| self.map_at_depth(p, depths[i]));
        }
        out
    }
}

fn has_distortion(c: &Calibration) -> bool {
    c.distortion.iter().any(|k| *k != 0.0)
}

/// Resamples a depth image taken through a distorted lens into the pinhole image the renderer
/// and the tracker assume. Nearest neighbour: interpolating depth would invent surfaces
/// between a body's edge and the wall behind it. The map is computed once per camera.
#[derive(Debug, Clone)]
pub struct DepthUndistorter {
    width: u32,
    height: u32,
    /// For each output pixel, the source pixel's index, or `u32::MAX` outside the image.
    source: Vec<u32>,
}

impl DepthUndistorter {
    /// None for a camera without distortion (nothing to do).
    pub fn new(calibration: &Calibration) -> Option<DepthUndistorter> {
        if !has_distortion(calibration) {
            return None;
        }
        let k = calibration.intrinsics;
        let mut source = Vec::with_capacity(k.width as usize * k.height as usize);
        for v in 0..k.height {
            for u in 0..k.width {
                let (x, y) = ((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy);
                let (xd, yd) = distort(x, y, &calibration.distortion);
                let (su, sv) = ((k.fx * xd + k.cx).round(), (k.fy * yd + k.cy).round());
                let inside = su >= 0.0 && sv >= 0.0 && su < k.width as f64 && sv < k.height as f64;
                source.push(if inside {
                    sv as u32 * k.width + su as u32
                } else {
                    u32::MAX
                });
            }
        }
        Some(DepthUndistorter {
            width: k.width,
            height: k.height,
            source,
        })
    }

    /// The pinhole depth image; a frame of another size is returned unchanged (the caller's
    /// size check reports it).
    pub fn apply(&self, frame: DepthFrame) -> DepthFrame {
        if (frame.width, frame.height) != (self.width, self.height) {
            return frame;
        }
        let mm = self
            .source
            .iter()
            .map(|&i| {
                if i == u32::MAX {
                    0.0
                } else {
                    frame.mm[i as usize]
                }
            })
            .collect();
        DepthFrame {
            width: frame.width,
            height: frame.height,
            mm,
        }
    }
}

fn same_camera(a: &Calibration, b: &Calibration) -> bool {
    let extrinsic = |c: &Calibration| c.camera_from_world.unwrap_or_else(Matrix4::identity);
    a.distortion == b.distortion
        && (extrinsic(a) - extrinsic(b)).abs().max() < 1e-9
        && (a.intrinsics == b.intrinsics || {
            // The same lens at another resolution: the intrinsics scale with the image.
            let s = b
                .intrinsics
                .scaled_to(a.intrinsics.width, a.intrinsics.height);
            (s.fx - a.intrinsics.fx).abs() < 1e-6
                && (s.fy - a.intrinsics.fy).abs() < 1e-6
                && (s.cx - a.intrinsics.cx).abs() < 1e-3
                && (s.cy - a.intrinsics.cy).abs() < 1e-3
        })
}

/// The median valid depth in a small window round `p`, or None.
fn window_depth(frame: &DepthFrame, p: Point2<f32>) -> Option<f32> {
    let (u, v) = (p.x.round() as i64, p.y.round() as i64);
    let mut zs: Vec<f32> = Vec::with_capacity(49);
    for dv in -DEPTH_WINDOW..=DEPTH_WINDOW {
        for du in -DEPTH_WINDOW..=DEPTH_WINDOW {
            let (x, y) = (u + du, v + dv);
            if x < 0 || y < 0 {
                continue;
            }
            let z = frame.at(x as u32, y as u32);
            if z > 0.0 && z.is_finite() {
                zs.push(z);
            }
        }
    }
    if zs.is_empty() {
        return None;
    }
    zs.sort_by(f32::total_cmp);
    Some(zs[zs.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::transform;

    #[test]
    fn undistort_inverts_distort_across_the_image() {
        let k = [-0.12, 0.04, 0.0007, -0.0004, 0.0];
        for &(x, y) in &[(0.0, 0.0), (0.3, -0.2), (-0.6, 0.35), (0.65, 0.4)] {
            let (xd, yd) = distort(x, y, &k);
            let (xu, yu) = undistort(xd, yd, &k);
            assert!(
                (xu - x).abs() < 1e-9 && (yu - y).abs() < 1e-9,
                "{x} {y} -> {xu} {yu}"
            );
        }
    }

    /// The validation's unregistered sensor: colour 1280x720 25 mm beside depth 640x480.
    fn sensor() -> (Calibration, Calibration) {
        let depth = Calibration::new(Intrinsics::DEFAULT);
        let mut color = Calibration::new(Intrinsics {
            width: 1280,
            height: 720,
            fx: 912.4,
            fy: 915.1,
            cx: 652.3,
            cy: 371.8,
        });
        color.distortion = [-0.12, 0.04, 0.0007, -0.0004, 0.0];
        let r =
            transform::rotation_from_rodrigues(Vector3::new(0.00612687, -0.01046127, 0.0035226));
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&Vector3::new(-25.0096, -0.4946, 0.9357));
        color.camera_from_world = Some(m);
        (depth, color)
    }

    fn to_color(color: &Calibration, p: &Point3<f64>) -> Point2<f32> {
        let m = color.camera_from_world.unwrap();
        let q = m.fixed_view::<3, 3>(0, 0) * p.coords + m.fixed_view::<3, 1>(0, 3);
        let (xd, yd) = distort(q.x / q.z, q.y / q.z, &color.distortion);
        let k = color.intrinsics;
        Point2::new((k.fx * xd + k.cx) as f32, (k.fy * yd + k.cy) as f32)
    }

    #[test]
    fn a_colour_pixel_lands_on_the_depth_pixel_of_the_same_point() {
        let (depth, color) = sensor();
        let map = ColorToDepth::new(&depth, Some(&color), Some((1280, 720)));
        assert!(!map.is_registered());
        for p in [
            Point3::new(-600.0, 400.0, 2600.0),
            Point3::new(350.0, -700.0, 3400.0),
            Point3::new(0.0, 0.0, 1500.0),
        ] {
            let truth = depth
                .intrinsics
                .project(&Point3::new(p.x as f32, p.y as f32, p.z as f32))
                .unwrap();
            let uv = to_color(&color, &p);
            let got = map.map_at_depth(uv, p.z as f32).unwrap();
            assert!((got - truth).norm() < 0.01, "{got} vs {truth}");
            // The image-size ratio misses by pixels: what the mapping is for.
            let ratio = Point2::new(uv.x * 0.5, uv.y * 480.0 / 720.0);
            assert!((ratio - truth).norm() > 3.0, "{ratio} vs {truth}");
        }
    }

    #[test]
    fn the_colour_image_is_carried_onto_the_depth_pixels_through_both_cameras() {
        let (depth, color) = sensor();
        let map = ColorToDepth::new(&depth, Some(&color), Some((1280, 720)));
        // Each colour pixel names itself; a wall at 2.5 m with a hole.
        let img = RgbImage::from_fn(1280, 720, |u, v| {
            image::Rgb([(u / 5) as u8, (v / 3) as u8, 7])
        });
        let k = depth.intrinsics;
        let mut frame = DepthFrame::zeros(k.width, k.height);
        frame.mm.iter_mut().for_each(|d| *d = 2500.0);
        frame.mm[(100 * k.width + 100) as usize] = 0.0;
        let out = map.color_in_depth_grid(&frame, &img);
        assert_eq!(out.dimensions(), (k.width, k.height));
        for (u, v) in [(320u32, 240u32), (40, 30), (600, 450)] {
            let p = Point3::new(
                (u as f64 - k.cx) / k.fx * 2500.0,
                (v as f64 - k.cy) / k.fy * 2500.0,
                2500.0,
            );
            let uv = to_color(&color, &p);
            let want = [
                (uv.x.round() as u32 / 5) as u8,
                (uv.y.round() as u32 / 3) as u8,
                7,
            ];
            assert_eq!(out.get_pixel(u, v).0, want, "depth pixel ({u}, {v})");
        }
        assert_eq!(
            out.get_pixel(100, 100).0,
            [0, 0, 0],
            "no reading, no colour"
        );
    }

    #[test]
    fn joints_meet_the_depth_the_image_reads_there() {
        let (depth, color) = sensor();
        let map = ColorToDepth::new(&depth, Some(&color), Some((1280, 720)));
        // A flat person 1800 mm away in front of a wall at 4000 mm.
        let k = depth.intrinsics;
        let mut frame = DepthFrame::zeros(k.width, k.height);
        for v in 0..k.height {
            for u in 0..k.width {
                frame.mm[(v * k.width + u) as usize] = if (200..440).contains(&u) {
                    1800.0
                } else {
                    4000.0
                };
            }
        }
        let points = [
            Point3::new(-200.0, 0.0, 1800.0),
            Point3::new(150.0, 300.0, 1800.0),
        ];
        let uvs: Vec<Option<Point2<f32>>> = points
            .iter()
            .map(|p| Some(to_color(&color, p)))
            .chain([None])
            .collect();
        let got = map.map_joints(&uvs, &frame);
        for (p, g) in points.iter().zip(&got) {
            let truth = k
                .project(&Point3::new(p.x as f32, p.y as f32, p.z as f32))
                .unwrap();
            assert!((g.unwrap() - truth).norm() < 0.05, "{g:?} vs {truth}");
        }
        assert!(got[2].is_none());
    }

    #[test]
    fn a_distorted_depth_image_is_resampled_onto_the_pinhole_grid() {
        let mut c = Calibration::new(Intrinsics::DEFAULT);
        c.distortion = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633];
        let k = c.intrinsics;
        // A pinhole image: a near square at pixels 480..500 x 380..400 on a far wall.
        let near = |u: u32, v: u32| (480..500).contains(&u) && (380..400).contains(&v);
        // What the distorted lens records: each pixel sees the pinhole pixel of its ray.
        let mut seen = DepthFrame::zeros(k.width, k.height);
        for v in 0..k.height {
            for u in 0..k.width {
                let (x, y) = undistort(
                    (u as f64 - k.cx) / k.fx,
                    (v as f64 - k.cy) / k.fy,
                    &c.distortion,
                );
                let (pu, pv) = ((k.fx * x + k.cx).round(), (k.fy * y + k.cy).round());
                if pu >= 0.0 && pv >= 0.0 && pu < k.width as f64 && pv < k.height as f64 {
                    seen.mm[(v * k.width + u) as usize] = if near(pu as u32, pv as u32) {
                        2000.0
                    } else {
                        3000.0
                    };
                }
            }
        }
        let centroid = |f: &DepthFrame| {
            let (mut n, mut su, mut sv) = (0.0, 0.0, 0.0);
            for v in 0..k.height {
                for u in 0..k.width {
                    if f.at(u, v) == 2000.0 {
                        (n, su, sv) = (n + 1.0, su + u as f64, sv + v as f64);
                    }
                }
            }
            (su / n, sv / n)
        };
        let (du, dv) = centroid(&seen);
        // The lens moved the square by pixels; the undistorted image puts it back.
        assert!((du - 489.5).hypot(dv - 389.5) > 3.0, "{du} {dv}");
        let fixed = DepthUndistorter::new(&c).unwrap().apply(seen);
        let (fu, fv) = centroid(&fixed);
        assert!((fu - 489.5).hypot(fv - 389.5) < 0.5, "{fu} {fv}");
        assert!(DepthUndistorter::new(&Calibration::default()).is_none());
    }

    #[test]
    fn a_registered_distorted_camera_undistorts_its_detections_as_its_depth() {
        let mut c = Calibration::new(Intrinsics::DEFAULT);
        c.distortion = [0.2312, -0.7849, -0.0033, -0.0001, 0.9172];
        let map = ColorToDepth::new(&c, Some(&c), Some((640, 480)));
        assert!(!map.is_registered());
        // A point seen at a distorted pixel lands on its pinhole pixel, where the undistorted
        // depth image has it, whatever its depth (one camera: no parallax).
        let k = c.intrinsics;
        let p = Point3::new(700.0f64, -450.0, 2500.0);
        let (xd, yd) = distort(p.x / p.z, p.y / p.z, &c.distortion);
        let seen = Point2::new((k.fx * xd + k.cx) as f32, (k.fy * yd + k.cy) as f32);
        let want = k
            .project(&Point3::new(p.x as f32, p.y as f32, p.z as f32))
            .unwrap();
        for z in [1500.0, 2500.0, 4000.0] {
            assert!((map.map_at_depth(seen, z).unwrap() - want).norm() < 0.01);
        }
        assert!((seen - want).norm() > 3.0);
    }

    #[test]
    fn the_same_camera_at_another_size_is_only_scaled() {
        let depth = Calibration::new(Intrinsics::DEFAULT);
        let color = Calibration::new(Intrinsics::DEFAULT.scaled_to(1280, 960));
        let map = ColorToDepth::new(&depth, Some(&color), Some((1280, 960)));
        assert_eq!(map, ColorToDepth::Scaled { sx: 0.5, sy: 0.5 });
    }
}
