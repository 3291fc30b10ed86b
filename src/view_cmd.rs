//! `navstack view`: a live page of a mission in the browser (DESIGN 5.7): the vehicles' true and
//! estimated positions with their error ellipses, the beacon's path, pings as they happen, and each
//! AUV's error over time.
//!
//! The process is an observer of the bus (like `navstack echo`) and a small web server (axum): `/` is
//! the page (`assets/view/`, built into the binary, with uPlot for the chart), `/ws` a WebSocket on
//! which the page gets the mission as compact JSON events ([`Event`]): first everything seen so far,
//! so that a page opened late (or reloaded) shows the whole mission, then each event as it happens.
//! A page that cannot keep up is told how many events it missed, and nothing waits for it.

use std::collections::{BTreeMap, VecDeque};
use std::future::IntoFuture;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use axum::routing::get;
use serde::Serialize;
use serde_json::Value;
use tokio::sync::broadcast;
use wire::keys::Key;

use crate::cli::ViewArgs;

/// Samples queued between Zenoh's callback and the decoder; past it, the view drops and counts.
const QUEUE: usize = 65_536;

/// Events kept for pages that connect later (a two-hour mission of ten AUVs has about 60 000).
const HISTORY: usize = 500_000;

/// Events queued per page before it is told it missed some.
const PER_PAGE: usize = 16_384;

const INDEX_HTML: &str = include_str!("../assets/view/index.html");
const VIEW_JS: &str = include_str!("../assets/view/view.js");
const UPLOT_JS: &str = include_str!("../assets/view/uPlot.iife.min.js");
const UPLOT_CSS: &str = include_str!("../assets/view/uPlot.min.css");

/// What the page is told: positions in metres (the mission's frame, x east, y north), times in
/// seconds of mission time.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "k", rename_all = "snake_case")]
pub enum Event {
    /// The first event on a connection: the mission observed.
    Hello {
        /// The mission's name.
        mission: String,
    },
    /// A vehicle's true position.
    Truth {
        /// `beacon` or an AUV's id.
        node: String,
        /// Mission time (s).
        t: f64,
        /// East (m).
        x: f64,
        /// North (m).
        y: f64,
    },
    /// A localizer's estimate and its covariance `[xx, xy, yy]` (m²).
    Estimate {
        /// The AUV.
        auv: String,
        /// Mission time (s).
        t: f64,
        /// East (m).
        x: f64,
        /// North (m).
        y: f64,
        /// Covariance `[xx, xy, yy]` (m²).
        cov: [f64; 3],
    },
    /// The beacon sent a ping from here.
    Ping {
        /// The ping's sequence number.
        seq: u64,
        /// Mission time (s).
        t: f64,
        /// East (m).
        x: f64,
        /// North (m).
        y: f64,
    },
    /// A node received a frame from another.
    Reception {
        /// The receiver.
        node: String,
        /// Mission time of the arrival (s).
        t: f64,
        /// The sender's modem address.
        from: u8,
    },
    /// An AUV's true error |estimate − truth| and the filter's 1-σ, at a time both are known for.
    Error {
        /// The AUV.
        auv: String,
        /// Mission time (s).
        t: f64,
        /// |estimate − truth| (m).
        true_m: f64,
        /// sqrt(trace P) (m).
        sigma_m: f64,
    },
    /// The lockstep clock stopped the run.
    Stop {
        /// Whether it ran to its end.
        completed: bool,
        /// Why it stopped.
        reason: String,
    },
    /// The page missed this many events (it could not keep up).
    Missed {
        /// How many.
        n: u64,
    },
}

/// Turns the mission's messages into events.
#[derive(Debug, Default)]
pub struct Events {
    /// Per AUV, the latest truth and estimate (time in ns, position), to pair them for the error.
    truths: BTreeMap<String, (u64, [f64; 2])>,
    estimates: BTreeMap<String, (u64, [f64; 2], f64)>,
}

