//! world-sim: the truth of a simulated mission, and its clock.
//!
//! [`World`] is the sans-IO model: the survey AUVs follow their planned paths exactly, the beacon turns by
//! the commands it receives (within its turn-rate limit) and runs at its speed, and every AUV's
//! dead-reckoning sensors measure its mean velocity over each period with white noise of variance α/τ
//! per axis, so that a dead-reckoned position's error variance grows by α per second, as the planner's
//! model assumes. [`run`] adapts it to the bus: it is the clock's [`bus::clock::Master`] and also one of
//! its members, publishing truth, the beacon's navigation fix and the AUVs' dead reckoning at every
//! t_k = kτ, k = 0..=T.

use std::time::Duration;

use navcore::beacon::{BeaconState, Turn};
use navcore::mission::Mission;
use navcore::rng::RandomStream;
use navcore::survey::SurveyPath;
use navcore::Vec2;

use bus::clock::{Master, Member, RunSummary, Step};
use bus::process::{members, ProcessError, Shutdown};
use bus::Session;
use wire::vehicle::{BeaconCommand, DeadReckoning, NavFix, Truth};
use wire::{decode, encode, keys, ns_from_s, Header};

/// What world-sim publishes at one of its own events.
#[derive(Clone, Debug, PartialEq)]
pub struct Outputs {
    /// Truth of every vehicle: (node, truth), the beacon first.
    pub truths: Vec<(String, Truth)>,
    /// The beacon's navigation fix.
    pub nav: NavFix,
    /// Each AUV's dead reckoning for the period just ended (none at k = 0): (AUV id, message).
    pub dead_reckoning: Vec<(String, DeadReckoning)>,
}

/// A command world-sim cannot apply.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WorldError {
    /// A command for a step other than the current one.
    #[error("beacon command for step {got}, but the beacon is at step {expected}")]
    WrongStep {
        /// The step the beacon is at.
        expected: u64,
        /// The command's step.
        got: u64,
    },
    /// A command that is not a finite number.
    #[error("beacon command with a non-finite turn ({0})")]
    NonFinite(f64),
}

/// The simulated world, sans I/O.
#[derive(Clone, Debug)]
pub struct World {
    tau_s: f64,
    steps: u64,
    alpha_m2_per_s: f64,
    beacon_speed_mps: f64,
    max_turn_rad: f64,
    auvs: Vec<(String, SurveyPath)>,
    beacon: BeaconState,
    /// The step the beacon is at: its state is at t_step.
    step: u64,
    /// The turn commanded for the period after t_step (0 until a command arrives).
    turn_rad: f64,
    /// How many commands were clamped to the turn-rate limit.
    clamped: u64,
    dead_reckoning: RandomStream,
}

impl World {
    /// The world of `mission` at t = 0.
    pub fn new(mission: &Mission) -> Self {
        Self {
            tau_s: mission.model.tau_s,
            steps: mission.model.steps as u64,
            alpha_m2_per_s: mission.model.alpha_m2_per_s,
            beacon_speed_mps: mission.beacon.speed_mps,
            max_turn_rad: mission.beacon.max_turn_rate_rad_per_s * mission.model.tau_s,
            auvs: mission
                .auvs
                .iter()
                .map(|a| (a.id.clone(), a.path.clone()))
                .collect(),
            beacon: mission.beacon_start(),
            step: 0,
            turn_rad: 0.0,
            clamped: 0,
            dead_reckoning: RandomStream::new(mission.seed, "dead-reckoning"),
        }
    }

    /// The time of step `k` (ns).
    pub fn time_ns(&self, k: u64) -> u64 {
        ns_from_s(k as f64 * self.tau_s)
    }

    /// The last step, T.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The beacon's true state.
    pub fn beacon(&self) -> &BeaconState {
        &self.beacon
    }

    /// Commands clamped to the turn-rate limit so far.
    pub fn clamped_commands(&self) -> u64 {
        self.clamped
    }

    /// Applies the planner's command for the period after the current step.
    pub fn on_command(&mut self, command: &BeaconCommand) -> Result<(), WorldError> {
        if command.step != self.step {
            return Err(WorldError::WrongStep {
                expected: self.step,
                got: command.step,
            });
        }
        if !command.turn_rad.is_finite() {
            return Err(WorldError::NonFinite(command.turn_rad));
        }
        let turn = command
            .turn_rad
            .clamp(-self.max_turn_rad, self.max_turn_rad);
        if turn != command.turn_rad {
            self.clamped += 1;
        }
        self.turn_rad = turn;
        Ok(())
    }

