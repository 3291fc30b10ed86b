//! Joining the bus: the flags every process shares, and session set-up.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use zenoh::{Config, Session};

use crate::BusError;

/// How a session takes part in the Zenoh network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    /// Talks to one router (or peer) and through it to everyone: what our processes use.
    Client,
    /// Talks directly to other peers.
    Peer,
    /// Routes for others (the launcher's embedded router; one per host in the field).
    Router,
}

impl Mode {
    fn as_json5(self) -> &'static str {
        match self {
            Mode::Client => r#""client""#,
            Mode::Peer => r#""peer""#,
            Mode::Router => r#""router""#,
        }
    }
}

/// The bus flags shared by every navstack process (flattened into each process's own arguments).
#[derive(Clone, Debug, Args)]
pub struct BusArgs {
    /// Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long = "connect", short = 'e', value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long = "listen", short = 'l', value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh session mode.
    #[arg(long, value_enum, default_value_t = Mode::Client)]
    pub mode: Mode,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(long, value_name = "FILE", env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Turn multicast scouting on (off by default: endpoints are explicit).
    #[arg(long)]
    pub multicast_scouting: bool,
}

impl BusArgs {
    /// A client of the router at `endpoint`.
    pub fn client(endpoint: &str) -> Self {
        Self {
            connect: vec![endpoint.to_owned()],
            listen: Vec::new(),
            mode: Mode::Client,
            zenoh_config: None,
            multicast_scouting: false,
        }
    }

    /// The Zenoh configuration these flags describe.
    pub fn config(&self) -> Result<Config, BusError> {
        let mut config = match &self.zenoh_config {
            Some(path) => Config::from_file(path)
                .map_err(|e| BusError::Config(format!("zenoh config `{}`: {e}", path.display())))?,
            None => Config::default(),
        };
        let set = |config: &mut Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| BusError::Config(format!("setting `{key}` to {value}: {e}")))
        };
        set(&mut config, "mode", self.mode.as_json5().to_owned())?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        if !self.connect.is_empty() {
            set(&mut config, "connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut config, "listen/endpoints", json_list(&self.listen))?;
        }
        if self.mode == Mode::Client && self.connect.is_empty() && self.zenoh_config.is_none() {
            return Err(BusError::Config(
                "a client needs a router to connect to: pass --connect ENDPOINT (or --zenoh-config FILE)".into(),
            ));
        }
        Ok(config)
    }
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// Opens a session as `args` describe.
pub async fn open(args: &BusArgs) -> Result<Session, BusError> {
    let config = args.config()?;
    zenoh::open(config).await.map_err(BusError::zenoh(format!(
        "opening a {:?} session (connect {:?}, listen {:?})",
        args.mode, args.connect, args.listen
    )))
}

/// Opens a session as `args` describe, and for a client, waits for its router however long it takes to
/// come up (retrying with Zenoh's back-off), saying so on the log every 5 s: a vehicle's processes may
/// start before its router.
pub async fn open_waiting(args: &BusArgs) -> Result<Session, BusError> {
    let mut config = args.config()?;
    if args.mode == Mode::Client {
        // Wait for the router forever, and once it is lost (a partition, the router restarting) retry
        // every 250 ms to 1 s rather than Zenoh's 1 to 4 s, so that a run resumes soon after.
        let mut settings = vec![
            ("connect/timeout_ms", "-1"),
            ("connect/exit_on_failure", "false"),
        ];
        if args.zenoh_config.is_none() {
            settings.push((
                "connect/retry",
                "{ period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 }",
            ));
        }
        for (key, value) in settings {
            config
                .insert_json5(key, value)
                .map_err(|e| BusError::Config(format!("setting `{key}`: {e}")))?;
        }
    }
    let open = std::future::IntoFuture::into_future(zenoh::open(config));
    tokio::pin!(open);
    let mut waited = tokio::time::interval_at(
        tokio::time::Instant::now() + std::time::Duration::from_secs(5),
        std::time::Duration::from_secs(5),
    );
    loop {
        tokio::select! {
            session = &mut open => {
                return session.map_err(BusError::zenoh(format!(
                    "opening a {:?} session (connect {:?}, listen {:?})",
                    args.mode, args.connect, args.listen
                )));
            }
            _ = waited.tick() => tracing::warn!(connect = ?args.connect, "still waiting for the router"),
        }
    }
}

/// Zenoh's own runtimes for a navstack process: everything handed over to one worker thread. By
/// default zenoh runs six worker threads per process (rx 2, tx, net, acceptor, app); with a dozen
/// processes on two cores, a message crossing three of them per hop costs more in thread wake-ups than
/// in work (measured on the ten-AUV lockstep run: 17.4 s → 13.1 s before the peer mesh). It is safe
/// because nothing makes zenoh's thread wait for the process: every subscription's callback queues its
/// samples without bound (`clock::Inbox`, the data path's channels).
pub const ZENOH_RUNTIME_DEFAULT: &str =
    "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))";

/// Sets `ZENOH_RUNTIME` to [`ZENOH_RUNTIME_DEFAULT`] unless the user set it. Call at the start of
/// `main`, before any thread starts and before zenoh is used; `bus::process::main` does, for every
/// process. (The launcher does only for a lockstep run's peer mesh, where its router carries little.
/// Elsewhere the router routes for everyone, and keeps zenoh's threads.)
pub fn configure_zenoh_runtime() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        // Single-threaded at this point (the caller's contract), so nothing reads the environment
        // concurrently.
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT);
    }
}

