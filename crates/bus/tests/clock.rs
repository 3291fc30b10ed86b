//! The lockstep clock over real Zenoh sessions (an embedded loopback router, every member a client,
//! multicast scouting off): messages reach their subscribers in the step after they are published, at
//! the time they were published; time jumps to the next event; the same run gives the same digest;
//! traffic from other sessions changes nothing and is counted; joining does not depend on who else
//! subscribes; a member away for less than the grace period is waited for, and what it missed is
//! published again; a vanished or silent member stops the run with its name.
//!
//! Member `localizer-a` publishes estimates on `navstack/<m>/auv/a/estimate` (its key by the node table);
//! `localizer-b` subscribes to `navstack/<m>/auv/*/estimate`. Every await is under a timeout.

use std::collections::{BTreeMap, HashSet};
use std::future::IntoFuture;
use std::time::Duration;

use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tokio::time::Instant;
use zenoh::pubsub::Subscriber;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Locality, Sample, SampleKind};

use bus::clock::{Delivery, Digest, Master, Member, RunSummary, Step, Timing};
use bus::gate::Rejections;
use bus::session::{self, BusArgs};
use bus::{BusError, Session};
use wire::nav::Estimate;
use wire::origin::Origin;
use wire::sim::{Grant, Ready, Stop};
use wire::{decode, encode, keys, Header};

const TIMEOUT: Duration = Duration::from_secs(20);
const NS: u64 = 1_000_000_000;
const END_NS: u64 = 1_000 * NS;
const A: &str = "localizer-a";
const B: &str = "localizer-b";

/// Awaits `f`, failing the test with `what` if it takes longer than [`TIMEOUT`].
async fn within<T>(what: &str, f: impl IntoFuture<Output = T>) -> T {
    tokio::time::timeout(TIMEOUT, f.into_future())
        .await
        .unwrap_or_else(|_| panic!("{what}: not done within {TIMEOUT:?}"))
}

async fn client(endpoint: &str) -> Session {
    within(
        "opening a client",
        session::open(&BusArgs::client(endpoint)),
    )
    .await
    .expect("client opens")
}

async fn router() -> (Session, String) {
    within(
        "opening the router",
        session::open_loopback_router(&[], false, None),
    )
    .await
    .expect("router")
}

/// What a run does: `a` publishes an estimate at each of its events (in units of `unit_ns`: seconds
/// unless a test says otherwise), `b` only acts at its own.
#[derive(Clone)]
struct Plan {
    mission: String,
    a_events_s: Vec<u64>,
    b_events_s: Vec<u64>,
    /// The length of the plan's time unit: the events' and [`Outcome::times_s`]'.
    unit_ns: u64,
    /// Whether b is a sink (granted its messages in batches).
    b_sink: bool,
    /// Whether b's subscription is passive (its messages do not wake b).
    b_passive: bool,
    /// Whether the members run ahead when a grant lets them ([`Member::run_ahead`]), as the node
    /// driver does.
    run_ahead: bool,
    timing: Timing,
}

impl Plan {
    /// a publishes at 0, 10, 25 and 70 s; b has an event at 30 s. Steps: 0 (t 0, a publishes),
    /// 1 (t 0, b receives), 2 (10, a), 3 (10), 4 (25, a), 5 (25), 6 (30, b's event), 7 (70, a), 8 (70).
    fn schedule(mission: &str) -> Self {
        Self {
            mission: mission.into(),
            a_events_s: vec![0, 10, 25, 70],
            b_events_s: vec![30],
            unit_ns: NS,
            b_sink: false,
            b_passive: false,
            run_ahead: false,
            timing: Timing {
                step_timeout: TIMEOUT,
                grace: TIMEOUT,
            },
        }
    }

    /// As [`Plan::schedule`], with b also having events at a's times, so that both are granted the
    /// steps of a's events (0, 2, 4, 7): the same steps at the same times.
    fn together(mission: &str) -> Self {
        Self {
            b_events_s: vec![0, 10, 25, 30, 70],
            ..Self::schedule(mission)
        }
    }

    /// a publishes every 3 s, 50 times; b only receives. 100 steps.
    fn long(mission: &str) -> Self {
        Self {
            a_events_s: (0..50).map(|k| k * 3).collect(),
            b_events_s: vec![],
            ..Self::schedule(mission)
        }
    }

    fn data_key(&self) -> String {
        keys::estimate(&self.mission, "a")
    }
}

fn estimate(t_ns: u64, seq: u64) -> Vec<u8> {
    encode(&Estimate {
        header: Header { t_ns, seq },
        position_m: [t_ns as f64 / NS as f64, 0.0],
        covariance_m2: [1.0, 0.0, 1.0],
        ranges_accepted: 0,
        ranges_rejected: 0,
    })
}

/// The time of an estimate, in units of `unit_ns`.
fn estimate_time(d: &Delivery, unit_ns: u64) -> u64 {
    decode::<Estimate>(&d.payload)
        .expect("an estimate")
        .header
        .t_ns
        / unit_ns
}

/// Stops a member's script at a step, after it took the grant and before it acts on it: it says so on
/// `reached`, then waits for `release` (forever if there is none: a member that never reports).
struct Hold {
    step: u64,
    reached: oneshot::Sender<()>,
    release: Option<oneshot::Receiver<()>>,
}

fn hold(step: u64) -> (Hold, oneshot::Receiver<()>, oneshot::Sender<()>) {
    let (reached_tx, reached_rx) = oneshot::channel();
    let (release_tx, release_rx) = oneshot::channel();
    let hold = Hold {
        step,
        reached: reached_tx,
        release: Some(release_rx),
    };
    (hold, reached_rx, release_tx)
}

fn stall(step: u64) -> (Hold, oneshot::Receiver<()>) {
    let (reached_tx, reached_rx) = oneshot::channel();
    let hold = Hold {
        step,
        reached: reached_tx,
        release: None,
    };
    (hold, reached_rx)
}

