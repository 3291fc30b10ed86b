//! Authenticated acoustic frames (issue 9, DESIGN 5.8): anyone with a modem on the band can transmit,
//! so with a mission's `[security] frame_key_file` every frame that crosses the water (a
//! [`BeaconPing`](crate::acoustic::BeaconPing) or an [`ErrorReport`](crate::acoustic::ErrorReport))
//! carries a tag, and its receiver checks the tag and the frame's freshness before believing it.
//!
//! **Format.** A sealed frame is the frame as [`crate::encode`] gives it, then a [`TAG_BYTES`]-byte tag:
//! the first 64 bits of HMAC-SHA-256 under the mission's 256-bit key over [`DOMAIN`], the sender's
//! modem address (one byte) and the frame's bytes. A frame cannot be altered, nor attributed to another
//! address, without the key. A sealed ping is at most [`crate::acoustic::MAX_PING_BYTES`] (32) for any
//! mission within ±167 km of its origin, under 81 m/s and 51 days long (`tests/codec.rs` checks the
//! bound); beyond, the beacon logs an error for each ping too long for a Micro-Modem rate-0 frame.
//!
//! **Freshness** ([`Freshness`]). A tag does not stop a recorded frame from being played again later. A
//! receiver keeps, per sender, the newest sequence number it accepted, and accepts a frame only if its
//! sequence number is newer (mod 2¹⁶, within half the range) and its own time (a ping's transmit time,
//! a report's estimate time) is within the window of the receiver's clock. What is left to an attacker
//! is a frame the receiver never heard, played within the window: for a ping that is a range too long
//! by the delay × the sound speed, which the localizer's innovation gate judges like any outlier.
//!
//! Frames between a vehicle and its own modem (a two-way range request, the range measured) never
//! cross the water and are not sealed; the bus they cross is guarded by Zenoh's access control.

use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::collections::BTreeMap;

/// Bytes of a frame's tag (64 bits).
pub const TAG_BYTES: usize = 8;

/// Bytes of a frame key (256 bits).
pub const KEY_BYTES: usize = 32;

/// What the tag is over before the address and the frame: a tag made for anything else never passes.
pub const DOMAIN: &[u8] = b"navstack acoustic frame v1";

/// A mission's frame key, ready to tag and check frames. Its `Debug` does not show the key.
#[derive(Clone)]
pub struct FrameKey {
    key: [u8; KEY_BYTES],
    /// HMAC-SHA-256 with the key's pads already hashed: each tag then costs two SHA-256 blocks.
    keyed: Hmac<Sha256>,
}

impl PartialEq for FrameKey {
    fn eq(&self, other: &Self) -> bool {
        self.key == other.key
    }
}

impl Eq for FrameKey {}

impl std::fmt::Debug for FrameKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FrameKey(..)")
    }
}

/// Why a key file's text is not a key.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 64 hexadecimal digits.
    #[error(
        "a frame key is {} hexadecimal digits on one line (`navstack keygen` writes one); found {found}",
        2 * KEY_BYTES
    )]
    Format {
        /// What was found instead.
        found: String,
    },
}

/// Why a sealed frame is refused.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FrameRejection {
    /// Too short to hold a tag, or the tag does not match (forged, altered, from another address, or
    /// sealed with another key).
    #[error("acoustic frame from modem address {from}: {reason}")]
    Unauthenticated {
        /// The sender's modem address, as received.
        from: u8,
        /// What is wrong.
        reason: &'static str,
    },
    /// Its sequence number is not newer than one already accepted from the sender: a replay.
    #[error(
        "acoustic frame {seq} from modem address {from}: replayed (frame {newest} from it was \
         accepted already)"
    )]
    Replayed {
        /// The sender's modem address.
        from: u8,
        /// The frame's sequence number.
        seq: u16,
        /// The newest accepted from the sender.
        newest: u16,
    },
    /// Its time is outside the window around the receiver's clock: an old frame played again, or one
    /// from a clock far off.
    #[error(
        "acoustic frame {seq} from modem address {from}: its time t = {frame_s} s is {off_s:.3} s \
         from the receiver's t = {now_s} s, outside the {window_s} s freshness window"
    )]
    OutOfWindow {
        /// The sender's modem address.
        from: u8,
        /// The frame's sequence number.
        seq: u16,
        /// The frame's time (s).
        frame_s: f64,
        /// The receiver's time (s).
        now_s: f64,
        /// |frame − receiver| (s).
        off_s: f64,
        /// The window (s).
        window_s: f64,
    },
}

