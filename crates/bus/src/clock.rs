//! The lockstep simulation clock over Zenoh.
//!
//! One [`Master`] (in world-sim) and a [`Member`] per simulated process. Each step:
//! 1. the master publishes a [`Grant`] for step k at time t_k, listing how many messages each key
//!    expression has carried so far (`expect`);
//! 2. each member waits for the grant and for every message the grant expects on the keys it subscribes
//!    to, takes exactly those (in key order, then in their publisher's sequence order: the same order on
//!    every run), acts at t_k, publishes its outputs through its `Member` (which numbers them in their
//!    [`Origin`]s), and reports [`Ready`] with its next own event;
//! 3. when every member is ready, the master grants step k + 1: at the same time t_k if anything was
//!    published in step k (a microstep, so that messages are handled at the time they were sent), else at
//!    the earliest event any member asked for. With no event left, the run is complete.
//!
//! Only members' messages count: a payload whose origin is not its key's publisher, or whose sequence
//! number was already taken, is refused and counted ([`crate::gate`]), so traffic from other sessions
//! never changes a step. Joining repeats the member's first Ready until the first grant comes, so it does
//! not depend on who else subscribes. Lost messages are recovered: a step that makes no progress for
//! [`RETRY_INTERVAL`] is granted again, and a member that sees a grant again republishes what that step
//! expects of it (with the same origins, so receivers drop what they already have) and its Ready. The
//! master's repeats and the members' repeated Readies are new publications, and grants and stops are
//! taken only from the incarnation of the master that sent the first grant, so a replayed grant, Ready
//! or Stop (an earlier run's included) is refused and counted.
//!
//! Nothing here reads the wall clock except to detect failures: a member whose liveliness token has been
//! gone for longer than the grace period, or a step that does not complete within the step timeout,
//! stops the run with an error naming the member, the step, and what was awaited. A member that returns
//! within the grace period (a partition healed) is waited for, and the run resumes where it stopped.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;
use zenoh::handlers::FifoChannelHandler;
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use wire::node::Refusal;
use wire::origin::{Origin, SeqWindow};
use wire::sim::{Grant, Ready, Stop};
use wire::{decode, encode, keys, s_from_ns};

use crate::gate::{check_origin, Rejections};
use crate::BusError;

/// A message handed to a member for a step.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Delivery {
    /// The key expression it was published on.
    pub key: String,
    /// Its payload (decode with [`wire::decode`]).
    pub payload: Vec<u8>,
}

/// What a member gets from [`Member::next_step`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Step {
    /// Act at `grant.t_ns` on `inbox`, then call [`Member::done`].
    Run {
        /// The grant.
        grant: Grant,
        /// The messages other members published before this step, on the keys this member subscribes
        /// to, in key order and then publication order.
        inbox: Vec<Delivery>,
    },
    /// The run is over.
    Stop(Stop),
}

/// How long the clock waits, in wall-clock time, before it calls something a failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timing {
    /// How long a step may take with every member present.
    pub step_timeout: Duration,
    /// How long a member may be absent from the bus (its liveliness token gone: a partition, a router
    /// restarting) before the run gives up on it.
    pub grace: Duration,
}

impl Default for Timing {
    fn default() -> Self {
        Self {
            step_timeout: Duration::from_secs(30),
            grace: Duration::from_secs(60),
        }
    }
}

/// A step without progress for this long is granted again (and its grant's receivers republish).
pub const RETRY_INTERVAL: Duration = Duration::from_millis(500);

/// How often a member repeats its first Ready until the first grant arrives.
const JOIN_REPEAT: Duration = Duration::from_millis(200);

/// Sequence numbers further ahead than this of what a member has taken are refused (they cannot be a
/// member's: no member publishes that much in one step), so a flood cannot grow the pending buffers.
const MAX_AHEAD: u64 = 1 << 16;

/// The most streams (key, publisher) a member keeps: a mission has a few per node. Keys are chosen by
/// whoever sends, so without a bound a flood of invented keys would grow them.
const MAX_STREAMS: usize = 4096;

/// The most payloads waiting to be handed out, over every stream: a step's worth is a few per node.
const MAX_PENDING: usize = 1 << 18;

/// Every bus message of the simulation is sent with the same priority, so that one link never reorders
/// them, and blocks rather than drops under congestion: in simulation the channel emulator, not the
/// bus, decides what is lost.
const SIM_PRIORITY: Priority = Priority::Data;

/// A payload as it arrived: key, bytes, attachment.
#[derive(Clone, Debug)]
pub(crate) struct Raw {
    pub key: String,
    pub payload: Vec<u8>,
    pub attachment: Option<Vec<u8>>,
}

