//! The secure bus (DESIGN 5.8): every session authenticates with its own user and password, and the
//! router lets each one publish only its own keys and subscribe only to what it reads.
//!
//! - [`Grants`]: what one user may do, derived from its node's subscriptions and outputs (which the
//!   node table's ownership rule, [`wire::table::publisher_allowed`], already checks) and from the
//!   clock's and the driver's own keys. [`Grants::observer`] may subscribe to everything of a mission and
//!   publish nothing.
//! - [`access_control`]: the grants of every user as Zenoh's access-control list (`access_control` in
//!   a Zenoh configuration), default deny.
//! - [`SecureBus`]: a run's credentials and configurations, written to a directory: `credentials.txt`
//!   (`user:password` lines, mode 0600: the router's dictionary), `router.json5` and one client
//!   configuration per user (`<user>.json5`, mode 0600), which a process takes as `--zenoh-config`.
//!
//! Zenoh checks the list at the router, on the links of its clients: a peer-to-peer link would bypass
//! it, so every process of a secure run is a client of the router. The router's own session (the
//! launcher's evaluator and recording) is not a link and is not checked.

use std::collections::BTreeSet;
use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use wire::keys;

/// What one user of the bus may do. Every set holds key expressions; a subscription is allowed when
/// one of [`Grants::subscribe`] includes the key expression it declares (so a grant of one key does not
/// allow a wildcard subscription over it), and a publication when one of [`Grants::publish`] includes
/// its key.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Grants {
    /// Where it may publish.
    pub publish: BTreeSet<String>,
    /// What it may subscribe to, and so receive.
    pub subscribe: BTreeSet<String>,
    /// The liveliness token it may declare (its presence), if any.
    pub token: Option<String>,
}

impl Grants {
    /// A process of a run, `name` (a clock member's name: `world-sim`, `beacon-planner`,
    /// `localizer-auv1`, ...), whose node subscribes to `subscriptions` and publishes `outputs`: those,
    /// its status and its clock keys (its grants and the stop to read, its readies to publish), and
    /// its liveliness token. With `master` (world-sim in lockstep) also every member's grants and the
    /// stop to publish, and every member's readies and status to read.
    pub fn member(
        mission: &str,
        name: &str,
        subscriptions: impl IntoIterator<Item = String>,
        outputs: impl IntoIterator<Item = String>,
        master: bool,
    ) -> Self {
        let mut publish: BTreeSet<String> = outputs.into_iter().collect();
        publish.insert(keys::status(mission, name));
        publish.insert(keys::sim_ready(mission, name));
        let mut subscribe: BTreeSet<String> = subscriptions.into_iter().collect();
        subscribe.insert(keys::sim_grant(mission, name));
        subscribe.insert(keys::sim_stop(mission));
        if master {
            publish.insert(keys::sim_grant_any(mission));
            publish.insert(keys::sim_stop(mission));
            subscribe.insert(keys::sim_ready_any(mission));
            subscribe.insert(keys::status_any(mission));
        }
        Self {
            publish,
            subscribe,
            token: Some(keys::node(mission, name)),
        }
    }

    /// A process that only carries keys between buses (a rehearsal's vehicle bus on the water's):
    /// what it publishes and what it reads, and no presence of its own.
    pub fn relay(
        publish: impl IntoIterator<Item = String>,
        subscribe: impl IntoIterator<Item = String>,
    ) -> Self {
        Self {
            publish: publish.into_iter().collect(),
            subscribe: subscribe.into_iter().collect(),
            token: None,
        }
    }

    /// Tools that watch a run (echo, record, view, evaluate): everything of the mission, the clock's
    /// messages included, and nothing to publish.
    pub fn observer(mission: &str) -> Self {
        Self {
            publish: BTreeSet::new(),
            subscribe: keys::everything(mission).into_iter().collect(),
            token: None,
        }
    }
}

/// The name of the subscribe-only user of every secure run.
pub const OBSERVER: &str = "observer";

/// One user of a secure bus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct User {
    /// Its name (a member's name, or [`OBSERVER`]).
    pub name: String,
    /// Its password.
    pub password: String,
    /// What it may do.
    pub grants: Grants,
}

impl User {
    /// A user with a fresh random password ([`new_password`]).
    pub fn new(name: &str, grants: Grants) -> std::io::Result<Self> {
        Ok(Self {
            name: name.to_owned(),
            password: new_password()?,
            grants,
        })
    }
}

