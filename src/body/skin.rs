//! Per-vertex skin weights: up to four joint influences, summing to one.

use anyhow::{Result, bail};

pub const MAX_INFLUENCES: usize = 4;

/// Fixed-width influences so that skinning loops never chase pointers. Unused slots have weight 0.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SkinWeights {
    pub joints: Vec<[u16; MAX_INFLUENCES]>,
    pub weights: Vec<[f32; MAX_INFLUENCES]>,
}

impl SkinWeights {
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Vertex `v`'s (joint, weight) pairs, the form `from_lists` takes back.
    pub fn influences(&self, v: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        self.joints[v]
            .iter()
            .zip(self.weights[v])
            .map(|(&j, w)| (usize::from(j), w))
    }

    /// Builds weights from any number of (joint, weight) pairs per vertex: keeps the four
    /// strongest and renormalises. A vertex with no positive weight goes to `fallback_joint`.
    pub fn from_lists(lists: &[Vec<(usize, f32)>], fallback_joint: usize) -> Self {
        let mut sw = SkinWeights {
            joints: Vec::with_capacity(lists.len()),
            weights: Vec::with_capacity(lists.len()),
        };
        for list in lists {
            let mut l: Vec<(usize, f32)> = list
                .iter()
                .copied()
                .filter(|&(_, w)| w > 0.0 && w.is_finite())
                .collect();
            // Merge duplicates of the same joint before ranking.
            l.sort_by_key(|&(j, _)| j);
            l.dedup_by(|b, a| {
                if a.0 == b.0 {
                    a.1 += b.1;
                    true
                } else {
                    false
                }
            });
            l.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            l.truncate(MAX_INFLUENCES);
            let total: f32 = l.iter().map(|p| p.1).sum();
            let mut j = [0u16; MAX_INFLUENCES];
            let mut w = [0f32; MAX_INFLUENCES];
            if total > 0.0 {
                for (k, &(joint, weight)) in l.iter().enumerate() {
                    j[k] = joint as u16;
                    w[k] = weight / total;
                }
            } else {
                j[0] = fallback_joint as u16;
                w[0] = 1.0;
            }
            sw.joints.push(j);
            sw.weights.push(w);
        }
        sw
    }

    /// Largest deviation of any vertex's weight sum from one.
    pub fn max_sum_error(&self) -> f32 {
        self.weights
            .iter()
            .map(|w| (w.iter().sum::<f32>() - 1.0).abs())
            .fold(0.0, f32::max)
    }

    /// Checks lengths, joint ids and weight values.
    pub fn validate(&self, vertex_count: usize, joint_count: usize) -> Result<()> {
        if self.joints.len() != vertex_count || self.weights.len() != vertex_count {
            bail!(
                "skin weights for {} vertices, but the mesh has {vertex_count}",
                self.joints.len()
            );
        }
        for (v, (j, w)) in self.joints.iter().zip(&self.weights).enumerate() {
            for k in 0..MAX_INFLUENCES {
                if !w[k].is_finite() || w[k] < 0.0 {
                    bail!("vertex {v} has an invalid skin weight {}", w[k]);
                }
                if w[k] > 0.0 && j[k] as usize >= joint_count {
                    bail!(
                        "vertex {v} is weighted to joint {}, but there are {joint_count} joints",
                        j[k]
                    );
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn from_lists_keeps_four_strongest_and_normalises() {
        let sw = SkinWeights::from_lists(
            &[
                vec![(0, 0.1), (1, 0.5), (2, 0.2), (3, 0.3), (4, 0.4), (1, 0.5)],
                vec![],
            ],
            7,
        );
        assert_eq!(sw.joints[0], [1, 4, 3, 2]);
        let total = 1.0 + 0.4 + 0.3 + 0.2;
        assert!((sw.weights[0][0] - 1.0 / total).abs() < 1e-6);
        assert_eq!((sw.joints[1][0], sw.weights[1][0]), (7, 1.0));
        assert!(sw.max_sum_error() < 1e-6);
    }
}
