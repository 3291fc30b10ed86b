//! beacon-planner: the beacon vehicle's brain. Every τ it pings (its position and the transmit time, for
//! one-way travel-time ranging) and decides its next turn with the planner of `navcore`.
//!
//! [`BeaconPlanner`] is the sans-IO core: [`BeaconPlanner::on_nav`] turns a navigation fix into a ping, a
//! command and the planner's state; [`BeaconPlanner::on_report`] takes an AUV's error report. In offline
//! mode the whole path is planned up front from the AUVs' planned paths and followed. In online mode each
//! step is decided from the model of every AUV's error, and that model follows the AUVs' reports: the
//! latest report replaces the model, aged by its delay, and an AUV that has not been heard from keeps
//! growing in both axes. With `[planner] model = "covariance"` the model of an AUV is its filter's 2×2
//! covariance, which the reports carry whole (two sigmas and the minor axis's angle).
//! [`PlannerNode`] is the node the driver in `bus` runs on either clock.

use navcore::beacon::BeaconState;
use navcore::ellipse::ErrorEllipse;
use navcore::mission::{Mission, Mode};
use navcore::plan::{plan_mission, PlannedMission, SearchMethod};
use navcore::planner::Planner;
use navcore::scenario::Scenario;
use navcore::Vec2;

use wire::acoustic::{self, AcousticFrame, BeaconPing, ErrorReport};
use wire::auth::{FrameKey, Freshness};
use wire::channel::{Reception, Transmit};
use wire::nav::{ModelEllipse, PlannedPath, PlannerState};
use wire::node::{decode_checked, Digest, Node, NodeError, Outbox, Refusal};
use wire::table::{members, BEACON};
use wire::vehicle::{BeaconCommand, NavFix};
use wire::{decode, encode, keys, s_from_ns, Header};

pub use wire::table::BEACON_ADDRESS;

/// What the planner sends in answer to one navigation fix.
#[derive(Clone, Debug, PartialEq)]
pub struct NavOutcome {
    /// The ping to transmit now.
    pub ping: Transmit,
    /// The turn for the next period (none at the last step).
    pub command: Option<BeaconCommand>,
    /// The planner's model after the step, for the evaluator and other teams.
    pub state: PlannerState,
}

/// Input the planner cannot use.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlannerError {
    /// A fix at a time that is not a step of the mission.
    #[error(
        "navigation fix at t = {t_s} s, which is not a step of τ = {tau_s} s within the mission"
    )]
    NotAStep {
        /// The fix's time (s).
        t_s: f64,
        /// τ (s).
        tau_s: f64,
    },
    /// A report from an address that is no AUV of the mission.
    #[error("error report from modem address {0}, which is no AUV of the mission")]
    UnknownAuv(u8),
    /// A fix for a step already decided (a late or repeated fix).
    #[error("navigation fix for step {step}, which was already decided")]
    AlreadyDecided {
        /// The fix's step.
        step: usize,
    },
}

/// The latest report of one AUV, or the initial error.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Belief {
    t_s: f64,
    ellipse: ErrorEllipse,
}

/// The planner, sans I/O.
pub struct BeaconPlanner {
    mission: Mission,
    scenario: Scenario,
    planner: Planner,
    /// The plan to follow, in offline mode.
    offline: Option<PlannedMission>,
    beliefs: Vec<Belief>,
    speed_mps: f64,
    /// The last step decided.
    last_step: Option<usize>,
    /// With the mission's frame key, pings go out sealed ([`wire::auth`]).
    frame_key: Option<FrameKey>,
}

