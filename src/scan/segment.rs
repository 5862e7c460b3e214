//! Step 2: find the floor and the subject. The floor is the dominant plane below the subject
//! (RANSAC, `geom::plane`); the subject is the nearest large connected surface once the floor is gone.

use crate::geom::Intrinsics;
use crate::io::depth::DepthFrame;
use anyhow::{Result, bail};

pub use crate::geom::plane::{Plane, fit_floor};

/// Pixels of the subject: above the floor by more than 15 mm, in depth-continuous regions no
/// farther than a band behind the nearest large one (the back wall is large too, but farther).
pub fn segment_subject(depth: &DepthFrame, k: &Intrinsics, floor: &Plane) -> Result<Vec<bool>> {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let cand: Vec<bool> = depth
        .mm
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            z > 0.0
                && floor.signed_distance(&k.backproject((i % w) as f32, (i / w) as f32, z)) > 15.0
        })
        .collect();
    // Connected components with a depth-continuity rule.
    let mut label = vec![u32::MAX; w * h];
    let mut comps: Vec<(usize, f64)> = Vec::new(); // (size, sum of depth)
    let mut stack = Vec::new();
    for s in 0..w * h {
        if !cand[s] || label[s] != u32::MAX {
            continue;
        }
        let id = comps.len() as u32;
        let (mut size, mut zsum) = (0usize, 0.0f64);
        label[s] = id;
        stack.push(s);
        while let Some(i) = stack.pop() {
            size += 1;
            zsum += depth.mm[i] as f64;
            let (u, v) = (i % w, i / w);
            let z = depth.mm[i];
            let mut visit = |j: usize| {
                if cand[j] && label[j] == u32::MAX && (depth.mm[j] - z).abs() < 20.0 + z * 0.01 {
                    label[j] = id;
                    stack.push(j);
                }
            };
            if u > 0 {
                visit(i - 1)
            }
            if u + 1 < w {
                visit(i + 1)
            }
            if v > 0 {
                visit(i - w)
            }
            if v + 1 < h {
                visit(i + w)
            }
        }
        comps.push((size, zsum / size as f64));
    }
    let big = (w * h) / 200;
    let seed = comps
        .iter()
        .filter(|c| c.0 >= big)
        .map(|c| c.1)
        .min_by(|a, b| a.total_cmp(b));
    let Some(seed_depth) = seed else {
        bail!("no subject in front of the camera (no region of {big} pixels above the floor)")
    };
    // A limb in front of the body splits the subject into several regions in the image: keep
    // every region within a depth band around the nearest large one (the wall lies beyond it).
    let band = seed_depth + SUBJECT_BAND_MM as f64;
    let mut keep: Vec<bool> = comps.iter().map(|c| c.0 >= 20 && c.1 < band).collect();
    drop_detached(&label, &mut keep, &comps, w, h);
    Ok(label
        .iter()
        .map(|&l| l != u32::MAX && keep[l as usize])
        .collect())
}

/// How far (pixels) a region may lie from the subject's in the image and still be part of it:
/// a limb in front of the body touches its silhouette, across at most a projector shadow.
pub const ATTACHED_PX: usize = 12;

/// Keeps, of the regions in the band, those joined to the subject in the image: the subject is
/// the large region nearest the image's centre (the scanner's camera is aimed at the person),
/// and a region counts when it lies within [`ATTACHED_PX`] of one already kept. Furniture at
/// the person's depth but apart from them (a table, a chair) is dropped.
fn drop_detached(label: &[u32], keep: &mut [bool], comps: &[(usize, f64)], w: usize, h: usize) {
    let big = (w * h) / 200;
    // Each kept region's pixel centroid, to find the one nearest the centre.
    let mut sums = vec![(0f64, 0f64); comps.len()];
    for (i, &l) in label.iter().enumerate() {
        if l != u32::MAX && keep[l as usize] {
            sums[l as usize].0 += (i % w) as f64;
            sums[l as usize].1 += (i / w) as f64;
        }
    }
    let centre = (w as f64 / 2.0, h as f64 / 2.0);
    let Some(subject) = (0..comps.len())
        .filter(|&c| keep[c] && comps[c].0 >= big)
        .min_by(|&a, &b| {
            let d = |c: usize| {
                let n = comps[c].0 as f64;
                (sums[c].0 / n - centre.0).hypot(sums[c].1 / n - centre.1)
            };
            d(a).total_cmp(&d(b))
        })
    else {
        return;
    };
    let mut kept = vec![false; comps.len()];
    kept[subject] = true;
    loop {
        // The kept regions' mask grown by ATTACHED_PX (a separable square dilation).
        let mut mask: Vec<bool> = label
            .iter()
            .map(|&l| l != u32::MAX && kept[l as usize])
            .collect();
        for pass in 0..2 {
            let mut out = vec![false; w * h];
            for v in 0..h {
                for u in 0..w {
                    let on = |d: isize| -> bool {
                        let (uu, vv) = if pass == 0 {
                            (u as isize + d, v as isize)
                        } else {
                            (u as isize, v as isize + d)
                        };
                        uu >= 0
                            && vv >= 0
                            && (uu as usize) < w
                            && (vv as usize) < h
                            && mask[vv as usize * w + uu as usize]
                    };
                    let r = ATTACHED_PX as isize;
                    out[v * w + u] = (-r..=r).any(on);
                }
            }
            mask = out;
        }
        let mut grew = false;
        for (i, &l) in label.iter().enumerate() {
            if l != u32::MAX && keep[l as usize] && !kept[l as usize] && mask[i] {
                kept[l as usize] = true;
                grew = true;
            }
        }
        if !grew {
            break;
        }
    }
    for (k, c) in keep.iter_mut().zip(kept) {
        *k = *k && c;
    }
}

/// How far behind the nearest large region the subject may still reach (mm): a T-pose turned
/// sideways is about an arm's length deep; the wall behind stands farther.
pub const SUBJECT_BAND_MM: f32 = 900.0;
