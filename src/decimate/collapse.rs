//! The edge-collapse loop: working mesh with per-vertex face lists, a lazily updated priority
//! queue of edges, and the checks that keep the surface a manifold that does not fold.
//!
//! The loop is bound by memory latency (every collapse lands somewhere else on the mesh), so the
//! data a collapse touches is packed: positions densely (neighbours share cache lines), one small
//! record per vertex with its flags, time stamp and face-list slot, and all face lists in one
//! pool. Attributes are not touched in the loop at all: the collapses are logged and replayed
//! onto them afterwards, one attribute per thread.

use super::geometry::{Skin, blend_skin, cross, dot, face_plane, normal_and_quality, sub};
use super::quadric::Quadric;
use rayon::prelude::*;

/// Cosine of the largest rotation a remaining face may take in one collapse: beyond it the
/// collapse is treated as a fold (about 78 degrees).
const MIN_FACE_COS: f64 = 0.2;
/// Triangle quality `4 sqrt(3) area / sum of squared edge lengths` (1 for equilateral) below
/// which a collapse may not push a face: a needle this thin has no usable normal. Kept low on
/// purpose: a higher bar (0.02) stalls on the needles that marching tetrahedra leave in a mesh,
/// and measured no better.
const MIN_QUALITY: f64 = 1e-3;
/// Quality below which a collapse's cost is scaled up by `QUALITY_PENALTY / quality` (as
/// MeshLab's quality threshold does): the mesh stays closer to isotropic, which keeps long
/// chords off creases. Measured on the benchmark's bodies at 1200-2000 triangles: the largest
/// error fell from up to 16 mm to 8-10 mm at 0.3, the mean rose by 0-5%; 0.2, 0.4 and 0.5 were
/// each worse on one of the four cases.
const QUALITY_PENALTY: f64 = 0.3;
/// Refills of the queue with every live edge, to retry collapses that an earlier neighbourhood
/// rejected.
const MAX_PASSES: usize = 8;
/// A pass of `Work::run_passes` collapses edges up to this times the cost of the one that
/// would reach its goal (as meshoptimizer does) ...
const PASS_ERROR_GOAL: f64 = 1.5;
/// ... and that goal is at most this fraction of the way down the sorted edges: a pass that
/// may take edges as far down as the whole phase needs made the largest error on the
/// MakeHuman body at 1200 triangles three times as large (23 mm against 8).
const PASS_GOAL_SHARE: usize = 8;
/// Each half is decimated in passes down to this fraction of its triangles (or its share of the
/// target), then cheapest first (measured on the benchmark's bodies, docs/decimate.md).
const PASS_STOP_FRACTION: usize = 8;

/// Inputs at least this large are decimated in two halves at once (see `Work::run_split`).
const SPLIT_MIN_TRIANGLES: usize = 20_000;
/// How many times its share of the target each half keeps before the halves are joined and
/// decimated as one: room for one half to need more triangles than its share.
/// As a fraction (numerator, denominator); with `--strict-order`, which the built-in bodies are
/// built with.
const SPLIT_MARGIN: (usize, usize) = (2, 1);
/// The same when the halves go in passes: 1.5 times (measured at 107k -> 20k: 9% less time,
/// mean error 0.0605 -> 0.0609 mm; 1.25 times gave 0.0623 mm, MeshLab's 0.0593 plus 5%). It
/// only matters for targets above a fifteenth of the input; below, `SPLIT_MIN_KEEP` decides.
const SPLIT_MARGIN_PASSES: (usize, usize) = (3, 2);
/// Each half also keeps at least this fraction of its triangles: stopping the halves much
/// coarser leaves fans of slivers on the frozen cut that the joint pass cannot undo (measured:
/// 1.2k triangles of a 107k body then had twice the error).
const SPLIT_MIN_KEEP: usize = 10;
/// Vertices per chunk when edges are gathered in parallel (`Work::edges_into`).
const EDGE_CHUNK: usize = 1024;
/// Marks a removed triangle.
pub(super) const DEAD: u32 = u32::MAX;

const ALIVE: u8 = 1;
/// On a non-manifold edge: never moved, never removed.
const LOCKED: u8 = 2;
/// On a boundary edge; stays set through collapses since no hole may close.
const BOUNDARY: u8 = 4;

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

/// A candidate collapse of edge `a < b`, queued at collapse count `time`: valid while neither
/// endpoint has changed since. Packed as `!(cost bits, a, b, time)` in one integer so that the
/// max-heap pops the cheapest edge first (ties to the lowest indices) with branch-free
/// comparisons on the hot path. Non-negative f32 bits order like the values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Entry(u128);

impl Entry {
    #[cfg(test)]
    fn new(cost: f64, a: u32, b: u32, time: u32) -> Self {
        Self::with_flags(cost, a, b, time, false, None)
    }

    /// The lowest bit of the cost marks an entry whose cost already includes the quality
    /// penalty (see `Work::run`); it moves the cost by one part in 2^23 at most. With a pose
    /// term (`Work::pose`), the next bit marks an entry whose cost includes it (without, the
    /// cost is a lower bound); `None` leaves that bit to the cost, as it was before there was
    /// a pose term, so that unrigged input decimates as it did.
    fn with_flags(
        cost: f64,
        a: u32,
        b: u32,
        time: u32,
        penalised: bool,
        posed: Option<bool>,
    ) -> Self {
        let mut bits = ((cost.max(0.0) as f32).to_bits() & !1) | u32::from(penalised);
        if let Some(posed) = posed {
            bits = (bits & !2) | (u32::from(posed) << 1);
        }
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

    fn penalised(&self) -> bool {
        (!self.0 >> 96) & 1 == 1
    }

    fn posed(&self) -> bool {
        (!self.0 >> 97) & 1 == 1
    }

    fn cost(&self) -> f64 {
        f64::from(f32::from_bits((!self.0 >> 96) as u32))
    }
}

/// A max-heap with four children a node: half the levels of a binary heap, and the four
/// children of a node share one or two cache lines, which is what a pop waits on. Pops the
/// same entries in the same order as `std::collections::BinaryHeap` (entries are totally
/// ordered).
#[derive(Default)]
struct Heap4 {
    v: Vec<Entry>,
}

impl Heap4 {
    fn from_vec(v: Vec<Entry>) -> Self {
        let mut h = Heap4 { v };
        let n = h.v.len();
        if n > 1 {
            for i in (0..=(n - 2) / 4).rev() {
                h.sift_down(i);
            }
        }
        h
    }

