//! The survey-auv-localizer process (DESIGN.md section 1; one per survey AUV): dead reckoning from the
//! velocity the AUV's sensors measure, fused with ranges to the beacon in [`navcore::ekf::RangeEkf`]. It
//! publishes the estimate and its covariance for everyone, and answers each range with a compact
//! [`wire::acoustic::ErrorReport`] sent back to the beacon through the acoustic channel, so that an
//! online planner can replace its model of this AUV's error.
//!
//! Ranges come one of two ways (`[ranging] mode`):
//! - **One-way travel time** (`owtt`, synchronised clocks): every ping is a range, c × (arrival − the
//!   ping's transmit time), to the beacon where the ping says it was.
//! - **Two-way travel time** (`twtt`, no shared clock): after ping k the AUV whose turn it is (index
//!   k mod N of the mission's N AUVs) asks its modem to interrogate the beacon's
//!   ([`wire::acoustic::RangeRequest`]); the modem answers with the one-way travel time
//!   ([`wire::acoustic::TwoWayRange`]). The beacon answered at about the reply's arrival less the
//!   travel time, and the ping arrived at its transmit time plus about the same travel time, so the
//!   beacon had moved on from the ping's position for (reply arrival − ping arrival), both on the
//!   AUV's own clock: the range is fused against ping position + ping velocity × that interval, at
//!   the reply's arrival less the travel time. No clock offset enters.
//!
//! The estimator is sans-IO: [`Localizer`] turns one step's inbox into the messages to publish with one
//! pure call ([`Localizer::step`]), so tests drive it without a bus. [`LocalizerNode`] is the node the
//! driver in `bus` runs on either clock: it only feeds the decoded inputs to the [`Localizer`] and turns
//! what it refuses into counted rejections.
//!
//! Timing. A [`DeadReckoning`] message reports the mean velocity measured over (t_end − interval, t_end],
//! and it arrives at t_end, after the ranges of that interval. Rather than hold the ranges back, the
//! localizer predicts to a range's arrival time with the latest velocity it knows (zero before the first
//! DR), fuses the range at once, and when the interval's DR arrives moves the mean by
//! (v_measured − v_used) × (time predicted since the previous DR's end) with
//! [`navcore::ekf::RangeEkf::translate`] before predicting on to t_end. The dead-reckoned part of the mean
//! is then exactly what dead reckoning with the measured velocities gives, and every range is used at
//! its own time (linearised about the estimate as it stood then).

use navcore::ekf::{EkfError, RangeEkf, RangeOutcome};
use navcore::mission::{Mission, RangingMode};
use navcore::Vec2;
use wire::acoustic::{self, AcousticFrame, BeaconPing, ErrorReport, RangeRequest, TwoWayRange};
use wire::auth::{FrameKey, FrameRejection, Freshness};
use wire::channel::{Reception, Transmit};
use wire::codec::Message as _;
use wire::nav::Estimate;
use wire::node::{decode_checked, Digest, Node, NodeError, Outbox, Refusal};
use wire::table::members;
use wire::vehicle::DeadReckoning;
use wire::{keys, s_from_ns, Header, NS_PER_S};

/// The innovation gate on the normalised innovation squared: 9 is a 3-σ range residual, beyond which a
/// range is taken for an outlier or a multipath arrival and discarded.
pub const GATE_NIS: f64 = 9.0;

/// How far (s) a DR interval's start may be from the previous DR's end and still count as contiguous: bus
/// times are whole nanoseconds and intervals are f64 seconds, so they never agree to the last bit.
const INTERVAL_TOLERANCE_S: f64 = 1e-6;

/// Across a gap in dead reckoning (messages lost, the process restarting) the AUV is assumed to follow
/// its planned path, with an uncertainty on its unmeasured velocity of this fraction of its planned
/// speed (per axis): the position's variance grows by (fraction × speed × gap)² on top of α per second.
pub const GAP_VELOCITY_FRACTION: f64 = 0.1;

