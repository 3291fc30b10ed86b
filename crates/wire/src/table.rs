//! The node table: every node of a mission (the beacon and its AUVs), their modem addresses, the member
//! names of the processes, and who may publish on which key. The emulator, the localizer, the planner,
//! the evaluator and the driver's origin check all read it here, and nowhere else.

use crate::keys::Key;

/// The beacon's node name, as in its key expressions.
pub const BEACON: &str = "beacon";

/// The beacon's modem address; the mission's j-th AUV (0-based) has address j + 1.
pub const BEACON_ADDRESS: u8 = 0;

/// Member names of a mission's processes: liveliness tokens, clock members, origins.
pub mod members {
    /// The truth and clock process.
    pub const WORLD_SIM: &str = "world-sim";
    /// The beacon's planner.
    pub const BEACON_PLANNER: &str = "beacon-planner";
    /// The acoustic channel emulator.
    pub const CHANNEL: &str = "acoustic-channel-emulator";
    /// The evaluator (scores the run, writes the report): `navstack run`'s or `navstack evaluate`'s.
    pub const EVALUATOR: &str = "evaluator";
    /// The prefix of a localizer's member name.
    pub const LOCALIZER_PREFIX: &str = "localizer-";
    /// The prefix of a node's modem gateway (the field's stand-in for the emulator).
    pub const GATEWAY_PREFIX: &str = "acoustic-modem-gateway-";

    /// The processes of a simulated run (`navstack run`, not a rehearsal), in the order it starts
    /// them: world-sim, the beacon's planner, the channel emulator, then the localizer of each of
    /// `auvs` in turn.
    pub fn of_simulation<'a>(auvs: impl IntoIterator<Item = &'a str>) -> Vec<String> {
        [WORLD_SIM, BEACON_PLANNER, CHANNEL]
            .into_iter()
            .map(str::to_owned)
            .chain(auvs.into_iter().map(localizer))
            .collect()
    }

    /// The localizer of the AUV `auv`.
    pub fn localizer(auv: &str) -> String {
        format!("{LOCALIZER_PREFIX}{auv}")
    }

    /// The modem gateway of `node`.
    pub fn gateway(node: &str) -> String {
        format!("{GATEWAY_PREFIX}{node}")
    }

    /// The field's adapter of `node`'s own navigation (the beacon's GPS and autopilot, an AUV's DVL
    /// and compass), which world-sim stands for in simulation.
    pub fn vehicle(node: &str) -> String {
        format!("vehicle-{node}")
    }
}

/// The modem address of the mission's AUV number `index` (0-based): `index + 1`, if it fits a byte.
pub fn auv_address(index: usize) -> Option<u8> {
    index.checked_add(1).and_then(|a| u8::try_from(a).ok())
}

/// The AUV (0-based, of `auvs` in the mission) with modem address `address`; None for the beacon's
/// address and for addresses beyond the mission's AUVs.
pub fn auv_index(address: u8, auvs: usize) -> Option<usize> {
    usize::from(address).checked_sub(1).filter(|&j| j < auvs)
}

/// Why a mission's nodes cannot be tabled.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TableError {
    /// More AUVs than one-byte modem addresses.
    #[error("the acoustic channel addresses at most 255 AUVs (one-byte modem addresses), the mission has {0}")]
    TooMany(usize),
    /// An AUV named like the beacon.
    #[error("AUV id `{0}` is the beacon's node name: rename the AUV")]
    BeaconName(String),
    /// An id used twice.
    #[error("AUV id `{0}` is used twice")]
    Duplicate(String),
    /// An id that cannot be one chunk of a key expression.
    #[error(
        "AUV id `{0}` cannot be used in key expressions (no '/', '*', '$', '#', '?' or spaces)"
    )]
    BadId(String),
}

/// The nodes of one mission: the beacon at address 0, then the AUVs in mission order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeTable {
    nodes: Vec<String>,
}

impl NodeTable {
    /// The table of a mission whose AUVs are `auvs`, in mission order.
    pub fn new<S: AsRef<str>>(auvs: impl IntoIterator<Item = S>) -> Result<Self, TableError> {
        let mut nodes = vec![BEACON.to_owned()];
        for auv in auvs {
            let auv = auv.as_ref();
            if auv == BEACON {
                return Err(TableError::BeaconName(auv.to_owned()));
            }
            if auv.is_empty() || auv.contains(['/', '*', '$', '#', '?', ' ']) {
                return Err(TableError::BadId(auv.to_owned()));
            }
            if nodes.iter().any(|n| n == auv) {
                return Err(TableError::Duplicate(auv.to_owned()));
            }
            nodes.push(auv.to_owned());
        }
        if nodes.len() > usize::from(u8::MAX) + 1 {
            return Err(TableError::TooMany(nodes.len() - 1));
        }
        Ok(Self { nodes })
    }

    /// Every node, by modem address: the beacon, then the AUVs.
    pub fn nodes(&self) -> &[String] {
        &self.nodes
    }

    /// The AUVs, in mission order.
    pub fn auvs(&self) -> &[String] {
        &self.nodes[1..]
    }

    /// A node's modem address.
    pub fn address(&self, node: &str) -> Option<u8> {
        let index = self.nodes.iter().position(|n| n == node)?;
        u8::try_from(index).ok()
    }

    /// The node at a modem address.
    pub fn node(&self, address: u8) -> Option<&str> {
        self.nodes.get(usize::from(address)).map(String::as_str)
    }

    /// The AUV with a modem address (None for the beacon and unknown addresses).
    pub fn auv_index(&self, address: u8) -> Option<usize> {
        auv_index(address, self.auvs().len())
    }

