//! The node driver (DESIGN 1.2): runs any [`Node`] on the lockstep clock or on the wall clock.
//!
//! The driver owns everything a process does around its node: subscribing, checking every payload's
//! origin and sequence number ([`crate::gate`]), decoding through [`Node::decode`], counting and dropping
//! what is refused, calling [`Node::step`], publishing its outbox, its liveliness token, its status, and
//! stopping on a signal. A node cannot tell which clock drives it.
//!
//! - **Lockstep** ([`ClockMode::Lockstep`]): the node is a [`Member`] of the clock; each grant's messages
//!   come in one step at the grant's time, and the Ready carries the node's next event and digest.
//! - **Wall** ([`ClockMode::Wall`]): mission time is `(UTC − epoch) × time_scale`; each payload is stepped
//!   as it arrives, the node's own events when their time comes, and the run ends at the mission's end.
//!   Out-of-order payloads within [`wire::origin::SEQ_WINDOW`] are delivered; duplicates and older ones
//!   are refused.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::time::{Duration, SystemTime};

use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use wire::node::{Node, NodeStatus, Outbox, Refusal};
use wire::origin::SeqWindow;
use wire::sim::Stop;
use wire::{keys, Header};

use crate::clock::{Member, Outlet, Raw, Step, Timing};
use crate::gate::Rejections;
use crate::process::{ProcessError, Shutdown};
use crate::BusError;

/// The wall clock of a mission: its epoch and how fast mission time runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WallClock {
    /// The UTC instant of mission time 0.
    pub epoch: SystemTime,
    /// Mission seconds per UTC second.
    pub time_scale: f64,
}

impl WallClock {
    /// Mission time now (ns; 0 before the epoch).
    pub fn now_ns(&self) -> u64 {
        match SystemTime::now().duration_since(self.epoch) {
            Ok(d) => (d.as_secs_f64() * self.time_scale * 1e9) as u64,
            Err(_) => 0,
        }
    }

    /// The tokio instant at which mission time reaches `t_ns`.
    pub fn instant_of(&self, t_ns: u64) -> tokio::time::Instant {
        let at = self.epoch + Duration::from_secs_f64(t_ns as f64 / 1e9 / self.time_scale);
        let now = tokio::time::Instant::now();
        match at.duration_since(SystemTime::now()) {
            Ok(ahead) => now + ahead,
            Err(_) => now,
        }
    }

    /// The next whole UTC second from now: the default epoch.
    pub fn next_whole_second() -> SystemTime {
        let now = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or_default();
        SystemTime::UNIX_EPOCH + Duration::from_secs(now.as_secs() + 1)
    }
}

/// Which clock drives the node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ClockMode {
    /// Simulation: world-sim's lockstep grants.
    Lockstep(Timing),
    /// Field and rehearsal: real (or scaled) time.
    Wall(WallClock),
}

/// What the driver needs besides the node.
#[derive(Clone, Debug)]
pub struct DriverConfig {
    /// The mission's name (its keys' prefix).
    pub mission: String,
    /// The mission's end (ns): payloads stamped later are refused; on the wall clock the run stops
    /// there.
    pub end_ns: u64,
    /// The clock.
    pub clock: ClockMode,
    /// Where to write the node's [`NodeStatus`] as JSON (every second and at the end), if anywhere.
    pub status_file: Option<PathBuf>,
}

/// How a driven node ended.
#[derive(Clone, Debug)]
pub struct Finished {
    /// The clock's Stop (lockstep).
    pub stop: Option<Stop>,
    /// Whether a signal stopped it.
    pub interrupted: bool,
    /// Its last status.
    pub status: NodeStatus,
}

/// How much earlier than an event the wall-clock driver wakes, to make up for the timer's resolution.
const TIMER_SLACK: Duration = Duration::from_micros(1200);

/// How far ahead of the local wall clock a payload's time may be before it is refused.
const MAX_CLOCK_SKEW: Duration = Duration::from_secs(2);