impl FrameRejection {
    /// The counter this rejection goes in: `unauthenticated`, `replayed` or `out_of_window`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Unauthenticated { .. } => "unauthenticated",
            Self::Replayed { .. } => "replayed",
            Self::OutOfWindow { .. } => "out_of_window",
        }
    }
}

/// The key in a key file's text: 64 hexadecimal digits (surrounding white space ignored).
pub fn parse_key(text: &str) -> Result<[u8; KEY_BYTES], KeyError> {
    let text = text.trim();
    let bad = || KeyError::Format {
        found: if text.len() == 2 * KEY_BYTES {
            "a character that is not a hexadecimal digit".to_owned()
        } else {
            format!("{} characters", text.chars().count())
        },
    };
    if text.len() != 2 * KEY_BYTES || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad());
    }
    let mut key = [0u8; KEY_BYTES];
    for (i, byte) in key.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    Ok(key)
}

impl FrameKey {
    /// The key of these bytes.
    pub fn new(key: &[u8; KEY_BYTES]) -> Self {
        Self {
            key: *key,
            keyed: Hmac::<Sha256>::new_from_slice(key).expect("HMAC takes a key of any length"),
        }
    }

    /// The key of a key file's text ([`parse_key`]).
    pub fn parse(text: &str) -> Result<Self, KeyError> {
        parse_key(text).map(|key| Self::new(&key))
    }

    /// A key file's text for `key`: its 64 hexadecimal digits and a newline.
    pub fn text(key: &[u8; KEY_BYTES]) -> String {
        let mut text: String = key.iter().map(|b| format!("{b:02x}")).collect();
        text.push('\n');
        text
    }

    fn tag(&self, from: u8, frame: &[u8]) -> [u8; TAG_BYTES] {
        let mut mac = self.keyed.clone();
        mac.update(DOMAIN);
        mac.update(&[from]);
        mac.update(frame);
        let full = mac.finalize().into_bytes();
        let mut tag = [0u8; TAG_BYTES];
        tag.copy_from_slice(&full[..TAG_BYTES]);
        tag
    }

    /// `frame` (encoded) as sent by modem address `from`, with its tag appended.
    pub fn seal(&self, from: u8, mut frame: Vec<u8>) -> Vec<u8> {
        let tag = self.tag(from, &frame);
        frame.extend_from_slice(&tag);
        frame
    }

    /// The frame inside `sealed`, received from modem address `from`, if its tag is right (compared in
    /// constant time).
    pub fn open<'a>(&self, from: u8, sealed: &'a [u8]) -> Result<&'a [u8], FrameRejection> {
        let unauthenticated = |reason| FrameRejection::Unauthenticated { from, reason };
        let split = sealed
            .len()
            .checked_sub(TAG_BYTES)
            .filter(|n| *n > 0)
            .ok_or(unauthenticated("too short to hold a tag"))?;
        let (frame, tag) = sealed.split_at(split);
        let mut mac = self.keyed.clone();
        mac.update(DOMAIN);
        mac.update(&[from]);
        mac.update(frame);
        mac.verify_truncated_left(tag).map_err(|_| {
            unauthenticated("its tag does not match (forged, altered or sent from another address)")
        })?;
        Ok(frame)
    }
}

/// A receiver's freshness rule (module docs): per sender, the newest sequence number accepted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Freshness {
    window_ns: u64,
    newest: BTreeMap<u8, u16>,
}

impl Freshness {
    /// Frames within `window_ns` of the receiver's clock.
    pub fn new(window_ns: u64) -> Self {
        Self {
            window_ns,
            newest: BTreeMap::new(),
        }
    }

    /// Accepts frame `seq` of sender `from`, of time `frame_ns`, received at `now_ns`, if it is fresh:
    /// newer than every frame accepted from `from`, and within the window. Only an accepted frame
    /// counts as seen.
    pub fn accept(
        &mut self,
        from: u8,
        seq: u16,
        frame_ns: u64,
        now_ns: u64,
    ) -> Result<(), FrameRejection> {
        if let Some(&newest) = self.newest.get(&from) {
            // Newer mod 2^16: 1 ..= 32767 ahead.
            let ahead = seq.wrapping_sub(newest);
            if ahead == 0 || ahead >= 0x8000 {
                return Err(FrameRejection::Replayed { from, seq, newest });
            }
        }
        let off_ns = frame_ns.abs_diff(now_ns);
        if off_ns > self.window_ns {
            return Err(FrameRejection::OutOfWindow {
                from,
                seq,
                frame_s: crate::s_from_ns(frame_ns),
                now_s: crate::s_from_ns(now_ns),
                off_s: crate::s_from_ns(off_ns),
                window_s: crate::s_from_ns(self.window_ns),
            });
        }
        self.newest.insert(from, seq);
        Ok(())
    }

