//! Cutting the modem's byte stream into records, across any chunking.
//!
//! Two record shapes come from an S2C:
//!
//! - a data-mode Back Escape Sequence, `+++<head>:<len>:<body>\r\n`, whose `<body>` is exactly `<len>`
//!   bytes and may hold anything, `\r\n` included (`<head>` is `AT` for a notification, the command's
//!   name for a reply);
//! - a command-mode line ending `\r\n` (or `\n`). A received message (`RECVIM`, `RECVIMS`, `RECVPBM`,
//!   `RECV`) carries binary data as its last field, so such a line is cut by counting: after the header's
//!   commas come exactly `<len>` data bytes, then the terminator.
//!
//! In data mode every byte outside a Back Escape Sequence is burst data from the acoustic link.
//! Nothing here parses a record's meaning; see `records`.

/// The most body bytes a record may claim (an S2C command is at most 1054 characters; a burst packet
/// fits too). Longer claims are garbage.
pub(crate) const MAX_BODY: usize = 2048;
/// The longest plain line kept; a longer one is dropped up to its end.
const MAX_LINE: usize = MAX_BODY + 256;
/// The longest `<head>` of a Back Escape Sequence (`AT*SENDIMS`, `AT?CLOCK`, ...).
const MAX_HEAD: usize = 32;
/// The longest header of a received-message line before its data field.
const MAX_RECV_HEADER: usize = 192;

/// One record cut from the stream.
#[derive(Debug, PartialEq, Eq)]
pub(crate) enum Frame {
    /// A command-mode line, without its terminator (never empty).
    Line(Vec<u8>),
    /// A data-mode Back Escape Sequence: `head` is `AT` for notifications.
    Bes {
        /// What followed `+++` up to the first `:`.
        head: Vec<u8>,
        /// Exactly `<len>` bytes.
        body: Vec<u8>,
    },
    /// Bytes that are not a record (burst data, an overlong line): skipped, counted once per run.
    Garbage,
}

/// The outcome of trying to read one record at the start of the buffer.
enum Scan {
    /// A record ends here: the body is `body` (a range of the buffer) and `consumed` bytes go.
    Complete {
        body: std::ops::Range<usize>,
        head: std::ops::Range<usize>,
        consumed: usize,
    },
    /// It may be one; more bytes are needed to tell.
    Incomplete,
    /// It is not one.
    Invalid,
}

/// Accumulates bytes and hands out whole records.
#[derive(Debug)]
pub(crate) struct Framer {
    buf: Vec<u8>,
    data_mode: bool,
    /// Inside a run of data-mode burst bytes (counted once).
    in_raw: bool,
    /// Dropping the rest of an overlong command-mode line.
    discarding: bool,
}

impl Framer {
    /// A framer for data mode (`true`) or command mode.
    pub(crate) fn new(data_mode: bool) -> Self {
        Framer {
            buf: Vec::new(),
            data_mode,
            in_raw: false,
            discarding: false,
        }
    }

    /// Forget any half-read input.
    pub(crate) fn clear(&mut self) {
        self.buf.clear();
        self.in_raw = false;
        self.discarding = false;
    }

    /// Append bytes; take records out with [`Framer::next_frame`] before pushing much more.
    pub(crate) fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next whole record, if the buffer holds one.
    pub(crate) fn next_frame(&mut self) -> Option<Frame> {
        loop {
            if self.buf.is_empty() {
                return None;
            }
            if self.discarding {
                match self.buf.iter().position(|&b| b == b'\n') {
                    Some(p) => {
                        self.buf.drain(..=p);
                        self.discarding = false;
                        continue;
                    }
                    None => {
                        self.buf.clear();
                        return None;
                    }
                }
            }
            if self.buf[0] == b'+' {
                match scan_bes(&self.buf) {
                    Scan::Complete {
                        body,
                        head,
                        consumed,
                    } => {
                        let frame = Frame::Bes {
                            head: self.buf[head].to_vec(),
                            body: self.buf[body].to_vec(),
                        };
                        self.buf.drain(..consumed);
                        self.in_raw = false;
                        return Some(frame);
                    }
                    Scan::Incomplete => return None,
                    Scan::Invalid => {}
                }
            }
            if self.data_mode {
                if let Some(frame) = self.skip_raw() {
                    return Some(frame);
                }
                continue;
            }
            match self.next_line() {
                LineStep::Frame(frame) => return Some(frame),
                LineStep::Wait => return None,
                LineStep::Again => continue,
            }
        }
    }