/// A member that acts at the times in `events_s`, publishing an estimate stamped with the event's time
/// on `out` each time, and records everything it receives (its digest folds in every delivery). With
/// `run_ahead`, it acts at its later events within a step as far as the grant lets it.
async fn run_member(
    mut member: Member,
    out: Option<String>,
    events_s: Vec<u64>,
    unit_ns: u64,
    run_ahead: bool,
    mut hold: Option<Hold>,
) -> Result<Vec<(u64, Delivery)>, BusError> {
    member.join().await?;
    let mut received = Vec::new();
    let mut digest = Digest::new();
    let mut seq = 0;
    let mut events = events_s.into_iter().map(|s| s * unit_ns).peekable();
    loop {
        match member.next_step().await? {
            Step::Stop(_) => return Ok(received),
            Step::Run { grant, inbox } => {
                if hold.as_ref().is_some_and(|h| h.step == grant.step) {
                    let h = hold.take().expect("checked");
                    let _ = h.reached.send(());
                    match h.release {
                        Some(release) => release.await.expect("released"),
                        None => std::future::pending().await,
                    }
                }
                for d in &inbox {
                    digest
                        .u64(grant.t_ns)
                        .bytes(d.key.as_bytes())
                        .bytes(&d.payload);
                }
                received.extend(inbox.into_iter().map(|d| (grant.t_ns, d)));
                let mut now = Some(grant.t_ns);
                while let Some(t) = now {
                    while events.peek().is_some_and(|&e| e <= t) {
                        let e = events.next().expect("peeked");
                        if let Some(key) = &out {
                            member.publish(key, estimate(e, seq)).await?;
                            seq += 1;
                        }
                    }
                    now = if run_ahead {
                        member.run_ahead(events.peek().copied())
                    } else {
                        None
                    };
                    if let Some(t) = now {
                        digest.u64(t);
                    }
                }
                member.done(events.peek().copied(), digest.value()).await?;
            }
        }
    }
}

async fn member_a(session: Session, plan: &Plan, rejections: Rejections) -> Member {
    let mut a = Member::new(session, &plan.mission, A, plan.timing, rejections, END_NS)
        .await
        .expect("member a");
    a.declare_output(&plan.data_key()).await.expect("output");
    a
}

async fn member_b(session: Session, plan: &Plan, rejections: Rejections) -> Member {
    let mut b = Member::new(session, &plan.mission, B, plan.timing, rejections, END_NS)
        .await
        .expect("member b");
    let key = format!("navstack/{}/auv/*/estimate", plan.mission);
    b.subscribe(&key).await.expect("subscription");
    if plan.b_sink {
        b.set_sink();
    }
    if plan.b_passive {
        b.set_passive(vec![key]).expect("b subscribes to it");
    }
    b
}

async fn master(session: &Session, plan: &Plan, rejections: Rejections) -> Master {
    Master::new(
        session,
        &plan.mission,
        [A.to_string(), B.to_string()],
        plan.timing,
        rejections,
    )
    .await
    .expect("master")
}

type MemberTask = JoinHandle<Result<Vec<(u64, Delivery)>, BusError>>;
type MasterTask = JoinHandle<Result<(RunSummary, Vec<u64>), BusError>>;

/// Waits for the members, runs the clock to the end, stops the members; returns the summary and every
/// step's time (in the plan's units).
fn spawn_master(mut master: Master, plan: &Plan) -> MasterTask {
    let unit_ns = plan.unit_ns;
    tokio::spawn(async move {
        master.wait_joined(TIMEOUT).await?;
        let mut times = Vec::new();
        let summary = master
            .run(0, END_NS, |_, t| times.push(t / unit_ns))
            .await?;
        master
            .stop(true, "done", summary.steps, summary.digest)
            .await?;
        Ok((summary, times))
    })
}

fn spawn_a(a: Member, plan: &Plan, hold: Option<Hold>) -> MemberTask {
    tokio::spawn(run_member(
        a,
        Some(plan.data_key()),
        plan.a_events_s.clone(),
        plan.unit_ns,
        plan.run_ahead,
        hold,
    ))
}

fn spawn_b(b: Member, plan: &Plan, hold: Option<Hold>) -> MemberTask {
    tokio::spawn(run_member(
        b,
        None,
        plan.b_events_s.clone(),
        plan.unit_ns,
        plan.run_ahead,
        hold,
    ))
}

/// The sessions and refusal counts of one run.
struct Parts {
    master: Session,
    a: Session,
    b: Session,
    master_rejections: Rejections,
    a_rejections: Rejections,
    b_rejections: Rejections,
}

impl Parts {
    async fn on(endpoint: &str) -> Self {
        Self::split(endpoint, endpoint).await
    }

    /// b on its own router.
    async fn split(endpoint: &str, b_endpoint: &str) -> Self {
        Self {
            master: client(endpoint).await,
            a: client(endpoint).await,
            b: client(b_endpoint).await,
            master_rejections: Rejections::new(),
            a_rejections: Rejections::new(),
            b_rejections: Rejections::new(),
        }
    }
}

struct Running {
    master: MasterTask,
    a: MemberTask,
    b: MemberTask,
}

/// Declares the master, then the members, and starts them all.
async fn start(plan: &Plan, parts: &Parts, hold_a: Option<Hold>, hold_b: Option<Hold>) -> Running {
    let m = master(&parts.master, plan, parts.master_rejections.clone()).await;
    let a = member_a(parts.a.clone(), plan, parts.a_rejections.clone()).await;
    let b = member_b(parts.b.clone(), plan, parts.b_rejections.clone()).await;
    Running {
        a: spawn_a(a, plan, hold_a),
        b: spawn_b(b, plan, hold_b),
        master: spawn_master(m, plan),
    }
}

