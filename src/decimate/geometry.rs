//! What the collapse loop, its pose terms and the refinement share, below all three: vector
//! maths on `[f64; 3]`, a triangle's plane and quality, the compact vertex-to-faces index, and
//! the blend of two vertices' skin weights. note: these lived in `collapse.rs` and `refine.rs`,
//! and the pose terms reached into both while the collapse loop reached into the pose terms: a
//! circle. Now the collapse loop sits on top, the pose terms and the refinement are its parts,
//! and this file is under them all.

/// 2 sqrt(3): a triangle's quality is 1 when it is equilateral.
pub(super) const TWO_SQRT3: f64 = 3.464_101_615_137_754_6;

/// Joints and weights per vertex, as in `SkinWeights`.
pub(super) type Skin = (Vec<[u16; 4]>, Vec<[f32; 4]>);

pub(super) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(super) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(super) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// A triangle's plane as its unit normal, offset (`n.x + d = 0` on it) and area; `None` when it
/// has no area.
pub(super) fn face_plane(p0: [f64; 3], p1: [f64; 3], p2: [f64; 3]) -> Option<([f64; 3], f64, f64)> {
    let n = cross(sub(p1, p0), sub(p2, p0));
    let len = dot(n, n).sqrt();
    (len > 0.0).then(|| {
        let u = [n[0] / len, n[1] / len, n[2] / len];
        (u, -dot(u, p0), 0.5 * len)
    })
}

/// Twice the area vector, its length and the quality of a triangle.
pub(super) fn normal_and_quality(p0: [f64; 3], p1: [f64; 3], p2: [f64; 3]) -> ([f64; 3], f64, f64) {
    let (e0, e1, e2) = (sub(p1, p0), sub(p2, p1), sub(p0, p2));
    let n = cross(e0, sub(p2, p0));
    let len = dot(n, n).sqrt();
    let l2 = dot(e0, e0) + dot(e1, e1) + dot(e2, e2);
    let q = if l2 > 0.0 { TWO_SQRT3 * len / l2 } else { 0.0 };
    (n, len, q)
}

/// `(1 - t) a + t b` merged by joint, strongest four kept (ties to the lower joint), renormalised.
pub(super) fn blend_skin(
    ja: [u16; 4],
    wa: [f32; 4],
    jb: [u16; 4],
    wb: [f32; 4],
    t: f32,
) -> ([u16; 4], [f32; 4]) {
    let mut js = [0u16; 8];
    let mut ws = [0f32; 8];
    let mut n = 0;
    let sources = ja
        .iter()
        .zip(wa.iter().map(|w| w * (1.0 - t)))
        .chain(jb.iter().zip(wb.iter().map(|w| w * t)));
    for (&j, w) in sources {
        if w.is_nan() || w <= 0.0 {
            continue;
        }
        match js[..n].iter().position(|&k| k == j) {
            Some(k) => ws[k] += w,
            None => {
                js[n] = j;
                ws[n] = w;
                n += 1;
            }
        }
    }
    // Insertion sort: weight descending, joint ascending.
    for i in 1..n {
        let mut k = i;
        while k > 0 && (ws[k] > ws[k - 1] || (ws[k] == ws[k - 1] && js[k] < js[k - 1])) {
            js.swap(k, k - 1);
            ws.swap(k, k - 1);
            k -= 1;
        }
    }
    let kept = n.min(4);
    let total: f32 = ws[..kept].iter().sum();
    if total.is_nan() || total <= 0.0 {
        return (ja, wa);
    }
    let mut j = [0u16; 4];
    let mut w = [0f32; 4];
    for k in 0..kept {
        j[k] = js[k];
        w[k] = ws[k] / total;
    }
    (j, w)
}

/// Triangles with every vertex's faces in ascending order (compressed rows): the decimated
/// mesh here, the input in `pose`.
pub(super) struct Compact<'a> {
    pub(super) tris: &'a [[u32; 3]],
    start: Vec<u32>,
    faces: Vec<u32>,
}

impl<'a> Compact<'a> {
    pub(super) fn new(tris: &'a [[u32; 3]], n: usize) -> Self {
        let mut start = vec![0u32; n + 1];
        for t in tris {
            for &v in t {
                start[v as usize + 1] += 1;
            }
        }
        for v in 0..n {
            start[v + 1] += start[v];
        }
        let mut fill = start.clone();
        let mut faces = vec![0u32; start[n] as usize];
        for (f, t) in tris.iter().enumerate() {
            for &v in t {
                faces[fill[v as usize] as usize] = f as u32;
                fill[v as usize] += 1;
            }
        }
        Compact { tris, start, faces }
    }

    pub(super) fn faces(&self, v: u32) -> &[u32] {
        &self.faces[self.start[v as usize] as usize..self.start[v as usize + 1] as usize]
    }
}
