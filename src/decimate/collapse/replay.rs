//! The collapse log replayed onto the vertex attributes after the loop (normals, colours,
//! texture coordinates, skin), one attribute per thread, and each vertex's survivor.

use super::*;

/// Every vertex's owner after the logged collapses (of `n` vertices): the survivor of its
/// chain of merges.
pub(in crate::decimate) fn owners(n: usize, log: &[Merge]) -> Vec<u32> {
    let mut owner: Vec<u32> = (0..n as u32).collect();
    for &Merge {
        kept: a,
        removed: b,
        ..
    } in log.iter().rev()
    {
        owner[b as usize] = owner[a as usize];
    }
    owner
}

/// Applies the logged collapses to the attributes, in order, one attribute per thread: each
/// surviving vertex ends with the blend its collapses made.
pub(in crate::decimate) fn replay(log: &[Merge], attrs: &mut Attributes) {
    fn mix<const N: usize>(values: &mut [[f32; N]], log: &[Merge]) {
        for &Merge {
            kept: a,
            removed: b,
            t,
        } in log
        {
            let (x, y) = (values[a as usize], values[b as usize]);
            values[a as usize] = std::array::from_fn(|k| x[k] + (y[k] - x[k]) * t);
        }
    }
    let Attributes {
        normals,
        colors,
        uvs,
        skin,
    } = attrs;
    rayon::scope(|s| {
        if let Some(n) = normals {
            s.spawn(move |_| {
                for &Merge {
                    kept: a,
                    removed: b,
                    t,
                } in log
                {
                    let (na, nb) = (n[a as usize], n[b as usize]);
                    let m: [f32; 3] = std::array::from_fn(|k| na[k] + (nb[k] - na[k]) * t);
                    let len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
                    // Opposite normals cancel: keep the surviving vertex's.
                    if len > 1e-6 {
                        n[a as usize] = m.map(|c| c / len);
                    }
                }
            });
        }
        if let Some(c) = colors {
            s.spawn(move |_| mix(c, log));
        }
        if let Some(uv) = uvs {
            s.spawn(move |_| mix(uv, log));
        }
        if let Some((j, w)) = skin {
            s.spawn(move |_| {
                for &Merge {
                    kept: a,
                    removed: b,
                    t,
                } in log
                {
                    let (a, b) = (a as usize, b as usize);
                    (j[a], w[a]) = blend_skin(j[a], w[a], j[b], w[b], t);
                }
            });
        }
    });
}
