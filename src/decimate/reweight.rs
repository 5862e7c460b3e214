//! Skin weights for the decimated vertices, read off the input surface where each one ends.
//!
//! The collapses blend the two ends' weights at every merge, so a vertex that took over a
//! stretch of surface across a joint carries a mix of everything it swallowed, weighted by the
//! order of the merges rather than by where it finally sits (after the fit, `refine`). The
//! input's weights at the vertex's closest point on the faces it took over are the weights of
//! the surface it stands for. Neither is always the better: where the merges were costed in
//! the poses (`pose::PoseTerm`) the placement was made for the blend, so each vertex keeps
//! whichever of the two makes the smaller error in the sample poses. Measured in the skinning
//! benchmark's 20 poses: `docs/decimate.md`, "Weights read off the surface".

use super::geometry::Compact;
use super::pose::PoseTerm;
use super::refine::closest_bary;
use crate::body::SkinWeights;
use rayon::prelude::*;

/// The weights of `kept` (surviving vertices of the working mesh, in output order): for each,
/// the input's weights interpolated at its closest point on the input faces that have a corner
/// merged into it (`owner`), merged by joint, the four strongest kept and renormalised.
pub(super) fn surface_weights(
    input_pos: &[[f64; 3]],
    input_tris: &[[u32; 3]],
    input_skin: &SkinWeights,
    owner: &[u32],
    pos: &[[f64; 3]],
    kept: &[usize],
) -> SkinWeights {
    // The input faces by the owners of their corners (a face twice under an owner of two of
    // its corners: the search below takes the first of equals, so that changes nothing).
    let owned: Vec<[u32; 3]> = input_tris
        .iter()
        .map(|t| t.map(|v| owner[v as usize]))
        .collect();
    let by_owner = Compact::new(&owned, owner.len());
    let lists: Vec<Vec<(usize, f32)>> = kept
        .par_iter()
        .map(|&v| {
            let best = by_owner
                .faces(v as u32)
                .iter()
                .map(|&f| {
                    let t = input_tris[f as usize];
                    let [a, b, c] = t.map(|i| input_pos[i as usize]);
                    let (bary, d2) = closest_bary(pos[v], a, b, c);
                    (d2, t, bary)
                })
                .min_by(|x, y| x.0.total_cmp(&y.0));
            match best {
                Some((_, t, bary)) => t
                    .iter()
                    .zip(bary)
                    .flat_map(|(&i, b)| {
                        input_skin
                            .influences(i as usize)
                            .map(move |(j, w)| (j, w * b as f32))
                    })
                    .collect(),
                // A vertex that took over no face (it cannot be live then, but stay total):
                // its own input weights.
                None => input_skin.influences(v).collect(),
            }
        })
        .collect();
    SkinWeights::from_lists(&lists, 0)
}

/// Per kept vertex, the weights of `surface` or of `replayed`, whichever makes the smaller
/// error in the sample poses (`pose`, against the posed faces the vertex took over).
pub(super) fn choose(
    mut surface: SkinWeights,
    replayed: SkinWeights,
    kept: &[usize],
    pos: &[[f64; 3]],
    pose: &PoseTerm,
) -> SkinWeights {
    let pick: Vec<bool> = kept
        .par_iter()
        .enumerate()
        .map(|(i, &v)| {
            let e = |sw: &SkinWeights| pose.error_with(v, &sw.joints[i], &sw.weights[i], pos[v]);
            matches!((e(&replayed), e(&surface)), (Some(r), Some(s)) if r < s)
        })
        .collect();
    for (i, keep_replayed) in pick.into_iter().enumerate() {
        if keep_replayed {
            surface.joints[i] = replayed.joints[i];
            surface.weights[i] = replayed.weights[i];
        }
    }
    surface
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit square of two triangles in z = 0 whose weights blend joint 1 into joint 2 along x:
    /// a vertex floating above it, owning all four corners, gets the blend at its foot.
    #[test]
    fn weights_are_the_surface_blend_at_the_closest_point() {
        let input_pos = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let input_tris = [[0, 1, 2], [0, 2, 3]];
        // Corner weights by x: 0 -> (1, 0), 1 -> (0, 1); the corners at x = 1 are 1 and 2.
        let skin = SkinWeights {
            joints: vec![[1, 2, 0, 0]; 4],
            weights: [0.0f32, 1.0, 1.0, 0.0]
                .into_iter()
                .map(|x| [1.0 - x, x, 0.0, 0.0])
                .collect(),
        };
        let owner = [0, 0, 0, 0];
        for (p, x) in [
            ([0.3, 0.6, 0.25], 0.3),
            ([0.8, 0.1, -0.5], 0.8),
            ([1.4, 0.5, 0.1], 1.0),
        ] {
            let pos = [p, [0.0; 3], [0.0; 3], [0.0; 3]];
            let sw = surface_weights(&input_pos, &input_tris, &skin, &owner, &pos, &[0]);
            let w_of = |j: u16| {
                (0..4)
                    .filter(|&k| sw.joints[0][k] == j)
                    .map(|k| sw.weights[0][k])
                    .sum::<f32>()
            };
            assert!((w_of(2) - x as f32).abs() < 1e-5, "{p:?}: {}", w_of(2));
            assert!(
                (w_of(1) - (1.0 - x) as f32).abs() < 1e-5,
                "{p:?}: {}",
                w_of(1)
            );
        }
    }

    /// Only the faces a vertex took over are searched: a nearer face owned by another vertex
    /// does not lend it its weights.
    #[test]
    fn only_faces_taken_over_are_searched() {
        // Two separate triangles, joint 1's at z = 0 and joint 2's at z = 10.
        let input_pos = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 10.0],
            [1.0, 0.0, 10.0],
            [0.0, 1.0, 10.0],
        ];
        let input_tris = [[0, 1, 2], [3, 4, 5]];
        let skin = SkinWeights {
            joints: [1u16, 1, 1, 2, 2, 2].map(|j| [j, 0, 0, 0]).to_vec(),
            weights: vec![[1.0, 0.0, 0.0, 0.0]; 6],
        };
        let owner = [0, 0, 0, 3, 3, 3];
        let mut pos = [[0.0; 3]; 6];
        pos[0] = [0.2, 0.2, 9.0];
        let sw = surface_weights(&input_pos, &input_tris, &skin, &owner, &pos, &[0]);
        assert_eq!((sw.joints[0][0], sw.weights[0][0]), (1, 1.0));
    }
}