/// Runs `work` to its end on zenoh's application thread (the one [`ZENOH_RUNTIME_DEFAULT`] hands all
/// of zenoh's I/O to), waiting for it on `runtime`. A process's node then runs on the thread that
/// receives and sends its messages: a sample reaches the node, and what the node publishes reaches
/// the socket, without waking another thread (measured on the default lockstep mission: 3.0 s →
/// 2.25 s of wall time, 3.6 s → 2.35 s of CPU). Nothing on that thread may block: a blocking read
/// goes to `spawn_blocking`. Errs (naming why) only if `work` panicked or was cancelled.
pub fn block_on_zenoh_thread<F>(
    runtime: &tokio::runtime::Runtime,
    work: F,
) -> Result<F::Output, String>
where
    F: std::future::Future + Send + 'static,
    F::Output: Send + 'static,
{
    let task = zenoh_runtime::ZRuntime::Application.spawn(work);
    runtime
        .block_on(task)
        .map_err(|e| format!("the process's main task: {e}"))
}

/// The launcher's router's QoS rule (Zenoh's `qos/network`): every put and delete it sends on, to any
/// session, with congestion control `drop`. A subscriber that cannot keep up loses samples (and can
/// count them by the origin's sequence numbers) instead of slowing the publishers.
pub const OBSERVERS_BEST_EFFORT: &str = r#"[{
    id: "observers-best-effort",
    messages: ["put", "delete"],
    flows: ["egress"],
    overwrite: { congestion_control: "drop" },
}]"#;

/// How long (µs) a lockstep run's router waits for room in a subscriber's queue before it drops a
/// message for it (Zenoh's default, kept on the wall clock: 1000).
pub const WAIT_BEFORE_DROP_US: &str = "0";

