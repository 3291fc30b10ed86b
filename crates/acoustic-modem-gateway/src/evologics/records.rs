//! What one record from the modem says: a notification, a received message, or a command's reply.
//!
//! Records are classified by their text alone, whatever Back Escape Sequence head they came with: the
//! guide shows a delivery report arriving under a command's head (`+++AT*SENDIM:14:DELIVEREDIM,12`).

/// A message the modem heard (`RECVIM`, `RECVIMS`, `RECVPBM`).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct RecvFrame {
    /// The sender's S2C address.
    pub(crate) src: u8,
    /// The S2C address it was sent to.
    pub(crate) dst: u8,
    /// `RECVIMS`: the System Clock (µs) at the start of reception.
    pub(crate) timestamp_us: Option<u32>,
    /// The sender asked for an acknowledgement (`RECVIM` flag `ack`).
    pub(crate) ack_requested: bool,
    /// The data, exactly as many bytes as the length field said.
    pub(crate) payload: Vec<u8>,
}

/// A command's answer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Reply {
    /// `OK`, or `[*]OK` (accepted, applied once the acoustic link is idle).
    Ok,
    /// `ERROR <reason>`: the whole line.
    Error(String),
    /// `BUSY <reason>`: the whole line.
    Busy(String),
    /// A requested value (a `[*]` deferral prefix removed).
    Value(String),
}

/// What a record means to the driver.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Notice {
    /// A message heard.
    Recv(RecvFrame),
    /// `DELIVEREDIM,<dst>`.
    DeliveredIm(u8),
    /// `FAILEDIM,<dst>`, `EXPIREDIMS,<dst>`, `CANCELEDIM(S),<dst>` (either spelling): the message to
    /// `dst` is over without success; the text is the modem's.
    Undelivered(u8, String),
    /// `SENDEND,<dst>,<type>,<timestamp>,<duration>`: a transmission to `dst` started at `timestamp`.
    SendEnd {
        /// The addressee.
        dst: u8,
        /// System Clock (µs) at the start of transmission.
        timestamp_us: u32,
    },
    /// `RECVFAILED,...`: a signal was heard but not decoded.
    RecvFailed,
    /// `PHYON`: the physical layer (and its System Clock) restarted.
    PhyOn,
    /// `ERROR EFAULT` / `ERROR OVERLOAD`: an acoustic transmission failed (not a command's reply).
    TxError(String),
    /// A notification the driver knows and does not act on (`RECVSTART`, `USBLLONG`, `RECV` bursts...).
    Ignored,
    /// A command's answer.
    Reply(Reply),
}

/// Notifications that carry nothing the driver needs.
const IGNORED: &[&str] = &[
    "SENDSTART",
    "RECVSTART",
    "RECVEND",
    "RECVSRV",
    "PHYOFF",
    "USBLLONG",
    "USBLANGLES",
    "USBLPHYD",
    "USBLPHYP",
    "BITRATE",
    "SRCLEVEL",
    "RADDR",
    "DROPCNT",
    "ECLK",
    "RTO",
    "STATUS",
    "DELIVERED",
    "FAILED",
    "CANCELEDPBM",
    "CANCELLEDPBM",
    "SENDPBM",
];

/// Reports that end a message without success.
const UNDELIVERED: &[&str] = &[
    "FAILEDIM",
    "EXPIREDIMS",
    "CANCELEDIM",
    "CANCELLEDIM",
    "CANCELEDIMS",
    "CANCELLEDIMS",
];

