//! Pinhole cameras in the OpenCV convention: +X right, +Y down, +Z forward, pixel centres on
//! integer coordinates, (0, 0) the top-left pixel.

use nalgebra::{Matrix4, Point2, Point3};

/// Focal lengths and principal point in pixels, and the image size they belong to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The sensor the method was developed on (Kinect v1, VGA): the default when no calib exists.
    pub const DEFAULT: Intrinsics = Intrinsics {
        width: 640,
        height: 480,
        fx: 575.816,
        fy: 575.816,
        cx: 320.0,
        cy: 240.0,
    };

    /// Pixel coordinates of a camera-frame point (mm); `None` behind or on the optical centre.
    pub fn project(&self, p_mm: &Point3<f32>) -> Option<Point2<f32>> {
        if p_mm.z <= 0.0 {
            return None;
        }
        let z = p_mm.z as f64;
        Some(Point2::new(
            (self.fx * p_mm.x as f64 / z + self.cx) as f32,
            (self.fy * p_mm.y as f64 / z + self.cy) as f32,
        ))
    }

    /// The camera-frame point (mm) seen at pixel (u, v) with depth `depth_mm` along +Z.
    pub fn backproject(&self, u: f32, v: f32, depth_mm: f32) -> Point3<f32> {
        let d = depth_mm as f64;
        Point3::new(
            ((u as f64 - self.cx) * d / self.fx) as f32,
            ((v as f64 - self.cy) * d / self.fy) as f32,
            depth_mm,
        )
    }

    /// These intrinsics for an image scaled to `width` x `height` (pixel centres kept aligned).
    /// A centred pinhole from fields of view (radians), as OpenNI converts them; `None` for an
    /// impossible camera (no pixels, or a field of view outside 0.01..3 rad).
    pub fn from_fov(width: u32, height: u32, hfov: f64, vfov: f64) -> Option<Intrinsics> {
        if !(hfov > 0.01 && hfov < 3.0 && vfov > 0.01 && vfov < 3.0) || width == 0 || height == 0 {
            return None;
        }
        Some(Intrinsics {
            width,
            height,
            fx: width as f64 / 2.0 / (hfov / 2.0).tan(),
            fy: height as f64 / 2.0 / (vfov / 2.0).tan(),
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        })
    }

    pub fn scaled_to(&self, width: u32, height: u32) -> Intrinsics {
        let sx = width as f64 / self.width as f64;
        let sy = height as f64 / self.height as f64;
        Intrinsics {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }
}

/// Everything a `.calib` file says about one camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub intrinsics: Intrinsics,
    /// OpenCV order: k1 k2 p1 p2 k3.
    pub distortion: [f64; 5],
    /// Maps reference-frame points (mm) into this camera's frame; `None` for the reference camera.
    pub camera_from_world: Option<Matrix4<f64>>,
    pub near_mm: f64,
    pub far_mm: f64,
    /// Millimetres per depth count in the depth images.
    pub depth_unit_mm: f64,
}

impl Calibration {
    pub const DEFAULT_NEAR_MM: f64 = 100.0;
    pub const DEFAULT_FAR_MM: f64 = 10_000.0;

    pub fn new(intrinsics: Intrinsics) -> Self {
        Calibration {
            intrinsics,
            distortion: [0.0; 5],
            camera_from_world: None,
            near_mm: Self::DEFAULT_NEAR_MM,
            far_mm: Self::DEFAULT_FAR_MM,
            depth_unit_mm: 1.0,
        }
    }
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration::new(Intrinsics::DEFAULT)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backproject_inverts_project_to_a_micrometre() {
        let k = Intrinsics::DEFAULT;
        let p = Point3::new(-312.5, 401.25, 2512.0);
        let uv = k.project(&p).unwrap();
        let q = k.backproject(uv.x, uv.y, p.z);
        assert!((p - q).norm() < 1e-3, "{p} vs {q}");
    }

    #[test]
    fn principal_point_is_the_optical_axis() {
        let k = Intrinsics::DEFAULT;
        let uv = k.project(&Point3::new(0.0, 0.0, 1000.0)).unwrap();
        assert_eq!((uv.x, uv.y), (320.0, 240.0));
    }
}