/// Why the localizer refuses an input (or, for [`LocalizerError::UnknownAuv`] and
/// [`LocalizerError::NoModemAddress`], cannot start). As a node, it counts a refused input and goes on.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum LocalizerError {
    /// The AUV id is not one of the mission's AUVs.
    #[error("AUV `{auv}` is not in the mission (its AUVs are {known:?})")]
    UnknownAuv {
        /// The id asked for.
        auv: String,
        /// The mission's AUV ids, in order.
        known: Vec<String>,
    },
    /// The AUV's modem address (its index in the mission + 1) does not fit the frames' one-byte field.
    #[error(
        "AUV `{auv}` is number {index} (0-based) of the mission: its modem address {index} + 1 does \
         not fit in a byte"
    )]
    NoModemAddress {
        /// The AUV's id.
        auv: String,
        /// Its 0-based index in the mission.
        index: usize,
    },
    /// A received acoustic frame does not decode.
    #[error("acoustic frame from modem address {from}, arriving at t = {arrival_s} s: {source}")]
    Frame {
        /// The sender's modem address.
        from: u8,
        /// The frame's arrival time (s).
        arrival_s: f64,
        /// Why it does not decode.
        source: wire::DecodeError,
    },
    /// A dead-reckoning interval that is empty, or starts before the previous one ended (a late or
    /// duplicated message): the velocity of the overlap would be counted twice.
    #[error(
        "dead reckoning ending at t = {t_end_s} s over {interval_s} s: expected a positive interval \
         starting no earlier than where the previous one ended, at t = {previous_end_s} s"
    )]
    DeadReckoningInterval {
        /// The interval's end (s).
        t_end_s: f64,
        /// Its length as reported (s).
        interval_s: f64,
        /// Where the previous interval ended (s; 0 before the first).
        previous_end_s: f64,
    },
    /// A ping refused for its tag or its freshness ([`wire::auth`]).
    #[error("{0}")]
    FrameRejected(#[from] FrameRejection),
    /// A two-way range that does not answer this AUV's last interrogation (another AUV's, or for a
    /// ping this AUV did not interrogate after, or repeated).
    #[error(
        "two-way range for AUV address {auv} after ping {ping_seq}: expected one for address {address} \
         after ping {expected}"
    )]
    UnexpectedRange {
        /// The range's AUV address.
        auv: u8,
        /// Its ping.
        ping_seq: u16,
        /// This AUV's address.
        address: u8,
        /// The ping of the interrogation waiting for its answer, if any.
        expected: String,
    },
    /// The filter refused an input (time going backwards, a non-finite velocity, a beacon exactly at the
    /// estimate, ...).
    #[error("{context}: {source}")]
    Ekf {
        /// The input being handled.
        context: String,
        /// The filter's reason.
        source: EkfError,
    },
}

/// A range the localizer took, and what the filter did with it (for logs and tests).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeFix {
    /// When the range was measured (ns since the mission start): a ping's arrival (one-way), or the
    /// reply's arrival less the travel time (two-way).
    pub arrival_ns: u64,
    /// The beacon's position then, from the ping (m).
    pub beacon_m: Vec2,
    /// The range: c × (arrival − transmit), or c × the two-way range's one-way travel time (m).
    pub range_m: f64,
    /// Fused or gated out, with the innovation.
    pub outcome: RangeOutcome,
}

/// What a received frame leads to.
#[derive(Clone, Debug, PartialEq)]
pub enum Heard {
    /// A range was fused (a ping with one-way travel time, a two-way range).
    Fused(Outcome),
    /// A ping with two-way travel time on this AUV's turn: the interrogation to hand to the modem, on
    /// [`wire::keys::acoustic_tx`].
    Interrogate(Transmit),
}

impl Heard {
    /// The fused range's outcome, if that is what it was.
    pub fn fused(self) -> Option<Outcome> {
        match self {
            Heard::Fused(outcome) => Some(outcome),
            Heard::Interrogate(_) => None,
        }
    }
}

/// What a range leads to: the range, the estimate after it, and the error report to send to the beacon.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    /// The range and the filter's verdict on it.
    pub fix: RangeFix,
    /// The estimate after the range, to publish on [`wire::keys::estimate`].
    pub estimate: Estimate,
    /// The report, as it goes on the modem (also encoded in `transmit.frame`).
    pub report: ErrorReport,
    /// The report handed to the modem, to publish on [`wire::keys::acoustic_tx`].
    pub transmit: Transmit,
}

/// One message of a step's inbox, decoded.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// From the AUV's dead-reckoning sensors ([`wire::keys::dead_reckoning`]).
    DeadReckoning(DeadReckoning),
    /// From the AUV's modem ([`wire::keys::acoustic_rx`]).
    Reception(Reception),
}

impl Input {
    /// The time the estimator handles the input at: a DR interval's end, a frame's arrival (ns).
    pub fn time_ns(&self) -> u64 {
        match self {
            Input::DeadReckoning(dr) => dr.header.t_ns,
            Input::Reception(rx) => rx.arrival_ns,
        }
    }

    /// Orders inputs at the same time: dead reckoning first, so that a range arriving exactly at an
    /// interval's end is fused after that interval's velocity is known.
    fn rank(&self) -> u8 {
        match self {
            Input::DeadReckoning(_) => 0,
            Input::Reception(_) => 1,
        }
    }
}

