//! A one-slot mailbox: the newest unprocessed frame wins.
//!
//! The camera callback `put`s every frame; the inference thread `take`s. A frame that is
//! replaced before it was taken is dropped and counted, so a slow model never builds a backlog
//! and latency stays bounded by one inference.

use std::sync::{Condvar, Mutex};
use std::time::Duration;

#[derive(Debug, Default)]
struct Slot<T> {
    item: Option<T>,
    dropped: u64,
    closed: bool,
}

/// Newest-wins single-slot channel between one or more producers and one consumer.
#[derive(Debug)]
pub struct Mailbox<T> {
    slot: Mutex<Slot<T>>,
    ready: Condvar,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self {
            slot: Mutex::new(Slot { item: None, dropped: 0, closed: false }),
            ready: Condvar::new(),
        }
    }
}

/// What `take` returns.
#[derive(Debug, PartialEq, Eq)]
pub enum Taken<T> {
    Item(T),
    Timeout,
    Closed,
}

impl<T> Mailbox<T> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Puts `item`, replacing (and counting as dropped) any frame not yet taken. Returns
    /// whether one was replaced.
    pub fn put(&self, item: T) -> bool {
        let Ok(mut slot) = self.slot.lock() else { return false };
        let replaced = slot.item.replace(item).is_some();
        if replaced {
            slot.dropped += 1;
        }
        drop(slot);
        self.ready.notify_one();
        replaced
    }

    /// Waits up to `timeout` for a frame.
    pub fn take(&self, timeout: Duration) -> Taken<T> {
        let Ok(slot) = self.slot.lock() else { return Taken::Closed };
        let Ok((mut slot, _)) =
            self.ready.wait_timeout_while(slot, timeout, |s| s.item.is_none() && !s.closed)
        else {
            return Taken::Closed;
        };
        match slot.item.take() {
            Some(item) => Taken::Item(item),
            None if slot.closed => Taken::Closed,
            None => Taken::Timeout,
        }
    }

    /// Frames replaced before they were processed.
    pub fn dropped(&self) -> u64 {
        self.slot.lock().map(|s| s.dropped).unwrap_or(0)
    }

    /// Wakes the consumer with `Closed` once the slot is empty.
    pub fn close(&self) {
        if let Ok(mut slot) = self.slot.lock() {
            slot.closed = true;
        }
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;

    #[test]
    fn newest_wins_and_drops_are_counted() {
        let mb = Mailbox::new();
        assert!(!mb.put(1));
        assert!(mb.put(2));
        assert!(mb.put(3));
        assert_eq!(mb.take(Duration::from_millis(1)), Taken::Item(3));
        assert_eq!(mb.dropped(), 2);
        assert_eq!(mb.take(Duration::from_millis(1)), Taken::Timeout);
    }

    #[test]
    fn consumer_wakes_on_put_and_on_close() {
        let mb = Arc::new(Mailbox::new());
        let m2 = mb.clone();
        let t = std::thread::spawn(move || m2.take(Duration::from_secs(10)));
        std::thread::sleep(Duration::from_millis(20));
        mb.put(7);
        assert_eq!(t.join().ok(), Some(Taken::Item(7)));
        let m3 = mb.clone();
        let t = std::thread::spawn(move || m3.take(Duration::from_secs(10)));
        std::thread::sleep(Duration::from_millis(20));
        mb.close();
        assert_eq!(t.join().ok(), Some(Taken::Closed));
    }
}
