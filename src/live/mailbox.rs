//! The hand-over between a sensor's capture thread and the tracker: one slot holding the
//! newest frame. A frame the tracker had no time for is replaced, not queued, so the tracker
//! always works on the present and falls behind by at most one frame.

use std::sync::{Condvar, Mutex};

#[derive(Debug)]
struct Slot<T> {
    item: Option<T>,
    closed: bool,
    replaced: u64,
}

/// A one-slot mailbox that counts what it replaced.
#[derive(Debug)]
pub struct Latest<T> {
    slot: Mutex<Slot<T>>,
    ready: Condvar,
}

impl<T> Default for Latest<T> {
    fn default() -> Self {
        Latest {
            slot: Mutex::new(Slot {
                item: None,
                closed: false,
                replaced: 0,
            }),
            ready: Condvar::new(),
        }
    }
}

impl<T> Latest<T> {
    fn lock(&self) -> std::sync::MutexGuard<'_, Slot<T>> {
        self.slot.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Puts `item` in the slot; returns the frame it replaced (dropped unseen), if any.
    pub fn put(&self, item: T) -> Option<T> {
        let mut s = self.lock();
        let old = s.item.replace(item);
        s.replaced += old.is_some() as u64;
        self.ready.notify_one();
        old
    }

    /// No more items will come; `take` returns what is left, then `None`.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// Waits for the newest item; `None` once closed and empty.
    pub fn take(&self) -> Option<T> {
        let mut s = self.lock();
        loop {
            if let Some(item) = s.item.take() {
                return Some(item);
            }
            if s.closed {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Items replaced before anyone took them.
    pub fn replaced(&self) -> u64 {
        self.lock().replaced
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_slow_reader_sees_the_newest_and_the_rest_are_counted() {
        let m = Latest::default();
        for i in 0..5 {
            m.put(i);
        }
        assert_eq!(m.take(), Some(4));
        assert_eq!(m.replaced(), 4);
        m.put(5);
        m.close();
        assert_eq!(m.take(), Some(5));
        assert_eq!(m.take(), None);
    }

    #[test]
    fn a_reader_waits_for_the_writer_on_another_thread() {
        let m = std::sync::Arc::new(Latest::default());
        let w = m.clone();
        let t = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(20));
            w.put(7u32);
            w.close();
        });
        assert_eq!(m.take(), Some(7));
        assert_eq!(m.take(), None);
        t.join().unwrap();
    }
}