/// Sorts a step's inbox into the order the estimator must see it: by time (DR by its interval's end,
/// receptions by arrival), DR first on ties. The sort is stable, so equal inputs keep the bus's
/// deterministic order (key order, then publication order).
pub fn sort_inbox(inbox: &mut [Input]) {
    inbox.sort_by_key(|input| (input.time_ns(), input.rank()));
}

/// A message the localizer wants published, in the order it produced them.
#[derive(Clone, Debug, PartialEq)]
pub enum Publication {
    /// On [`wire::keys::estimate`] for this AUV.
    Estimate(Estimate),
    /// An error report for the modem, on [`wire::keys::acoustic_tx`] for this AUV.
    Transmit(Transmit),
}

/// One survey AUV's estimator: the EKF and the dead-reckoning bookkeeping around it, with no I/O.
#[derive(Clone, Debug, PartialEq)]
pub struct Localizer {
    /// The position filter.
    ekf: RangeEkf,
    /// This AUV's modem address (its index in the mission + 1).
    address: u8,
    /// α, the DR variance growth (m²/s).
    alpha_m2_per_s: f64,
    /// σ of a range (m).
    range_sigma_m: f64,
    /// c (m/s).
    sound_speed_mps: f64,
    /// The estimate's time (ns), the EKF's time kept exactly.
    t_ns: u64,
    /// The end of the last DR interval (ns; 0 before the first).
    dr_end_ns: u64,
    /// The latest DR velocity (m/s; zero before the first DR): what the filter predicts with until the
    /// next DR says what the velocity really was.
    velocity_mps: Vec2,
    /// τ (ns): dead reckoning comes every period.
    tau_ns: u64,
    /// The AUV's planned path: what it follows across a gap in dead reckoning.
    path: navcore::survey::SurveyPath,
    /// Resumed from an estimate, or carried across a gap up to a range, and no dead reckoning since: the
    /// next interval may begin before the filter's time (its part before is already accounted for).
    resumed: bool,
    /// Estimates produced so far (the next one's sequence number).
    estimates: u64,
    /// Error reports produced so far (the next one's sequence number).
    reports: u64,
    /// One-way or two-way travel time.
    mode: RangingMode,
    /// With two-way travel time, the AUVs take turns: this AUV interrogates after ping k when
    /// k mod `turns` = its index.
    turns: usize,
    /// Interrogations handed to the modem so far (the next one's sequence number).
    requests: u64,
    /// With two-way travel time, the ping of the interrogation waiting for its answer, and when it
    /// arrived (ns, this AUV's clock).
    pending: Option<(BeaconPing, u64)>,
    /// With the mission's frame key: reports go out sealed, and pings are believed only with a right
    /// tag and fresh ([`wire::auth`]).
    frames: Option<(FrameKey, Freshness)>,
}

/// The beacon's position in a ping (m).
fn ping_position(ping: &BeaconPing) -> Vec2 {
    Vec2::new(
        acoustic::m_from_cm(ping.position_cm[0]),
        acoustic::m_from_cm(ping.position_cm[1]),
    )
}

/// Nanoseconds to microseconds, rounded to the nearest.
fn us_from_ns(t_ns: u64) -> u64 {
    t_ns.saturating_add(500) / 1000
}

impl Localizer {
    /// The localizer of AUV `auv` in `mission`: the EKF starts at the AUV's planned start with
    /// σ = ε0 (the mission's initial error) in each axis at t = 0, gated at [`GATE_NIS`].
    ///
    /// An id that is not one of the mission's AUVs is an error naming it (and the ids there are).
    pub fn new(mission: &Mission, auv: &str) -> Result<Self, LocalizerError> {
        let index = mission
            .auvs
            .iter()
            .position(|a| a.id == auv)
            .ok_or_else(|| LocalizerError::UnknownAuv {
                auv: auv.to_owned(),
                known: mission.auvs.iter().map(|a| a.id.clone()).collect(),
            })?;
        let address =
            wire::table::auv_address(index).ok_or_else(|| LocalizerError::NoModemAddress {
                auv: auv.to_owned(),
                index,
            })?;
        let start_m = mission.auvs[index].path.position_at(0.0);
        Ok(Self {
            ekf: RangeEkf::new(start_m, mission.model.initial_error_m, 0.0, GATE_NIS),
            address,
            alpha_m2_per_s: mission.model.alpha_m2_per_s,
            range_sigma_m: mission.model.range_sigma_m,
            sound_speed_mps: mission.channel.sound_speed_mps,
            t_ns: 0,
            dr_end_ns: 0,
            velocity_mps: Vec2::zeros(),
            tau_ns: wire::ns_from_s(mission.model.tau_s),
            path: mission.auvs[index].path.clone(),
            resumed: false,
            estimates: 0,
            reports: 0,
            mode: mission.ranging.mode,
            turns: mission.range_turns(),
            requests: 0,
            pending: None,
            frames: mission.security.frame_key.as_ref().map(|k| {
                (
                    FrameKey::new(&k.0),
                    Freshness::new(wire::ns_from_s(mission.security.freshness_window_s)),
                )
            }),
        })
    }