impl Raw {
    /// Its origin, checked by [`check_origin`] against `mission`'s node table; a header time after
    /// `end_ns` is refused too.
    pub(crate) fn origin(&self, mission: &str, end_ns: u64) -> Result<Origin, Refusal> {
        check_origin(
            mission,
            &self.key,
            self.attachment.as_deref(),
            &self.payload,
            end_ns,
        )
    }

    pub(crate) fn of(sample: &Sample) -> Self {
        Self {
            key: sample.key_expr().as_str().to_owned(),
            payload: sample.payload().to_bytes().into_owned(),
            attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
        }
    }
}

/// A number for this session, different for every process start: the incarnation in its origins.
pub fn incarnation(session: &Session) -> u64 {
    wire::node::Digest::new()
        .bytes(session.zid().to_string().as_bytes())
        .u64(u64::from(std::process::id()))
        .value()
}

/// A payload as published, kept so that it can be published again unchanged.
#[derive(Clone, Debug)]
pub(crate) struct Sent {
    key: String,
    payload: Vec<u8>,
    attachment: Vec<u8>,
}

/// The publishers of one sender, numbering every payload in its origin.
pub(crate) struct Outlet {
    session: Session,
    sender: String,
    incarnation: u64,
    congestion: CongestionControl,
    publishers: BTreeMap<String, Publisher<'static>>,
    seqs: BTreeMap<String, u64>,
}

impl Outlet {
    pub(crate) fn new(session: &Session, sender: &str, congestion: CongestionControl) -> Self {
        Self {
            incarnation: incarnation(session),
            session: session.clone(),
            sender: sender.to_owned(),
            congestion,
            publishers: BTreeMap::new(),
            seqs: BTreeMap::new(),
        }
    }

    pub(crate) fn incarnation(&self) -> u64 {
        self.incarnation
    }

    pub(crate) async fn declare(&mut self, key: &str) -> Result<(), BusError> {
        if !self.publishers.contains_key(key) {
            let publisher = self
                .session
                .declare_publisher(key.to_owned())
                .congestion_control(self.congestion)
                .priority(SIM_PRIORITY)
                .await
                .map_err(BusError::zenoh(format!("declaring a publisher on `{key}`")))?;
            self.publishers.insert(key.to_owned(), publisher);
        }
        Ok(())
    }

    /// Publishes `payload` on `key` with the next origin of that key.
    pub(crate) async fn put(&mut self, key: &str, payload: Vec<u8>) -> Result<Sent, BusError> {
        self.declare(key).await?;
        let seq = self.seqs.entry(key.to_owned()).or_insert(0);
        let attachment = encode(&Origin {
            sender: self.sender.clone(),
            incarnation: self.incarnation,
            seq: *seq,
        });
        *seq += 1;
        let sent = Sent {
            key: key.to_owned(),
            payload,
            attachment,
        };
        self.reput(&sent).await?;
        Ok(sent)
    }

    /// Publishes an earlier payload again, origin unchanged.
    pub(crate) async fn reput(&self, sent: &Sent) -> Result<(), BusError> {
        let publisher = self
            .publishers
            .get(&sent.key)
            .ok_or_else(|| BusError::Protocol(format!("no publisher for `{}`", sent.key)))?;
        publisher
            .put(sent.payload.clone())
            .attachment(sent.attachment.clone())
            .await
            .map_err(BusError::zenoh(format!("publishing on `{}`", sent.key)))
    }
}

/// One stream a member receives in lockstep: a key and its publisher's incarnation.
#[derive(Debug)]
struct Stream {
    sender: String,
    incarnation: u64,
    /// Sequence numbers below this were handed out.
    consumed: u64,
    /// Received, not yet handed out, by sequence number.
    pending: BTreeMap<u64, Vec<u8>>,
}

impl Stream {
    /// Messages available in order: those handed out plus the unbroken run after them.
    fn available(&self) -> u64 {
        let mut n = self.consumed;
        while self.pending.contains_key(&n) {
            n += 1;
        }
        n
    }
}