/// How often the status is published and written.
const STATUS_EVERY: Duration = Duration::from_secs(1);

/// Publishes and writes a node's status.
struct StatusReporter {
    key: String,
    member: String,
    outlet: Outlet,
    file: Option<PathBuf>,
    seq: u64,
    last: tokio::time::Instant,
}

impl StatusReporter {
    async fn new(
        session: &Session,
        mission: &str,
        member: &str,
        file: Option<PathBuf>,
    ) -> Result<Self, BusError> {
        let key = keys::status(mission, member);
        let mut outlet = Outlet::new(session, member, CongestionControl::Drop);
        outlet.declare(&key).await?;
        Ok(Self {
            key,
            member: member.to_owned(),
            outlet,
            file,
            seq: 0,
            last: tokio::time::Instant::now(),
        })
    }

    fn status(&self, t_ns: u64, rejections: &Rejections, stopped: bool) -> NodeStatus {
        NodeStatus {
            header: Header {
                t_ns,
                seq: self.seq,
            },
            member: self.member.clone(),
            incarnation: self.outlet.incarnation(),
            accepted: rejections.accepted(),
            rejected: rejections.rejected(),
            stopped,
        }
    }

    /// Publishes the status if a second has passed since it last did. Called at every step: nothing is
    /// built until a report is due.
    async fn tick(&mut self, t_ns: u64, rejections: &Rejections) -> Result<(), BusError> {
        if self.last.elapsed() >= STATUS_EVERY {
            let status = self.status(t_ns, rejections, false);
            self.publish(status, rejections).await?;
        }
        Ok(())
    }

    /// Publishes the node's last status (it stopped), and returns it.
    async fn last(&mut self, t_ns: u64, rejections: &Rejections) -> Result<NodeStatus, BusError> {
        let status = self.status(t_ns, rejections, true);
        self.publish(status, rejections).await
    }

    async fn publish(
        &mut self,
        status: NodeStatus,
        rejections: &Rejections,
    ) -> Result<NodeStatus, BusError> {
        self.last = tokio::time::Instant::now();
        self.seq += 1;
        let key = self.key.clone();
        self.outlet.put(&key, wire::encode(&status)).await?;
        if let Some(path) = &self.file {
            write_status(path, &status, rejections);
        }
        Ok(status)
    }
}

/// Writes `status` as JSON to `path`, atomically (a temporary file renamed over it), so that a reader
/// never sees half of it. A failure is logged: the status file is for the launcher's report, and losing
/// it must not stop a vehicle's process.
fn write_status(path: &std::path::Path, status: &NodeStatus, rejections: &Rejections) {
    let rejected: BTreeMap<&str, u64> = status
        .rejected
        .iter()
        .map(|(k, n)| (k.as_str(), *n))
        .collect();
    let lateness = rejections.lateness();
    let json = serde_json::json!({
        "member": status.member,
        "input_lateness_ms": {
            "n": lateness.n,
            "median": lateness.median_ms,
            "p99": lateness.p99_ms,
            "max": lateness.max_ms,
        },
        "incarnation": format!("{:016x}", status.incarnation),
        "t_s": wire::s_from_ns(status.header.t_ns),
        "accepted": status.accepted,
        "rejected_inputs": status.rejected_total(),
        "rejected_by_key": rejected,
        "frames_rejected": rejections.frames_rejected(),
        "stopped": status.stopped,
    });
    let tmp = path.with_extension("json.tmp");
    let result =
        std::fs::write(&tmp, json.to_string() + "\n").and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = result {
        tracing::warn!(path = %path.display(), "cannot write the status file: {e}");
    }
}

/// Decodes a payload for `node`, counting it accepted or refused.
fn decode_for<N: Node>(
    node: &N,
    key: &str,
    payload: &[u8],
    rejections: &Rejections,
) -> Option<N::Input> {
    match node.decode(key, payload) {
        Ok(input) => {
            rejections.accept();
            Some(input)
        }
        Err(why) => {
            rejections.reject(key, &why);
            None
        }
    }
}