/// What a run produced: what must be the same on every run of a plan.
#[derive(Debug, PartialEq)]
struct Outcome {
    summary: RunSummary,
    times_s: Vec<u64>,
    received_by_b: Vec<(u64, Delivery)>,
}

impl Outcome {
    /// What b received: (the step's time, the estimate's time), in units of `unit_ns`.
    fn received(&self, unit_ns: u64) -> Vec<(u64, u64)> {
        self.received_by_b
            .iter()
            .map(|(t, d)| (t / unit_ns, estimate_time(d, unit_ns)))
            .collect()
    }
}

async fn finish(run: Running) -> Outcome {
    let (summary, times_s) = within("the run", run.master)
        .await
        .expect("master task")
        .expect("the run completes");
    within("member a", run.a)
        .await
        .expect("member a task")
        .expect("member a");
    let received_by_b = within("member b", run.b)
        .await
        .expect("member b task")
        .expect("member b");
    Outcome {
        summary,
        times_s,
        received_by_b,
    }
}

/// The plan run on a fresh router with nobody else on it.
async fn clean_run(plan: &Plan) -> Outcome {
    let (_router, endpoint) = router().await;
    let parts = Parts::on(&endpoint).await;
    let outcome = finish(start(plan, &parts, None, None).await).await;
    for r in [
        &parts.master_rejections,
        &parts.a_rejections,
        &parts.b_rejections,
    ] {
        assert_eq!(r.rejected(), vec![], "nothing to refuse in a clean run");
    }
    outcome
}

/// A payload as it travelled: key, bytes, attachment.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct Captured {
    key: String,
    payload: Vec<u8>,
    attachment: Option<Vec<u8>>,
}

impl Captured {
    fn of(sample: &Sample) -> Self {
        Self {
            key: sample.key_expr().as_str().to_owned(),
            payload: sample.payload().to_bytes().into_owned(),
            attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
        }
    }

    fn origin(&self) -> Option<Origin> {
        decode(self.attachment.as_deref()?).ok()
    }

    fn is_ready(&self, mission: &str, member: &str, step: u64) -> bool {
        self.key == keys::sim_ready(mission, member)
            && decode::<Ready>(&self.payload).is_ok_and(|r| r.step == step)
    }

    /// A grant of `step`, to any member.
    fn is_grant(&self, mission: &str, step: u64) -> bool {
        self.key.starts_with(&keys::sim_grant(mission, ""))
            && decode::<Grant>(&self.payload).is_ok_and(|g| g.step == step)
    }
}

/// A plain session's subscriptions to everything of a mission, the clock's keys included (others'
/// publications only), keeping what it saw.
struct Tap {
    _subscribers: Vec<Subscriber<()>>,
    samples: tokio::sync::mpsc::UnboundedReceiver<Sample>,
    seen: Vec<Captured>,
}

impl Tap {
    /// How many times the message with sequence number `seq` on `key` was seen.
    fn copies(&self, key: &str, seq: u64) -> usize {
        self.seen
            .iter()
            .filter(|c| c.key == key && c.origin().is_some_and(|o| o.seq == seq))
            .count()
    }

    async fn new(session: &Session, mission: &str) -> Self {
        let (tx, samples) = tokio::sync::mpsc::unbounded_channel();
        let mut subscribers = Vec::new();
        for key in keys::everything(mission) {
            let tx = tx.clone();
            let subscriber = within(
                "declaring the tap",
                session
                    .declare_subscriber(key)
                    .allowed_origin(Locality::Remote)
                    .callback(move |sample| {
                        let _ = tx.send(sample);
                    }),
            )
            .await
            .expect("tap");
            subscribers.push(subscriber);
        }
        Self {
            _subscribers: subscribers,
            samples,
            seen: Vec::new(),
        }
    }

    /// Reads until a sample satisfies `pred` (one already seen counts).
    async fn until(&mut self, what: &str, pred: impl Fn(&Captured) -> bool) -> Captured {
        if let Some(c) = self.seen.iter().find(|c| pred(c)) {
            return c.clone();
        }
        within(what, async {
            loop {
                let sample = self.samples.recv().await.expect("tap open");
                let c = Captured::of(&sample);
                self.seen.push(c.clone());
                if pred(&c) {
                    return c;
                }
            }
        })
        .await
    }

    /// Distinct samples seen so far, in order of arrival.
    fn distinct(&self) -> Vec<Captured> {
        let mut once = HashSet::new();
        self.seen
            .iter()
            .filter(|c| once.insert((*c).clone()))
            .cloned()
            .collect()
    }
}

async fn put_raw(session: &Session, c: &Captured) {
    within(
        "an outsider's put",
        session
            .put(c.key.clone(), c.payload.clone())
            .attachment(c.attachment.clone())
            .congestion_control(CongestionControl::Block)
            .priority(Priority::Data),
    )
    .await
    .expect("outsider's put");
}

/// Forgeries per key from [`forgeries`].
const FORGERIES_PER_KEY: u64 = 4;

