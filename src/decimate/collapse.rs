//! The edge-collapse loop: working mesh with per-vertex face lists, a lazily updated priority
//! queue of edges, and the checks that keep the surface a manifold that does not fold.

use super::quadric::Quadric;
use rayon::prelude::*;
use std::collections::BinaryHeap;

/// Cosine of the largest rotation a remaining face may take in one collapse: beyond it the
/// collapse is treated as a fold (about 78 degrees).
const MIN_FACE_COS: f64 = 0.2;
/// Triangle quality `4 sqrt(3) area / sum of squared edge lengths` (1 for equilateral) below
/// which a collapse may not make a face worse: it would be a sliver.
const MIN_QUALITY: f64 = 0.02;
/// Refills of the queue with every live edge, to retry collapses that an earlier neighbourhood
/// rejected.
const MAX_PASSES: usize = 8;
const TWO_SQRT3: f64 = 3.464_101_615_137_754_6;

/// Joints and weights per vertex, as in `SkinWeights`.
pub(super) type Skin = (Vec<[u16; 4]>, Vec<[f32; 4]>);

/// Per-vertex attributes that ride along with the collapses.
#[derive(Debug, Default)]
pub(super) struct Attributes {
    pub normals: Option<Vec<[f32; 3]>>,
    pub colors: Option<Vec<[f32; 3]>>,
    pub uvs: Option<Vec<[f32; 2]>>,
    pub skin: Option<Skin>,
}

/// What the input's edges looked like.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct EdgeStats {
    pub boundary_edges: usize,
    pub non_manifold_edges: usize,
}

#[derive(Debug, Default)]
pub(super) struct Outcome {
    pub collapses: usize,
    /// Largest normalised quadric error (mm^2) of an accepted collapse.
    pub max_error_sq: f64,
    pub rejected_flips: usize,
    pub rejected_topology: usize,
    pub stopped_by_error: bool,
    pub passes: usize,
}

/// A candidate collapse of edge `a < b` into `a`, queued at collapse count `time`: valid while
/// neither endpoint has changed since. Packed as `!(cost bits, a, b, time)` in one integer so that
/// the max-heap pops the cheapest edge first (ties to the lowest indices) with branch-free
/// comparisons on the hot path. Non-negative f32 bits order like the values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Entry(u128);

impl Entry {
    fn new(cost: f64, a: u32, b: u32, time: u32) -> Self {
        let bits = (cost.max(0.0) as f32).to_bits();
        let key = (u128::from(bits) << 96)
            | (u128::from(a) << 64)
            | (u128::from(b) << 32)
            | u128::from(time);
        Entry(!key)
    }

    fn a(&self) -> u32 {
        (!self.0 >> 64) as u32
    }

    fn b(&self) -> u32 {
        (!self.0 >> 32) as u32
    }

    fn time(&self) -> u32 {
        !self.0 as u32
    }
}

/// A priority queue of collapse candidates: a binary heap holding every entry at or above a
/// threshold (the cheapest few tens of thousands) and an unsorted reservoir holding the rest.
/// Pops are exact (the heap's best is the global best), but the heap stays small enough for the
/// cache, which matters because a pop walks the heap from root to leaf.
struct Queue {
    heap: BinaryHeap<Entry>,
    reservoir: Vec<Entry>,
    /// Entries `>= threshold` (cheaper or as cheap) live in the heap.
    threshold: Entry,
}

impl Queue {
    /// Entries moved into the heap per refill.
    const BATCH: usize = 32 * 1024;

    fn new(entries: Vec<Entry>) -> Self {
        Queue {
            heap: BinaryHeap::new(),
            reservoir: entries,
            threshold: Entry(u128::MAX),
        }
    }

    fn push(&mut self, e: Entry) {
        if e >= self.threshold {
            self.heap.push(e);
        } else {
            self.reservoir.push(e);
        }
    }

    /// The best entry; `current` tells stale entries, which a refill drops from the reservoir.
    fn pop(&mut self, current: impl Fn(Entry) -> bool) -> Option<Entry> {
        loop {
            if let Some(e) = self.heap.pop() {
                return Some(e);
            }
            self.reservoir.retain(|&e| current(e));
            if self.reservoir.is_empty() {
                return None;
            }
            let mut front = std::mem::take(&mut self.heap).into_vec();
            if self.reservoir.len() <= Self::BATCH {
                front.append(&mut self.reservoir);
                self.threshold = Entry(0);
            } else {
                // Largest entries (cheapest edges) first.
                let k = Self::BATCH;
                self.reservoir
                    .select_nth_unstable_by(k - 1, |x, y| y.cmp(x));
                self.threshold = self.reservoir[k - 1];
                front.extend(self.reservoir.drain(..k));
            }
            self.heap = BinaryHeap::from(front);
        }
    }
}