    /// Data mode: drop burst bytes up to the next `+` that may start a record.
    fn skip_raw(&mut self) -> Option<Frame> {
        let end = self.buf[1..]
            .iter()
            .position(|&b| b == b'+')
            .map_or(self.buf.len(), |p| p + 1);
        self.buf.drain(..end);
        if self.in_raw {
            None
        } else {
            self.in_raw = true;
            Some(Frame::Garbage)
        }
    }

    /// Command mode: a received-message line by counting, else a line up to `\n`.
    fn next_line(&mut self) -> LineStep {
        match scan_recv(&self.buf) {
            Scan::Complete { body, consumed, .. } => {
                let line = self.buf[body].to_vec();
                self.buf.drain(..consumed);
                return LineStep::Frame(Frame::Line(line));
            }
            Scan::Incomplete => return LineStep::Wait,
            Scan::Invalid => {}
        }
        let Some(p) = self.buf.iter().position(|&b| b == b'\n') else {
            if self.buf.len() > MAX_LINE {
                self.buf.clear();
                self.discarding = true;
                return LineStep::Frame(Frame::Garbage);
            }
            return LineStep::Wait;
        };
        let mut line: Vec<u8> = self.buf.drain(..=p).collect();
        line.pop();
        if line.last() == Some(&b'\r') {
            line.pop();
        }
        if line.len() > MAX_LINE {
            LineStep::Frame(Frame::Garbage)
        } else if line.is_empty() {
            // A blank line: look again from the next byte (which may start a counted record).
            LineStep::Again
        } else {
            LineStep::Frame(Frame::Line(line))
        }
    }
}

/// What reading a command-mode line gave.
enum LineStep {
    Frame(Frame),
    Wait,
    Again,
}

/// How a terminator after a counted body looks at `at`.
fn terminator(buf: &[u8], at: usize) -> Option<Option<usize>> {
    match buf.get(at) {
        None => None,
        Some(b'\n') => Some(Some(1)),
        Some(b'\r') => match buf.get(at + 1) {
            None => None,
            Some(b'\n') => Some(Some(2)),
            Some(_) => Some(None),
        },
        Some(_) => Some(None),
    }
}

/// `+++<head>:<len>:<body>` then `\r\n` (or `\n`).
fn scan_bes(buf: &[u8]) -> Scan {
    const PREFIX: &[u8] = b"+++AT";
    let n = buf.len().min(PREFIX.len());
    if buf[..n] != PREFIX[..n] {
        return Scan::Invalid;
    }
    let mut i = 3;
    loop {
        match buf.get(i) {
            None => return Scan::Incomplete,
            Some(b':') if i >= PREFIX.len() => break,
            Some(&b) if b.is_ascii_graphic() && b != b':' && i - 3 < MAX_HEAD => i += 1,
            Some(_) => return Scan::Invalid,
        }
    }
    let head = 3..i;
    i += 1;
    let digits = i;
    let mut len = 0usize;
    loop {
        match buf.get(i) {
            None => return Scan::Incomplete,
            Some(b':') if i > digits => break,
            Some(&b) if b.is_ascii_digit() && i - digits < 5 => {
                len = len * 10 + usize::from(b - b'0');
                i += 1;
            }
            Some(_) => return Scan::Invalid,
        }
    }
    if len > MAX_BODY {
        return Scan::Invalid;
    }
    let body = i + 1..i + 1 + len;
    match terminator(buf, body.end) {
        None => Scan::Incomplete,
        Some(None) => Scan::Invalid,
        Some(Some(t)) => Scan::Complete {
            consumed: body.end + t,
            body,
            head,
        },
    }
}

/// The most data bytes an instant message carries: a longer claim is garbage, not a reason to swallow
/// the records that follow.
const MAX_IM: usize = 64;

/// The received-message kinds whose last field is `<len>` binary bytes: how many commas precede the
/// data in each field order the driver knows (firmware 1.7 first, then 1.6), and the longest `<len>`.
const RECV_LAYOUTS: [(&[u8], &[usize], usize); 4] = [
    (b"RECVIMS,", &[9], MAX_IM),
    (b"RECVIM,", &[9, 10], MAX_IM),
    (b"RECVPBM,", &[8, 9], MAX_IM),
    (b"RECV,", &[9], MAX_BODY),
];

