//! Test shapes with known geometry.

use nalgebra::Vector3;
use std::collections::HashMap;

/// The regular icosahedron: its 12 corners (unnormalised, edge 2) and 20 faces, counter-clockwise
/// seen from outside.
pub fn icosahedron() -> ([Vector3<f64>; 12], [[u32; 3]; 20]) {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let corners = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .map(|(x, y, z)| Vector3::new(x, y, z));
    let faces = [
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    (corners, faces)
}

/// An icosahedron subdivided `levels` times, projected onto the sphere, faces wound
/// counter-clockwise seen from outside.
pub fn icosphere(
    levels: u32,
    centre: Vector3<f64>,
    radius: f64,
) -> (Vec<Vector3<f64>>, Vec<[u32; 3]>) {
    let (corners, faces) = icosahedron();
    let mut v: Vec<Vector3<f64>> = corners.iter().map(|c| c.normalize()).collect();
    let mut f: Vec<[u32; 3]> = faces.to_vec();
    for _ in 0..levels {
        let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
        let mut next = Vec::with_capacity(f.len() * 4);
        for tri in &f {
            let mut m = [0u32; 3];
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                let key = (a.min(b), a.max(b));
                m[e] = *mid.entry(key).or_insert_with(|| {
                    v.push(((v[a as usize] + v[b as usize]) / 2.0).normalize());
                    (v.len() - 1) as u32
                });
            }
            next.push([tri[0], m[0], m[2]]);
            next.push([tri[1], m[1], m[0]]);
            next.push([tri[2], m[2], m[1]]);
            next.push(m);
        }
        f = next;
    }
    for tri in &mut f {
        let [a, b, c] = tri.map(|i| v[i as usize]);
        if (b - a).cross(&(c - a)).dot(&(a + b + c)) < 0.0 {
            tri.swap(1, 2);
        }
    }
    (v.iter().map(|p| centre + p * radius).collect(), f)
}
