//! The evaluator: a node that sees everything the processes publish (and the truth), and scores the run:
//! true error |estimate − truth|, the EKF's 1-σ, the planner's model error, and the frames sent,
//! delivered and dropped on every link. In lockstep it is a clock member (`evaluator`), on the wall clock
//! an observer; `navstack run` embeds it, `navstack evaluate` runs it against a run started by hand.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use navcore::mission::Mission;
use serde::Serialize;
use wire::acoustic::AcousticFrame;
use wire::channel::{Reception, Transmit};
use wire::keys;
use wire::nav::{Estimate, PlannerState};
use wire::node::{decode_checked, Node, NodeError, Outbox, Refusal};
use wire::sim::Stop;
use wire::table::{members, NodeTable, BEACON};
use wire::vehicle::Truth;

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
    /// Whether the localizer published an estimate for t_k; if not (it was down, or the run was cut
    /// short), the sample holds the last estimate before, which is what any user of the estimates had.
    pub fresh: bool,
}

impl AuvSample {
    /// |estimate − truth| (m).
    pub fn true_error_m(&self) -> f64 {
        ((self.estimate_m[0] - self.truth_m[0]).powi(2)
            + (self.estimate_m[1] - self.truth_m[1]).powi(2))
        .sqrt()
    }
}

/// Frames on one link. A two-way range counts on the beacon → AUV link: sent when the AUV asks for it,
/// delivered when the AUV's modem hands it over.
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

/// One input of the evaluator.
#[derive(Clone, Debug)]
pub enum Input {
    /// A node's truth.
    Truth(String, Truth),
    /// An AUV's estimate.
    Estimate(String, Estimate),
    /// The planner's state.
    State(PlannerState),
    /// A node's transmission, with its frame.
    Transmit(String, AcousticFrame),
    /// A node's reception.
    Reception(String, Reception),
}

/// The last estimate of every AUV seen so far (mission order): what a restarted localizer resumes from.
pub type LastEstimates = Arc<Mutex<Vec<Option<Estimate>>>>;

/// The evaluator as a node.
pub struct Evaluator {
    mission: Mission,
    table: NodeTable,
    tau_ns: u64,
    obs: Observations,
    links: BTreeMap<(String, String), LinkCount>,
    last_estimates: LastEstimates,
    on_time: Box<dyn FnMut(f64) + Send>,
}

impl Evaluator {
    /// The evaluator of `mission`; `on_time` sees every step's time (s), for progress.
    pub fn new(
        mission: &Mission,
        on_time: impl FnMut(f64) + Send + 'static,
    ) -> anyhow::Result<Self> {
        let steps = mission.model.steps;
        Ok(Self {
            table: NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?,
            tau_ns: wire::ns_from_s(mission.model.tau_s),
            obs: Observations {
                auvs: vec![vec![AuvSample::default(); steps]; mission.auvs.len()],
                beacon_m: vec![[f64::NAN; 2]; steps + 1],
                ..Default::default()
            },
            links: BTreeMap::new(),
            last_estimates: Arc::new(Mutex::new(vec![None; mission.auvs.len()])),
            on_time: Box::new(on_time),
            mission: mission.clone(),
        })
    }

    /// The last estimates, shared with whoever restarts localizers.
    pub fn last_estimates(&self) -> LastEstimates {
        self.last_estimates.clone()
    }

    /// Everything seen, with the links counted and the run's stop.
    pub fn observations(&self, stop: Option<Stop>) -> Observations {
        let mut obs = self.obs.clone();
        for (j, samples) in obs.auvs.iter_mut().enumerate() {
            let start = self.mission.auvs[j].path.position_at(0.0);
            let mut held = (
                [start.x, start.y],
                self.mission.model.initial_error_m * 2f64.sqrt(),
            );
            for s in samples.iter_mut() {
                if s.fresh {
                    held = (s.estimate_m, s.ekf_sigma_m);
                } else {
                    (s.estimate_m, s.ekf_sigma_m) = held;
                }
            }
        }
        obs.links = self
            .links
            .iter()
            .map(|((from, to), c)| LinkCount {
                from: from.clone(),
                to: to.clone(),
                sent: c.sent,
                delivered: c.delivered,
                dropped: c.sent.saturating_sub(c.delivered),
            })
            .collect();
        obs.stop = stop;
        obs
    }

    fn step_of(&self, t_ns: u64) -> Option<usize> {
        (t_ns % self.tau_ns == 0)
            .then_some((t_ns / self.tau_ns) as usize)
            .filter(|&k| k <= self.mission.model.steps)
    }

