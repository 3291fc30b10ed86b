//! The properties of `wire`'s decoders, asserted on any input: what the fuzz targets
//! (`fuzz/fuzz_targets/`) and the stable fallback (`crates/wire/tests/fuzz_inputs.rs`) both run. Each
//! `check_*` returns normally when every property holds and panics, saying which, when one does not.
//!
//! Written against wire's public API only; the same file is compiled into the fuzz crate
//! (`fuzz/src/lib.rs`) and into wire's test by `#[path]`, so it uses nothing but `wire`, `serde_json`
//! (a dependency of wire) and std.

#![allow(dead_code)]

use wire::acoustic::AcousticFrame;
use wire::channel::{ModemLink, Reception, Transmit};
use wire::codec::{DecodeError, Message, WIRE_VERSION};
use wire::json::{self, JsonError};
use wire::keys::{self, Key};
use wire::nav::{Estimate, PlannedPath, PlannerState};
use wire::node::{decode_checked, NodeStatus, Refusal};
use wire::origin::Origin;
use wire::sim::{Grant, Ready, Stop};
use wire::vehicle::{BeaconCommand, DeadReckoning, NavFix, Truth};
use wire::{decode, encode, peek_header, Header};

/// A message type the checks know: what [`peek_header`] must find at its front, where it has a header.
pub trait Checked: Message + std::fmt::Debug {
    /// The header at the front of its encoding, if the type starts with one.
    fn header(&self) -> Option<Header> {
        None
    }
}

macro_rules! with_header {
    ($($t:ty),* $(,)?) => {
        $(impl Checked for $t {
            fn header(&self) -> Option<Header> {
                Some(self.header)
            }
        })*
    };
}

with_header!(
    Transmit,
    Reception,
    ModemLink,
    DeadReckoning,
    NavFix,
    BeaconCommand,
    Truth,
    Estimate,
    PlannerState,
    PlannedPath,
    NodeStatus,
);

impl Checked for Grant {}
impl Checked for Ready {}
impl Checked for Stop {}
impl Checked for Origin {}
impl Checked for AcousticFrame {}

/// Short hex of `bytes` for failure messages.
pub fn hex(bytes: &[u8]) -> String {
    json::hex(bytes)
}

fn error_message_name(e: &DecodeError) -> &'static str {
    match e {
        DecodeError::Empty { message }
        | DecodeError::Version { message, .. }
        | DecodeError::Malformed { message, .. }
        | DecodeError::Trailing { message, .. } => message,
    }
}

