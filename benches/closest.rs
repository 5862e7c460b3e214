//! Closest-point queries on a ~430k-triangle body (person_V1's scan, subdivided twice): building
//! `mesh::closest::TriangleIndex` and answering 200k points near the surface, the figures issue
//! 32 chose the one grid by. On 2 busy cores: build 74 ms, 200k queries 9.8 s within 5 mm (24 s
//! within 30 mm), where the HashMap grid it replaced took 125 ms and 19.1 s (44 s), with
//! bit-identical distances; parry3d 0.26's `TriMesh::project_point` answered in 2.1 s (4.4 s)
//! after a 233 ms build, but 7% of its distances differed in the last bits (up to 1.2e-4 mm),
//! which would have moved the reports' figures.
//!
//! `cargo bench --bench closest` (`-- --mesh FILE.ply` for another surface, `--offset MM` for
//! points farther off it than the default 5 mm, where the fine cells cost most; `--dump FILE`
//! writes the triangles, the points and the distances as little-endian f32/u32 for outside
//! comparison).

mod common;

use avatar::mesh::Mesh;
use avatar::mesh::closest::TriangleIndex;
use nalgebra::Point3;
use std::collections::HashMap;
use std::time::Instant;

const QUERIES: usize = 200_000;

/// Each triangle into four through its edges' midpoints (shared, so the mesh stays closed).
fn subdivide(m: &Mesh) -> Mesh {
    let mut positions = m.positions.clone();
    let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut at = |a: u32, b: u32, positions: &mut Vec<Point3<f32>>| -> u32 {
        *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
            let p = nalgebra::center(&positions[a as usize], &positions[b as usize]);
            positions.push(p);
            (positions.len() - 1) as u32
        })
    };
    let mut triangles = Vec::with_capacity(m.triangles.len() * 4);
    for &[a, b, c] in &m.triangles {
        let (ab, bc, ca) = (
            at(a, b, &mut positions),
            at(b, c, &mut positions),
            at(c, a, &mut positions),
        );
        triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    Mesh {
        positions,
        triangles,
        ..Mesh::default()
    }
}

/// Points within `offset_mm` of the surface on either side, seeded.
fn queries(m: &Mesh, n: usize, offset_mm: f32) -> Vec<Point3<f32>> {
    let mut next = common::uniform();
    (0..n)
        .map(|_| {
            let t = m.triangles
                [((next() * m.triangles.len() as f32) as usize).min(m.triangles.len() - 1)];
            let [a, b, c] = t.map(|i| m.positions[i as usize]);
            let (mut u, mut v) = (next(), next());
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            let n = (b - a).cross(&(c - a)).normalize();
            a + (b - a) * u + (c - a) * v + n * ((next() - 0.5) * 2.0 * offset_mm)
        })
        .collect()
}

/// The best of three runs of `f`, seconds, with its last result.
fn best_of_3<T>(mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..3 {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.unwrap())
}

fn main() {
    let flag = common::flag;
    let path = flag("--mesh").map_or_else(
        || {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../shared/validation/person_V1/mesh.ply")
        },
        std::path::PathBuf::from,
    );
    let base = avatar::io::ply::read(&path).expect("the benchmark's mesh");
    let mesh = subdivide(&subdivide(&base));
    let offset_mm: f32 = flag("--offset").map_or(5.0, |s| s.parse().expect("--offset MM"));
    let points = queries(&mesh, QUERIES, offset_mm);
    println!(
        "{}: {} triangles, {} points within {offset_mm} mm of the surface, {} threads",
        path.display(),
        mesh.triangles.len(),
        points.len(),
        rayon::current_num_threads()
    );

    let (build, grid) = best_of_3(|| TriangleIndex::new(&mesh.positions, &mesh.triangles));
    let (query, distances) = best_of_3(|| grid.distances(&points));
    println!(
        "dense grid (TriangleIndex): build {:.0} ms, {} queries {:.0} ms",
        build * 1e3,
        QUERIES,
        query * 1e3
    );

    if let Some(out) = flag("--dump") {
        let mut bytes = Vec::new();
        let mut put = |v: u32| bytes.extend_from_slice(&v.to_le_bytes());
        put(mesh.positions.len() as u32);
        put(mesh.triangles.len() as u32);
        put(points.len() as u32);
        for p in &mesh.positions {
            p.coords.iter().for_each(|x| put(x.to_bits()));
        }
        for t in &mesh.triangles {
            t.iter().for_each(|&i| put(i));
        }
        for p in &points {
            p.coords.iter().for_each(|x| put(x.to_bits()));
        }
        distances.iter().for_each(|d| put(d.to_bits()));
        std::fs::write(&out, bytes).expect("the dump");
        println!("wrote {out}");
    }
}