/// A simulated process's side of the clock, and its only way to subscribe and publish during a run.
pub struct Member {
    session: Session,
    mission: String,
    name: String,
    timing: Timing,
    end_ns: u64,
    rejections: Rejections,
    grants: Subscriber<FifoChannelHandler<Sample>>,
    stops: Subscriber<FifoChannelHandler<Sample>>,
    ready_key: String,
    data_tx: mpsc::UnboundedSender<Raw>,
    data_rx: mpsc::UnboundedReceiver<Raw>,
    subscriptions: Vec<(KeyExpr<'static>, Subscriber<()>)>,
    streams: BTreeMap<String, Stream>,
    /// Payloads in every stream's `pending`.
    pending_total: usize,
    outlet: Outlet,
    /// Data published so far, per key; reported in every Ready.
    published: BTreeMap<String, u64>,
    /// What this member published while handling each of its last two steps, for republishing.
    history: VecDeque<(u64, Vec<Sent>)>,
    /// The last Ready sent (its step, next event and digest), to send again when its step is granted
    /// again.
    last_ready: Option<(u64, Option<u64>, u64)>,
    /// The clock master's origin (sender, incarnation), fixed by the first grant: grants and stops from
    /// any other incarnation (an earlier run's, replayed) are refused.
    master: Option<(String, u64)>,
    /// Duplicate detection on the grant and stop keys.
    clock_windows: BTreeMap<String, SeqWindow>,
    token: Option<LivelinessToken>,
    last_step: Option<u64>,
    last_t_ns: u64,
}

impl Member {
    /// A member called `name` of `mission`'s clock, counting refusals in `rejections`; messages after
    /// `end_ns` are refused. Subscribe and declare outputs, then [`Member::join`].
    pub async fn new(
        session: Session,
        mission: &str,
        name: &str,
        timing: Timing,
        rejections: Rejections,
        end_ns: u64,
    ) -> Result<Self, BusError> {
        let sub = |key: String| {
            let session = session.clone();
            async move {
                session
                    .declare_subscriber(key.clone())
                    .await
                    .map_err(BusError::zenoh(format!("subscribing to `{key}`")))
            }
        };
        let grants = sub(keys::sim_grant(mission)).await?;
        let stops = sub(keys::sim_stop(mission)).await?;
        let ready_key = keys::sim_ready(mission, name);
        let mut outlet = Outlet::new(&session, name, CongestionControl::Block);
        outlet.declare(&ready_key).await?;
        let (data_tx, data_rx) = mpsc::unbounded_channel();
        Ok(Self {
            session,
            mission: mission.to_owned(),
            name: name.to_owned(),
            timing,
            end_ns,
            rejections,
            grants,
            stops,
            ready_key,
            data_tx,
            data_rx,
            subscriptions: Vec::new(),
            streams: BTreeMap::new(),
            pending_total: 0,
            outlet,
            published: BTreeMap::new(),
            history: VecDeque::new(),
            last_ready: None,
            master: None,
            clock_windows: BTreeMap::new(),
            token: None,
            last_step: None,
            last_t_ns: 0,
        })
    }

    /// This member's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The mission whose clock this member follows.
    pub fn mission(&self) -> &str {
        &self.mission
    }

    /// The session, for anything outside the clock (e.g. publishing for other teams).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The counts of payloads refused and accepted.
    pub fn rejections(&self) -> &Rejections {
        &self.rejections
    }

    /// This member's incarnation (in the origins of what it publishes).
    pub fn incarnation(&self) -> u64 {
        self.outlet.incarnation()
    }

    /// Subscribes to `key` (wildcards allowed); members' messages on it arrive in [`Step::Run`]'s inbox.
    pub async fn subscribe(&mut self, key: &str) -> Result<(), BusError> {
        let key_expr =
            KeyExpr::new(key.to_owned()).map_err(BusError::zenoh(format!("key `{key}`")))?;
        let tx = self.data_tx.clone();
        let subscriber = self
            .session
            .declare_subscriber(key_expr.clone())
            .callback(move |sample| {
                // The receiver lives as long as the member; a send fails only while it is dropped.
                let _ = tx.send(Raw::of(&sample));
            })
            .await
            .map_err(BusError::zenoh(format!("subscribing to `{key}`")))?;
        self.subscriptions.push((key_expr, subscriber));
        Ok(())
    }

    /// Declares the publisher for `key` ahead of the run, so that subscribers know of it early.
    pub async fn declare_output(&mut self, key: &str) -> Result<(), BusError> {
        self.outlet.declare(key).await
    }

    /// Announces this member (liveliness token, then a first Ready, repeated by [`Member::next_step`]
    /// until the first grant) once its subscriptions are in place.
    pub async fn join(&mut self) -> Result<(), BusError> {
        let token_key = keys::node(&self.mission, &self.name);
        self.token = Some(
            self.session
                .liveliness()
                .declare_token(token_key.clone())
                .await
                .map_err(BusError::zenoh(format!(
                    "declaring liveliness `{token_key}`"
                )))?,
        );
        self.send_ready(Ready::JOINED, None, 0).await
    }

    /// The step a grant must have to be the next one.
    fn expected_step(&self) -> u64 {
        self.last_step.map_or(0, |s| s + 1)
    }

