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

mod passes;
mod queue;
mod replay;
use queue::*;
pub(super) use replay::{owners, replay};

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

/// The simplified mesh: the live faces over the vertices they use, renumbered in their
/// original order (so that the output keeps the input's vertex order).
#[derive(Debug, Clone, PartialEq)]
pub struct Decimated {
    /// The working mesh's index of each output vertex.
    pub kept: Vec<usize>,
    /// Output vertices, in the working (centred) frame.
    pub positions: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
}

/// One logged collapse: `removed` merged into `kept`, whose attributes (normals, colours,
/// texture coordinates, skin) move `t` of the way towards `removed`'s.
/// note: the log is what lets the attributes be blended after the loop, in parallel, instead
/// of inside it for every collapse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Merge {
    pub kept: u32,
    pub removed: u32,
    pub t: f32,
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
    pos: Vec<[f64; 3]>,
    quad: Vec<Quadric>,
    state: Vec<State>,
    /// Per vertex, the collapse count when it last moved or grew, `u32::MAX` once removed: what
    /// tells a stale queue entry, kept apart from `state` so that the check (on every pop, and
    /// on the whole reservoir at every refill) reads 4 bytes a vertex.
    stamp: Vec<u32>,
    /// Every vertex's live faces, in slots.
    pool: Vec<u32>,
    /// `[DEAD; 3]` once removed.
    tris: Vec<[u32; 3]>,
    /// Collapses so far.
    clock: u32,
    live_tris: usize,
    /// Every collapse in order: `b` merged into `a`, placed at parameter `t` from `a` to `b`.
    log: Vec<Merge>,
    scratch: [Vec<u32>; 2],
    /// The sample poses' error, costed at each merge (rigged input, the joined phase).
    pose: Option<super::pose::PoseTerm>,
}

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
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

        let special = special_edges(n, &faces, tris);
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

    /// The result of the collapses, compacted: only the vertices a live face uses.
    pub fn finish(&self) -> Decimated {
        let n = self.vertex_count();
        let mut used = vec![false; n];
        for t in self.live_faces() {
            for &v in t {
                used[v as usize] = true;
            }
        }
        let kept: Vec<usize> = (0..n).filter(|&v| used[v] && self.alive(v)).collect();
        let mut new_index = vec![u32::MAX; n];
        for (i, &v) in kept.iter().enumerate() {
            new_index[v] = i as u32;
        }
        let triangles = self
            .live_faces()
            .map(|t| t.map(|v| new_index[v as usize]))
            .collect();
        let positions = kept.iter().map(|&v| self.position(v)).collect();
        Decimated {
            kept,
            positions,
            triangles,
        }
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

    /// Every vertex's position now, relative to the bounds centre.
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.pos
    }

    /// Triangles still in the mesh.
    pub fn live_triangles(&self) -> usize {
        self.live_tris
    }

    /// The triangles still in the mesh, in their input order.
    pub fn live_faces(&self) -> impl Iterator<Item = &[u32; 3]> + '_ {
        self.tris.iter().filter(|t| t[0] != DEAD)
    }

    /// Every collapse so far, in order: `b` merged into `a` at parameter `t` from `a` to `b`.
    pub fn log(&self) -> &[Merge] {
        &self.log
    }

    /// The sample poses' term the joined phase costed its merges with, if any.
    pub fn pose_term(&self) -> Option<&super::pose::PoseTerm> {
        self.pose.as_ref()
    }

    /// Adds `scale` times each of `extra` to the vertices' quadrics (the rest pose's), before
    /// the loop: the sample poses' own error, so each vertex also fits its posed surfaces.
    pub fn add_quadrics(&mut self, extra: Vec<Quadric>, scale: f64) {
        for (q, e) in self.quad.iter_mut().zip(extra) {
            *q += e.scaled(scale);
        }
    }

    /// After the loop, the surviving vertices moved to fit the input surface (`refine`): the
    /// collapses placed each vertex greedily and never revisited it.
    pub fn refine_positions(
        &mut self,
        input_pos: &[[f64; 3]],
        input_tris: &[[u32; 3]],
        owner: &[u32],
        params: &super::refine::Params,
    ) {
        let live: Vec<[u32; 3]> = self.live_faces().copied().collect();
        super::refine::refine(
            input_pos,
            input_tris,
            owner,
            &mut self.pos,
            &live,
            &self.quad,
            params,
        );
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
        self.log.push(Merge {
            kept: a,
            removed: b,
            t: t as f32,
        });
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
}

/// The boundary and non-manifold edges (a < b, a face of the edge, its face count), in index
/// order: the edges the loop must not collapse freely.
fn special_edges<'a, F>(n: usize, faces: &F, tris: &[[u32; 3]]) -> Vec<(usize, usize, u32, usize)>
where
    F: Fn(usize) -> &'a [u32] + Sync,
{
    (0..n)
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
        })
}

#[cfg(test)]
mod tests;