/// The codec gate on any bytes, as a `T`:
///
/// - a refusal is an `Err` that names `T` and says what is wrong, consistent with the bytes (empty, the
///   version byte found, a malformed body, how many trailing bytes; the bytes before the trailing ones
///   decode), and `decode_checked` refuses the same way;
/// - a decoded value re-encodes to the canonical bytes: no longer than the input and equal to it unless
///   the input had over-long varints (postcard accepts those), which decode again to the same
///   encoding; a message with a header has it where [`peek_header`] looks; `decode_checked` accepts it
///   exactly when [`Message::check`] does, and refuses it with `check`'s non-empty reason otherwise.
///
/// Returns the decoded value, if any, for further checks.
pub fn check_codec<T: Checked>(data: &[u8]) -> Option<T> {
    let name = T::NAME;
    let decoded = decode::<T>(data);
    let checked = decode_checked::<T>(data);
    match decoded {
        Err(e) => {
            let shown = e.to_string();
            assert!(
                shown.starts_with(name) && shown.len() > name.len() + 2,
                "{name}: the refusal {shown:?} does not name the type and the fault"
            );
            assert_eq!(error_message_name(&e), name, "{name}: {e:?}");
            match &e {
                DecodeError::Empty { .. } => {
                    assert!(data.is_empty(), "{name}: Empty for {}", hex(data))
                }
                DecodeError::Version {
                    found, expected, ..
                } => {
                    assert_eq!(Some(found), data.first(), "{name}: {e:?}");
                    assert_ne!(*found, WIRE_VERSION, "{name}: {e:?}");
                    assert_eq!(*expected, WIRE_VERSION, "{name}: {e:?}");
                }
                DecodeError::Malformed { reason, .. } => {
                    assert_eq!(data.first(), Some(&WIRE_VERSION), "{name}: {e:?}");
                    assert!(
                        !reason.trim().is_empty(),
                        "{name}: a malformed body without a reason"
                    );
                }
                DecodeError::Trailing { extra, .. } => {
                    assert!(
                        *extra > 0 && *extra < data.len(),
                        "{name}: {extra} trailing of {} bytes",
                        data.len()
                    );
                    let head = &data[..data.len() - extra];
                    assert!(
                        decode::<T>(head).is_ok(),
                        "{name}: {} trailing bytes, but the {} before them do not decode: {}",
                        extra,
                        head.len(),
                        hex(data)
                    );
                }
            }
            match checked {
                Err(refusal) => assert_eq!(
                    refusal,
                    Refusal::Decode(e.clone()),
                    "{name}: decode_checked refuses differently from decode"
                ),
                Ok(v) => panic!("{name}: decode refuses ({e}) but decode_checked accepts {v:?}"),
            }
            None
        }
        Ok(value) => {
            let canon = encode(&value);
            assert!(
                canon.len() < data.len() || canon == data,
                "{name}: {} decodes to {value:?}, which encodes to {} (not the input, and not shorter)",
                hex(data),
                hex(&canon)
            );
            let again: T = decode(&canon).unwrap_or_else(|e| {
                panic!(
                    "{name}: the encoding {} of {value:?} does not decode: {e}",
                    hex(&canon)
                )
            });
            assert_eq!(
                encode(&again),
                canon,
                "{name}: decode(encode(x)) is not x: {value:?} became {again:?}"
            );
            if let Some(h) = value.header() {
                assert_eq!(
                    peek_header(data),
                    Some(h),
                    "{name}: peek_header of {}",
                    hex(data)
                );
                assert_eq!(
                    peek_header(&canon),
                    Some(h),
                    "{name}: peek_header of {}",
                    hex(&canon)
                );
            }
            match value.check() {
                Ok(()) => assert!(
                    checked.is_ok(),
                    "{name}: check passes but decode_checked refuses: {checked:?}"
                ),
                Err(reason) => {
                    assert!(
                        !reason.trim().is_empty(),
                        "{name}: check refuses without a reason"
                    );
                    let refusal = checked.expect_err("check refuses but decode_checked accepts");
                    assert!(
                        refusal.to_string().starts_with(name),
                        "{name}: the refusal {refusal} does not name the type"
                    );
                    assert_eq!(
                        refusal,
                        Refusal::Invalid {
                            message: name,
                            reason
                        },
                        "{name}"
                    );
                }
            }
            Some(value)
        }
    }
}

/// Acoustic frames: the codec gate's properties, and a decoded frame's canonical encoding fits the modem
/// frame of its kind (a ping ≤ 32 bytes, the rest ≤ 64), so it passes `Transmit::check` and a
/// `Transmit` carrying it decodes to it again through the JSON form.
pub fn check_acoustic_frame(data: &[u8]) {
    let Some(frame) = check_codec::<AcousticFrame>(data) else {
        return;
    };
    let canon = encode(&frame);
    assert!(
        canon.len() <= frame.max_bytes(),
        "{frame:?} takes {} bytes, more than its modem frame's {}",
        canon.len(),
        frame.max_bytes()
    );
    let tx = Transmit {
        header: Header { t_ns: 1, seq: 2 },
        from: 3,
        frame: canon.clone(),
    };
    assert_eq!(tx.check(), Ok(()), "a Transmit of {frame:?}");
    let key = keys::acoustic_tx("m", "beacon");
    let d = json::decode_json(&key, &encode(&tx)).expect("a Transmit decodes as JSON");
    let inner: AcousticFrame = serde_json::from_value(d.json["frame"].clone())
        .unwrap_or_else(|e| panic!("the JSON of {frame:?} does not read back: {e}: {}", d.json));
    assert_eq!(inner, frame, "the frame through its JSON form");
    assert!(d.json["frame_error"].is_null(), "{}", d.json);
}