    fn into_vec(self) -> Vec<Entry> {
        self.v
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.v.len()
    }

    fn peek(&self) -> Option<&Entry> {
        self.v.first()
    }

    fn push(&mut self, e: Entry) {
        self.v.push(e);
        self.sift_up(self.v.len() - 1);
    }

    fn pop(&mut self) -> Option<Entry> {
        let last = self.v.pop()?;
        if self.v.is_empty() {
            return Some(last);
        }
        let top = self.v[0];
        // Move the hole to the bottom along the larger children, then put `last` there and
        // let it rise (it usually belongs near the bottom).
        let n = self.v.len();
        let mut i = 0;
        while let Some(m) = self.largest_child(i, n) {
            self.v[i] = self.v[m];
            i = m;
        }
        self.v[i] = last;
        self.sift_up(i);
        Some(top)
    }

    fn sift_up(&mut self, mut i: usize) {
        let x = self.v[i];
        while i > 0 {
            let p = (i - 1) / 4;
            if self.v[p] >= x {
                break;
            }
            self.v[i] = self.v[p];
            i = p;
        }
        self.v[i] = x;
    }

    fn sift_down(&mut self, mut i: usize) {
        let n = self.v.len();
        let x = self.v[i];
        while let Some(m) = self.largest_child(i, n) {
            if self.v[m] <= x {
                break;
            }
            self.v[i] = self.v[m];
            i = m;
        }
        self.v[i] = x;
    }

    /// The largest of node `i`'s (up to four) children among the first `n` entries.
    fn largest_child(&self, i: usize, n: usize) -> Option<usize> {
        let c = 4 * i + 1;
        if c >= n {
            return None;
        }
        let mut m = c;
        for k in c + 1..(c + 4).min(n) {
            if self.v[k] > self.v[m] {
                m = k;
            }
        }
        Some(m)
    }
}

/// A priority queue of collapse candidates: a binary heap holding every entry at or above a
/// threshold (the cheapest few tens of thousands) and an unsorted reservoir holding the rest.
/// Pops are exact (the heap's best is the global best), but the heap stays small enough for the
/// cache, which matters because a pop walks the heap from root to leaf.
struct Queue {
    heap: Heap4,
    reservoir: Vec<Entry>,
    /// Entries `>= threshold` (cheaper or as cheap) live in the heap.
    threshold: Entry,
    /// Entries moved into the heap per refill.
    batch: usize,
}

impl Queue {
    /// Entries moved into the heap per refill, at least: small enough that the heap stays in
    /// the nearer caches (measured on the benchmark's bodies, one thread: 8k took 8-16% less
    /// time than 32k, 64k 10% more; 4k no better, 2k worse on the 200k body).
    const BATCH: usize = 8 * 1024;
    /// ... and at least this fraction of the initial entries: every refill sweeps the whole
    /// reservoir, so a fixed batch would make the refills quadratic in the mesh size (8k
    /// entries made the 743k-triangle scan take 1.8 times as long as 32k).
    const BATCH_FRACTION: usize = 16;

    fn new(entries: Vec<Entry>) -> Self {
        Queue {
            heap: Heap4::default(),
            batch: Self::BATCH.max(entries.len() / Self::BATCH_FRACTION),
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
            if self.reservoir.len() <= self.batch {
                front.append(&mut self.reservoir);
                self.threshold = Entry(0);
            } else {
                // Largest entries (cheapest edges) first.
                let k = self.batch;
                self.reservoir
                    .select_nth_unstable_by(k - 1, |x, y| y.cmp(x));
                self.threshold = self.reservoir[k - 1];
                front.extend(self.reservoir.drain(..k));
            }
            self.heap = Heap4::from_vec(front);
        }
    }
}

/// Why a collapse is not made.
#[derive(Clone, Copy)]
enum Refusal {
    /// The edge no longer exists.
    Gone,
    Topology,
    Fold,
}

impl Outcome {
    /// Adds the collapses and rejections of a later stage (its passes count is not summed).
    fn absorb(&mut self, o: &Outcome) {
        self.collapses += o.collapses;
        self.max_error_sq = self.max_error_sq.max(o.max_error_sq);
        self.rejected_flips += o.rejected_flips;
        self.rejected_topology += o.rejected_topology;
        self.stopped_by_error |= o.stopped_by_error;
    }

    /// Counts a refusal; whether it was a rejection (not a vanished edge).
    fn count(&mut self, r: Refusal) -> bool {
        match r {
            Refusal::Gone => return false,
            Refusal::Topology => self.rejected_topology += 1,
            Refusal::Fold => self.rejected_flips += 1,
        }
        true
    }
}

enum Verdict {
    Ok,
    /// The edge no longer exists (a stale entry that the time stamps could not catch).
    Gone,
    Topology,
}

/// A vertex's flags, second time stamp and face list (`pool[start..start + len]`, room for
/// `cap`).
#[derive(Debug, Clone, Copy, Default)]
struct State {
    /// Collapse count when the vertex or a neighbour last changed: while it is older than a
    /// queued entry, the faces around the vertex are as they were when the entry was checked.
    touched: u32,
    start: u32,
    len: u32,
    cap: u32,
    flags: u8,
}

pub(super) struct Work {
    /// Relative to the input's bounds centre, mm.
    pub(super) pos: Vec<[f64; 3]>,
    pub(super) quad: Vec<Quadric>,
    state: Vec<State>,
    /// Per vertex, the collapse count when it last moved or grew, `u32::MAX` once removed: what
    /// tells a stale queue entry, kept apart from `state` so that the check (on every pop, and
    /// on the whole reservoir at every refill) reads 4 bytes a vertex.
    stamp: Vec<u32>,
    /// Every vertex's live faces, in slots.
    pool: Vec<u32>,
    /// `[DEAD; 3]` once removed.
    pub tris: Vec<[u32; 3]>,
    /// Collapses so far.
    clock: u32,
    pub live_tris: usize,
    /// Every collapse in order: `b` merged into `a`, placed at parameter `t` from `a` to `b`.
    pub(super) log: Vec<(u32, u32, f32)>,
    scratch: [Vec<u32>; 2],
    /// The sample poses' error, costed at each merge (rigged input, the joined phase).
    pub(super) pose: Option<super::pose::PoseTerm>,
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Asks for the cache line holding `x` ahead of its use: the collapse loop's time goes to
/// waiting on memory, and the next edge to pop is usually known a collapse in advance.
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: a prefetch is a hint; it never faults, and `x` is a valid reference.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// Two lists sorted largest first, as one, into `out` (cleared first).
fn merge_descending(x: &[Entry], y: &[Entry], out: &mut Vec<Entry>) {
    out.clear();
    out.reserve(x.len() + y.len());
    let (mut i, mut j) = (0, 0);
    while i < x.len() && j < y.len() {
        if x[i] >= y[j] {
            out.push(x[i]);
            i += 1;
        } else {
            out.push(y[j]);
            j += 1;
        }
    }
    out.extend_from_slice(&x[i..]);
    out.extend_from_slice(&y[j..]);
}

/// Sorts a short list and drops repeats (insertion sort: the lists are a one-ring long).
fn sort_dedup(v: &mut Vec<u32>) {
    if v.len() > 32 {
        v.sort_unstable();
    } else {
        for i in 1..v.len() {
            let x = v[i];
            let mut k = i;
            while k > 0 && v[k - 1] > x {
                v[k] = v[k - 1];
                k -= 1;
            }
            v[k] = x;
        }
    }
    v.dedup();
}

/// Every vertex's owner after the logged collapses (of `n` vertices): the survivor of its
/// chain of merges.
pub(super) fn owners(n: usize, log: &[(u32, u32, f32)]) -> Vec<u32> {
    let mut owner: Vec<u32> = (0..n as u32).collect();
    for &(a, b, _) in log.iter().rev() {
        owner[b as usize] = owner[a as usize];
    }
    owner
}

/// Applies the logged collapses to the attributes, in order, one attribute per thread: each
/// surviving vertex ends with the blend its collapses made.
pub(super) fn replay(log: &[(u32, u32, f32)], attrs: &mut Attributes) {
    fn mix<const N: usize>(values: &mut [[f32; N]], log: &[(u32, u32, f32)]) {
        for &(a, b, t) in log {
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
                for &(a, b, t) in log {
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
                for &(a, b, t) in log {
                    let (a, b) = (a as usize, b as usize);
                    (j[a], w[a]) = blend_skin(j[a], w[a], j[b], w[b], t);
                }
            });
        }
    });
}

