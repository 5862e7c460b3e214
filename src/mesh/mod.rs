//! Triangle meshes in millimetres, with the optional per-vertex attributes the formats carry.

pub mod closest;
pub mod distance;
pub mod iso;

use anyhow::{Result, bail};
use nalgebra::{Point3, Vector3};
use std::collections::HashMap;

/// An indexed triangle mesh. Attributes are per vertex; `None` when the source had none.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, mm.
    pub positions: Vec<Point3<f32>>,
    /// Unit vertex normals.
    pub normals: Option<Vec<Vector3<f32>>>,
    /// Linear RGB in 0..1.
    pub colors: Option<Vec<[f32; 3]>>,
    pub uvs: Option<Vec<[f32; 2]>>,
    /// Counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

/// Axis-aligned bounds, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: Point3<f32>,
    pub max: Point3<f32>,
}

impl Aabb {
    pub fn size(&self) -> Vector3<f32> {
        self.max - self.min
    }
}

/// What the edges of a mesh say about its topology.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Topology {
    /// Edges used by exactly one triangle: zero for a watertight mesh.
    pub boundary_edges: usize,
    /// Edges used by three or more triangles.
    pub non_manifold_edges: usize,
    /// Edges used twice in the same direction: neighbours that disagree on orientation.
    pub misoriented_edges: usize,
}

impl Topology {
    pub fn is_watertight_manifold(&self) -> bool {
        self.boundary_edges == 0 && self.non_manifold_edges == 0 && self.misoriented_edges == 0
    }
}

impl Mesh {
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Bounds of the vertices; `None` for an empty mesh.
    pub fn bounds(&self) -> Option<Aabb> {
        let first = *self.positions.first()?;
        let mut b = Aabb {
            min: first,
            max: first,
        };
        for p in &self.positions {
            b.min = b.min.inf(p);
            b.max = b.max.sup(p);
        }
        Some(b)
    }

    /// Checks the invariants every reader guarantees: finite positions, attribute arrays as long
    /// as the positions, indices in range.
    pub fn validate(&self) -> Result<()> {
        let n = self.positions.len();
        if let Some(i) = self
            .positions
            .iter()
            .position(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            bail!(
                "vertex {i} has a non-finite position {:?}",
                self.positions[i]
            );
        }
        let check = |name: &str, len: Option<usize>| -> Result<()> {
            match len {
                Some(l) if l != n => bail!("{name}: {l} values for {n} vertices"),
                _ => Ok(()),
            }
        };
        check("normals", self.normals.as_ref().map(Vec::len))?;
        check("colours", self.colors.as_ref().map(Vec::len))?;
        check("texture coordinates", self.uvs.as_ref().map(Vec::len))?;
        if let Some(i) = self
            .normals
            .iter()
            .flatten()
            .position(|v| !v.iter().all(|c| c.is_finite()))
        {
            bail!("vertex {i} has a non-finite normal");
        }
        for (t, tri) in self.triangles.iter().enumerate() {
            if let Some(&i) = tri.iter().find(|&&i| i as usize >= n) {
                bail!("triangle {t} uses vertex {i}, but there are only {n} vertices");
            }
        }
        Ok(())
    }

    /// Area-weighted vertex normals from the triangles (counter-clockwise = outward).
    pub fn compute_normals(&mut self) {
        let mut acc = vec![Vector3::<f32>::zeros(); self.positions.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            let n = (b - a).cross(&(c - a));
            for &i in t {
                acc[i as usize] += n;
            }
        }
        for n in &mut acc {
            let len = n.norm();
            *n = if len > 0.0 { *n / len } else { Vector3::y() };
        }
        self.normals = Some(acc);
    }

    /// Counts boundary, non-manifold and misoriented edges.
    pub fn topology(&self) -> Topology {
        // Directed edge counts, keyed by the undirected edge.
        let mut edges: HashMap<(u32, u32), (u32, u32)> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let e = edges.entry((a.min(b), a.max(b))).or_default();
                if a < b {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        let mut topo = Topology {
            boundary_edges: 0,
            non_manifold_edges: 0,
            misoriented_edges: 0,
        };
        for &(fwd, bwd) in edges.values() {
            match fwd + bwd {
                1 => topo.boundary_edges += 1,
                2 if fwd != 1 => topo.misoriented_edges += 1,
                2 => {}
                _ => topo.non_manifold_edges += 1,
            }
        }
        topo
    }

    /// Signed volume (mm^3): positive for a closed, outward-oriented mesh.
    pub fn signed_volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.positions[i as usize].coords.cast::<f64>());
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// An axis-aligned box centred at `centre` with the given size (mm): a small closed test mesh.
    pub fn cuboid(centre: Point3<f32>, size: Vector3<f32>) -> Mesh {
        let h = size / 2.0;
        let positions = (0..8)
            .map(|i| {
                let s = |bit: u32| if i & bit != 0 { 1.0 } else { -1.0 };
                centre + Vector3::new(s(1) * h.x, s(2) * h.y, s(4) * h.z)
            })
            .collect();
        // Two triangles per face, counter-clockwise seen from outside.
        let triangles = vec![
            [0, 4, 6],
            [0, 6, 2],
            [1, 3, 7],
            [1, 7, 5],
            [0, 1, 5],
            [0, 5, 4],
            [2, 6, 7],
            [2, 7, 3],
            [0, 2, 3],
            [0, 3, 1],
            [4, 5, 7],
            [4, 7, 6],
        ];
        Mesh {
            positions,
            triangles,
            ..Mesh::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_is_closed_and_outward() {
        let m = Mesh::cuboid(Point3::new(1.0, 2.0, 3.0), Vector3::new(10.0, 20.0, 30.0));
        assert!(m.topology().is_watertight_manifold(), "{:?}", m.topology());
        assert!(
            (m.signed_volume() - 6000.0).abs() < 1e-6,
            "{}",
            m.signed_volume()
        );
        m.validate().unwrap();
    }

    #[test]
    fn removing_a_triangle_opens_three_boundary_edges() {
        let mut m = Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0));
        m.triangles.pop();
        assert_eq!(m.topology().boundary_edges, 3);
    }

    #[test]
    fn validate_rejects_out_of_range_index() {
        let mut m = Mesh::cuboid(Point3::origin(), Vector3::new(1.0, 1.0, 1.0));
        m.triangles[3][1] = 8;
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("triangle 3 uses vertex 8"), "{e}");
    }
}
