//! Pairs two message streams by header stamp, like ROS `message_filters` ExactTime (slop 0) and
//! ApproximateTime (slop > 0): the node pairs each camera image with the
//! `vision_msgs/Detection2DArray` computed for it, which come on separate topics.
//!
//! Each stream is assumed to arrive in stamp order, as camera drivers and detectors publish. That
//! is what lets a pair be declared final without waiting for a timeout: once a stream has
//! delivered stamp `t`, nothing it sends later can be closer to anything stamped before `t`.
//!
//! - **Exact** (slop 0): an A and a B pair when their stamps are equal, at once.
//! - **Approximate** (slop > 0): A at `t_a` and B at `t_b` may pair when `|t_a − t_b| ≤ slop`;
//!   only mutual nearest ones pair (ties go to the older message), and only once the pair is
//!   *final*: both streams have delivered a stamp `≥ max(t_a, t_b)`, so no better partner can
//!   still come. Pairing on first sight would match A0 with B8 although A8 follows.
//! - A pair makes every cached message older than its member of the same stream useless (the
//!   partners it could have had are gone or taken): those are removed as `unpaired`, as is a
//!   message with no partner within slop once the other stream has passed its stamp + slop.
//! - A message not newer than the newest one seen on its own stream (a duplicate, out of order, or
//!   older than that stream's last pair) is `late`: accepting it would break the ordering that
//!   finality rests on. A cache over `queue` evicts its oldest message as `dropped`, so a silent
//!   peer cannot make memory grow.
//!
//! Every pushed message is counted exactly once as paired, unpaired, late or dropped, or is still
//! pending, so the node's diagnostics can account for every frame.

use std::collections::VecDeque;

/// Pairing parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncOptions {
    /// The largest stamp difference of a pair, in ns; 0 pairs equal stamps only.
    pub slop_ns: u64,
    /// Messages cached per stream (at least 1 is used).
    pub queue: usize,
}

/// What happened to the pushed messages; index 0 is stream A, 1 stream B.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SyncCounts {
    pub paired: u64,
    pub unpaired: [u64; 2],
    pub late: [u64; 2],
    pub dropped: [u64; 2],
}

/// A two-stream stamp synchronizer; see the module documentation.
#[derive(Debug)]
pub struct Synchronizer<A, B> {
    opts: SyncOptions,
    a: VecDeque<(i64, A)>,
    b: VecDeque<(i64, B)>,
    /// The newest stamp accepted per stream: evicted and removed messages still count, since
    /// the stream has passed them all the same.
    newest: [Option<i64>; 2],
    counts: SyncCounts,
}

impl<A, B> Synchronizer<A, B> {
    pub fn new(opts: SyncOptions) -> Self {
        Self {
            opts,
            a: VecDeque::new(),
            b: VecDeque::new(),
            newest: [None; 2],
            counts: SyncCounts::default(),
        }
    }

    /// Adds a message of stream A (stamp in ns since the epoch); returns the pairs that became
    /// final, oldest first.
    pub fn push_a(&mut self, stamp_ns: i64, a: A) -> Vec<(A, B)> {
        if !admit(&mut self.newest[0], stamp_ns) {
            self.counts.late[0] += 1;
            return Vec::new();
        }
        self.a.push_back((stamp_ns, a));
        self.counts.dropped[0] += evict(&mut self.a, self.opts.queue);
        self.settle()
    }

    /// Adds a message of stream B; see [`Self::push_a`].
    pub fn push_b(&mut self, stamp_ns: i64, b: B) -> Vec<(A, B)> {
        if !admit(&mut self.newest[1], stamp_ns) {
            self.counts.late[1] += 1;
            return Vec::new();
        }
        self.b.push_back((stamp_ns, b));
        self.counts.dropped[1] += evict(&mut self.b, self.opts.queue);
        self.settle()
    }

    pub fn counts(&self) -> SyncCounts {
        self.counts
    }

    /// Cached messages per stream.
    pub fn pending(&self) -> (usize, usize) {
        (self.a.len(), self.b.len())
    }