    /// The localizer of `auv` resuming from its last published `estimate` (a restarted process): the
    /// filter starts there with the estimate's covariance, which grows by α for every second until the
    /// next input; until the next dead reckoning it assumes the AUV holds its planned velocity.
    pub fn resume(
        mission: &Mission,
        auv: &str,
        estimate: &Estimate,
    ) -> Result<Self, LocalizerError> {
        let mut localizer = Self::new(mission, auv)?;
        let index = usize::from(localizer.address) - 1;
        let t_s = s_from_ns(estimate.header.t_ns);
        let c = estimate.covariance_m2;
        let position_m = Vec2::new(estimate.position_m[0], estimate.position_m[1]);
        localizer.ekf = RangeEkf::with_covariance(
            position_m,
            navcore::Matrix2::new(c[0], c[1], c[1], c[2]),
            t_s,
            GATE_NIS,
        );
        let path = &mission.auvs[index].path;
        localizer.velocity_mps = path.position_at(t_s + 1.0) - path.position_at(t_s);
        localizer.t_ns = estimate.header.t_ns;
        localizer.dr_end_ns = estimate.header.t_ns;
        localizer.resumed = true;
        // Its reports' sequence numbers must stay newer than those it sent before it stopped: a beacon
        // with a frame key refuses older ones as replays ([`wire::auth::Freshness`]). It sent at most
        // one report a ping, after ping k at time ≥ kτ, each with an estimate no later than this one:
        // none numbered beyond t / τ.
        localizer.reports = estimate.header.t_ns / localizer.tau_ns.max(1) + 1;
        Ok(localizer)
    }

    /// Handles one step's inbox: sorts it ([`sort_inbox`]), feeds each input to
    /// [`Self::on_dead_reckoning`] or [`Self::on_reception`], and returns what to publish, in order.
    pub fn step(&mut self, mut inbox: Vec<Input>) -> Result<Vec<Publication>, LocalizerError> {
        sort_inbox(&mut inbox);
        let mut out = Vec::with_capacity(2 * inbox.len());
        for input in &inbox {
            match input {
                Input::DeadReckoning(dr) => {
                    out.push(Publication::Estimate(self.on_dead_reckoning(dr)?));
                }
                Input::Reception(rx) => match self.on_reception(rx)? {
                    Some(Heard::Fused(outcome)) => {
                        out.push(Publication::Estimate(outcome.estimate));
                        out.push(Publication::Transmit(outcome.transmit));
                    }
                    Some(Heard::Interrogate(transmit)) => {
                        out.push(Publication::Transmit(transmit));
                    }
                    None => {}
                },
            }
        }
        Ok(out)
    }

    /// Dead reckoning for the interval ending at `dr.header.t_ns`; returns the Estimate to publish.
    ///
    /// The interval must not start before the previous one ended (at 0 for the first): that would be
    /// a late or duplicated message. It may start later (the messages in between were lost, on the wall
    /// clock): the gap was dead-reckoned with the velocity then known, and stays so. The time the filter
    /// has already predicted into this interval (to fuse ranges) used the previous velocity: the mean is
    /// corrected by the difference, then predicted to the interval's end with the measured velocity.
    pub fn on_dead_reckoning(&mut self, dr: &DeadReckoning) -> Result<Estimate, LocalizerError> {
        let t_end_ns = dr.header.t_ns;
        let t_end_s = s_from_ns(t_end_ns);
        let previous_end_s = s_from_ns(self.dr_end_ns);
        let start_s = t_end_s - dr.interval_s;
        let acceptable = dr.interval_s.is_finite()
            && dr.interval_s > 0.0
            && t_end_ns > self.dr_end_ns
            && (start_s >= previous_end_s - INTERVAL_TOLERANCE_S || self.resumed);
        if !acceptable {
            return Err(LocalizerError::DeadReckoningInterval {
                t_end_s,
                interval_s: dr.interval_s,
                previous_end_s,
            });
        }
        let velocity_mps = Vec2::new(dr.velocity_mps[0], dr.velocity_mps[1]);
        if !(velocity_mps.x.is_finite() && velocity_mps.y.is_finite()) {
            return Err(LocalizerError::Ekf {
                context: format!("dead reckoning ending at t = {t_end_s} s"),
                source: navcore::ekf::EkfError::NonFinite { what: "velocity" },
            });
        }
        if start_s > previous_end_s + INTERVAL_TOLERANCE_S {
            self.bridge_gap(start_s)?;
        }
        self.resumed = false;
        // Time already predicted into this interval with the velocity then known (≥ 0: the filter never
        // goes back before a DR's end).
        let start_ns = self.dr_end_ns.max(wire::ns_from_s(start_s));
        let predicted_s = self.t_ns.saturating_sub(start_ns) as f64 / NS_PER_S;
        if self.t_ns > t_end_ns {
            // The message came late (on the wall clock): ranges after the interval's end were fused
            // already, with the filter predicted past it on the old velocity. The filter cannot go
            // back: move the mean by what the measured velocity changes over all the time predicted
            // since the interval's start, which is what dead reckoning with it would have given (the
            // next interval's message corrects the part after this one's end again).
            self.ekf
                .translate((velocity_mps - self.velocity_mps) * predicted_s);
            self.velocity_mps = velocity_mps;
            self.dr_end_ns = t_end_ns;
            return Ok(self.next_estimate());
        }
        // Predict first: it validates the velocity and the time (leaving the state untouched when it
        // refuses them), and on the mean it commutes with the translation.
        self.ekf
            .predict(t_end_s, velocity_mps, self.alpha_m2_per_s)
            .map_err(|source| LocalizerError::Ekf {
                context: format!("dead reckoning ending at t = {t_end_s} s"),
                source,
            })?;
        self.ekf
            .translate((velocity_mps - self.velocity_mps) * predicted_s);
        self.velocity_mps = velocity_mps;
        self.dr_end_ns = t_end_ns;
        self.t_ns = t_end_ns;
        Ok(self.next_estimate())
    }