impl BeaconPlanner {
    /// The planner of `mission` (in offline mode this plans the whole mission).
    pub fn new(mission: &Mission) -> Self {
        let scenario = mission.scenario();
        let offline = (mission.planner.mode == Mode::Offline).then(|| {
            plan_mission(
                &scenario,
                mission.planner.strategy,
                mission.beacon_start(),
                &mission.initial_ellipses(),
                SearchMethod::BranchAndBound,
            )
        });
        Self {
            planner: Planner::new(&scenario, mission.planner.strategy),
            scenario,
            offline,
            beliefs: mission
                .initial_ellipses()
                .into_iter()
                .map(|ellipse| Belief { t_s: 0.0, ellipse })
                .collect(),
            speed_mps: mission.beacon.speed_mps,
            mission: mission.clone(),
            last_step: None,
            frame_key: mission
                .security
                .frame_key
                .as_ref()
                .map(|k| FrameKey::new(&k.0)),
        }
    }

    /// The frame key pings are sealed with and reports opened with, if the mission has one.
    pub fn frame_key(&self) -> Option<&FrameKey> {
        self.frame_key.as_ref()
    }

    /// An AUV's error report, received at `t_s`: it replaces the model of that AUV.
    pub fn on_report(&mut self, report: &ErrorReport) -> Result<(), PlannerError> {
        let j = wire::table::auv_index(report.auv, self.beliefs.len())
            .ok_or(PlannerError::UnknownAuv(report.auv))?;
        let t_s = acoustic::s_from_us(report.time_us);
        if t_s >= self.beliefs[j].t_s {
            self.beliefs[j] = Belief {
                t_s,
                ellipse: ErrorEllipse::from_parts(
                    f64::from(report.minor_sigma_cm) / 100.0,
                    f64::from(report.major_sigma_cm) / 100.0,
                    acoustic::rad_from_angle(report.minor_axis_angle),
                ),
            };
        }
        Ok(())
    }

    /// The model of every AUV's error just after the ping at step `k` from `beacon_m`. At step 0 it is the
    /// initial error. Later, each AUV's latest report (or the initial error) is aged to one period before
    /// t_k (growing both axes by α per second: the AUV dead-reckons), then the ping at t_k is applied as
    /// the mission's model's range update (`[planner] model`: the paper's, which adds the period's ατ,
    /// or the covariance's, which predicts P += ατ I and updates), or, when the AUVs take turns to
    /// range and it is not this AUV's, the period's ατ alone. With the covariance model a report's two
    /// sigmas and minor-axis angle are the AUV filter's full 2×2 covariance, and ageing it adds α per
    /// second times I, which keeps its axes.
    fn model_at(&self, k: usize, beacon_m: Vec2) -> Vec<ErrorEllipse> {
        let tau_s = self.mission.model.tau_s;
        let alpha = self.mission.model.alpha_m2_per_s;
        let t_s = k as f64 * tau_s;
        let auvs = self.scenario.auv_positions_at(k);
        self.beliefs
            .iter()
            .zip(auvs)
            .enumerate()
            .map(|(j, (belief, auv))| {
                if k == 0 {
                    return belief.ellipse;
                }
                let age_s = (t_s - belief.t_s - tau_s).max(0.0);
                let aged = belief.ellipse.after_no_range(alpha * age_s);
                self.scenario.after_ping(k, j, &aged, auv - beacon_m)
            })
            .collect()
    }

