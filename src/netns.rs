//! `navstack rehearse --netns`: each vehicle and the water in a Linux network namespace of its own
//! (DESIGN 1.1), made with iproute2's `ip` and removed when the rehearsal ends, also when it fails.
//!
//! The water's namespace holds modem-sim, world-sim, the water's router and the evaluator (the
//! rehearsal itself moves there: [`Namespaces::enter_water`]). Vehicle k's namespace holds its router
//! (on its own loopback, `tcp/127.0.0.1:7447`), its processes and its gateway, and one veth pair to the
//! water: `10.77.k.2/24` on the vehicle's end (`water`), `10.77.k.1/24` on the water's (`v<k>`). The
//! water does not forward, so a vehicle reaches only the water (its modem and, for the simulation's
//! sensors, the water's router), never another vehicle. The addresses exist only inside the namespaces.
//!
//! Namespaces are named `navstack-<pid>-water` and `navstack-<pid>-<node>`; those of a rehearsal that
//! was killed (its pid gone) are removed by the next one.

use std::net::Ipv4Addr;
use std::process::Command;

use anyhow::{bail, Context};

/// The port of every router inside the namespaces (each namespace has its own ports).
pub const ROUTER_PORT: u16 = 7447;

/// One vehicle's namespace and its link to the water.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// The namespace's name.
    pub netns: String,
    /// The water's end of the vehicle's link: where the vehicle reaches its modem and the water's
    /// router.
    pub water_addr: Ipv4Addr,
    /// The vehicle's end of it.
    pub addr: Ipv4Addr,
}

/// Where everything of a rehearsal is.
#[derive(Clone, Debug)]
pub struct Layout {
    /// The water's namespace.
    pub water: String,
    /// One per node, by modem address order (the beacon first).
    pub vehicles: Vec<Vehicle>,
}

/// A rehearsal's namespaces: deleted when dropped.
#[derive(Debug)]
pub struct Namespaces {
    pub layout: Layout,
    created: Vec<String>,
}

impl Namespaces {
    /// Makes the water's namespace and one per node, linked as the module says. Fails with what `ip`
    /// said (not root, no iproute2), having removed what it made.
    pub fn create(nodes: &[String]) -> anyhow::Result<Self> {
        if nodes.len() > 255 {
            bail!(
                "--netns: at most 255 vehicles (one /24 each), not {}",
                nodes.len()
            );
        }
        // SAFETY: geteuid has no preconditions and cannot fail.
        if unsafe { libc::geteuid() } != 0 {
            bail!("--netns: network namespaces need root (CAP_SYS_ADMIN)");
        }
        sweep_stale();
        let prefix = format!("navstack-{}", std::process::id());
        let mut made = Namespaces {
            layout: Layout {
                water: format!("{prefix}-water"),
                vehicles: Vec::new(),
            },
            created: Vec::new(),
        };
        let water = made.layout.water.clone();
        made.add(&water)?;
        for (k, node) in nodes.iter().enumerate() {
            let readable = node.len() <= 32
                && node
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            let netns = if readable {
                format!("{prefix}-{node}")
            } else {
                format!("{prefix}-node{k}")
            };
            made.add(&netns)?;
            let k8 = k as u8;
            let vehicle = Vehicle {
                netns: netns.clone(),
                water_addr: Ipv4Addr::new(10, 77, k8, 1),
                addr: Ipv4Addr::new(10, 77, k8, 2),
            };
            let port = format!("v{k}");
            ip(&[
                "-n", &water, "link", "add", &port, "type", "veth", "peer", "name", "water",
                "netns", &netns,
            ])?;
            ip(&[
                "-n",
                &water,
                "addr",
                "add",
                &format!("{}/24", vehicle.water_addr),
                "dev",
                &port,
            ])?;
            ip(&["-n", &water, "link", "set", &port, "up"])?;
            ip(&[
                "-n",
                &netns,
                "addr",
                "add",
                &format!("{}/24", vehicle.addr),
                "dev",
                "water",
            ])?;
            ip(&["-n", &netns, "link", "set", "water", "up"])?;
            made.layout.vehicles.push(vehicle);
        }
        Ok(made)
    }

    /// A namespace, its loopback up; remembered for removal.
    fn add(&mut self, netns: &str) -> anyhow::Result<()> {
        ip(&["netns", "add", netns])?;
        self.created.push(netns.to_owned());
        ip(&["-n", netns, "link", "set", "lo", "up"])
    }

    /// Moves this process into the water's namespace. Only the calling thread moves (setns(2)), and
    /// the threads and processes it starts afterwards: so it must be the only thread, and is checked
    /// to be.
    pub fn enter_water(&self) -> anyhow::Result<()> {
        let threads = std::fs::read_dir("/proc/self/task")
            .map(|d| d.count())
            .unwrap_or(0);
        if threads != 1 {
            bail!("--netns: entering the water's namespace needs a single-threaded process, this one has {threads} threads");
        }
        let path = format!("/run/netns/{}", self.layout.water);
        let file = std::fs::File::open(&path).with_context(|| format!("opening `{path}`"))?;
        // SAFETY: setns(2) on a namespace file we hold open; it changes only this thread's network
        // namespace and touches no memory of ours.
        let rc = unsafe { libc::setns(std::os::fd::AsRawFd::as_raw_fd(&file), libc::CLONE_NEWNET) };
        if rc != 0 {
            return Err(std::io::Error::last_os_error()).with_context(|| {
                format!("entering the network namespace `{}`", self.layout.water)
            });
        }
        Ok(())
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        // Deleting a namespace removes its links (and their peers); a process still inside keeps it
        // alive, unnamed, until it exits.
        for netns in self.created.iter().rev() {
            if let Err(e) = ip(&["netns", "del", netns]) {
                eprintln!("navstack: removing network namespace `{netns}`: {e:#}");
            }
        }
    }
}

/// Runs `ip ARGS`; an error carries what it printed.
fn ip(args: &[&str]) -> anyhow::Result<()> {
    let output = Command::new("ip").args(args).output().map_err(|e| {
        anyhow::anyhow!(
            "--netns needs iproute2's `ip` (running `ip {}`: {e})",
            args.join(" ")
        )
    })?;
    if !output.status.success() {
        bail!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    Ok(())
}

/// Removes the namespaces of rehearsals that are gone (killed before they could clean up).
fn sweep_stale() {
    let Ok(entries) = std::fs::read_dir("/run/netns") else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix("navstack-")
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !std::path::Path::new(&format!("/proc/{pid}")).exists() {
            let _ = ip(&["netns", "del", &name]);
        }
    }
}