    /// A grant or stop sample, checked: its origin must be world-sim's, of the incarnation that sent the
    /// first grant, with a sequence number not seen before (the master's own repeats are new
    /// publications, so a replay is told from them and refused).
    fn checked<T: wire::Message>(&mut self, sample: &Sample) -> Option<T> {
        let raw = Raw::of(sample);
        let result = raw.origin(&self.mission, u64::MAX)
        .and_then(|origin| {
            let value = decode::<T>(&raw.payload)?;
            match &self.master {
                Some((sender, incarnation))
                    if *sender != origin.sender || *incarnation != origin.incarnation =>
                {
                    return Err(Refusal::Unexpected(format!(
                        "from `{}` incarnation {:x}, but this run's clock is incarnation {incarnation:x}",
                        origin.sender, origin.incarnation
                    )));
                }
                Some(_) => {}
                None if raw.key == keys::sim_grant(&self.mission) => {
                    self.master = Some((origin.sender.clone(), origin.incarnation));
                }
                None => {}
            }
            if !self
                .clock_windows
                .entry(raw.key.clone())
                .or_default()
                .accept(origin.seq)
            {
                return Err(Refusal::Stale {
                    sender: origin.sender,
                    seq: origin.seq,
                });
            }
            Ok(value)
        });
        match result {
            Ok(value) => Some(value),
            Err(why) => {
                self.rejections.reject(&raw.key, &why);
                None
            }
        }
    }