/// What an outsider sends on the data key and each clock key while step `step` runs: garbage with no
/// attachment; a valid encoding with no attachment; the same with an attachment that is no Origin; the
/// same with an Origin naming a sender that does not publish on the key. Each valid one would change the
/// run if it were taken: an estimate, a grant of the next step at another time, a Ready completing the
/// step for a member, a Stop.
fn forgeries(mission: &str, step: u64) -> Vec<Captured> {
    let ready = |member: &str| {
        encode(&Ready {
            member: member.into(),
            step,
            next_event_ns: Some(1),
            published: vec![],
            digest: 0,
            subscriptions: vec![],
            sink: false,
            passive: vec![],
            t_ns: 5 * NS,
        })
    };
    let grant = encode(&Grant {
        step: step + 1,
        t_ns: 5 * NS + 1,
        expect: vec![],
        act: true,
        horizon_ns: None,
        wakers: vec![],
    });
    let streams = [
        (keys::estimate(mission, "a"), estimate(NS + 1, 99), B),
        (keys::sim_grant(mission, A), grant.clone(), A),
        (keys::sim_grant(mission, B), grant, A),
        (keys::sim_ready(mission, A), ready(A), B),
        (keys::sim_ready(mission, B), ready(B), A),
        (
            keys::sim_stop(mission),
            encode(&Stop {
                completed: false,
                reason: "forged".into(),
                steps: 0,
                digest: 0,
            }),
            A,
        ),
    ];
    let mut out = Vec::new();
    for (key, valid, not_owner) in streams {
        let with = |payload: &[u8], attachment: Option<Vec<u8>>| Captured {
            key: key.clone(),
            payload: payload.to_vec(),
            attachment,
        };
        out.push(with(b"\xffgarbage", None));
        out.push(with(&valid, None));
        out.push(with(&valid, Some(b"\x00not an origin".to_vec())));
        out.push(with(
            &valid,
            Some(encode(&Origin {
                sender: not_owner.into(),
                incarnation: 7,
                seq: step,
            })),
        ));
    }
    out
}

