//! Every bus message as JSON, for people and other tools: what `navstack echo` prints, what the MCAP
//! recording holds, what `schemas/` describes (issue 8, DESIGN 5.7).
//!
//! The JSON of a message is its serde form (field names as in the Rust types and the README's protocol
//! table), except that an acoustic frame's bytes (`Transmit::frame`, `Reception::frame`) are given as
//! hex and decoded beside them ([`TransmitJson`], [`ReceptionJson`]). [`decode_json`] picks the type from
//! the key; [`schemas`] gives the JSON Schema of each type's JSON, and of the [`Line`] around it.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::acoustic::AcousticFrame;
use crate::channel::{ModemLink, Reception, Transmit};
use crate::codec::{decode, encode, DecodeError, Message};
use crate::keys::Key;
use crate::nav::{Estimate, PlannedPath, PlannerState};
use crate::node::NodeStatus;
use crate::origin::Origin;
use crate::sim::{Grant, Ready, Stop};
use crate::vehicle::{BeaconCommand, DeadReckoning, NavFix, Truth};
use crate::Header;

/// A [`Transmit`] as JSON: the frame in hex and decoded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TransmitJson {
    /// The message header.
    pub header: Header,
    /// The sender's modem address.
    pub from: u8,
    /// The frame's bytes, in lower-case hex.
    pub frame_hex: String,
    /// The frame, decoded (null if it does not decode: see `frame_error`).
    pub frame: Option<AcousticFrame>,
    /// Why the frame does not decode (null if it does).
    pub frame_error: Option<String>,
}

/// A [`Reception`] as JSON: the frame in hex and decoded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ReceptionJson {
    /// The message header (`t_ns`: when the channel delivered it).
    pub header: Header,
    /// The sender's modem address.
    pub from: u8,
    /// When the frame arrived at the receiver's transducer (ns).
    pub arrival_ns: u64,
    /// The frame's bytes, in lower-case hex.
    pub frame_hex: String,
    /// The frame, decoded (null if it does not decode: see `frame_error`).
    pub frame: Option<AcousticFrame>,
    /// Why the frame does not decode (null if it does).
    pub frame_error: Option<String>,
}

/// One sample of the bus as a line of JSON (`navstack echo`, the MCAP recording's JSON channels).
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
pub struct Line {
    /// The sample's key expression.
    pub key: String,
    /// The message type the key carries (`Estimate`, `Transmit`, …), a payload that does not decode
    /// included; null for a key that is not navstack's.
    #[serde(rename = "type")]
    pub type_name: Option<String>,
    /// The message header's time (ns; simulated time since the mission start in simulation, Unix time in
    /// the field), or the grant's time for a `Grant`; null for messages without one.
    pub t_ns: Option<u64>,
    /// The message header's per-stream sequence number; null for messages without a header.
    pub seq: Option<u64>,
    /// The publisher's origin attachment (null if it had none or it does not decode).
    pub origin: Option<Origin>,
    /// The message (null if it does not decode: see `error`).
    pub msg: Option<serde_json::Value>,
    /// Why the payload does not decode (null if it does).
    pub error: Option<String>,
    /// The payload in hex, when it does not decode (null otherwise), so that nothing is lost.
    pub payload_hex: Option<String>,
    /// How many samples of this stream (key, sender, incarnation) did not arrive before this one, as
    /// the origin's sequence numbers show (0 when none or unknown).
    pub missed_before: u64,
    /// Whether this stream's sample with this sequence number was seen before (the lockstep clock
    /// sends again what a stalled step may have lost).
    pub duplicate: bool,
}

impl Line {
    /// The line of one sample: its key, payload and attachment, counted in `tally` by its origin.
    pub fn of(key: &str, payload: &[u8], attachment: Option<&[u8]>, tally: &mut Tally) -> Self {
        let origin = attachment.and_then(|a| decode::<Origin>(a).ok());
        let (missed_before, duplicate) = match &origin {
            Some(o) => tally.count(key, o),
            None => {
                tally.received += 1;
                (0, false)
            }
        };
        let (type_name, t_ns, seq, msg, error, payload_hex) = match decode_json(key, payload) {
            Ok(d) => (
                Some(d.type_name.to_owned()),
                d.t_ns,
                d.seq,
                Some(d.json),
                None,
                None,
            ),
            Err(e) => (
                type_of_key(key).map(str::to_owned),
                None,
                None,
                None,
                Some(e.to_string()),
                Some(hex(payload)),
            ),
        };
        Line {
            key: key.to_owned(),
            type_name,
            t_ns,
            seq,
            origin,
            msg,
            error,
            payload_hex,
            missed_before,
            duplicate,
        }
    }
}

