//! The SMA protocol over a SocketCAN raw socket, shaped for a real-time loop.
//!
//! - Non-blocking: [`Bus::drain`] hands over every pending frame (up to a per-call bound, so a
//!   babbling board cannot stall the loop) and returns; [`Bus::send`] either queues the frame in
//!   the kernel or reports [`SendError::QueueFull`] at once.
//! - No allocation after [`Bus::open`]: frames are decoded on the stack and handed to the
//!   caller's closure; there is no internal queue. (Only a reopen after the interface came back
//!   makes syscalls beyond recvmsg/write; it does not allocate either.)
//! - Kernel receive filters: only our function codes, standard data frames, reach the socket.
//! - Error frames (bus-off, error passive, warnings, restarted) arrive as [`BusEvent::Error`].
//! - Every frame carries its kernel receive timestamp (`SO_TIMESTAMPNS`), converted to
//!   CLOCK_MONOTONIC nanoseconds, the clock the daemon uses everywhere.
//! - Frames the kernel dropped because the socket's receive buffer was full (the reader fell
//!   behind a flood) are counted (`SO_RXQ_OVFL`, [`BusStats::rx_dropped`]): a lost frame is
//!   never silent. The kernel tells the count with the next frame it queues after the drops.
//! - The interface going down or vanishing is an event ([`BusEvent::Down`]); the bus then
//!   retries every `reopen_interval` and reports [`BusEvent::Reopened`] once it is back up.

use crate::protocol::{
    self, DecodeError, FC_COMMAND, FC_EMCY, FC_HEARTBEAT, FC_STATUS, Frame, Message,
};
use socketcan::{CanFilter, CanSocket, EmbeddedFrame, Socket, SocketOptions};
use std::ffi::CString;
use std::io;
use std::os::fd::{AsRawFd, RawFd};
use std::time::Duration;

// linux/can.h and linux/can/error.h (the libc crate lacks the error-class bits).
const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
const CAN_ERR_FLAG: u32 = 0x2000_0000;
const CAN_SFF_MASK: u32 = 0x0000_07FF;
const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;

/// The error-frame classes a [`Bus`] subscribes to (linux/can/error.h).
pub mod err {
    pub const TX_TIMEOUT: u32 = 0x0001;
    pub const LOST_ARBITRATION: u32 = 0x0002;
    pub const CONTROLLER: u32 = 0x0004;
    pub const PROTOCOL: u32 = 0x0008;
    pub const TRANSCEIVER: u32 = 0x0010;
    pub const NO_ACK: u32 = 0x0020;
    pub const BUS_OFF: u32 = 0x0040;
    pub const BUS_ERROR: u32 = 0x0080;
    pub const RESTARTED: u32 = 0x0100;
    pub const COUNTERS: u32 = 0x0200;
    /// Controller status byte (data[1]) bits.
    pub const CTRL_RX_OVERFLOW: u8 = 0x01;
    pub const CTRL_TX_OVERFLOW: u8 = 0x02;
    pub const CTRL_RX_WARNING: u8 = 0x04;
    pub const CTRL_TX_WARNING: u8 = 0x08;
    pub const CTRL_RX_PASSIVE: u8 = 0x10;
    pub const CTRL_TX_PASSIVE: u8 = 0x20;
    pub const CTRL_ACTIVE: u8 = 0x40;
}

/// Which frames the kernel lets through to this socket.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Filters {
    pub nmt: bool,
    pub emcy: bool,
    pub status: bool,
    pub command: bool,
    pub heartbeat: bool,
}

impl Filters {
    /// What the daemon listens to: EMCY, status and heartbeats.
    pub const DAEMON: Filters = Filters {
        nmt: false,
        emcy: true,
        status: true,
        command: false,
        heartbeat: true,
    };
    /// What a board listens to: NMT, commands and heartbeats (the daemon's).
    pub const BOARD: Filters = Filters {
        nmt: true,
        emcy: false,
        status: false,
        command: true,
        heartbeat: true,
    };
    /// Every frame kind of the protocol (analysers, tests).
    pub const ALL: Filters = Filters {
        nmt: true,
        emcy: true,
        status: true,
        command: true,
        heartbeat: true,
    };