// ----- the codec gate, per type -----

/// [`check_codec`] as each bus message type, by name: what the `codec_*` targets run.
pub fn check_codec_named(target: &str, data: &[u8]) {
    match target {
        "codec_transmit" => drop(check_codec::<Transmit>(data)),
        "codec_reception" => drop(check_codec::<Reception>(data)),
        "codec_modem_link" => drop(check_codec::<ModemLink>(data)),
        "codec_dead_reckoning" => drop(check_codec::<DeadReckoning>(data)),
        "codec_nav_fix" => drop(check_codec::<NavFix>(data)),
        "codec_beacon_command" => drop(check_codec::<BeaconCommand>(data)),
        "codec_truth" => drop(check_codec::<Truth>(data)),
        "codec_estimate" => drop(check_codec::<Estimate>(data)),
        "codec_planner_state" => drop(check_codec::<PlannerState>(data)),
        "codec_planned_path" => drop(check_codec::<PlannedPath>(data)),
        "codec_grant" => drop(check_codec::<Grant>(data)),
        "codec_ready" => drop(check_codec::<Ready>(data)),
        "codec_stop" => drop(check_codec::<Stop>(data)),
        "codec_node_status" => drop(check_codec::<NodeStatus>(data)),
        "codec_origin" => drop(check_codec::<Origin>(data)),
        "acoustic_frame" => check_acoustic_frame(data),
        other => panic!("no codec target {other}"),
    }
}

/// Every `codec_*` target and the message type it decodes.
pub const CODEC_TARGETS: &[(&str, &str)] = &[
    ("codec_transmit", "Transmit"),
    ("codec_reception", "Reception"),
    ("codec_modem_link", "ModemLink"),
    ("codec_dead_reckoning", "DeadReckoning"),
    ("codec_nav_fix", "NavFix"),
    ("codec_beacon_command", "BeaconCommand"),
    ("codec_truth", "Truth"),
    ("codec_estimate", "Estimate"),
    ("codec_planner_state", "PlannerState"),
    ("codec_planned_path", "PlannedPath"),
    ("codec_grant", "Grant"),
    ("codec_ready", "Ready"),
    ("codec_stop", "Stop"),
    ("codec_node_status", "NodeStatus"),
    ("codec_origin", "Origin"),
    ("acoustic_frame", "AcousticFrame"),
];

// ----- JSON -----

/// The mission the JSON and key targets' keys belong to.
pub const MISSION: &str = "m";

/// One key of every kind the mission has (and two that are not navstack's), for seeds and for the
/// stable tests.
pub fn mission_keys() -> Vec<String> {
    let m = MISSION;
    vec![
        keys::acoustic_tx(m, "beacon"),
        keys::acoustic_rx(m, "auv1"),
        keys::modem_link(m, "beacon"),
        keys::dead_reckoning(m, "auv1"),
        keys::beacon_nav(m),
        keys::beacon_command(m),
        keys::truth(m, "auv1"),
        keys::estimate(m, "auv1"),
        keys::planner_state(m),
        keys::planned_path(m),
        keys::sim_grant(m, "world-sim"),
        keys::sim_ready(m, "localizer-auv1"),
        keys::sim_stop(m),
        keys::status(m, "beacon-planner"),
        keys::node(m, "world-sim"),
    ]
}

/// A JSON target's input: the key up to the first `\n`, then the payload (bytes for `json_decode`, JSON
/// text for `json_encode`). `None` when the key is not UTF-8 or there is no `\n`.
pub fn split_key(data: &[u8]) -> Option<(&str, &[u8])> {
    let nl = data.iter().position(|&b| b == b'\n')?;
    let key = std::str::from_utf8(&data[..nl]).ok()?;
    Some((key, &data[nl + 1..]))
}

