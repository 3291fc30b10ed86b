//! Every Zenoh key expression of navstack, built here and nowhere else. All live under
//! `navstack/<mission>/`, so that several missions can share a router; `<node>` is `beacon` or an AUV's
//! id from the mission file.

/// The root of a mission's keys.
pub fn root(mission: &str) -> String {
    format!("navstack/{mission}")
}

/// Everything of a mission (for recorders and viewers): `navstack/<mission>/**`.
///
/// Not the lockstep clock's grants and readies ([`sim_grant`], [`sim_ready`]): their `@grant` and
/// `@ready` chunks are Zenoh *verbatim* chunks, which no wildcard matches, so that a subscriber on
/// everything does not pull four messages a clock step through the router (80 % of a lockstep run's
/// messages; each one a subscriber takes costs the members a send on the run's critical path). Name
/// them to see them: `navstack/<mission>/sim/@grant/*`, `navstack/<mission>/sim/@ready/*`.
pub fn all(mission: &str) -> String {
    format!("navstack/{mission}/**")
}

/// Every key of a mission, the lockstep clock's included: [`all`], [`sim_grant_any`] and
/// [`sim_ready_any`], to subscribe to each.
pub fn everything(mission: &str) -> [String; 3] {
    [all(mission), sim_grant_any(mission), sim_ready_any(mission)]
}

/// `navstack/<mission>/acoustic/tx/<node>`: [`crate::channel::Transmit`].
/// Published by the node's process (beacon-planner: pings; survey-auv-localizer: error reports);
/// subscribed by the acoustic channel (emulator or modem gateway).
pub fn acoustic_tx(mission: &str, node: &str) -> String {
    format!("navstack/{mission}/acoustic/tx/{node}")
}

/// `navstack/<mission>/acoustic/tx/*`: every node's transmissions (the channel subscribes to this).
pub fn acoustic_tx_any(mission: &str) -> String {
    format!("navstack/{mission}/acoustic/tx/*")
}

/// `navstack/<mission>/acoustic/rx/<node>`: [`crate::channel::Reception`].
/// Published by the acoustic channel; subscribed by the receiving node's process.
pub fn acoustic_rx(mission: &str, node: &str) -> String {
    format!("navstack/{mission}/acoustic/rx/{node}")
}

/// `navstack/<mission>/modem/<node>/link`: [`crate::channel::ModemLink`].
/// Published by the node's acoustic-modem-gateway (when the link to its modem changes state, and every
/// few seconds); subscribed by anyone watching a vehicle (the launcher's report, a topside station).
pub fn modem_link(mission: &str, node: &str) -> String {
    format!("navstack/{mission}/modem/{node}/link")
}

/// `navstack/<mission>/vehicle/<auv>/dr`: [`crate::vehicle::DeadReckoning`].
/// Published by world-sim (the vehicle's DVL and compass in the field); subscribed by that AUV's
/// survey-auv-localizer.
pub fn dead_reckoning(mission: &str, auv: &str) -> String {
    format!("navstack/{mission}/vehicle/{auv}/dr")
}

/// `navstack/<mission>/vehicle/beacon/nav`: [`crate::vehicle::NavFix`].
/// Published by world-sim (the beacon's GPS in the field); subscribed by beacon-planner.
pub fn beacon_nav(mission: &str) -> String {
    format!("navstack/{mission}/vehicle/beacon/nav")
}

/// `navstack/<mission>/vehicle/beacon/command`: [`crate::vehicle::BeaconCommand`].
/// Published by beacon-planner; subscribed by world-sim (the beacon's autopilot in the field).
pub fn beacon_command(mission: &str) -> String {
    format!("navstack/{mission}/vehicle/beacon/command")
}

/// `navstack/<mission>/truth/<node>`: [`crate::vehicle::Truth`], simulation only.
/// Published by world-sim; subscribed by the acoustic-channel-emulator and the evaluator, nobody else.
pub fn truth(mission: &str, node: &str) -> String {
    format!("navstack/{mission}/truth/{node}")
}

/// `navstack/<mission>/auv/<auv>/estimate`: [`crate::nav::Estimate`].
/// Published by the AUV's survey-auv-localizer; subscribed by anyone (other teams, the evaluator).
pub fn estimate(mission: &str, auv: &str) -> String {
    format!("navstack/{mission}/auv/{auv}/estimate")
}

/// `navstack/<mission>/beacon/state`: [`crate::nav::PlannerState`].
/// Published by beacon-planner after each decision; subscribed by anyone (the evaluator).
pub fn planner_state(mission: &str) -> String {
    format!("navstack/{mission}/beacon/state")
}

/// `navstack/<mission>/beacon/plan`: [`crate::nav::PlannedPath`].
/// Published once by beacon-planner in offline mode, before it follows the plan; subscribed by anyone.
pub fn planned_path(mission: &str) -> String {
    format!("navstack/{mission}/beacon/plan")
}