    /// Folds its state into a digest.
    pub fn digest(&self, digest: &mut crate::node::Digest) {
        for (from, seq) in &self.newest {
            digest.u64(u64::from(*from) << 16 | u64::from(*seq));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> FrameKey {
        FrameKey::parse(&"00112233445566778899aabbccddeeff".repeat(2)).unwrap()
    }

    #[test]
    fn a_sealed_frame_opens_only_unaltered_from_its_address_under_its_key() {
        let frame = vec![4, 0, 0, 1, 2, 3];
        let sealed = key().seal(0, frame.clone());
        assert_eq!(sealed.len(), frame.len() + TAG_BYTES);
        assert_eq!(key().open(0, &sealed).unwrap(), &frame[..]);
        // From another address.
        assert!(matches!(
            key().open(1, &sealed),
            Err(FrameRejection::Unauthenticated { from: 1, .. })
        ));
        // Any bit flipped, in the frame or the tag.
        for i in 0..sealed.len() {
            for bit in 0..8 {
                let mut altered = sealed.clone();
                altered[i] ^= 1 << bit;
                assert!(key().open(0, &altered).is_err(), "byte {i} bit {bit}");
            }
        }
        // Cut short, or no tag at all.
        assert!(key().open(0, &sealed[..sealed.len() - 1]).is_err());
        assert!(key().open(0, &frame).is_err());
        assert!(key().open(0, &sealed[..TAG_BYTES]).is_err());
        // Another key.
        let other = FrameKey::new(&[7; KEY_BYTES]);
        assert!(other.open(0, &sealed).is_err());
    }

    #[test]
    fn a_key_file_is_64_hex_digits() {
        let bytes: [u8; KEY_BYTES] = std::array::from_fn(|i| i as u8 * 7);
        let text = FrameKey::text(&bytes);
        assert_eq!(text.len(), 65);
        let a = FrameKey::parse(&text).unwrap();
        let b = FrameKey::new(&bytes);
        assert_eq!(a.seal(3, vec![1, 2]), b.seal(3, vec![1, 2]));
        for bad in ["", "00", &"g".repeat(64), &"0".repeat(63), &"0".repeat(66)] {
            let e = FrameKey::parse(bad).unwrap_err().to_string();
            assert!(e.contains("64 hexadecimal digits"), "{e}");
        }
        assert!(format!("{a:?}") == "FrameKey(..)", "the key is not shown");
    }

    #[test]
    fn freshness_refuses_replays_and_frames_outside_the_window() {
        let s = 1_000_000_000u64;
        let mut f = Freshness::new(10 * s);
        f.accept(0, 5, 50 * s, 51 * s).unwrap();
        // The same frame again, and an older one.
        assert!(matches!(
            f.accept(0, 5, 50 * s, 52 * s),
            Err(FrameRejection::Replayed {
                seq: 5,
                newest: 5,
                ..
            })
        ));
        assert_eq!(
            f.accept(0, 4, 40 * s, 52 * s).unwrap_err().kind(),
            "replayed"
        );
        // Another sender has its own numbers.
        f.accept(1, 5, 50 * s, 52 * s).unwrap();
        // Newer, but too old in time (a frame the receiver missed, played 20 s later).
        let e = f.accept(0, 6, 60 * s, 80 * s + 1).unwrap_err();
        assert_eq!(e.kind(), "out_of_window");
        assert!(e.to_string().contains("10 s freshness window"), "{e}");
        // A refused frame does not count as seen: the genuine one later passes.
        f.accept(0, 6, 60 * s, 61 * s).unwrap();
        // Sequence numbers wrap.
        let mut f = Freshness::new(10 * s);
        f.accept(0, u16::MAX, 0, 0).unwrap();
        f.accept(0, 0, 0, 0).unwrap();
        assert!(f.accept(0, u16::MAX, 0, 0).is_err());
    }
}