    /// A navigation fix at step time t_k: the ping, the decision, the model.
    pub fn on_nav(&mut self, nav: &NavFix) -> Result<NavOutcome, PlannerError> {
        let tau_s = self.mission.model.tau_s;
        let t_s = s_from_ns(nav.header.t_ns);
        let k = (t_s / tau_s).round();
        if (k * tau_s - t_s).abs() > 1e-6 || k < 0.0 || k > self.scenario.steps() as f64 {
            return Err(PlannerError::NotAStep { t_s, tau_s });
        }
        let k = k as usize;
        if self.last_step.is_some_and(|last| k <= last) {
            return Err(PlannerError::AlreadyDecided { step: k });
        }
        self.last_step = Some(k);
        let position = Vec2::new(nav.position_m[0], nav.position_m[1]);
        let (model, decision) = match &self.offline {
            Some(plan) => {
                let model = plan.ellipses_at(k).to_vec();
                (model, plan.decisions.get(k).copied())
            }
            None => {
                let model = self.model_at(k, position);
                let beacon = BeaconState::new(position, nav.heading_rad);
                let decision = (k < self.scenario.steps())
                    .then(|| self.planner.decide(&self.scenario, k, &beacon, &model));
                (model, decision)
            }
        };
        let ping = self.ping(k, nav, position, decision.map_or(0.0, |d| d.turn_rad));
        let header = Header {
            t_ns: nav.header.t_ns,
            seq: k as u64,
        };
        let command = decision.map(|d| BeaconCommand {
            header,
            step: k as u64,
            turn_rad: d.turn_rad,
            speed_mps: self.speed_mps,
        });
        let state = PlannerState {
            header,
            step: k as u64,
            turn_rad: decision.map_or(0.0, |d| d.turn_rad),
            feasible: decision.is_none_or(|d| d.feasible),
            model: self
                .mission
                .auvs
                .iter()
                .zip(&model)
                .map(|(auv, e)| ModelEllipse {
                    auv: auv.id.clone(),
                    eps_m: e.eps_m(),
                    epsbar_m: e.epsbar_m(),
                    theta_rad: e.theta_rad(),
                })
                .collect(),
        };
        Ok(NavOutcome {
            ping,
            command,
            state,
        })
    }

    /// The ping of step `k`, decided at the fix `nav` (the beacon at `position`) with the turn
    /// `turn_rad`: it leaves `[ranging] ping_delay_s` after the fix, from where the beacon is then (it
    /// holds its new heading for the period; the delay is shorter than the period), and says so, with
    /// the velocity it holds.
    fn ping(&self, k: usize, nav: &NavFix, position: Vec2, turn_rad: f64) -> Transmit {
        let delay_s = self.mission.ranging.ping_delay_s;
        let heading = navcore::geometry::unit(nav.heading_rad + turn_rad);
        let velocity = heading * self.speed_mps;
        let at = position + velocity * delay_s;
        let t_ns = nav.header.t_ns + wire::ns_from_s(delay_s);
        let frame = encode(&AcousticFrame::Ping(BeaconPing {
            beacon: BEACON_ADDRESS,
            seq: k as u16,
            tx_time_us: t_ns / 1000,
            position_cm: [acoustic::cm_from_m(at.x), acoustic::cm_from_m(at.y)],
            velocity_cm_s: [
                acoustic::cm_s_from_m_s(velocity.x),
                acoustic::cm_s_from_m_s(velocity.y),
            ],
        }));
        let frame = match &self.frame_key {
            None => frame,
            Some(key) => key.seal(BEACON_ADDRESS, frame),
        };
        if frame.len() > acoustic::MAX_PING_BYTES {
            // Only with a frame key, beyond ±167 km, 81 m/s or 51 days (`wire::auth`): the modem refuses it.
            tracing::error!(
                bytes = frame.len(),
                "ping {k} is longer than a Micro-Modem rate-0 frame ({} bytes)",
                acoustic::MAX_PING_BYTES
            );
        }
        Transmit {
            header: Header {
                t_ns,
                seq: k as u64,
            },
            from: BEACON_ADDRESS,
            frame,
        }
    }

    /// The whole planned path, in offline mode (none online).
    pub fn planned_path(&self, header: Header) -> Option<PlannedPath> {
        self.offline.as_ref().map(|plan| PlannedPath {
            header,
            tau_s: self.mission.model.tau_s,
            positions_m: plan
                .beacon
                .iter()
                .map(|b| [b.position_m.x, b.position_m.y])
                .collect(),
            turns_rad: plan.decisions.iter().map(|d| d.turn_rad).collect(),
        })
    }

    /// A digest of the planner's beliefs.
    pub fn digest(&self) -> u64 {
        let mut digest = Digest::new();
        for b in &self.beliefs {
            digest
                .f64(b.t_s)
                .f64(b.ellipse.eps_sq_m2)
                .f64(b.ellipse.epsbar_sq_m2);
        }
        digest.value()
    }
}