/// Opens a router on a free loopback port, for the processes of one machine to connect to. Returns the
/// session and the endpoint to give them (`tcp/127.0.0.1:PORT`).
///
/// `also_listen` adds endpoints (e.g. `tcp/0.0.0.0:7447`) for outside tools to reach the router. With
/// `mesh`, the router tells the peers that connect to it about each other (gossip), so that peers
/// listening on loopback connect to each other directly and messages between them skip the router.
///
/// The router forwards every publication best-effort ([`OBSERVERS_BEST_EFFORT`]): what it sends on is
/// dropped, not waited for, when the receiver's queue is full. Members of a lockstep run publish with
/// blocking congestion control, so that the bus never loses what the clock counts; but through a
/// router, blocking towards one slow subscriber (a logger, a viewer, anyone's tool on `--listen`) would
/// block the router's reading of the publisher's link, and with it the whole run (measured: a subscriber
/// taking 5 ms a sample on `navstack/<mission>/**` took the default mission from 3.7 s to 21 s). In the
/// mesh the members' messages to one another go peer to peer, not through the router, and what reaches
/// a member through it (while the mesh forms) and is dropped, the clock's re-grant sends again.
///
/// With `security`, the router admits only the users of its dictionary and enforces their access
/// list ([`crate::secure`]); a mesh would bypass the list, so ask for none with it.
pub async fn open_loopback_router(
    also_listen: &[String],
    mesh: bool,
    security: Option<&crate::secure::RouterSecurity>,
) -> Result<(Session, String), BusError> {
    if mesh && security.is_some() {
        return Err(BusError::Config(
            "a secure router cannot have a peer mesh: peers' links to one another bypass its access list".into(),
        ));
    }
    // Zenoh reads a listener's port back only through an unstable API, so pick a free port first. Another
    // process may take it in between: then listening fails, and we try another port.
    let mut last_error = None;
    for _ in 0..5 {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| BusError::Config(format!("finding a free loopback port: {e}")))?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let mut args = BusArgs {
            listen: std::iter::once(endpoint.clone())
                .chain(also_listen.iter().cloned())
                .collect(),
            mode: Mode::Router,
            ..BusArgs::client("")
        };
        args.connect.clear();
        let mut config = args.config()?;
        config
            .insert_json5("listen/exit_on_failure", "true")
            .map_err(|e| BusError::Config(format!("listen/exit_on_failure: {e}")))?;
        config
            .insert_json5(
                "scouting/gossip/enabled",
                if mesh { "true" } else { "false" },
            )
            .map_err(|e| BusError::Config(format!("scouting/gossip/enabled: {e}")))?;
        config
            .insert_json5("qos/network", OBSERVERS_BEST_EFFORT)
            .map_err(|e| BusError::Config(format!("qos/network: {e}")))?;
        if let Some(security) = security {
            security.apply(&mut config)?;
        }
        if mesh {
            // In lockstep, what it drops it drops at once: Zenoh's default waits up to 1 ms for room in
            // the queue of each message it is about to drop, holding up the reading of the publisher's
            // link meanwhile. (The members' traffic goes peer to peer, and what the router drops
            // towards a member the clock's re-grant sends again; on the wall clock, where nothing
            // sends again, the default stays.)
            config
                .insert_json5(
                    "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
                    WAIT_BEFORE_DROP_US,
                )
                .map_err(|e| BusError::Config(format!("wait_before_drop: {e}")))?;
        }
        match zenoh::open(config).await {
            Ok(session) => return Ok((session, endpoint)),
            Err(e) => last_error = Some(e),
        }
    }
    let source = last_error.expect("at least one attempt");
    Err(BusError::Zenoh {
        context: "opening the loopback router".into(),
        source,
    })
}

/// Forwards every sample on `key` (a key expression) from the session `from` to the session `to`, with
/// its attachment (the publisher's origin), so that subscribers on the other side check it as if it
/// came directly. For the simulation-only links of a rehearsal (world-sim's sensors onto a vehicle's
/// bus, its estimates to the evaluator): forward a key one way only, or samples go round for ever.
/// Forwarding stops when the returned subscriber is dropped. Call from within a tokio runtime: the
/// copies are put from a task of it, never from zenoh's callback thread.
pub async fn relay(
    from: &Session,
    to: &Session,
    key: &str,
) -> Result<zenoh::pubsub::Subscriber<()>, BusError> {
    type Copy = (
        zenoh::key_expr::KeyExpr<'static>,
        zenoh::bytes::ZBytes,
        Option<zenoh::bytes::ZBytes>,
    );
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Copy>();
    let to = to.clone();
    tokio::spawn(async move {
        while let Some((key, payload, attachment)) = rx.recv().await {
            let mut put = to.put(key.clone(), payload);
            if let Some(attachment) = attachment {
                put = put.attachment(attachment);
            }
            // A failure (the destination closing at the end of the run) loses only this copy.
            if let Err(e) = put.await {
                tracing::debug!(%key, "relay: {e}");
            }
        }
    });
    from.declare_subscriber(key.to_owned())
        .callback(move |sample| {
            let _ = tx.send((
                sample.key_expr().clone().into_owned(),
                sample.payload().clone(),
                sample.attachment().cloned(),
            ));
        })
        .await
        .map_err(BusError::zenoh(format!("relaying `{key}`")))
}