    /// Waits for the next grant and the messages it expects, or for the end of the run.
    pub async fn next_step(&mut self) -> Result<Step, BusError> {
        let patience = self.timing.step_timeout + self.timing.grace;
        let waiting_since = Instant::now();
        let deadline = waiting_since + patience;
        // Not `interval`: its first tick would wait for the timer driver's next millisecond.
        let mut join_repeat = tokio::time::interval_at(waiting_since + JOIN_REPEAT, JOIN_REPEAT);
        let grant = loop {
            tokio::select! {
                sample = self.grants.recv_async() => {
                    let sample = sample.map_err(|e| BusError::Protocol(format!("grant subscription closed: {e}")))?;
                    let Some(grant) = self.checked::<Grant>(&sample) else { continue };
                    if let Some(grant) = self.take_grant(grant).await? {
                        break grant;
                    }
                }
                sample = self.stops.recv_async() => {
                    let sample = sample.map_err(|e| BusError::Protocol(format!("stop subscription closed: {e}")))?;
                    if let Some(stop) = self.checked::<Stop>(&sample) {
                        return Ok(Step::Stop(stop));
                    }
                }
                _ = join_repeat.tick(), if self.last_step.is_none() => {
                    self.send_ready(Ready::JOINED, None, 0).await?;
                }
                // Take in data while waiting, so that a flood cannot pile up in the channel.
                Some(raw) = self.data_rx.recv() => self.receive(raw),
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(BusError::Stalled {
                        step: self.expected_step(),
                        t_s: s_from_ns(self.last_t_ns),
                        timeout_s: waiting_since.elapsed().as_secs_f64(),
                        waiting_for: vec![format!("a grant on `{}`", keys::sim_grant(&self.mission))],
                    });
                }
            }
        };
        // The messages this step must hand out: on our keys, up to the counts the grant lists.
        let wanted: Vec<(String, u64)> = grant
            .expect
            .iter()
            .filter(|(key, _)| self.subscribed_to(key))
            .cloned()
            .collect();
        let data_since = Instant::now();
        let deadline = data_since + patience;
        loop {
            while let Ok(raw) = self.data_rx.try_recv() {
                self.receive(raw);
            }
            let missing: Vec<String> = wanted
                .iter()
                .filter(|(key, n)| self.available(key) < *n)
                .map(|(key, n)| format!("{key} ({} of {n} messages)", self.available(key)))
                .collect();
            if missing.is_empty() {
                break;
            }
            tokio::select! {
                raw = self.data_rx.recv() => match raw {
                    Some(raw) => self.receive(raw),
                    None => return Err(BusError::Protocol("data channel closed".into())),
                },
                sample = self.grants.recv_async() => {
                    let sample = sample.map_err(|e| BusError::Protocol(format!("grant subscription closed: {e}")))?;
                    if let Some(again) = self.checked::<Grant>(&sample) {
                        if again.step <= grant.step {
                            self.republish_for(again.step).await?;
                        }
                    }
                }
                sample = self.stops.recv_async() => {
                    let sample = sample.map_err(|e| BusError::Protocol(format!("stop subscription closed: {e}")))?;
                    if let Some(stop) = self.checked::<Stop>(&sample) {
                        return Ok(Step::Stop(stop));
                    }
                }
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(BusError::Stalled {
                        step: grant.step,
                        t_s: s_from_ns(grant.t_ns),
                        timeout_s: data_since.elapsed().as_secs_f64(),
                        waiting_for: missing,
                    });
                }
            }
        }
        let mut inbox = Vec::new();
        for (key, n) in &wanted {
            let Some(stream) = self.streams.get_mut(key) else {
                continue;
            };
            while stream.consumed < *n {
                let payload = stream
                    .pending
                    .remove(&stream.consumed)
                    .ok_or_else(|| BusError::Protocol(format!("`{key}`: counted as available")))?;
                inbox.push(Delivery {
                    key: key.clone(),
                    payload,
                });
                stream.consumed += 1;
                self.pending_total -= 1;
            }
        }
        self.last_step = Some(grant.step);
        self.last_t_ns = grant.t_ns;
        self.history.push_back((grant.step, Vec::new()));
        while self.history.len() > 2 {
            self.history.pop_front();
        }
        tracing::debug!(member = %self.name, step = grant.step, t_s = s_from_ns(grant.t_ns), "step granted");
        Ok(Step::Run { grant, inbox })
    }

    /// A checked grant: the next step's (returned), or a repeat of one already taken (answered by
    /// republishing), or one out of sequence (refused).
    async fn take_grant(&mut self, grant: Grant) -> Result<Option<Grant>, BusError> {
        let expected = self.expected_step();
        if grant.step == expected {
            return Ok(Some(grant));
        }
        if grant.step < expected {
            self.republish_for(grant.step).await?;
        } else {
            self.rejections.reject(
                &keys::sim_grant(&self.mission),
                &Refusal::Unexpected(format!(
                    "grant for step {} while step {expected} is next",
                    grant.step
                )),
            );
        }
        Ok(None)
    }

    /// Step `step` was granted again: somebody lacks what it expects. Publish again what this member
    /// published while handling the step before (what the grant counts), and the Ready of `step` if it
    /// was sent.
    async fn republish_for(&mut self, step: u64) -> Result<(), BusError> {
        if let Some(before) = step.checked_sub(1) {
            if let Some((_, sent)) = self.history.iter().find(|(s, _)| *s == before) {
                for s in sent {
                    self.outlet.reput(s).await?;
                }
            }
        }
        match self.last_ready {
            Some((s, next_event_ns, digest)) if s == step => {
                self.send_ready(s, next_event_ns, digest).await
            }
            _ if self.last_step.is_none() => self.send_ready(Ready::JOINED, None, 0).await,
            _ => Ok(()),
        }
    }

    /// Files an arrived payload under its stream, or refuses it.
    fn receive(&mut self, raw: Raw) {
        let origin = match raw.origin(&self.mission, self.end_ns) {
            Ok(origin) => origin,
            Err(why) => return self.rejections.reject(&raw.key, &why),
        };
        if !self.streams.contains_key(&raw.key) && self.streams.len() >= MAX_STREAMS {
            return self.rejections.reject(
                &raw.key,
                &Refusal::Unexpected(format!("more than {MAX_STREAMS} streams")),
            );
        }
        if self.pending_total >= MAX_PENDING {
            return self.rejections.reject(
                &raw.key,
                &Refusal::Unexpected(format!(
                    "{MAX_PENDING} payloads already wait to be handed out"
                )),
            );
        }
        let stream = self
            .streams
            .entry(raw.key.clone())
            .or_insert_with(|| Stream {
                sender: origin.sender.clone(),
                incarnation: origin.incarnation,
                consumed: 0,
                pending: BTreeMap::new(),
            });
        let refusal = if stream.sender != origin.sender || stream.incarnation != origin.incarnation
        {
            Some(Refusal::Unexpected(format!(
                "a second publisher (`{}`, incarnation {:x}) on a stream of `{}` (incarnation {:x})",
                origin.sender, origin.incarnation, stream.sender, stream.incarnation
            )))
        } else if origin.seq < stream.consumed
            || stream.pending.contains_key(&origin.seq)
            || origin.seq >= stream.consumed + MAX_AHEAD
        {
            Some(Refusal::Stale {
                sender: origin.sender.clone(),
                seq: origin.seq,
            })
        } else {
            None
        };
        match refusal {
            Some(why) => self.rejections.reject(&raw.key, &why),
            None => {
                stream.pending.insert(origin.seq, raw.payload);
                self.pending_total += 1;
            }
        }
    }

    /// Publishes `payload` on `key` (declaring its publisher on first use) and counts it.
    pub async fn publish(&mut self, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
        let sent = self.outlet.put(key, payload).await?;
        *self.published.entry(key.to_owned()).or_insert(0) += 1;
        if let Some((_, log)) = self.history.back_mut() {
            log.push(sent);
        }
        Ok(())
    }

    /// Reports the current step done: `next_event_ns` is when this member must next act on its own.
    pub async fn done(&mut self, next_event_ns: Option<u64>, digest: u64) -> Result<(), BusError> {
        let step = self
            .last_step
            .ok_or_else(|| BusError::Protocol("done() before any grant".into()))?;
        self.send_ready(step, next_event_ns, digest).await
    }

    async fn send_ready(
        &mut self,
        step: u64,
        next_event_ns: Option<u64>,
        digest: u64,
    ) -> Result<(), BusError> {
        let ready = Ready {
            member: self.name.clone(),
            step,
            next_event_ns,
            published: self
                .published
                .iter()
                .map(|(k, n)| (k.clone(), *n))
                .collect(),
            digest,
        };
        let key = self.ready_key.clone();
        // A new publication each time, repeats included: the master refuses duplicates as replays.
        self.outlet.put(&key, encode(&ready)).await?;
        self.last_ready = Some((step, next_event_ns, digest));
        Ok(())
    }

    fn subscribed_to(&self, key: &str) -> bool {
        match KeyExpr::new(key) {
            Ok(k) => self.subscriptions.iter().any(|(sub, _)| sub.includes(&k)),
            Err(_) => false,
        }
    }

    fn available(&self, key: &str) -> u64 {
        self.streams.get(key).map_or(0, Stream::available)
    }
}