    /// Kernel filters: function code match, standard data frames only (EFF and RTR in the mask).
    fn kernel(&self) -> ([CanFilter; 5], usize) {
        let flags = CAN_EFF_FLAG | CAN_RTR_FLAG;
        let mut out = [CanFilter::new(0, 0); 5];
        let mut n = 0;
        let mut add = |on: bool, id: u16, mask: u32| {
            if on {
                out[n] = CanFilter::new(u32::from(id), mask | flags);
                n += 1;
            }
        };
        add(self.nmt, 0, CAN_SFF_MASK);
        add(self.emcy, FC_EMCY, 0x780);
        add(self.status, FC_STATUS, 0x780);
        add(self.command, FC_COMMAND, 0x780);
        add(self.heartbeat, FC_HEARTBEAT, 0x780);
        (out, n)
    }
}

/// How to open a [`Bus`].
#[derive(Debug, Clone)]
pub struct BusConfig {
    /// Interface name, e.g. "can0" or "vcan0".
    pub iface: String,
    pub filters: Filters,
    /// How often to try reopening while the interface is down.
    pub reopen_interval: Duration,
    /// At most this many frames per [`Bus::drain`] call; the rest wait for the next tick.
    pub max_frames_per_drain: usize,
    /// Kernel receive buffer (SO_RCVBUF), bytes; 0 keeps the system default.
    pub rcvbuf_bytes: usize,
}

impl BusConfig {
    pub fn new(iface: &str, filters: Filters) -> BusConfig {
        BusConfig {
            iface: iface.to_owned(),
            filters,
            reopen_interval: Duration::from_millis(100),
            max_frames_per_drain: 4096,
            rcvbuf_bytes: 0,
        }
    }
}

/// When a frame arrived: the kernel's receive timestamp on CLOCK_MONOTONIC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub struct RxTime {
    pub mono_ns: u64,
}

/// An error frame from the CAN controller (or its driver).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorFrame {
    /// Error classes: the [`err`] bits of the identifier.
    pub class: u32,
    /// Controller status (data[1]): the `err::CTRL_*` bits.
    pub controller: u8,
    pub tx_errors: u8,
    pub rx_errors: u8,
}

impl ErrorFrame {
    /// Parses an error frame's identifier word and data.
    pub fn parse(id_word: u32, data: &[u8]) -> ErrorFrame {
        let byte = |i: usize| data.get(i).copied().unwrap_or(0);
        ErrorFrame {
            class: id_word & CAN_ERR_MASK,
            controller: byte(1),
            tx_errors: byte(6),
            rx_errors: byte(7),
        }
    }

    pub fn bus_off(&self) -> bool {
        self.class & err::BUS_OFF != 0
    }

    pub fn error_passive(&self) -> bool {
        self.class & err::CONTROLLER != 0
            && self.controller & (err::CTRL_RX_PASSIVE | err::CTRL_TX_PASSIVE) != 0
    }

    pub fn error_warning(&self) -> bool {
        self.class & err::CONTROLLER != 0
            && self.controller & (err::CTRL_RX_WARNING | err::CTRL_TX_WARNING) != 0
    }

    /// The controller recovered from bus-off.
    pub fn restarted(&self) -> bool {
        self.class & err::RESTARTED != 0
    }

    /// Frames were lost in the controller's receive or transmit buffer.
    pub fn overflow(&self) -> bool {
        self.class & err::CONTROLLER != 0
            && self.controller & (err::CTRL_RX_OVERFLOW | err::CTRL_TX_OVERFLOW) != 0
    }
}

