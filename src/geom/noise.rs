//! A Kinect-like depth sensor: axial noise growing with the square of the distance (Nguyen,
//! Izadi and Lovell 2012, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and
//! Tracking": sigma_z = 1.2 + 1.9 (z - 0.4)^2 mm, z in metres, for surfaces up to 60 degrees from
//! the sensor axis), 1 mm quantisation, and missing readings where the structured-light sensor
//! loses them: along depth discontinuities and on surfaces seen at grazing angles.

use crate::geom::DepthFrame;
use crate::geom::Intrinsics;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// sigma(z) = base + quadratic * (z - offset)^2, mm with z in metres.
    pub sigma_base_mm: f32,
    pub sigma_quadratic_mm: f32,
    pub sigma_offset_m: f32,
    /// Depth counts are whole multiples of this (mm).
    pub quantisation_mm: f32,
    /// A pixel next to a jump of more than this (mm) to a neighbour, or next to no reading, is a
    /// depth edge.
    pub edge_jump_mm: f32,
    /// Chance that a depth-edge pixel has no reading.
    pub edge_dropout: f32,
    /// Surfaces whose normal is more than this many degrees from the viewing ray are lost.
    pub grazing_deg: f32,
}

impl Default for SensorNoise {
    fn default() -> Self {
        SensorNoise {
            sigma_base_mm: 1.2,
            sigma_quadratic_mm: 1.9,
            sigma_offset_m: 0.4,
            quantisation_mm: 1.0,
            edge_jump_mm: 40.0,
            edge_dropout: 0.5,
            grazing_deg: 80.0,
        }
    }
}

impl SensorNoise {
    /// Axial standard deviation at depth `z_mm`.
    pub fn sigma_mm(&self, z_mm: f32) -> f32 {
        let dz = z_mm / 1000.0 - self.sigma_offset_m;
        self.sigma_base_mm + self.sigma_quadratic_mm * dz * dz
    }

    /// Turns a clean depth frame into what the sensor would report. Edges and grazing angles
    /// are judged on the clean frame; `rng` decides dropouts and noise, pixel by pixel in order,
    /// so a seeded generator gives the same frame every time.
    pub fn apply<R: Rng>(&self, depth: &mut DepthFrame, intrinsics: &Intrinsics, rng: &mut R) {
        let (w, h) = (depth.width as usize, depth.height as usize);
        let clean = depth.mm.clone();
        let at = |u: usize, v: usize| clean[v * w + u];
        let cos_grazing = self.grazing_deg.to_radians().cos();
        for v in 0..h {
            for u in 0..w {
                let z = at(u, v);
                if z <= 0.0 {
                    continue;
                }
                let i = v * w + u;
                // Depth edge: a neighbour far away or empty.
                let mut edge = false;
                for (du, dv) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (nu, nv) = (u as i64 + du, v as i64 + dv);
                    if nu < 0 || nv < 0 || nu >= w as i64 || nv >= h as i64 {
                        continue;
                    }
                    let nz = at(nu as usize, nv as usize);
                    if nz <= 0.0 || (nz - z).abs() > self.edge_jump_mm {
                        edge = true;
                    }
                }
                let drop_edge: f32 = rng.random();
                if edge && drop_edge < self.edge_dropout {
                    depth.mm[i] = 0.0;
                    continue;
                }
                if u > 0 && v > 0 && u + 1 < w && v + 1 < h {
                    // Surface normal from one-sided differences on the smoother side, so a depth
                    // jump does not pass for a grazing surface.
                    let p = |uu: usize, vv: usize| {
                        intrinsics.backproject(uu as f32, vv as f32, at(uu, vv))
                    };
                    let side = |a: f32, b: f32| match (a > 0.0, b > 0.0) {
                        (true, true) => (a - z).abs() <= (b - z).abs(),
                        (a_ok, _) => a_ok,
                    };
                    let dx = if side(at(u + 1, v), at(u - 1, v)) {
                        p(u + 1, v) - p(u, v)
                    } else {
                        p(u, v) - p(u - 1, v)
                    };
                    let dy = if side(at(u, v + 1), at(u, v - 1)) {
                        p(u, v + 1) - p(u, v)
                    } else {
                        p(u, v) - p(u, v - 1)
                    };
                    let n = dx.cross(&dy);
                    let ray = p(u, v).coords;
                    let c = n.dot(&ray).abs() / (n.norm() * ray.norm()).max(1e-9);
                    if c < cos_grazing {
                        depth.mm[i] = 0.0;
                        continue;
                    }
                }
                let g: f32 = StandardNormal.sample(rng);
                let noisy = z + g * self.sigma_mm(z);
                let q = self.quantisation_mm;
                depth.mm[i] = if q > 0.0 {
                    (noisy / q).round() * q
                } else {
                    noisy
                };
                if depth.mm[i] <= 0.0 {
                    depth.mm[i] = 0.0;
                }
            }
        }
    }
}