/// A command-mode received-message line, cut by its `<len>`; `Invalid` if the line is not one.
fn scan_recv(buf: &[u8]) -> Scan {
    let Some(&(prefix, commas, max_len)) = RECV_LAYOUTS
        .iter()
        .find(|(prefix, _, _)| buf.starts_with(prefix))
    else {
        return Scan::Invalid;
    };
    let mut field = prefix.len();
    // With extended networking the modem puts `p<pid>,` before the length.
    let with_pid = match buf.get(field) {
        None => return Scan::Incomplete,
        Some(b'p') => true,
        Some(_) => false,
    };
    if with_pid {
        match find_comma(buf, field, 1) {
            Ok(c) => field = c + 1,
            Err(scan) => return scan,
        }
    }
    let len = match parse_len(buf, field) {
        Ok(len) if len <= max_len => len,
        Ok(_) => return Scan::Invalid,
        Err(scan) => return scan,
    };
    for &k in commas.iter() {
        let k = k + usize::from(with_pid);
        let comma = match find_comma(buf, 0, k) {
            Ok(c) => c,
            Err(scan) => return scan,
        };
        let body_end = comma + 1 + len;
        match terminator(buf, body_end) {
            None => return Scan::Incomplete,
            Some(None) => continue,
            Some(Some(t)) => {
                return Scan::Complete {
                    body: 0..body_end,
                    head: 0..0,
                    consumed: body_end + t,
                }
            }
        }
    }
    Scan::Invalid
}

/// The position of the `k`-th comma from `from`, within a header (no newline before it).
fn find_comma(buf: &[u8], from: usize, k: usize) -> Result<usize, Scan> {
    let mut seen = 0;
    for (i, &b) in buf.iter().enumerate().skip(from) {
        if i >= MAX_RECV_HEADER || b == b'\n' {
            return Err(Scan::Invalid);
        }
        if b == b',' {
            seen += 1;
            if seen == k {
                return Ok(i);
            }
        }
    }
    Err(Scan::Incomplete)
}

/// The decimal `<len>` field starting at `at`, up to its comma.
fn parse_len(buf: &[u8], at: usize) -> Result<usize, Scan> {
    let mut len = 0usize;
    for (i, &b) in buf.iter().enumerate().skip(at) {
        match b {
            b',' if i > at && len <= MAX_BODY => return Ok(len),
            b'0'..=b'9' if i - at < 5 => len = len * 10 + usize::from(b - b'0'),
            _ => return Err(Scan::Invalid),
        }
    }
    Err(Scan::Incomplete)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(data_mode: bool, bytes: &[u8]) -> Vec<Frame> {
        let mut f = Framer::new(data_mode);
        f.push(bytes);
        std::iter::from_fn(|| f.next_frame()).collect()
    }

    #[test]
    fn bes_with_binary_body() {
        let got = frames(true, b"+++AT:7:a\r\nb,c\n\r\n+++AT*SENDIMS:2:OK\r\n");
        assert_eq!(
            got,
            vec![
                Frame::Bes {
                    head: b"AT".to_vec(),
                    body: b"a\r\nb,c\n".to_vec()
                },
                Frame::Bes {
                    head: b"AT*SENDIMS".to_vec(),
                    body: b"OK".to_vec()
                },
            ]
        );
    }

    #[test]
    fn raw_data_is_one_garbage_run() {
        let got = frames(true, b"burst + data+++AT:2:OK\r\n");
        assert_eq!(
            got,
            vec![
                Frame::Garbage,
                Frame::Bes {
                    head: b"AT".to_vec(),
                    body: b"OK".to_vec()
                }
            ]
        );
    }

    #[test]
    fn recvim_line_by_count() {
        let got = frames(false, b"RECVIM,4,1,2,ack,100,-40,120,0.1,\r\n,x\r\nOK\r\n");
        assert_eq!(
            got,
            vec![
                Frame::Line(b"RECVIM,4,1,2,ack,100,-40,120,0.1,\r\n,x".to_vec()),
                Frame::Line(b"OK".to_vec())
            ]
        );
    }

    #[test]
    fn recvim_firmware_16_order() {
        let line = b"RECVIM,2,1,2,ack,976,-40,120,1234,0.1,a\n\r\n";
        assert_eq!(
            frames(false, line),
            vec![Frame::Line(line[..line.len() - 2].to_vec())]
        );
    }

    #[test]
    fn incomplete_waits() {
        let mut f = Framer::new(false);
        f.push(b"RECVIMS,4,1,2,3,4,5,6,7,te");
        assert_eq!(f.next_frame(), None);
        f.push(b"st\r");
        assert_eq!(f.next_frame(), None);
        f.push(b"\n");
        assert_eq!(
            f.next_frame(),
            Some(Frame::Line(b"RECVIMS,4,1,2,3,4,5,6,7,test".to_vec()))
        );
    }
}
