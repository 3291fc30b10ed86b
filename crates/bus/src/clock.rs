//! The lockstep simulation clock over Zenoh.
//!
//! One [`Master`] (in world-sim) and a [`Member`] per simulated process. Each step:
//! 1. the master publishes a [`Grant`] for step k at time t_k, listing how many messages each key
//!    expression has carried so far (`expect`);
//! 2. each member waits for the grant and for every message the grant expects on the keys it subscribes
//!    to, takes exactly those (in key order, then arrival order: the same order on every run), acts at
//!    t_k, publishes its outputs through its `Member` (which counts them), and reports [`Ready`] with its
//!    next own event;
//! 3. when every member is ready, the master grants step k + 1: at the same time t_k if anything was
//!    published in step k (a microstep, so that messages are handled at the time they were sent), else at
//!    the earliest event any member asked for. With no event left, the run is complete.
//!
//! Nothing here reads the wall clock except to detect failures: a member whose liveliness token
//! disappears, or a step that does not complete within the step timeout, stops the run with an error
//! naming the member, the step, and what was awaited.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

use tokio::sync::mpsc;
use zenoh::handlers::FifoChannelHandler;
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use wire::sim::{Grant, Ready, Stop};
use wire::{decode, encode, keys, s_from_ns};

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

/// Every bus message of the simulation is sent with the same priority, so that one link never reorders
/// them, and blocks rather than drops under congestion: in simulation the channel emulator, not the
/// bus, decides what is lost.
const SIM_PRIORITY: Priority = Priority::Data;

fn samples(sample: &Sample) -> (String, Vec<u8>) {
    (
        sample.key_expr().as_str().to_owned(),
        sample.payload().to_bytes().into_owned(),
    )
}

fn decode_sample<T: wire::Message>(sample: &Sample) -> Result<T, BusError> {
    let (key, payload) = samples(sample);
    decode(&payload).map_err(|source| BusError::Decode { key, source })
}

async fn declare_publisher(session: &Session, key: String) -> Result<Publisher<'static>, BusError> {
    session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .priority(SIM_PRIORITY)
        .await
        .map_err(BusError::zenoh(format!("declaring a publisher on `{key}`")))
}

/// Waits until `publisher` has a matching subscriber, so that a first message is not published into the
/// void.
async fn wait_matching(
    publisher: &Publisher<'_>,
    timeout: Duration,
    what: &str,
) -> Result<(), BusError> {
    let key = publisher.key_expr().to_string();
    let listener = publisher
        .matching_listener()
        .await
        .map_err(BusError::zenoh(format!(
            "listening for subscribers of `{key}`"
        )))?;
    let matching = publisher
        .matching_status()
        .await
        .map_err(BusError::zenoh(format!("matching status of `{key}`")))?
        .matching();
    if matching {
        return Ok(());
    }
    let wait = async {
        while let Ok(status) = listener.recv_async().await {
            if status.matching() {
                return true;
            }
        }
        false
    };
    match tokio::time::timeout(timeout, wait).await {
        Ok(true) => Ok(()),
        _ => Err(BusError::Config(format!(
            "nobody subscribed to `{key}` within {} s: is {what} running and connected to the same router?",
            timeout.as_secs_f64()
        ))),
    }
}

