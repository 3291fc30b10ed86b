//! NMEA 0183 framing as the Micro-Modem speaks it: sentences, checksums, lines and hex payloads.
//!
//! A sentence is `$` + address (talker `CC` host→modem or `CA` modem→host, then a three-letter
//! sentence id) + comma-separated fields + `*hh` + `\r\n`, where `hh` is the XOR of every byte strictly
//! between `$` and `*`, in upper-case hex. [`format()`] always writes the checksum; [`parse`] accepts a
//! sentence without one (the Micro-Modem allows it, and goby3 accepts it) and rejects a wrong one.
//!
//! [`LineReader`] cuts a byte stream into lines at `\r` and/or `\n`, whatever the chunking, and bounds a
//! line to [`MAX_LINE`] bytes so that a stream with no line ends cannot grow memory without bound.

use std::fmt;

/// The longest line accepted (bytes, without its terminator). The longest legitimate Micro-Modem
/// sentence is a `$CARXD`/`$CCTXD` carrying a 256-byte frame, about 530 bytes.
pub const MAX_LINE: usize = 1024;

/// The NMEA checksum: the XOR of `body`, the bytes strictly between `$` and `*`.
pub fn checksum(body: &[u8]) -> u8 {
    body.iter().fold(0, |acc, b| acc ^ b)
}

/// Format a sentence: `$<address>,<field>,…*hh\r\n`, checksum in upper-case hex.
///
/// `address` is the talker and sentence id (`"CCCYC"`); fields are written as given, so an empty last
/// field leaves a trailing comma (`format("CCTXD", &["2", "1", "1", ""])` is `$CCTXD,2,1,1,*7A\r\n`).
pub fn format(address: &str, fields: &[&str]) -> String {
    let mut body =
        String::with_capacity(address.len() + fields.iter().map(|f| f.len() + 1).sum::<usize>());
    body.push_str(address);
    for field in fields {
        body.push(',');
        body.push_str(field);
    }
    format!("${body}*{:02X}\r\n", checksum(body.as_bytes()))
}

/// A parsed sentence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Sentence {
    /// Talker and sentence id, e.g. `CARXD`.
    pub address: String,
    /// The fields after the address, in order (`$CAMPR,2,1,0.0101` has `["2", "1", "0.0101"]`).
    pub fields: Vec<String>,
    /// Whether the line carried a checksum (it was then verified).
    pub had_checksum: bool,
}

impl Sentence {
    /// The two-letter talker (`CA`, `CC`, `SN`, `GP`, …).
    pub fn talker(&self) -> &str {
        self.address.get(..2).unwrap_or("")
    }

    /// The sentence id after the talker (`RXD`, `CST`, …).
    pub fn id(&self) -> &str {
        self.address.get(2..).unwrap_or("")
    }

    /// Field `i` (0 is the first field after the address), if present.
    pub fn field(&self, i: usize) -> Option<&str> {
        self.fields.get(i).map(String::as_str)
    }
}

/// Why a line is not a usable sentence.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// The line is not an NMEA sentence (no `$`, bad characters, malformed address or checksum field).
    #[error("not an NMEA sentence")]
    NotNmea,
    /// The checksum does not match the body.
    #[error("checksum {found:02X} where {computed:02X} was due")]
    BadChecksum {
        /// The checksum of the body as received.
        computed: u8,
        /// The checksum the line carried.
        found: u8,
    },
}

