//! The priority queue of collapse candidates: entries packed in one integer, a four-ary
//! heap over the cheapest of them and a reservoir for the rest.

/// A candidate collapse of edge `a < b`, queued at collapse count `time`: valid while neither
/// endpoint has changed since. Packed as `!(cost bits, a, b, time)` in one integer so that the
/// max-heap pops the cheapest edge first (ties to the lowest indices) with branch-free
/// comparisons on the hot path. Non-negative f32 bits order like the values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) struct Entry(u128);

impl Entry {
    #[cfg(test)]
    pub(super) fn new(cost: f64, a: u32, b: u32, time: u32) -> Self {
        Self::with_flags(cost, a, b, time, false, None)
    }

    /// The lowest bit of the cost marks an entry whose cost already includes the quality
    /// penalty (see `Work::run`); it moves the cost by one part in 2^23 at most. With a pose
    /// term (`Work::pose`), the next bit marks an entry whose cost includes it (without, the
    /// cost is a lower bound); `None` leaves that bit to the cost, so that unrigged input, which
    /// has no pose term, keeps the cost's full precision.
    pub(super) fn with_flags(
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

    pub(super) fn a(&self) -> u32 {
        (!self.0 >> 64) as u32
    }

    pub(super) fn b(&self) -> u32 {
        (!self.0 >> 32) as u32
    }

    pub(super) fn time(&self) -> u32 {
        !self.0 as u32
    }

    pub(super) fn penalised(&self) -> bool {
        (!self.0 >> 96) & 1 == 1
    }

    pub(super) fn posed(&self) -> bool {
        (!self.0 >> 97) & 1 == 1
    }

    pub(super) fn cost(&self) -> f64 {
        f64::from(f32::from_bits((!self.0 >> 96) as u32))
    }
}

/// A max-heap with four children a node: half the levels of a binary heap, and the four
/// children of a node share one or two cache lines, which is what a pop waits on. Pops the
/// same entries in the same order as `std::collections::BinaryHeap` (entries are totally
/// ordered).
#[derive(Default)]
pub(super) struct Heap4 {
    pub(super) v: Vec<Entry>,
}

impl Heap4 {
    pub(super) fn from_vec(v: Vec<Entry>) -> Self {
        let mut h = Heap4 { v };
        let n = h.v.len();
        if n > 1 {
            for i in (0..=(n - 2) / 4).rev() {
                h.sift_down(i);
            }
        }
        h
    }

    pub(super) fn into_vec(self) -> Vec<Entry> {
        self.v
    }

    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.v.len()
    }

    pub(super) fn peek(&self) -> Option<&Entry> {
        self.v.first()
    }

    pub(super) fn push(&mut self, e: Entry) {
        self.v.push(e);
        self.sift_up(self.v.len() - 1);
    }

    pub(super) fn pop(&mut self) -> Option<Entry> {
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

    pub(super) fn sift_up(&mut self, mut i: usize) {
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

    pub(super) fn sift_down(&mut self, mut i: usize) {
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
    pub(super) fn largest_child(&self, i: usize, n: usize) -> Option<usize> {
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
pub(super) struct Queue {
    pub(super) heap: Heap4,
    pub(super) reservoir: Vec<Entry>,
    /// Entries `>= threshold` (cheaper or as cheap) live in the heap.
    pub(super) threshold: Entry,
    /// Entries moved into the heap per refill.
    pub(super) batch: usize,
}

impl Queue {
    /// Entries moved into the heap per refill, at least: small enough that the heap stays in
    /// the nearer caches (measured on the benchmark's bodies, one thread: 8k took 8-16% less
    /// time than 32k, 64k 10% more; 4k no better, 2k worse on the 200k body).
    pub(super) const BATCH: usize = 8 * 1024;
    /// ... and at least this fraction of the initial entries: every refill sweeps the whole
    /// reservoir, so a fixed batch would make the refills quadratic in the mesh size (8k
    /// entries made the 743k-triangle scan take 1.8 times as long as 32k).
    pub(super) const BATCH_FRACTION: usize = 16;

    pub(super) fn new(entries: Vec<Entry>) -> Self {
        Queue {
            heap: Heap4::default(),
            batch: Self::BATCH.max(entries.len() / Self::BATCH_FRACTION),
            reservoir: entries,
            threshold: Entry(u128::MAX),
        }
    }

    pub(super) fn push(&mut self, e: Entry) {
        if e >= self.threshold {
            self.heap.push(e);
        } else {
            self.reservoir.push(e);
        }
    }

    /// The best entry; `current` tells stale entries, which a refill drops from the reservoir.
    pub(super) fn pop(&mut self, current: impl Fn(Entry) -> bool) -> Option<Entry> {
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

/// Asks for the cache line holding `x` ahead of its use: the collapse loop's time goes to
/// waiting on memory, and the next edge to pop is usually known a collapse in advance.
#[inline(always)]
pub(super) fn prefetch<T>(x: &T) {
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
pub(super) fn merge_descending(x: &[Entry], y: &[Entry], out: &mut Vec<Entry>) {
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