/// 128 random bits from the kernel, as 32 hex digits.
pub fn new_password() -> std::io::Result<String> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Every user's grants as Zenoh's `access_control` section: default deny; each user a subject by its
/// user name, with its own rules:
/// - in from it: `put` where it may publish, `declare_subscriber` where it may subscribe,
///   `liveliness_token` on its own presence key;
/// - out to it: `put` of what it may receive;
/// - for everybody: out, the subscribers of the mission's keys (a client's publisher sends only where
///   it knows of one); in and out, liveliness subscriptions and queries on the mission's node keys,
///   and out the tokens there.
pub fn access_control<'a>(
    mission: &str,
    subjects: impl IntoIterator<Item = (&'a str, &'a Grants)>,
    identity: Identity,
) -> Value {
    let list = |set: &BTreeSet<String>| set.iter().cloned().collect::<Vec<_>>();
    let mut rules = vec![
        json!({
            "id": "presence-in",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": [keys::node_any(mission)],
        }),
        // Where there are subscribers is no secret, and a client's publishers send only where the
        // router has told them of one (an aggregate such as the recording's `**` included).
        json!({
            "id": "subscribers-out",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["declare_subscriber"],
            "key_exprs": keys::everything(mission),
        }),
        json!({
            "id": "presence-out",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": [keys::node_any(mission)],
        }),
    ];
    let mut subjects_out = Vec::new();
    let mut policies = Vec::new();
    for (name, g) in subjects {
        let mut mine = vec![
            "presence-in".to_owned(),
            "presence-out".to_owned(),
            "subscribers-out".to_owned(),
        ];
        let mut rule = |what: &str, flow: &str, messages: &[&str], key_exprs: Vec<String>| {
            if key_exprs.is_empty() {
                return;
            }
            let id = format!("{name}-{what}");
            rules.push(json!({
                "id": id,
                "permission": "allow",
                "flows": [flow],
                "messages": messages,
                "key_exprs": key_exprs,
            }));
            mine.push(id);
        };
        rule("publish", "ingress", &["put"], list(&g.publish));
        rule(
            "subscribe",
            "ingress",
            &["declare_subscriber"],
            list(&g.subscribe),
        );
        rule("receive", "egress", &["put"], list(&g.subscribe));
        rule(
            "token",
            "ingress",
            &["liveliness_token"],
            g.token.iter().cloned().collect(),
        );
        let subject = match identity {
            Identity::Username => json!({ "id": name, "usernames": [name] }),
            Identity::Certificate => json!({ "id": name, "cert_common_names": [name] }),
        };
        subjects_out.push(subject);
        policies.push(json!({ "id": name, "rules": mine, "subjects": [name] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects_out,
        "policies": policies,
    })
}

/// How the router knows who is on a link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Identity {
    /// By the user name it logged in with (user-password authentication: one machine's runs).
    Username,
    /// By the common name of its TLS client certificate (mutual TLS: the field).
    Certificate,
}

/// The `user:password` lines of Zenoh's user-password dictionary.
pub fn credentials_text(users: &[User]) -> String {
    users
        .iter()
        .map(|u| format!("{}:{}\n", u.name, u.password))
        .collect()
}

/// What the router of a secure bus needs: its dictionary of users and its access-control list.
#[derive(Clone, Debug)]
pub struct RouterSecurity {
    /// The user-password dictionary (`credentials.txt`).
    pub dictionary_file: PathBuf,
    /// Zenoh's `access_control` section ([`access_control`]).
    pub access_control: Value,
}

impl RouterSecurity {
    /// Puts this into a router's configuration.
    pub fn apply(&self, config: &mut zenoh::Config) -> Result<(), crate::BusError> {
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| crate::BusError::Config(format!("setting `{key}`: {e}")))
        };
        set(
            config,
            "transport/auth/usrpwd/dictionary_file",
            Value::from(self.dictionary_file.display().to_string()).to_string(),
        )?;
        set(config, "access_control", self.access_control.to_string())
    }
}

/// A run's secure bus, written to a directory (`<out>/zenoh`).
#[derive(Clone, Debug)]
pub struct SecureBus {
    dir: PathBuf,
    mission: String,
    users: Vec<User>,
}

impl SecureBus {
    /// The bus of `mission` for `users` (an [`OBSERVER`] among them or not), to be written to `dir`.
    pub fn new(dir: &Path, mission: &str, users: Vec<User>) -> Self {
        Self {
            dir: dir.to_owned(),
            mission: mission.to_owned(),
            users,
        }
    }

    /// The users.
    pub fn users(&self) -> &[User] {
        &self.users
    }

    /// The dictionary file.
    pub fn credentials_file(&self) -> PathBuf {
        self.dir.join("credentials.txt")
    }

    /// The client configuration of `user`.
    pub fn client_file(&self, user: &str) -> PathBuf {
        self.dir.join(format!("{user}.json5"))
    }

    /// The router's configuration, as [`SecureBus::write_configs`] writes it.
    pub fn router_file(&self) -> PathBuf {
        self.dir.join("router.json5")
    }

    /// What the router needs.
    pub fn router(&self) -> RouterSecurity {
        RouterSecurity {
            dictionary_file: self.credentials_file(),
            access_control: access_control(
                &self.mission,
                self.users.iter().map(|u| (u.name.as_str(), &u.grants)),
                Identity::Username,
            ),
        }
    }