/// Lower-case hex of `bytes`.
pub fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(2 * bytes.len()), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

/// Why a sample has no JSON form.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum JsonError {
    /// The key is not one of the mission's.
    #[error("`{0}` is not a navstack key")]
    UnknownKey(String),
    /// The payload does not decode as the key's message.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The JSON is not the key's message (for [`encode_json`]).
    #[error("not a {type_name}: {reason}")]
    Json {
        /// The message type the key carries.
        type_name: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// The bytes of lower-case or upper-case `hex`.
pub fn unhex(hex: &str) -> Result<Vec<u8>, String> {
    let digits = hex.as_bytes();
    if digits.len() % 2 != 0 {
        return Err(format!("odd number of hex digits ({})", digits.len()));
    }
    let value = |d: u8| char::from(d).to_digit(16);
    digits
        .chunks(2)
        .enumerate()
        .map(|(i, pair)| match (value(pair[0]), value(pair[1])) {
            (Some(hi), Some(lo)) => Ok((hi * 16 + lo) as u8),
            _ => Err(format!("byte {i} is not two hex digits")),
        })
        .collect()
}

fn from_json<T: Message + for<'de> Deserialize<'de>>(
    json: &serde_json::Value,
) -> Result<T, JsonError> {
    T::deserialize(json).map_err(|e| JsonError::Json {
        type_name: T::NAME,
        reason: e.to_string(),
    })
}

/// The payload of the message `key` carries, from its JSON form ([`decode_json`]'s): the inverse of
/// [`decode_json`], exact to the byte (numbers are read back to the same `f64`; an acoustic frame is
/// taken from its `frame_hex`, the decoded `frame` beside it being for people).
pub fn encode_json(key: &str, json: &serde_json::Value) -> Result<Vec<u8>, JsonError> {
    let unknown = || JsonError::UnknownKey(key.to_owned());
    let mission = mission_of(key).ok_or_else(unknown)?;
    let parsed = crate::keys::parse(mission, key).ok_or_else(unknown)?;
    let frame_of = |type_name: &'static str, hex: &str| {
        unhex(hex).map_err(|reason| JsonError::Json {
            type_name,
            reason: format!("frame_hex: {reason}"),
        })
    };
    Ok(match parsed {
        Key::AcousticTx(_) => {
            let tx: TransmitJson =
                TransmitJson::deserialize(json).map_err(|e| JsonError::Json {
                    type_name: Transmit::NAME,
                    reason: e.to_string(),
                })?;
            encode(&Transmit {
                header: tx.header,
                from: tx.from,
                frame: frame_of(Transmit::NAME, &tx.frame_hex)?,
            })
        }
        Key::AcousticRx(_) => {
            let rx: ReceptionJson =
                ReceptionJson::deserialize(json).map_err(|e| JsonError::Json {
                    type_name: Reception::NAME,
                    reason: e.to_string(),
                })?;
            encode(&Reception {
                header: rx.header,
                from: rx.from,
                arrival_ns: rx.arrival_ns,
                frame: frame_of(Reception::NAME, &rx.frame_hex)?,
            })
        }
        Key::ModemLink(_) => encode(&from_json::<ModemLink>(json)?),
        Key::DeadReckoning(_) => encode(&from_json::<DeadReckoning>(json)?),
        Key::BeaconNav => encode(&from_json::<NavFix>(json)?),
        Key::BeaconCommand => encode(&from_json::<BeaconCommand>(json)?),
        Key::Truth(_) => encode(&from_json::<Truth>(json)?),
        Key::Estimate(_) => encode(&from_json::<Estimate>(json)?),
        Key::PlannerState => encode(&from_json::<PlannerState>(json)?),
        Key::PlannedPath => encode(&from_json::<PlannedPath>(json)?),
        Key::Status(_) => encode(&from_json::<NodeStatus>(json)?),
        Key::SimGrant(_) => encode(&from_json::<Grant>(json)?),
        Key::SimReady(_) => encode(&from_json::<Ready>(json)?),
        Key::SimStop => encode(&from_json::<Stop>(json)?),
        Key::Node(_) => return Err(unknown()),
    })
}