/// Whether an `encode_json` refusal is the one documented limit of the JSON form: a float that is not
/// finite has no JSON number, so serde_json writes `null` and reading it back as an `f64` fails.
fn is_non_finite_limit(e: &JsonError) -> bool {
    matches!(e, JsonError::Json { reason, .. } if reason.contains("invalid type: null, expected f64"))
}

/// `decode_json(key, payload)` on any key and payload:
///
/// - an unknown key is refused as `UnknownKey` naming it, exactly when [`json::type_of_key`] knows no
///   type for it; a payload that does not decode is refused with the decode error of the key's type;
/// - a decoded message has the key's type name, the header [`peek_header`] finds, and JSON whose text
///   reads back to the same value and which `encode_json` turns back into the canonical payload (no
///   longer than the input, equal to it unless it had over-long varints), whose JSON is the same again;
///   the one exception allowed is a float that is not finite, which JSON cannot carry;
/// - [`json::Line::of`] agrees (an error and the payload's hex exactly when decode_json refuses).
pub fn check_json_decode(key: &str, payload: &[u8]) {
    let type_name = json::type_of_key(key);
    let result = json::decode_json(key, payload);
    let mut tally = json::Tally::default();
    let line = json::Line::of(key, payload, None, &mut tally);
    assert_eq!(
        line.type_name.as_deref(),
        type_name,
        "Line::of({key:?}) type"
    );
    match result {
        Err(JsonError::UnknownKey(k)) => {
            assert_eq!(k, key);
            assert_eq!(
                type_name, None,
                "{key:?} has a type but is refused as unknown"
            );
            let shown = JsonError::UnknownKey(k).to_string();
            assert!(shown.contains(key), "{shown}");
            assert!(line.error.is_some() && line.msg.is_none());
            assert_eq!(line.payload_hex.as_deref(), Some(hex(payload).as_str()));
        }
        Err(JsonError::Decode(e)) => {
            let name =
                type_name.unwrap_or_else(|| panic!("{key:?}: a decode error for no type: {e}"));
            assert_eq!(error_message_name(&e), name, "{key:?}: {e}");
            assert!(e.to_string().starts_with(name), "{e}");
            assert_eq!(line.error, Some(e.to_string()));
            assert_eq!(line.payload_hex.as_deref(), Some(hex(payload).as_str()));
        }
        Err(e @ JsonError::Json { .. }) => panic!("decode_json({key:?}) gave a JSON error: {e}"),
        Ok(d) => {
            assert_eq!(Some(d.type_name), type_name, "{key:?}");
            assert!(d.json.is_object(), "{key:?}: {}", d.json);
            assert_eq!(line.msg.as_ref(), Some(&d.json));
            assert!(line.error.is_none() && line.payload_hex.is_none());
            if let Some(seq) = d.seq {
                let t_ns = d.t_ns.expect("a sequence number without a time");
                assert_eq!(peek_header(payload), Some(Header { t_ns, seq }), "{key:?}");
            }
            let text = serde_json::to_string(&d.json).expect("JSON text");
            let back: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| {
                panic!("{key:?}: its JSON text does not read back: {e}: {text}")
            });
            assert_eq!(back, d.json, "{key:?}: JSON text round trip");
            match json::encode_json(key, &back) {
                Ok(bytes) => {
                    assert!(
                        bytes.len() < payload.len() || bytes == payload,
                        "{key:?}: {} gives JSON {text} that encodes to {}",
                        hex(payload),
                        hex(&bytes)
                    );
                    let again = json::decode_json(key, &bytes).unwrap_or_else(|e| {
                        panic!(
                            "{key:?}: encode_json gave {} that does not decode: {e}",
                            hex(&bytes)
                        )
                    });
                    assert_eq!(again.json, d.json, "{key:?}: JSON → bytes → JSON");
                }
                Err(e) => assert!(
                    is_non_finite_limit(&e),
                    "{key:?}: the JSON of {} does not encode back: {e}: {text}",
                    hex(payload)
                ),
            }
        }
    }
}

