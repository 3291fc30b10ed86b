//! navstack's processes as libraries: each process is its node (from its crate) run by `bus`'s driver.
//! The thin mains in `src/bin/` and the process subcommands of `navstack` (what `navstack run` starts)
//! are the same functions, [`processes`]. [`evaluator`] is the node that scores a run (`navstack run`'s
//! and `navstack evaluate`'s); [`in_process`] runs a whole mission's nodes in one process; [`device`]
//! is the gateway's link to its modem (TCP or serial); [`recording`] writes and reads MCAP recordings
//! of the bus.

pub mod device;
pub mod evaluator;
pub mod in_process;
pub mod modem_sim;
pub mod processes;
pub mod recording;
pub mod scene;
pub mod secure;