/// One input of the planner.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// An AUV's error report, from the beacon's modem, and when it arrived (ns).
    Report(ErrorReport, u64),
    /// The beacon's navigation fix.
    Nav(NavFix),
}

/// The planner as a node of the driver: member `beacon-planner`, reading the beacon's receptions and
/// navigation fixes, publishing pings, commands, its state and (offline) the planned path. Purely
/// reactive: the fixes pace it.
pub struct PlannerNode {
    planner: BeaconPlanner,
    rx_key: String,
    nav_key: String,
    tx_key: String,
    command_key: String,
    state_key: String,
    plan_key: String,
    plan_published: bool,
    /// With a frame key: which reports are fresh.
    freshness: Option<Freshness>,
}

impl PlannerNode {
    /// The node of `mission` (offline: planning the whole mission here).
    pub fn new(mission: &Mission) -> Self {
        let name = &mission.name;
        Self {
            planner: BeaconPlanner::new(mission),
            rx_key: keys::acoustic_rx(name, BEACON),
            nav_key: keys::beacon_nav(name),
            tx_key: keys::acoustic_tx(name, BEACON),
            command_key: keys::beacon_command(name),
            state_key: keys::planner_state(name),
            plan_key: keys::planned_path(name),
            plan_published: false,
            freshness: mission
                .security
                .frame_key
                .is_some()
                .then(|| Freshness::new(wire::ns_from_s(mission.security.freshness_window_s))),
        }
    }
}

impl Node for PlannerNode {
    type Input = Input;

    fn name(&self) -> &str {
        members::BEACON_PLANNER
    }

    fn subscriptions(&self) -> Vec<String> {
        vec![self.rx_key.clone(), self.nav_key.clone()]
    }

    fn outputs(&self) -> Vec<String> {
        let mut keys = vec![
            self.tx_key.clone(),
            self.command_key.clone(),
            self.state_key.clone(),
        ];
        if self.planner.offline.is_some() {
            keys.push(self.plan_key.clone());
        }
        keys
    }

    fn decode(&self, key: &str, payload: &[u8]) -> Result<Input, Refusal> {
        if key == self.rx_key {
            let reception: Reception = decode_checked(payload)?;
            let frame = match self.planner.frame_key() {
                None => &reception.frame[..],
                Some(key) => key.open(reception.from, &reception.frame)?,
            };
            match decode::<AcousticFrame>(frame)? {
                AcousticFrame::Report(report) => Ok(Input::Report(report, reception.arrival_ns)),
                AcousticFrame::Ping(ping) => Err(Refusal::Unexpected(format!(
                    "a ping (from modem address {}) on the beacon's receptions",
                    ping.beacon
                ))),
                AcousticFrame::RangeRequest(_) | AcousticFrame::Range(_) => {
                    Err(Refusal::Unexpected(format!(
                        "a two-way range (from modem address {}) on the beacon's receptions: it is \
                         the AUV's modem's, not the beacon's",
                        reception.from
                    )))
                }
            }
        } else if key == self.nav_key {
            decode_checked(payload).map(Input::Nav)
        } else {
            Err(Refusal::Unexpected(format!(
                "`{key}` is not read by the planner"
            )))
        }
    }

