//! Who published a bus message: the [`Origin`] every navstack publisher attaches (as the Zenoh
//! attachment) to every payload.
//!
//! The driver of the receiving process refuses a payload without one, from a sender that does not publish
//! on that key ([`crate::table::publisher_allowed`]), or with a sequence number it has already seen or
//! that is too old ([`SeqWindow`]). Sequence numbers count per key and per incarnation from 0: they are
//! also what the lockstep clock counts, so that each step hands a node exactly the messages published
//! before it, in publication order, whatever else arrives.
//!
//! An origin is a claim, not a proof: a session that knows the protocol can claim to be a member. That is
//! what an access-controlled, authenticated bus (DESIGN 5.8) rules out.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;

/// The attachment of every bus payload.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Origin {
    /// The publishing member's name (`world-sim`, `localizer-auv1`, …).
    pub sender: String,
    /// A number drawn when the publisher started: a restarted process is a new incarnation, whose
    /// sequence numbers start again from 0.
    pub incarnation: u64,
    /// The publication's number on this key for this incarnation, from 0.
    pub seq: u64,
}

impl Message for Origin {
    const NAME: &'static str = "Origin";
}

/// How far back out-of-order sequence numbers are still accepted on the wall clock.
pub const SEQ_WINDOW: u64 = 64;

/// How far ahead of the highest sequence number seen a new one may be (publications lost in between).
/// A stream's first number may be anything: a receiver may start in the middle of a run.
pub const MAX_JUMP: u64 = 1 << 20;

/// Duplicate and stale detection for one stream (one key, one sender incarnation): the highest sequence
/// number seen and a bitmap of the [`SEQ_WINDOW`] before it, as IPsec's anti-replay window.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SeqWindow {
    /// One more than the highest sequence number accepted (0: none yet).
    next: u64,
    /// Bit i set: `next - 1 - i` was accepted.
    seen: u64,
}

impl SeqWindow {
    /// Accepts `seq` if it is new and within the window; false for a duplicate, one too old, one more
    /// than [`MAX_JUMP`] ahead of the highest seen (no publisher skips that many: it would reset the
    /// window), or `u64::MAX` (never reached by counting from 0).
    pub fn accept(&mut self, seq: u64) -> bool {
        if seq == u64::MAX || (self.next > 0 && seq > (self.next - 1).saturating_add(MAX_JUMP)) {
            return false;
        }
        if seq >= self.next {
            let shift = seq - self.next + 1;
            self.seen = if shift >= 64 { 0 } else { self.seen << shift };
            self.seen |= 1;
            self.next = seq + 1;
            return true;
        }
        let age = self.next - 1 - seq;
        if age >= SEQ_WINDOW {
            return false;
        }
        let bit = 1u64 << age;
        if self.seen & bit != 0 {
            return false;
        }
        self.seen |= bit;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_window_takes_new_and_reordered_numbers_and_refuses_duplicates_and_old_ones() {
        let mut w = SeqWindow::default();
        assert!(w.accept(0));
        assert!(!w.accept(0), "duplicate");
        assert!(w.accept(2));
        assert!(w.accept(1), "late but within the window");
        assert!(!w.accept(1));
        assert!(w.accept(100));
        assert!(!w.accept(100 - SEQ_WINDOW), "too old to tell");
        assert!(w.accept(100 - SEQ_WINDOW + 1));
        assert!(w.accept(1000));
        assert!(!w.accept(999 - SEQ_WINDOW + 1 - 1));
        assert!(!w.accept(u64::MAX), "no overflow, no reset");
        assert!(!w.accept(1001 + MAX_JUMP), "too far ahead");
        assert!(w.accept(1000 + MAX_JUMP));
        assert!(!w.accept(1000), "the window moved on");
        let mut fresh = SeqWindow::default();
        assert!(fresh.accept(5_000_000), "a stream may be joined late");
        assert!(!fresh.accept(u64::MAX));
    }
}