    /// Dead reckoning stopped at the previous interval's end and resumes at `start_s` (messages were lost,
    /// or the process restarted): carry the estimate along the planned path over the gap, growing its
    /// variance by α per second plus the unmeasured velocity's share ([`GAP_VELOCITY_FRACTION`]), and
    /// take the planned velocity as the one known until the next interval's message.
    fn bridge_gap(&mut self, start_s: f64) -> Result<(), LocalizerError> {
        let from_s = s_from_ns(self.t_ns.max(self.dr_end_ns));
        let gap_s = start_s - s_from_ns(self.dr_end_ns);
        let context = || format!("bridging {gap_s} s without dead reckoning up to t = {start_s} s");
        if start_s > from_s {
            let planned_mps = (self.path.position_at(start_s) - self.path.position_at(from_s))
                / (start_s - from_s);
            self.ekf
                .predict(start_s, planned_mps, self.alpha_m2_per_s)
                .map_err(|source| LocalizerError::Ekf {
                    context: context(),
                    source,
                })?;
            self.t_ns = wire::ns_from_s(start_s);
        }
        let speed_mps =
            (self.path.position_at(start_s + 1.0) - self.path.position_at(start_s)).norm();
        self.ekf
            .inflate((GAP_VELOCITY_FRACTION * speed_mps.max(0.5) * gap_s).powi(2))
            .map_err(|source| LocalizerError::Ekf {
                context: context(),
                source,
            })?;
        self.velocity_mps = self.path.position_at(start_s + 1.0) - self.path.position_at(start_s);
        self.dr_end_ns = self.t_ns.min(wire::ns_from_s(start_s));
        tracing::warn!(
            auv = self.address,
            gap_s,
            sigma_m = self.ekf.sigma_m(),
            "no dead reckoning over a gap: the estimate is carried along the planned path"
        );
        Ok(())
    }