/// Counts what the node refused itself.
fn count_node_rejections(out: &Outbox, rejections: &Rejections) {
    for r in &out.rejections {
        let why = Refusal::Invalid {
            message: "input",
            reason: r.reason.clone(),
        };
        match r.frame_kind {
            None => rejections.reject(&r.key, &why),
            Some(kind) => rejections.reject_frame(&r.key, kind, &why),
        }
    }
}

/// Runs `node` on `session` until the run stops, the mission ends (wall clock) or `shutdown`.
pub async fn drive<N: Node>(
    node: &mut N,
    session: &Session,
    config: &DriverConfig,
    rejections: Rejections,
    shutdown: Shutdown,
) -> Result<Finished, ProcessError> {
    match config.clock {
        ClockMode::Lockstep(timing) => {
            drive_lockstep(node, session, config, timing, rejections, shutdown).await
        }
        ClockMode::Wall(wall) => {
            drive_wall(node, session, config, wall, rejections, shutdown, None).await
        }
    }
}

/// Runs `node` on the wall clock, as [`drive`] does, with inputs from the process itself besides the
/// bus's: each input from `local` (a device's bytes, its link coming and going) is a step of its own
/// at the time it arrives, not counted among the bus's payloads. For nodes with hardware beside the
/// bus (the modem gateway); on the lockstep clock such a node cannot run, which is an error.
pub async fn drive_with_local<N: Node>(
    node: &mut N,
    session: &Session,
    config: &DriverConfig,
    rejections: Rejections,
    shutdown: Shutdown,
    local: mpsc::UnboundedReceiver<N::Input>,
) -> Result<Finished, ProcessError> {
    match config.clock {
        ClockMode::Lockstep(_) => Err(ProcessError::BadInput(format!(
            "{} talks to hardware on the wall clock: run it with --clock wall",
            node.name()
        ))),
        ClockMode::Wall(wall) => {
            drive_wall(
                node,
                session,
                config,
                wall,
                rejections,
                shutdown,
                Some(local),
            )
            .await
        }
    }
}

async fn drive_lockstep<N: Node>(
    node: &mut N,
    session: &Session,
    config: &DriverConfig,
    timing: Timing,
    rejections: Rejections,
    mut shutdown: Shutdown,
) -> Result<Finished, ProcessError> {
    let name = node.name().to_owned();
    let mut member = Member::new(
        session.clone(),
        &config.mission,
        &name,
        timing,
        rejections.clone(),
        config.end_ns,
    )
    .await?;
    for key in node.subscriptions() {
        member.subscribe(&key).await?;
    }
    for key in node.outputs() {
        member.declare_output(&key).await?;
    }
    if node.sink() {
        member.set_sink();
    }
    member.set_passive(node.passive())?;
    let mut status =
        StatusReporter::new(session, &config.mission, &name, config.status_file.clone()).await?;
    member.join().await?;
    tracing::info!(member = %name, "joined the clock");
    let mut t_ns = 0;
    let outcome = lockstep_steps(
        node,
        &mut member,
        &mut status,
        &rejections,
        &mut shutdown,
        &mut t_ns,
    )
    .await;
    node.finish();
    // The last status says the node stopped, whatever the reason: the clock ends the run at once
    // instead of waiting out the grace period for a member that will not come back.
    let last = status.last(t_ns, &rejections).await;
    let (stop, interrupted) = outcome?;
    match &stop {
        Some(stop) => {
            tracing::info!(member = %name, completed = stop.completed, reason = %stop.reason, "run stopped")
        }
        None => tracing::info!(member = %name, "stop requested"),
    }
    Ok(Finished {
        stop,
        interrupted,
        status: last?,
    })
}

