//! A mission with every process's node in this one process, on the in-memory lockstep driver
//! (`bus::memory`): the same steps, the same digest and the same report as the multi-process run, without
//! processes, sessions or a router (DESIGN 5.9).

use acoustic_channel_emulator::ChannelNode;
use beacon_planner::PlannerNode;
use bus::memory::{self, AnyNode, RunSummary};
use navcore::mission::Mission;
use survey_auv_localizer::LocalizerNode;
use world_sim::WorldNode;

use crate::evaluator::{Evaluator, Observations};

/// Runs `mission` in memory, world-sim, the planner, the channel, one localizer per AUV and the
/// evaluator, as `navstack run` composes them; returns the clock's summary and what the evaluator saw
/// (its `stop` filled in as world-sim's master would).
pub fn run(mission: &Mission) -> anyhow::Result<(RunSummary, Observations)> {
    let mut world = WorldNode::new(mission);
    let mut planner = PlannerNode::new(mission);
    let mut channel = ChannelNode::new(mission)?;
    let mut localizers = mission
        .auvs
        .iter()
        .map(|a| LocalizerNode::new(mission, &a.id))
        .collect::<Result<Vec<_>, _>>()?;
    let mut evaluator = Evaluator::new(mission, |_| {})?;
    let mut nodes: Vec<&mut dyn AnyNode> =
        vec![&mut world, &mut planner, &mut channel, &mut evaluator];
    for localizer in &mut localizers {
        nodes.push(localizer);
    }
    let summary = memory::run(nodes, bus::process::mission_end_ns(mission))?;
    let stop = wire::sim::Stop {
        completed: true,
        reason: "mission complete".into(),
        steps: summary.steps,
        digest: summary.digest,
    };
    Ok((summary.clone(), evaluator.observations(Some(stop))))
}
