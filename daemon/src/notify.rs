//! systemd's notification protocol (sd_notify) without a crate: one datagram to the Unix socket
//! named by `$NOTIFY_SOCKET` (a path, or an abstract name starting with `@`).

use std::os::linux::net::SocketAddrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::time::Duration;

/// Where notifications go; `None` when not started by systemd (then every call is a no-op).
pub struct Notifier {
    sock: Option<(UnixDatagram, SocketAddr)>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET`; a socket that cannot be used is reported once and ignored.
    pub fn from_env() -> Result<Notifier, String> {
        let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
            return Ok(Notifier { sock: None });
        };
        let path = path.to_string_lossy().into_owned();
        let addr = if let Some(name) = path.strip_prefix('@') {
            SocketAddr::from_abstract_name(name.as_bytes())
        } else {
            SocketAddr::from_pathname(&path)
        }
        .map_err(|e| format!("NOTIFY_SOCKET {path:?}: {e}"))?;
        let sock = UnixDatagram::unbound().map_err(|e| format!("NOTIFY_SOCKET {path:?}: {e}"))?;
        // Never block the daemon on a reader that is slow or gone: a full queue drops the ping.
        sock.set_nonblocking(true)
            .map_err(|e| format!("NOTIFY_SOCKET {path:?}: {e}"))?;
        Ok(Notifier {
            sock: Some((sock, addr)),
        })
    }

    pub fn is_enabled(&self) -> bool {
        self.sock.is_some()
    }

    /// Sends one state line set ("READY=1", "WATCHDOG=1", "STOPPING=1", "STATUS=...").
    pub fn notify(&self, state: &str) -> Result<(), String> {
        if let Some((sock, addr)) = &self.sock {
            sock.send_to_addr(state.as_bytes(), addr)
                .map_err(|e| format!("sd_notify {state:?}: {e}"))?;
        }
        Ok(())
    }
}

/// The watchdog interval systemd asks for (`$WATCHDOG_USEC`, for this process when
/// `$WATCHDOG_PID` says so or is absent).
pub fn watchdog_interval() -> Option<Duration> {
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    if let Ok(pid) = std::env::var("WATCHDOG_PID")
        && pid.parse::<u32>().ok() != Some(std::process::id())
    {
        return None;
    }
    (usec > 0).then(|| Duration::from_micros(usec))
}