fn s(t_ns: u64) -> f64 {
    wire::s_from_ns(t_ns)
}

impl Events {
    /// The events a decoded message on `key` brings (its JSON form, [`wire::json::decode_json`]'s).
    pub fn on_message(&mut self, key: &Key<'_>, json: &Value) -> Vec<Event> {
        let t_ns = json["header"]["t_ns"].as_u64();
        let xy = |v: &Value| -> Option<[f64; 2]> { Some([v[0].as_f64()?, v[1].as_f64()?]) };
        let mut out = Vec::new();
        match key {
            Key::Truth(node) => {
                let (Some(t_ns), Some(p)) = (t_ns, xy(&json["position_m"])) else {
                    return out;
                };
                out.push(Event::Truth {
                    node: (*node).to_owned(),
                    t: s(t_ns),
                    x: p[0],
                    y: p[1],
                });
                if *node != wire::table::BEACON {
                    self.truths.insert((*node).to_owned(), (t_ns, p));
                    out.extend(self.error_of(node));
                }
            }
            Key::Estimate(auv) => {
                let c = &json["covariance_m2"];
                let (Some(t_ns), Some(p), Some(xx), Some(xy_), Some(yy)) = (
                    t_ns,
                    xy(&json["position_m"]),
                    c[0].as_f64(),
                    c[1].as_f64(),
                    c[2].as_f64(),
                ) else {
                    return out;
                };
                out.push(Event::Estimate {
                    auv: (*auv).to_owned(),
                    t: s(t_ns),
                    x: p[0],
                    y: p[1],
                    cov: [xx, xy_, yy],
                });
                self.estimates
                    .insert((*auv).to_owned(), (t_ns, p, (xx + yy).max(0.0).sqrt()));
                out.extend(self.error_of(auv));
            }
            Key::AcousticTx(node) if *node == wire::table::BEACON => {
                let ping = &json["frame"]["Ping"];
                if let (Some(t_ns), Some(p), Some(seq)) =
                    (t_ns, xy(&ping["position_cm"]), ping["seq"].as_u64())
                {
                    out.push(Event::Ping {
                        seq,
                        t: s(t_ns),
                        x: p[0] / 100.0,
                        y: p[1] / 100.0,
                    });
                }
            }
            Key::AcousticRx(node) => {
                if let (Some(arrival), Some(from)) =
                    (json["arrival_ns"].as_u64(), json["from"].as_u64())
                {
                    out.push(Event::Reception {
                        node: (*node).to_owned(),
                        t: s(arrival),
                        from: u8::try_from(from).unwrap_or(u8::MAX),
                    });
                }
            }
            Key::SimStop => out.push(Event::Stop {
                completed: json["completed"].as_bool().unwrap_or(false),
                reason: json["reason"].as_str().unwrap_or_default().to_owned(),
            }),
            _ => {}
        }
        out
    }

    /// The error of `auv` if its latest truth and estimate are of the same instant.
    fn error_of(&self, auv: &str) -> Option<Event> {
        let (t_truth, truth) = self.truths.get(auv)?;
        let (t_est, est, sigma_m) = self.estimates.get(auv)?;
        (t_truth == t_est).then(|| Event::Error {
            auv: auv.to_owned(),
            t: s(*t_est),
            true_m: ((est[0] - truth[0]).powi(2) + (est[1] - truth[1]).powi(2)).sqrt(),
            sigma_m: *sigma_m,
        })
    }
}

/// What every page shares: the events so far and the live feed, kept together so that a page that
/// connects gets each event exactly once (the history up to now, then the feed from now).
struct Hub {
    /// Said first on every connection.
    hello: Arc<str>,
    /// The events so far, and how many older ones were forgotten.
    history: Mutex<(VecDeque<Arc<str>>, u64)>,
    live: broadcast::Sender<Arc<str>>,
}