    /// Writes `credentials.txt` (readable by the owner only), for the router to read when it opens.
    pub fn write_credentials(&self) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        write_private(&self.credentials_file(), &credentials_text(&self.users))
    }

    /// Writes each user's client configuration (to connect to `endpoint`; readable by the owner only,
    /// since it holds the password) and `router.json5`, the configuration of the router listening on
    /// `listen`: what a process or a tool takes as `--zenoh-config`, and a record of the run's set-up.
    pub fn write_configs(&self, endpoint: &str, listen: &[String]) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        for user in &self.users {
            let config = json!({
                "mode": "client",
                "connect": { "endpoints": [endpoint] },
                "scouting": { "multicast": { "enabled": false } },
                "transport": { "auth": { "usrpwd": { "user": user.name, "password": user.password } } },
            });
            write_private(
                &self.client_file(&user.name),
                &(serde_json::to_string_pretty(&config).expect("JSON") + "\n"),
            )?;
        }
        let router = self.router();
        let config = json!({
            "mode": "router",
            "listen": { "endpoints": listen },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
            "transport": { "auth": { "usrpwd": {
                "dictionary_file": router.dictionary_file.display().to_string(),
            } } },
            "access_control": router.access_control,
        });
        std::fs::write(
            self.router_file(),
            serde_json::to_string_pretty(&config).expect("JSON") + "\n",
        )
    }
}

/// Writes `text` to a new or truncated file that only its owner may read (0600 from the start: never
/// readable by others, not even for a moment).
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    // A file that was there before keeps its mode through `open`: set it.
    file.set_permissions(std::os::unix::fs::PermissionsExt::from_mode(0o600))?;
    file.write_all(text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn users() -> Vec<User> {
        vec![
            User {
                name: "localizer-auv1".into(),
                password: "p1".into(),
                grants: Grants::member(
                    "m",
                    "localizer-auv1",
                    [keys::acoustic_rx("m", "auv1")],
                    [keys::acoustic_tx("m", "auv1")],
                    false,
                ),
            },
            User {
                name: OBSERVER.into(),
                password: "p2".into(),
                grants: Grants::observer("m"),
            },
        ]
    }

    #[test]
    fn a_member_publishes_its_own_keys_and_reads_its_own() {
        let g = &users()[0].grants;
        assert!(g.publish.contains("navstack/m/acoustic/tx/auv1"));
        assert!(g.publish.contains("navstack/m/status/localizer-auv1"));
        assert!(g.publish.contains("navstack/m/sim/@ready/localizer-auv1"));
        assert!(!g.publish.iter().any(|k| k.contains("@grant")));
        assert!(g.subscribe.contains("navstack/m/acoustic/rx/auv1"));
        assert!(g.subscribe.contains("navstack/m/sim/@grant/localizer-auv1"));
        assert!(!g.subscribe.contains("navstack/m/sim/@ready/*"));
        let master = Grants::member("m", "world-sim", [], [], true);
        assert!(master.publish.contains("navstack/m/sim/@grant/*"));
        assert!(master.subscribe.contains("navstack/m/sim/@ready/*"));
    }

    #[test]
    fn the_list_denies_by_default_and_gives_the_observer_nothing_to_publish() {
        let users = users();
        let acl = access_control(
            "m",
            users.iter().map(|u| (u.name.as_str(), &u.grants)),
            Identity::Username,
        );
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(acl["enabled"], true);
        let ids: Vec<&str> = acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["id"].as_str().unwrap())
            .collect();
        assert!(ids.contains(&"localizer-auv1-publish"));
        assert!(!ids.contains(&"observer-publish"));
        assert!(ids.contains(&"observer-receive"));
        let unique: BTreeSet<&&str> = ids.iter().collect();
        assert_eq!(unique.len(), ids.len(), "rule ids must be unique");
        // Zenoh itself accepts the section.
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &acl.to_string())
            .unwrap();
    }

    #[test]
    fn written_files_are_private_and_load_as_zenoh_configurations() {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("navstack-secure-{}", std::process::id()));
        let bus = SecureBus::new(&dir, "m", users());
        bus.write_credentials().unwrap();
        bus.write_configs("tcp/127.0.0.1:7447", &["tcp/127.0.0.1:7447".into()])
            .unwrap();
        let text = std::fs::read_to_string(bus.credentials_file()).unwrap();
        assert_eq!(text, "localizer-auv1:p1\nobserver:p2\n");
        for f in [bus.credentials_file(), bus.client_file("observer")] {
            let mode = std::fs::metadata(&f).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "{}", f.display());
        }
        zenoh::Config::from_file(bus.client_file("localizer-auv1")).unwrap();
        zenoh::Config::from_file(dir.join("router.json5")).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn passwords_are_fresh_128_bit_hex() {
        let (a, b) = (new_password().unwrap(), new_password().unwrap());
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
    }
}