/// `encode_json(key, value)` on any key and any JSON text: never a panic; an unknown key is refused
/// exactly when [`json::type_of_key`] knows no type; JSON that is not the key's message is refused as
/// `Json` naming the key's type; what it does encode decodes as the key's message, and is canonical:
/// its JSON encodes back to the very same bytes.
pub fn check_json_encode(key: &str, text: &[u8]) {
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(text) else {
        return;
    };
    let type_name = json::type_of_key(key);
    match json::encode_json(key, &value) {
        Err(JsonError::UnknownKey(k)) => {
            assert_eq!(k, key);
            assert_eq!(
                type_name, None,
                "{key:?} has a type but is refused as unknown"
            );
        }
        Err(e @ JsonError::Json { .. }) => {
            let JsonError::Json {
                type_name: t,
                reason,
            } = &e
            else {
                unreachable!()
            };
            assert_eq!(Some(*t), type_name, "{key:?}: {e}");
            assert!(
                !reason.trim().is_empty(),
                "{key:?}: a refusal without a reason"
            );
            assert!(e.to_string().starts_with(&format!("not a {t}")), "{e}");
        }
        Err(e @ JsonError::Decode(_)) => panic!("encode_json({key:?}) gave a decode error: {e}"),
        Ok(bytes) => {
            assert!(
                type_name.is_some(),
                "{key:?}: encoded for a key with no type"
            );
            let d = json::decode_json(key, &bytes).unwrap_or_else(|e| {
                panic!(
                    "{key:?}: encode_json of {value} gave {} that does not decode: {e}",
                    hex(&bytes)
                )
            });
            let again = json::encode_json(key, &d.json).unwrap_or_else(|e| {
                panic!(
                    "{key:?}: the JSON {} of encode_json's bytes does not encode: {e}",
                    d.json
                )
            });
            assert_eq!(
                again, bytes,
                "{key:?}: encode_json is not canonical for {value} (JSON {})",
                d.json
            );
        }
    }
}

// ----- key expressions -----

/// The key a parsed [`Key`] stands for, rebuilt with `wire::keys`' builders.
pub fn rebuild(mission: &str, key: &Key<'_>) -> String {
    match *key {
        Key::AcousticTx(n) => keys::acoustic_tx(mission, n),
        Key::AcousticRx(n) => keys::acoustic_rx(mission, n),
        Key::ModemLink(n) => keys::modem_link(mission, n),
        Key::DeadReckoning(a) => keys::dead_reckoning(mission, a),
        Key::BeaconNav => keys::beacon_nav(mission),
        Key::BeaconCommand => keys::beacon_command(mission),
        Key::Truth(n) => keys::truth(mission, n),
        Key::Estimate(a) => keys::estimate(mission, a),
        Key::PlannerState => keys::planner_state(mission),
        Key::PlannedPath => keys::planned_path(mission),
        Key::SimGrant(m) => keys::sim_grant(mission, m),
        Key::SimReady(m) => keys::sim_ready(mission, m),
        Key::SimStop => keys::sim_stop(mission),
        Key::Node(n) => keys::node(mission, n),
        Key::Status(m) => keys::status(mission, m),
    }
}

/// `keys::parse` on any text, for its own mission ([`json::mission_of`]) and for [`MISSION`]: a key it
/// parses is exactly the key its builder makes from the parts (so parsing loses nothing and accepts
/// nothing the builders would not write), with no empty or wildcard chunk.
pub fn check_keys(data: &[u8]) {
    let Ok(key) = std::str::from_utf8(data) else {
        return;
    };
    let missions = [json::mission_of(key), Some(MISSION)];
    for mission in missions.into_iter().flatten() {
        let Some(parsed) = keys::parse(mission, key) else {
            continue;
        };
        assert_eq!(
            rebuild(mission, &parsed),
            key,
            "keys::parse({mission:?}, {key:?}) = {parsed:?}"
        );
        let after = &key[format!("navstack/{mission}/").len()..];
        assert!(
            after
                .split('/')
                .all(|c| !c.is_empty() && !c.contains('*') && !c.contains('$')),
            "{key:?} parsed with an empty or wildcard chunk"
        );
        if json::mission_of(key) == Some(mission) {
            assert_eq!(
                json::type_of_key(key).is_some(),
                !matches!(parsed, Key::Node(_)),
                "{key:?}: a message type exactly for the keys that are not liveliness tokens"
            );
        }
    }
}

