//! Sequence gaps that zenoh-ext's recovery left, asked for again.
//!
//! When the link comes back, zenoh-ext's `AdvancedSubscriber` asks the publisher's cache once
//! for what it missed. That query can come back empty at once, without reaching the
//! publisher: zenoh issue #2767 ("Query immediately returns zero replies after queryable
//! reconnect"; here a 10 s router outage at 2 kHz once lost all 2203 states although the
//! cache held them). Then the subscriber hands on the later messages and the gap stays.
//!
//! The recorder holds each gap it sees for [`HOLD_NS`] instead of annotating it at once. It asks
//! the publisher's cache again ([`FIRST_ASK_AFTER_NS`] after the gap was seen, then every
//! [`ASK_EVERY_NS`], at most [`MAX_ASKS`] times) and writes each missing message that comes.
//! What is still missing when the hold ends is annotated lost, as before. A filled message is
//! logged between the log times of the messages either side of the gap, in sequence, so that a
//! reader in log-time order sees the topic in sequence.
//!
//! The start of a run is held the same way: a run whose first message the recorder sees is not
//! its first (sequence number 0) has its beginning asked for once. zenoh-ext asks a publisher
//! it finds after the recorder started for its history, and that query can come back empty
//! too (possibly how the recorder once missed the first two samples of a vehicle started
//! 1.5 s after it, under load; not shown). What the cache no longer holds of a run's
//! beginning is no loss (the recorder started later than the run) and is not annotated.
//!
//! This does not mend every loss: in 1 of 29 runs of the 10 s router-outage test the
//! recorder's own asks got nothing either, for a cause not found (the test then checks that
//! the loss is annotated exactly and that the black box fills it).

use shared::messages::Topic;

/// How long a gap waits for its messages before what is missing is annotated lost.
pub(super) const HOLD_NS: u64 = 6_000_000_000;
/// The first ask: after zenoh's own reconnection has settled.
pub(super) const FIRST_ASK_AFTER_NS: u64 = 300_000_000;
/// Between asks.
pub(super) const ASK_EVERY_NS: u64 = 1_500_000_000;
/// Asks per gap.
pub(super) const MAX_ASKS: u32 = 3;
/// A gap longer than this is not held (it is annotated lost at once; nothing that long is in
/// any cache the onboard keeps).
pub(super) const MAX_HELD: u64 = 4_000_000;

/// One gap in one topic of one run.
#[derive(Debug)]
pub(super) struct HeldGap {
    pub run: String,
    pub topic: Topic,
    /// The key the run's messages came on (the publisher's cache is under it).
    pub key: String,
    pub first_seq: u64,
    /// Per sequence number from `first_seq`: still missing.
    missing: Vec<bool>,
    pub remaining: u64,
    /// The stamps around the gap (its window if it is annotated).
    pub start_ns: u64,
    pub end_ns: u64,
    /// The log times of the topic's messages either side of the gap.
    log_times_ns: (u64, u64),
    asks: u32,
    max_asks: u32,
    next_ask_unix_ns: u64,
    pub deadline_unix_ns: u64,
    /// The run's beginning, before the first message seen: asked for once, never lost.
    pub start_of_run: bool,
}