/// A simulated process's side of the clock, and its only way to subscribe and publish during a run.
pub struct Member {
    session: Session,
    mission: String,
    name: String,
    step_timeout: Duration,
    grants: Subscriber<FifoChannelHandler<Sample>>,
    stops: Subscriber<FifoChannelHandler<Sample>>,
    ready: Publisher<'static>,
    data_tx: mpsc::UnboundedSender<(String, Vec<u8>)>,
    data_rx: mpsc::UnboundedReceiver<(String, Vec<u8>)>,
    subscriptions: Vec<(KeyExpr<'static>, Subscriber<()>)>,
    /// Received and not yet handed out, per key, in arrival order.
    pending: BTreeMap<String, VecDeque<Vec<u8>>>,
    /// Handed out so far, per key.
    consumed: BTreeMap<String, u64>,
    publishers: BTreeMap<String, Publisher<'static>>,
    /// Published so far, per key; reported in every Ready.
    published: BTreeMap<String, u64>,
    token: Option<LivelinessToken>,
    last_step: Option<u64>,
}

impl Member {
    /// A member called `name` of `mission`'s clock. Subscribe and declare outputs, then [`Member::join`].
    pub async fn new(
        session: Session,
        mission: &str,
        name: &str,
        step_timeout: Duration,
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
        let ready = declare_publisher(&session, keys::sim_ready(mission, name)).await?;
        let (data_tx, data_rx) = mpsc::unbounded_channel();
        Ok(Self {
            session,
            mission: mission.to_owned(),
            name: name.to_owned(),
            step_timeout,
            grants,
            stops,
            ready,
            data_tx,
            data_rx,
            subscriptions: Vec::new(),
            pending: BTreeMap::new(),
            consumed: BTreeMap::new(),
            publishers: BTreeMap::new(),
            published: BTreeMap::new(),
            token: None,
            last_step: None,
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

    /// Subscribes to `key` (wildcards allowed); messages on it arrive in [`Step::Run`]'s inbox.
    pub async fn subscribe(&mut self, key: &str) -> Result<(), BusError> {
        let key_expr =
            KeyExpr::new(key.to_owned()).map_err(BusError::zenoh(format!("key `{key}`")))?;
        let tx = self.data_tx.clone();
        let subscriber = self
            .session
            .declare_subscriber(key_expr.clone())
            .callback(move |sample| {
                // The receiver lives as long as the member; a send fails only while it is dropped.
                let _ = tx.send(samples(&sample));
            })
            .await
            .map_err(BusError::zenoh(format!("subscribing to `{key}`")))?;
        self.subscriptions.push((key_expr, subscriber));
        Ok(())
    }

    /// Declares the publisher for `key` ahead of the run, so that subscribers know of it early.
    pub async fn declare_output(&mut self, key: &str) -> Result<(), BusError> {
        if !self.publishers.contains_key(key) {
            let publisher = declare_publisher(&self.session, key.to_owned()).await?;
            self.publishers.insert(key.to_owned(), publisher);
        }
        Ok(())
    }

    /// Announces this member (liveliness token, then a first Ready) once its subscriptions are in place.
    pub async fn join(&mut self, timeout: Duration) -> Result<(), BusError> {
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
        wait_matching(&self.ready, timeout, "the clock master (world-sim)").await?;
        self.send_ready(Ready::JOINED, None, 0).await
    }

    /// Waits for the next grant and the messages it expects, or for the end of the run.
    pub async fn next_step(&mut self) -> Result<Step, BusError> {
        let timeout = self.step_timeout;
        let grant = tokio::select! {
            sample = self.grants.recv_async() => {
                let sample = sample.map_err(|e| BusError::Protocol(format!("grant subscription closed: {e}")))?;
                decode_sample::<Grant>(&sample)?
            }
            sample = self.stops.recv_async() => {
                let sample = sample.map_err(|e| BusError::Protocol(format!("stop subscription closed: {e}")))?;
                return Ok(Step::Stop(decode_sample::<Stop>(&sample)?));
            }
            _ = tokio::time::sleep(timeout) => {
                return Err(BusError::Stalled {
                    step: self.last_step.map_or(0, |s| s + 1),
                    t_s: f64::NAN,
                    timeout_s: timeout.as_secs_f64(),
                    waiting_for: vec![format!("a grant on `{}`", keys::sim_grant(&self.mission))],
                });
            }
        };
        let expected_step = self.last_step.map_or(0, |s| s + 1);
        if grant.step != expected_step {
            return Err(BusError::Protocol(format!(
                "member `{}` expected step {expected_step} but was granted step {}",
                self.name, grant.step
            )));
        }
        // The messages this step must hand out: on our keys, up to the counts the grant lists.
        let wanted: Vec<(String, u64)> = grant
            .expect
            .iter()
            .filter(|(key, _)| self.subscribed_to(key))
            .cloned()
            .collect();
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            while let Ok((key, payload)) = self.data_rx.try_recv() {
                self.pending.entry(key).or_default().push_back(payload);
            }
            let missing: Vec<String> = wanted
                .iter()
                .filter(|(key, n)| self.available(key) < *n)
                .map(|(key, n)| format!("{key} ({} of {n} messages)", self.available(key)))
                .collect();
            if missing.is_empty() {
                break;
            }
            match tokio::time::timeout_at(deadline, self.data_rx.recv()).await {
                Ok(Some((key, payload))) => self.pending.entry(key).or_default().push_back(payload),
                Ok(None) => return Err(BusError::Protocol("data channel closed".into())),
                Err(_) => {
                    return Err(BusError::Stalled {
                        step: grant.step,
                        t_s: s_from_ns(grant.t_ns),
                        timeout_s: timeout.as_secs_f64(),
                        waiting_for: missing,
                    })
                }
            }
        }
        let mut inbox = Vec::new();
        for (key, n) in &wanted {
            let consumed = self.consumed.entry(key.clone()).or_insert(0);
            let queue = self.pending.entry(key.clone()).or_default();
            while *consumed < *n {
                let payload = queue.pop_front().expect("counted as available");
                inbox.push(Delivery {
                    key: key.clone(),
                    payload,
                });
                *consumed += 1;
            }
        }
        self.last_step = Some(grant.step);
        tracing::debug!(member = %self.name, step = grant.step, t_s = s_from_ns(grant.t_ns), "step granted");
        Ok(Step::Run { grant, inbox })
    }

    /// Publishes `payload` on `key` (declaring its publisher on first use) and counts it.
    pub async fn publish(&mut self, key: &str, payload: Vec<u8>) -> Result<(), BusError> {
        self.declare_output(key).await?;
        let publisher = &self.publishers[key];
        publisher
            .put(payload)
            .await
            .map_err(BusError::zenoh(format!("publishing on `{key}`")))?;
        *self.published.entry(key.to_owned()).or_insert(0) += 1;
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
        &self,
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
        self.ready
            .put(encode(&ready))
            .await
            .map_err(BusError::zenoh("sending Ready"))
    }

    fn subscribed_to(&self, key: &str) -> bool {
        match KeyExpr::new(key) {
            Ok(k) => self.subscriptions.iter().any(|(sub, _)| sub.includes(&k)),
            Err(_) => false,
        }
    }

    fn available(&self, key: &str) -> u64 {
        self.consumed.get(key).copied().unwrap_or(0)
            + self.pending.get(key).map_or(0, |q| q.len() as u64)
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

/// The clock: grants steps to a fixed set of members and advances time.
pub struct Master {
    mission: String,
    members: BTreeSet<String>,
    step_timeout: Duration,
    readies: Subscriber<FifoChannelHandler<Sample>>,
    liveliness: Subscriber<FifoChannelHandler<Sample>>,
    grant: Publisher<'static>,
    stop: Publisher<'static>,
    /// Messages published so far per key, from the members' latest Ready.
    counts: BTreeMap<String, u64>,
    /// Members whose liveliness token is present.
    alive: BTreeSet<String>,
}

impl Master {
    /// The clock of `mission` for exactly `members`. Declare it before the members join.
    pub async fn new(
        session: &Session,
        mission: &str,
        members: impl IntoIterator<Item = String>,
        step_timeout: Duration,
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
        Ok(Self {
            mission: mission.to_owned(),
            members: members.into_iter().collect(),
            step_timeout,
            readies,
            liveliness,
            grant: declare_publisher(session, keys::sim_grant(mission)).await?,
            stop: declare_publisher(session, keys::sim_stop(mission)).await?,
            counts: BTreeMap::new(),
            alive: BTreeSet::new(),
        })
    }

    /// Waits until every member has joined.
    pub async fn wait_joined(&mut self, timeout: Duration) -> Result<(), BusError> {
        let mut joined = BTreeSet::new();
        let deadline = tokio::time::Instant::now() + timeout;
        while joined.len() < self.members.len() {
            let ready = tokio::select! {
                r = self.readies.recv_async() => r.map_err(|e| BusError::Protocol(format!("ready subscription closed: {e}")))?,
                l = self.liveliness.recv_async() => {
                    let l = l.map_err(|e| BusError::Protocol(format!("liveliness subscription closed: {e}")))?;
                    self.track(&l, u64::MAX)?;
                    continue;
                }
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(BusError::JoinTimeout {
                        timeout_s: timeout.as_secs_f64(),
                        missing: self.members.difference(&joined).cloned().collect(),
                    });
                }
            };
            let ready: Ready = decode_sample(&ready)?;
            if ready.step != Ready::JOINED || !self.members.contains(&ready.member) {
                return Err(BusError::Protocol(format!(
                    "unexpected Ready from `{}` for step {} while members join",
                    ready.member, ready.step
                )));
            }
            joined.insert(ready.member);
        }
        // Wait for the grant's subscribers too: every member declared them before joining.
        wait_matching(&self.grant, timeout, "every member").await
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
            self.grant
                .put(encode(&grant))
                .await
                .map_err(BusError::zenoh("sending a grant"))?;
            let readies = self.collect_readies(step, t_ns).await?;
            let mut next: Option<u64> = None;
            for (member, ready) in &readies {
                digest.u64(member.len() as u64).u64(ready.digest);
                for (key, n) in &ready.published {
                    let count = self.counts.entry(key.clone()).or_insert(0);
                    *count = (*count).max(*n);
                }
                if let Some(t) = ready.next_event_ns {
                    next = Some(next.map_or(t, |n: u64| n.min(t)));
                }
            }
            step += 1;
            if self.counts != before {
                microsteps += 1;
                if microsteps > MAX_MICROSTEPS {
                    return Err(BusError::Protocol(format!(
                        "more than {MAX_MICROSTEPS} steps at t = {} s: members keep answering each other",
                        s_from_ns(t_ns)
                    )));
                }
                continue;
            }
            microsteps = 0;
            match next {
                Some(t) if t <= end_ns => t_ns = t.max(t_ns),
                _ => {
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
        &self,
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
        self.stop
            .put(encode(&stop))
            .await
            .map_err(BusError::zenoh("sending stop"))
    }

    async fn collect_readies(
        &mut self,
        step: u64,
        t_ns: u64,
    ) -> Result<BTreeMap<String, Ready>, BusError> {
        let mut readies = BTreeMap::new();
        let deadline = tokio::time::Instant::now() + self.step_timeout;
        while readies.len() < self.members.len() {
            tokio::select! {
                r = self.readies.recv_async() => {
                    let r = r.map_err(|e| BusError::Protocol(format!("ready subscription closed: {e}")))?;
                    let ready: Ready = decode_sample(&r)?;
                    if !self.members.contains(&ready.member) {
                        return Err(BusError::Protocol(format!("Ready from `{}`, which is not a member", ready.member)));
                    }
                    if ready.step != step {
                        return Err(BusError::Protocol(format!(
                            "`{}` reported step {} during step {step}", ready.member, ready.step
                        )));
                    }
                    readies.insert(ready.member.clone(), ready);
                }
                l = self.liveliness.recv_async() => {
                    let l = l.map_err(|e| BusError::Protocol(format!("liveliness subscription closed: {e}")))?;
                    self.track(&l, step)?;
                }
                _ = tokio::time::sleep_until(deadline) => {
                    return Err(BusError::Stalled {
                        step,
                        t_s: s_from_ns(t_ns),
                        timeout_s: self.step_timeout.as_secs_f64(),
                        waiting_for: self.members.iter().filter(|m| !readies.contains_key(*m)).map(|m| format!("Ready from `{m}`")).collect(),
                    });
                }
            }
        }
        Ok(readies)
    }

    /// Follows members' liveliness; a member that goes is an error.
    fn track(&mut self, sample: &Sample, step: u64) -> Result<(), BusError> {
        let name = keys::last_chunk(sample.key_expr().as_str()).to_owned();
        if !self.members.contains(&name) {
            return Ok(());
        }
        match sample.kind() {
            SampleKind::Put => {
                self.alive.insert(name);
                Ok(())
            }
            SampleKind::Delete => {
                self.alive.remove(&name);
                Err(BusError::MemberLost { member: name, step })
            }
        }
    }

    /// The mission this clock runs.
    pub fn mission(&self) -> &str {
        &self.mission
    }
}

/// A stable hash (FNV-1a, 64 bits) of a member's state, for the digest it reports in every
/// [`Ready`]: equal states give equal digests on every run and machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Digest(u64);

impl Default for Digest {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl Digest {
    /// An empty digest.
    pub fn new() -> Self {
        Self::default()
    }

    /// Folds in `bytes`.
    pub fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        for b in bytes {
            self.0 = (self.0 ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
        self
    }

    /// Folds in `value`.
    pub fn u64(&mut self, value: u64) -> &mut Self {
        self.bytes(&value.to_le_bytes())
    }

    /// Folds in the bits of `value`.
    pub fn f64(&mut self, value: f64) -> &mut Self {
        self.u64(value.to_bits())
    }

    /// The digest so far.
    pub fn value(&self) -> u64 {
        self.0
    }
}