/// The name of the message type that `key` carries (None for a key that is not one of navstack's, or
/// a liveliness token's).
pub fn type_of(key: &Key<'_>) -> Option<&'static str> {
    Some(match key {
        Key::AcousticTx(_) => Transmit::NAME,
        Key::AcousticRx(_) => Reception::NAME,
        Key::ModemLink(_) => ModemLink::NAME,
        Key::DeadReckoning(_) => DeadReckoning::NAME,
        Key::BeaconNav => NavFix::NAME,
        Key::BeaconCommand => BeaconCommand::NAME,
        Key::Truth(_) => Truth::NAME,
        Key::Estimate(_) => Estimate::NAME,
        Key::PlannerState => PlannerState::NAME,
        Key::PlannedPath => PlannedPath::NAME,
        Key::SimGrant(_) => Grant::NAME,
        Key::SimReady(_) => Ready::NAME,
        Key::SimStop => Stop::NAME,
        Key::Status(_) => NodeStatus::NAME,
        Key::Node(_) => return None,
    })
}

/// The name of the message type that a concrete key of navstack carries (None for any other key).
pub fn type_of_key(key: &str) -> Option<&'static str> {
    let mission = mission_of(key)?;
    type_of(&crate::keys::parse(mission, key)?)
}

/// The mission of a navstack key (`navstack/<mission>/…`).
pub fn mission_of(key: &str) -> Option<&str> {
    key.strip_prefix("navstack/")?.split('/').next()
}

/// A decoded message: its type name, header time and sequence number where it has them, and its JSON.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded {
    /// The message type's name.
    pub type_name: &'static str,
    /// The header's time (or a grant's).
    pub t_ns: Option<u64>,
    /// The header's sequence number.
    pub seq: Option<u64>,
    /// The message as JSON.
    pub json: serde_json::Value,
}

fn with_header<T: Message + Serialize>(
    bytes: &[u8],
    header: impl Fn(&T) -> Header,
) -> Result<Decoded, JsonError> {
    let value: T = decode(bytes)?;
    let h = header(&value);
    Ok(Decoded {
        type_name: T::NAME,
        t_ns: Some(h.t_ns),
        seq: Some(h.seq),
        json: to_value(&value),
    })
}

fn to_value<T: Serialize>(value: &T) -> serde_json::Value {
    // Our message types are plain data with string keys: serde_json cannot fail on them.
    serde_json::to_value(value).expect("every wire type has a JSON form")
}

/// A frame's hex, and the frame decoded (a sealed one's tag is the last 16 hex digits: shown, not
/// checked, since checking needs the mission's key).
fn frame(bytes: &[u8]) -> (String, Option<AcousticFrame>, Option<String>) {
    match crate::acoustic::decode_frame(bytes) {
        Ok((f, _)) => (hex(bytes), Some(f), None),
        Err(e) => (hex(bytes), None, Some(e.to_string())),
    }
}