impl HeldGap {
    /// `count` messages of `topic` from `first_seq` on are missing between two logged at
    /// `log_times_ns`, seen at `now_unix_ns`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        run: &str,
        topic: Topic,
        key: &str,
        first_seq: u64,
        count: u64,
        (start_ns, end_ns): (u64, u64),
        log_times_ns: (u64, u64),
        now_unix_ns: u64,
    ) -> Self {
        Self {
            run: run.to_string(),
            topic,
            key: key.to_string(),
            first_seq,
            missing: vec![true; count as usize],
            remaining: count,
            start_ns,
            end_ns,
            log_times_ns,
            asks: 0,
            max_asks: MAX_ASKS,
            next_ask_unix_ns: now_unix_ns + FIRST_ASK_AFTER_NS,
            deadline_unix_ns: now_unix_ns + HOLD_NS,
            start_of_run: false,
        }
    }

    /// The same gap as the beginning of its run: asked for once, and what does not come is
    /// not lost.
    pub fn start_of_run(self) -> Self {
        Self {
            max_asks: 1,
            start_of_run: true,
            ..self
        }
    }

    /// Takes `seq` if it is missing here: the log time to write it at.
    pub fn take(&mut self, run: &str, topic: Topic, seq: u64) -> Option<u64> {
        if run != self.run || topic != self.topic || seq < self.first_seq {
            return None;
        }
        let i = (seq - self.first_seq) as usize;
        let slot = self.missing.get_mut(i)?;
        if !*slot {
            return None;
        }
        *slot = false;
        self.remaining -= 1;
        // In sequence between the two either side (evenly: the k-th of n at k/(n+1)).
        let (before, after) = self.log_times_ns;
        let span = u128::from(after.saturating_sub(before));
        let n = self.missing.len() as u128 + 1;
        Some(before + (span * (i as u128 + 1) / n) as u64)
    }

    /// Whether to ask the cache now (counts the ask).
    pub fn ask_due(&mut self, now_unix_ns: u64) -> bool {
        if self.remaining == 0 || self.asks >= self.max_asks || now_unix_ns < self.next_ask_unix_ns
        {
            return false;
        }
        self.asks += 1;
        self.next_ask_unix_ns = now_unix_ns + ASK_EVERY_NS;
        true
    }
}

/// The selector of a publisher's cache for messages on `key` (zenoh-ext's `AdvancedCache`
/// answers under `<key>/@adv/pub/<zid>/<eid>/…`; no `_sn` range: all it holds).
pub(super) fn cache_selector(key: &str) -> String {
    format!("{key}/@adv/**")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_gap_takes_each_missing_message_once_in_sequence_and_asks_a_bounded_number_of_times() {
        let now = 1_000_000_000_000;
        let mut g = HeldGap::new(
            "car1",
            Topic::State,
            "spinatt/car1/state",
            10,
            3,
            (5, 9),
            (500, 900),
            now,
        );
        assert_eq!(g.take("car1", Topic::State, 9), None);
        assert_eq!(g.take("car1", Topic::State, 13), None);
        assert_eq!(g.take("car1", Topic::Imu, 11), None);
        assert_eq!(g.take("car2", Topic::State, 11), None);
        assert_eq!(g.take("car1", Topic::State, 11), Some(700));
        assert_eq!(g.take("car1", Topic::State, 11), None, "twice");
        assert_eq!(g.take("car1", Topic::State, 10), Some(600));
        assert_eq!(g.remaining, 1);
        // Asks: not before FIRST_ASK_AFTER, then every ASK_EVERY, at most MAX_ASKS.
        assert!(!g.ask_due(now));
        let mut t = now + FIRST_ASK_AFTER_NS;
        let mut asked = 0;
        for _ in 0..10 {
            if g.ask_due(t) {
                asked += 1;
                assert!(!g.ask_due(t), "not twice at once");
            }
            t += ASK_EVERY_NS;
        }
        assert_eq!(asked, MAX_ASKS);
        assert_eq!(g.take("car1", Topic::State, 12), Some(800));
        assert_eq!(g.remaining, 0);
        assert!(!g.ask_due(t), "nothing left to ask for");
        assert_eq!(cache_selector(&g.key), "spinatt/car1/state/@adv/**");
        // A run's beginning is asked for once.
        let mut b = HeldGap::new("car1", Topic::Imu, "k", 0, 5, (0, 1), (0, 6), now).start_of_run();
        assert!(b.start_of_run);
        assert!(b.ask_due(now + FIRST_ASK_AFTER_NS));
        assert!(!b.ask_due(now + FIRST_ASK_AFTER_NS + 10 * ASK_EVERY_NS));
    }
}