/// How a run ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunSummary {
    /// Steps granted, microsteps included.
    pub steps: u64,
    /// The last step's time (ns).
    pub final_t_ns: u64,
    /// A fold of every member's digest at every step: equal runs have equal digests.
    pub digest: u64,
}

/// The most zero-length steps in a row: more means members keep answering each other at one instant.
const MAX_MICROSTEPS: u32 = 1000;

/// The clock's rule after a step at `t_ns`, shared by the master and [`crate::memory`]: if anything was
/// `published`, a microstep at the same time (so that messages are handled at the time they were sent);
/// else the earliest `next_event_ns` any member asked for (an event in the past is now); None when there
/// is none by `end_ns` (the run is complete). More than [`MAX_MICROSTEPS`] steps in a row at one instant
/// (members answering each other, or one asking for the past again and again) is an error.
pub(crate) fn advance(
    t_ns: u64,
    published: bool,
    next_event_ns: Option<u64>,
    end_ns: u64,
    microsteps: &mut u32,
) -> Result<Option<u64>, BusError> {
    let next = if published {
        Some(t_ns)
    } else {
        next_event_ns.filter(|&t| t <= end_ns).map(|t| t.max(t_ns))
    };
    if next == Some(t_ns) {
        *microsteps += 1;
        if *microsteps > MAX_MICROSTEPS {
            return Err(BusError::Protocol(format!(
                "more than {MAX_MICROSTEPS} steps at t = {} s: members keep answering each other, \
                 or ask for a time that has passed",
                s_from_ns(t_ns)
            )));
        }
    } else {
        *microsteps = 0;
    }
    Ok(next)
}

/// Folds a member's digest of a step into the run's, as the master does for every Ready (members in
/// name order).
pub(crate) fn fold(digest: &mut Digest, member: &str, member_digest: u64) {
    digest.u64(member.len() as u64).u64(member_digest);
}

/// The clock: grants steps to a fixed set of members and advances time.
pub struct Master {
    mission: String,
    members: BTreeSet<String>,
    timing: Timing,
    rejections: Rejections,
    readies: Subscriber<FifoChannelHandler<Sample>>,
    liveliness: Subscriber<FifoChannelHandler<Sample>>,
    /// Members' statuses: one that says its member stopped ends the run at once.
    statuses: Subscriber<FifoChannelHandler<Sample>>,
    outlet: Outlet,
    /// Messages published so far per key, from the members' latest Ready.
    counts: BTreeMap<String, u64>,
    /// Members whose liveliness token is gone, and since when.
    absent: BTreeMap<String, Instant>,
    /// Each member's incarnation, fixed by its first Ready, and duplicate detection on its Readies.
    member_origins: BTreeMap<String, (u64, SeqWindow)>,
}

impl Master {
    /// The clock of `mission` for exactly `members`. Declare it before the members join.
    pub async fn new(
        session: &Session,
        mission: &str,
        members: impl IntoIterator<Item = String>,
        timing: Timing,
        rejections: Rejections,
    ) -> Result<Self, BusError> {
        let readies = session
            .declare_subscriber(keys::sim_ready_any(mission))
            .await
            .map_err(BusError::zenoh("subscribing to readies"))?;
        let liveliness = session
            .liveliness()
            .declare_subscriber(keys::node_any(mission))
            .history(true)
            .await
            .map_err(BusError::zenoh("subscribing to liveliness"))?;
        let statuses = session
            .declare_subscriber(keys::status_any(mission))
            .await
            .map_err(BusError::zenoh("subscribing to statuses"))?;
        let mut outlet = Outlet::new(
            session,
            wire::table::members::WORLD_SIM,
            CongestionControl::Block,
        );
        outlet.declare(&keys::sim_grant(mission)).await?;
        outlet.declare(&keys::sim_stop(mission)).await?;
        Ok(Self {
            mission: mission.to_owned(),
            members: members.into_iter().collect(),
            timing,
            rejections,
            readies,
            liveliness,
            statuses,
            outlet,
            counts: BTreeMap::new(),
            absent: BTreeMap::new(),
            member_origins: BTreeMap::new(),
        })
    }

