//! The lockstep simulation clock over Zenoh.
//!
//! One [`Master`] (in world-sim) and a [`Member`] per simulated process. Each step:
//! 1. the master publishes a [`Grant`] for step k at time t_k to each member that has something to do
//!    in it (step 0: all of them; later: those subscribed to a key published on in step k − 1, and those
//!    whose own next event is due), on the member's own grant key, listing how many messages each of
//!    the member's keys has carried so far (`expect`). The others are not woken: the master folds their
//!    last digest as if they had stepped with nothing to do, which is what they would have reported.
//!    Messages that do not wake their reader, a sink's and those on a member's passive keys
//!    ([`wire::node::Node::passive`]), wait for a step it is granted anyway, or for the first step of
//!    the next simulated second (a batch period, [`BATCH_PERIOD_NS`]), or for a last step at the end;
//! 2. each granted member waits for every message the grant expects, takes exactly those (in key order,
//!    then in their publisher's sequence order: the same order on every run), acts at t_k, publishes its
//!    outputs through its `Member` (which numbers them in their [`Origin`]s), and reports [`Ready`] with
//!    its next own event;
//! 3. when every granted member is ready, the master grants step k + 1: at the same time t_k if what
//!    was published in step k wakes a member (a microstep, so that messages are handled at the time
//!    they were sent), else at the earliest event any member asked for. With no event left, the run is
//!    complete.
//!
//! Only members' messages count: a payload whose origin is not its key's publisher, or whose sequence
//! number was already taken, is refused and counted ([`crate::gate`]), so traffic from other sessions
//! never changes a step. Joining repeats the member's first Ready until the first grant comes, so it does
//! not depend on who else subscribes. Lost messages are recovered: a step that makes no progress for
//! [`RETRY_INTERVAL`] is granted again, and a member that sees a grant again republishes what that step
//! expects of it (with the same origins, so receivers drop what they already have) and its Ready; the
//! members not granted the step are asked to republish too, by a grant without `act`. The
//! master's repeats and the members' repeated Readies are new publications, and grants and stops are
//! taken only from the incarnation of the master that sent the first grant, so a replayed grant, Ready
//! or Stop (an earlier run's included) is refused and counted.
//!
//! Nothing here reads the wall clock except to detect failures: a member whose liveliness token has been
//! gone for longer than the grace period, or a step that does not complete within the step timeout,
//! stops the run with an error naming the member, the step, and what was awaited. A member waits for
//! its next grant as long as world-sim's liveliness token is there (it may have nothing to do for many
//! steps), and up to the step timeout plus the grace period once it is gone. A member that returns
//! within the grace period (a partition healed) is waited for, and the run resumes where it stopped.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;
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

/// A subscription whose samples zenoh's callback queues without waiting. Zenoh's bounded FIFO handler
/// makes the thread that delivers a sample wait while the FIFO is full; that thread also receives (and,
/// with zenoh's runtimes handed over to one thread, sends) everything else, so a burst on one key (a
/// hostile flood) could stall the process's whole bus. The clock takes its samples out as fast as they
/// come and refuses bad ones at once, as the data path does.
pub(crate) struct Inbox {
    _subscriber: Subscriber<()>,
    rx: mpsc::UnboundedReceiver<Sample>,
}

/// The subscription behind an [`Inbox`] was closed.
#[derive(Debug)]
pub(crate) struct InboxClosed;

impl std::fmt::Display for InboxClosed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the subscription was closed")
    }
}