    /// Removes what can never pair and emits the final pairs, until neither changes anything.
    fn settle(&mut self) -> Vec<(A, B)> {
        let slop = self.opts.slop_ns;
        let mut out = Vec::new();
        loop {
            // A message dropped here had no partner within slop, so it was no one's candidate:
            // the order of the two calls does not matter.
            self.counts.unpaired[0] += drop_hopeless(&mut self.a, &self.b, self.newest[1], slop);
            self.counts.unpaired[1] += drop_hopeless(&mut self.b, &self.a, self.newest[0], slop);
            let Some((i, j)) = self.final_pair() else { return out };
            self.counts.unpaired[0] += self.a.drain(..i).count() as u64;
            self.counts.unpaired[1] += self.b.drain(..j).count() as u64;
            let (Some((_, a)), Some((_, b))) = (self.a.pop_front(), self.b.pop_front()) else {
                return out;
            };
            self.counts.paired += 1;
            out.push((a, b));
        }
    }

    /// The oldest final mutual-nearest pair, as cache indices. Mutual nearest pairs never cross,
    /// so the messages before it are older than both members and can be let go.
    fn final_pair(&self) -> Option<(usize, usize)> {
        let (newest_a, newest_b) = (self.newest[0]?, self.newest[1]?);
        self.a.iter().enumerate().find_map(|(i, &(ta, _))| {
            let j = partner(&self.b, ta, self.opts.slop_ns)?;
            let tb = self.b.get(j)?.0;
            let last = ta.max(tb);
            (nearest(&self.a, tb) == Some(i) && newest_a >= last && newest_b >= last)
                .then_some((i, j))
        })
    }
}

/// Whether `stamp` is newer than the stream's newest, recording it if so.
fn admit(newest: &mut Option<i64>, stamp: i64) -> bool {
    if newest.is_some_and(|n| stamp <= n) {
        return false;
    }
    *newest = Some(stamp);
    true
}

/// Evicts the oldest messages beyond `queue`; returns how many.
fn evict<T>(cache: &mut VecDeque<(i64, T)>, queue: usize) -> u64 {
    let excess = cache.len().saturating_sub(queue.max(1));
    cache.drain(..excess).count() as u64
}

/// The index of the cached message nearest to `t`, the older one on a tie.
fn nearest<T>(cache: &VecDeque<(i64, T)>, t: i64) -> Option<usize> {
    let i = cache.partition_point(|&(s, _)| s < t);
    match (i.checked_sub(1).and_then(|o| cache.get(o)), cache.get(i)) {
        (Some(&(older, _)), Some(&(newer, _))) => {
            Some(if t.abs_diff(older) <= newer.abs_diff(t) { i - 1 } else { i })
        }
        (Some(_), None) => Some(i - 1),
        (None, Some(_)) => Some(i),
        (None, None) => None,
    }
}

/// The nearest cached message to `t` when it is within `slop`.
fn partner<T>(cache: &VecDeque<(i64, T)>, t: i64, slop: u64) -> Option<usize> {
    nearest(cache, t).filter(|&k| cache.get(k).is_some_and(|&(s, _)| s.abs_diff(t) <= slop))
}