/// Something the bus received or noticed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BusEvent {
    /// A frame of the protocol, decoded.
    Message { msg: Message, at: RxTime },
    /// A frame on one of our identifiers that does not decode; the bus keeps going.
    Invalid {
        frame: Frame,
        error: DecodeError,
        at: RxTime,
    },
    /// An error frame (bus-off, error passive, restarted, ...).
    Error { frame: ErrorFrame, at: RxTime },
    /// The interface went down or vanished (`errno`); the bus retries opening it.
    Down { errno: i32 },
    /// The interface is back and the socket reopened.
    Reopened,
    /// An unexpected receive error; this drain stopped early.
    ReadFailed { errno: i32 },
}

/// Why a send did not go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    #[error("the CAN transmit queue is full (frame dropped)")]
    QueueFull,
    #[error("the CAN interface is down")]
    Down,
    #[error("CAN write failed: {}", io::Error::from_raw_os_error(*.0))]
    Io(i32),
}

/// Why [`Bus::open`] failed.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    #[error("CAN interface name {0:?} is not valid")]
    BadName(String),
    #[error("no CAN interface {iface:?}")]
    NoInterface { iface: String, source: io::Error },
    #[error("cannot open a CAN socket on {iface:?}")]
    Socket { iface: String, source: io::Error },
}

/// Counters since [`Bus::open`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusStats {
    pub rx_frames: u64,
    pub rx_invalid: u64,
    pub rx_error_frames: u64,
    pub tx_frames: u64,
    pub tx_dropped: u64,
    /// Frames the kernel dropped before we read them: the receive buffer was full.
    pub rx_dropped: u64,
    pub downs: u64,
    pub reopens: u64,
}