    /// The members of a lockstep run of this mission: world-sim, the planner, the channel, one
    /// localizer per AUV.
    pub fn members(&self) -> Vec<String> {
        let mut all = vec![
            members::WORLD_SIM.to_owned(),
            members::BEACON_PLANNER.to_owned(),
            members::CHANNEL.to_owned(),
        ];
        all.extend(self.auvs().iter().map(|a| members::localizer(a)));
        all
    }
}

/// Whether `sender` may publish on `key`: the node table's rule of who owns which stream. world-sim
/// stands for the vehicles' own navigation in simulation (in the field, `vehicle-<node>` is the adapter
/// that publishes a vehicle's sensors); the emulator or the node's own gateway carries acoustic
/// receptions.
pub fn publisher_allowed(key: &Key<'_>, sender: &str) -> bool {
    let vehicle = |node: &str| sender == members::WORLD_SIM || sender == members::vehicle(node);
    match *key {
        Key::AcousticTx(node) if node == BEACON => sender == members::BEACON_PLANNER,
        Key::AcousticTx(node) => sender == members::localizer(node),
        Key::AcousticRx(node) => sender == members::CHANNEL || sender == members::gateway(node),
        Key::ModemLink(node) => sender == members::gateway(node),
        Key::DeadReckoning(auv) => vehicle(auv),
        Key::BeaconNav => vehicle(BEACON),
        Key::BeaconCommand | Key::PlannerState | Key::PlannedPath => {
            sender == members::BEACON_PLANNER
        }
        Key::Truth(_) | Key::SimGrant(_) | Key::SimStop => sender == members::WORLD_SIM,
        Key::Estimate(auv) => sender == members::localizer(auv),
        Key::SimReady(member) | Key::Status(member) => sender == member,
        Key::Node(_) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys;

    /// `navstack run` starts its processes, and gives a secure run's users their grants, in this
    /// order.
    #[test]
    fn a_simulation_is_world_sim_the_planner_the_channel_and_a_localizer_per_auv() {
        assert_eq!(
            members::of_simulation(["auv2", "auv1"]),
            [
                "world-sim",
                "beacon-planner",
                "acoustic-channel-emulator",
                "localizer-auv2",
                "localizer-auv1",
            ]
        );
    }

    #[test]
    fn addresses_follow_mission_order_and_bad_ids_are_named() {
        let t = NodeTable::new(["auv1", "auv2"]).unwrap();
        assert_eq!(t.address("beacon"), Some(0));
        assert_eq!(t.address("auv2"), Some(2));
        assert_eq!(t.node(1), Some("auv1"));
        assert_eq!(t.auv_index(0), None);
        assert_eq!(t.auv_index(2), Some(1));
        assert_eq!(t.auv_index(3), None);
        assert_eq!(
            NodeTable::new(["beacon"]),
            Err(TableError::BeaconName("beacon".into()))
        );
        assert_eq!(
            NodeTable::new(["a", "a"]),
            Err(TableError::Duplicate("a".into()))
        );
        assert_eq!(
            NodeTable::new(["a/b"]),
            Err(TableError::BadId("a/b".into()))
        );
        let many: Vec<String> = (0..256).map(|j| format!("a{j}")).collect();
        assert_eq!(NodeTable::new(&many), Err(TableError::TooMany(256)));
    }

    #[test]
    fn every_key_has_its_publishers_and_no_other() {
        let m = "m";
        let cases = [
            (
                keys::acoustic_tx(m, "beacon"),
                "beacon-planner",
                "localizer-beacon",
            ),
            (
                keys::acoustic_tx(m, "auv1"),
                "localizer-auv1",
                "localizer-auv2",
            ),
            (
                keys::acoustic_rx(m, "auv1"),
                "acoustic-channel-emulator",
                "world-sim",
            ),
            (
                keys::acoustic_rx(m, "auv1"),
                "acoustic-modem-gateway-auv1",
                "acoustic-modem-gateway-auv2",
            ),
            (
                keys::modem_link(m, "beacon"),
                "acoustic-modem-gateway-beacon",
                "acoustic-modem-gateway-auv1",
            ),
            (
                keys::dead_reckoning(m, "auv1"),
                "world-sim",
                "localizer-auv1",
            ),
            (
                keys::dead_reckoning(m, "auv1"),
                "vehicle-auv1",
                "vehicle-auv2",
            ),
            (keys::beacon_nav(m), "world-sim", "beacon-planner"),
            (keys::beacon_command(m), "beacon-planner", "world-sim"),
            (
                keys::truth(m, "auv1"),
                "world-sim",
                "acoustic-channel-emulator",
            ),
            (keys::estimate(m, "auv1"), "localizer-auv1", "evaluator"),
            (keys::planner_state(m), "beacon-planner", "evaluator"),
            (keys::planned_path(m), "beacon-planner", "world-sim"),
            (keys::sim_grant(m, "evaluator"), "world-sim", "evaluator"),
            (keys::sim_ready(m, "evaluator"), "evaluator", "world-sim"),
            (keys::sim_stop(m), "world-sim", "beacon-planner"),
            (keys::status(m, "world-sim"), "world-sim", "evaluator"),
        ];
        for (key, owner, other) in cases {
            let parsed = keys::parse(m, &key).unwrap_or_else(|| panic!("{key} parses"));
            assert!(publisher_allowed(&parsed, owner), "{owner} on {key}");
            assert!(!publisher_allowed(&parsed, other), "{other} on {key}");
        }
        assert_eq!(keys::parse(m, "navstack/other/truth/auv1"), None);
        assert_eq!(keys::parse(m, &keys::truth(m, "*")), None);
        assert_eq!(keys::parse(m, "navstack/m/truth"), None);
        assert_eq!(keys::parse(m, "navstack/m/truth/a/b"), None);
    }
}