impl Hub {
    fn publish(&self, event: &Event) {
        let text: Arc<str> = serde_json::to_string(event)
            .expect("an event is JSON")
            .into();
        let mut history = self.history.lock().unwrap_or_else(|e| e.into_inner());
        let (events, forgotten) = &mut *history;
        if events.len() >= HISTORY {
            events.pop_front();
            *forgotten += 1;
        }
        events.push_back(text.clone());
        // No page connected is no error.
        let _ = self.live.send(text);
    }

    /// The events so far, how many older ones were forgotten, and the feed from now on.
    fn join(&self) -> (Vec<Arc<str>>, u64, broadcast::Receiver<Arc<str>>) {
        let history = self.history.lock().unwrap_or_else(|e| e.into_inner());
        let (events, forgotten) = &*history;
        (
            events.iter().cloned().collect(),
            *forgotten,
            self.live.subscribe(),
        )
    }
}

pub fn run(args: &ViewArgs) -> anyhow::Result<()> {
    let bus = args.bus();
    let mission = args.mission.clone();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let (live, _) = broadcast::channel(PER_PAGE);
        let hello = serde_json::to_string(&Event::Hello {
            mission: mission.clone(),
        })?;
        let hub = Arc::new(Hub {
            hello: hello.into(),
            history: Mutex::new((VecDeque::new(), 0)),
            live,
        });
        // The page first: it is there while the bus is not yet (the view may start before the run).
        let listener = tokio::net::TcpListener::bind(&args.http)
            .await
            .with_context(|| format!("listening on {}", args.http))?;
        let bound: SocketAddr = listener.local_addr()?;
        eprintln!("navstack view: mission `{mission}` at http://{bound}/ (Ctrl-C to stop)");
        let dropped = Arc::new(AtomicU64::new(0));
        let observer = tokio::spawn(observe(bus, mission, hub.clone(), dropped.clone()));
        let app = axum::Router::new()
            .route(
                "/",
                get(|| async { page(INDEX_HTML, "text/html; charset=utf-8") }),
            )
            .route(
                "/view.js",
                get(|| async { page(VIEW_JS, "text/javascript; charset=utf-8") }),
            )
            .route(
                "/uPlot.iife.min.js",
                get(|| async { page(UPLOT_JS, "text/javascript; charset=utf-8") }),
            )
            .route(
                "/uPlot.min.css",
                get(|| async { page(UPLOT_CSS, "text/css; charset=utf-8") }),
            )
            .route("/ws", get(socket))
            .with_state(hub);
        let mut shutdown = bus::process::Shutdown::on_signals();
        let served = tokio::select! {
            served = axum::serve(listener, app)
                .with_graceful_shutdown(async move { shutdown.requested().await })
                .into_future() => served.context("serving the page"),
            // The observer ends only on an error (a bad key expression, a Zenoh configuration).
            observed = observer => observed.context("the observer")?,
        };
        let dropped = dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            eprintln!("navstack view: {dropped} sample(s) dropped (the view could not keep up)");
        }
        served
    })
}

/// Observes the mission on the bus (waiting for its router however long it takes) and publishes its
/// events on the hub; returns only on an error.
async fn observe(
    bus: bus::session::BusArgs,
    mission: String,
    hub: Arc<Hub>,
    dropped: Arc<AtomicU64>,
) -> anyhow::Result<()> {
    let session = bus::session::open_waiting(&bus)
        .await
        .with_context(|| format!("reaching the bus at {:?}", bus.connect))?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(String, Vec<u8>, Option<Vec<u8>>)>(QUEUE);
    let key = wire::keys::all(&mission);
    let _subscriber = session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let item = (
                sample.key_expr().as_str().to_owned(),
                sample.payload().to_bytes().into_owned(),
                sample.attachment().map(|a| a.to_bytes().into_owned()),
            );
            if tx.try_send(item).is_err() {
                dropped.fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to `{key}`: {e}"))?;
    let mut events = Events::default();
    let mut tally = wire::json::Tally::default();
    while let Some((key, payload, attachment)) = rx.recv().await {
        let Some(parsed) = wire::keys::parse(&mission, &key) else {
            continue;
        };
        // What the lockstep clock sends again is drawn once.
        let origin = attachment.and_then(|a| wire::decode::<wire::origin::Origin>(&a).ok());
        if origin.is_some_and(|o| tally.count(&key, &o).1) {
            continue;
        }
        // What does not decode is not drawn (`navstack echo` shows it).
        let Ok(decoded) = wire::json::decode_json(&key, &payload) else {
            continue;
        };
        for event in events.on_message(&parsed, &decoded.json) {
            hub.publish(&event);
        }
    }
    Ok(())
}

fn page(body: &'static str, content_type: &'static str) -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
}