impl Inbox {
    /// Subscribes to `key`.
    pub(crate) async fn subscribe(session: &Session, key: String) -> Result<Self, BusError> {
        let (tx, rx) = mpsc::unbounded_channel();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                // The receiver lives as long as the inbox; a send fails only while it is dropped.
                let _ = tx.send(sample);
            })
            .await
            .map_err(BusError::zenoh(format!("subscribing to `{key}`")))?;
        Ok(Self {
            _subscriber: subscriber,
            rx,
        })
    }

    /// Follows the liveliness tokens on `key`, those already declared included.
    pub(crate) async fn liveliness(session: &Session, key: String) -> Result<Self, BusError> {
        let (tx, rx) = mpsc::unbounded_channel();
        let subscriber = session
            .liveliness()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let _ = tx.send(sample);
            })
            .history(true)
            .await
            .map_err(BusError::zenoh(format!(
                "subscribing to liveliness `{key}`"
            )))?;
        Ok(Self {
            _subscriber: subscriber,
            rx,
        })
    }

    /// The next sample.
    pub(crate) async fn recv_async(&mut self) -> Result<Sample, InboxClosed> {
        self.rx.recv().await.ok_or(InboxClosed)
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
    grants: Inbox,
    grant_key: String,
    stops: Inbox,
    /// world-sim's liveliness: while it is there, a member waits for its next grant without a deadline.
    master_liveliness: Inbox,
    master_alive: bool,
    ready_key: String,
    data_tx: mpsc::UnboundedSender<Raw>,
    data_rx: mpsc::UnboundedReceiver<Raw>,
    subscriptions: Vec<(KeyExpr<'static>, Subscriber<()>)>,
    /// What the member subscribes to, as given: announced in its joining Ready.
    subscription_keys: Vec<String>,
    /// Whether it is a sink (announced in its joining Ready).
    sink: bool,
    /// Those of its subscriptions whose messages do not wake it (announced in its joining Ready).
    passive_keys: Vec<String>,
    /// Whether it subscribes to a key, per key seen in a grant.
    interest: BTreeMap<String, bool>,
    streams: BTreeMap<String, Stream>,
    /// Payloads in every stream's `pending`.
    pending_total: usize,
    outlet: Outlet,
    /// Data published so far, per key; reported in every Ready.
    published: BTreeMap<String, u64>,
    /// What this member published while handling each step (step, time, publications) in the last
    /// two batch periods it was granted steps in, for republishing: what a re-grant may ask for (see
    /// [`Member::republish_for`]).
    history: VecDeque<(u64, u64, Vec<Sent>)>,
    /// The last Ready sent (its step, next event, digest and time), to send again when its step is
    /// granted again.
    last_ready: Option<(u64, Option<u64>, u64, u64)>,
    /// The current step's run-ahead: how far, and what is known of it ([`Member::run_ahead`]).
    ahead: RunAhead,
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
        let grant_key = keys::sim_grant(mission, name);
        let grants = Inbox::subscribe(&session, grant_key.clone()).await?;
        let stops = Inbox::subscribe(&session, keys::sim_stop(mission)).await?;
        let master_liveliness = Inbox::liveliness(
            &session,
            keys::node(mission, wire::table::members::WORLD_SIM),
        )
        .await?;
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
            grant_key,
            stops,
            master_liveliness,
            master_alive: false,
            ready_key,
            data_tx,
            data_rx,
            subscriptions: Vec::new(),
            subscription_keys: Vec::new(),
            sink: false,
            passive_keys: Vec::new(),
            interest: BTreeMap::new(),
            streams: BTreeMap::new(),
            pending_total: 0,
            outlet,
            published: BTreeMap::new(),
            history: VecDeque::new(),
            last_ready: None,
            ahead: RunAhead::default(),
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
        self.subscription_keys.push(key.to_owned());
        self.interest.clear();
        Ok(())
    }

    /// Makes this member a sink ([`wire::node::Node::sink`]): the master hands it its messages in
    /// batches and leaves it out of the digest. Before [`Member::join`].
    pub fn set_sink(&mut self) {
        self.sink = true;
    }

    /// Makes the messages on `keys` (some of this member's subscriptions, as given to
    /// [`Member::subscribe`]) not wake it ([`wire::node::Node::passive`]): the master hands them to
    /// it, as to a sink, with the first step of the next batch period (a simulated second), or the
    /// step it is granted for something else first, or a last one at the end. Before [`Member::join`].
    pub fn set_passive(&mut self, keys: Vec<String>) -> Result<(), BusError> {
        if let Some(key) = keys.iter().find(|k| !self.subscription_keys.contains(k)) {
            return Err(BusError::Config(format!(
                "`{}` makes `{key}` passive but does not subscribe to it",
                self.name
            )));
        }
        self.passive_keys = keys;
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
        self.send_ready(Ready::JOINED, None, 0, 0).await
    }

    /// The first step this member could be granted next.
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
                None if raw.key == self.grant_key => {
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
        // Without world-sim on the bus, wait up to `patience` from when it was last seen (or from now).
        let mut master_gone_since = waiting_since;
        // Not `interval`: its first tick would wait for the timer driver's next millisecond.
        let mut join_repeat = tokio::time::interval_at(waiting_since + JOIN_REPEAT, JOIN_REPEAT);
        let grant = loop {
            let deadline = if self.master_alive {
                waiting_since + Duration::from_secs(365 * 86_400)
            } else {
                master_gone_since + patience
            };
            tokio::select! {
                sample = self.master_liveliness.recv_async() => {
                    let sample = sample.map_err(|e| BusError::Protocol(format!("liveliness subscription closed: {e}")))?;
                    self.master_alive = sample.kind() == SampleKind::Put;
                    if !self.master_alive {
                        master_gone_since = Instant::now();
                    }
                }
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
                    self.send_ready(Ready::JOINED, None, 0, 0).await?;
                }
                // Take in data while waiting, so that a flood cannot pile up in the channel.
                Some(raw) = self.data_rx.recv() => self.receive(raw),
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(BusError::Stalled {
                        step: self.expected_step(),
                        t_s: s_from_ns(self.last_t_ns),
                        timeout_s: waiting_since.elapsed().as_secs_f64(),
                        waiting_for: vec![format!("a grant on `{}`", self.grant_key)],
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
                        if again.step <= grant.step || !again.act {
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
        self.ahead.begin(&grant);
        self.history.push_back((grant.step, grant.t_ns, Vec::new()));
        retain_last_two_periods(&mut self.history);
        tracing::debug!(member = %self.name, step = grant.step, t_s = s_from_ns(grant.t_ns), "step granted");
        Ok(Step::Run { grant, inbox })
    }

    /// A checked grant: a later step to act in (returned), or a repeat of one already taken, or a
    /// request to republish (both answered by republishing).
    async fn take_grant(&mut self, grant: Grant) -> Result<Option<Grant>, BusError> {
        if grant.act && grant.step >= self.expected_step() {
            return Ok(Some(grant));
        }
        self.republish_for(grant.step).await?;
        Ok(None)
    }

    /// Step `step` was granted again: somebody lacks what it expects. Publish again what this member
    /// published in the steps before `step` in the last two batch periods it was granted steps in,
    /// and the Ready of `step` if it was sent. That covers every message a granted member can still
    /// lack: a member takes messages in the step after they were published, at the same instant; a
    /// sink, or a member on its passive keys, at the latest at the first step of the next batch period
    /// with a step ([`batch_due`]), so from the period before; everything older was taken, because no
    /// step starts before every member granted the one before it is ready. Receivers refuse the copies
    /// they already have.
    async fn republish_for(&mut self, step: u64) -> Result<(), BusError> {
        for (_, _, sent) in self.history.iter().filter(|(s, _, _)| *s < step) {
            for s in sent {
                self.outlet.reput(s).await?;
            }
        }
        match self.last_ready {
            Some((s, next_event_ns, digest, t_ns)) if s == step => {
                self.send_ready(s, next_event_ns, digest, t_ns).await
            }
            _ if self.last_step.is_none() => self.send_ready(Ready::JOINED, None, 0, 0).await,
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
        if self.sink {
            return Err(BusError::Protocol(format!(
                "`{}` is a sink and published on `{key}`: a sink publishes nothing",
                self.name
            )));
        }
        let sent = self.outlet.put(key, payload).await?;
        self.ahead.published(key);
        *self.published.entry(key.to_owned()).or_insert(0) += 1;
        if let Some((_, _, log)) = self.history.back_mut() {
            log.push(sent);
        }
        Ok(())
    }

    /// Reports the current step done: `next_event_ns` is when this member must next act on its own.
    pub async fn done(&mut self, next_event_ns: Option<u64>, digest: u64) -> Result<(), BusError> {
        if self.sink && next_event_ns.is_some() {
            return Err(BusError::Protocol(format!(
                "`{}` is a sink and asked for an event: a sink keeps no timers",
                self.name
            )));
        }
        let step = self
            .last_step
            .ok_or_else(|| BusError::Protocol("done() before any grant".into()))?;
        self.send_ready(step, next_event_ns, digest, self.ahead.acted_ns)
            .await
    }

    /// After acting in the current step (at its time, or at the time this returned last), with
    /// `next_event_ns` its next own event: the time to act at again within this step, with no new
    /// messages, if the grant allows it ([`Grant::horizon_ns`]): the event is before the horizon,
    /// and nothing it published in the step wakes a member, and it has run ahead fewer than
    /// [`MAX_RUN_AHEAD`] times. Then act at that time and ask again; else report [`Member::done`].
    /// Acting only at the grant's time is always correct; this saves the master a step per event.
    pub fn run_ahead(&mut self, next_event_ns: Option<u64>) -> Option<u64> {
        let t = self.ahead.next(next_event_ns)?;
        self.last_t_ns = t;
        Some(t)
    }

    async fn send_ready(
        &mut self,
        step: u64,
        next_event_ns: Option<u64>,
        digest: u64,
        t_ns: u64,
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
            subscriptions: if step == Ready::JOINED {
                self.subscription_keys.clone()
            } else {
                Vec::new()
            },
            sink: self.sink && step == Ready::JOINED,
            passive: if step == Ready::JOINED {
                self.passive_keys.clone()
            } else {
                Vec::new()
            },
            t_ns,
        };
        let key = self.ready_key.clone();
        // A new publication each time, repeats included: the master refuses duplicates as replays.
        self.outlet.put(&key, encode(&ready)).await?;
        self.last_ready = Some((step, next_event_ns, digest, t_ns));
        Ok(())
    }

    fn subscribed_to(&mut self, key: &str) -> bool {
        if let Some(&known) = self.interest.get(key) {
            return known;
        }
        let known = match KeyExpr::new(key) {
            Ok(k) => self.subscriptions.iter().any(|(sub, _)| sub.includes(&k)),
            Err(_) => false,
        };
        // Keys in grants are the master's, a few per node: bounded like the streams.
        if self.interest.len() < MAX_STREAMS {
            self.interest.insert(key.to_owned(), known);
        }
        known
    }

    fn available(&self, key: &str) -> u64 {
        self.streams.get(key).map_or(0, Stream::available)
    }
}

/// The most times a member acts again within one step ([`Member::run_ahead`]), so that a member asking
/// for the same instant again and again still reports; the master and [`crate::memory`] hold to it.
pub const MAX_RUN_AHEAD: u32 = 64;

/// What a member knows of its run-ahead in the current step: the rule of [`Member::run_ahead`], which
/// [`crate::memory`] follows too.
#[derive(Default)]
pub(crate) struct RunAhead {
    /// The key expressions whose messages wake a member, from step 0's grant.
    wakers: Vec<KeyExpr<'static>>,
    /// Per key published on: whether its messages wake a member.
    waking: BTreeMap<String, bool>,
    /// The grant's horizon.
    horizon_ns: Option<u64>,
    /// When the member last acted in the step.
    acted_ns: u64,
    /// Whether something it published in the step wakes a member.
    woke: bool,
    /// Times it ran ahead in the step.
    times: u32,
}

impl RunAhead {
    /// With `wakers` known from the start (as in memory).
    pub(crate) fn with_wakers(wakers: Vec<KeyExpr<'static>>) -> Self {
        Self {
            wakers,
            ..Self::default()
        }
    }

    /// A step granted: `grant`'s horizon, and its wakers if it lists them.
    fn begin(&mut self, grant: &Grant) {
        if !grant.wakers.is_empty() {
            self.wakers = grant
                .wakers
                .iter()
                .filter_map(|k| KeyExpr::new(k.clone()).ok())
                .collect();
            self.waking.clear();
        }
        self.begin_at(grant.t_ns, grant.horizon_ns);
    }

    /// A step at `t_ns` with `horizon_ns`.
    pub(crate) fn begin_at(&mut self, t_ns: u64, horizon_ns: Option<u64>) {
        self.horizon_ns = horizon_ns;
        self.acted_ns = t_ns;
        self.woke = false;
        self.times = 0;
    }

    /// When the member last acted in the step.
    pub(crate) fn acted_ns(&self) -> u64 {
        self.acted_ns
    }

    /// The member published on `key`.
    pub(crate) fn published(&mut self, key: &str) {
        if self.woke || self.horizon_ns.is_none() {
            return;
        }
        let wakers = &self.wakers;
        self.woke = *self.waking.entry(key.to_owned()).or_insert_with(|| {
            KeyExpr::new(key.to_owned()).is_ok_and(|k| wakers.iter().any(|w| w.includes(&k)))
        });
    }

    /// [`Member::run_ahead`]'s rule.
    pub(crate) fn next(&mut self, next_event_ns: Option<u64>) -> Option<u64> {
        let horizon = self.horizon_ns?;
        let t = next_event_ns?.max(self.acted_ns);
        if self.woke || self.times >= MAX_RUN_AHEAD || t >= horizon {
            return None;
        }
        self.times += 1;
        self.acted_ns = t;
        Some(t)
    }
}

/// Drops the entries of `history` (in step order, so in time order) older than the last two batch
/// periods ([`BATCH_PERIOD_NS`]) it has entries in. That covers its last two instants too.
fn retain_last_two_periods<T>(history: &mut VecDeque<(u64, u64, T)>) {
    let period = |t: u64| t / BATCH_PERIOD_NS;
    let Some(&(_, last, _)) = history.back() else {
        return;
    };
    let before = history
        .iter()
        .rev()
        .map(|(_, t, _)| period(*t))
        .find(|&p| p < period(last))
        .unwrap_or(period(last));
    while history.front().is_some_and(|(_, t, _)| period(*t) < before) {
        history.pop_front();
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

/// The clock's rule after a step at `t_ns`, shared by the master and [`crate::memory`]: if what was
/// published `wakes` a member, a microstep at the same time (so that messages are handled at the time
/// they were sent); else the earliest `next_event_ns` any member asked for (an event in the past is
/// now); None when there is none by `end_ns` (the run is complete). Messages that wake nobody (a
/// sink's, passive keys', keys nobody reads) are handed out with a later step, so they cost no step of
/// their own. More than [`MAX_MICROSTEPS`] steps in a row at one instant (members answering each other,
/// or one asking for the past again and again) is an error.
pub(crate) fn advance(
    t_ns: u64,
    wakes: bool,
    next_event_ns: Option<u64>,
    end_ns: u64,
    microsteps: &mut u32,
) -> Result<Option<u64>, BusError> {
    let next = if wakes {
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

/// Messages that do not wake their reader (a sink's, passive keys') are handed out at the first step
/// in each period of this much simulated time, if the reader is not granted a step before: a batch a
/// simulated second, not one a step (a ten-AUV mission has about four steps a second).
pub const BATCH_PERIOD_NS: u64 = 1_000_000_000;

/// Whether a step at `t_ns`, after a step at `last_t_ns` (None: it is the first), hands out the
/// messages waiting for a batch: whether it is the first step of its [`BATCH_PERIOD_NS`]. The rule is
/// the master's and [`crate::memory`]'s.
pub(crate) fn batch_due(last_t_ns: Option<u64>, t_ns: u64) -> bool {
    last_t_ns.is_none_or(|last| t_ns / BATCH_PERIOD_NS > last / BATCH_PERIOD_NS)
}

/// The horizon of step `step` granted to one member alone ([`Grant::horizon_ns`]), shared by the
/// master and [`crate::memory`]: none in step 0 (where everyone acts) or for a `sink`; else the
/// earliest of the other members' next events `others_next`, and at most just after `end_ns`.
pub(crate) fn horizon_of(
    step: u64,
    sink: bool,
    others_next: impl Iterator<Item = u64>,
    end_ns: u64,
) -> Option<u64> {
    (step > 0 && !sink).then(|| others_next.fold(end_ns.saturating_add(1), u64::min))
}

/// The error for a member that published in the run's last step, which hands it only messages that
/// do not wake it (shared by the master and [`crate::memory`]): handling those publishes nothing,
/// and nobody would take what it published.
pub(crate) fn published_in_last_step(member: &str, key: &str) -> BusError {
    BusError::Protocol(format!(
        "`{member}` published on `{key}` in the run's last step, given only messages on its passive \
         keys: handling those publishes nothing"
    ))
}

/// When `ready`'s member last acted in step `step` at `t_ns`, granted with `horizon`: the step's time,
/// or a later one before the horizon. Any other is a protocol error, naming the member.
fn checked_time(
    ready: &Ready,
    step: u64,
    t_ns: u64,
    horizon: Option<u64>,
) -> Result<u64, BusError> {
    let ahead_ok = horizon.is_some_and(|h| ready.t_ns < h);
    if ready.t_ns == t_ns || (ready.t_ns > t_ns && ahead_ok) {
        return Ok(ready.t_ns);
    }
    Err(BusError::Protocol(format!(
        "`{}` says it acted at {} s in step {step}, granted at {} s{}",
        ready.member,
        s_from_ns(ready.t_ns),
        s_from_ns(t_ns),
        match horizon {
            Some(h) => format!(" up to {} s", s_from_ns(h)),
            None => " with no horizon".into(),
        }
    )))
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
    readies: Inbox,
    liveliness: Inbox,
    /// Members' statuses: one that says its member stopped ends the run at once.
    statuses: Inbox,
    outlet: Outlet,
    /// Messages published so far per key, from the members' latest Ready.
    counts: BTreeMap<String, u64>,
    /// Members whose liveliness token is gone, and since when.
    absent: BTreeMap<String, Instant>,
    /// Each member's incarnation, fixed by its first Ready, and duplicate detection on its Readies.
    member_origins: BTreeMap<String, (u64, SeqWindow)>,
    /// What each member subscribes to, from its joining Ready.
    interests: BTreeMap<String, Vec<KeyExpr<'static>>>,
    /// Those of each member's subscriptions whose messages wake it: all but its passive ones, none
    /// of a sink's.
    wakers: BTreeMap<String, Vec<KeyExpr<'static>>>,
    /// The members subscribed to each key published on so far: those its messages wake, and those
    /// that take them in batches (sinks, and members for which the key is passive).
    audience: BTreeMap<String, Audience>,
    /// Each member's last Ready: its next event and its digest.
    last: BTreeMap<String, (Option<u64>, u64)>,
    /// The keys published on so far that each member subscribes to, in key order.
    keys_of: BTreeMap<String, Vec<String>>,
    /// The members that joined as sinks.
    sinks: BTreeSet<String>,
    /// The members with messages waiting that did not wake them (sinks', passive keys').
    batched: BTreeSet<String>,
}

/// Who reads a key: the members its messages wake, and those that take them in batches.
#[derive(Clone, Debug, Default)]
struct Audience {
    woken: BTreeSet<String>,
    batched: BTreeSet<String>,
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
        let members: BTreeSet<String> = members.into_iter().collect();
        let readies = Inbox::subscribe(session, keys::sim_ready_any(mission)).await?;
        let liveliness = Inbox::liveliness(session, keys::node_any(mission)).await?;
        let statuses = Inbox::subscribe(session, keys::status_any(mission)).await?;
        let mut outlet = Outlet::new(
            session,
            wire::table::members::WORLD_SIM,
            CongestionControl::Block,
        );
        for member in &members {
            outlet.declare(&keys::sim_grant(mission, member)).await?;
        }
        outlet.declare(&keys::sim_stop(mission)).await?;
        Ok(Self {
            mission: mission.to_owned(),
            members,
            timing,
            rejections,
            readies,
            liveliness,
            statuses,
            outlet,
            counts: BTreeMap::new(),
            absent: BTreeMap::new(),
            member_origins: BTreeMap::new(),
            interests: BTreeMap::new(),
            wakers: BTreeMap::new(),
            audience: BTreeMap::new(),
            last: BTreeMap::new(),
            keys_of: BTreeMap::new(),
            sinks: BTreeSet::new(),
            batched: BTreeSet::new(),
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

    /// Takes in a member's joining Ready: what it subscribes to, and which of that wakes it.
    fn join(&mut self, ready: &Ready) {
        let exprs = |keys: &mut dyn Iterator<Item = &String>| -> Vec<KeyExpr<'static>> {
            keys.filter_map(|k| KeyExpr::new(k.clone()).ok()).collect()
        };
        let member = ready.member.clone();
        self.interests
            .insert(member.clone(), exprs(&mut ready.subscriptions.iter()));
        let wakers = if ready.sink {
            self.sinks.insert(member.clone());
            Vec::new()
        } else {
            exprs(
                &mut ready
                    .subscriptions
                    .iter()
                    .filter(|k| !ready.passive.contains(k)),
            )
        };
        self.wakers.insert(member, wakers);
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
                            self.join(&ready);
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
        // The members woken by what was published in the step before: they act in this one.
        let mut woken: BTreeSet<String> = BTreeSet::new();
        let mut last_t_ns: Option<u64> = None;
        loop {
            on_step(step, t_ns);
            let involved = self.involved(step, t_ns, batch_due(last_t_ns, t_ns), &woken);
            let horizon = self.horizon(step, &involved, end_ns);
            let readies = self.grant(&involved, step, t_ns, horizon).await?;
            let mut published = BTreeSet::new();
            // When the step's last action was: its time, or later if its member ran ahead.
            let mut acted_ns = t_ns;
            for (member, ready) in readies {
                acted_ns = acted_ns.max(checked_time(&ready, step, t_ns, horizon)?);
                for (key, n) in &ready.published {
                    if self.count(key) < *n {
                        self.set_count(key, *n);
                        published.insert(key.clone());
                    }
                }
                self.last
                    .insert(member, (ready.next_event_ns, ready.digest));
            }
            // Every member's digest, in name order: the granted members' new ones, the others' last;
            // sinks left out.
            let mut next: Option<u64> = None;
            for member in &self.members {
                let (next_event, member_digest) =
                    self.last.get(member).copied().unwrap_or((None, 0));
                if !self.sinks.contains(member) {
                    fold(&mut digest, member, member_digest);
                }
                if let Some(t) = next_event {
                    next = Some(next.map_or(t, |n: u64| n.min(t)));
                }
            }
            woken = self.take_in(&published);
            step += 1;
            last_t_ns = Some(t_ns);
            match advance(acted_ns, !woken.is_empty(), next, end_ns, &mut microsteps)? {
                Some(t) => t_ns = t,
                None => {
                    t_ns = acted_ns;
                    self.flush_batched(step, t_ns).await?;
                    return Ok(RunSummary {
                        steps: step,
                        final_t_ns: t_ns,
                        digest: digest.value(),
                    });
                }
            }
        }
    }

    /// The members that what was published on the keys `published` wakes; the others that read
    /// them are filed as having messages waiting ([`Master::batched`]).
    fn take_in(&mut self, published: &BTreeSet<String>) -> BTreeSet<String> {
        let mut woken = BTreeSet::new();
        for key in published {
            self.audience_of(key);
            let audience = &self.audience[key];
            woken.extend(audience.woken.iter().cloned());
            self.batched.extend(audience.batched.iter().cloned());
        }
        woken
    }

    /// The members granted step `step` at `t_ns`: all of them in step 0; later, those `woken` by what
    /// was published in the step before and those whose next event is due. Sinks and members with
    /// messages waiting on their passive keys only are granted only when a batch is due
    /// ([`batch_due`]), and at the end.
    fn involved(
        &mut self,
        step: u64,
        t_ns: u64,
        batch: bool,
        woken: &BTreeSet<String>,
    ) -> BTreeSet<String> {
        if step == 0 {
            return self.members.clone();
        }
        let mut involved: BTreeSet<String> = self
            .last
            .iter()
            .filter(|(_, (next, _))| next.is_some_and(|e| e <= t_ns))
            .map(|(m, _)| m.clone())
            .collect();
        involved.extend(woken.iter().cloned());
        if batch {
            involved.append(&mut self.batched);
        }
        for member in &involved {
            self.batched.remove(member);
        }
        involved
    }

    /// The horizon of step `step`'s grant to `involved` ([`Grant::horizon_ns`]): when it is one member's
    /// (not a sink's, and not step 0, where everyone acts), the earliest next event of every other
    /// member, and at most just after `end_ns`: until then nobody else acts unless woken.
    fn horizon(&self, step: u64, involved: &BTreeSet<String>, end_ns: u64) -> Option<u64> {
        let mut only = involved.iter();
        let (Some(member), None) = (only.next(), only.next()) else {
            return None;
        };
        let others = self
            .last
            .iter()
            .filter(|(m, _)| *m != member)
            .filter_map(|(_, (next, _))| *next);
        horizon_of(step, self.sinks.contains(member), others, end_ns)
    }

    /// Every member's wakers, for step 0's grants ([`Grant::wakers`]).
    fn all_wakers(&self) -> Vec<String> {
        let all: BTreeSet<String> = self
            .wakers
            .values()
            .flatten()
            .map(|k| k.as_str().to_owned())
            .collect();
        all.into_iter().collect()
    }

    /// The run is over: grants the members with messages waiting (sinks, passive keys) a last step
    /// (`step`, at `t_ns`; not counted, not folded) and waits for them. Nothing may be published in
    /// it: nobody would take it.
    async fn flush_batched(&mut self, step: u64, t_ns: u64) -> Result<(), BusError> {
        let pending = std::mem::take(&mut self.batched);
        if pending.is_empty() {
            return Ok(());
        }
        let readies = self.grant(&pending, step, t_ns, None).await?;
        for (member, ready) in readies {
            if let Some((key, _)) = ready.published.iter().find(|(k, n)| self.count(k) < *n) {
                return Err(published_in_last_step(&member, key));
            }
        }
        Ok(())
    }

    /// Grants `step` at `t_ns` to `members`, with `horizon`, and waits for their Readies.
    async fn grant(
        &mut self,
        members: &BTreeSet<String>,
        step: u64,
        t_ns: u64,
        horizon: Option<u64>,
    ) -> Result<BTreeMap<String, Ready>, BusError> {
        let wakers = if step == 0 {
            self.all_wakers()
        } else {
            Vec::new()
        };
        let grants: Vec<(String, Vec<u8>)> = members
            .iter()
            .map(|m| {
                let grant = Grant {
                    horizon_ns: horizon,
                    wakers: wakers.clone(),
                    ..self.grant_for(m, step, t_ns, true)
                };
                (m.clone(), encode(&grant))
            })
            .collect();
        for (member, payload) in &grants {
            self.outlet
                .put(&keys::sim_grant(&self.mission, member), payload.clone())
                .await?;
        }
        self.collect_readies(step, t_ns, &grants).await
    }

    /// The members subscribed to `key`.
    fn audience_of(&mut self, key: &str) -> &Audience {
        if !self.audience.contains_key(key) {
            let mut audience = Audience::default();
            if let Ok(k) = KeyExpr::new(key.to_owned()) {
                for (member, subs) in &self.interests {
                    if !subs.iter().any(|s| s.includes(&k)) {
                        continue;
                    }
                    if self.wakers[member].iter().any(|s| s.includes(&k)) {
                        audience.woken.insert(member.clone());
                    } else {
                        audience.batched.insert(member.clone());
                    }
                }
            }
            self.audience.insert(key.to_owned(), audience);
        }
        &self.audience[key]
    }

    /// Messages published on `key` so far.
    fn count(&self, key: &str) -> u64 {
        self.counts.get(key).copied().unwrap_or(0)
    }

    /// Records `n` messages published on `key`; a key seen for the first time is filed under the
    /// members subscribed to it (in key order: the order their inboxes are in).
    fn set_count(&mut self, key: &str, n: u64) {
        if let Some(count) = self.counts.get_mut(key) {
            *count = n;
            return;
        }
        self.counts.insert(key.to_owned(), n);
        let audience = self.audience_of(key);
        let members: Vec<String> = audience
            .woken
            .iter()
            .chain(&audience.batched)
            .cloned()
            .collect();
        for member in members {
            let keys = self.keys_of.entry(member).or_default();
            if let Err(at) = keys.binary_search_by(|k| k.as_str().cmp(key)) {
                keys.insert(at, key.to_owned());
            }
        }
    }

    /// `member`'s grant of `step`: the counts of the keys it subscribes to.
    fn grant_for(&mut self, member: &str, step: u64, t_ns: u64, act: bool) -> Grant {
        let expect = self.keys_of.get(member).map_or_else(Vec::new, |keys| {
            keys.iter().map(|k| (k.clone(), self.count(k))).collect()
        });
        Grant {
            step,
            t_ns,
            expect,
            act,
            horizon_ns: None,
            wakers: Vec::new(),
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
        grants: &[(String, Vec<u8>)],
    ) -> Result<BTreeMap<String, Ready>, BusError> {
        let granted: BTreeSet<&String> = grants.iter().map(|(m, _)| m).collect();
        let mut readies = BTreeMap::new();
        let started = Instant::now();
        let mut progress = started;
        let mut retry = tokio::time::interval_at(started + RETRY_INTERVAL, RETRY_INTERVAL);
        while readies.len() < granted.len() {
            // With a member away, wait for it up to the grace period; else up to the step timeout.
            let deadline = match self.absent.values().min() {
                Some(&since) => since + self.timing.grace,
                None => progress + self.timing.step_timeout,
            };
            tokio::select! {
                r = self.readies.recv_async() => {
                    let r = r.map_err(|e| BusError::Protocol(format!("ready subscription closed: {e}")))?;
                    let Some(ready) = self.checked_ready(&r) else { continue };
                    if ready.step == step && granted.contains(&ready.member) {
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
                    tracing::debug!(step, waiting_for = ?granted.iter().filter(|m| !readies.contains_key(**m)).collect::<Vec<_>>(), "granting the step again");
                    // New publications, so that members can tell them from replays. The members not
                    // granted the step are asked to republish their last step's messages.
                    for (member, grant) in grants {
                        self.outlet.put(&keys::sim_grant(&self.mission, member), grant.clone()).await?;
                    }
                    let others: Vec<String> = self.members.iter().filter(|m| !granted.contains(m)).cloned().collect();
                    for member in others {
                        let again = encode(&self.grant_for(&member, step, t_ns, false));
                        self.outlet.put(&keys::sim_grant(&self.mission, &member), again).await?;
                    }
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
                        waiting_for: granted.iter().filter(|m| !readies.contains_key(**m)).map(|m| format!("Ready from `{m}`")).collect(),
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ready_may_say_a_later_time_only_before_its_grants_horizon() {
        let ready = |t_ns| Ready {
            member: "m".into(),
            step: 4,
            next_event_ns: None,
            published: vec![],
            digest: 0,
            subscriptions: vec![],
            sink: false,
            passive: vec![],
            t_ns,
        };
        assert_eq!(checked_time(&ready(10), 4, 10, None).unwrap(), 10);
        assert_eq!(checked_time(&ready(15), 4, 10, Some(20)).unwrap(), 15);
        for (t, horizon) in [(15, None), (20, Some(20)), (5, Some(20))] {
            let err = checked_time(&ready(t), 4, 10, horizon)
                .unwrap_err()
                .to_string();
            assert!(err.contains("`m` says it acted at"), "{err}");
        }
    }

    #[test]
    fn history_keeps_the_last_two_batch_periods() {
        const S: u64 = BATCH_PERIOD_NS;
        let mut h: VecDeque<(u64, u64, ())> = VecDeque::new();
        for (step, t) in [(0, 0), (1, 0), (2, S / 2), (3, 10 * S), (4, 10 * S)] {
            h.push_back((step, t, ()));
            retain_last_two_periods(&mut h);
        }
        let steps = |h: &VecDeque<(u64, u64, ())>| h.iter().map(|e| e.0).collect::<Vec<_>>();
        // Two instants in one period count as one period.
        assert_eq!(steps(&h), [0, 1, 2, 3, 4]);
        h.push_back((7, 10 * S + S / 4, ()));
        retain_last_two_periods(&mut h);
        assert_eq!(steps(&h), [0, 1, 2, 3, 4, 7]);
        h.push_back((8, 25 * S, ()));
        retain_last_two_periods(&mut h);
        assert_eq!(steps(&h), [3, 4, 7, 8]);
        h.push_back((9, 70 * S, ()));
        retain_last_two_periods(&mut h);
        assert_eq!(steps(&h), [8, 9]);
    }
}
