//! The users of a secure run's bus (DESIGN 5.8): one per process, each allowed what its node reads and
//! publishes (asked of the node itself, as its process would build it), and the subscribe-only
//! [`bus::secure::OBSERVER`].

use acoustic_channel_emulator::ChannelNode;
use beacon_planner::PlannerNode;
use bus::secure::{Grants, User};
use navcore::mission::Mission;
use serde_json::json;
use survey_auv_localizer::LocalizerNode;
use wire::keys;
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
    // The grants above are in this order.
    let names = members::of_simulation(mission.auvs.iter().map(|a| a.id.as_str()));
    let mut users = names
        .into_iter()
        .zip(grants)
        .map(|(name, grants)| User::new(&name, grants))
        .collect::<Result<Vec<_>, _>>()?;
    users.push(User::new(
        bus::secure::OBSERVER,
        Grants::observer(&mission.name),
    )?);
    Ok(users)
}

/// The users of a rehearsal's water bus (DESIGN 1.1): world-sim, modem-sim (which reads the truth),
/// the observer, and for each `(node, onto, off)` of `relays` (`rehearse --netns`: each vehicle's bus
/// is a process of its own) `vehicle-bus-<node>`, which reads `onto` and publishes `off`.
pub fn water_users(
    mission: &Mission,
    relays: &[(String, Vec<String>, Vec<String>)],
) -> anyhow::Result<Vec<User>> {
    let m = &mission.name;
    let mut users = vec![
        User::new(
            members::WORLD_SIM,
            grants_of(mission, &WorldNode::new(mission), false),
        )?,
        User::new(
            MODEM_SIM,
            Grants::member(m, MODEM_SIM, [keys::truth(m, "*")], [], false),
        )?,
        User::new(bus::secure::OBSERVER, Grants::observer(m))?,
    ];
    for (node, onto, off) in relays {
        users.push(User::new(
            &vehicle_bus(node),
            Grants::relay(off.iter().cloned(), onto.iter().cloned()),
        )?);
    }
    Ok(users)
}

/// modem-sim's user name.
pub const MODEM_SIM: &str = "modem-sim";

/// The user name of `node`'s bus process on the water's bus (`rehearse --netns`).
pub fn vehicle_bus(node: &str) -> String {
    format!("vehicle-bus-{node}")
}

/// The users of `node`'s own bus ([`vehicle_roles`]), each with a fresh password.
pub fn vehicle_users(mission: &Mission, node: &str) -> anyhow::Result<Vec<User>> {
    vehicle_roles(mission, node)?
        .into_iter()
        .map(|(name, grants)| Ok(User::new(&name, grants)?))
        .collect()
}

/// The port of every vehicle's router in the field.
pub const FIELD_PORT: u16 = 7447;

/// The users of one vehicle's bus in the field (DESIGN 1.1), with their grants: the vehicle's
/// navstack process (beacon-planner or the AUV's localizer), its modem gateway, its own navigation
/// (`vehicle-<node>`: the beacon's GPS and autopilot, an AUV's DVL and compass; world-sim stands for
/// it in simulation) and the topside [`bus::secure::OBSERVER`].
pub fn vehicle_roles(mission: &Mission, node: &str) -> anyhow::Result<Vec<(String, Grants)>> {
    let m = &mission.name;
    let mut roles = Vec::new();
    let vehicle = members::vehicle(node);
    if node == wire::table::BEACON {
        roles.push((
            members::BEACON_PLANNER.to_owned(),
            grants_of(mission, &PlannerNode::new(mission), false),
        ));
        roles.push((
            vehicle.clone(),
            Grants::member(
                m,
                &vehicle,
                [keys::beacon_command(m)],
                [keys::beacon_nav(m)],
                false,
            ),
        ));
    } else {
        let localizer = LocalizerNode::new(mission, node)?;
        roles.push((
            members::localizer(node),
            grants_of(mission, &localizer, false),
        ));
        roles.push((
            vehicle.clone(),
            Grants::member(
                m,
                &vehicle,
                [keys::estimate(m, node)],
                [keys::dead_reckoning(m, node)],
                false,
            ),
        ));
    }
    // The gateway's node reads and writes these keys (`acoustic_modem_gateway::node::GatewayNode`'s
    // subscriptions and outputs; building one needs a modem driver, so they are named here).
    let gateway = members::gateway(node);
    roles.push((
        gateway.clone(),
        Grants::member(
            m,
            &gateway,
            [keys::acoustic_tx(m, node)],
            [keys::acoustic_rx(m, node), keys::modem_link(m, node)],
            false,
        ),
    ));
    roles.push((bus::secure::OBSERVER.to_owned(), Grants::observer(m)));
    Ok(roles)
}