impl Work {
    /// Face lists for `tris` (removed ones skipped) over vertices with the given quadrics and
    /// flags; a vertex is alive while a triangle uses it.
    fn from_parts(
        pos: Vec<[f64; 3]>,
        quad: Vec<Quadric>,
        flags: &[u8],
        tris: Vec<[u32; 3]>,
    ) -> Work {
        let n = pos.len();
        // Face lists with two slots to spare, so that a first merge usually fits in place.
        let mut state = vec![State::default(); n];
        let mut live_tris = 0;
        for t in tris.iter().filter(|t| t[0] != DEAD) {
            live_tris += 1;
            for &v in t {
                state[v as usize].len += 1;
            }
        }
        let mut next = 0u32;
        for (s, &f) in state.iter_mut().zip(flags) {
            s.start = next;
            s.cap = s.len + 2;
            next += s.cap;
            s.flags = f & !ALIVE;
            if s.len > 0 {
                s.flags |= ALIVE;
            }
            s.len = 0;
        }
        // Merged lists that outgrow their slot move to the end: room reserved for that (only
        // what is used gets touched), so the pool is not copied to fresh memory as it grows.
        let mut pool = Vec::with_capacity(next as usize * 2);
        pool.resize(next as usize, 0u32);
        for (f, t) in tris.iter().enumerate().filter(|(_, t)| t[0] != DEAD) {
            for &v in t {
                let s = &mut state[v as usize];
                pool[(s.start + s.len) as usize] = f as u32;
                s.len += 1;
            }
        }
        let stamp = state
            .iter()
            .map(|s| if s.flags & ALIVE != 0 { 0 } else { u32::MAX })
            .collect();
        Work {
            pos,
            quad,
            state,
            stamp,
            pool,
            tris,
            clock: 0,
            live_tris,
            log: Vec::new(),
            scratch: [Vec::with_capacity(64), Vec::with_capacity(64)],
            pose: None,
        }
    }