/// Decodes `payload` as the message `key` carries and gives its JSON form.
pub fn decode_json(key: &str, payload: &[u8]) -> Result<Decoded, JsonError> {
    let unknown = || JsonError::UnknownKey(key.to_owned());
    let mission = mission_of(key).ok_or_else(unknown)?;
    let parsed = crate::keys::parse(mission, key).ok_or_else(unknown)?;
    let plain = |name: &'static str, t_ns: Option<u64>, json: serde_json::Value| Decoded {
        type_name: name,
        t_ns,
        seq: None,
        json,
    };
    Ok(match parsed {
        Key::AcousticTx(_) => {
            let tx: Transmit = decode(payload)?;
            let (frame_hex, frame, frame_error) = frame(&tx.frame);
            Decoded {
                type_name: Transmit::NAME,
                t_ns: Some(tx.header.t_ns),
                seq: Some(tx.header.seq),
                json: to_value(&TransmitJson {
                    header: tx.header,
                    from: tx.from,
                    frame_hex,
                    frame,
                    frame_error,
                }),
            }
        }
        Key::AcousticRx(_) => {
            let rx: Reception = decode(payload)?;
            let (frame_hex, frame, frame_error) = frame(&rx.frame);
            Decoded {
                type_name: Reception::NAME,
                t_ns: Some(rx.header.t_ns),
                seq: Some(rx.header.seq),
                json: to_value(&ReceptionJson {
                    header: rx.header,
                    from: rx.from,
                    arrival_ns: rx.arrival_ns,
                    frame_hex,
                    frame,
                    frame_error,
                }),
            }
        }
        Key::ModemLink(_) => with_header(payload, |m: &ModemLink| m.header)?,
        Key::DeadReckoning(_) => with_header(payload, |m: &DeadReckoning| m.header)?,
        Key::BeaconNav => with_header(payload, |m: &NavFix| m.header)?,
        Key::BeaconCommand => with_header(payload, |m: &BeaconCommand| m.header)?,
        Key::Truth(_) => with_header(payload, |m: &Truth| m.header)?,
        Key::Estimate(_) => with_header(payload, |m: &Estimate| m.header)?,
        Key::PlannerState => with_header(payload, |m: &PlannerState| m.header)?,
        Key::PlannedPath => with_header(payload, |m: &PlannedPath| m.header)?,
        Key::Status(_) => with_header(payload, |m: &NodeStatus| m.header)?,
        Key::SimGrant(_) => {
            let g: Grant = decode(payload)?;
            plain(Grant::NAME, Some(g.t_ns), to_value(&g))
        }
        Key::SimReady(_) => plain(Ready::NAME, None, to_value(&decode::<Ready>(payload)?)),
        Key::SimStop => plain(Stop::NAME, None, to_value(&decode::<Stop>(payload)?)),
        Key::Node(_) => return Err(unknown()),
    })
}

/// The JSON Schema (draft 7, which Foxglove reads) of each message type's JSON form, by type name, and
/// of [`Line`] (as `Line`).
pub fn schemas() -> Vec<(&'static str, schemars::Schema)> {
    fn of<T: JsonSchema>() -> schemars::Schema {
        schemars::generate::SchemaSettings::draft07()
            .into_generator()
            .into_root_schema_for::<T>()
    }
    vec![
        (Transmit::NAME, of::<TransmitJson>()),
        (Reception::NAME, of::<ReceptionJson>()),
        (ModemLink::NAME, of::<ModemLink>()),
        (DeadReckoning::NAME, of::<DeadReckoning>()),
        (NavFix::NAME, of::<NavFix>()),
        (BeaconCommand::NAME, of::<BeaconCommand>()),
        (Truth::NAME, of::<Truth>()),
        (Estimate::NAME, of::<Estimate>()),
        (PlannerState::NAME, of::<PlannerState>()),
        (PlannedPath::NAME, of::<PlannedPath>()),
        (Grant::NAME, of::<Grant>()),
        (Ready::NAME, of::<Ready>()),
        (Stop::NAME, of::<Stop>()),
        (NodeStatus::NAME, of::<NodeStatus>()),
        (Origin::NAME, of::<Origin>()),
        (AcousticFrame::NAME, of::<AcousticFrame>()),
        ("Line", of::<Line>()),
    ]
}

/// Tallies one subscriber's view of the bus by the origins' sequence numbers: per stream (key, sender,
/// incarnation), how many arrived, how many it never got (gaps), and how many came twice (the lockstep
/// clock's re-sends).
#[derive(Clone, Debug, Default)]
pub struct Tally {
    streams: std::collections::BTreeMap<(String, String, u64), Stream>,
    /// Samples seen.
    pub received: u64,
    /// Samples seen twice.
    pub duplicates: u64,
}