    /// Reports first (on the lockstep clock a step's inbox has `acoustic/rx` before
    /// `vehicle/beacon/nav` anyway), so that they count for the decision of the same step.
    fn step(&mut self, now_ns: u64, inputs: Vec<Input>, out: &mut Outbox) -> Result<(), NodeError> {
        if !self.plan_published {
            // Offline: the whole path goes out with the first step, before the beacon follows it.
            if let Some(path) = self.planner.planned_path(Header {
                t_ns: now_ns,
                seq: 0,
            }) {
                out.publish(self.plan_key.clone(), &path);
            }
            self.plan_published = true;
        }
        let (reports, fixes): (Vec<Input>, Vec<Input>) = inputs
            .into_iter()
            .partition(|i| matches!(i, Input::Report(..)));
        for input in reports.into_iter().chain(fixes) {
            match input {
                Input::Report(report, arrival_ns) => {
                    if let Some(freshness) = &mut self.freshness {
                        let time_ns = report.time_us.saturating_mul(1000);
                        if let Err(e) =
                            freshness.accept(report.auv, report.seq, time_ns, arrival_ns)
                        {
                            out.reject_frame(self.rx_key.clone(), &e);
                            continue;
                        }
                    }
                    if let Err(e) = self.planner.on_report(&report) {
                        out.reject(self.rx_key.clone(), e);
                    }
                }
                Input::Nav(nav) => match self.planner.on_nav(&nav) {
                    Ok(outcome) => {
                        out.publish(self.tx_key.clone(), &outcome.ping);
                        if let Some(command) = &outcome.command {
                            out.publish(self.command_key.clone(), command);
                        }
                        out.publish(self.state_key.clone(), &outcome.state);
                    }
                    Err(e) => out.reject(self.nav_key.clone(), e),
                },
            }
        }
        Ok(())
    }

    fn next_event_ns(&self) -> Option<u64> {
        None
    }

    fn digest(&self) -> u64 {
        self.planner.digest()
    }