// ----- authenticated acoustic frames (wire::auth, issue 9 item 2) -----

/// The key of the authenticated golden vectors (`tests/golden.rs`, `sealed_frames`): bytes 00 01 … 1f.
pub fn auth_key() -> &'static wire::auth::FrameKey {
    static KEY: std::sync::OnceLock<wire::auth::FrameKey> = std::sync::OnceLock::new();
    KEY.get_or_init(|| wire::auth::FrameKey::new(&std::array::from_fn(|i| i as u8)))
}

/// Sealed frames on any bytes, input `<sender's modem address><received bytes>`, under the golden
/// vectors' key:
///
/// - `decode_frame` (what carries frames without believing them) agrees with the codec gate: a frame,
///   untagged exactly when the bytes decode whole, tagged exactly when they decode but for
///   `TAG_BYTES` trailing bytes; else the gate's own error;
/// - `open` refuses as `Unauthenticated`, naming the sender's address and why, unless the bytes are
///   that sender's frame sealed under the key, which it gives back exactly (and sealing it again gives
///   the same bytes);
/// - `seal` then `open` gives the frame back; the tag binds the address (another sender's `open`
///   refuses) and every byte (one byte changed, or the last dropped, is refused);
/// - a sealed ping stays within a Micro-Modem rate-0 frame (32 bytes) for any position within ±167 km,
///   transmit time below 2^42 µs (50.9 days) and speed below 81.9 m/s, whatever its sequence number.
pub fn check_frame_auth(data: &[u8]) {
    use wire::auth::{FrameRejection, TAG_BYTES};
    let Some((&from, bytes)) = data.split_first() else {
        return;
    };
    let key = auth_key();

    match (
        wire::acoustic::decode_frame(bytes),
        decode::<AcousticFrame>(bytes),
    ) {
        (Ok((frame, false)), whole) => assert_eq!(whole, Ok(frame), "{}", hex(bytes)),
        (Ok((frame, true)), whole) => {
            assert!(
                matches!(whole, Err(DecodeError::Trailing { extra, .. }) if extra == TAG_BYTES),
                "tagged, but the gate says {whole:?}: {}",
                hex(bytes)
            );
            assert_eq!(
                decode::<AcousticFrame>(&bytes[..bytes.len() - TAG_BYTES]),
                Ok(frame)
            );
        }
        (Err(e), whole) => {
            assert!(e.to_string().starts_with("AcousticFrame"), "{e}");
            match whole {
                Err(DecodeError::Trailing { extra, .. }) if extra == TAG_BYTES => {
                    assert!(decode::<AcousticFrame>(&bytes[..bytes.len() - TAG_BYTES]).is_err())
                }
                Err(w) => assert_eq!(e, w, "{}", hex(bytes)),
                Ok(f) => panic!("decode_frame refuses ({e}) what the gate decodes: {f:?}"),
            }
        }
    }

    match key.open(from, bytes) {
        Ok(frame) => {
            assert_eq!(frame, &bytes[..bytes.len() - TAG_BYTES]);
            assert_eq!(
                key.seal(from, frame.to_vec()),
                bytes,
                "seal(open(x)) is not x"
            );
        }
        Err(r) => {
            assert_eq!(r.kind(), "unauthenticated", "{r}");
            let FrameRejection::Unauthenticated { from: f, reason } = &r else {
                panic!("open refused with {r:?}");
            };
            assert_eq!(*f, from);
            assert!(!reason.trim().is_empty());
            assert!(r.to_string().contains(&format!("address {from}")), "{r}");
        }
    }

    let sealed = key.seal(from, bytes.to_vec());
    assert_eq!(sealed.len(), bytes.len() + TAG_BYTES);
    if bytes.is_empty() {
        assert!(key.open(from, &sealed).is_err(), "an empty frame opened");
        return;
    }
    assert_eq!(key.open(from, &sealed), Ok(bytes), "open(seal(x)) is not x");
    assert!(
        key.open(from.wrapping_add(1), &sealed).is_err(),
        "a frame sealed by {from} opens as {}'s",
        from.wrapping_add(1)
    );
    let at = bytes
        .iter()
        .fold(0usize, |h, &b| h.wrapping_mul(31).wrapping_add(b.into()))
        % sealed.len();
    let mut altered = sealed.clone();
    altered[at] ^= 0x01;
    assert!(
        key.open(from, &altered).is_err(),
        "altered at byte {at}, it still opens"
    );
    assert!(
        key.open(from, &sealed[..sealed.len() - 1]).is_err(),
        "cut short, it still opens"
    );
    if let Ok((AcousticFrame::Ping(p), _)) = wire::acoustic::decode_frame(bytes) {
        let near = p.position_cm.iter().all(|c| c.unsigned_abs() <= 16_700_000)
            && p.tx_time_us < 1 << 42
            && p.velocity_cm_s.iter().all(|v| v.unsigned_abs() <= 8191);
        let len = key.seal(p.beacon, encode(&AcousticFrame::Ping(p))).len();
        assert!(
            !near || len <= wire::acoustic::MAX_PING_BYTES,
            "{p:?} sealed takes {len} bytes"
        );
    }
}

