//! The codec gate: a version byte, then postcard 1.x.
//!
//! postcard is not self-describing: both sides must agree on the types, which is what [`WIRE_VERSION`]
//! guards. A change to any message's layout is a protocol change: bump the version (the golden vectors
//! in `tests/golden.rs` fail until you do and update them deliberately).

use serde::de::DeserializeOwned;
use serde::Serialize;

/// The version of every message layout in this crate.
pub const WIRE_VERSION: u8 = 6;

/// A type that crosses the wire. `NAME` appears in decode errors.
pub trait Message: Serialize + DeserializeOwned {
    /// The message's name, for errors and logs.
    const NAME: &'static str;

    /// Whether the values are possible (finite numbers, consistent times): what
    /// [`crate::node::decode_checked`] refuses beyond the encoding. Every value is possible by default.
    fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

/// Checks that every value is finite, naming the field.
pub fn finite(field: &str, values: &[f64]) -> Result<(), String> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(format!("`{field}` is {v}, expected a finite number")),
        None => Ok(()),
    }
}

/// Why bytes are not a valid message.
#[derive(Clone, Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    /// No bytes at all.
    #[error("{message}: empty payload (expected a version byte, then the message)")]
    Empty {
        /// The expected message type.
        message: &'static str,
    },
    /// Another protocol version.
    #[error("{message}: wire version {found}, but this build speaks version {expected}")]
    Version {
        /// The expected message type.
        message: &'static str,
        /// The version byte received.
        found: u8,
        /// [`WIRE_VERSION`].
        expected: u8,
    },
    /// The body does not decode as the message.
    #[error("{message}: malformed body: {reason}")]
    Malformed {
        /// The expected message type.
        message: &'static str,
        /// What postcard found wrong.
        reason: String,
    },
    /// The message decoded but bytes were left over.
    #[error("{message}: {extra} trailing byte(s) after the message")]
    Trailing {
        /// The expected message type.
        message: &'static str,
        /// How many bytes were left.
        extra: usize,
    },
}

/// Encodes `message` behind the version byte.
pub fn encode<T: Message>(message: &T) -> Vec<u8> {
    let mut out = vec![WIRE_VERSION];
    // Serialising our plain data types to a Vec cannot fail: no maps with non-string keys, no sequences
    // of unknown length.
    postcard::to_io(message, &mut out).expect("postcard encodes every wire type");
    out
}

/// Decodes a `T` from `bytes`: the version must be [`WIRE_VERSION`] and nothing may follow the message.
pub fn decode<T: Message>(bytes: &[u8]) -> Result<T, DecodeError> {
    let message = T::NAME;
    let (&version, body) = bytes.split_first().ok_or(DecodeError::Empty { message })?;
    if version != WIRE_VERSION {
        return Err(DecodeError::Version {
            message,
            found: version,
            expected: WIRE_VERSION,
        });
    }
    let (value, rest) =
        postcard::take_from_bytes::<T>(body).map_err(|e| DecodeError::Malformed {
            message,
            reason: e.to_string(),
        })?;
    if !rest.is_empty() {
        return Err(DecodeError::Trailing {
            message,
            extra: rest.len(),
        });
    }
    Ok(value)
}
