//! The lockstep clock over real Zenoh sessions (an embedded loopback router, every member a client):
//! messages reach their subscribers in the step after they are published, at the time they were
//! published; time jumps to the next event; a vanished or silent member stops the run with its name.

use std::time::Duration;

use bus::clock::{Delivery, Master, Member, Step};
use bus::session::{self, BusArgs};
use bus::{BusError, Session};

const TIMEOUT: Duration = Duration::from_secs(20);

async fn client(endpoint: &str) -> Session {
    tokio::time::timeout(TIMEOUT, session::open(&BusArgs::client(endpoint)))
        .await
        .expect("client opens in time")
        .expect("client opens")
}

/// A member that acts at the times in `events` (s), publishing the step's time on `out` each time, and
/// records everything it receives.
async fn run_member(
    mut member: Member,
    out: Option<String>,
    events_s: Vec<u64>,
    stall_at_step: Option<u64>,
) -> Result<Vec<(u64, Delivery)>, BusError> {
    member.join(TIMEOUT).await?;
    let mut received = Vec::new();
    let mut events = events_s.into_iter().map(|s| s * 1_000_000_000).peekable();
    loop {
        match member.next_step().await? {
            Step::Stop(_) => return Ok(received),
            Step::Run { grant, inbox } => {
                if Some(grant.step) == stall_at_step {
                    // Never report: the master must give up on this step and name us.
                    std::future::pending::<()>().await;
                }
                received.extend(inbox.into_iter().map(|d| (grant.t_ns, d)));
                while events.peek().is_some_and(|&e| e <= grant.t_ns) {
                    let e = events.next().expect("peeked");
                    if let Some(key) = &out {
                        member.publish(key, e.to_le_bytes().to_vec()).await?;
                    }
                }
                let digest = received.len() as u64;
                member.done(events.peek().copied(), digest).await?;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn messages_arrive_in_the_next_step_at_their_time_and_time_jumps_to_events() {
    let (router, endpoint) = session::open_loopback_router().await.expect("router");
    let master_session = client(&endpoint).await;
    let mut master = Master::new(
        &master_session,
        "t1",
        ["a".to_string(), "b".to_string()],
        TIMEOUT,
    )
    .await
    .unwrap();

    let mut a = Member::new(client(&endpoint).await, "t1", "a", TIMEOUT)
        .await
        .unwrap();
    a.declare_output("navstack/t1/data/a").await.unwrap();
    let mut b = Member::new(client(&endpoint).await, "t1", "b", TIMEOUT)
        .await
        .unwrap();
    b.subscribe("navstack/t1/data/*").await.unwrap();
    let a = tokio::spawn(run_member(
        a,
        Some("navstack/t1/data/a".into()),
        vec![0, 10, 25, 70],
        None,
    ));
    let b = tokio::spawn(run_member(b, None, vec![30], None));

    tokio::time::timeout(TIMEOUT, master.wait_joined(TIMEOUT))
        .await
        .unwrap()
        .unwrap();
    let mut times = Vec::new();
    let summary = tokio::time::timeout(
        TIMEOUT,
        master.run(0, 100_000_000_000, |_, t| times.push(t / 1_000_000_000)),
    )
    .await
    .unwrap()
    .unwrap();
    master
        .stop(true, "done", summary.steps, summary.digest)
        .await
        .unwrap();
    let _ = a.await.unwrap().unwrap();
    let received = b.await.unwrap().unwrap();

    // Each of a's events is followed by a microstep at the same time, in which b receives it.
    assert_eq!(times, vec![0, 0, 10, 10, 25, 25, 30, 70, 70]);
    assert_eq!(summary.steps, 9);
    let got: Vec<(u64, u64)> = received
        .iter()
        .map(|(t, d)| {
            (
                t / 1_000_000_000,
                u64::from_le_bytes(d.payload[..8].try_into().unwrap()) / 1_000_000_000,
            )
        })
        .collect();
    assert_eq!(got, vec![(0, 0), (10, 10), (25, 25), (70, 70)]);
    assert!(received.iter().all(|(_, d)| d.key == "navstack/t1/data/a"));
    drop(router);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_same_run_gives_the_same_digest() {
    let mut digests = Vec::new();
    for _ in 0..2 {
        let (router, endpoint) = session::open_loopback_router().await.expect("router");
        let master_session = client(&endpoint).await;
        let mut master = Master::new(
            &master_session,
            "t2",
            ["a".to_string(), "b".to_string()],
            TIMEOUT,
        )
        .await
        .unwrap();
        let a = Member::new(client(&endpoint).await, "t2", "a", TIMEOUT)
            .await
            .unwrap();
        let mut b = Member::new(client(&endpoint).await, "t2", "b", TIMEOUT)
            .await
            .unwrap();
        b.subscribe("navstack/t2/data/a").await.unwrap();
        let a = tokio::spawn(run_member(
            a,
            Some("navstack/t2/data/a".into()),
            (0..50).map(|k| k * 3).collect(),
            None,
        ));
        let b = tokio::spawn(run_member(b, None, vec![], None));
        master.wait_joined(TIMEOUT).await.unwrap();
        let summary = master.run(0, u64::MAX, |_, _| {}).await.unwrap();
        master
            .stop(true, "done", summary.steps, summary.digest)
            .await
            .unwrap();
        a.await.unwrap().unwrap();
        assert_eq!(b.await.unwrap().unwrap().len(), 50);
        digests.push(summary.digest);
        drop(router);
    }
    assert_eq!(digests[0], digests[1]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_that_leaves_stops_the_run_naming_it() {
    let (_router, endpoint) = session::open_loopback_router().await.expect("router");
    let master_session = client(&endpoint).await;
    let mut master = Master::new(
        &master_session,
        "t3",
        ["a".to_string(), "b".to_string()],
        TIMEOUT,
    )
    .await
    .unwrap();
    let a = Member::new(client(&endpoint).await, "t3", "a", TIMEOUT)
        .await
        .unwrap();
    let b_session = client(&endpoint).await;
    let b = Member::new(b_session.clone(), "t3", "b", TIMEOUT)
        .await
        .unwrap();
    let _a = tokio::spawn(run_member(a, None, (0..1000).collect(), None));
    // b stalls at step 5; then its session closes, as when its process dies.
    let b = tokio::spawn(run_member(b, None, (0..1000).collect(), Some(5)));
    master.wait_joined(TIMEOUT).await.unwrap();
    let run = tokio::spawn(async move { master.run(0, u64::MAX, |_, _| {}).await });
    tokio::time::sleep(Duration::from_millis(300)).await; // let it reach step 5 (the assertion does not depend on it)
    b.abort();
    b_session.close().await.unwrap();
    let err = tokio::time::timeout(TIMEOUT, run)
        .await
        .unwrap()
        .unwrap()
        .unwrap_err();
    match err {
        BusError::MemberLost { member, step } => {
            assert_eq!(member, "b");
            assert!(step <= 5, "lost at step {step}");
        }
        other => panic!("expected MemberLost, got {other}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_member_stalls_the_step_with_its_name() {
    let (_router, endpoint) = session::open_loopback_router().await.expect("router");
    let master_session = client(&endpoint).await;
    let short = Duration::from_millis(1500);
    let mut master = Master::new(
        &master_session,
        "t4",
        ["a".to_string(), "b".to_string()],
        short,
    )
    .await
    .unwrap();
    let a = Member::new(client(&endpoint).await, "t4", "a", TIMEOUT)
        .await
        .unwrap();
    let b = Member::new(client(&endpoint).await, "t4", "b", TIMEOUT)
        .await
        .unwrap();
    let _a = tokio::spawn(run_member(a, None, (0..100).collect(), None));
    let _b = tokio::spawn(run_member(b, None, (0..100).collect(), Some(3)));
    master.wait_joined(TIMEOUT).await.unwrap();
    let err = tokio::time::timeout(TIMEOUT, master.run(0, u64::MAX, |_, _| {}))
        .await
        .unwrap()
        .unwrap_err();
    let text = err.to_string();
    match err {
        BusError::Stalled {
            step, waiting_for, ..
        } => {
            assert_eq!(step, 3);
            assert_eq!(waiting_for, vec!["Ready from `b`".to_string()]);
        }
        other => panic!("expected Stalled, got {other}"),
    }
    assert!(text.contains("step 3") && text.contains('b'), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_member_that_never_joins_is_named() {
    let (_router, endpoint) = session::open_loopback_router().await.expect("router");
    let master_session = client(&endpoint).await;
    let mut master = Master::new(
        &master_session,
        "t5",
        ["a".to_string(), "ghost".to_string()],
        TIMEOUT,
    )
    .await
    .unwrap();
    let a = Member::new(client(&endpoint).await, "t5", "a", TIMEOUT)
        .await
        .unwrap();
    let _a = tokio::spawn(run_member(a, None, vec![0], None));
    let err = master
        .wait_joined(Duration::from_millis(1500))
        .await
        .unwrap_err();
    match err {
        BusError::JoinTimeout { missing, .. } => assert_eq!(missing, vec!["ghost".to_string()]),
        other => panic!("expected JoinTimeout, got {other}"),
    }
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