/// Removes the messages of `mine` without a partner in `other` that the other stream, already
/// past their stamp + slop, can no longer send; returns how many.
fn drop_hopeless<T, U>(
    mine: &mut VecDeque<(i64, T)>,
    other: &VecDeque<(i64, U)>,
    other_newest: Option<i64>,
    slop: u64,
) -> u64 {
    let Some(h) = other_newest else { return 0 };
    let before = mine.len();
    mine.retain(|&(t, _)| (h <= t || h.abs_diff(t) <= slop) || partner(other, t, slop).is_some());
    (before - mine.len()) as u64
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use std::collections::BTreeSet;

    use proptest::prelude::*;

    use super::*;

    fn sync<A, B>(slop_ns: u64, queue: usize) -> Synchronizer<A, B> {
        Synchronizer::new(SyncOptions { slop_ns, queue })
    }

    /// Merges two per-stream sequences in the order `choices` picks (true = A first when both
    /// have messages left), keeping each stream's own order.
    fn interleave<T: Copy>(a: &[T], b: &[T], choices: &[bool]) -> Vec<(bool, T)> {
        let (mut ia, mut ib) = (0, 0);
        let mut out = Vec::new();
        let mut pick = choices.iter().copied().chain(std::iter::repeat(true));
        while ia < a.len() || ib < b.len() {
            if ib == b.len() || (ia < a.len() && pick.next() == Some(true)) {
                out.push((true, a[ia]));
                ia += 1;
            } else {
                out.push((false, b[ib]));
                ib += 1;
            }
        }
        out
    }

    /// Pushes `(is_a, stamp, payload)` messages; returns every emitted pair in order.
    fn run<T: Copy>(s: &mut Synchronizer<T, T>, msgs: &[(bool, (i64, T))]) -> Vec<(T, T)> {
        let mut pairs = Vec::new();
        for &(is_a, (stamp, m)) in msgs {
            pairs.extend(if is_a { s.push_a(stamp, m) } else { s.push_b(stamp, m) });
        }
        pairs
    }

    #[test]
    fn approximate_waits_for_the_better_partner() {
        let mut s = sync::<&str, &str>(10, 8);
        assert!(s.push_a(0, "a0").is_empty());
        // A0–B8 is within slop but not final: A has not reached 8, a closer A may come.
        assert!(s.push_b(8, "b8").is_empty());
        assert_eq!(s.push_a(8, "a8"), [("a8", "b8")]);
        let c = s.counts();
        assert_eq!((c.paired, c.unpaired), (1, [1, 0]));
        assert_eq!(s.pending(), (0, 0));
    }

    #[test]
    fn ties_go_to_the_older() {
        let mut s = sync::<i64, i64>(10, 8);
        s.push_a(0, 0);
        s.push_a(10, 10);
        assert_eq!(s.push_b(5, 5), [(0, 5)]);
        let mut s = sync::<i64, i64>(10, 8);
        s.push_b(0, 0);
        s.push_b(10, 10);
        assert_eq!(s.push_a(5, 5), [(5, 0)]);
    }

    #[test]
    fn late_and_dropped_are_counted() {
        let mut s = sync::<i64, i64>(0, 2);
        for t in [1, 2, 3] {
            assert!(s.push_a(t, t).is_empty());
        }
        // The cache of 2 evicted A1; a duplicate and an out-of-order stamp are late.
        assert_eq!(s.pending(), (2, 0));
        assert!(s.push_a(3, 33).is_empty());
        assert!(s.push_a(2, 22).is_empty());
        assert_eq!(s.push_b(3, 3), [(3, 3)]);
        // A2 had no B2 before B passed it; B2 now is older than B's last pair.
        assert!(s.push_b(2, 2).is_empty());
        let c = s.counts();
        assert_eq!(c, SyncCounts { paired: 1, unpaired: [1, 0], late: [2, 1], dropped: [1, 0] });
        assert_eq!(s.pending(), (0, 0));
        // Exact mode lets a stamp the other stream has passed go at once.
        assert!(s.push_a(5, 5).is_empty());
        assert!(s.push_b(6, 6).is_empty());
        assert_eq!((s.counts().unpaired, s.pending()), ([2, 0], (0, 1)));
    }

    #[test]
    fn queue_eviction_keeps_the_newest() {
        let mut s = sync::<i64, i64>(5, 1);
        assert!(s.push_b(100, 100).is_empty());
        assert!(s.push_b(200, 200).is_empty());
        assert_eq!(s.push_a(200, 200), [(200, 200)]);
        assert_eq!(s.counts().dropped, [0, 1]);
    }

    proptest! {
        #[test]
        fn exact_pairs_are_the_common_stamps(
            a in proptest::collection::btree_set(0i64..40, 0..25),
            b in proptest::collection::btree_set(0i64..40, 0..25),
            choices in proptest::collection::vec(any::<bool>(), 0..60),
        ) {
            let (va, vb): (Vec<_>, Vec<_>) =
                (a.iter().map(|&t| (t, t)).collect(), b.iter().map(|&t| (t, t)).collect());
            let mut s = sync(0, 100);
            let pairs = run(&mut s, &interleave(&va, &vb, &choices));
            let common: Vec<_> = a.intersection(&b).map(|&t| (t, t)).collect();
            prop_assert_eq!(pairs, common);
            // Whatever the other stream has passed has paired or gone.
            let (max_a, max_b) = (a.last().copied(), b.last().copied());
            let waiting = |x: &BTreeSet<i64>, other: Option<i64>| {
                x.iter().filter(|&&t| other.is_none_or(|o| t > o)).count()
            };
            prop_assert_eq!(s.pending(), (waiting(&a, max_b), waiting(&b, max_a)));
            prop_assert_eq!(s.counts().late, [0, 0]);
        }

        #[test]
        fn approximate_pairs_the_right_partners(
            slop in 2u64..1_000,
            // Per base stamp: the extra gap, A's and B's jitter in ‰ of the most, removed or not.
            steps in proptest::collection::vec(
                (0i64..5_000, -1000i64..=1000, -1000i64..=1000, any::<bool>()),
                1..20,
            ),
            remove_from_a in any::<bool>(),
            choices in proptest::collection::vec(any::<bool>(), 0..60),
        ) {
            // Gaps over 4×slop and jitter under slop/2: only the same base stamp is within slop.
            let (s_i, max_jitter) = (slop as i64, (slop as i64 - 1) / 2);
            let mut base = 0;
            let (mut va, mut vb, mut kept) = (Vec::new(), Vec::new(), Vec::new());
            for (k, &(gap, ja, jb, remove)) in steps.iter().enumerate() {
                base += 4 * s_i + 1 + gap;
                let (a, b) = (base + ja * max_jitter / 1000, base + jb * max_jitter / 1000);
                let (a, b) = ((a, k), (b, k));
                match (remove, remove_from_a) {
                    (true, true) => vb.push(b),
                    (true, false) => va.push(a),
                    (false, _) => {
                        va.push(a);
                        vb.push(b);
                        kept.push((k, k));
                    }
                }
            }
            // An exact pair at the end makes the last real one final.
            let end = (base + 4 * s_i + 1, steps.len());
            va.push(end);
            vb.push(end);
            kept.push((end.1, end.1));
            let mut s = sync(slop, 100);
            let pairs = run(&mut s, &interleave(&va, &vb, &choices));
            prop_assert_eq!(pairs, kept.clone());
            let removed = (steps.len() + 1 - kept.len()) as u64;
            let c = s.counts();
            let unpaired = if remove_from_a { [0, removed] } else { [removed, 0] };
            let paired = kept.len() as u64;
            prop_assert_eq!(c, SyncCounts { paired, unpaired, ..SyncCounts::default() });
            prop_assert_eq!(s.pending(), (0, 0));
        }

        #[test]
        fn every_message_is_accounted_once(
            slop in 0u64..6,
            queue in 1usize..5,
            msgs in proptest::collection::vec((any::<bool>(), -20i64..20), 0..80),
        ) {
            let mut s = sync::<i64, i64>(slop, queue);
            let mut emitted = 0u64;
            let mut seen = [BTreeSet::new(), BTreeSet::new()];
            let mut newest = [i64::MIN; 2];
            for &(is_a, t) in &msgs {
                let side = usize::from(!is_a);
                newest[side] = newest[side].max(t);
                let pairs = if is_a { s.push_a(t, t) } else { s.push_b(t, t) };
                for &(a, b) in &pairs {
                    prop_assert!(a.abs_diff(b) <= slop);
                    // Final: both streams have reached the pair's newer stamp.
                    prop_assert!(newest[0] >= a.max(b) && newest[1] >= a.max(b));
                    // Each message pairs at most once.
                    prop_assert!(seen[0].insert(a) && seen[1].insert(b));
                }
                emitted += pairs.len() as u64;
            }
            let c = s.counts();
            let (pa, pb) = s.pending();
            prop_assert_eq!(c.paired, emitted);
            let sides = |i: usize| c.unpaired[i] + c.late[i] + c.dropped[i];
            prop_assert_eq!(
                2 * c.paired + sides(0) + sides(1) + (pa + pb) as u64,
                msgs.len() as u64
            );
            let pushed_a = msgs.iter().filter(|m| m.0).count() as u64;
            prop_assert_eq!(c.paired + sides(0) + pa as u64, pushed_a);
            prop_assert!(pa <= queue && pb <= queue);
        }
    }
}