/// A SocketCAN raw socket speaking the SMA protocol. See the module docs.
pub struct Bus {
    cfg: BusConfig,
    name: CString,
    sock: Option<CanSocket>,
    /// Pending `Reopened` report (set by a successful reopen).
    reopened: bool,
    /// Pending `Down` report, when a send noticed the interface is gone.
    down_errno: Option<i32>,
    last_attempt_ns: u64,
    stats: BusStats,
    /// `rx_dropped` of the sockets before the current one (a reopened socket counts from 0).
    dropped_before: u64,
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid timespec; CLOCK_MONOTONIC/REALTIME always exist.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// CLOCK_MONOTONIC now, nanoseconds: softgait's one clock (`softgait-clock`).
pub use softgait_clock::monotonic_ns;

fn errno_of(e: &io::Error) -> i32 {
    e.raw_os_error().unwrap_or(libc::EIO)
}

fn is_gone(errno: i32) -> bool {
    matches!(errno, libc::ENETDOWN | libc::ENODEV | libc::ENXIO)
}

/// One frame as `recvmsg` gave it, with what its control messages said.
struct Received {
    frame: libc::can_frame,
    /// `SO_TIMESTAMPNS`: arrival, CLOCK_REALTIME nanoseconds.
    stamp: Option<u64>,
    /// `SO_RXQ_OVFL`: frames this socket dropped so far (absent while none were).
    dropped: Option<u32>,
}

/// Aligned for `cmsghdr`; room for a timespec and a u32 with their headers, and to spare.
#[repr(C, align(8))]
struct ControlBuffer([u8; 128]);

/// Reads one classic CAN frame with its control messages, on the stack. (socketcan's
/// `read_frame_with_timestamps` does not pass `SO_RXQ_OVFL` on.)
fn receive(fd: RawFd) -> io::Result<Received> {
    // SAFETY: can_frame is plain data; all-zero is a valid value.
    let mut frame: libc::can_frame = unsafe { std::mem::zeroed() };
    let mut iov = libc::iovec {
        iov_base: (&raw mut frame).cast(),
        iov_len: std::mem::size_of::<libc::can_frame>(),
    };
    let mut control = ControlBuffer([0; 128]);
    // SAFETY: msghdr is plain data; the fields set below point at live buffers of the stated
    // lengths, which outlive the call.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_iov = &raw mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.0.as_mut_ptr().cast();
    msg.msg_controllen = control.0.len() as _;
    // SAFETY: see above; recvmsg writes at most the lengths given.
    let n = unsafe { libc::recvmsg(fd, &raw mut msg, libc::MSG_DONTWAIT) };
    if n < 0 {
        return Err(io::Error::last_os_error());
    }
    if usize::try_from(n).ok() != Some(std::mem::size_of::<libc::can_frame>()) {
        return Err(io::Error::from(io::ErrorKind::InvalidData));
    }
    let mut out = Received {
        frame,
        stamp: None,
        dropped: None,
    };
    // SAFETY: the CMSG_* walk stays within msg_controllen, which the kernel set; each payload
    // is read unaligned and only when its cmsg_len covers it.
    unsafe {
        let mut cmsg = libc::CMSG_FIRSTHDR(&raw const msg);
        while !cmsg.is_null() {
            let (level, kind, len) = ((*cmsg).cmsg_level, (*cmsg).cmsg_type, (*cmsg).cmsg_len);
            let data = libc::CMSG_DATA(cmsg);
            let covers = |size: usize| len >= libc::CMSG_LEN(size as u32) as usize;
            match (level, kind) {
                (libc::SOL_SOCKET, libc::SO_TIMESTAMPNS)
                    if covers(std::mem::size_of::<libc::timespec>()) =>
                {
                    let t = std::ptr::read_unaligned(data.cast::<libc::timespec>());
                    out.stamp = u64::try_from(t.tv_sec).ok().map(|s| {
                        s.saturating_mul(1_000_000_000)
                            .saturating_add(t.tv_nsec as u64)
                    });
                }
                (libc::SOL_SOCKET, libc::SO_RXQ_OVFL) if covers(4) => {
                    out.dropped = Some(std::ptr::read_unaligned(data.cast::<u32>()));
                }
                _ => {}
            }
            cmsg = libc::CMSG_NXTHDR(&raw const msg, cmsg);
        }
    }
    Ok(out)
}

impl Bus {
    /// Opens the interface. It must exist; it may be down (then the bus waits for it).
    pub fn open(cfg: BusConfig) -> Result<Bus, OpenError> {
        let name =
            CString::new(cfg.iface.clone()).map_err(|_| OpenError::BadName(cfg.iface.clone()))?;
        let mut bus = Bus {
            cfg,
            name,
            sock: None,
            reopened: false,
            down_errno: None,
            last_attempt_ns: monotonic_ns(),
            stats: BusStats::default(),
            dropped_before: 0,
        };
        let sock = bus.open_socket()?;
        bus.sock = Some(sock);
        Ok(bus)
    }

    pub fn config(&self) -> &BusConfig {
        &self.cfg
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    /// Whether the socket is open (false while the interface is down).
    pub fn is_up(&self) -> bool {
        self.sock.is_some()
    }

    /// The socket's file descriptor, for poll(2) (None while down).
    pub fn raw_fd(&self) -> Option<RawFd> {
        self.sock.as_ref().map(AsRawFd::as_raw_fd)
    }

    fn ifindex(&self) -> Result<u32, OpenError> {
        // SAFETY: name is a valid NUL-terminated string.
        let idx = unsafe { libc::if_nametoindex(self.name.as_ptr()) };
        if idx == 0 {
            return Err(OpenError::NoInterface {
                iface: self.cfg.iface.clone(),
                source: io::Error::last_os_error(),
            });
        }
        Ok(idx)
    }

    fn open_socket(&self) -> Result<CanSocket, OpenError> {
        let idx = self.ifindex()?;
        let err = |source| OpenError::Socket {
            iface: self.cfg.iface.clone(),
            source,
        };
        let sock = CanSocket::open_iface(idx).map_err(err)?;
        sock.set_nonblocking(true).map_err(err)?;
        let (filters, n) = self.cfg.filters.kernel();
        // SAFETY: CanFilter is a repr(C) can_filter; the slice is what the option takes.
        unsafe {
            sock.set_socket_option_mult(libc::SOL_CAN_RAW, libc::CAN_RAW_FILTER, &filters[..n])
        }
        .map_err(err)?;
        let mask = err::TX_TIMEOUT
            | err::CONTROLLER
            | err::PROTOCOL
            | err::TRANSCEIVER
            | err::NO_ACK
            | err::BUS_OFF
            | err::BUS_ERROR
            | err::RESTARTED;
        sock.set_error_filter(mask).map_err(err)?;
        sock.set_recv_timestamp(true).map_err(err)?;
        sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RXQ_OVFL, 1)
            .map_err(err)?;
        if self.cfg.rcvbuf_bytes > 0 {
            let v = i32::try_from(self.cfg.rcvbuf_bytes).unwrap_or(i32::MAX);
            sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUF, v)
                .map_err(err)?;
        }
        Ok(sock)
    }