/// The freshness rule (`wire::auth::Freshness`, a 5 s window) against a model of what its
/// documentation says, over any sequence of frames: input in groups of five bytes, (sender mod 4,
/// sequence number (2 bytes), the receiver's clock advance × 50 ms, the frame's time − the receiver's
/// × 50 ms (signed)). A frame is accepted exactly when its sequence number is 1 ..= 32767 ahead of the
/// newest accepted from its sender (any, for a sender's first) and its time within the window; a
/// refusal says which, with the numbers.
pub fn check_freshness(data: &[u8]) {
    use wire::auth::{FrameRejection, Freshness};
    const MS: u64 = 1_000_000;
    let window_ns = 5_000 * MS;
    let mut rule = Freshness::new(window_ns);
    let mut newest: std::collections::BTreeMap<u8, u16> = Default::default();
    let mut now: u64 = 60_000 * MS;
    for op in data.chunks_exact(5) {
        let from = op[0] % 4;
        let seq = u16::from_le_bytes([op[1], op[2]]);
        now += u64::from(op[3]) * 50 * MS;
        let off = i64::from(op[4] as i8) * 50 * MS as i64;
        let frame_ns = now.saturating_add_signed(off);
        let fresh = newest
            .get(&from)
            .is_none_or(|&n| (1..0x8000).contains(&seq.wrapping_sub(n)));
        let in_window = frame_ns.abs_diff(now) <= window_ns;
        let got = rule.accept(from, seq, frame_ns, now);
        match (&got, fresh, in_window) {
            (Ok(()), true, true) => {
                newest.insert(from, seq);
            }
            (
                Err(FrameRejection::Replayed {
                    from: f,
                    seq: s,
                    newest: n,
                }),
                false,
                _,
            ) => {
                assert_eq!((*f, *s, Some(n)), (from, seq, newest.get(&from)), "{got:?}");
            }
            (
                Err(FrameRejection::OutOfWindow {
                    from: f, seq: s, ..
                }),
                true,
                false,
            ) => {
                assert_eq!((*f, *s), (from, seq));
            }
            _ => panic!(
                "frame {seq} from {from} at {frame_ns} ns, received at {now} ns (newest {:?}): \
                 expected fresh {fresh}, in window {in_window}; got {got:?}",
                newest.get(&from)
            ),
        }
        if let Err(e) = got {
            assert!(e.to_string().contains(&format!("{seq}")), "{e}");
        }
    }
}