/// A private directory for the Unix sockets of one host's lockstep run: the router's and each peer's
/// listening endpoint (`unixsock-stream/<dir>/<name>.sock`). Between processes of one host a Unix
/// socket costs less than loopback TCP, whose every send also runs the receiver's TCP stack (measured:
/// ten AUVs 17.5 s → 16 s of CPU). Removed, with what is left in it, when dropped.
#[derive(Debug)]
pub struct UnixSockets {
    dir: PathBuf,
}

/// The longest socket path Linux takes (`sun_path` is 108 bytes, with the terminating NUL), less room
/// for the `.lock` file zenoh keeps beside each socket.
const MAX_SOCKET_PATH: usize = 100;

impl UnixSockets {
    /// A new directory under the system's temporary directory (mode 0700), for sockets called
    /// `names` and `router`; `None` when one of their paths would be too long for a socket address (a
    /// long `TMPDIR` or node name): TCP on loopback does then. First removes what runs killed before
    /// they could remove their own directories left there ([`sweep_dead_runs`]). An error names the
    /// directory that could not be made, and why.
    pub fn new<'a>(
        names: impl IntoIterator<Item = &'a str> + Clone,
    ) -> Result<Option<Self>, BusError> {
        use std::os::unix::fs::DirBuilderExt;
        let base = std::env::temp_dir();
        sweep_dead_runs(&base);
        for attempt in 0..16u32 {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap_or_default()
                .subsec_nanos();
            let dir = base.join(format!(
                "navstack-{}-{:08x}",
                std::process::id(),
                nanos ^ attempt
            ));
            let too_long = std::iter::once("router")
                .chain(names.clone())
                .any(|n| socket_path(&dir, n).as_os_str().len() > MAX_SOCKET_PATH);
            if too_long {
                return Ok(None);
            }
            match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
                Ok(()) => return Ok(Some(Self { dir })),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => {
                    return Err(BusError::Config(format!(
                        "creating `{}` for the run's sockets: {e}",
                        dir.display()
                    )))
                }
            }
        }
        Err(BusError::Config(format!(
            "no new directory for the run's sockets under `{}`",
            base.display()
        )))
    }

    /// The endpoint of the socket called `name`.
    pub fn endpoint(&self, name: &str) -> String {
        format!("unixsock-stream/{}", socket_path(&self.dir, name).display())
    }
}

/// Removes the socket directories under `base` of runs whose launcher has gone without removing
/// its own (killed with SIGKILL, or the machine lost power): `navstack-<pid>-<8 hex digits>` for a
/// pid with no process, and none of whose sockets has a listener (holds the flock on its `.lock`
/// file: a pid says nothing across pid namespaces, as in containers that share a temporary
/// directory). A directory whose pid is alive (the run may be under way, or the pid has been
/// reused) is left alone, as is one a process still listens in, anything not named so, and
/// anything this user may not remove.
/// Linux only (it asks `/proc`); elsewhere nothing is removed.
pub fn sweep_dead_runs(base: &std::path::Path) {
    if !cfg!(target_os = "linux") {
        return;
    }
    let Ok(entries) = std::fs::read_dir(base) else {
        return;
    };
    for entry in entries.flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(run_pid) else {
            continue;
        };
        let path = entry.path();
        let is_dir = path.symlink_metadata().is_ok_and(|m| m.is_dir());
        if !is_dir || pid == std::process::id() || process_alive(pid) || sockets_in_use(&path) {
            continue;
        }
        match std::fs::remove_dir_all(&path) {
            Ok(()) => tracing::info!(
                "removed `{}`, the socket directory of run {pid}, which ended without removing it",
                path.display()
            ),
            Err(e) => tracing::debug!("left `{}`: {e}", path.display()),
        }
    }
}