    /// A received frame: a range to fuse (a ping with one-way travel time, a two-way range), giving the
    /// fix, the estimate after it and the ErrorReport (already encoded through [`wire::encode`] in the
    /// returned Transmit) to send back to the beacon; or, for a ping with two-way travel time on this
    /// AUV's turn, the interrogation to hand to the modem.
    ///
    /// Reports (other AUVs' frames), and pings with two-way travel time on other AUVs' turns, are not
    /// for us: `Ok(None)`. A frame that does not decode is an error naming the sender, and so is a
    /// two-way range that answers no interrogation of ours.
    ///
    /// The filter predicts to the range's time with the latest DR velocity and fuses it there (gated;
    /// a rejected range still gets a report). A range measured before the filter's time (delivered
    /// after the DR of its interval, e.g. with a long modem latency) is fused at the filter's time
    /// against the beacon moved by the AUV's dead-reckoned motion since then, which is the same range
    /// seen from where the AUV is now.
    pub fn on_reception(&mut self, rx: &Reception) -> Result<Option<Heard>, LocalizerError> {
        let arrival_s = s_from_ns(rx.arrival_ns);
        let frame_error = |source| LocalizerError::Frame {
            from: rx.from,
            arrival_s,
            source,
        };
        let frame = match &mut self.frames {
            None => wire::decode::<AcousticFrame>(&rx.frame).map_err(frame_error)?,
            Some((key, freshness)) => {
                // A frame that does not decode is judged by its tag first: without a right one it is
                // unauthenticated (a forgery need not even be well formed), with one it is a sender's
                // bug, named.
                let (frame, tagged) = match acoustic::decode_frame(&rx.frame) {
                    Ok(decoded) => decoded,
                    Err(e) => {
                        key.open(rx.from, &rx.frame)?;
                        return Err(frame_error(e));
                    }
                };
                match frame {
                    // Other AUVs' reports are not for us.
                    AcousticFrame::Report(_) => return Ok(None),
                    AcousticFrame::Ping(ping) => {
                        key.open(rx.from, &rx.frame)?;
                        freshness.accept(
                            ping.beacon,
                            ping.seq,
                            ping.tx_time_us.saturating_mul(1000),
                            rx.arrival_ns,
                        )?;
                    }
                    // From the AUV's own modem, over no water: never sealed.
                    AcousticFrame::Range(_) | AcousticFrame::RangeRequest(_) if tagged => {
                        return Err(frame_error(wire::DecodeError::Trailing {
                            message: AcousticFrame::NAME,
                            extra: wire::auth::TAG_BYTES,
                        }))
                    }
                    AcousticFrame::Range(_) | AcousticFrame::RangeRequest(_) => {}
                }
                frame
            }
        };
        match (frame, self.mode) {
            (AcousticFrame::Ping(ping), RangingMode::Owtt) => {
                // Signed: noise or an outlier may put the arrival before the transmission; the gate
                // judges it.
                let travel_ns = i128::from(rx.arrival_ns) - i128::from(ping.tx_time_us) * 1000;
                let range_m = self.sound_speed_mps * (travel_ns as f64 / NS_PER_S);
                let context = format!(
                    "ping {} from modem address {} arriving at t = {arrival_s} s",
                    ping.seq, rx.from
                );
                let fix = self.fuse(rx, rx.arrival_ns, ping_position(&ping), range_m, &context)?;
                Ok(Some(Heard::Fused(fix)))
            }
            (AcousticFrame::Ping(ping), RangingMode::Twtt) => {
                let index = usize::from(self.address) - 1;
                if usize::from(ping.seq) % self.turns != index % self.turns {
                    return Ok(None);
                }
                self.pending = Some((ping, rx.arrival_ns));
                let transmit = Transmit {
                    header: Header {
                        t_ns: rx.header.t_ns.max(rx.arrival_ns),
                        seq: self.requests,
                    },
                    from: self.address,
                    frame: wire::encode(&AcousticFrame::RangeRequest(RangeRequest {
                        auv: self.address,
                        beacon: ping.beacon,
                        ping_seq: ping.seq,
                    })),
                };
                self.requests += 1;
                Ok(Some(Heard::Interrogate(transmit)))
            }
            (AcousticFrame::Range(range), _) => self.on_two_way_range(rx, &range).map(Some),
            (AcousticFrame::Report(_) | AcousticFrame::RangeRequest(_), _) => Ok(None),
        }
    }

    /// A two-way range answering the pending interrogation: fused at the reply's arrival less the
    /// travel time, against the beacon's position then, extrapolated from the ping (module docs).
    fn on_two_way_range(
        &mut self,
        rx: &Reception,
        range: &TwoWayRange,
    ) -> Result<Heard, LocalizerError> {
        let (ping, ping_arrival_ns) = match self.pending {
            Some((ping, at)) if range.auv == self.address && range.ping_seq == ping.seq => {
                (ping, at)
            }
            pending => {
                return Err(LocalizerError::UnexpectedRange {
                    auv: range.auv,
                    ping_seq: range.ping_seq,
                    address: self.address,
                    expected: pending.map_or("none (no interrogation waits)".into(), |(p, _)| {
                        p.seq.to_string()
                    }),
                })
            }
        };
        self.pending = None;
        let moved_s = (rx.arrival_ns as f64 - ping_arrival_ns as f64) / NS_PER_S;
        let velocity = Vec2::new(
            acoustic::m_s_from_cm_s(ping.velocity_cm_s[0]),
            acoustic::m_s_from_cm_s(ping.velocity_cm_s[1]),
        );
        let beacon_m = ping_position(&ping) + velocity * moved_s;
        let range_m = self.sound_speed_mps * (range.travel_time_ns as f64 / NS_PER_S);
        let measured_ns = rx.arrival_ns.saturating_sub(range.travel_time_ns);
        let context = format!(
            "two-way range after ping {} from modem address {}, the reply arriving at t = {} s",
            ping.seq,
            rx.from,
            s_from_ns(rx.arrival_ns)
        );
        self.fuse(rx, measured_ns, beacon_m, range_m, &context)
            .map(Heard::Fused)
    }