/// Parse one line (without its terminator). Surrounding ASCII whitespace is ignored; the checksum,
/// when present, must be two hex digits (either case) and must match.
pub fn parse(line: &[u8]) -> Result<Sentence, ParseError> {
    let line = line.trim_ascii();
    let rest = line.strip_prefix(b"$").ok_or(ParseError::NotNmea)?;
    let (body, found) = match rest.iter().position(|&b| b == b'*') {
        Some(star) => {
            let digits = &rest[star + 1..];
            let found = parse_hex_byte(digits).ok_or(ParseError::NotNmea)?;
            (&rest[..star], Some(found))
        }
        None => (rest, None),
    };
    if !body
        .iter()
        .all(|&b| (0x20..=0x7e).contains(&b) && b != b'$')
    {
        return Err(ParseError::NotNmea);
    }
    if let Some(found) = found {
        let computed = checksum(body);
        if computed != found {
            return Err(ParseError::BadChecksum { computed, found });
        }
    }
    // The body is printable ASCII, so it is valid UTF-8.
    let text = std::str::from_utf8(body).map_err(|_| ParseError::NotNmea)?;
    let mut parts = text.split(',');
    let address = parts.next().unwrap_or("");
    let address_ok = (3..=8).contains(&address.len())
        && address
            .bytes()
            .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit());
    if !address_ok {
        return Err(ParseError::NotNmea);
    }
    Ok(Sentence {
        address: address.to_string(),
        fields: parts.map(str::to_string).collect(),
        had_checksum: found.is_some(),
    })
}

fn parse_hex_byte(digits: &[u8]) -> Option<u8> {
    match digits {
        [hi, lo] => Some(hex_value(*hi)? << 4 | hex_value(*lo)?),
        _ => None,
    }
}

fn hex_value(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'a'..=b'f' => Some(b - b'a' + 10),
        b'A'..=b'F' => Some(b - b'A' + 10),
        _ => None,
    }
}

/// Hex-encode a payload, two lower-case digits per byte (as goby3 writes it).
pub fn hex_encode(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for &b in bytes {
        s.push(DIGITS[usize::from(b >> 4)] as char);
        s.push(DIGITS[usize::from(b & 0x0f)] as char);
    }
    s
}

/// Decode a hex payload (either case); `None` for an odd length or a non-hex character.
pub fn hex_decode(text: &str) -> Option<Vec<u8>> {
    let bytes = text.as_bytes();
    if bytes.len() % 2 != 0 {
        return None;
    }
    bytes
        .chunks_exact(2)
        .map(|pair| Some(hex_value(pair[0])? << 4 | hex_value(pair[1])?))
        .collect()
}

/// What a [`LineReader`] cut from the stream.
#[derive(Clone, PartialEq, Eq)]
pub enum Line {
    /// A complete, non-empty line, without its terminator.
    Text(Vec<u8>),
    /// A line longer than [`MAX_LINE`] was dropped; reading resumes at the next `$` or line end.
    Overlong,
}

impl fmt::Debug for Line {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Line::Text(bytes) => write!(f, "Text({:?})", String::from_utf8_lossy(bytes)),
            Line::Overlong => f.write_str("Overlong"),
        }
    }
}

/// Cuts a byte stream into lines at `\r`, `\n` or both, across any chunk boundaries.
///
/// Empty lines (such as the gap in `\r\n`) are skipped. A line that grows past [`MAX_LINE`] is reported
/// once as [`Line::Overlong`] and the reader discards bytes until the next `$` (which starts a new line)
/// or line end.
#[derive(Clone, Debug, Default)]
pub struct LineReader {
    buf: Vec<u8>,
    discarding: bool,
}

impl LineReader {
    /// An empty reader.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forget any partial line (after the link was reopened).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.discarding = false;
    }

    /// Feed bytes; returns the lines they complete, in order.
    pub fn feed(&mut self, bytes: &[u8]) -> Vec<Line> {
        let mut lines = Vec::new();
        for &b in bytes {
            match b {
                b'\r' | b'\n' => {
                    self.discarding = false;
                    if !self.buf.is_empty() {
                        lines.push(Line::Text(std::mem::take(&mut self.buf)));
                    }
                }
                b'$' if self.discarding => {
                    self.discarding = false;
                    self.buf.push(b);
                }
                _ if self.discarding => {}
                _ if self.buf.len() >= MAX_LINE => {
                    lines.push(Line::Overlong);
                    self.buf.clear();
                    // A `$` starts the next sentence at once; anything else is discarded up to one.
                    if b == b'$' {
                        self.buf.push(b);
                    } else {
                        self.discarding = true;
                    }
                }
                _ => self.buf.push(b),
            }
        }
        lines
    }
}