/// What `body` says, or `None` if it is not the protocol's.
pub(crate) fn parse(body: &[u8]) -> Option<Notice> {
    if [&b"RECVIMS,"[..], b"RECVIM,", b"RECVPBM,", b"RECV,"]
        .iter()
        .any(|p| body.starts_with(p))
    {
        return parse_recv(body);
    }
    let text = std::str::from_utf8(body).ok()?;
    if text.chars().any(|c| c.is_control()) {
        return None;
    }
    let (keyword, rest) = match text.split_once(',') {
        Some((keyword, rest)) => (keyword, Some(rest)),
        None => (text, None),
    };
    if keyword == "DELIVEREDIM" {
        return Some(Notice::DeliveredIm(single_address(rest?)?));
    }
    if UNDELIVERED.contains(&keyword) {
        return Some(Notice::Undelivered(
            single_address(rest?)?,
            text.to_string(),
        ));
    }
    match keyword {
        "SENDEND" => return parse_sendend(rest?),
        "RECVFAILED" => return Some(Notice::RecvFailed),
        "PHYON" => return Some(Notice::PhyOn),
        _ => {}
    }
    if IGNORED.contains(&keyword) {
        return Some(Notice::Ignored);
    }
    Some(parse_reply(text))
}

/// `OK`, `ERROR ...`, `BUSY ...`, or a value.
fn parse_reply(text: &str) -> Notice {
    let undeferred = text.strip_prefix("[*]").unwrap_or(text);
    if undeferred == "OK" {
        return Notice::Reply(Reply::Ok);
    }
    if text == "ERROR EFAULT" || text == "ERROR OVERLOAD" {
        return Notice::TxError(text.to_string());
    }
    if text.starts_with("ERROR") {
        return Notice::Reply(Reply::Error(text.to_string()));
    }
    if text.starts_with("BUSY") {
        return Notice::Reply(Reply::Busy(text.to_string()));
    }
    Notice::Reply(Reply::Value(undeferred.to_string()))
}

/// `<dst>` and nothing else.
fn single_address(rest: &str) -> Option<u8> {
    rest.parse().ok()
}

/// `<dst>,<type>,<timestamp>,<duration>`.
fn parse_sendend(rest: &str) -> Option<Notice> {
    let mut fields = rest.split(',');
    let dst = fields.next()?.parse().ok()?;
    let _kind = fields.next()?;
    let timestamp_us = fields.next()?.parse().ok()?;
    let _duration: u64 = fields.next()?.parse().ok()?;
    if fields.next().is_some() {
        return None;
    }
    Some(Notice::SendEnd { dst, timestamp_us })
}

/// Which header field holds what, for one field order.
#[derive(Clone, Copy)]
struct Layout {
    /// Header fields after the keyword (the data follows the last).
    fields: usize,
    /// Index of the `ack|noack` flag, if any.
    flag: Option<usize>,
    /// Index of the System Clock timestamp, if any.
    timestamp: Option<usize>,
}

/// `RECVIM` 1.7: len,src,dst,flag,duration,rssi,integrity,velocity.
const RECVIM_17: Layout = Layout {
    fields: 8,
    flag: Some(3),
    timestamp: None,
};
/// `RECVIM` 1.6: len,src,dst,flag,bitrate,rssi,integrity,propagation time,velocity.
const RECVIM_16: Layout = Layout {
    fields: 9,
    flag: Some(3),
    timestamp: None,
};
/// `RECVIMS`: len,src,dst,timestamp,duration,rssi,integrity,velocity.
const RECVIMS: Layout = Layout {
    fields: 8,
    flag: None,
    timestamp: Some(3),
};
/// `RECVPBM` 1.7: len,src,dst,duration,rssi,integrity,velocity.
const RECVPBM_17: Layout = Layout {
    fields: 7,
    flag: None,
    timestamp: None,
};
/// `RECVPBM` 1.6: len,src,dst,bitrate,rssi,integrity,propagation time,velocity.
const RECVPBM_16: Layout = Layout {
    fields: 8,
    flag: None,
    timestamp: None,
};
/// `RECV` (burst): len,src,dst,bitrate,rssi,integrity,propagation time,velocity.
const RECV_BURST: Layout = Layout {
    fields: 8,
    flag: None,
    timestamp: None,
};