/// The lockstep loop: steps until the clock's Stop (returned) or a signal (`interrupted`).
async fn lockstep_steps<N: Node>(
    node: &mut N,
    member: &mut Member,
    status: &mut StatusReporter,
    rejections: &Rejections,
    shutdown: &mut Shutdown,
    t_ns: &mut u64,
) -> Result<(Option<Stop>, bool), ProcessError> {
    loop {
        let step = tokio::select! {
            step = member.next_step() => step?,
            () = shutdown.requested() => return Ok((None, true)),
        };
        let (grant, inbox) = match step {
            Step::Stop(stop) => return Ok((Some(stop), false)),
            Step::Run { grant, inbox } => (grant, inbox),
        };
        let mut inputs: Vec<N::Input> = inbox
            .iter()
            .filter_map(|d| decode_for(node, &d.key, &d.payload, rejections))
            .collect();
        let mut at = Some(grant.t_ns);
        // At the grant's time, then at the node's own next events as long as the grant allows.
        while let Some(t) = at {
            *t_ns = t;
            let mut out = Outbox::default();
            node.step(t, std::mem::take(&mut inputs), &mut out)
                .map_err(ProcessError::Node)?;
            count_node_rejections(&out, rejections);
            for p in out.publications {
                member.publish(&p.key, p.payload).await?;
            }
            at = member.run_ahead(node.next_event_ns());
        }
        member.done(node.next_event_ns(), node.digest()).await?;
        status.tick(*t_ns, rejections).await?;
    }
}

/// The windows of the streams a wall-clock node receives, at most [`MAX_STREAMS`] of them (the oldest
/// forgotten first), so that a flood of invented incarnations cannot grow them without bound.
#[derive(Default)]
struct Windows {
    windows: BTreeMap<(String, String, u64), SeqWindow>,
    order: VecDeque<(String, String, u64)>,
}

const MAX_STREAMS: usize = 4096;

impl Windows {
    fn accept(&mut self, key: &str, sender: &str, incarnation: u64, seq: u64) -> bool {
        let id = (key.to_owned(), sender.to_owned(), incarnation);
        if !self.windows.contains_key(&id) {
            if self.order.len() >= MAX_STREAMS {
                if let Some(oldest) = self.order.pop_front() {
                    self.windows.remove(&oldest);
                }
            }
            self.order.push_back(id.clone());
        }
        self.windows.entry(id).or_default().accept(seq)
    }
}

