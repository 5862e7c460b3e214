//! Step 1: many frames of a still subject into one denoised depth map, then vertex and normal
//! maps for registration.

use crate::geom::{Intrinsics, SensorNoise};
use crate::io::depth::DepthFrame;
use anyhow::{Result, bail};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

/// One view after fusion.
#[derive(Debug, Clone)]
pub struct FusedView {
    pub depth: DepthFrame,
    /// Per pixel: how far the readings strayed from their median (median absolute deviation,
    /// mm; 0 where there was no reading).
    pub spread_mm: Vec<f32>,
    pub frames: usize,
}

/// Fuses frames by a per-pixel robust mean: the median of the valid readings, then the mean of
/// those within 3 median-absolute-deviations (at least 2 mm) of it. A pixel needs readings in a
/// third of the frames to count.
pub fn fuse_frames(frames: &[DepthFrame]) -> Result<FusedView> {
    let Some(first) = frames.first() else {
        bail!("a view has no frames")
    };
    let (w, h) = (first.width, first.height);
    if let Some((i, f)) = frames
        .iter()
        .enumerate()
        .find(|(_, f)| (f.width, f.height) != (w, h))
    {
        bail!(
            "frame {i} is {}x{}, but the view's first frame is {w}x{h}",
            f.width,
            f.height
        );
    }
    let n = (w * h) as usize;
    let min_count = frames.len().div_ceil(3).max(1);
    let mut depth = vec![0.0f32; n];
    let mut spread = vec![0.0f32; n];
    depth
        .par_chunks_mut(w as usize)
        .zip(spread.par_chunks_mut(w as usize))
        .enumerate()
        .for_each(|(row, (d_row, s_row))| {
            // The readings' bits: positive floats order as their bit patterns do, and a small
            // integer sort is a branch-free network; median and MAD then come from the sorted
            // readings in one walk (the same values selection would pick).
            let mut keys: Vec<u32> = Vec::with_capacity(frames.len());
            for u in 0..w as usize {
                let i = row * w as usize + u;
                keys.clear();
                keys.extend(
                    frames
                        .iter()
                        .map(|f| f.mm[i])
                        .filter(|v| *v > 0.0)
                        .map(f32::to_bits),
                );
                if keys.len() < min_count {
                    continue;
                }
                (d_row[u], s_row[u]) = fuse_sorted(&mut keys);
            }
        });
    Ok(FusedView {
        depth: DepthFrame {
            width: w,
            height: h,
            mm: depth,
        },
        spread_mm: spread,
        frames: frames.len(),
    })
}

/// One pixel's fused depth and spread from its valid readings' bit patterns (sorted here): the
/// mean of the readings within 3 MADs (at least 2 mm) of their median, and the MAD.
fn fuse_sorted(keys: &mut [u32]) -> (f32, f32) {
    keys.sort_unstable();
    let (med, mad) = median_and_mad(keys);
    let band = (3.0 * 1.4826 * mad).max(2.0);
    // Exact in f64 whatever the order (at most a few dozen readings of a 16-bit sensor), so
    // the same as summing them as they came.
    let (mut sum, mut cnt) = (0.0f64, 0usize);
    for &k in keys.iter() {
        let v = f32::from_bits(k);
        if (v - med).abs() <= band {
            sum += v as f64;
            cnt += 1;
        }
    }
    ((sum / cnt.max(1) as f64) as f32, mad)
}

/// The median of positive readings given sorted as bit patterns, and the median of their
/// absolute deviations from it: bit for bit what [`median`] gives for both.
fn median_and_mad(sorted: &[u32]) -> (f32, f32) {
    let at = |k: usize| f32::from_bits(sorted[k]);
    let n = sorted.len();
    let mid = n / 2;
    let med = if n % 2 == 1 {
        at(mid)
    } else {
        (at(mid - 1) + at(mid)) / 2.0
    };
    // Deviations grow outwards from the median on either side: merge the two runs up to the
    // middle one.
    let p = sorted.partition_point(|&k| f32::from_bits(k) < med);
    let (mut l, mut r) = (p, p);
    let (mut prev, mut cur) = (0.0f32, 0.0f32);
    for _ in 0..=mid {
        let left = (l > 0).then(|| (at(l - 1) - med).abs());
        let right = (r < n).then(|| (at(r) - med).abs());
        prev = cur;
        cur = match (left, right) {
            (Some(a), Some(b)) if a <= b => {
                l -= 1;
                a
            }
            (Some(a), None) => {
                l -= 1;
                a
            }
            (_, Some(b)) => {
                r += 1;
                b
            }
            (None, None) => break, // not reached: mid < n
        };
    }
    let mad = if n % 2 == 1 { cur } else { (prev + cur) / 2.0 };
    (med, mad)
}

/// The median by selection (the reference `median_and_mad` reproduces).
#[cfg(test)]
fn median(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    let hi = v[mid];
    if v.len() % 2 == 1 {
        hi
    } else {
        let lo = v[..mid].iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        (lo + hi) / 2.0
    }
}

/// Per-pixel camera-frame points and normals of a depth map.
pub type VertexNormalMaps = (Vec<Option<Point3<f32>>>, Vec<Option<Vector3<f32>>>);

