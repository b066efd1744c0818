//! The softgait daemon library: what `softgaitd` and `softgait` are built from. The real-time core
//! is the `softgait-rt` crate (`daemon/rt/`); this crate holds the io beside the loop (`io`,
//! `pose`), the supervisor side (`supervisor`, with its `learning`, `drift` and `journal`), the
//! service side (`service`: control socket, sd_notify, watchers, threads), and what the command
//! line shares with the daemon (`config`, `protocol`, `map`, `cli_control`, `cli_exit`, `metrics`),
//! and `record`, `softgait record`'s recorder (a process of its own, never the daemon).

pub mod cli_control;
pub mod cli_exit;
pub mod config;
pub mod io;
pub mod map;
pub mod metrics;
pub mod pose;
pub mod protocol;
pub mod record;
pub mod rt;
pub mod service;
pub mod supervisor;
