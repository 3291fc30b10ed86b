//! world-sim: the truth of a simulated mission, and its clock.
//!
//! [`World`] is the sans-IO model: the survey AUVs follow their planned paths exactly, the beacon turns by
//! the commands it receives (within its turn-rate limit) and runs at its speed, and every AUV's
//! dead-reckoning sensors measure its mean velocity over each period with white noise of variance α/τ
//! per axis, so that a dead-reckoned position's error variance grows by α per second, as the planner's
//! model assumes. [`WorldNode`] is the node the driver in `bus` runs: it publishes truth, the beacon's
//! navigation fix and the AUVs' dead reckoning at every t_k = kτ, k = 0..=T, on either clock. In a
//! lockstep run the world-sim process is also the clock's master.

use navcore::beacon::{BeaconState, Turn};
use navcore::mission::Mission;
use navcore::rng::RandomStream;
use navcore::survey::SurveyPath;
use navcore::Vec2;

use wire::node::{decode_checked, Digest, Node, NodeError, Outbox, Refusal};
use wire::table::{members, BEACON};
use wire::vehicle::{BeaconCommand, DeadReckoning, NavFix, Truth};
use wire::{keys, ns_from_s, Header};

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
        Digest::new()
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

/// The world as a node of the driver: member `world-sim`, reading the planner's commands, publishing
/// every vehicle's truth, the beacon's fix and the AUVs' dead reckoning at each step's time, and asking
/// to be woken at the next step.
pub struct WorldNode {
    world: World,
    mission: String,
    command_key: String,
    /// The next step to advance to.
    next_step: u64,
}

impl WorldNode {
    /// The world of `mission` at t = 0.
    pub fn new(mission: &Mission) -> Self {
        Self {
            world: World::new(mission),
            mission: mission.name.clone(),
            command_key: keys::beacon_command(&mission.name),
            next_step: 0,
        }
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }
}

impl Node for WorldNode {
    type Input = BeaconCommand;

    fn name(&self) -> &str {
        members::WORLD_SIM
    }

    fn subscriptions(&self) -> Vec<String> {
        vec![self.command_key.clone()]
    }

    fn outputs(&self) -> Vec<String> {
        let m = &self.mission;
        let mut keys = vec![keys::truth(m, BEACON), keys::beacon_nav(m)];
        for (auv, _) in &self.world.auvs {
            keys.push(keys::truth(m, auv));
            keys.push(keys::dead_reckoning(m, auv));
        }
        keys
    }

    fn decode(&self, key: &str, payload: &[u8]) -> Result<BeaconCommand, Refusal> {
        if key == self.command_key {
            decode_checked(payload)
        } else {
            Err(Refusal::Unexpected(format!(
                "`{key}` is not read by world-sim"
            )))
        }
    }

    /// Commands first (each also republishes the beacon's truth: its velocity for the period ahead
    /// changed, which the channel extrapolates with), then the next step if its time has come.
    fn step(
        &mut self,
        now_ns: u64,
        commands: Vec<BeaconCommand>,
        out: &mut Outbox,
    ) -> Result<(), NodeError> {
        let m = self.mission.clone();
        for command in &commands {
            match self.world.on_command(command) {
                Ok(()) => {
                    let truth = self.world.beacon_truth(2 * self.world.step + 1);
                    out.publish(keys::truth(&m, BEACON), &truth);
                }
                Err(e) => out.reject(self.command_key.clone(), e),
            }
        }
        if self.next_step <= self.world.steps() && now_ns >= self.world.time_ns(self.next_step) {
            let outputs = self.world.advance_to(self.next_step);
            for (node, truth) in &outputs.truths {
                out.publish(keys::truth(&m, node), truth);
            }
            out.publish(keys::beacon_nav(&m), &outputs.nav);
            for (auv, dr) in &outputs.dead_reckoning {
                out.publish(keys::dead_reckoning(&m, auv), dr);
            }
            self.next_step += 1;
        }
        Ok(())
    }

    fn next_event_ns(&self) -> Option<u64> {
        (self.next_step <= self.world.steps()).then(|| self.world.time_ns(self.next_step))
    }

    fn digest(&self) -> u64 {
        self.world.digest()
    }
}