fn count(rejections: &Rejections, key: &str) -> u64 {
    rejections
        .rejected()
        .into_iter()
        .find(|(k, _)| k == key)
        .map_or(0, |(_, n)| n)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_arrive_in_the_next_step_at_their_time_and_time_jumps_to_events() {
    let plan = Plan::schedule("t1");
    let outcome = clean_run(&plan).await;
    // Each of a's events is followed by a microstep at the same time, in which b receives it.
    assert_eq!(outcome.times_s, vec![0, 0, 10, 10, 25, 25, 30, 70, 70]);
    assert_eq!(outcome.summary.steps, 9);
    assert_eq!(outcome.summary.final_t_ns, 70 * NS);
    assert_eq!(
        outcome.received(NS),
        vec![(0, 0), (10, 10), (25, 25), (70, 70)]
    );
    assert!(outcome
        .received_by_b
        .iter()
        .all(|(_, d)| d.key == plan.data_key()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_passive_key_wakes_nobody_and_its_messages_wait_for_a_later_step() {
    let plan = Plan {
        b_passive: true,
        ..Plan::schedule("t1p")
    };
    let outcome = clean_run(&plan).await;
    // No microsteps: a's estimates wake nobody. b takes each at the next step, each of which is in
    // a later second (10, 25, its own event at 30), and the last one in the run's last step (at 70,
    // not counted), where before it took each in a microstep at its time.
    assert_eq!(outcome.times_s, vec![0, 10, 25, 30, 70]);
    assert_eq!(outcome.summary.steps, 5);
    assert_eq!(
        outcome.received(NS),
        vec![(10, 0), (25, 10), (30, 25), (70, 70)]
    );
    assert_eq!(clean_run(&plan).await, outcome);
}

/// a publishes at 0, 0.3, 0.5 and 1.2 s; b, on a passive key, has an event at 0.3 s. Times in tenths
/// of a second.
fn within_a_second(mission: &str) -> Plan {
    Plan {
        a_events_s: vec![0, 3, 5, 12],
        b_events_s: vec![3],
        unit_ns: NS / 10,
        b_passive: true,
        timing: Timing {
            step_timeout: Duration::from_secs(5),
            grace: Duration::from_secs(10),
        },
        ..Plan::schedule(mission)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_that_wake_nobody_are_handed_out_once_a_simulated_second() {
    let plan = within_a_second("t1s");
    let outcome = clean_run(&plan).await;
    // b takes the estimate of 0 s in the step of its own event (0.3 s). Those of 0.3 and 0.5 s wait
    // through the step at 0.5 s for the first step of the next second (1.2 s), the last one for the
    // run's last step.
    assert_eq!(outcome.times_s, vec![0, 3, 5, 12]);
    assert_eq!(outcome.summary.steps, 4);
    assert_eq!(
        outcome.received(plan.unit_ns),
        vec![(3, 0), (12, 3), (12, 5), (12, 12)]
    );
    assert_eq!(clean_run(&plan).await, outcome);

    // A sink, with no events of its own, takes them the same way.
    let sink = Plan {
        b_events_s: vec![],
        b_passive: false,
        b_sink: true,
        ..within_a_second("t1t")
    };
    let outcome = clean_run(&sink).await;
    assert_eq!(outcome.times_s, vec![0, 3, 5, 12]);
    assert_eq!(
        outcome.received(plan.unit_ns),
        vec![(12, 0), (12, 3), (12, 5), (12, 12)]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_alone_runs_ahead_through_its_quiet_events() {
    // b has events at 30, 31 and 32 s, where it publishes nothing; a's next is at 70 s.
    let plan = |mission: &str, run_ahead: bool| Plan {
        b_events_s: vec![30, 31, 32],
        run_ahead,
        ..Plan::schedule(mission)
    };
    let stepwise = clean_run(&plan("t1r", false)).await;
    assert_eq!(
        stepwise.times_s,
        vec![0, 0, 10, 10, 25, 25, 30, 31, 32, 70, 70]
    );
    let ahead = clean_run(&plan("t1r", true)).await;
    // a, alone at 10 and 25 s, publishes what wakes b, so it stops there: b's microsteps follow.
    // Granted the microstep at 25 s alone, with a's 70 s as the horizon, b acts at 30, 31 and 32 s
    // in that step.
    assert_eq!(ahead.times_s, vec![0, 0, 10, 10, 25, 25, 70, 70]);
    assert_eq!(ahead.summary.steps, 8);
    assert_eq!(ahead.received_by_b, stepwise.received_by_b);
    assert_eq!(ahead.summary.final_t_ns, 70 * NS);
    assert_eq!(clean_run(&plan("t1r", true)).await, ahead);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_runs_ahead_through_what_wakes_nobody_up_to_the_run_end() {
    let stepwise = clean_run(&within_a_second("t1u")).await;
    let plan = Plan {
        run_ahead: true,
        ..within_a_second("t1u")
    };
    let ahead = clean_run(&plan).await;
    // Granted 0.5 s alone (b has no event left), a publishes its estimates of 0.5 and 1.2 s in that
    // one step: they wake nobody (b's key is passive). b takes them in the run's last step.
    assert_eq!(ahead.times_s, vec![0, 3, 5]);
    assert_eq!(ahead.summary.final_t_ns, 12 * NS / 10);
    assert_eq!(ahead.received_by_b, stepwise.received_by_b);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_passive_key_must_be_subscribed_to() {
    let (router, endpoint) = router().await;
    let plan = Plan::schedule("t1q");
    let mut b = member_b(client(&endpoint).await, &plan, Rejections::new()).await;
    let err = b
        .set_passive(vec!["navstack/t1q/truth/*".into()])
        .unwrap_err();
    assert!(
        err.to_string()
            .contains("`navstack/t1q/truth/*` passive but does not subscribe"),
        "{err}"
    );
    drop(router);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_run_gives_the_same_digest() {
    let plan = Plan::long("t2");
    let first = clean_run(&plan).await;
    let second = clean_run(&plan).await;
    assert_eq!(first.received_by_b.len(), 50);
    assert_eq!(first.summary.steps, 100);
    assert_eq!(first, second);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_that_leaves_is_waited_for_then_named() {
    let (_router, endpoint) = router().await;
    let grace = Duration::from_millis(1500);
    let plan = Plan {
        a_events_s: (0..1000).collect(),
        b_events_s: (0..1000).collect(),
        timing: Timing {
            step_timeout: TIMEOUT,
            grace,
        },
        ..Plan::schedule("t3")
    };
    let parts = Parts::on(&endpoint).await;
    // b stops at step 5; then its session closes, as when its process dies.
    let (at_5, reached) = stall(5);
    let run = start(&plan, &parts, None, Some(at_5)).await;
    within("b reaching step 5", reached)
        .await
        .expect("b reaches step 5");
    run.b.abort();
    within("closing b's session", parts.b.close())
        .await
        .expect("b's session closes");
    let gone = Instant::now();
    let err = within("the run", run.master)
        .await
        .expect("master task")
        .unwrap_err();
    let waited = gone.elapsed();
    match &err {
        BusError::MemberLost {
            member,
            step,
            grace_s,
        } => {
            assert_eq!(member, B);
            assert_eq!(*step, 5);
            assert_eq!(*grace_s, 1.5);
        }
        other => panic!("expected MemberLost, got {other}"),
    }
    assert!(
        waited >= grace,
        "gave up after {waited:?}, before the grace period"
    );
    let text = err.to_string();
    assert!(text.contains(B) && text.contains("step 5"), "{text}");
    run.a.abort();
}

// Re-grants (every 500 ms) make the other member repeat its Ready: only a first Ready is progress, so
// the step timeout still runs out.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_member_stalls_the_step_with_its_name() {
    let (_router, endpoint) = router().await;
    let step_timeout = Duration::from_millis(1500);
    let plan = Plan {
        a_events_s: (0..100).collect(),
        b_events_s: (0..100).collect(),
        timing: Timing {
            step_timeout,
            grace: TIMEOUT,
        },
        ..Plan::schedule("t4")
    };
    let parts = Parts::on(&endpoint).await;
    let (at_3, reached) = stall(3);
    let run = start(&plan, &parts, None, Some(at_3)).await;
    within("b reaching step 3", reached)
        .await
        .expect("b reaches step 3");
    let silent = Instant::now();
    let err = within("the run", run.master)
        .await
        .expect("master task")
        .unwrap_err();
    assert!(silent.elapsed() >= step_timeout - Duration::from_millis(100));
    let text = err.to_string();
    match err {
        BusError::Stalled {
            step, waiting_for, ..
        } => {
            assert_eq!(step, 3);
            assert_eq!(waiting_for, vec![format!("Ready from `{B}`")]);
        }
        other => panic!("expected Stalled, got {other}"),
    }
    assert!(text.contains("step 3") && text.contains(B), "{text}");
    run.a.abort();
    run.b.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_that_never_joins_is_named() {
    let (_router, endpoint) = router().await;
    let plan = Plan::schedule("t5");
    let master_session = client(&endpoint).await;
    let mut master = Master::new(
        &master_session,
        &plan.mission,
        [A.to_string(), "localizer-ghost".to_string()],
        plan.timing,
        Rejections::new(),
    )
    .await
    .unwrap();
    let a = member_a(client(&endpoint).await, &plan, Rejections::new()).await;
    let a = spawn_a(a, &plan, None);
    let err = within(
        "waiting for the members",
        master.wait_joined(Duration::from_millis(1500)),
    )
    .await
    .unwrap_err();
    match err {
        BusError::JoinTimeout { missing, .. } => {
            assert_eq!(missing, vec!["localizer-ghost".to_string()])
        }
        other => panic!("expected JoinTimeout, got {other}"),
    }
    a.abort();
}

#[test]
fn a_client_without_a_router_is_a_clear_error() {
    let args = BusArgs {
        connect: vec![],
        ..BusArgs::client("x")
    };
    let err = args.config().unwrap_err().to_string();
    assert!(err.contains("--connect"), "{err}");
}

/// While the run goes, an outsider answers every grant it sees with a round of forgeries on the data
/// key and every clock key, and replays (once) every distinct sample it captured, payload and
/// attachment unchanged: grants, Readies, estimates.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn outsider_traffic_changes_nothing() {
    let plan = Plan::long("t6");
    let clean = clean_run(&plan).await;

    let (_router, endpoint) = router().await;
    let parts = Parts::on(&endpoint).await;
    let outsider = client(&endpoint).await;
    let mut tap = Tap::new(&outsider, &plan.mission).await;
    let (done_tx, mut done_rx) = oneshot::channel::<()>();
    let mission = plan.mission.clone();
    let flood = tokio::spawn(async move {
        let mut replayed = HashSet::new();
        let (mut rounds, mut replays) = (0u64, 0u64);
        loop {
            let sample = tokio::select! {
                _ = &mut done_rx => break,
                sample = tap.samples.recv() => sample.expect("tap open"),
            };
            let c = Captured::of(&sample);
            if !replayed.insert(c.clone()) {
                continue;
            }
            if c.key.starts_with(&keys::sim_grant(&mission, "")) {
                let step = decode::<Grant>(&c.payload).expect("a grant").step;
                for forged in forgeries(&mission, step) {
                    put_raw(&outsider, &forged).await;
                }
                rounds += 1;
            }
            put_raw(&outsider, &c).await;
            replays += 1;
        }
        (rounds, replays)
    });
    let outcome = finish(start(&plan, &parts, None, None).await).await;
    let _ = done_tx.send(());
    let (rounds, replays) = within("the outsider", flood).await.expect("outsider");

    assert_eq!(outcome, clean, "the outsider changed the run");
    eprintln!(
        "outsider: {rounds} rounds of forgeries, {replays} replays; refused by b {:?}, a {:?}, master {:?}",
        parts.b_rejections.rejected(),
        parts.a_rejections.rejected(),
        parts.master_rejections.rejected()
    );
    assert!(
        rounds >= 50 && replays >= 200,
        "{rounds} rounds, {replays} replays"
    );
    let m = &plan.mission;
    for (who, rejections, key) in [
        ("b", &parts.b_rejections, plan.data_key()),
        ("b", &parts.b_rejections, keys::sim_grant(m, B)),
        ("b", &parts.b_rejections, keys::sim_stop(m)),
        ("a", &parts.a_rejections, keys::sim_grant(m, A)),
        ("a", &parts.a_rejections, keys::sim_stop(m)),
        ("master", &parts.master_rejections, keys::sim_ready(m, A)),
        ("master", &parts.master_rejections, keys::sim_ready(m, B)),
    ] {
        assert!(
            count(rejections, &key) > 0,
            "{who} refused nothing on {key}: {:?}",
            rejections.rejected()
        );
    }
    // a subscribes to nothing but the clock; the master only to Readies.
    assert_eq!(count(&parts.a_rejections, &plan.data_key()), 0);
}

/// One round of forgeries and replays, sent while the run is held at step 6 (a has taken the grant and
/// not reported; b has reported), is refused and counted exactly once by every receiver.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_outsider_payload_is_refused_and_counted_once() {
    let plan = Plan::schedule("t7");
    let clean = clean_run(&plan).await;

    let (router, endpoint) = router().await;
    let parts = Parts::on(&endpoint).await;
    let outsider = client(&endpoint).await;
    let mut tap = Tap::new(&outsider, &plan.mission).await;
    // The router's own subscription to a marker the outsider sends after its round: when the router has
    // routed the marker, it has routed (queued to every subscriber's link) the whole round before it.
    let marker_key = "outsider/marker";
    let marker = within(
        "declaring the marker",
        router.declare_subscriber(marker_key),
    )
    .await
    .expect("marker subscriber");
    // Step 6 (t = 30 s, b's event, only b granted): a published nothing in step 5, so re-grants of
    // step 6 (the master's, every 500 ms while b is held, to b and, without `act`, to a; and the
    // outsider's replay) make nobody republish data.
    let (at_6, reached, release) = hold(6);
    let run = start(&plan, &parts, None, Some(at_6)).await;
    within("b reaching step 6", reached)
        .await
        .expect("b reaches step 6");
    let m = plan.mission.clone();
    let grant_6 = tap.until("grant 6", |c| c.is_grant(&m, 6)).await;
    assert_eq!(
        grant_6.key,
        keys::sim_grant(&m, B),
        "only b is granted step 6"
    );
    let before = [
        parts.master_rejections.rejected(),
        parts.a_rejections.rejected(),
        parts.b_rejections.rejected(),
    ];

    let data_replays: Vec<Captured> = tap
        .distinct()
        .into_iter()
        .filter(|c| c.key == plan.data_key())
        .collect();
    assert_eq!(data_replays.len(), 3, "a's estimates at 0, 10 and 25 s");
    // Not the joining Readies: a member's first one may have reached the tap but not the master (its
    // subscription still on the way to the router), so its replay would be new to the master.
    let ready_replays: Vec<Captured> = tap
        .distinct()
        .into_iter()
        .filter(|c| {
            c.key.starts_with(&keys::sim_ready(&m, ""))
                && decode::<Ready>(&c.payload).is_ok_and(|r| r.step != Ready::JOINED)
        })
        .collect();
    for c in forgeries(&m, 6)
        .iter()
        .chain(&data_replays)
        .chain(&ready_replays)
        .chain([&grant_6])
    {
        put_raw(&outsider, c).await;
    }
    put_raw(
        &outsider,
        &Captured {
            key: marker_key.into(),
            payload: vec![],
            attachment: None,
        },
    )
    .await;
    within("the router routing the marker", marker.recv_async())
        .await
        .expect("marker");
    release.send(()).expect("b is held");
    let outcome = finish(run).await;
    tap.until("the Stop", |c| c.key == keys::sim_stop(&m)).await;
    assert_eq!(outcome, clean, "the outsider changed the run");

    let delta = |rejections: &Rejections, before: &[(String, u64)]| -> BTreeMap<String, u64> {
        let before: BTreeMap<_, _> = before.iter().cloned().collect();
        rejections
            .rejected()
            .into_iter()
            .map(|(k, n)| {
                let was = before.get(&k).copied().unwrap_or(0);
                (k, n - was)
            })
            .filter(|(_, n)| *n > 0)
            .collect()
    };
    let expect =
        |pairs: &[(String, u64)]| -> BTreeMap<String, u64> { pairs.iter().cloned().collect() };
    let f = FORGERIES_PER_KEY;
    // Replays are duplicates: of Readies the master refuses, of the grant both members refuse (the
    // master's own repeats are new publications), of estimates b refuses.
    let replayed = |member: &str| {
        ready_replays
            .iter()
            .filter(|c| c.key == keys::sim_ready(&m, member))
            .count() as u64
    };
    assert_eq!(
        delta(&parts.master_rejections, &before[0]),
        expect(&[
            (keys::sim_ready(&m, A), f + replayed(A)),
            (keys::sim_ready(&m, B), f + replayed(B))
        ])
    );
    assert_eq!(
        delta(&parts.a_rejections, &before[1]),
        expect(&[(keys::sim_grant(&m, A), f), (keys::sim_stop(&m), f)])
    );
    // a republishes estimates only when it sees step 5 or 8 again (it published in steps 4 and 7): only
    // if the master re-granted one of them (it took more than 500 ms) does b refuse more than we sent.
    let regranted = [5, 8]
        .into_iter()
        .any(|step| tap.seen.iter().filter(|c| c.is_grant(&m, step)).count() > 1);
    let b_delta = delta(&parts.b_rejections, &before[2]);
    let sent_on_data = f + data_replays.len() as u64;
    if regranted {
        eprintln!(
            "step 5 or 8 was granted again: b may also have refused a's republished estimates"
        );
        assert!(b_delta[&plan.data_key()] >= sent_on_data, "{b_delta:?}");
    } else {
        assert_eq!(b_delta[&plan.data_key()], sent_on_data, "{b_delta:?}");
    }
    assert_eq!(b_delta[&keys::sim_grant(&m, B)], f + 1, "{b_delta:?}");
    assert_eq!(b_delta[&keys::sim_stop(&m)], f, "{b_delta:?}");
    assert_eq!(b_delta.len(), 3, "{b_delta:?}");
}

/// Members are started before the master, with an outside subscriber on everything of the mission
/// declared before any of them: their first Ready goes to the outsider only, and the run must still
/// start (a member repeats its Ready until the first grant).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn joining_does_not_depend_on_who_else_subscribes() {
    let mut outcomes = Vec::new();
    for _ in 0..10 {
        let plan = Plan::schedule("t8");
        let (_router, endpoint) = router().await;
        let outsider = client(&endpoint).await;
        let mut tap = Tap::new(&outsider, &plan.mission).await;
        let parts = Parts::on(&endpoint).await;
        let a = member_a(parts.a.clone(), &plan, parts.a_rejections.clone()).await;
        let b = member_b(parts.b.clone(), &plan, parts.b_rejections.clone()).await;
        let a = spawn_a(a, &plan, None);
        let b = spawn_b(b, &plan, None);
        let m = plan.mission.clone();
        tap.until("a's first Ready", |c| c.is_ready(&m, A, Ready::JOINED))
            .await;
        tap.until("b's first Ready", |c| c.is_ready(&m, B, Ready::JOINED))
            .await;
        let master = master(&parts.master, &plan, parts.master_rejections.clone()).await;
        let run = Running {
            master: spawn_master(master, &plan),
            a,
            b,
        };
        outcomes.push(finish(run).await);
    }
    assert_eq!(outcomes[0].summary.steps, 9);
    assert!(outcomes.iter().all(|o| *o == outcomes[0]), "{outcomes:?}");
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// A second router, listening on `port` and connected to the first (at `upstream`); multicast and
/// gossip scouting off.
async fn relay(port: u16, upstream: &str) -> Session {
    let mut config = zenoh::Config::default();
    for (key, value) in [
        ("mode", r#""router""#.to_owned()),
        ("listen/endpoints", format!(r#"["tcp/127.0.0.1:{port}"]"#)),
        ("connect/endpoints", format!(r#"["{upstream}"]"#)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/exit_on_failure", "true".into()),
    ] {
        config.insert_json5(key, &value).expect(key);
    }
    within("opening the relay router", zenoh::open(config))
        .await
        .expect("relay router")
}

/// b is a client of a second router, which is closed and opened again (same port) while the run is held
/// at `held_step` (a has taken the grant; b has reported it). If `release_while_away`, a acts and
/// reports while b is away; else only once b is back. Returns the outcome, how long b was away (as
/// the master's router saw its liveliness token) and the tap of everything the master's side saw.
async fn run_with_relay_restart(
    plan: &Plan,
    held_step: u64,
    release_while_away: bool,
) -> (Outcome, Duration, Tap) {
    let (_router, endpoint) = router().await;
    let port = free_port();
    let relay_endpoint = format!("tcp/127.0.0.1:{port}");
    let relay_session = relay(port, &endpoint).await;
    let parts = Parts::split(&endpoint, &relay_endpoint).await;
    let observer = client(&endpoint).await;
    let m = plan.mission.clone();
    let mut tap = Tap::new(&observer, &m).await;
    let tokens = within(
        "declaring the liveliness observer",
        observer.liveliness().declare_subscriber(keys::node(&m, B)),
    )
    .await
    .expect("liveliness subscriber");
    let b_token = |kind: SampleKind| {
        let tokens = &tokens;
        async move {
            loop {
                let sample = tokens.recv_async().await.expect("liveliness open");
                if sample.kind() == kind {
                    return;
                }
            }
        }
    };

    let (held, reached, release) = hold(held_step);
    let run = start(plan, &parts, Some(held), None).await;
    within("a reaching the held step", reached)
        .await
        .expect("a reaches the step");
    tap.until("b's Ready for the held step", |c| {
        c.is_ready(&m, B, held_step)
    })
    .await;

    within("closing the relay", relay_session.close())
        .await
        .expect("relay closes");
    within("b's token going", b_token(SampleKind::Delete)).await;
    let away = Instant::now();
    let mut release = Some(release);
    if release_while_away {
        let release = release.take().expect("not sent yet");
        release.send(()).expect("a is held");
        // a's Ready is sent after everything a published for the step: once it is here, that was
        // published while b could not receive it.
        tap.until("a's Ready for the held step", |c| {
            c.is_ready(&m, A, held_step)
        })
        .await;
    }
    let relay_session = relay(port, &endpoint).await;
    within("b's token coming back", b_token(SampleKind::Put)).await;
    let away_for = away.elapsed();
    if let Some(release) = release {
        release.send(()).expect("a is held");
    }
    let outcome = finish(run).await;
    tap.until("the Stop", |c| c.key == keys::sim_stop(&m)).await;
    drop(relay_session);
    (outcome, away_for, tap)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_away_for_less_than_the_grace_period_is_waited_for() {
    let plan = Plan {
        timing: Timing {
            step_timeout: Duration::from_secs(5),
            grace: Duration::from_secs(10),
        },
        ..Plan::together("t9")
    };
    let clean = clean_run(&plan).await;
    // Held at step 7, released only once b is back: while b is away, the master waits for a's Ready.
    let (outcome, away_for, _) = run_with_relay_restart(&plan, 7, false).await;
    eprintln!("b away for {away_for:?} (relay restarted, released after)");
    assert_eq!(outcome, clean);
    assert!(away_for < plan.timing.grace);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grant_and_a_message_lost_while_a_member_was_away_are_sent_again() {
    let plan = Plan {
        timing: Timing {
            step_timeout: Duration::from_secs(5),
            grace: Duration::from_secs(10),
        },
        ..Plan::together("t10")
    };
    let clean = clean_run(&plan).await;
    let m = plan.mission.clone();
    let data_key = plan.data_key();

    // Held at step 4 (t = 25 s) and released while b is away: grant 5 (b's alone) is lost for b, and
    // a's estimate at 25 s; only a re-grant of 5 reaches b, and makes a (asked without `act`) publish
    // the estimate again.
    let (outcome, away_for, tap) = run_with_relay_restart(&plan, 4, true).await;
    eprintln!("b away for {away_for:?} (relay restarted, grant 5 lost)");
    assert_eq!(outcome, clean);
    let grants_5 = tap.seen.iter().filter(|c| c.is_grant(&m, 5)).count();
    assert!(grants_5 > 1, "grant 5 sent {grants_5} times");
    let copies = tap.copies(&data_key, 2);
    assert!(
        copies > 1,
        "the estimate at 25 s was published {copies} times"
    );

    // Held at step 7 (t = 70 s) and released while b is away: a's estimate at 70 s, and grant 8 that
    // counts it, are lost for b; a re-grant of 8 makes a publish the estimate again.
    let (outcome, away_for, tap) = run_with_relay_restart(&plan, 7, true).await;
    eprintln!("b away for {away_for:?} (relay restarted, estimate 70 s lost)");
    assert_eq!(outcome, clean);
    let copies = tap.copies(&data_key, 3);
    assert!(
        copies > 1,
        "the estimate at 70 s was published {copies} times"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_lost_for_a_sink_is_sent_again_steps_later() {
    // b is a sink with no events of its own: it is granted a's estimates at the first step of each
    // later second (every step here is in a second of its own), so the estimate a publishes in
    // step 1 (t = 10 s) is counted in b's grant of step 2 (t = 25 s). (a's estimates wake nobody,
    // so there are no microsteps: steps 0, 1, 2, 3 at 0, 10, 25, 70 s.)
    let plan = Plan {
        b_events_s: vec![],
        b_sink: true,
        timing: Timing {
            step_timeout: Duration::from_secs(5),
            grace: Duration::from_secs(10),
        },
        ..Plan::schedule("t11")
    };
    let clean = clean_run(&plan).await;
    assert_eq!(clean.received(NS), [(10, 0), (25, 10), (70, 25), (70, 70)]);
    let m = plan.mission.clone();
    let data_key = plan.data_key();
    // Held at step 1 and released while b is away: the estimate at 10 s is lost for b, and only a's
    // republishing it, asked at step 2, lets b take its grant.
    let (outcome, away_for, tap) = run_with_relay_restart(&plan, 1, true).await;
    eprintln!("b away for {away_for:?} (relay restarted, estimate 10 s lost)");
    assert_eq!(outcome, clean);
    let copies = tap.copies(&data_key, 1);
    assert!(
        copies > 1,
        "the estimate at 10 s was published {copies} times"
    );
    assert!(tap.seen.iter().any(|c| c.is_grant(&m, 2)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_lost_for_a_passive_key_is_sent_again_a_second_later() {
    // Held at step 1 (0.3 s) and released while b is away: a's estimate of 0.3 s is lost for b. b
    // next takes its passive messages at step 3 (1.2 s), two of a's instants later, so only a's
    // republishing it from the period before, asked at step 3, lets b take that grant.
    let plan = within_a_second("t11p");
    let clean = clean_run(&plan).await;
    let (outcome, away_for, tap) = run_with_relay_restart(&plan, 1, true).await;
    eprintln!("b away for {away_for:?} (relay restarted, estimate 0.3 s lost)");
    assert_eq!(outcome, clean);
    let data_key = plan.data_key();
    let copies = tap.copies(&data_key, 1);
    assert!(
        copies > 1,
        "the estimate at 0.3 s was published {copies} times"
    );
}