    /// Fuses `range_m` to the beacon at `beacon_m`, measured at `measured_ns`, and makes the estimate
    /// and the report that follow. `rx` is the reception that brought it (the report answers when it
    /// was handed over).
    fn fuse(
        &mut self,
        rx: &Reception,
        measured_ns: u64,
        beacon_m: Vec2,
        range_m: f64,
        context: &str,
    ) -> Result<Outcome, LocalizerError> {
        let measured_s = s_from_ns(measured_ns);
        let ekf_error = |source| LocalizerError::Ekf {
            context: context.to_owned(),
            source,
        };
        // No dead reckoning for over two periods (a partition, a restart): carry the estimate along the
        // planned path, with the uncertainty that goes with it, before the range is weighed against it.
        // One late period is not a gap: its message may still come and be folded in.
        if measured_ns > self.dr_end_ns.saturating_add(2 * self.tau_ns) {
            self.bridge_gap(measured_s)?;
            // The interval whose message comes next began before the bridge's end.
            self.resumed = true;
        }
        let seen_from_m = if measured_ns >= self.t_ns {
            self.ekf
                .predict(measured_s, self.velocity_mps, self.alpha_m2_per_s)
                .map_err(ekf_error)?;
            self.t_ns = measured_ns;
            beacon_m
        } else {
            let lag_s = (self.t_ns - measured_ns) as f64 / NS_PER_S;
            beacon_m + self.velocity_mps * lag_s
        };
        let outcome = self
            .ekf
            .update_range(seen_from_m, range_m, self.range_sigma_m)
            .map_err(ekf_error)?;
        if let RangeOutcome::Rejected { innovation_m, nis } = outcome {
            tracing::debug!(
                auv = self.address,
                innovation_m,
                nis,
                "range gated out: {context}"
            );
        }
        let estimate = self.next_estimate();
        let report = self.report();
        let transmit = Transmit {
            // The node answers when its modem hands it the frame (the step it handles it in), never
            // before: with zero latency that is the arrival itself.
            header: Header {
                t_ns: rx.header.t_ns.max(rx.arrival_ns),
                seq: self.reports,
            },
            from: self.address,
            frame: match &self.frames {
                None => wire::encode(&AcousticFrame::Report(report)),
                Some((key, _)) => {
                    key.seal(self.address, wire::encode(&AcousticFrame::Report(report)))
                }
            },
        };
        debug_assert!(transmit.frame.len() <= acoustic::MAX_REPORT_BYTES);
        self.reports += 1;
        Ok(Outcome {
            fix: RangeFix {
                arrival_ns: measured_ns,
                beacon_m,
                range_m,
                outcome,
            },
            estimate,
            report,
            transmit,
        })
    }

    /// The current estimate as published, numbered with the next estimate sequence number.
    fn next_estimate(&mut self) -> Estimate {
        let p = self.ekf.position_m();
        let c = self.ekf.covariance_m2();
        let estimate = Estimate {
            header: Header {
                t_ns: self.t_ns,
                seq: self.estimates,
            },
            position_m: [p.x, p.y],
            covariance_m2: [c[(0, 0)], c[(0, 1)], c[(1, 1)]],
            ranges_accepted: self.ekf.ranges_accepted(),
            ranges_rejected: self.ekf.ranges_rejected(),
        };
        self.estimates += 1;
        estimate
    }

    /// The current estimate quantised into an error report, numbered with the next report number.
    fn report(&self) -> ErrorReport {
        let p = self.ekf.position_m();
        let (minor_m, major_m, minor_dir_rad) = self.ekf.ellipse();
        ErrorReport {
            auv: self.address,
            // The frame's sequence number wraps at 2¹⁶.
            seq: self.reports as u16,
            time_us: us_from_ns(self.t_ns),
            position_cm: [acoustic::cm_from_m(p.x), acoustic::cm_from_m(p.y)],
            minor_sigma_cm: acoustic::sigma_cm_from_m(minor_m),
            major_sigma_cm: acoustic::sigma_cm_from_m(major_m),
            minor_axis_angle: acoustic::angle_from_rad(minor_dir_rad),
        }
    }

    /// The filter, for inspection (tests, logs).
    pub fn ekf(&self) -> &RangeEkf {
        &self.ekf
    }

    /// This AUV's modem address (its index in the mission + 1).
    pub fn address(&self) -> u8 {
        self.address
    }

    /// The estimate's time (ns since the mission start).
    pub fn t_ns(&self) -> u64 {
        self.t_ns
    }