    /// Interface flags say up and running.
    fn iface_up(&self, sock: &CanSocket) -> bool {
        // SAFETY: ifreq is plain data; SIOCGIFFLAGS only reads ifr_name and writes ifr_flags.
        unsafe {
            let mut ifr: libc::ifreq = std::mem::zeroed();
            let name = self.name.as_bytes_with_nul();
            if name.len() > ifr.ifr_name.len() {
                return false;
            }
            for (d, s) in ifr.ifr_name.iter_mut().zip(name) {
                *d = *s as libc::c_char;
            }
            if libc::ioctl(sock.as_raw_fd(), libc::SIOCGIFFLAGS, &mut ifr) != 0 {
                return false;
            }
            let flags = i32::from(ifr.ifr_ifru.ifru_flags);
            flags & libc::IFF_UP != 0
        }
    }

    fn went_down(&mut self, errno: i32) -> BusEvent {
        self.sock = None;
        self.dropped_before = self.stats.rx_dropped;
        self.stats.downs += 1;
        self.last_attempt_ns = monotonic_ns();
        BusEvent::Down { errno }
    }

    fn try_reopen(&mut self, now_ns: u64) {
        let interval = u64::try_from(self.cfg.reopen_interval.as_nanos()).unwrap_or(u64::MAX);
        if now_ns.saturating_sub(self.last_attempt_ns) < interval {
            return;
        }
        self.last_attempt_ns = now_ns;
        if let Ok(sock) = self.open_socket()
            && self.iface_up(&sock)
        {
            self.sock = Some(sock);
            self.stats.reopens += 1;
            self.reopened = true;
        }
    }

