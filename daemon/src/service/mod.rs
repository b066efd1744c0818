//! The service side of the daemon: what it offers and tells the outside (the control socket,
//! sd_notify, the watchers of the pose publishers and the CAN controller) and the supervisor's
//! thread that serves the socket's commands; and the daemon's run as steps (`daemon`), where
//! its log goes (`log`: journald or stderr), and the unit's `STATUS=` line (`unit_status`).

pub mod control;
pub mod daemon;
pub mod log;
pub mod notify;
pub mod threads;
pub mod unit_status;
pub mod watch;