async fn socket(ws: WebSocketUpgrade, State(hub): State<Arc<Hub>>) -> impl IntoResponse {
    ws.on_upgrade(move |socket| feed(socket, hub))
}

/// Sends a page everything so far, then each event as it comes, until it goes away.
async fn feed(mut socket: WebSocket, hub: Arc<Hub>) {
    let (history, forgotten, mut live) = hub.join();
    if socket
        .send(Message::text(hub.hello.to_string()))
        .await
        .is_err()
    {
        return;
    }
    if forgotten > 0 {
        let missed = serde_json::to_string(&Event::Missed { n: forgotten }).expect("JSON");
        if socket.send(Message::text(missed)).await.is_err() {
            return;
        }
    }
    // In batches (a JSON array a message): a long mission's history is tens of thousands of events.
    for chunk in history.chunks(2048) {
        let batch = format!(
            "[{}]",
            chunk.iter().map(|e| &**e).collect::<Vec<_>>().join(",")
        );
        if socket.send(Message::text(batch)).await.is_err() {
            return;
        }
    }
    loop {
        let text: String = match live.recv().await {
            Ok(event) => event.to_string(),
            Err(broadcast::error::RecvError::Lagged(n)) => {
                serde_json::to_string(&Event::Missed { n }).expect("JSON")
            }
            Err(broadcast::error::RecvError::Closed) => return,
        };
        if socket.send(Message::text(text)).await.is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_truth_and_an_estimate_of_one_instant_give_the_error() {
        let mut events = Events::default();
        let truth = json!({"header": {"t_ns": 10_000_000_000u64, "seq": 1},
                           "position_m": [3.0, 4.0], "velocity_mps": [0.0, 0.0]});
        let e = events.on_message(&Key::Truth("auv1"), &truth);
        assert_eq!(e.len(), 1, "no estimate yet: no error");
        let estimate = json!({"header": {"t_ns": 10_000_000_000u64, "seq": 3},
                              "position_m": [0.0, 0.0], "covariance_m2": [9.0, 0.0, 16.0],
                              "ranges_accepted": 1, "ranges_rejected": 0});
        let e = events.on_message(&Key::Estimate("auv1"), &estimate);
        assert_eq!(
            e[1],
            Event::Error {
                auv: "auv1".into(),
                t: 10.0,
                true_m: 5.0,
                sigma_m: 5.0
            }
        );
        // An estimate of another instant is not compared with that truth.
        let later = json!({"header": {"t_ns": 10_500_000_000u64, "seq": 4},
                           "position_m": [0.0, 0.0], "covariance_m2": [1.0, 0.0, 1.0],
                           "ranges_accepted": 1, "ranges_rejected": 0});
        assert_eq!(events.on_message(&Key::Estimate("auv1"), &later).len(), 1);
        // The beacon's truth is drawn, never scored.
        let e = events.on_message(&Key::Truth("beacon"), &truth);
        assert_eq!(e.len(), 1);
        let text = serde_json::to_string(&e[0]).unwrap();
        assert_eq!(
            text,
            r#"{"k":"truth","node":"beacon","t":10.0,"x":3.0,"y":4.0}"#
        );
    }
}
