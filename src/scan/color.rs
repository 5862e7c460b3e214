//! Step 6: per-vertex colour from the colour frames, blending the views that see a vertex best.

use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use image::RgbImage;
use nalgebra::{Matrix4, Point3, Vector3};
use rayon::prelude::*;

/// One registered view's colour and depth.
pub struct ColourView<'a> {
    pub camera_from_model: Matrix4<f32>,
    pub color: &'a RgbImage,
    pub depth: &'a DepthFrame,
}

/// Colours (linear 0..1) for model-frame vertices with outward normals. A view contributes where
/// its depth agrees with the vertex (visible, within 20 mm), weighted by the cube of the cosine
/// between the normal and the direction to the camera; unseen vertices take the mean colour.
pub fn colour_vertices(
    positions: &[Point3<f32>],
    normals: &[Vector3<f32>],
    k: &Intrinsics,
    views: &[ColourView],
) -> Vec<[f32; 3]> {
    let mut out: Vec<Option<[f32; 3]>> = positions
        .par_iter()
        .zip(normals)
        .map(|(p, n)| {
            let (mut acc, mut wsum) = ([0.0f32; 3], 0.0f32);
            for v in views {
                let c = v.camera_from_model.transform_point(p);
                if c.z <= 0.0 {
                    continue;
                }
                let nc = v.camera_from_model.transform_vector(n);
                let cos = nc.dot(&(-c.coords / c.coords.norm()));
                if cos <= 0.1 {
                    continue;
                }
                let Some(px) = k.project(&c) else { continue };
                let (u, w) = (px.x.round(), px.y.round());
                if u < 0.0 || w < 0.0 || u >= v.color.width() as f32 || w >= v.color.height() as f32
                {
                    continue;
                }
                let d = v.depth.at(u as u32, w as u32);
                if d <= 0.0 || (d - c.z).abs() > 20.0 {
                    continue;
                }
                let wt = cos * cos * cos;
                let rgb = v.color.get_pixel(u as u32, w as u32).0;
                for ch in 0..3 {
                    acc[ch] += wt * rgb[ch] as f32 / 255.0;
                }
                wsum += wt;
            }
            (wsum > 0.0).then(|| acc.map(|a| a / wsum))
        })
        .collect();
    let seen: Vec<[f32; 3]> = out.iter().flatten().copied().collect();
    let mean = if seen.is_empty() {
        [0.6; 3]
    } else {
        let s = seen
            .iter()
            .fold([0.0f32; 3], |a, c| [a[0] + c[0], a[1] + c[1], a[2] + c[2]]);
        s.map(|x| x / seen.len() as f32)
    };
    out.iter_mut().map(|c| c.take().unwrap_or(mean)).collect()
}
