//! The gate every payload passes before a node sees it: its [`Origin`] must name the key's publisher,
//! its sequence number must be new, its time must lie within the mission. What is refused is counted per
//! key and logged now and then, never once per payload, and the process goes on.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wire::keys;
use wire::node::Refusal;
use wire::origin::Origin;
use wire::table::publisher_allowed;

/// The most distinct keys refusals are counted under; the rest go under [`OTHER_KEYS`].
const MAX_KEYS: usize = 256;

/// Where refusals are counted once 256 distinct keys have had some: keys are chosen by whoever sends.
pub const OTHER_KEYS: &str = "(other keys)";

/// How often (at most) refusals are logged, per process.
const LOG_EVERY: Duration = Duration::from_secs(5);

#[derive(Debug, Default)]
struct Counts {
    accepted: u64,
    rejected: BTreeMap<String, u64>,
    /// Acoustic frames refused for their tag or freshness, per kind (also counted in `rejected`).
    frames: BTreeMap<&'static str, u64>,
    last_log: Option<Instant>,
    unlogged: u64,
    /// How late inputs arrived after the time in their header (wall-clock ms), the latest
    /// [`LATENESS_SAMPLES`] of them.
    lateness_ms: std::collections::VecDeque<f64>,
}

/// How many lateness samples are kept for the statistics.
const LATENESS_SAMPLES: usize = 10_000;

/// Median, 99th percentile and maximum of how late inputs arrived (wall-clock ms).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Lateness {
    /// Samples.
    pub n: usize,
    /// Median (ms).
    pub median_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
    /// Maximum (ms).
    pub max_ms: f64,
}

/// The counts of a process's gate, shared by everything in the process that receives (a node's driver
/// and, in world-sim, the clock master).
#[derive(Clone, Debug, Default)]
pub struct Rejections(Arc<Mutex<Counts>>);

impl Rejections {
    /// A new, empty count.
    pub fn new() -> Self {
        Self::default()
    }

    /// Counts a refused payload on `key`, logging it unless a refusal was logged less than 5 s ago
    /// (then the next log line says how many went unlogged).
    pub fn reject(&self, key: &str, why: &Refusal) {
        self.count(key, why, why.frame_kind());
    }

    /// Counts an acoustic frame the node refused for its tag or freshness (counter `kind`), as
    /// [`Self::reject`] counts any refusal.
    pub fn reject_frame(&self, key: &str, kind: &'static str, why: &Refusal) {
        self.count(key, why, Some(kind));
    }

    fn count(&self, key: &str, why: &Refusal, frame_kind: Option<&'static str>) {
        let mut c = self.lock();
        // Keys are chosen by whoever sends: past MAX_KEYS distinct ones, count the rest together.
        let entry = if c.rejected.contains_key(key) || c.rejected.len() < MAX_KEYS {
            key
        } else {
            OTHER_KEYS
        };
        *c.rejected.entry(entry.to_owned()).or_insert(0) += 1;
        if let Some(kind) = frame_kind {
            *c.frames.entry(kind).or_insert(0) += 1;
        }
        let now = Instant::now();
        if c.last_log
            .is_none_or(|t| now.duration_since(t) >= LOG_EVERY)
        {
            let unlogged = std::mem::take(&mut c.unlogged);
            c.last_log = Some(now);
            drop(c);
            tracing::warn!(%key, unlogged_since_last = unlogged, "refused a payload: {why}");
        } else {
            c.unlogged += 1;
        }
    }

    /// Counts a payload delivered to the node.
    pub fn accept(&self) {
        self.lock().accepted += 1;
    }

    /// Records that an input stamped with a time its publisher acted at arrived `ms` later (wall clock).
    pub fn late(&self, ms: f64) {
        let mut c = self.lock();
        if c.lateness_ms.len() == LATENESS_SAMPLES {
            c.lateness_ms.pop_front();
        }
        c.lateness_ms.push_back(ms);
    }

    /// The lateness of the latest inputs.
    pub fn lateness(&self) -> Lateness {
        let mut v: Vec<f64> = self.lock().lateness_ms.iter().copied().collect();
        if v.is_empty() {
            return Lateness::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Lateness {
            n: v.len(),
            median_ms: at(0.5),
            p99_ms: at(0.99),
            max_ms: v[v.len() - 1],
        }
    }

    /// Payloads delivered so far.
    pub fn accepted(&self) -> u64 {
        self.lock().accepted
    }

    /// Refusals so far, per key in key order.
    pub fn rejected(&self) -> Vec<(String, u64)> {
        self.lock()
            .rejected
            .iter()
            .map(|(k, n)| (k.clone(), *n))
            .collect()
    }

    /// Acoustic frames refused for their tag or freshness so far, per kind
    /// ([`wire::auth::FrameRejection::kind`]), in kind order.
    pub fn frames_rejected(&self) -> BTreeMap<&'static str, u64> {
        self.lock().frames.clone()
    }

    /// Refusals so far, on every key.
    pub fn rejected_total(&self) -> u64 {
        self.lock().rejected.values().sum()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Counts> {
        // A panic while holding the lock cannot leave the counts inconsistent: take them as they are.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Checks a payload's attachment: an [`Origin`] naming a sender that publishes on `key` (by the node
/// table), and, if the payload starts with a header, a time no later than `end_ns`.
pub fn check_origin(
    mission: &str,
    key: &str,
    attachment: Option<&[u8]>,
    payload: &[u8],
    end_ns: u64,
) -> Result<Origin, Refusal> {
    let bytes = attachment.ok_or_else(|| Refusal::NoOrigin("no attachment".into()))?;
    let origin: Origin = wire::decode(bytes).map_err(|e| Refusal::NoOrigin(e.to_string()))?;
    let parsed = keys::parse(mission, key)
        .ok_or_else(|| Refusal::Unexpected(format!("`{key}` is no key of mission `{mission}`")))?;
    if !publisher_allowed(&parsed, &origin.sender) {
        return Err(Refusal::WrongSender {
            sender: origin.sender,
        });
    }
    if let Some(header) = wire::peek_header(payload) {
        if header.t_ns > end_ns {
            return Err(Refusal::Invalid {
                message: "header",
                reason: format!(
                    "time {} s is after the mission's end ({} s)",
                    wire::s_from_ns(header.t_ns),
                    wire::s_from_ns(end_ns)
                ),
            });
        }
    }
    Ok(origin)
}