    /// Builds face lists, finds boundary and non-manifold edges, and sums the face and boundary
    /// quadrics. `tris` must hold no triangle that repeats a vertex.
    pub fn new(pos: Vec<[f64; 3]>, tris: Vec<[u32; 3]>, boundary_weight: f64) -> (Work, EdgeStats) {
        let n = pos.len();
        let mut work = Work::from_parts(pos, Vec::new(), &vec![0; n], tris);
        let Work {
            pos,
            state,
            pool,
            tris,
            ..
        } = &mut work;
        let (pos, tris) = (&*pos, &*tris);
        let faces = |v: usize| {
            let s = &state[v];
            &pool[s.start as usize..(s.start + s.len) as usize]
        };

        // Face planes in parallel; each vertex then sums its own faces in list order, so the
        // result does not depend on the thread count.
        // Unit normal, offset and area per face; zero area for a degenerate face.
        let face_planes: Vec<[f64; 5]> = tris
            .par_iter()
            .map(|t| {
                let [p0, p1, p2] = t.map(|v| pos[v as usize]);
                face_plane(p0, p1, p2).map_or([0.0; 5], |(u, d, area)| [u[0], u[1], u[2], d, area])
            })
            .collect();
        let mut quad: Vec<Quadric> = (0..n)
            .into_par_iter()
            .map(|v| {
                let mut q = Quadric::default();
                for &f in faces(v) {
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
            .fold(
                || (Vec::new(), Vec::new()),
                |(mut found, mut pairs): (Vec<_>, Vec<(u32, u32)>), a| {
                    // (other vertex, face) for every edge of a, grouped by the other vertex.
                    pairs.clear();
                    for &f in faces(a) {
                        for &b in &tris[f as usize] {
                            if b as usize > a {
                                pairs.push((b, f));
                            }
                        }
                    }
                    pairs.sort_unstable();
                    let mut i = 0;
                    while i < pairs.len() {
                        let b = pairs[i].0;
                        let k = pairs[i..].iter().take_while(|p| p.0 == b).count();
                        if k != 2 {
                            found.push((a, b as usize, pairs[i].1, k));
                        }
                        i += k;
                    }
                    (found, pairs)
                },
            )
            .map(|(found, _)| found)
            .reduce(Vec::new, |mut x, mut y| {
                x.append(&mut y);
                x
            });
        let mut stats = EdgeStats::default();
        for (a, b, f, count) in special {
            if count >= 3 {
                stats.non_manifold_edges += 1;
                state[a].flags |= LOCKED;
                state[b].flags |= LOCKED;
                continue;
            }
            stats.boundary_edges += 1;
            state[a].flags |= BOUNDARY;
            state[b].flags |= BOUNDARY;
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

        work.quad = quad;
        (work, stats)
    }

    pub fn vertex_count(&self) -> usize {
        self.pos.len()
    }

    /// Whether `v` is still part of the mesh.
    pub fn alive(&self, v: usize) -> bool {
        self.state[v].flags & ALIVE != 0
    }

    /// Where `v` is now, relative to the bounds centre.
    pub fn position(&self, v: usize) -> [f64; 3] {
        self.pos[v]
    }

    fn faces(&self, v: u32) -> &[u32] {
        let s = &self.state[v as usize];
        &self.pool[s.start as usize..(s.start + s.len) as usize]
    }

    fn flags(&self, v: u32) -> u8 {
        self.state[v as usize].flags
    }

    /// Cheapest placement for collapsing `a`-`b`: the quadric minimiser when it is well defined
    /// and near the edge, else the best of the endpoints and the midpoint. Returns the error
    /// normalised by the area behind it (mm^2: a mean squared distance, so that a small part
    /// such as a finger costs as much to flatten as a large one), the position and its parameter
    /// along the edge.
    /// With `posed`, the sample poses' merge term (`Work::pose`) is included when there is one;
    /// without, the error is a lower bound of that.
    #[inline]
    fn evaluate(&self, a: u32, b: u32, posed: bool) -> (f64, [f64; 3], f64) {
        let mut q = self.quad[a as usize] + self.quad[b as usize];
        if let (Some(pose), true) = (&self.pose, posed) {
            q += pose.merged(a, b);
        }
        let (pa, pb) = (self.pos[a as usize], self.pos[b as usize]);
        let edge = sub(pb, pa);
        let len2 = dot(edge, edge);
        let mid = lerp(pa, pb, 0.5);
        // The minimiser beats any other point, so when it is usable nothing else is tried.
        let near = q.minimiser().filter(|&x| {
            let off = sub(x, mid);
            dot(off, off) <= len2
        });
        let (error, pos) = match near {
            Some(x) => (q.error(x), x),
            None => {
                let mut best = (q.error(pa), pa);
                for p in [pb, mid] {
                    let e = q.error(p);
                    if e < best.0 {
                        best = (e, p);
                    }
                }
                best
            }
        };
        let t = if len2 > 0.0 {
            (dot(sub(pos, pa), edge) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let normalised = if q.area_mm2 > 0.0 {
            error / q.area_mm2
        } else {
            error
        };
        (normalised, pos, t)
    }

    fn entry(&self, a: u32, b: u32) -> Entry {
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        // The poses' term waits until the entry comes up (`run_from`).
        let posed = self.pose.is_some().then_some(false);
        Entry::with_flags(self.evaluate(a, b, false).0, a, b, self.clock, false, posed)
    }

    /// Every live edge between movable vertices, once.
    fn all_edges(&self) -> Vec<Entry> {
        let mut out = Vec::new();
        self.all_edges_into(&mut Vec::new(), &mut out);
        out
    }

    /// `all_edges` into `out`, through the chunk buffers `parts` (see `edges_into`).
    fn all_edges_into(&self, parts: &mut Vec<Vec<Entry>>, out: &mut Vec<Entry>) {
        self.edges_into(self.pos.len(), |i| i as u32, |a, b| b > a, parts, out);
    }

    /// The edges from each movable vertex of `vertex(0..count)` to the movable neighbours that
    /// `keep` takes, costed now, into `out` (cleared first): in that order of the vertices,
    /// each vertex's in index order. Gathered in chunks of `EDGE_CHUNK` vertices into `parts`
    /// and then copied into `out`; the passes hand both back each time: buffers allocated
    /// afresh on every pass touched fresh memory, and first touches (the kernel zeroing huge
    /// pages) were the largest share of a light decimation's time (docs/decimate.md).
    fn edges_into(
        &self,
        count: usize,
        vertex: impl Fn(usize) -> u32 + Sync,
        keep: impl Fn(u32, u32) -> bool + Sync,
        parts: &mut Vec<Vec<Entry>>,
        out: &mut Vec<Entry>,
    ) {
        let chunks = count.div_ceil(EDGE_CHUNK);
        if parts.len() < chunks {
            parts.resize_with(chunks, Vec::new);
        }
        parts[..chunks]
            .par_iter_mut()
            .enumerate()
            .for_each(|(c, part)| {
                part.clear();
                let mut ring = Vec::with_capacity(32);
                for a in (c * EDGE_CHUNK..count.min((c + 1) * EDGE_CHUNK)).map(&vertex) {
                    if self.flags(a) & (ALIVE | LOCKED) != ALIVE {
                        continue;
                    }
                    ring.clear();
                    for &f in self.faces(a) {
                        ring.extend(
                            self.tris[f as usize]
                                .iter()
                                .filter(|&&b| b != a && keep(a, b)),
                        );
                    }
                    sort_dedup(&mut ring);
                    for &b in &ring {
                        if self.flags(b) & LOCKED == 0 {
                            part.push(self.entry(a, b));
                        }
                    }
                }
            });
        out.clear();
        out.reserve(parts[..chunks].iter().map(Vec::len).sum());
        for p in &parts[..chunks] {
            out.extend_from_slice(p);
        }
    }

    /// Link condition (with the boundary coned off to a virtual vertex) and the tetrahedron test.
    fn check_topology(&mut self, a: u32, b: u32) -> Verdict {
        // The faces on the edge, their third vertices, and a's ring (b left out) in one pass.
        let mut opp = [u32::MAX; 2];
        let mut count = 0;
        let mut ring_a = std::mem::take(&mut self.scratch[0]);
        ring_a.clear();
        for &f in self.faces(a) {
            let t = self.tris[f as usize];
            if t.contains(&b) {
                if count < 2 {
                    opp[count] = t.iter().copied().find(|&v| v != a && v != b).unwrap_or(a);
                }
                count += 1;
            }
            ring_a.extend(t.iter().filter(|&&w| w != a && w != b));
        }
        let both_boundary = self.flags(a) & self.flags(b) & BOUNDARY != 0;
        let early = match count {
            0 => Some(Verdict::Gone),
            2 if opp[0] == opp[1] || both_boundary => Some(Verdict::Topology),
            1 | 2 => None,
            _ => Some(Verdict::Topology),
        };
        if let Some(v) = early {
            self.scratch[0] = ring_a;
            return v;
        }
        // Neighbours of both endpoints must be exactly the opposite vertices: no other vertex
        // of b's ring may be in a's. The rings are a dozen or two entries (repeats and all),
        // so plain scans of a's beat sorting both.
        let opp = &opp[..count];
        let shared_other = self.faces(b).iter().any(|&f| {
            self.tris[f as usize]
                .iter()
                .any(|&w| w != a && w != b && !opp.contains(&w) && ring_a.contains(&w))
        });
        self.scratch[0] = ring_a;
        if shared_other {
            return Verdict::Topology;
        }
        let has_face = |v: u32, x: u32, y: u32| {
            self.faces(v).iter().any(|&f| {
                let t = &self.tris[f as usize];
                t.contains(&x) && t.contains(&y)
            })
        };
        let faces_on = |v: u32, x: u32| {
            self.faces(v)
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

    /// The link condition, then the fold check at `p`: the smallest quality of the faces the
    /// collapse leaves, or why it may not be made now.
    fn admissible(&mut self, a: u32, b: u32, p: [f64; 3]) -> Result<f64, Refusal> {
        match self.check_topology(a, b) {
            Verdict::Ok => self.folds(a, b, p).ok_or(Refusal::Fold),
            Verdict::Gone => Err(Refusal::Gone),
            Verdict::Topology => Err(Refusal::Topology),
        }
    }

    /// Whether moving `a` and `b` to `p` folds a remaining face (turns it by more than about 78
    /// degrees) or makes a needle of it.
    fn folds(&self, a: u32, b: u32, p: [f64; 3]) -> Option<f64> {
        let mut min_q = f64::INFINITY;
        for (v, other) in [(a, b), (b, a)] {
            for &f in self.faces(v) {
                let t = self.tris[f as usize];
                if t.contains(&other) {
                    continue;
                }
                let old = t.map(|w| self.pos[w as usize]);
                let new = t.map(|w| if w == v { p } else { self.pos[w as usize] });
                let n0 = cross(sub(old[1], old[0]), sub(old[2], old[0]));
                let l0_sq = dot(n0, n0);
                let (n1, l1, q1) = normal_and_quality(new[0], new[1], new[2]);
                // `n0.n1 < MIN_FACE_COS |n0| |n1|`, squared where both sides are positive.
                let d = dot(n0, n1);
                if l0_sq > 0.0 && (d < 0.0 || d * d < MIN_FACE_COS * MIN_FACE_COS * l0_sq * l1 * l1)
                {
                    return None;
                }
                if q1 < MIN_QUALITY && q1 < normal_and_quality(old[0], old[1], old[2]).2 {
                    return None;
                }
                min_q = min_q.min(q1);
            }
        }
        Some(min_q)
    }

    /// Merges `b` into `a`, which moves to `p` (parameter `t` from `a` to `b`).
    fn apply(&mut self, a: u32, b: u32, p: [f64; 3], t: f64) {
        let (au, bu) = (a as usize, b as usize);
        let mut merged = std::mem::take(&mut self.scratch[0]);
        merged.clear();
        let (sa, sb) = (self.state[au], self.state[bu]);
        for k in sa.start..sa.start + sa.len {
            let f = self.pool[k as usize];
            let tri = self.tris[f as usize];
            if !tri.contains(&b) {
                merged.push(f);
                continue;
            }
            // A face on the edge: gone, and gone from its third vertex's list.
            self.tris[f as usize] = [DEAD; 3];
            self.live_tris -= 1;
            if let Some(w) = tri.iter().copied().find(|&w| w != a && w != b) {
                let sw = &mut self.state[w as usize];
                let list = &mut self.pool[sw.start as usize..(sw.start + sw.len) as usize];
                if let Some(i) = list.iter().position(|&g| g == f) {
                    let last = list.len() - 1;
                    list.swap(i, last);
                    sw.len -= 1;
                }
            }
        }
        for k in sb.start..sb.start + sb.len {
            let f = self.pool[k as usize];
            let tri = &mut self.tris[f as usize];
            if tri[0] == DEAD {
                continue;
            }
            for w in tri.iter_mut() {
                if *w == b {
                    *w = a;
                }
            }
            merged.push(f);
        }
        // The merged list goes where it fits: a's slot, b's, or a new one at the end.
        let len = merged.len() as u32;
        let (start, cap) = if len <= sa.cap {
            (sa.start, sa.cap)
        } else if len <= sb.cap {
            (sb.start, sb.cap)
        } else {
            let cap = len + len / 2 + 2;
            let start = self.pool.len() as u32;
            self.pool.resize(self.pool.len() + cap as usize, 0);
            (start, cap)
        };
        self.pool[start as usize..(start + len) as usize].copy_from_slice(&merged);
        self.scratch[0] = merged;

        self.clock += 1;
        let boundary = self.state[bu].flags & BOUNDARY;
        let s = &mut self.state[au];
        (s.start, s.len, s.cap) = (start, len, cap);
        self.stamp[au] = self.clock;
        self.stamp[bu] = u32::MAX;
        s.flags |= boundary;
        let s = &mut self.state[bu];
        s.len = 0;
        s.flags &= !ALIVE;
        let qb = self.quad[bu];
        self.quad[au] += qb;
        self.pos[au] = p;
        if let Some(pose) = &mut self.pose {
            pose.merge(a, b, t as f32);
        }
        self.log.push((a, b, t as f32));
    }

    /// Queues every edge around `a`, stamped now.
    fn push_ring(&mut self, a: u32, queue: &mut Queue) {
        let mut ring = std::mem::take(&mut self.scratch[0]);
        ring.clear();
        for &f in self.faces(a) {
            ring.extend(self.tris[f as usize].iter().filter(|&&w| w != a));
        }
        sort_dedup(&mut ring);
        let now = self.clock;
        self.state[a as usize].touched = now;
        for &w in &ring {
            let s = &mut self.state[w as usize];
            s.touched = now;
            if s.flags & LOCKED == 0 {
                queue.push(self.entry(a, w));
            }
        }
        self.scratch[0] = ring;
    }

    /// Starts loading what a collapse of `a`-`b` reads first.
    fn prefetch_edge(&self, a: u32, b: u32) {
        for v in [a as usize, b as usize] {
            if let (Some(s), Some(p), Some(q)) =
                (self.state.get(v), self.pos.get(v), self.quad.get(v))
            {
                prefetch(s);
                prefetch(p);
                prefetch(q);
                if let Some(f) = self.pool.get(s.start as usize) {
                    prefetch(f);
                }
            }
        }
    }

    /// Whether an entry still describes the edge as it is.
    fn current(&self, e: Entry) -> bool {
        self.stamp[e.a() as usize] <= e.time() && self.stamp[e.b() as usize] <= e.time()
    }

    /// `run`, with most of the work done on two halves of the mesh in parallel.
    ///
    /// The vertices are split at the median across the longest side of their bounds. Each half
    /// is decimated on its own (its vertices on triangles that cross the cut frozen) until it
    /// keeps `SPLIT_MARGIN` (in passes `SPLIT_MARGIN_PASSES`) times its share of the target, or
    /// a tenth of its triangles; then the whole mesh, cut included, goes on as one to the
    /// target. The result depends on the input only, not on the number of threads.
    ///
    /// The collapses are replayed onto `attrs` before it returns, those of the halves while the
    /// whole goes on.
    pub fn run_split(
        &mut self,
        target: usize,
        max_error_sq: Option<f64>,
        attrs: &mut Attributes,
        in_passes: bool,
        pose: Option<&super::pose::PoseInput>,
    ) -> Outcome {
        let live = self.live_tris;
        let (num, den) = if in_passes {
            SPLIT_MARGIN_PASSES
        } else {
            SPLIT_MARGIN
        };
        let keep = (target.saturating_mul(num) / den).max(live / SPLIT_MIN_KEEP);
        let whole = |w: &mut Work, attrs: &mut Attributes| {
            let out = w.run(target, max_error_sq);
            replay(&w.log, attrs);
            out
        };
        // The poses' term for what is left to do, after the collapses of `log`. It needs the
        // weights as they left them, so it takes the skin out of `attrs` and returns it with
        // `log` replayed onto it (the other attributes are replayed later).
        let with_pose = |w: &mut Work, attrs: &mut Attributes, log: &[(u32, u32, f32)]| {
            let input = pose?;
            let skin = attrs.skin.take()?;
            let mut now = Attributes {
                skin: Some(skin),
                ..Attributes::default()
            };
            replay(log, &mut now);
            let skin = now.skin?;
            w.pose = Some(super::pose::PoseTerm::build(
                &input.posed,
                input.tris,
                &owners(w.pos.len(), log),
                &skin,
                input.weight,
            ));
            Some(skin)
        };
        let one_phase = |w: &mut Work, attrs: &mut Attributes| {
            if let Some(skin) = with_pose(w, attrs, &[]) {
                attrs.skin = Some(skin);
            }
            whole(w, attrs)
        };
        if live < SPLIT_MIN_TRIANGLES || keep >= live / 2 {
            return one_phase(self, attrs);
        }
        let n = self.pos.len();
        let Some(side) = self.halves() else {
            return one_phase(self, attrs);
        };
        // Per half: its triangles (ids here), and its vertices (ids here) in order.
        let mut faces: [Vec<u32>; 2] = [Vec::new(), Vec::new()];
        let mut frozen = vec![false; n];
        for (f, t) in self.tris.iter().enumerate() {
            if t[0] == DEAD {
                continue;
            }
            let h = side[t[0] as usize];
            if t.iter().all(|&v| side[v as usize] == h) {
                faces[usize::from(h)].push(f as u32);
            } else {
                for &v in t {
                    frozen[v as usize] = true;
                }
            }
        }
        // A vertex is in the half of the triangles that use it (all on its side).
        let mut used = vec![false; n];
        for &f in faces.iter().flatten() {
            for &v in &self.tris[f as usize] {
                used[v as usize] = true;
            }
        }
        let mut local = vec![u32::MAX; n];
        let mut verts: [Vec<u32>; 2] = [Vec::new(), Vec::new()];
        for v in (0..n).filter(|&v| used[v]) {
            let list = &mut verts[usize::from(side[v])];
            local[v] = list.len() as u32;
            list.push(v as u32);
        }
        let part = |h: usize| -> (Work, usize) {
            let vs = &verts[h];
            let flags: Vec<u8> = vs
                .iter()
                .map(|&v| {
                    let f = self.state[v as usize].flags;
                    if frozen[v as usize] { f | LOCKED } else { f }
                })
                .collect();
            let tris = faces[h]
                .iter()
                .map(|&f| self.tris[f as usize].map(|v| local[v as usize]))
                .collect();
            let work = Work::from_parts(
                vs.iter().map(|&v| self.pos[v as usize]).collect(),
                vs.iter().map(|&v| self.quad[v as usize]).collect(),
                &flags,
                tris,
            );
            // Its share of `keep`, by triangle count.
            let share = (keep as u128 * faces[h].len() as u128).div_ceil(live as u128) as usize;
            (work, share)
        };
        let run_part = |h: usize| {
            let (mut w, share) = part(h);
            // Most of the way in passes, the rest cheapest first.
            let (quick, edges) = if in_passes {
                let (o, e) =
                    w.run_passes((w.live_tris / PASS_STOP_FRACTION).max(share), max_error_sq);
                (o, Some(e))
            } else {
                (Outcome::default(), None)
            };
            let mut out = w.run_from(share, max_error_sq, edges);
            out.absorb(&quick);
            (w, out)
        };
        let ((w0, o0), (w1, o1)) = rayon::join(|| run_part(0), || run_part(1));

        // Back into one mesh.
        let mut out = Outcome::default();
        for (h, (w, o)) in [(w0, o0), (w1, o1)].into_iter().enumerate() {
            let vs = &verts[h];
            for (i, &v) in vs.iter().enumerate() {
                let v = v as usize;
                self.pos[v] = w.pos[i];
                self.quad[v] = w.quad[i];
                let keep_flags = w.state[i].flags & (ALIVE | BOUNDARY);
                let s = &mut self.state[v];
                s.flags = (s.flags & !(ALIVE | BOUNDARY)) | keep_flags;
            }
            for (k, &f) in faces[h].iter().enumerate() {
                self.tris[f as usize] = match w.tris[k] {
                    t if t[0] == DEAD => [DEAD; 3],
                    t => t.map(|v| vs[v as usize]),
                };
            }
            self.log.extend(
                w.log
                    .iter()
                    .map(|&(a, b, t)| (vs[a as usize], vs[b as usize], t)),
            );
            out.absorb(&o);
        }
        let flags: Vec<u8> = self.state.iter().map(|s| s.flags).collect();
        let log = std::mem::take(&mut self.log);
        *self = Work::from_parts(
            std::mem::take(&mut self.pos),
            std::mem::take(&mut self.quad),
            &flags,
            std::mem::take(&mut self.tris),
        );
        self.log = log;
        // Whole again: on to the target (at once when a half already stopped on the error).
        let halves_log = std::mem::take(&mut self.log);
        // With a pose term, the skin is already replayed to here, and is out of `attrs` until
        // the other attributes are.
        let skin = with_pose(self, attrs, &halves_log);
        let rest = if out.stopped_by_error {
            replay(&halves_log, attrs);
            Outcome {
                stopped_by_error: true,
                passes: 1,
                ..Outcome::default()
            }
        } else {
            rayon::join(
                || self.run(target, max_error_sq),
                || replay(&halves_log, attrs),
            )
            .0
        };
        if skin.is_some() {
            attrs.skin = skin;
        }
        // The whole's collapses come after the halves' in the log, as they happened.
        replay(&self.log, attrs);
        let mut log = halves_log;
        log.append(&mut self.log);
        self.log = log;
        out.absorb(&rest);
        out.passes = rest.passes;
        out
    }

    /// Which half each vertex is in (`true` above the median of the longest side of the live
    /// vertices' bounds), or `None` when the live vertices span nothing.
    fn halves(&self) -> Option<Vec<bool>> {
        let live: Vec<usize> = (0..self.pos.len()).filter(|&v| self.alive(v)).collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for &v in &live {
            for k in 0..3 {
                lo[k] = lo[k].min(self.pos[v][k]);
                hi[k] = hi[k].max(self.pos[v][k]);
            }
        }
        let axis = (0..3).max_by(|&i, &j| (hi[i] - lo[i]).total_cmp(&(hi[j] - lo[j])))?;
        // Positions are finite (validated), so only an empty or single-point set fails this.
        if hi[axis] <= lo[axis] {
            return None;
        }
        let mut keys: Vec<(f64, usize)> = live.iter().map(|&v| (self.pos[v][axis], v)).collect();
        let mid = keys.len() / 2;
        let order = |x: &(f64, usize), y: &(f64, usize)| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1));
        let (_, median, _) = keys.select_nth_unstable_by(mid, order);
        let median = *median;
        let mut side = vec![false; self.pos.len()];
        for (key, v) in live.iter().map(|&v| ((self.pos[v][axis], v), v)) {
            side[v] = order(&key, &median) != std::cmp::Ordering::Less;
        }
        Some(side)
    }

    /// Collapses in passes while many collapses remain (after meshoptimizer): the live edges
    /// are sorted by cost once a pass, and the cheapest, up to the pass's error goal
    /// (`PASS_ERROR_GOAL` times the cost of the collapse that would reach `stop_at`), are
    /// chosen in that order with each vertex at most once; the chosen are then made in vertex
    /// order, so that the mesh is walked through rather than jumped about, each with the
    /// same checks as in `run`. Between passes only the edges around the vertices that moved
    /// are costed again. Stops when a pass makes less than a quarter of the collapses it
    /// chose (what is left needs the exact order of `run`).
    fn run_passes(&mut self, stop_at: usize, max_error_sq: Option<f64>) -> (Outcome, Vec<Entry>) {
        let mut out = Outcome::default();
        let n = self.pos.len();
        // The pass in which a vertex was last chosen.
        let mut chosen_in = vec![0u32; n];
        self.log.reserve(self.live_tris.saturating_sub(stop_at) / 2);
        // Reused across the passes (see `edges_into`).
        let (mut parts, mut edges, mut fresh, mut spare) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        self.all_edges_into(&mut parts, &mut edges);
        edges.par_sort_unstable_by(|x, y| y.cmp(x));
        let mut chosen: Vec<(u32, u32)> = Vec::new();
        let mut moved: Vec<u32> = Vec::new();
        let mut pass = 0u32;
        while self.live_tris > stop_at && !edges.is_empty() {
            pass += 1;
            let goal = (self.live_tris - stop_at).div_ceil(2);
            let at = goal.min(edges.len() / PASS_GOAL_SHARE).min(edges.len() - 1);
            // Nothing over the maximum error here: `run` stops on it, in its exact order.
            let limit = (edges[at].cost() * PASS_ERROR_GOAL).min(max_error_sq.unwrap_or(f64::MAX));
            let mut room = self.live_tris - stop_at;
            chosen.clear();
            for e in &edges {
                if room == 0 || e.cost() > limit {
                    break;
                }
                let (a, b) = (e.a(), e.b());
                if chosen_in[a as usize] == pass || chosen_in[b as usize] == pass {
                    continue;
                }
                chosen_in[a as usize] = pass;
                chosen_in[b as usize] = pass;
                chosen.push((a, b));
                room = room.saturating_sub(2);
            }
            chosen.sort_unstable();
            moved.clear();
            // A vertex moved in this pass is stamped after this.
            let since = self.clock;
            for (i, &(a, b)) in chosen.iter().enumerate() {
                if self.live_tris <= stop_at {
                    break;
                }
                if let Some(&(na, nb)) = chosen.get(i + 4) {
                    self.prefetch_edge(na, nb);
                }
                let (cost, p, t) = self.evaluate(a, b, true);
                if max_error_sq.is_some_and(|m| cost > m) {
                    continue;
                }
                let min_q = match self.admissible(a, b, p) {
                    Ok(q) => q,
                    Err(r) => {
                        out.count(r);
                        continue;
                    }
                };
                // The quality penalty of `run`, against the pass's goal.
                if min_q < QUALITY_PENALTY
                    && cost * QUALITY_PENALTY / min_q.max(MIN_QUALITY) > limit
                {
                    continue;
                }
                self.apply(a, b, p, t);
                moved.push(a);
                out.collapses += 1;
                out.max_error_sq = out.max_error_sq.max(cost);
            }
            // The edges of vertices that did not move keep their cost; those around the
            // moved ones are costed again (an edge between two moved vertices once). Done
            // before the stop test too: `run` starts from these.
            edges.retain(|&e| self.current(e));
            self.edges_into(
                moved.len(),
                |i| moved[i],
                |a, b| self.stamp[b as usize] <= since || a < b,
                &mut parts,
                &mut fresh,
            );
            fresh.par_sort_unstable_by(|x, y| y.cmp(x));
            merge_descending(&edges, &fresh, &mut spare);
            std::mem::swap(&mut edges, &mut spare);
            if moved.len() * 4 < chosen.len() {
                break;
            }
        }
        (out, edges)
    }

    /// Collapses the cheapest valid edges until `target` triangles remain, the next error
    /// passes `max_error_sq` (normalised, mm^2), or nothing more can go.
    pub fn run(&mut self, target: usize, max_error_sq: Option<f64>) -> Outcome {
        self.run_from(target, max_error_sq, None)
    }

    /// `run`, its queue starting from `edges` when given: every live edge, current, costed
    /// (what `run_passes` leaves), so that they need not all be costed again.
    fn run_from(
        &mut self,
        target: usize,
        max_error_sq: Option<f64>,
        edges: Option<Vec<Entry>>,
    ) -> Outcome {
        let mut out = Outcome {
            passes: 1,
            ..Outcome::default()
        };
        if self.live_tris <= target {
            // Already there (the passes can overshoot a half's share): no queue to build.
            return out;
        }
        self.log.reserve(self.live_tris.saturating_sub(target) / 2);
        let mut queue = Queue::new(edges.unwrap_or_else(|| self.all_edges()));
        let (mut rejected_in_pass, mut collapsed_in_pass) = (0usize, 0usize);
        while self.live_tris > target {
            let Some(e) = queue.pop(|e| self.current(e)) else {
                if rejected_in_pass > 0 && collapsed_in_pass > 0 && out.passes < MAX_PASSES {
                    queue = Queue::new(self.all_edges());
                    out.passes += 1;
                    rejected_in_pass = 0;
                    collapsed_in_pass = 0;
                    continue;
                }
                break;
            };
            if let Some(next) = queue.heap.peek() {
                self.prefetch_edge(next.a(), next.b());
            }
            if !self.current(e) {
                continue;
            }
            let (a, b) = (e.a(), e.b());
            let (cost, p, t) = self.evaluate(a, b, true);
            // Queued at a lower bound (rest pose only): with the poses' term the edge may no
            // longer be the cheapest, and then waits for its turn at its full cost.
            if self.pose.is_some() && !e.posed() {
                let full = Entry::with_flags(cost, a, b, self.clock, false, Some(true));
                if full < queue.threshold || queue.heap.peek().is_some_and(|&next| next > full) {
                    queue.push(full);
                    continue;
                }
            }
            if max_error_sq.is_some_and(|m| cost > m) {
                out.stopped_by_error = true;
                break;
            }
            // A penalised entry passed the checks when it was queued; they only need doing
            // again if something around either end has changed since.
            let recheck = !e.penalised()
                || self.state[a as usize].touched > e.time()
                || self.state[b as usize].touched > e.time();
            if !recheck {
                self.apply(a, b, p, t);
                out.collapses += 1;
                collapsed_in_pass += 1;
                out.max_error_sq = out.max_error_sq.max(cost);
                self.push_ring(a, &mut queue);
                continue;
            }
            let min_q = match self.admissible(a, b, p) {
                Ok(q) => q,
                Err(r) => {
                    if out.count(r) {
                        rejected_in_pass += 1;
                    }
                    continue;
                }
            };
            // Quality penalty, applied lazily (it only ever raises a cost): a collapse that
            // leaves a face of quality below the threshold costs more in proportion, and goes
            // back into the queue to wait for its turn.
            if !e.penalised() && min_q < QUALITY_PENALTY {
                let penalised = cost * QUALITY_PENALTY / min_q.max(MIN_QUALITY);
                // Stamped now: still valid (neither end changed since it was queued), and
                // its checks hold while neither neighbourhood changes (see `recheck`).
                let posed = self.pose.is_some().then_some(true);
                queue.push(Entry::with_flags(penalised, a, b, self.clock, true, posed));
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
        let mut h = Heap4::from_vec(vec![e(1.0, 0, 1), e(0.5, 3, 4), e(0.5, 2, 9), e(0.5, 2, 7)]);
        let order: Vec<(u32, u32)> =
            std::iter::from_fn(|| h.pop().map(|x| (x.a(), x.b()))).collect();
        assert_eq!(order, [(2, 7), (2, 9), (3, 4), (0, 1)]);
    }

    #[test]
    fn merge_keeps_the_descending_order() {
        let e = |c: f64, a: u32| Entry::new(c, a, a + 1, 0);
        let x = vec![e(0.1, 1), e(0.5, 2), e(2.0, 3)];
        let y = vec![e(0.2, 4), e(0.5, 1), e(9.0, 5)];
        let mut both = [x.clone(), y.clone()].concat();
        both.sort_unstable_by(|p, q| q.cmp(p));
        // Into a buffer that already holds something: it is cleared.
        let mut out = vec![e(5.0, 9)];
        merge_descending(&x, &y, &mut out);
        assert_eq!(out, both);
        merge_descending(&[], &y, &mut out);
        assert_eq!(out, y);
        assert!((both[0].cost() - 0.1).abs() < 1e-7, "{}", both[0].cost());
    }

    #[test]
    fn heap4_pops_like_the_binary_heap() {
        use std::collections::BinaryHeap;
        // A fixed pseudo-random stream of pushes and pops, repeats included.
        let mut x = 12345u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let start: Vec<Entry> = (0..1000)
            .map(|_| {
                let r = next();
                Entry::new(
                    (r % 97) as f64,
                    (r >> 8) as u32 % 50,
                    (r >> 20) as u32 % 50,
                    0,
                )
            })
            .collect();
        let mut ours = Heap4::from_vec(start.clone());
        let mut std_heap = BinaryHeap::from(start);
        for step in 0..5000 {
            let r = next();
            if r % 3 == 0 {
                assert_eq!(ours.pop(), std_heap.pop(), "pop {step}");
            } else {
                let e = Entry::new(
                    (r % 89) as f64,
                    (r >> 9) as u32 % 60,
                    (r >> 21) as u32 % 60,
                    1,
                );
                ours.push(e);
                std_heap.push(e);
            }
            assert_eq!(ours.peek(), std_heap.peek());
            assert_eq!(ours.len(), std_heap.len());
        }
        while let Some(e) = std_heap.pop() {
            assert_eq!(ours.pop(), Some(e));
        }
        assert_eq!(ours.pop(), None);
    }

    #[test]
    fn replay_blends_in_collapse_order() {
        let mut attrs = Attributes {
            colors: Some(vec![[0.0; 3], [1.0; 3], [0.5; 3]]),
            uvs: Some(vec![[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
            ..Attributes::default()
        };
        // 1 into 0 halfway, then 2 into 0 a quarter of the way.
        replay(&[(0, 1, 0.5), (0, 2, 0.25)], &mut attrs);
        let c = attrs.colors.unwrap()[0];
        assert!((c[0] - 0.5).abs() < 1e-6, "{c:?}");
        let uv = attrs.uvs.unwrap()[0];
        assert!(
            (uv[0] - 0.375).abs() < 1e-6 && (uv[1] - 0.625).abs() < 1e-6,
            "{uv:?}"
        );
    }
}