    /// The beacon's truth now, with the velocity it will hold over the next period.
    pub fn beacon_truth(&self, seq: u64) -> Truth {
        let velocity = crate::heading_after(&self.beacon, self.turn_rad) * self.beacon_speed_mps;
        Truth {
            header: Header {
                t_ns: self.time_ns(self.step),
                seq,
            },
            position_m: [self.beacon.position_m.x, self.beacon.position_m.y],
            velocity_mps: [velocity.x, velocity.y],
        }
    }

    /// Advances to step `k` (the next one, or 0 at the start) and returns what the sensors report there.
    pub fn advance_to(&mut self, k: u64) -> Outputs {
        assert!(
            k == self.step + 1 || (k == 0 && self.step == 0),
            "steps advance one at a time"
        );
        if k > self.step {
            let (s, c) = self.turn_rad.sin_cos();
            let turn = Turn {
                angle_rad: self.turn_rad,
                rotation: Vec2::new(c, s),
            };
            self.beacon = self
                .beacon
                .after(&turn, self.tau_s * self.beacon_speed_mps)
                .renormalised();
            self.step = k;
            self.turn_rad = 0.0;
        }
        let t_s = k as f64 * self.tau_s;
        let header = Header {
            t_ns: self.time_ns(k),
            seq: k,
        };
        let mut truths = vec![("beacon".to_owned(), self.beacon_truth(2 * k))];
        let mut dead_reckoning = Vec::new();
        let noise_sigma = (self.alpha_m2_per_s / self.tau_s).sqrt();
        for (j, (id, path)) in self.auvs.iter().enumerate() {
            let position = path.position_at(t_s);
            // The path is piecewise linear: its velocity now is the slope just ahead.
            let velocity = (path.position_at(t_s + 1e-3) - position) / 1e-3;
            truths.push((
                id.clone(),
                Truth {
                    header,
                    position_m: [position.x, position.y],
                    velocity_mps: [velocity.x, velocity.y],
                },
            ));
            if k > 0 {
                let mean = (position - path.position_at(t_s - self.tau_s)) / self.tau_s;
                let stream = self.dead_reckoning.child(j as u64);
                let measured =
                    mean + Vec2::new(stream.normal(2 * k), stream.normal(2 * k + 1)) * noise_sigma;
                dead_reckoning.push((
                    id.clone(),
                    DeadReckoning {
                        header,
                        interval_s: self.tau_s,
                        velocity_mps: [measured.x, measured.y],
                    },
                ));
            }
        }
        let nav = NavFix {
            header,
            position_m: [self.beacon.position_m.x, self.beacon.position_m.y],
            heading_rad: self.beacon.heading_rad,
        };
        Outputs {
            truths,
            nav,
            dead_reckoning,
        }
    }

    /// A digest of the world's state.
    pub fn digest(&self) -> u64 {
        bus::clock::Digest::new()
            .f64(self.beacon.position_m.x)
            .f64(self.beacon.position_m.y)
            .f64(self.beacon.heading_rad)
            .f64(self.turn_rad)
            .value()
    }
}

fn heading_after(beacon: &BeaconState, turn_rad: f64) -> Vec2 {
    navcore::geometry::unit(beacon.heading_rad + turn_rad)
}

/// world-sim's configuration.
#[derive(Clone, Debug)]
pub struct Config {
    /// The mission.
    pub mission: Mission,
    /// How long a step may take before the run is declared stalled.
    pub step_timeout: Duration,
    /// How long to wait for every member to join.
    pub join_timeout: Duration,
    /// Members beyond the mission's own processes (e.g. the launcher's evaluator).
    pub extra_members: Vec<String>,
}

/// The members of a mission's clock: world-sim, the planner, the channel, one localizer per AUV, and
/// `extra`.
pub fn clock_members(mission: &Mission, extra: &[String]) -> Vec<String> {
    let mut all = vec![
        members::WORLD_SIM.to_owned(),
        members::BEACON_PLANNER.to_owned(),
        members::CHANNEL.to_owned(),
    ];
    all.extend(mission.auvs.iter().map(|a| members::localizer(&a.id)));
    all.extend(extra.iter().cloned());
    all
}

