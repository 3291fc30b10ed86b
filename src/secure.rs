//! The users of a secure run's bus (DESIGN 5.8): one per process, each allowed what its node reads and
//! publishes (asked of the node itself, as its process would build it), and the subscribe-only
//! [`bus::secure::OBSERVER`].

use acoustic_channel_emulator::ChannelNode;
use beacon_planner::PlannerNode;
use bus::secure::{Grants, User};
use navcore::mission::Mission;
use survey_auv_localizer::LocalizerNode;
use wire::node::Node;
use wire::table::members;
use world_sim::WorldNode;

fn grants_of(mission: &Mission, node: &impl Node, master: bool) -> Grants {
    Grants::member(
        &mission.name,
        node.name(),
        node.subscriptions(),
        node.outputs(),
        master,
    )
}

/// The users of `navstack run`'s bus: world-sim (the clock's master in lockstep), the planner, the
/// channel emulator, one localizer per AUV, and the observer, each with a fresh password.
pub fn run_users(mission: &Mission, lockstep: bool) -> anyhow::Result<Vec<User>> {
    let mut grants = vec![
        grants_of(mission, &WorldNode::new(mission), lockstep),
        grants_of(mission, &PlannerNode::new(mission), false),
        grants_of(mission, &ChannelNode::new(mission)?, false),
    ];
    for auv in &mission.auvs {
        grants.push(grants_of(
            mission,
            &LocalizerNode::new(mission, &auv.id)?,
            false,
        ));
    }
    let names = [
        members::WORLD_SIM,
        members::BEACON_PLANNER,
        members::CHANNEL,
    ]
    .into_iter()
    .map(str::to_owned)
    .chain(mission.auvs.iter().map(|a| members::localizer(&a.id)));
    let mut users = names
        .zip(grants)
        .map(|(name, grants)| User::new(&name, grants))
        .collect::<Result<Vec<_>, _>>()?;
    users.push(User::new(
        bus::secure::OBSERVER,
        Grants::observer(&mission.name),
    )?);
    Ok(users)
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::keys;
    use wire::table::publisher_allowed;

    /// Every key a user may publish on (but the clock's and the status keys, which are the member's
    /// own by name) is one the node table lets it publish on: the list and the table agree.
    #[test]
    fn every_grant_to_publish_is_one_the_node_table_allows() {
        let mission = Mission::parse(include_str!("../config/default.toml"), "default").unwrap();
        let users = run_users(&mission, true).unwrap();
        assert_eq!(users.len(), 4 + mission.auvs.len());
        for user in &users {
            for key in &user.grants.publish {
                // A wildcard grant (world-sim's `sim/@grant/*`) stands for every key it covers.
                let concrete = key.replace("/*", "/x");
                let parsed = keys::parse(&mission.name, &concrete);
                let Some(parsed) = parsed else {
                    panic!("`{key}` of `{}` is not a mission key", user.name)
                };
                assert!(
                    publisher_allowed(&parsed, &user.name),
                    "`{}` may publish on `{key}` but the node table says no",
                    user.name
                );
            }
        }
        let localizer = &users[3];
        assert_eq!(localizer.name, "localizer-auv1");
        assert!(localizer
            .grants
            .subscribe
            .contains(&keys::acoustic_rx(&mission.name, "auv1")));
        assert!(!localizer
            .grants
            .subscribe
            .iter()
            .any(|k| k.contains("/truth/")));
        assert!(users.last().unwrap().grants.publish.is_empty());
    }
}