    /// A Ready sample, checked: its origin must be the member its key names, and that a member, of the
    /// incarnation that sent its first Ready, with a sequence number not seen before.
    fn checked_ready(&mut self, sample: &Sample) -> Option<Ready> {
        let raw = Raw::of(sample);
        let result = raw.origin(&self.mission, u64::MAX)
        .and_then(|origin| {
            let ready = decode::<Ready>(&raw.payload)?;
            if ready.member != origin.sender || !self.members.contains(&ready.member) {
                return Err(Refusal::WrongSender {
                    sender: ready.member,
                });
            }
            let (incarnation, window) = self
                .member_origins
                .entry(origin.sender.clone())
                .or_insert((origin.incarnation, SeqWindow::default()));
            if *incarnation != origin.incarnation {
                return Err(Refusal::Unexpected(format!(
                    "a Ready from `{}` incarnation {:x}, but that member joined as incarnation {:x}",
                    origin.sender, origin.incarnation, incarnation
                )));
            }
            if !window.accept(origin.seq) {
                return Err(Refusal::Stale {
                    sender: origin.sender,
                    seq: origin.seq,
                });
            }
            Ok(ready)
        });
        match result {
            Ok(ready) => Some(ready),
            Err(why) => {
                self.rejections.reject(&raw.key, &why);
                None
            }
        }
    }

