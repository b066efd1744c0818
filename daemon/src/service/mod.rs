//! The service side of the daemon: what it offers and tells the outside (the control socket,
//! sd_notify, the watchers of the pose publishers and the CAN controller) and the supervisor's
//! thread that serves the socket's commands.

pub mod control;
pub mod notify;
pub mod threads;
pub mod watch;
