//! Frame sequence numbers and capture timestamps of a live source: the pure
//! part of the V4L2 source (compiled without the `v4l2` feature, so the
//! default `cargo test` covers it).
//!
//! - [`SequenceCounter`] turns the driver's 32-bit `sequence` field into a
//!   64-bit count that survives wrap-around, and counts the frames a gap
//!   says were dropped.
//! - [`monotonic_to_instant`] maps a driver timestamp onto [`Instant`].
//!   V4L2 drivers that set `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC` stamp each
//!   buffer with `CLOCK_MONOTONIC`. On Linux, `std::time::Instant` reads the
//!   same clock, but its value is opaque; so the source reads
//!   `clock_gettime(CLOCK_MONOTONIC)` and `Instant::now()` back to back, and
//!   places the frame at `Instant::now() - (monotonic_now - timestamp)`. The
//!   two reads are tens of nanoseconds apart, which is the error of the
//!   mapping.

use std::time::{Duration, Instant};

/// A driver timestamp further in the past than this is taken to be on some
/// other clock (a driver that copies timestamps, or one that does not set
/// them), and the frame is stamped with the time it was dequeued instead.
pub const MAX_TIMESTAMP_AGE: Duration = Duration::from_secs(10);

/// Where a frame sits in the source's sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceStep {
    /// The 64-bit sequence number of the frame (the driver's, extended past
    /// 32-bit wrap-around).
    pub sequence: u64,
    /// Frames dropped between the previous frame and this one.
    pub dropped: u64,
}

/// Counts frames and dropped frames from the driver's sequence numbers.
#[derive(Debug, Clone, Default)]
pub struct SequenceCounter {
    last: Option<u32>,
    extended: u64,
    dropped: u64,
    restarts: u64,
}

impl SequenceCounter {
    /// A counter that has seen no frame.
    pub fn new() -> SequenceCounter {
        SequenceCounter::default()
    }

    /// Account for the frame with the driver's sequence number `seq`.
    ///
    /// The step from the previous number, modulo 2^32, is the number of
    /// frames since it: 1 for consecutive frames, `1 + n` when `n` were
    /// dropped. A step of 0 (the same number twice: a field pair, or a driver
    /// that does not count) drops nothing; a step back (more than 2^31
    /// forward modulo 2^32: the driver restarted its count) drops nothing
    /// and continues the 64-bit count by one.
    pub fn observe(&mut self, seq: u32) -> SequenceStep {
        let dropped = match self.last {
            None => {
                self.extended = u64::from(seq);
                0
            }
            Some(last) => {
                let step = seq.wrapping_sub(last);
                if step == 0 {
                    0
                } else if step < 1 << 31 {
                    self.extended += u64::from(step);
                    u64::from(step - 1)
                } else {
                    self.restarts += 1;
                    self.extended += 1;
                    0
                }
            }
        };
        self.last = Some(seq);
        self.dropped += dropped;
        SequenceStep {
            sequence: self.extended,
            dropped,
        }
    }

    /// Frames dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Times the driver's count went backwards.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }
}

/// Map a `CLOCK_MONOTONIC` timestamp onto [`Instant`], given the monotonic
/// clock `monotonic_now` read together with `instant_now`.
///
/// A timestamp up to 1 ms ahead of `monotonic_now` (the driver's clock read
/// after ours) maps to `instant_now`. `None` when the timestamp is further
/// ahead, older than [`MAX_TIMESTAMP_AGE`], or zero (not set): the caller
/// then uses the time it dequeued the frame.
pub fn monotonic_to_instant(
    timestamp: Duration,
    monotonic_now: Duration,
    instant_now: Instant,
) -> Option<Instant> {
    if timestamp.is_zero() {
        return None;
    }
    match monotonic_now.checked_sub(timestamp) {
        Some(age) if age <= MAX_TIMESTAMP_AGE => instant_now.checked_sub(age),
        Some(_) => None,
        None if timestamp - monotonic_now <= Duration::from_millis(1) => Some(instant_now),
        None => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steps(seqs: &[u32]) -> (Vec<(u64, u64)>, u64) {
        let mut c = SequenceCounter::new();
        let v = seqs
            .iter()
            .map(|&s| {
                let st = c.observe(s);
                (st.sequence, st.dropped)
            })
            .collect();
        (v, c.dropped())
    }

    #[test]
    fn consecutive_frames_drop_nothing() {
        let (v, d) = steps(&[5, 6, 7, 8]);
        assert_eq!(v, [(5, 0), (6, 0), (7, 0), (8, 0)]);
        assert_eq!(d, 0);
    }

    #[test]
    fn gaps_count_dropped_frames() {
        let (v, d) = steps(&[0, 1, 4, 5, 15]);
        assert_eq!(v, [(0, 0), (1, 0), (4, 2), (5, 0), (15, 9)]);
        assert_eq!(d, 11);
    }

    #[test]
    fn wrap_around() {
        let (v, d) = steps(&[u32::MAX - 1, u32::MAX, 0, 2]);
        let base = u64::from(u32::MAX) - 1;
        assert_eq!(v, [(base, 0), (base + 1, 0), (base + 2, 0), (base + 4, 1)]);
        assert_eq!(d, 1);
    }

    #[test]
    fn repeats_and_restarts_drop_nothing() {
        let mut c = SequenceCounter::new();
        c.observe(100);
        assert_eq!(
            c.observe(100),
            SequenceStep {
                sequence: 100,
                dropped: 0
            }
        );
        assert_eq!(
            c.observe(0),
            SequenceStep {
                sequence: 101,
                dropped: 0
            }
        );
        assert_eq!(
            c.observe(1),
            SequenceStep {
                sequence: 102,
                dropped: 0
            }
        );
        assert_eq!((c.dropped(), c.restarts()), (0, 1));
    }

    #[test]
    fn timestamps_map_onto_instants() {
        let now = Instant::now();
        let mono = Duration::from_secs(1000);
        let ts = mono - Duration::from_millis(30);
        assert_eq!(
            monotonic_to_instant(ts, mono, now),
            Some(now - Duration::from_millis(30))
        );
        assert_eq!(monotonic_to_instant(mono, mono, now), Some(now));
        // Slightly ahead: clamped to now.
        assert_eq!(
            monotonic_to_instant(mono + Duration::from_micros(200), mono, now),
            Some(now)
        );
        // Far ahead, far behind, unset: not our clock.
        assert_eq!(
            monotonic_to_instant(mono + Duration::from_secs(1), mono, now),
            None
        );
        assert_eq!(
            monotonic_to_instant(Duration::from_secs(1), mono, now),
            None
        );
        assert_eq!(monotonic_to_instant(Duration::ZERO, mono, now), None);
    }
}