enum Verdict {
    Ok,
    /// The edge no longer exists (a stale entry that the time stamps could not catch).
    Gone,
    Topology,
}

pub(super) struct Work {
    /// Positions relative to the input's bounds centre, mm.
    pub pos: Vec<[f64; 3]>,
    quad: Vec<Quadric>,
    pub tris: Vec<[u32; 3]>,
    pub tri_alive: Vec<bool>,
    /// Live faces around each vertex.
    adj: Vec<Vec<u32>>,
    pub alive: Vec<bool>,
    /// On a non-manifold edge: never moved, never removed.
    locked: Vec<bool>,
    /// On a boundary edge; stays true through collapses since no hole may close.
    boundary: Vec<bool>,
    /// Collapse count when each vertex last moved or grew.
    modified_at: Vec<u32>,
    /// Collapses so far.
    clock: u32,
    mark: Vec<u32>,
    stamp: u32,
    pub attrs: Attributes,
    pub live_tris: usize,
    ring: Vec<u32>,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Twice the area vector and the quality of a triangle.
fn normal_and_quality(p0: [f64; 3], p1: [f64; 3], p2: [f64; 3]) -> ([f64; 3], f64, f64) {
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

impl Work {
    /// Builds face lists, finds boundary and non-manifold edges, and sums the face and boundary
    /// quadrics. `tris` must hold no triangle that repeats a vertex.
    pub fn new(
        pos: Vec<[f64; 3]>,
        tris: Vec<[u32; 3]>,
        attrs: Attributes,
        boundary_weight: f64,
    ) -> (Work, EdgeStats) {
        let n = pos.len();
        let mut degree = vec![0u32; n];
        for t in &tris {
            for &v in t {
                degree[v as usize] += 1;
            }
        }
        let mut adj: Vec<Vec<u32>> = degree
            .iter()
            .map(|&d| Vec::with_capacity(d as usize + 4))
            .collect();
        for (f, t) in tris.iter().enumerate() {
            for &v in t {
                adj[v as usize].push(f as u32);
            }
        }
        let alive: Vec<bool> = degree.iter().map(|&d| d > 0).collect();

        // Face planes in parallel; each vertex then sums its own faces in list order, so the
        // result does not depend on the thread count.
        // Unit normal, offset and area per face; zero area for a degenerate face.
        let face_planes: Vec<[f64; 5]> = tris
            .par_iter()
            .map(|t| {
                let [p0, p1, p2] = t.map(|v| pos[v as usize]);
                let (nrm, len, _) = normal_and_quality(p0, p1, p2);
                if len > 0.0 {
                    let u = [nrm[0] / len, nrm[1] / len, nrm[2] / len];
                    [u[0], u[1], u[2], -dot(u, p0), 0.5 * len]
                } else {
                    [0.0; 5]
                }
            })
            .collect();
        let mut quad: Vec<Quadric> = adj
            .par_iter()
            .map(|faces| {
                let mut q = Quadric::default();
                for &f in faces {
                    let [x, y, z, d, area] = face_planes[f as usize];
                    if area > 0.0 {
                        q += Quadric::plane([x, y, z], d, area, area);
                    }
                }
                q
            })
            .collect();

        // Boundary and non-manifold edges (a < b, a face, its face count), in index order.
        let special: Vec<(usize, usize, u32, usize)> = (0..n)
            .into_par_iter()
            .flat_map_iter(|a| {
                let faces = &adj[a];
                let mut found = Vec::new();
                for (i, &f) in faces.iter().enumerate() {
                    for &b in &tris[f as usize] {
                        if (b as usize) <= a {
                            continue;
                        }
                        let has_b = |g: &u32| tris[*g as usize].contains(&b);
                        if faces[..i].iter().any(has_b) {
                            continue;
                        }
                        let count = faces[i..].iter().filter(|g| has_b(g)).count();
                        if count != 2 {
                            found.push((a, b as usize, f, count));
                        }
                    }
                }
                found
            })
            .collect();
        let mut stats = EdgeStats::default();
        let mut locked = vec![false; n];
        let mut boundary = vec![false; n];
        for (a, b, f, count) in special {
            if count >= 3 {
                stats.non_manifold_edges += 1;
                locked[a] = true;
                locked[b] = true;
                continue;
            }
            stats.boundary_edges += 1;
            boundary[a] = true;
            boundary[b] = true;
            // A plane through the edge, perpendicular to its face.
            let [x, y, z, _, area] = face_planes[f as usize];
            if area > 0.0 {
                let nf = [x, y, z];
                let (pa, pb) = (pos[a], pos[b]);
                let e = sub(pb, pa);
                let m = cross(e, nf);
                let len = dot(m, m).sqrt();
                if len > 0.0 {
                    let m = [m[0] / len, m[1] / len, m[2] / len];
                    let w = boundary_weight * dot(e, e);
                    let q = Quadric::plane(m, -dot(m, pa), w, 0.0);
                    quad[a] += q;
                    quad[b] += q;
                }
            }
        }

        let live_tris = tris.len();
        let work = Work {
            pos,
            quad,
            tri_alive: vec![true; tris.len()],
            tris,
            adj,
            alive,
            locked,
            boundary,
            modified_at: vec![0; n],
            clock: 0,
            mark: vec![0; n],
            stamp: 0,
            attrs,
            live_tris,
            ring: Vec::with_capacity(32),
        };
        (work, stats)
    }

    fn next_stamp(&mut self) -> u32 {
        if self.stamp == u32::MAX {
            self.mark.fill(0);
            self.stamp = 0;
        }
        self.stamp += 1;
        self.stamp
    }

    /// Cheapest placement for collapsing `a`-`b`: the quadric minimiser when it is well defined
    /// and near the edge, else the best of the endpoints and the midpoint. Returns the normalised
    /// error (mm^2), the position and its parameter along the edge.
    fn evaluate(&self, a: u32, b: u32) -> (f64, [f64; 3], f64) {
        let q = self.quad[a as usize] + self.quad[b as usize];
        let (pa, pb) = (self.pos[a as usize], self.pos[b as usize]);
        let edge = sub(pb, pa);
        let len2 = dot(edge, edge);
        let mid = lerp(pa, pb, 0.5);
        // The minimiser beats any other point, so when it is usable nothing else is tried.
        let near = q.minimiser().filter(|&x| {
            let off = sub(x, mid);
            dot(off, off) <= len2
        });
        let best = match near {
            Some(x) => (q.normalised_error(x), x),
            None => {
                let mut best = (q.normalised_error(pa), pa);
                for p in [pb, mid] {
                    let e = q.normalised_error(p);
                    if e < best.0 {
                        best = (e, p);
                    }
                }
                best
            }
        };
        let t = if len2 > 0.0 {
            (dot(sub(best.1, pa), edge) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (best.0, best.1, t)
    }

    fn entry(&self, a: u32, b: u32) -> Entry {
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        Entry::new(self.evaluate(a, b).0, a, b, self.clock)
    }

    /// Every live edge between movable vertices, once, in index order.
    fn all_edges(&self) -> Vec<Entry> {
        (0..self.pos.len() as u32)
            .into_par_iter()
            .flat_map_iter(|a| {
                let mut out = Vec::new();
                if !self.alive[a as usize] || self.locked[a as usize] {
                    return out;
                }
                let faces = &self.adj[a as usize];
                for (i, &f) in faces.iter().enumerate() {
                    for &b in &self.tris[f as usize] {
                        if b <= a || self.locked[b as usize] {
                            continue;
                        }
                        if faces[..i]
                            .iter()
                            .any(|g| self.tris[*g as usize].contains(&b))
                        {
                            continue;
                        }
                        out.push(self.entry(a, b));
                    }
                }
                out
            })
            .collect()
    }

    /// Link condition (with the boundary coned off to a virtual vertex) and the tetrahedron test.
    fn check_topology(&mut self, a: u32, b: u32) -> Verdict {
        let (au, bu) = (a as usize, b as usize);
        let mut opp = [u32::MAX; 2];
        let mut count = 0;
        for &f in &self.adj[au] {
            let t = self.tris[f as usize];
            if t.contains(&b) {
                if count < 2 {
                    opp[count] = t.iter().copied().find(|&v| v != a && v != b).unwrap_or(a);
                }
                count += 1;
            }
        }
        match count {
            0 => return Verdict::Gone,
            1 | 2 => {}
            _ => return Verdict::Topology,
        }
        if count == 2 && (opp[0] == opp[1] || (self.boundary[au] && self.boundary[bu])) {
            return Verdict::Topology;
        }
        // Neighbours of both endpoints must be exactly the opposite vertices.
        let s1 = self.next_stamp();
        for &f in &self.adj[au] {
            for &w in &self.tris[f as usize] {
                self.mark[w as usize] = s1;
            }
        }
        let s2 = self.next_stamp();
        let mut shared = 0;
        for &f in &self.adj[bu] {
            for &w in &self.tris[f as usize] {
                if w != a && w != b && self.mark[w as usize] == s1 {
                    self.mark[w as usize] = s2;
                    shared += 1;
                }
            }
        }
        if shared != count {
            return Verdict::Topology;
        }
        let has_face = |v: u32, x: u32, y: u32| {
            self.adj[v as usize].iter().any(|&f| {
                let t = &self.tris[f as usize];
                t.contains(&x) && t.contains(&y)
            })
        };
        let faces_on = |v: u32, x: u32| {
            self.adj[v as usize]
                .iter()
                .filter(|&&f| self.tris[f as usize].contains(&x))
                .count()
        };
        if count == 2 {
            // Faces a-x-y and b-x-y would become the same face.
            if has_face(a, opp[0], opp[1]) && has_face(b, opp[0], opp[1]) {
                return Verdict::Topology;
            }
        } else if faces_on(a, opp[0]) == 1 && faces_on(b, opp[0]) == 1 {
            // A lone triangle: all three edges on the boundary.
            return Verdict::Topology;
        }
        Verdict::Ok
    }

    /// Whether moving `a` and `b` to `p` folds, degenerates or slivers a remaining face.
    fn folds(&self, a: u32, b: u32, p: [f64; 3]) -> bool {
        for (v, other) in [(a, b), (b, a)] {
            for &f in &self.adj[v as usize] {
                let t = self.tris[f as usize];
                if t.contains(&other) {
                    continue;
                }
                let old = t.map(|w| self.pos[w as usize]);
                let new = t.map(|w| if w == v { p } else { self.pos[w as usize] });
                let (n0, l0, q0) = normal_and_quality(old[0], old[1], old[2]);
                let (n1, l1, q1) = normal_and_quality(new[0], new[1], new[2]);
                if l0 > 0.0 && dot(n0, n1) < MIN_FACE_COS * l0 * l1 {
                    return true;
                }
                if q1 < MIN_QUALITY && q1 < q0 {
                    return true;
                }
            }
        }
        false
    }

    /// Merges `b` into `a`, which moves to `p` (parameter `t` from `a` to `b`).
    fn apply(&mut self, a: u32, b: u32, p: [f64; 3], t: f64) {
        let (au, bu) = (a as usize, b as usize);
        let faces = std::mem::take(&mut self.adj[bu]);
        for &f in &faces {
            let fu = f as usize;
            let tri = &mut self.tris[fu];
            if tri.contains(&a) {
                self.tri_alive[fu] = false;
                self.live_tris -= 1;
                if let Some(w) = tri.iter().copied().find(|&w| w != a && w != b) {
                    let list = &mut self.adj[w as usize];
                    if let Some(k) = list.iter().position(|&g| g == f) {
                        list.remove(k);
                    }
                }
            } else {
                for w in tri.iter_mut() {
                    if *w == b {
                        *w = a;
                    }
                }
                self.adj[au].push(f);
            }
        }
        let tri_alive = &self.tri_alive;
        self.adj[au].retain(|&f| tri_alive[f as usize]);

        self.pos[au] = p;
        let qb = self.quad[bu];
        self.quad[au] += qb;
        self.boundary[au] |= self.boundary[bu];
        self.alive[bu] = false;
        self.clock += 1;
        self.modified_at[au] = self.clock;
        self.blend_attributes(au, bu, t as f32);
    }

    fn blend_attributes(&mut self, a: usize, b: usize, t: f32) {
        let mix = |x: f32, y: f32| x + (y - x) * t;
        if let Some(n) = &mut self.attrs.normals {
            let (na, nb) = (n[a], n[b]);
            let m = [mix(na[0], nb[0]), mix(na[1], nb[1]), mix(na[2], nb[2])];
            let len = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            // Opposite normals cancel: keep the surviving vertex's.
            if len > 1e-6 {
                n[a] = [m[0] / len, m[1] / len, m[2] / len];
            }
        }
        if let Some(c) = &mut self.attrs.colors {
            let (ca, cb) = (c[a], c[b]);
            c[a] = [mix(ca[0], cb[0]), mix(ca[1], cb[1]), mix(ca[2], cb[2])];
        }
        if let Some(uv) = &mut self.attrs.uvs {
            let (ua, ub) = (uv[a], uv[b]);
            uv[a] = [mix(ua[0], ub[0]), mix(ua[1], ub[1])];
        }
        if let Some((j, w)) = &mut self.attrs.skin {
            let (nj, nw) = blend_skin(j[a], w[a], j[b], w[b], t);
            j[a] = nj;
            w[a] = nw;
        }
    }

    /// Queues every edge around `a`, stamped now.
    fn push_ring(&mut self, a: u32, queue: &mut Queue) {
        let s = self.next_stamp();
        let mut ring = std::mem::take(&mut self.ring);
        ring.clear();
        self.mark[a as usize] = s;
        for &f in &self.adj[a as usize] {
            for &w in &self.tris[f as usize] {
                if self.mark[w as usize] != s {
                    self.mark[w as usize] = s;
                    ring.push(w);
                }
            }
        }
        for &w in &ring {
            if !self.locked[w as usize] {
                queue.push(self.entry(a, w));
            }
        }
        self.ring = ring;
    }

    /// Collapses the cheapest valid edges until `target` triangles remain, the next error
    /// passes `max_error_sq` (normalised, mm^2), or nothing more can go.
    pub fn run(&mut self, target: usize, max_error_sq: Option<f64>) -> Outcome {
        let mut out = Outcome {
            passes: 1,
            ..Outcome::default()
        };
        let mut queue = Queue::new(self.all_edges());
        let (mut rejected_in_pass, mut collapsed_in_pass) = (0usize, 0usize);
        while self.live_tris > target {
            let (alive, modified_at) = (&self.alive, &self.modified_at);
            let popped = queue.pop(|e| {
                let (a, b) = (e.a() as usize, e.b() as usize);
                alive[a] && alive[b] && modified_at[a] <= e.time() && modified_at[b] <= e.time()
            });
            let Some(e) = popped else {
                if rejected_in_pass > 0 && collapsed_in_pass > 0 && out.passes < MAX_PASSES {
                    queue = Queue::new(self.all_edges());
                    out.passes += 1;
                    rejected_in_pass = 0;
                    collapsed_in_pass = 0;
                    continue;
                }
                break;
            };
            let (a, b) = (e.a(), e.b());
            if !self.alive[a as usize]
                || !self.alive[b as usize]
                || self.modified_at[a as usize] > e.time()
                || self.modified_at[b as usize] > e.time()
            {
                continue;
            }
            let (cost, p, t) = self.evaluate(a, b);
            if max_error_sq.is_some_and(|m| cost > m) {
                out.stopped_by_error = true;
                break;
            }
            match self.check_topology(a, b) {
                Verdict::Ok => {}
                Verdict::Gone => continue,
                Verdict::Topology => {
                    out.rejected_topology += 1;
                    rejected_in_pass += 1;
                    continue;
                }
            }
            if self.folds(a, b, p) {
                out.rejected_flips += 1;
                rejected_in_pass += 1;
                continue;
            }
            self.apply(a, b, p, t);
            out.collapses += 1;
            collapsed_in_pass += 1;
            out.max_error_sq = out.max_error_sq.max(cost);
            self.push_ring(a, &mut queue);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blend_skin_merges_by_joint_and_keeps_four() {
        let (j, w) = blend_skin(
            [0, 1, 2, 3],
            [0.4, 0.3, 0.2, 0.1],
            [1, 4, 5, 0],
            [0.7, 0.1, 0.1, 0.1],
            0.5,
        );
        // Joint 1: 0.15 + 0.35 = 0.5, joint 0: 0.2 + 0.05 = 0.25, joint 2: 0.1, then 3/4/5 at
        // 0.05 each: joint 3 wins the tie.
        assert_eq!(j, [1, 0, 2, 3]);
        let total = 0.5 + 0.25 + 0.1 + 0.05;
        assert!((w[0] - 0.5 / total).abs() < 1e-6, "{w:?}");
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn heap_pops_cheapest_then_lowest_index() {
        let e = |cost, a, b| Entry::new(cost, a, b, 0);
        let mut h = BinaryHeap::from(vec![e(1.0, 0, 1), e(0.5, 3, 4), e(0.5, 2, 9), e(0.5, 2, 7)]);
        let order: Vec<(u32, u32)> =
            std::iter::from_fn(|| h.pop().map(|x| (x.a(), x.b()))).collect();
        assert_eq!(order, [(2, 7), (2, 9), (3, 4), (0, 1)]);
    }
}