async fn drive_wall<N: Node>(
    node: &mut N,
    session: &Session,
    config: &DriverConfig,
    wall: WallClock,
    rejections: Rejections,
    mut shutdown: Shutdown,
    mut local: Option<mpsc::UnboundedReceiver<N::Input>>,
) -> Result<Finished, ProcessError> {
    let name = node.name().to_owned();
    let mission = config.mission.clone();
    let (tx, mut rx) = mpsc::unbounded_channel::<Raw>();
    let mut subscribers = Vec::new();
    for key in node.subscriptions() {
        let tx = tx.clone();
        subscribers.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |sample| {
                    let _ = tx.send(Raw::of(&sample));
                })
                .await
                .map_err(BusError::zenoh(format!("subscribing to `{key}`")))?,
        );
    }
    // In the field a slow subscriber must not hold a vehicle's process up: drop rather than block.
    let mut outlet = Outlet::new(session, &name, CongestionControl::Drop);
    for key in node.outputs() {
        outlet.declare(&key).await?;
    }
    let mut status =
        StatusReporter::new(session, &mission, &name, config.status_file.clone()).await?;
    let token_key = keys::node(&mission, &name);
    let _token = session
        .liveliness()
        .declare_token(token_key.clone())
        .await
        .map_err(BusError::zenoh(format!(
            "declaring liveliness `{token_key}`"
        )))?;
    tracing::info!(member = %name, time_scale = wall.time_scale, "running on the wall clock");
    let mut windows = Windows::default();
    // How far ahead of this host's wall clock a payload's time may be: hosts' clocks disagree a little.
    let max_ahead_ns = (MAX_CLOCK_SKEW.as_secs_f64() * wall.time_scale * 1e9) as u64;
    let mut last_ns = 0u64;
    let mut status_tick = tokio::time::interval(STATUS_EVERY);
    let interrupted = loop {
        let now_ns = wall.now_ns().max(last_ns);
        if now_ns >= config.end_ns {
            break false;
        }
        let wake_ns = node
            .next_event_ns()
            .map_or(config.end_ns, |t| t.min(config.end_ns));
        let (inputs, floor_ns) = tokio::select! {
            raw = rx.recv() => {
                let Some(raw) = raw else { break false };
                let origin = match raw.origin(&mission, config.end_ns) {
                    Ok(origin) => origin,
                    Err(why) => { rejections.reject(&raw.key, &why); continue; }
                };
                // How late it came: its header's time is when its publisher acted on the wall clock
                // (world-sim's sensors, the planner's fixes), so this is the hop's latency plus the
                // publisher's waking; for other messages it includes their own meaning of the time.
                // A time further ahead than clocks can disagree is refused: it would move a node's
                // time past everything genuine still to come.
                if let Some(header) = wire::peek_header(&raw.payload) {
                    let now_ns = wall.now_ns();
                    if header.t_ns > now_ns.saturating_add(max_ahead_ns) {
                        rejections.reject(&raw.key, &Refusal::Invalid {
                            message: "header",
                            reason: format!(
                                "time {} s is ahead of the wall clock's {} s",
                                wire::s_from_ns(header.t_ns),
                                wire::s_from_ns(now_ns)
                            ),
                        });
                        continue;
                    }
                    if header.t_ns > 0 {
                        rejections.late(now_ns.saturating_sub(header.t_ns) as f64 / 1e6 / wall.time_scale);
                    }
                }
                // Decoded before its sequence number counts, so that garbage cannot use numbers up.
                let input = match node.decode(&raw.key, &raw.payload) {
                    Ok(input) => input,
                    Err(why) => { rejections.reject(&raw.key, &why); continue; }
                };
                if !windows.accept(&raw.key, &origin.sender, origin.incarnation, origin.seq) {
                    rejections.reject(&raw.key, &Refusal::Stale { sender: origin.sender, seq: origin.seq });
                    continue;
                }
                rejections.accept();
                (vec![input], 0)
            }
            input = async {
                match local.as_mut() {
                    Some(local) => local.recv().await,
                    None => std::future::pending().await,
                }
            } => match input {
                Some(input) => (vec![input], 0),
                // Whoever fed it is gone: nothing more will come that way.
                None => { local = None; continue; }
            },
            // Woken for an event. tokio's timer rounds a sleep up to its next millisecond: sleep until
            // just before the event and yield the last stretch, so that events (world-sim's sensors,
            // the emulator's deliveries) happen on time to a few tens of microseconds.
            () = tokio::time::sleep_until(wall.instant_of(wake_ns).checked_sub(TIMER_SLACK).unwrap_or_else(tokio::time::Instant::now)) => {
                while wall.now_ns() < wake_ns && wall.instant_of(wake_ns) > tokio::time::Instant::now() {
                    tokio::task::yield_now().await;
                }
                (Vec::new(), wake_ns)
            }
            _ = status_tick.tick() => {
                status.tick(now_ns, &rejections).await?;
                continue;
            }
            () = shutdown.requested() => break true,
        };
        let now_ns = wall.now_ns().max(last_ns).max(floor_ns);
        if now_ns >= config.end_ns {
            break false;
        }
        last_ns = now_ns;
        let mut out = Outbox::default();
        node.step(now_ns, inputs, &mut out)
            .map_err(ProcessError::Node)?;
        count_node_rejections(&out, &rejections);
        for p in out.publications {
            outlet.put(&p.key, p.payload).await?;
        }
    };
    tracing::info!(member = %name, interrupted, "stopped");
    node.finish();
    let status = status.last(last_ns, &rejections).await?;
    drop(subscribers);
    Ok(Finished {
        stop: None,
        interrupted,
        status,
    })
}
