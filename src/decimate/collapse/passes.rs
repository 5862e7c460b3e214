//! The collapse loop's driver: the passes over the queue to the target or the error bound,
//! and the split of a large mesh into two halves decimated in parallel before the whole goes on.

use super::*;
use crate::decimate::pose::{PoseInput, PoseTerm};

/// A mesh cut in two: per half its triangles and its vertices (ids in the whole, in order),
/// each whole vertex's id in its half, and the vertices on triangles across the cut.
struct Split {
    faces: [Vec<u32>; 2],
    verts: [Vec<u32>; 2],
    frozen: Vec<bool>,
    local: Vec<u32>,
}

impl Work {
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
        pose: Option<&PoseInput>,
    ) -> Outcome {
        let live = self.live_tris;
        let (num, den) = if in_passes {
            SPLIT_MARGIN_PASSES
        } else {
            SPLIT_MARGIN
        };
        let keep = (target.saturating_mul(num) / den).max(live / SPLIT_MIN_KEEP);
        if live < SPLIT_MIN_TRIANGLES || keep >= live / 2 {
            return self.run_whole(target, max_error_sq, attrs, pose);
        }
        let Some(side) = self.halves() else {
            return self.run_whole(target, max_error_sq, attrs, pose);
        };
        let split = self.split_at(&side);
        let run_part = |h: usize| {
            let (mut w, share) = self.half_work(&split, h, keep, live);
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
        let (first, second) = rayon::join(|| run_part(0), || run_part(1));
        let mut out = self.join_halves(&split, [first, second]);
        // Whole again: on to the target (at once when a half already stopped on the error).
        let halves_log = std::mem::take(&mut self.log);
        // With a pose term, the skin is already replayed to here, and is out of `attrs` until
        // the other attributes are.
        let skin = self.take_pose_term(attrs, &halves_log, pose);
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

    /// The whole mesh to the target in one phase (with the poses' term from the start), the
    /// collapses replayed onto `attrs`.
    fn run_whole(
        &mut self,
        target: usize,
        max_error_sq: Option<f64>,
        attrs: &mut Attributes,
        pose: Option<&PoseInput>,
    ) -> Outcome {
        if let Some(skin) = self.take_pose_term(attrs, &[], pose) {
            attrs.skin = Some(skin);
        }
        let out = self.run(target, max_error_sq);
        replay(&self.log, attrs);
        out
    }

    /// Sets the poses' term for what is left to do, after the collapses of `log`. It needs the
    /// weights as they left them, so it takes the skin out of `attrs` and returns it with `log`
    /// replayed onto it (the other attributes are replayed later). `None`, and `attrs` as it
    /// was, without poses or without a skin.
    fn take_pose_term(
        &mut self,
        attrs: &mut Attributes,
        log: &[Merge],
        pose: Option<&PoseInput>,
    ) -> Option<Skin> {
        let input = pose?;
        let skin = attrs.skin.take()?;
        let mut now = Attributes {
            skin: Some(skin),
            ..Attributes::default()
        };
        replay(log, &mut now);
        let skin = now.skin?;
        self.pose = Some(PoseTerm::build(
            &input.posed,
            input.tris,
            &owners(self.pos.len(), log),
            &skin,
            input.weight,
        ));
        Some(skin)
    }

    /// The two halves of `side`: each one's triangles and vertices, and the vertices on
    /// triangles that cross the cut, which neither half may move.
    fn split_at(&self, side: &[bool]) -> Split {
        let n = self.pos.len();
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
        Split {
            faces,
            verts,
            frozen,
            local,
        }
    }

    /// Half `h` as a mesh of its own (the cut's vertices locked), and its share of `keep` by
    /// triangle count (of `live`).
    fn half_work(&self, split: &Split, h: usize, keep: usize, live: usize) -> (Work, usize) {
        let vs = &split.verts[h];
        let flags: Vec<u8> = vs
            .iter()
            .map(|&v| {
                let f = self.state[v as usize].flags;
                if split.frozen[v as usize] {
                    f | LOCKED
                } else {
                    f
                }
            })
            .collect();
        let tris = split.faces[h]
            .iter()
            .map(|&f| self.tris[f as usize].map(|v| split.local[v as usize]))
            .collect();
        let work = Work::from_parts(
            vs.iter().map(|&v| self.pos[v as usize]).collect(),
            vs.iter().map(|&v| self.quad[v as usize]).collect(),
            &flags,
            tris,
        );
        let share = (keep as u128 * split.faces[h].len() as u128).div_ceil(live as u128) as usize;
        (work, share)
    }

    /// The decimated halves back into this mesh (positions, quadrics, flags, triangles, the
    /// log in the whole's vertex ids), its face lists rebuilt; the halves' outcomes summed.
    fn join_halves(&mut self, split: &Split, halves: [(Work, Outcome); 2]) -> Outcome {
        let mut out = Outcome::default();
        for (h, (w, o)) in halves.into_iter().enumerate() {
            let vs = &split.verts[h];
            for (i, &v) in vs.iter().enumerate() {
                let v = v as usize;
                self.pos[v] = w.pos[i];
                self.quad[v] = w.quad[i];
                let keep_flags = w.state[i].flags & (ALIVE | BOUNDARY);
                let s = &mut self.state[v];
                s.flags = (s.flags & !(ALIVE | BOUNDARY)) | keep_flags;
            }
            for (k, &f) in split.faces[h].iter().enumerate() {
                self.tris[f as usize] = match w.tris[k] {
                    t if t[0] == DEAD => [DEAD; 3],
                    t => t.map(|v| vs[v as usize]),
                };
            }
            self.log.extend(w.log.iter().map(|m| Merge {
                kept: vs[m.kept as usize],
                removed: vs[m.removed as usize],
                t: m.t,
            }));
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
        out
    }

    /// Which half each vertex is in (`true` above the median of the longest side of the live
    /// vertices' bounds), or `None` when the live vertices span nothing.
    pub(super) fn halves(&self) -> Option<Vec<bool>> {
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
    pub(super) fn run_passes(
        &mut self,
        stop_at: usize,
        max_error_sq: Option<f64>,
    ) -> (Outcome, Vec<Entry>) {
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
    pub(super) fn run_from(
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