/// The launcher's pid in a socket directory's name, `navstack-<pid>-<8 hex digits>`.
fn run_pid(name: &str) -> Option<u32> {
    let (pid, tag) = name.strip_prefix("navstack-")?.split_once('-')?;
    let tag_ok = tag.len() == 8 && tag.bytes().all(|b| b.is_ascii_hexdigit());
    tag_ok.then(|| pid.parse().ok()).flatten()
}

/// Whether a process still listens on one of the sockets in `dir`. Zenoh holds an exclusive `flock`
/// on `<socket>.lock` while it listens, and the kernel drops it when the process ends. A directory
/// or lock file that cannot be read is taken as in use.
fn sockets_in_use(dir: &std::path::Path) -> bool {
    use std::os::fd::AsRawFd;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return true;
    };
    entries.flatten().any(|entry| {
        let path = entry.path();
        if path.extension().is_none_or(|x| x != "lock") {
            return false;
        }
        let Ok(file) = std::fs::File::open(&path) else {
            return true;
        };
        // SAFETY: flock on a descriptor of this function's own open file; a lock taken here is
        // released when `file` is closed, at the end of this closure.
        let taken = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0;
        !taken
    })
}

fn process_alive(pid: u32) -> bool {
    std::path::Path::new("/proc").join(pid.to_string()).exists()
}

fn socket_path(dir: &std::path::Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.sock"))
}

impl Drop for UnixSockets {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pid of a process that has ended.
    fn dead_pid() -> u32 {
        let mut child = std::process::Command::new("true")
            .spawn()
            .expect("`true` runs");
        let pid = child.id();
        child.wait().expect("`true` ends");
        pid
    }

    /// Only a directory named as a run's, whose pid has no process and whose sockets have no
    /// listener, is removed.
    #[test]
    fn the_sweep_removes_a_dead_runs_socket_directory_and_nothing_else() {
        let base = std::env::temp_dir().join(format!("navstack-sweep-test-{}", std::process::id()));
        std::fs::create_dir_all(&base).unwrap();
        let dead = dead_pid();
        let dir = |name: String| {
            let d = base.join(name);
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(d.join("router.sock"), b"").unwrap();
            d
        };
        let gone = dir(format!("navstack-{dead}-0000abcd"));
        let kept = [
            dir(format!("navstack-{}-0000abcd", std::process::id())),
            dir("navstack-1-0000abcd".into()),
            dir(format!("navstack-{dead}-abcd")),
            dir(format!("navstack-{dead}-0000abcg")),
            dir(format!("navstack-{dead}x-0000abcd")),
            dir(format!("other-{dead}-0000abcd")),
        ];
        let file = base.join(format!("navstack-{dead}-0000ffff"));
        std::fs::write(&file, b"").unwrap();
        // A dead pid's directory where a process still listens (another pid namespace's run): its
        // socket's lock is held, as zenoh holds it.
        let listened = dir(format!("navstack-{dead}-0000beef"));
        let lock = std::fs::File::create(listened.join("router.sock.lock")).unwrap();
        use std::os::fd::AsRawFd;
        // SAFETY: flock on the descriptor of `lock`, which lives to the end of the test.
        assert_eq!(
            unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) },
            0
        );
        sweep_dead_runs(&base);
        let listened_kept = listened.exists();
        drop(lock);
        let left = (
            !gone.exists(),
            kept.iter().all(|k| k.exists()),
            file.exists(),
            listened_kept,
        );
        // Once nobody listens there, it goes too.
        sweep_dead_runs(&base);
        let listened_gone = !listened.exists();
        std::fs::remove_dir_all(&base).unwrap();
        let linux = cfg!(target_os = "linux");
        assert_eq!(left, (linux, true, true, true));
        assert_eq!(listened_gone, linux);
    }
}