    /// A hash of the whole state (FNV-1a over the bits of every field), for the clock's reproducibility
    /// check: equal runs give equal digests at every step.
    pub fn digest(&self) -> u64 {
        let p = self.ekf.position_m();
        let c = self.ekf.covariance_m2();
        [
            p.x.to_bits(),
            p.y.to_bits(),
            c[(0, 0)].to_bits(),
            c[(0, 1)].to_bits(),
            c[(1, 1)].to_bits(),
            self.ekf.t_s().to_bits(),
            u64::from(self.ekf.ranges_accepted()),
            u64::from(self.ekf.ranges_rejected()),
            self.t_ns,
            self.dr_end_ns,
            self.velocity_mps.x.to_bits(),
            self.velocity_mps.y.to_bits(),
            self.estimates,
            self.reports,
            self.requests,
            self.pending
                .map_or(u64::MAX, |(p, at)| u64::from(p.seq) ^ at.rotate_left(16)),
        ]
        .iter()
        .fold(Digest::new(), |mut d, &word| {
            d.u64(word);
            d
        })
        .value()
    }
}

/// One AUV's localizer as a node of the driver: member `localizer-<auv>`, reading the AUV's dead
/// reckoning and its modem's receptions, publishing its estimates and its error reports (as
/// [`Transmit`]s from its modem address). Purely reactive: it never asks for an event of its own.
#[derive(Clone, Debug)]
pub struct LocalizerNode {
    localizer: Localizer,
    name: String,
    dr_key: String,
    rx_key: String,
    estimate_key: String,
    tx_key: String,
}

impl LocalizerNode {
    /// The node of AUV `auv` in `mission`; an unknown AUV is an error naming the ones there are.
    pub fn new(mission: &Mission, auv: &str) -> Result<Self, LocalizerError> {
        Ok(Self::from_localizer(
            Localizer::new(mission, auv)?,
            &mission.name,
            auv,
        ))
    }

    /// The node around an existing `localizer` (a restarted process resuming its estimate).
    pub fn from_localizer(localizer: Localizer, mission: &str, auv: &str) -> Self {
        Self {
            localizer,
            name: members::localizer(auv),
            dr_key: keys::dead_reckoning(mission, auv),
            rx_key: keys::acoustic_rx(mission, auv),
            estimate_key: keys::estimate(mission, auv),
            tx_key: keys::acoustic_tx(mission, auv),
        }
    }

    /// The estimator.
    pub fn localizer(&self) -> &Localizer {
        &self.localizer
    }
}

impl Node for LocalizerNode {
    type Input = Input;

    fn name(&self) -> &str {
        &self.name
    }

    fn subscriptions(&self) -> Vec<String> {
        vec![self.dr_key.clone(), self.rx_key.clone()]
    }

    fn outputs(&self) -> Vec<String> {
        vec![self.estimate_key.clone(), self.tx_key.clone()]
    }

    fn decode(&self, key: &str, payload: &[u8]) -> Result<Input, Refusal> {
        if key == self.dr_key {
            decode_checked(payload).map(Input::DeadReckoning)
        } else if key == self.rx_key {
            decode_checked(payload).map(Input::Reception)
        } else {
            Err(Refusal::Unexpected(format!(
                "`{key}` is not read by {}",
                self.name
            )))
        }
    }

    fn step(
        &mut self,
        _now_ns: u64,
        mut inputs: Vec<Input>,
        out: &mut Outbox,
    ) -> Result<(), NodeError> {
        sort_inbox(&mut inputs);
        for input in &inputs {
            match input {
                Input::DeadReckoning(dr) => match self.localizer.on_dead_reckoning(dr) {
                    Ok(estimate) => out.publish(self.estimate_key.clone(), &estimate),
                    Err(e) => out.reject(self.dr_key.clone(), e),
                },
                Input::Reception(rx) => match self.localizer.on_reception(rx) {
                    Ok(Some(Heard::Fused(outcome))) => {
                        out.publish(self.estimate_key.clone(), &outcome.estimate);
                        out.publish(self.tx_key.clone(), &outcome.transmit);
                    }
                    Ok(Some(Heard::Interrogate(transmit))) => {
                        out.publish(self.tx_key.clone(), &transmit);
                    }
                    Ok(None) => {}
                    Err(LocalizerError::FrameRejected(e)) => {
                        out.reject_frame(self.rx_key.clone(), &e)
                    }
                    Err(e) => out.reject(self.rx_key.clone(), e),
                },
            }
        }
        Ok(())
    }

    fn next_event_ns(&self) -> Option<u64> {
        None
    }

    fn digest(&self) -> u64 {
        self.localizer.digest()
    }
}