/// A received message; `None` if `body` starts like one but does not parse.
fn parse_recv(body: &[u8]) -> Option<Notice> {
    let (rest, layouts, burst): (&[u8], &[Layout], bool) =
        if let Some(rest) = body.strip_prefix(b"RECVIMS,") {
            (rest, &[RECVIMS], false)
        } else if let Some(rest) = body.strip_prefix(b"RECVIM,") {
            (rest, &[RECVIM_17, RECVIM_16], false)
        } else if let Some(rest) = body.strip_prefix(b"RECVPBM,") {
            (rest, &[RECVPBM_17, RECVPBM_16], false)
        } else if let Some(rest) = body.strip_prefix(b"RECV,") {
            (rest, &[RECV_BURST], true)
        } else {
            return None;
        };
    let rest = skip_pid(rest);
    let frame = layouts.iter().find_map(|&l| parse_fields(rest, l))?;
    if burst {
        return Some(Notice::Ignored);
    }
    // An instant message is at most 64 bytes: a longer one is garbage, not a frame (found by
    // fuzz/'s `evologics_driver`).
    if frame.payload.len() > super::MAX_PAYLOAD {
        return None;
    }
    Some(Notice::Recv(frame))
}

/// Drop a leading `p<pid>,` (extended networking).
fn skip_pid(rest: &[u8]) -> &[u8] {
    if rest.first() != Some(&b'p') {
        return rest;
    }
    match rest.iter().position(|&b| b == b',') {
        Some(c) if rest[1..c].iter().all(u8::is_ascii_digit) => &rest[c + 1..],
        _ => rest,
    }
}

/// The header fields and data of one field order, if `rest` fits it exactly.
fn parse_fields(rest: &[u8], layout: Layout) -> Option<RecvFrame> {
    let mut parts = rest.splitn(layout.fields + 1, |&b| b == b',');
    let mut header = Vec::with_capacity(layout.fields);
    for _ in 0..layout.fields {
        header.push(std::str::from_utf8(parts.next()?).ok()?);
    }
    let data = parts.next()?;
    let len: usize = header[0].parse().ok()?;
    if data.len() != len {
        return None;
    }
    let mut ack_requested = false;
    for (i, field) in header.iter().enumerate().skip(1) {
        if Some(i) == layout.flag {
            ack_requested = match *field {
                "ack" => true,
                "noack" | "force" => false,
                _ => return None,
            };
        } else if field.parse::<f64>().is_err() {
            return None;
        }
    }
    Some(RecvFrame {
        src: header[1].parse().ok()?,
        dst: header[2].parse().ok()?,
        timestamp_us: match layout.timestamp {
            Some(i) => Some(header[i].parse().ok()?),
            None => None,
        },
        ack_requested,
        payload: data.to_vec(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recvims_fields() {
        let n = parse(b"RECVIMS,4,1,2,3349740860,182272,-40,120,0.1000,test").unwrap();
        assert_eq!(
            n,
            Notice::Recv(RecvFrame {
                src: 1,
                dst: 2,
                timestamp_us: Some(3349740860),
                ack_requested: false,
                payload: b"test".to_vec()
            })
        );
    }

    #[test]
    fn recvim_16_and_pid() {
        let n = parse(b"RECVIM,p0,3,1,2,ack,976,-40,120,1234,0.1,a,b").unwrap();
        let Notice::Recv(f) = n else { panic!() };
        assert_eq!((f.src, f.dst, f.ack_requested), (1, 2, true));
        assert_eq!(f.payload, b"a,b");
    }

    #[test]
    fn replies() {
        assert_eq!(parse(b"[*]OK"), Some(Notice::Reply(Reply::Ok)));
        assert_eq!(
            parse(b"[*]1500"),
            Some(Notice::Reply(Reply::Value("1500".into())))
        );
        assert_eq!(
            parse(b"ERROR OVERLOAD"),
            Some(Notice::TxError("ERROR OVERLOAD".into()))
        );
        assert_eq!(parse(b"DELIVEREDIM,x"), None);
        assert_eq!(parse(b"\x01\x02"), None);
    }
}