#[derive(Clone, Debug, Default)]
struct Stream {
    window: crate::origin::SeqWindow,
    next: u64,
    missed: u64,
}

impl Tally {
    /// Counts a sample of `key` with `origin`: returns how many of its stream were missed just before
    /// it (0 for the first of a stream: what came before the subscriber started is not missed), and
    /// whether it is a duplicate.
    pub fn count(&mut self, key: &str, origin: &Origin) -> (u64, bool) {
        self.received += 1;
        let stream_key = (key.to_owned(), origin.sender.clone(), origin.incarnation);
        let first = !self.streams.contains_key(&stream_key);
        let s = self.streams.entry(stream_key).or_default();
        if first {
            s.next = origin.seq;
        }
        if !s.window.accept(origin.seq) {
            self.duplicates += 1;
            return (0, true);
        }
        if origin.seq >= s.next {
            let gap = origin.seq - s.next;
            s.missed += gap;
            s.next = origin.seq + 1;
            (gap, false)
        } else {
            // A late one, within the window: it fills a gap counted before.
            s.missed = s.missed.saturating_sub(1);
            (0, false)
        }
    }

    /// Samples never received, over every stream (between the first and the last seen of each).
    pub fn missed(&self) -> u64 {
        self.streams.values().map(|s| s.missed).sum()
    }

    /// How many streams were seen.
    pub fn streams(&self) -> usize {
        self.streams.len()
    }