    /// Waits until every member has joined.
    pub async fn wait_joined(&mut self, timeout: Duration) -> Result<(), BusError> {
        let mut joined = BTreeSet::new();
        let deadline = Instant::now() + timeout;
        while joined.len() < self.members.len() {
            tokio::select! {
                r = self.readies.recv_async() => {
                    let r = r.map_err(|e| BusError::Protocol(format!("ready subscription closed: {e}")))?;
                    if let Some(ready) = self.checked_ready(&r) {
                        if ready.step == Ready::JOINED {
                            joined.insert(ready.member);
                        }
                    }
                }
                l = self.liveliness.recv_async() => {
                    let l = l.map_err(|e| BusError::Protocol(format!("liveliness subscription closed: {e}")))?;
                    self.track(&l);
                }
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(BusError::JoinTimeout {
                        timeout_s: timeout.as_secs_f64(),
                        missing: self.members.difference(&joined).cloned().collect(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Runs the clock from `start_ns` until no member has an event left or the next one is after
    /// `end_ns`. `on_step` sees every step's number and time (for progress).
    pub async fn run(
        &mut self,
        start_ns: u64,
        end_ns: u64,
        mut on_step: impl FnMut(u64, u64),
    ) -> Result<RunSummary, BusError> {
        let mut step = 0u64;
        let mut t_ns = start_ns;
        let mut microsteps = 0u32;
        let mut digest = Digest::new();
        loop {
            on_step(step, t_ns);
            let before = self.counts.clone();
            let grant = Grant {
                step,
                t_ns,
                expect: self.counts.iter().map(|(k, n)| (k.clone(), *n)).collect(),
            };
            let payload = encode(&grant);
            self.outlet
                .put(&keys::sim_grant(&self.mission), payload.clone())
                .await?;
            let readies = self.collect_readies(step, t_ns, &payload).await?;
            let mut next: Option<u64> = None;
            for (member, ready) in &readies {
                fold(&mut digest, member, ready.digest);
                for (key, n) in &ready.published {
                    let count = self.counts.entry(key.clone()).or_insert(0);
                    *count = (*count).max(*n);
                }
                if let Some(t) = ready.next_event_ns {
                    next = Some(next.map_or(t, |n: u64| n.min(t)));
                }
            }
            step += 1;
            match advance(t_ns, self.counts != before, next, end_ns, &mut microsteps)? {
                Some(t) => t_ns = t,
                None => {
                    return Ok(RunSummary {
                        steps: step,
                        final_t_ns: t_ns,
                        digest: digest.value(),
                    })
                }
            }
        }
    }

    /// Tells every member the run is over, after `steps` steps with the clock's `digest`.
    pub async fn stop(
        &mut self,
        completed: bool,
        reason: &str,
        steps: u64,
        digest: u64,
    ) -> Result<(), BusError> {
        let stop = Stop {
            completed,
            reason: reason.to_owned(),
            steps,
            digest,
        };
        self.outlet
            .put(&keys::sim_stop(&self.mission), encode(&stop))
            .await
            .map(|_| ())
    }

    async fn collect_readies(
        &mut self,
        step: u64,
        t_ns: u64,
        grant: &[u8],
    ) -> Result<BTreeMap<String, Ready>, BusError> {
        let mut readies = BTreeMap::new();
        let started = Instant::now();
        let mut progress = started;
        let mut retry = tokio::time::interval_at(started + RETRY_INTERVAL, RETRY_INTERVAL);
        while readies.len() < self.members.len() {
            // With a member away, wait for it up to the grace period; else up to the step timeout.
            let deadline = match self.absent.values().min() {
                Some(&since) => since + self.timing.grace,
                None => progress + self.timing.step_timeout,
            };
            tokio::select! {
                r = self.readies.recv_async() => {
                    let r = r.map_err(|e| BusError::Protocol(format!("ready subscription closed: {e}")))?;
                    let Some(ready) = self.checked_ready(&r) else { continue };
                    if ready.step == step {
                        // Only a member's first Ready of the step is progress: repeats answer re-grants.
                        if readies.insert(ready.member.clone(), ready).is_none() {
                            progress = Instant::now();
                        }
                    } else if ready.step != Ready::JOINED && ready.step > step {
                        self.rejections.reject(&keys::sim_ready(&self.mission, &ready.member), &Refusal::Unexpected(
                            format!("Ready for step {} during step {step}", ready.step)));
                    }
                    // Earlier steps' and joining Readies are repeats: nothing to do.
                }
                l = self.liveliness.recv_async() => {
                    let l = l.map_err(|e| BusError::Protocol(format!("liveliness subscription closed: {e}")))?;
                    if self.track(&l) {
                        progress = Instant::now();
                    }
                }
                s = self.statuses.recv_async() => {
                    let s = s.map_err(|e| BusError::Protocol(format!("status subscription closed: {e}")))?;
                    if let Some(member) = self.stopped_member(&s) {
                        return Err(BusError::MemberStopped { member, step });
                    }
                }
                _ = retry.tick() => {
                    tracing::debug!(step, waiting_for = ?self.members.iter().filter(|m| !readies.contains_key(*m)).collect::<Vec<_>>(), "granting the step again");
                    // A new publication, so that members can tell it from a replay.
                    self.outlet.put(&keys::sim_grant(&self.mission), grant.to_vec()).await?;
                }
                _ = tokio::time::sleep_until(deadline) => {
                    if let Some((member, _)) = self.absent.iter().min_by_key(|(_, since)| **since) {
                        return Err(BusError::MemberLost {
                            member: member.clone(),
                            step,
                            grace_s: self.timing.grace.as_secs_f64(),
                        });
                    }
                    return Err(BusError::Stalled {
                        step,
                        t_s: s_from_ns(t_ns),
                        timeout_s: started.elapsed().as_secs_f64(),
                        waiting_for: self.members.iter().filter(|m| !readies.contains_key(*m)).map(|m| format!("Ready from `{m}`")).collect(),
                    });
                }
            }
        }
        Ok(readies)
    }

    /// The member whose status this is, if it says that member (the incarnation that joined) stopped.
    fn stopped_member(&self, sample: &Sample) -> Option<String> {
        let raw = Raw::of(sample);
        let origin = raw.origin(&self.mission, u64::MAX).ok()?;
        let status: wire::node::NodeStatus = decode(&raw.payload).ok()?;
        let joined = self.member_origins.get(&origin.sender)?.0;
        (status.stopped && status.member == origin.sender && origin.incarnation == joined)
            .then_some(origin.sender)
    }

    /// Follows members' liveliness; true when a member came back.
    fn track(&mut self, sample: &Sample) -> bool {
        let Some(keys::Key::Node(name)) = keys::parse(&self.mission, sample.key_expr().as_str())
        else {
            return false;
        };
        if !self.members.contains(name) {
            return false;
        }
        match sample.kind() {
            SampleKind::Put => {
                let back = self.absent.remove(name).is_some();
                if back {
                    tracing::warn!(member = name, "member is back on the bus");
                }
                back
            }
            SampleKind::Delete => {
                tracing::warn!(
                    member = name,
                    grace_s = self.timing.grace.as_secs_f64(),
                    "member left the bus: waiting for it"
                );
                self.absent
                    .entry(name.to_owned())
                    .or_insert_with(Instant::now);
                false
            }
        }
    }

    /// The mission this clock runs.
    pub fn mission(&self) -> &str {
        &self.mission
    }
}

pub use wire::node::Digest;