/// `navstack/<mission>/sim/@grant/<member>`: [`crate::sim::Grant`]s for one member. Published by the
/// clock master (world-sim); subscribed by that member.
pub fn sim_grant(mission: &str, member: &str) -> String {
    format!("navstack/{mission}/sim/@grant/{member}")
}

/// `navstack/<mission>/sim/@grant/*`.
pub fn sim_grant_any(mission: &str) -> String {
    format!("navstack/{mission}/sim/@grant/*")
}

/// `navstack/<mission>/sim/@ready/<member>`: [`crate::sim::Ready`]. Published by each member; subscribed
/// by the master (on [`sim_ready_any`]).
pub fn sim_ready(mission: &str, member: &str) -> String {
    format!("navstack/{mission}/sim/@ready/{member}")
}

/// `navstack/<mission>/sim/@ready/*`.
pub fn sim_ready_any(mission: &str) -> String {
    format!("navstack/{mission}/sim/@ready/*")
}

/// `navstack/<mission>/sim/stop`: [`crate::sim::Stop`]. Published by the master; subscribed by every
/// member and the launcher.
pub fn sim_stop(mission: &str) -> String {
    format!("navstack/{mission}/sim/stop")
}

/// `navstack/<mission>/node/<name>`: a liveliness token held by each running process.
pub fn node(mission: &str, name: &str) -> String {
    format!("navstack/{mission}/node/{name}")
}

/// `navstack/<mission>/node/*`: every process's liveliness token.
pub fn node_any(mission: &str) -> String {
    format!("navstack/{mission}/node/*")
}

/// `navstack/<mission>/status/<member>`: [`crate::node::NodeStatus`]. Published by each process's driver
/// (every second of wall time and when it stops, outside the lockstep clock's counts); subscribed by the
/// launcher, `navstack evaluate` and anyone watching a run.
pub fn status(mission: &str, member: &str) -> String {
    format!("navstack/{mission}/status/{member}")
}

/// `navstack/<mission>/status/*`.
pub fn status_any(mission: &str) -> String {
    format!("navstack/{mission}/status/*")
}

/// A key of a mission, parsed: which stream it is and whose.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Key<'a> {
    /// [`acoustic_tx`] of a node.
    AcousticTx(&'a str),
    /// [`acoustic_rx`] of a node.
    AcousticRx(&'a str),
    /// [`modem_link`] of a node.
    ModemLink(&'a str),
    /// [`dead_reckoning`] of an AUV.
    DeadReckoning(&'a str),
    /// [`beacon_nav`].
    BeaconNav,
    /// [`beacon_command`].
    BeaconCommand,
    /// [`truth`] of a node.
    Truth(&'a str),
    /// [`estimate`] of an AUV.
    Estimate(&'a str),
    /// [`planner_state`].
    PlannerState,
    /// [`planned_path`].
    PlannedPath,
    /// [`sim_grant`] of a member.
    SimGrant(&'a str),
    /// [`sim_ready`] of a member.
    SimReady(&'a str),
    /// [`sim_stop`].
    SimStop,
    /// [`node`]: a member's liveliness token.
    Node(&'a str),
    /// [`status`] of a member.
    Status(&'a str),
}

/// Parses `key` as one of `mission`'s keys (None for anything else, wildcards included).
pub fn parse<'a>(mission: &str, key: &'a str) -> Option<Key<'a>> {
    let rest = key
        .strip_prefix("navstack/")?
        .strip_prefix(mission)?
        .strip_prefix('/')?;
    let chunks: Vec<&'a str> = rest.split('/').collect();
    if chunks
        .iter()
        .any(|c| c.is_empty() || c.contains('*') || c.contains('$'))
    {
        return None;
    }
    Some(match chunks.as_slice() {
        ["acoustic", "tx", node] => Key::AcousticTx(node),
        ["acoustic", "rx", node] => Key::AcousticRx(node),
        ["modem", node, "link"] => Key::ModemLink(node),
        ["vehicle", "beacon", "nav"] => Key::BeaconNav,
        ["vehicle", "beacon", "command"] => Key::BeaconCommand,
        ["vehicle", auv, "dr"] => Key::DeadReckoning(auv),
        ["truth", node] => Key::Truth(node),
        ["auv", auv, "estimate"] => Key::Estimate(auv),
        ["beacon", "state"] => Key::PlannerState,
        ["beacon", "plan"] => Key::PlannedPath,
        ["sim", "@grant", member] => Key::SimGrant(member),
        ["sim", "@ready", member] => Key::SimReady(member),
        ["sim", "stop"] => Key::SimStop,
        ["node", name] => Key::Node(name),
        ["status", member] => Key::Status(member),
        _ => return None,
    })
}

/// The last chunk of a key expression (the node or member name of the keys above).
pub fn last_chunk(key: &str) -> &str {
    key.rsplit('/').next().unwrap_or(key)
}