    /// The streams with gaps: (key, sender, missed).
    pub fn gaps(&self) -> Vec<(String, String, u64)> {
        self.streams
            .iter()
            .filter(|(_, s)| s.missed > 0)
            .map(|((k, sender, _), s)| (k.clone(), sender.clone(), s.missed))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acoustic::BeaconPing;
    use crate::encode;

    fn origin(seq: u64) -> Origin {
        Origin {
            sender: "world-sim".into(),
            incarnation: 7,
            seq,
        }
    }

    #[test]
    fn a_transmission_decodes_with_its_frame_inside() {
        let ping = AcousticFrame::Ping(BeaconPing {
            beacon: 0,
            seq: 3,
            tx_time_us: 60_500_000,
            position_cm: [1234, -5678],
            velocity_cm_s: [150, -20],
        });
        let tx = Transmit {
            header: Header { t_ns: 60, seq: 3 },
            from: 0,
            frame: encode(&ping),
        };
        let d = decode_json("navstack/default/acoustic/tx/beacon", &encode(&tx)).unwrap();
        assert_eq!(d.type_name, "Transmit");
        assert_eq!((d.t_ns, d.seq), (Some(60), Some(3)));
        assert_eq!(d.json["frame"]["Ping"]["position_cm"][1], -5678);
        assert_eq!(d.json["frame_hex"], hex(&encode(&ping)));
        assert!(d.json["frame_error"].is_null());
    }

    #[test]
    fn a_frame_that_does_not_decode_is_shown_in_hex_with_why() {
        let tx = Transmit {
            header: Header { t_ns: 1, seq: 0 },
            from: 2,
            frame: vec![9, 1, 2],
        };
        let d = decode_json("navstack/m/acoustic/tx/auv1", &encode(&tx)).unwrap();
        assert_eq!(d.json["frame_hex"], "090102");
        assert!(d.json["frame"].is_null());
        assert!(d.json["frame_error"]
            .as_str()
            .unwrap()
            .contains("wire version 9"));
    }

    #[test]
    fn the_key_picks_the_type_and_a_bad_payload_or_key_is_named() {
        let e = Estimate {
            header: Header { t_ns: 5, seq: 1 },
            position_m: [1.5, 2.0],
            covariance_m2: [1.0, 0.0, 1.0],
            ranges_accepted: 4,
            ranges_rejected: 0,
        };
        let d = decode_json("navstack/m/auv/auv1/estimate", &encode(&e)).unwrap();
        assert_eq!(d.type_name, "Estimate");
        assert_eq!(d.json["position_m"][0], 1.5);
        // The same bytes on a key of another type do not pass for it.
        assert!(matches!(
            decode_json("navstack/m/vehicle/beacon/nav", &encode(&e)),
            Err(JsonError::Decode(_))
        ));
        assert!(matches!(
            decode_json("navstack/m/nothing/here", &encode(&e)),
            Err(JsonError::UnknownKey(_))
        ));
        assert!(matches!(
            decode_json("elsewhere/m/auv/auv1/estimate", &encode(&e)),
            Err(JsonError::UnknownKey(_))
        ));
    }

    #[test]
    fn the_tally_counts_gaps_late_fills_and_duplicates_per_stream() {
        let mut t = Tally::default();
        // The first seen starts the stream: what came before is not missed.
        assert_eq!(t.count("k", &origin(10)), (0, false));
        assert_eq!(t.count("k", &origin(11)), (0, false));
        assert_eq!(t.count("k", &origin(14)), (2, false));
        assert_eq!(t.missed(), 2);
        // 12 comes late: one fewer missed. 11 again is a re-send.
        assert_eq!(t.count("k", &origin(12)), (0, false));
        assert_eq!(t.count("k", &origin(11)), (0, true));
        assert_eq!(t.missed(), 1);
        // Another key, or a new incarnation, is another stream.
        assert_eq!(t.count("other", &origin(100)), (0, false));
        let restarted = Origin {
            incarnation: 8,
            ..origin(0)
        };
        assert_eq!(t.count("k", &restarted), (0, false));
        assert_eq!((t.received, t.duplicates, t.streams()), (7, 1, 3));
        assert_eq!(t.gaps(), vec![("k".into(), "world-sim".into(), 1)]);
    }

    #[test]
    fn json_text_gives_back_the_exact_payload() {
        // Floats whose shortest decimal form is long: printed and read back, each must be the same f64.
        let awkward = [
            0.1 + 0.2,
            1.0 / 3.0,
            -2.2250738585072014e-308,
            5e-324,
            1e308,
            123456.78901234567,
        ];
        let e = Estimate {
            header: Header {
                t_ns: 94_025_896,
                seq: 0,
            },
            position_m: [awkward[0], awkward[1]],
            covariance_m2: [awkward[2], awkward[3], awkward[4]],
            ranges_accepted: 1,
            ranges_rejected: u32::MAX,
        };
        let ping = AcousticFrame::Ping(BeaconPing {
            beacon: 0,
            seq: u16::MAX,
            tx_time_us: u64::MAX,
            position_cm: [i32::MIN, i32::MAX],
            velocity_cm_s: [-1, 1],
        });
        let rx = Reception {
            header: Header { t_ns: 7, seq: 8 },
            from: 0,
            arrival_ns: 6,
            frame: encode(&ping),
        };
        // A frame that does not decode travels as its hex all the same.
        let odd = Transmit {
            header: Header { t_ns: 1, seq: 2 },
            from: 3,
            frame: vec![0xde, 0xad],
        };
        for (key, payload) in [
            ("navstack/m/auv/auv1/estimate", encode(&e)),
            ("navstack/m/acoustic/rx/auv1", encode(&rx)),
            ("navstack/m/acoustic/tx/auv1", encode(&odd)),
        ] {
            let text = serde_json::to_string(&decode_json(key, &payload).unwrap().json).unwrap();
            let json: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(encode_json(key, &json).unwrap(), payload, "{text}");
        }
        // What is not the key's message is refused, naming the type and the field.
        let json = decode_json("navstack/m/auv/auv1/estimate", &encode(&e))
            .unwrap()
            .json;
        let err = encode_json("navstack/m/vehicle/beacon/nav", &json).unwrap_err();
        assert!(err.to_string().starts_with("not a NavFix"), "{err}");
        let mut bad = decode_json("navstack/m/acoustic/rx/auv1", &encode(&rx))
            .unwrap()
            .json;
        bad["frame_hex"] = "0g".into();
        let err = encode_json("navstack/m/acoustic/rx/auv1", &bad).unwrap_err();
        assert!(err.to_string().contains("frame_hex: byte 0"), "{err}");
        assert_eq!(unhex("00fFa0").unwrap(), vec![0, 255, 160]);
        assert!(unhex("abc").unwrap_err().contains("odd"));
        assert!(unhex("é0").is_err());
    }
}