/// The certificate files of the field set-up, relative to a process's working directory.
pub mod cert_files {
    /// The mission's certificate authority (every host has it; its key stays offline).
    pub const CA: &str = "certs/ca.pem";
    /// The CA's private key (only on the machine that issues the certificates).
    pub const CA_KEY: &str = "certs/ca-key.pem";

    /// The certificate of `node`'s router.
    pub fn router(node: &str) -> String {
        format!("certs/{node}-router.pem")
    }

    /// Its private key.
    pub fn router_key(node: &str) -> String {
        format!("certs/{node}-router-key.pem")
    }

    /// The client certificate of `user` (its common name is the user's name).
    pub fn client(user: &str) -> String {
        format!("certs/{user}.pem")
    }

    /// Its private key.
    pub fn client_key(user: &str) -> String {
        format!("certs/{user}-key.pem")
    }
}

/// The names a vehicle's router answers to: its own loopback (its processes), and `<node>.local` (the
/// vehicle on its radio or deck network, for a topside station).
pub fn router_names(node: &str) -> Vec<String> {
    vec![
        format!("{node}.local"),
        "localhost".to_owned(),
        "127.0.0.1".to_owned(),
    ]
}

fn json5(header: &str, value: &serde_json::Value) -> String {
    format!(
        "{header}{}\n",
        serde_json::to_string_pretty(value).expect("JSON")
    )
}

