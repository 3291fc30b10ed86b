//! The launcher's evaluator: a clock member that sees everything the processes publish (and the truth),
//! and scores the run: true error |estimate − truth|, the EKF's 1-σ, the planner's model error, and the
//! frames sent, delivered and dropped on every link.

use std::collections::BTreeMap;

use bus::clock::{Member, Step};
use bus::process::{members, ProcessError};
use bus::Session;
use navcore::mission::Mission;
use serde::Serialize;
use wire::acoustic::AcousticFrame;
use wire::channel::{Reception, Transmit};
use wire::nav::{Estimate, PlannerState};
use wire::sim::Stop;
use wire::vehicle::Truth;
use wire::{decode, keys, Message};

/// One AUV at one step t_k = kτ, k = 1..=T.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AuvSample {
    /// True position (m).
    pub truth_m: [f64; 2],
    /// The localizer's estimate at t_k (m).
    pub estimate_m: [f64; 2],
    /// sqrt of the estimate's covariance trace (m).
    pub ekf_sigma_m: f64,
    /// The planner's model error sqrt(ε² + ε̄²) at step k (m).
    pub model_error_m: f64,
}

impl AuvSample {
    /// |estimate − truth| (m).
    pub fn true_error_m(&self) -> f64 {
        ((self.estimate_m[0] - self.truth_m[0]).powi(2)
            + (self.estimate_m[1] - self.truth_m[1]).powi(2))
        .sqrt()
    }
}

/// Frames on one link.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LinkCount {
    /// Sender node.
    pub from: String,
    /// Receiver node.
    pub to: String,
    /// Frames transmitted towards the receiver.
    pub sent: u64,
    /// Frames the receiver got.
    pub delivered: u64,
    /// Frames that never arrived (lost, out of range, or still in flight at the end).
    pub dropped: u64,
}

/// Everything the evaluator saw.
#[derive(Clone, Debug, Default)]
pub struct Observations {
    /// Per AUV (mission order), per step k (index k − 1).
    pub auvs: Vec<Vec<AuvSample>>,
    /// The beacon's true position at every step t_k, k = 0..=T.
    pub beacon_m: Vec<[f64; 2]>,
    /// Links, in (from, to) order.
    pub links: Vec<LinkCount>,
    /// How the run stopped.
    pub stop: Option<Stop>,
    /// The last simulated time granted (s).
    pub sim_time_s: f64,
}

fn get<T: Message>(key: &str, payload: &[u8]) -> Result<T, ProcessError> {
    decode(payload).map_err(|source| ProcessError::Decode {
        key: key.to_owned(),
        source,
    })
}

/// Scores a run of `mission` on `session`; `on_time` sees every granted time (s), for progress.
pub async fn evaluate(
    mission: &Mission,
    session: Session,
    step_timeout: std::time::Duration,
    mut on_time: impl FnMut(f64),
) -> Result<Observations, ProcessError> {
    let name = &mission.name;
    let mut member = Member::new(session, name, members::EVALUATOR, step_timeout).await?;
    for key in [
        keys::truth(name, "*"),
        keys::estimate(name, "*"),
        keys::planner_state(name),
        keys::acoustic_tx_any(name),
        keys::acoustic_rx(name, "*"),
    ] {
        member.subscribe(&key).await?;
    }
    member.join(step_timeout).await?;

    let tau_ns = wire::ns_from_s(mission.model.tau_s);
    let steps = mission.model.steps;
    let index: BTreeMap<&str, usize> = mission
        .auvs
        .iter()
        .enumerate()
        .map(|(j, a)| (a.id.as_str(), j))
        .collect();
    let node_of = |address: u8| -> String {
        match address {
            0 => "beacon".to_owned(),
            a => mission
                .auvs
                .get(usize::from(a) - 1)
                .map_or_else(|| format!("address-{a}"), |x| x.id.clone()),
        }
    };
    let mut obs = Observations {
        auvs: vec![vec![AuvSample::default(); steps]; mission.auvs.len()],
        beacon_m: vec![[f64::NAN; 2]; steps + 1],
        ..Default::default()
    };
    let mut links: BTreeMap<(String, String), LinkCount> = BTreeMap::new();
    let step_of = |t_ns: u64| (t_ns % tau_ns == 0).then_some((t_ns / tau_ns) as usize);
    loop {
        let (grant, inbox) = match member.next_step().await? {
            Step::Stop(stop) => {
                obs.stop = Some(stop);
                break;
            }
            Step::Run { grant, inbox } => (grant, inbox),
        };
        obs.sim_time_s = wire::s_from_ns(grant.t_ns);
        on_time(obs.sim_time_s);
        for d in inbox {
            let node = keys::last_chunk(&d.key).to_owned();
            if d.key.contains("/truth/") {
                let truth: Truth = get(&d.key, &d.payload)?;
                let Some(k) = step_of(truth.header.t_ns).filter(|&k| k <= steps) else {
                    continue;
                };
                if node == "beacon" {
                    obs.beacon_m[k] = truth.position_m;
                } else if let (Some(&j), true) = (index.get(node.as_str()), k >= 1) {
                    obs.auvs[j][k - 1].truth_m = truth.position_m;
                }
            } else if d.key.ends_with("/estimate") {
                let auv = d.key.rsplit('/').nth(1).unwrap_or_default();
                let estimate: Estimate = get(&d.key, &d.payload)?;
                let (Some(&j), Some(k)) = (index.get(auv), step_of(estimate.header.t_ns)) else {
                    continue;
                };
                if (1..=steps).contains(&k) {
                    let s = &mut obs.auvs[j][k - 1];
                    s.estimate_m = estimate.position_m;
                    s.ekf_sigma_m = (estimate.covariance_m2[0] + estimate.covariance_m2[2]).sqrt();
                }
            } else if d.key.ends_with("/beacon/state") {
                let state: PlannerState = get(&d.key, &d.payload)?;
                let k = state.step as usize;
                if (1..=steps).contains(&k) {
                    for (j, e) in state.model.iter().enumerate().take(mission.auvs.len()) {
                        obs.auvs[j][k - 1].model_error_m =
                            (e.eps_m.powi(2) + e.epsbar_m.powi(2)).sqrt();
                    }
                }
            } else if d.key.contains("/acoustic/tx/") {
                let tx: Transmit = get(&d.key, &d.payload)?;
                let receivers: Vec<String> = match get::<AcousticFrame>(&d.key, &tx.frame)? {
                    AcousticFrame::Ping(_) => mission.auvs.iter().map(|a| a.id.clone()).collect(),
                    AcousticFrame::Report(_) => vec!["beacon".to_owned()],
                };
                for to in receivers {
                    links.entry((node.clone(), to)).or_default().sent += 1;
                }
            } else if d.key.contains("/acoustic/rx/") {
                let rx: Reception = get(&d.key, &d.payload)?;
                links
                    .entry((node_of(rx.from), node.clone()))
                    .or_default()
                    .delivered += 1;
            }
        }
        member.done(None, 0).await?;
    }
    obs.links = links
        .into_iter()
        .map(|((from, to), c)| LinkCount {
            dropped: c.sent.saturating_sub(c.delivered),
            from,
            to,
            ..c
        })
        .collect();
    Ok(obs)
}