    /// Hands every pending event to `on_event`, up to `max_frames_per_drain` frames, without
    /// blocking or allocating. Returns how many events were handed over.
    pub fn drain<F: FnMut(BusEvent)>(&mut self, mut on_event: F) -> usize {
        let mono = monotonic_ns();
        if self.sock.is_none() {
            self.try_reopen(mono);
        }
        let mut n = 0;
        if let Some(errno) = self.down_errno.take() {
            on_event(BusEvent::Down { errno });
            n += 1;
        }
        if std::mem::take(&mut self.reopened) {
            on_event(BusEvent::Reopened);
            n += 1;
        }
        // Kernel timestamps are CLOCK_REALTIME; shift them by the clocks' current offset, read
        // between two monotonic reads (the error is half the gap: microseconds at worst).
        let real = clock_ns(libc::CLOCK_REALTIME) as i128;
        let mono2 = monotonic_ns();
        let offset = real - (i128::from(mono) + i128::from(mono2)) / 2;
        let mut frames = 0;
        while frames < self.cfg.max_frames_per_drain {
            let Some(sock) = self.sock.as_ref() else {
                break;
            };
            let rx = match receive(sock.as_raw_fd()) {
                Ok(x) => x,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    let errno = errno_of(&e);
                    let ev = if is_gone(errno) {
                        self.went_down(errno)
                    } else {
                        BusEvent::ReadFailed { errno }
                    };
                    on_event(ev);
                    n += 1;
                    break;
                }
            };
            frames += 1;
            if let Some(dropped) = rx.dropped {
                self.stats.rx_dropped = self.dropped_before + u64::from(dropped);
            }
            let at = RxTime {
                mono_ns: rx
                    .stamp
                    .map(|t| (t as i128 - offset).clamp(0, u64::MAX as i128) as u64)
                    .unwrap_or(mono),
            };
            on_event(self.classify(&rx.frame, at));
            n += 1;
        }
        n
    }

    fn classify(&mut self, frame: &libc::can_frame, at: RxTime) -> BusEvent {
        let word = frame.can_id;
        let data = &frame.data[..usize::from(frame.can_dlc).min(8)];
        if word & CAN_ERR_FLAG != 0 {
            self.stats.rx_error_frames += 1;
            return BusEvent::Error {
                frame: ErrorFrame::parse(word, data),
                at,
            };
        }
        self.stats.rx_frames += 1;
        let id = (word & CAN_SFF_MASK) as u16;
        let raw = Frame::new(id, data).unwrap_or_default();
        let decoded = if word & CAN_EFF_FLAG != 0 {
            Err(DecodeError::ExtendedId)
        } else if word & CAN_RTR_FLAG != 0 {
            Err(DecodeError::RemoteFrame { id: u32::from(id) })
        } else {
            protocol::decode(u32::from(id), data)
        };
        match decoded {
            Ok(msg) => BusEvent::Message { msg, at },
            Err(error) => {
                self.stats.rx_invalid += 1;
                BusEvent::Invalid {
                    frame: raw,
                    error,
                    at,
                }
            }
        }
    }

    /// Encodes and sends one message without blocking or allocating.
    pub fn send(&mut self, msg: &Message) -> Result<(), SendError> {
        self.send_frame(&msg.encode())
    }

    /// Sends a raw frame (the simulator's babbling, tests' garbage) without blocking.
    pub fn send_frame(&mut self, frame: &Frame) -> Result<(), SendError> {
        let Some(sock) = self.sock.as_ref() else {
            self.stats.tx_dropped += 1;
            return Err(SendError::Down);
        };
        let id =
            socketcan::StandardId::new(frame.id & 0x7FF).unwrap_or(socketcan::StandardId::ZERO);
        let Some(f) = socketcan::CanDataFrame::new(id, frame.payload()) else {
            return Err(SendError::Io(libc::EINVAL));
        };
        match sock.write_frame(&f) {
            Ok(()) => {
                self.stats.tx_frames += 1;
                Ok(())
            }
            Err(e) => {
                self.stats.tx_dropped += 1;
                let errno = errno_of(&e);
                match errno {
                    libc::ENOBUFS | libc::EAGAIN => Err(SendError::QueueFull),
                    e if is_gone(e) => {
                        let _ = self.went_down(e);
                        self.down_errno = Some(e); // reported by the next drain
                        Err(SendError::Down)
                    }
                    e => Err(SendError::Io(e)),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_classify() {
        let f = ErrorFrame::parse(CAN_ERR_FLAG | err::BUS_OFF, &[0; 8]);
        assert!(f.bus_off() && !f.error_passive() && !f.restarted());
        let f = ErrorFrame::parse(
            CAN_ERR_FLAG | err::CONTROLLER | err::COUNTERS,
            &[0, err::CTRL_TX_PASSIVE, 0, 0, 0, 0, 130, 12],
        );
        assert!(f.error_passive() && !f.bus_off());
        assert_eq!((f.tx_errors, f.rx_errors), (130, 12));
        let f = ErrorFrame::parse(CAN_ERR_FLAG | err::RESTARTED, &[]);
        assert!(f.restarted());
    }

    #[test]
    fn kernel_filters_follow_the_config() {
        let (_, n) = Filters::DAEMON.kernel();
        assert_eq!(n, 3);
        let (_, n) = Filters::ALL.kernel();
        assert_eq!(n, 5);
    }
}