/// The field's Zenoh configurations for `mission` (DESIGN 5.8; what `config/zenoh/` holds for the
/// default mission): per vehicle, `<node>/router.json5` and one client configuration per user of its
/// bus ([`vehicle_roles`]), as (relative path, text). Every link is TLS with client certificates
/// (mutual TLS, TLS 1.3) from the mission's CA ([`cert_files`]); the router knows each session by its
/// certificate's common name and enforces the same access list as `navstack run --secure`. The
/// vehicle's processes connect to `tls/127.0.0.1:7447`, the topside observer to
/// `tls/<node>.local:7447`.
pub fn field_configs(mission: &Mission) -> anyhow::Result<Vec<(std::path::PathBuf, String)>> {
    let table = wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?;
    let mut files = Vec::new();
    for node in table.nodes() {
        let roles = vehicle_roles(mission, node)?;
        let header = |what: &str| {
            format!(
                "// {what} on the bus of vehicle `{node}` (mission `{}`), in the field: written by\n// `navstack field-config`; certificates from `navstack field-certs` (config/zenoh/README.md).\n",
                mission.name
            )
        };
        let router = json!({
            "mode": "router",
            "listen": { "endpoints": [format!("tls/0.0.0.0:{FIELD_PORT}")] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "transport": { "link": { "tls": {
                "root_ca_certificate": cert_files::CA,
                "listen_certificate": cert_files::router(node),
                "listen_private_key": cert_files::router_key(node),
                "enable_mtls": true,
            } } },
            "access_control": bus::secure::access_control(
                &mission.name,
                roles.iter().map(|(name, grants)| (name.as_str(), grants)),
                bus::secure::Identity::Certificate,
            ),
        });
        files.push((
            std::path::Path::new(node).join("router.json5"),
            json5(&header("The router"), &router),
        ));
        for (user, _) in &roles {
            let host = if user == bus::secure::OBSERVER {
                format!("{node}.local")
            } else {
                "127.0.0.1".to_owned()
            };
            let client = json!({
                "mode": "client",
                "connect": { "endpoints": [format!("tls/{host}:{FIELD_PORT}")] },
                "scouting": { "multicast": { "enabled": false } },
                "transport": { "link": { "tls": {
                    "root_ca_certificate": cert_files::CA,
                    "enable_mtls": true,
                    "connect_certificate": cert_files::client(user),
                    "connect_private_key": cert_files::client_key(user),
                } } },
            });
            files.push((
                std::path::Path::new(node).join(format!("{user}.json5")),
                json5(&header(&format!("`{user}`")), &client),
            ));
        }
    }
    Ok(files)
}

/// Issues the field's certificates for `mission` into `dir/certs/` ([`cert_files`]): a new CA, a
/// server certificate for every vehicle's router ([`router_names`]) and a client certificate for
/// every user of every vehicle's bus, valid for `days` from yesterday. Private keys are written mode
/// 0600. Refuses to write over an existing file (a CA issued twice would split the fleet). Returns
/// the files written.
pub fn field_certs(
    mission: &Mission,
    dir: &std::path::Path,
    days: u32,
) -> anyhow::Result<Vec<std::path::PathBuf>> {
    use anyhow::Context;
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    let table = wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?;
    let now = std::time::SystemTime::now();
    let day = std::time::Duration::from_secs(86_400);
    // Whole days, UTC.
    let date = |t: std::time::SystemTime| -> anyhow::Result<_> {
        let text = humantime::format_rfc3339(t).to_string();
        Ok(rcgen::date_time_ymd(
            text[0..4].parse()?,
            text[5..7].parse()?,
            text[8..10].parse()?,
        ))
    };
    let not_before = date(now - day)?;
    let not_after = date(now + day * days)?;
    let mut written = Vec::new();
    let mut write = |relative: &str, text: String, private: bool| -> anyhow::Result<()> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let path = dir.join(relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating `{}`", parent.display()))?;
        }
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(if private { 0o600 } else { 0o644 })
            .open(&path)
            .with_context(|| format!("creating `{}` (it must not exist yet)", path.display()))?;
        file.write_all(text.as_bytes())
            .with_context(|| format!("writing `{}`", path.display()))?;
        written.push(path);
        Ok(())
    };
    let ca_key = KeyPair::generate()?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name
        .push(DnType::CommonName, format!("navstack {} CA", mission.name));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    ca.not_before = not_before;
    ca.not_after = not_after;
    let ca_cert = ca.self_signed(&ca_key)?;
    write(cert_files::CA, ca_cert.pem(), false)?;
    write(cert_files::CA_KEY, ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca, ca_key);
    let mut issue = |names: Vec<String>,
                     common_name: &str,
                     purpose: ExtendedKeyUsagePurpose,
                     cert: &str,
                     key: &str|
     -> anyhow::Result<()> {
        let mut params = CertificateParams::new(names)?;
        params
            .distinguished_name
            .push(DnType::CommonName, common_name);
        params.use_authority_key_identifier_extension = true;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![purpose];
        params.not_before = not_before;
        params.not_after = not_after;
        let key_pair = KeyPair::generate()?;
        let signed = params.signed_by(&key_pair, &issuer)?;
        write(cert, signed.pem(), false)?;
        write(key, key_pair.serialize_pem(), true)
    };
    let mut users = std::collections::BTreeSet::new();
    for node in table.nodes() {
        issue(
            router_names(node),
            &format!("{node}-router"),
            ExtendedKeyUsagePurpose::ServerAuth,
            &cert_files::router(node),
            &cert_files::router_key(node),
        )?;
        for (user, _) in vehicle_roles(mission, node)? {
            users.insert(user);
        }
    }
    for user in users {
        issue(
            Vec::new(),
            &user,
            ExtendedKeyUsagePurpose::ClientAuth,
            &cert_files::client(&user),
            &cert_files::client_key(&user),
        )?;
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;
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
