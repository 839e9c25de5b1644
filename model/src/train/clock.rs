//! Training time that leaves out the time the process was suspended.
//!
//! `--hours` and the recorded budget should count time spent training, not time a job control
//! `SIGSTOP` (or a laptop lid, or a paused container) kept the process frozen: a run paused for
//! two hours must not stop as soon as it resumes, and the model card must not report the pause
//! as training. No clock tells this directly (monotonic and boot-time clocks both advance while
//! a process is stopped), so a thread ticks every [`TICK`]; a stopped process stops all of its
//! threads, so a gap between two ticks much longer than a tick is time the process did not run.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How often the watcher thread wakes.
pub const TICK: Duration = Duration::from_millis(200);
/// A gap between ticks longer than this counts as a suspension (all of it but one tick). Far
/// above any scheduling delay a sleeping thread sees on a busy machine.
pub const SUSPENDED_AFTER: Duration = Duration::from_secs(2);

/// Counts gaps between ticks as suspended time. Pure, so the rule can be tested with made-up
/// instants; [`ActiveClock`] drives it from a thread.
#[derive(Debug)]
pub struct PauseDetector {
    last_tick: Instant,
    suspended: Duration,
}

impl PauseDetector {
    pub fn new(now: Instant) -> Self {
        Self { last_tick: now, suspended: Duration::ZERO }
    }

    /// Records a tick at `now`; returns the suspension it revealed, if any.
    pub fn tick(&mut self, now: Instant) -> Duration {
        let gap = now.saturating_duration_since(self.last_tick);
        self.last_tick = now;
        if gap > SUSPENDED_AFTER {
            let lost = gap.saturating_sub(TICK);
            self.suspended += lost;
            lost
        } else {
            Duration::ZERO
        }
    }

    pub fn suspended(&self) -> Duration {
        self.suspended
    }
}

/// A clock of time the process was running (not suspended) since it was made.
#[derive(Debug)]
pub struct ActiveClock {
    start: Instant,
    shared: Arc<Shared>,
}

#[derive(Debug)]
struct Shared {
    detector: Mutex<PauseDetector>,
    suspended_nanos: AtomicU64,
    stop: AtomicBool,
}

impl ActiveClock {
    /// Starts the clock and its watcher thread (which ends when the clock is dropped). If the
    /// thread cannot be started the clock counts wall time.
    pub fn start() -> Self {
        let start = Instant::now();
        let shared = Arc::new(Shared {
            detector: Mutex::new(PauseDetector::new(start)),
            suspended_nanos: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let watcher = Arc::clone(&shared);
        let spawned = std::thread::Builder::new().name("densepcr-clock".into()).spawn(move || {
            while !watcher.stop.load(Ordering::Relaxed) {
                std::thread::sleep(TICK);
                watcher.record(Instant::now());
            }
        });
        // Without the thread (no threads left) pauses count as training time, as with `Instant`.
        drop(spawned);
        Self { start, shared }
    }

    /// Time since `start` the process spent not suspended. A suspension still in progress is
    /// not known until the process runs again, so the first reading after a resume catches up
    /// on it (it records a tick itself).
    pub fn elapsed(&self) -> Duration {
        self.shared.record(Instant::now());
        self.start.elapsed().saturating_sub(self.suspended())
    }

    /// Total suspended time seen so far.
    pub fn suspended(&self) -> Duration {
        Duration::from_nanos(self.shared.suspended_nanos.load(Ordering::Relaxed))
    }
}

impl Shared {
    fn record(&self, now: Instant) {
        if let Ok(mut d) = self.detector.lock() {
            d.tick(now);
            let nanos = u64::try_from(d.suspended().as_nanos()).unwrap_or(u64::MAX);
            self.suspended_nanos.store(nanos, Ordering::Relaxed);
        }
    }
}

impl Drop for ActiveClock {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regular_ticks_are_not_suspensions() {
        let t0 = Instant::now();
        let mut d = PauseDetector::new(t0);
        for i in 1..=100u32 {
            // Late wake-ups of up to a second on a loaded machine still count as running.
            let jitter = Duration::from_millis(u64::from(i % 7) * 150);
            assert_eq!(d.tick(t0 + TICK * i + jitter), Duration::ZERO);
        }
        assert_eq!(d.suspended(), Duration::ZERO);
    }

    #[test]
    fn a_long_gap_is_counted_once_less_one_tick() {
        let t0 = Instant::now();
        let mut d = PauseDetector::new(t0);
        d.tick(t0 + TICK);
        let resumed = t0 + TICK + Duration::from_secs(3600);
        assert_eq!(d.tick(resumed), Duration::from_secs(3600) - TICK);
        assert_eq!(d.tick(resumed + TICK), Duration::ZERO);
        d.tick(resumed + TICK + Duration::from_secs(10));
        assert_eq!(d.suspended(), Duration::from_secs(3610) - TICK * 2);
    }

    #[test]
    fn a_reading_after_a_gap_catches_up_before_the_watcher_does() {
        // `elapsed` records a tick itself: two readings straddling nothing unusual stay close
        // to wall time.
        let c = ActiveClock::start();
        std::thread::sleep(Duration::from_millis(450));
        let e = c.elapsed();
        assert!(
            e >= Duration::from_millis(440) && c.suspended() == Duration::ZERO,
            "{e:?} {:?}",
            c.suspended()
        );
    }
}