    /// The AUVs' reports need not wake the planner: it only takes note of them (their own times,
    /// their arrival times as the reception states them) and uses them at its next fix, before
    /// which it takes every report it has been handed. So the lockstep clock spares a step for each.
    fn passive(&self) -> Vec<String> {
        vec![self.rx_key.clone()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mission(mode: &str) -> Mission {
        let text = include_str!("../../../config/paper-1auv.toml")
            .replace("mode = \"online\"", &format!("mode = \"{mode}\""));
        Mission::parse(&text, "t").expect("valid")
    }

    /// A reception of `frame` from AUV address 1, the AUV's report number `seq`, arriving at
    /// `arrival_s`.
    fn reception(seq: u16, arrival_s: f64, frame: Vec<u8>) -> Vec<u8> {
        encode(&Reception {
            header: Header {
                t_ns: (arrival_s * 1e9) as u64,
                seq: u64::from(seq),
            },
            from: 1,
            arrival_ns: (arrival_s * 1e9) as u64,
            frame,
        })
    }

    fn nav(k: u64, position: Vec2, heading: f64) -> NavFix {
        NavFix {
            header: Header {
                t_ns: k * 10_000_000_000,
                seq: k,
            },
            position_m: [position.x, position.y],
            heading_rad: heading,
        }
    }

    /// The contract of its passive key: a step with reports alone publishes nothing and asks for no
    /// event, and whether the reports come in the step of their arrival or in a later one, one by
    /// one or together, the planner ends in the same state and answers its next fix the same.
    #[test]
    fn reports_are_taken_the_same_in_whatever_step_they_come() {
        let m = mission("online");
        let report = |seq: u16, arrival_s: f64| {
            let frame = encode(&AcousticFrame::Report(ErrorReport {
                auv: 1,
                seq,
                time_us: ((arrival_s - 0.1) * 1e6) as u64,
                position_cm: [1000 * i32::from(seq), -500],
                minor_sigma_cm: 100 + u32::from(seq),
                major_sigma_cm: 300,
                minor_axis_angle: 4096 * seq,
            }));
            reception(seq, arrival_s, frame)
        };
        let reports = [report(0, 0.4), report(1, 10.4), report(2, 20.5)];
        let fix = encode(&nav(3, Vec2::new(100.0, 100.0), 0.3));
        let run = |batches: &[(u64, &[usize])]| {
            let mut node = PlannerNode::new(&m);
            let (rx, nav_key) = (node.rx_key.clone(), node.nav_key.clone());
            for (now_ns, which) in batches {
                let inputs = which
                    .iter()
                    .map(|&i| node.decode(&rx, &reports[i]).unwrap())
                    .collect();
                let mut out = Outbox::default();
                node.step(*now_ns, inputs, &mut out).unwrap();
                assert_eq!(out, Outbox::default(), "reports alone publish nothing");
                assert_eq!(node.next_event_ns(), None);
            }
            let digest = node.digest();
            let mut out = Outbox::default();
            let input = node.decode(&nav_key, &fix).unwrap();
            node.step(30_000_000_000, vec![input], &mut out).unwrap();
            (digest, out)
        };
        let one_by_one = run(&[
            (400_000_000, &[0]),
            (10_400_000_000, &[1]),
            (20_500_000_000, &[2]),
        ]);
        let late = run(&[(25_000_000_000, &[0, 1, 2])]);
        let split = run(&[(12_000_000_000, &[0, 1]), (29_000_000_000, &[2])]);
        assert_eq!(late, one_by_one);
        assert_eq!(split, one_by_one);
        assert!(!one_by_one.1.publications.is_empty(), "the fix is answered");
        assert_ne!(
            run(&[(400_000_000, &[0])]).0,
            one_by_one.0,
            "the reports change the state"
        );
        assert_eq!(m.planner.mode, Mode::Online);
    }

    #[test]
    fn with_every_report_as_predicted_online_follows_the_offline_plan() {
        let offline = mission("offline");
        let plan = plan_mission(
            &offline.scenario(),
            offline.planner.strategy,
            offline.beacon_start(),
            &offline.initial_ellipses(),
            SearchMethod::BranchAndBound,
        );
        let mut online = BeaconPlanner::new(&mission("online"));
        for k in 0..40u64 {
            let b = plan.beacon[k as usize];
            let out = online.on_nav(&nav(k, b.position_m, b.heading_rad)).unwrap();
            assert_eq!(
                out.command.unwrap().turn_rad,
                plan.decisions[k as usize].turn_rad,
                "step {k}"
            );
            // The AUV reports exactly the model's ellipse, right at the ping.
            let e = plan.ellipses_at(k as usize)[0];
            online.beliefs[0] = Belief {
                t_s: k as f64 * 10.0,
                ellipse: e,
            };
        }
    }

    /// With the covariance model, the online model is the AUV filter's covariance: the report's, aged
    /// by α per second times I, predicted by ατ I and updated by the ping's range (the Kalman update,
    /// checked here by hand on a report with its minor axis along x and the beacon due north).
    #[test]
    fn the_covariance_model_follows_the_reports_covariance() {
        let text = include_str!("../../../config/paper-1auv.toml").replace(
            "[planner]",
            "[planner]\nmodel = \"covariance\"\ncost_to_go_steps = 8",
        );
        let m = Mission::parse(&text, "t").expect("valid");
        let mut p = BeaconPlanner::new(&m);
        let (alpha, tau) = (m.model.alpha_m2_per_s, m.model.tau_s);
        // A report at t = 30 s: σ = 1 m along x, 5 m along y.
        p.on_report(&ErrorReport {
            auv: 1,
            seq: 0,
            time_us: 30_000_000,
            position_cm: [0, 0],
            minor_sigma_cm: 100,
            major_sigma_cm: 500,
            minor_axis_angle: 0,
        })
        .unwrap();
        // The fix at step 5 (t = 50 s): aged 10 s to t_5 − τ, predicted by ατ, then the range.
        let k = 5usize;
        let auv = p.scenario.auv_positions_at(k)[0];
        let beacon = auv - Vec2::new(0.0, 300.0);
        let model = p.model_at(k, beacon);
        let grown = alpha * (50.0 - 30.0 - tau) + alpha * tau;
        let (pxx, pyy) = (1.0 + grown, 25.0 + grown);
        // The range along y: P_yy ← P_yy σ² / (P_yy + σ²), P_xx unchanged.
        let sigma_sq = m.model.range_sigma_m.powi(2);
        let expected_trace = pxx + pyy * sigma_sq / (pyy + sigma_sq);
        assert!(
            (model[0].cost_m2() - expected_trace).abs() < 1e-9,
            "{} vs {expected_trace}",
            model[0].cost_m2()
        );
        // And it decides, on that model.
        let out = p.on_nav(&nav(k as u64, beacon, 0.0)).unwrap();
        assert!(out.command.is_some());
        assert!(
            (out.state.model[0].eps_m.powi(2) + out.state.model[0].epsbar_m.powi(2)
                - expected_trace)
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn an_auv_not_heard_from_grows_in_both_axes() {
        let m = mission("online");
        let mut p = BeaconPlanner::new(&m);
        let b = m.beacon_start();
        let first = p.on_nav(&nav(1, b.position_m, 0.0)).unwrap().state.model[0].clone();
        let later = p.on_nav(&nav(30, b.position_m, 0.0)).unwrap().state.model[0].clone();
        // 29 more periods of dead reckoning: ε̄² grows by about 29 ατ.
        assert!(
            later.epsbar_m.powi(2) > first.epsbar_m.powi(2) + 25.0,
            "{first:?} -> {later:?}"
        );
        assert!(
            (later.eps_m - 1.0).abs() < 1e-9,
            "the ping at t_k still fixes ε"
        );
    }

    #[test]
    fn reports_replace_the_model_and_unknown_senders_are_errors() {
        let m = mission("online");
        let mut p = BeaconPlanner::new(&m);
        let report = ErrorReport {
            auv: 1,
            seq: 0,
            time_us: 100_000_000,
            position_cm: [0, 0],
            minor_sigma_cm: 100,
            major_sigma_cm: 500,
            minor_axis_angle: 0,
        };
        p.on_report(&report).unwrap();
        assert_eq!(p.beliefs[0].t_s, 100.0);
        assert!((p.beliefs[0].ellipse.epsbar_m() - 5.0).abs() < 1e-12);
        assert_eq!(
            p.on_report(&ErrorReport { auv: 9, ..report }),
            Err(PlannerError::UnknownAuv(9))
        );
        assert_eq!(
            p.on_report(&ErrorReport { auv: 0, ..report }),
            Err(PlannerError::UnknownAuv(0))
        );
    }

    #[test]
    fn pings_carry_position_and_time_and_fit_a_frame() {
        let m = mission("online");
        let mut p = BeaconPlanner::new(&m);
        let out = p.on_nav(&nav(0, Vec2::new(100.0, 100.0), 0.0)).unwrap();
        assert!(out.ping.frame.len() <= acoustic::MAX_PING_BYTES);
        match decode::<AcousticFrame>(&out.ping.frame).unwrap() {
            AcousticFrame::Ping(ping) => {
                assert_eq!(ping.position_cm, [10_000, 10_000]);
                assert_eq!(ping.tx_time_us, 0);
            }
            other => panic!("{other:?}"),
        }
        assert!(
            p.on_nav(&nav(720, Vec2::new(0.0, 0.0), 0.0))
                .unwrap()
                .command
                .is_none(),
            "no turn after the last step"
        );
        let off = NavFix {
            header: Header {
                t_ns: 5_000_000_000,
                seq: 0,
            },
            position_m: [0.0, 0.0],
            heading_rad: 0.0,
        };
        assert!(matches!(p.on_nav(&off), Err(PlannerError::NotAStep { .. })));
    }

    #[test]
    fn a_delayed_ping_leaves_later_from_where_the_turn_takes_the_beacon() {
        let text = include_str!("../../../config/paper-1auv.toml").to_owned()
            + "\n[ranging]\nping_delay_s = 1.0\n";
        let m = Mission::parse(&text, "t").expect("valid");
        let mut p = BeaconPlanner::new(&m);
        let heading = 0.3;
        let out = p.on_nav(&nav(3, Vec2::new(100.0, 50.0), heading)).unwrap();
        let turn = out.command.expect("a turn").turn_rad;
        assert_eq!(out.ping.header.t_ns, 31_000_000_000);
        let AcousticFrame::Ping(ping) = decode::<AcousticFrame>(&out.ping.frame).unwrap() else {
            panic!("a ping");
        };
        assert_eq!(ping.tx_time_us, 31_000_000);
        // One second along the new heading at the beacon's speed (what world-sim's truth says).
        let speed = m.beacon.speed_mps;
        let expected = [
            100.0 + speed * (heading + turn).cos(),
            50.0 + speed * (heading + turn).sin(),
        ];
        for (cm, m) in ping.position_cm.iter().zip(expected) {
            assert_eq!(*cm, acoustic::cm_from_m(m));
        }
    }

    #[test]
    fn with_a_frame_key_pings_go_out_sealed_and_only_genuine_fresh_reports_count() {
        use wire::auth::FrameKey;
        let bytes = [7u8; 32];
        let key = FrameKey::new(&bytes);
        let text = include_str!("../../../config/paper-1auv.toml").to_owned()
            + "\n[security]\nframe_key_file = \"frame.key\"\n";
        let mut m = Mission::parse(&text, "t").expect("valid");
        m.security.frame_key = Some(navcore::mission::FrameKeyBytes(bytes));
        let mut node = PlannerNode::new(&m);
        let b = m.beacon_start();

        // The ping is sealed by the beacon (address 0), and fits a Micro-Modem rate-0 frame.
        let mut out = Outbox::default();
        node.step(
            10_000_000_000,
            vec![Input::Nav(nav(1, b.position_m, 0.0))],
            &mut out,
        )
        .unwrap();
        let ping = out
            .publications
            .iter()
            .find(|p| p.key == node.tx_key)
            .unwrap();
        let tx: Transmit = decode(&ping.payload).unwrap();
        assert!(
            tx.frame.len() <= acoustic::MAX_PING_BYTES,
            "{} bytes",
            tx.frame.len()
        );
        assert!(matches!(
            decode::<AcousticFrame>(key.open(0, &tx.frame).unwrap()).unwrap(),
            AcousticFrame::Ping(p) if p.seq == 1
        ));

        let report = |seq: u16, time_s: f64, arrival_s: f64, with: &FrameKey| {
            let frame = encode(&AcousticFrame::Report(ErrorReport {
                auv: 1,
                seq,
                time_us: (time_s * 1e6) as u64,
                position_cm: [0, 0],
                minor_sigma_cm: 100,
                major_sigma_cm: 200,
                minor_axis_angle: 0,
            }));
            reception(seq, arrival_s, with.seal(1, frame))
        };
        // A report sealed with another key is refused before the node sees it.
        let refusal = node
            .decode(
                &node.rx_key.clone(),
                &report(1, 10.2, 10.4, &FrameKey::new(&[8; 32])),
            )
            .unwrap_err();
        assert_eq!(refusal.frame_kind(), Some("unauthenticated"));
        // A genuine one counts; the same again, and a genuine one 30 s late, do not.
        let rx_key = node.rx_key.clone();
        let inputs = [
            report(1, 10.2, 10.4, &key),
            report(1, 10.2, 10.4, &key),
            report(2, 20.2, 50.4, &key),
        ]
        .iter()
        .map(|payload| node.decode(&rx_key, payload).unwrap())
        .collect();
        let before = node.digest();
        let mut out = Outbox::default();
        node.step(60_000_000_000, inputs, &mut out).unwrap();
        let kinds: Vec<_> = out.rejections.iter().map(|r| r.frame_kind).collect();
        assert_eq!(kinds, vec![Some("replayed"), Some("out_of_window")]);
        assert_ne!(
            node.digest(),
            before,
            "the genuine report replaced the model"
        );
    }
}