    fn record(&mut self, input: Input) {
        let steps = self.mission.model.steps;
        match input {
            Input::Truth(node, truth) => {
                let Some(k) = self.step_of(truth.header.t_ns) else {
                    return;
                };
                if node == BEACON {
                    self.obs.beacon_m[k] = truth.position_m;
                } else if let (Some(address), true) = (self.table.address(&node), k >= 1) {
                    let j = usize::from(address) - 1;
                    self.obs.auvs[j][k - 1].truth_m = truth.position_m;
                }
            }
            Input::Estimate(auv, estimate) => {
                let Some(j) = self
                    .table
                    .address(&auv)
                    .and_then(|a| self.table.auv_index(a))
                else {
                    return;
                };
                if let Ok(mut last) = self.last_estimates.lock() {
                    if last[j].is_none_or(|e| e.header.t_ns <= estimate.header.t_ns) {
                        last[j] = Some(estimate);
                    }
                }
                let Some(k) = self.step_of(estimate.header.t_ns).filter(|&k| k >= 1) else {
                    return;
                };
                let s = &mut self.obs.auvs[j][k - 1];
                s.estimate_m = estimate.position_m;
                s.ekf_sigma_m = (estimate.covariance_m2[0] + estimate.covariance_m2[2]).sqrt();
                s.fresh = true;
            }
            Input::State(state) => {
                let k = state.step as usize;
                if (1..=steps).contains(&k) {
                    for (j, e) in state.model.iter().enumerate().take(self.mission.auvs.len()) {
                        self.obs.auvs[j][k - 1].model_error_m =
                            (e.eps_m.powi(2) + e.epsbar_m.powi(2)).sqrt();
                    }
                }
            }
            Input::Transmit(node, frame) => {
                let receivers: Vec<String> = match frame {
                    AcousticFrame::Ping(_) => self.table.auvs().to_vec(),
                    AcousticFrame::Report(_) => vec![BEACON.to_owned()],
                    AcousticFrame::RangeRequest(_) => {
                        self.links
                            .entry((BEACON.to_owned(), node.clone()))
                            .or_default()
                            .sent += 1;
                        Vec::new()
                    }
                    // Only a modem hands these over.
                    AcousticFrame::Range(_) => Vec::new(),
                };
                for to in receivers {
                    self.links.entry((node.clone(), to)).or_default().sent += 1;
                }
            }
            Input::Reception(node, rx) => {
                let from = self
                    .table
                    .node(rx.from)
                    .map_or_else(|| format!("address-{}", rx.from), str::to_owned);
                self.links.entry((from, node)).or_default().delivered += 1;
            }
        }
    }
}

impl Node for Evaluator {
    type Input = Input;

    fn name(&self) -> &str {
        members::EVALUATOR
    }

    fn subscriptions(&self) -> Vec<String> {
        let name = &self.mission.name;
        vec![
            keys::truth(name, "*"),
            keys::estimate(name, "*"),
            keys::planner_state(name),
            keys::acoustic_tx_any(name),
            keys::acoustic_rx(name, "*"),
        ]
    }

    fn outputs(&self) -> Vec<String> {
        Vec::new()
    }

    fn decode(&self, key: &str, payload: &[u8]) -> Result<Input, Refusal> {
        match keys::parse(&self.mission.name, key) {
            Some(keys::Key::Truth(node)) => {
                decode_checked(payload).map(|t| Input::Truth(node.to_owned(), t))
            }
            Some(keys::Key::Estimate(auv)) => {
                decode_checked(payload).map(|e| Input::Estimate(auv.to_owned(), e))
            }
            Some(keys::Key::PlannerState) => decode_checked(payload).map(Input::State),
            Some(keys::Key::AcousticTx(node)) => {
                let tx: Transmit = decode_checked(payload)?;
                // Sealed or not (`[security]`): what was sent is counted; its receivers judge it.
                let (frame, _) = wire::acoustic::decode_frame(&tx.frame)?;
                Ok(Input::Transmit(node.to_owned(), frame))
            }
            Some(keys::Key::AcousticRx(node)) => {
                decode_checked(payload).map(|r| Input::Reception(node.to_owned(), r))
            }
            _ => Err(Refusal::Unexpected(format!(
                "`{key}` is not read by the evaluator"
            ))),
        }
    }

    fn step(
        &mut self,
        now_ns: u64,
        inputs: Vec<Input>,
        _out: &mut Outbox,
    ) -> Result<(), NodeError> {
        self.obs.sim_time_s = wire::s_from_ns(now_ns);
        (self.on_time)(self.obs.sim_time_s);
        for input in inputs {
            self.record(input);
        }
        Ok(())
    }

    fn next_event_ns(&self) -> Option<u64> {
        None
    }

    fn digest(&self) -> u64 {
        0
    }

    /// What it records is keyed by the messages' own times and counts, so batches change nothing.
    fn sink(&self) -> bool {
        true
    }
}