/// Runs the world and the clock until the mission ends, a member fails, or shutdown.
pub async fn run(
    config: Config,
    session: Session,
    mut shutdown: Shutdown,
) -> Result<RunSummary, ProcessError> {
    let mission = &config.mission;
    let name = &mission.name;
    let mut master = Master::new(
        &session,
        name,
        clock_members(mission, &config.extra_members),
        config.step_timeout,
    )
    .await?;
    let mut member = Member::new(
        session.clone(),
        name,
        members::WORLD_SIM,
        config.step_timeout,
    )
    .await?;
    member.subscribe(&keys::beacon_command(name)).await?;
    member.declare_output(&keys::truth(name, "beacon")).await?;
    member.declare_output(&keys::beacon_nav(name)).await?;
    for auv in &mission.auvs {
        member.declare_output(&keys::truth(name, &auv.id)).await?;
        member
            .declare_output(&keys::dead_reckoning(name, &auv.id))
            .await?;
    }
    let world = World::new(mission);
    let end_ns = world.time_ns(world.steps() + 1);
    let join_timeout = config.join_timeout;
    let clock = async move {
        master.wait_joined(join_timeout).await?;
        match master.run(0, end_ns, |_, _| {}).await {
            Ok(summary) => {
                master
                    .stop(true, "mission complete", summary.steps, summary.digest)
                    .await?;
                Ok(summary)
            }
            Err(err) => {
                // Tell the others why; the error itself is what this process reports.
                let _ = master.stop(false, &err.to_string(), 0, 0).await;
                Err(ProcessError::Bus(err))
            }
        }
    };
    let world_member = async move {
        member.join(join_timeout).await?;
        simulate(member, world).await
    };
    tokio::select! {
        (clock, world) = async { tokio::join!(clock, world_member) } => {
            world?;
            clock
        }
        _ = shutdown.requested() => Err(ProcessError::Failed("interrupted".into())),
    }
}

async fn simulate(mut member: Member, mut world: World) -> Result<(), ProcessError> {
    let mission = member.mission().to_owned();
    let mut next_step = 0u64;
    loop {
        let (grant, inbox) = match member.next_step().await? {
            Step::Stop(_) => return Ok(()),
            Step::Run { grant, inbox } => (grant, inbox),
        };
        for delivery in &inbox {
            let command: BeaconCommand =
                decode(&delivery.payload).map_err(|source| ProcessError::Decode {
                    key: delivery.key.clone(),
                    source,
                })?;
            world
                .on_command(&command)
                .map_err(|e| ProcessError::Failed(e.to_string()))?;
            // The beacon's velocity for the period ahead changed: say so, for the channel's extrapolation.
            let truth = world.beacon_truth(2 * world.step + 1);
            member
                .publish(&keys::truth(&mission, "beacon"), encode(&truth))
                .await?;
        }
        if next_step <= world.steps() && grant.t_ns >= world.time_ns(next_step) {
            let outputs = world.advance_to(next_step);
            for (node, truth) in &outputs.truths {
                member
                    .publish(&keys::truth(&mission, node), encode(truth))
                    .await?;
            }
            member
                .publish(&keys::beacon_nav(&mission), encode(&outputs.nav))
                .await?;
            for (auv, dr) in &outputs.dead_reckoning {
                member
                    .publish(&keys::dead_reckoning(&mission, auv), encode(dr))
                    .await?;
            }
            next_step += 1;
        }
        let next_event = (next_step <= world.steps()).then(|| world.time_ns(next_step));
        member.done(next_event, world.digest()).await?;
    }
}

/// world-sim's command line (also `navstack world-sim`).
#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub process: bus::process::ProcessArgs,
    /// A clock member beyond the mission's processes, e.g. the launcher's `evaluator` (repeatable).
    #[arg(long = "member", value_name = "NAME")]
    pub members: Vec<String>,
    /// How long to wait for every member to join (s).
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    pub join_timeout_s: f64,
}

/// The process: parse nothing more, run until the mission ends, report.
pub fn main(args: Args) -> std::process::ExitCode {
    let join_timeout = Duration::from_secs_f64(args.join_timeout_s.max(0.1));
    bus::process::main("world-sim", args.process, |ctx| async move {
        let config = Config {
            mission: ctx.mission,
            step_timeout: ctx.step_timeout,
            join_timeout,
            extra_members: args.members,
        };
        run(config, ctx.session, ctx.shutdown).await.map(|_| ())
    })
}