/// Camera-frame points and unit normals (pointing towards the camera) of a depth map;
/// `None` where there is no reading or no normal. The depth is first smoothed by a bilateral
/// filter (5x5, range sigma 2.5 sigma(z)) so the normals are not noise.
pub fn vertex_normal_maps(depth: &DepthFrame, k: &Intrinsics) -> VertexNormalMaps {
    let smooth = bilateral(depth);
    let (w, h) = (depth.width as usize, depth.height as usize);
    let points: Vec<Option<Point3<f32>>> = (0..w * h)
        .map(|i| {
            let z = smooth[i];
            (z > 0.0).then(|| k.backproject((i % w) as f32, (i / w) as f32, z))
        })
        .collect();
    let normals = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (u, v) = (i % w, i / w);
            if u + 1 >= w || v + 1 >= h || u == 0 || v == 0 {
                return None;
            }
            let p = points[i]?;
            let px = points[i + 1].or(points[i - 1].map(|q| p + (p - q)))?;
            let py = points[i + w].or(points[i - w].map(|q| p + (p - q)))?;
            let (dx, dy) = (px - p, py - p);
            // Neighbours across a depth jump are another surface.
            if dx.norm() > 30.0 || dy.norm() > 30.0 {
                return None;
            }
            let n = dx.cross(&dy);
            let len = n.norm();
            if len < 1e-9 {
                return None;
            }
            let mut n = n / len;
            if n.dot(&p.coords) > 0.0 {
                n = -n;
            }
            Some(n)
        })
        .collect();
    (points, normals)
}

/// The sensor's axial noise at `z_mm`: the one model (`SensorNoise`), squaring the offset
/// first. `SensorNoise::sigma_mm` multiplies left to right, which differs in the last bit, and
/// the scan's surfaces and every figure measured on them were made with this order.
pub(crate) fn sensor_sigma_mm(noise: &SensorNoise, z_mm: f32) -> f32 {
    let dz = z_mm / 1000.0 - noise.sigma_offset_m;
    noise.sigma_base_mm + noise.sigma_quadratic_mm * (dz * dz)
}

fn bilateral(depth: &DepthFrame) -> Vec<f32> {
    let noise = SensorNoise::default();
    let (w, h) = (depth.width as i64, depth.height as i64);
    (0..(w * h) as usize)
        .into_par_iter()
        .map(|i| {
            let z = depth.mm[i];
            if z <= 0.0 {
                return 0.0;
            }
            let (u, v) = (i as i64 % w, i as i64 / w);
            let sigma = 2.5 * sensor_sigma_mm(&noise, z);
            let (mut sum, mut wsum) = (0.0f32, 0.0f32);
            for dv in -2..=2 {
                for du in -2..=2 {
                    let (x, y) = (u + du, v + dv);
                    if x < 0 || y < 0 || x >= w || y >= h {
                        continue;
                    }
                    let zz = depth.mm[(y * w + x) as usize];
                    if zz <= 0.0 {
                        continue;
                    }
                    let r = (zz - z) / sigma;
                    let s = (du * du + dv * dv) as f32 / 4.5;
                    let wt = (-(r * r) / 2.0 - s / 2.0).exp();
                    sum += wt * zz;
                    wsum += wt;
                }
            }
            sum / wsum
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The per-pixel fusion as it was first written (selection, readings in frame order).
    fn fuse_by_selection(readings: &[f32]) -> (f32, f32) {
        let mut vals: Vec<f32> = readings.iter().copied().filter(|v| *v > 0.0).collect();
        let med = median(&mut vals);
        let mut dev: Vec<f32> = vals.iter().map(|v| (v - med).abs()).collect();
        let mad = median(&mut dev);
        let band = (3.0 * 1.4826 * mad).max(2.0);
        let (mut sum, mut cnt) = (0.0f64, 0usize);
        for &v in &vals {
            if (v - med).abs() <= band {
                sum += v as f64;
                cnt += 1;
            }
        }
        ((sum / cnt.max(1) as f64) as f32, mad)
    }

    #[test]
    fn sorted_fusion_matches_selection_exactly() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for case in 0..30_000 {
            let n = rng.random_range(1..=64usize);
            // Whole-mm readings with many ties, dropouts and outliers, or fractions.
            let readings: Vec<f32> = (0..n)
                .map(|_| match case % 3 {
                    0 => rng.random_range(1995..2006) as f32,
                    1 => {
                        if rng.random_bool(0.1) {
                            0.0
                        } else if rng.random_bool(0.1) {
                            rng.random_range(500..4000) as f32
                        } else {
                            rng.random_range(2400..2520) as f32
                        }
                    }
                    _ => rng.random_range(100.0f32..4000.0),
                })
                .collect();
            if readings.iter().all(|v| *v <= 0.0) {
                continue;
            }
            let mut keys: Vec<u32> = readings
                .iter()
                .filter(|v| **v > 0.0)
                .map(|v| v.to_bits())
                .collect();
            let got = fuse_sorted(&mut keys);
            let want = fuse_by_selection(&readings);
            assert_eq!(
                (got.0.to_bits(), got.1.to_bits()),
                (want.0.to_bits(), want.1.to_bits()),
                "{readings:?}"
            );
        }
    }
}
