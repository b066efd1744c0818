//! `softgait record`: the run as an MCAP file that opens in Foxglove. A process of its own, so
//! the daemon keeps its hardening (no new files, no IP): it subscribes to the pose service like
//! the daemon, reads every frame on the CAN bus from its own socket, and reads the control
//! socket's watch stream (the status each time it changes), whose changes become the run's
//! events.
//!
//! Three reader threads feed one bounded queue; the calling thread writes the file, so a slow
//! disk drops messages (counted, and said in the file and on stderr) instead of growing memory.
//! The file is written as `OUT.part` and renamed to `OUT` once its summary is written: `OUT`
//! is always a complete recording.
//!
//! | file | what |
//! |---|---|
//! | `cli.rs` | `softgait record`'s options |
//! | `writer.rs` | the MCAP file: topics, schemas' use, one method per message kind |
//! | `schemas.rs` | the channels' JSON schemas (Foxglove's where there is one) |
//! | `events.rs` | events from two status replies |

mod cli;
mod events;
mod schemas;
mod writer;

pub use cli::{RecordArgs, RecordCliError, run};
pub use events::{Event, changes, gait_text};
pub use writer::{Level, ROBOT_FRAME, Recording, TABLE_FRAME, WriteError, topic, wall_offset_ns};

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

use driver_can::bus::{Bus, BusConfig, BusEvent, Filters};
use driver_can::{Frame, Message};

use crate::pose::{Pose, PoseServiceConfig, PoseSubscriber, PoseValidation};
use crate::protocol::{StatusReply, parse_reply};

/// Items in flight between the readers and the writer: seconds of a busy bus.
const QUEUE: usize = 8192;

/// Every thread works in batches, this often: waking per pose or frame cost 190 µs a pose here
/// and 189 s of CPU in a 12-minute e2e run in the emulated guest (a syscall round per pose in
/// iceoryx2's listener, a futex per item), where batched it costs 30 µs and 15 s; the
/// subscriber's 16-sample buffer holds 0.5 s of a 30 Hz camera, the CAN socket's buffer (as large
/// as the kernel allows an unprivileged socket, [`CAN_RCVBUF`]) about 550 frames, the queue 8192
/// items. What overflows either buffer is counted and said.
const BATCH: Duration = Duration::from_millis(50);

/// The CAN socket's receive buffer asked for; the kernel caps it at twice `net.core.rmem_max`
/// (2 x 208 KiB by default, about 550 frames; the default buffer holds about 280).
const CAN_RCVBUF: usize = 1 << 20;

/// How late a pose may reach the recorder and still be recorded (the daemon's limit is 0.5 s).
const LATE_POSE: Duration = Duration::from_secs(60);

/// What to record, and from where.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The file, or a directory to create `softgait-YYYYMMDDTHHMMSSZ.mcap` in.
    pub out: PathBuf,
    /// The daemon's control socket; `None`: no status, no events.
    pub socket: Option<PathBuf>,
    /// The CAN interface; `None`: no frames.
    pub can: Option<String>,
    /// The pose service; `None`: no poses.
    pub pose: Option<PoseServiceConfig>,
    /// At most how often a status goes to `/status` (every one makes its events).
    pub status_interval: Duration,
    /// How long the watch stream may be silent (the daemon sends one a second) before the
    /// daemon counts as unreachable and the stream is opened again.
    pub status_timeout: Duration,
    /// Stop after this long (else at SIGINT/SIGTERM, `stop`).
    pub duration: Option<Duration>,
}

/// What was recorded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordSummary {
    pub path: PathBuf,
    pub poses: u64,
    pub can_frames: u64,
    pub events: u64,
    pub statuses: u64,
    /// Messages dropped because the writer fell behind.
    pub dropped: u64,
    /// Camera frames that never reached the recorder (gaps in the camera's sequence): dropped
    /// by the camera, or overwritten in the subscriber's buffer while the recorder stalled.
    pub camera_frames_lost: u64,
    /// CAN frames the kernel dropped before the recorder read them (its socket's buffer was full).
    pub can_frames_lost: u64,
}

/// Why recording failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path} already exists: name another file, or a directory to record into")]
    Exists { path: PathBuf },
    #[error("cannot create {path}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing {path} (the part written is left in {part})")]
    Write {
        path: PathBuf,
        part: PathBuf,
        source: WriteError,
    },
    #[error("cannot finish {path} (the part written is left in {part})")]
    Finish {
        path: PathBuf,
        part: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot open the CAN interface to record")]
    Can(#[from] driver_can::bus::OpenError),
    #[error("cannot subscribe to the pose service")]
    Pose(#[from] crate::pose::PoseError),
    #[error("nothing to record: no pose service, no CAN interface and no control socket")]
    Nothing,
}

/// One item from a reader.
enum Item {
    Pose(Pose),
    PoseRejected(String),
    Can {
        rx_ns: u64,
        frame: Frame,
        decoded: Result<Message, String>,
    },
    Status {
        at_ns: u64,
        raw: serde_json::Value,
        reply: Box<StatusReply>,
        /// Written to `/status` (at most every `--status-interval`); every status makes its
        /// events.
        keep: bool,
    },
    Note {
        at_ns: u64,
        level: Level,
        name: &'static str,
        message: String,
    },
}

impl Item {
    /// When it happened (CLOCK_MONOTONIC ns).
    fn stamp(&self) -> u64 {
        match self {
            Item::Pose(p) => p.capture_ns,
            Item::PoseRejected(_) => 0,
            Item::Can { rx_ns, .. } => *rx_ns,
            Item::Status { at_ns, .. } | Item::Note { at_ns, .. } => *at_ns,
        }
    }
}

/// A reader's end of the queue: never blocks, counts what did not fit.
#[derive(Clone)]
struct Offer {
    tx: SyncSender<Item>,
    dropped: Arc<AtomicU64>,
}

impl Offer {
    fn send(&self, item: Item) -> bool {
        match self.tx.try_send(item) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    }

    fn note(&self, level: Level, name: &'static str, message: String) -> bool {
        self.send(Item::Note {
            at_ns: now_ns(),
            level,
            name,
            message,
        })
    }
}

fn now_ns() -> u64 {
    crate::pose::monotonic_now_ns()
}

/// Records until `stop` is set or the duration has passed, then completes the file.
pub fn record(opts: &RecordOptions, stop: &AtomicBool) -> Result<RecordSummary, RecordError> {
    if opts.socket.is_none() && opts.can.is_none() && opts.pose.is_none() {
        return Err(RecordError::Nothing);
    }
    let path = output_path(&opts.out);
    if path.exists() {
        return Err(RecordError::Exists { path });
    }
    let part = part_path(&path);
    let (tx, rx) = sync_channel(QUEUE);
    let offer = Offer {
        tx,
        dropped: Arc::new(AtomicU64::new(0)),
    };
    let lost = Arc::new(Lost::default());
    let quit = Arc::new(AtomicBool::new(false));
    let mut readers = Vec::new();
    // The sources open before the file does: a wrong interface or service leaves no file.
    if let Some(iface) = &opts.can {
        let mut cfg = BusConfig::new(iface, Filters::ALL);
        cfg.rcvbuf_bytes = CAN_RCVBUF;
        let bus = Bus::open(cfg)?;
        let (o, q, l) = (offer.clone(), quit.clone(), lost.clone());
        readers.push(std::thread::spawn(move || can_reader(bus, &o, &l, &q)));
    }
    if let Some(cfg) = &opts.pose {
        // iceoryx2's ports stay on the thread that made them; it says whether they opened.
        let (ready_tx, ready_rx) = sync_channel(1);
        let (o, q, c, l) = (offer.clone(), quit.clone(), cfg.clone(), lost.clone());
        readers.push(std::thread::spawn(move || {
            pose_reader(&c, &ready_tx, &o, &l, &q)
        }));
        let opened = ready_rx.recv().unwrap_or_else(|_| {
            Err(crate::pose::PoseError::Iceoryx {
                what: "start the pose reader",
                service: cfg.service.clone(),
                detail: "its thread ended".into(),
            })
        });
        if let Err(e) = opened {
            quit.store(true, Ordering::Relaxed);
            for r in readers {
                let _ = r.join();
            }
            return Err(e.into());
        }
    }
    if let Some(socket) = &opts.socket {
        let (o, q, s) = (offer.clone(), quit.clone(), socket.clone());
        let (every, timeout) = (opts.status_interval, opts.status_timeout);
        readers.push(std::thread::spawn(move || {
            status_reader(&s, every, timeout, &o, &q)
        }));
    }
    let mut readers = Readers {
        handles: readers,
        quit,
        dropped: offer.dropped.clone(),
        lost,
    };
    drop(offer);
    let result = write_file(&path, &part, opts.duration, stop, &rx, &mut readers);
    // After a failed write too.
    readers.stop();
    result
}

/// Writes what the readers send into `part`, until told to stop, then finishes and renames it.
fn write_file(
    path: &Path,
    part: &Path,
    duration: Option<Duration>,
    stop: &AtomicBool,
    rx: &Receiver<Item>,
    readers: &mut Readers,
) -> Result<RecordSummary, RecordError> {
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(part)
        .map_err(|source| RecordError::Create {
            path: part.to_path_buf(),
            source,
        })?;
    let failed = |source: WriteError| RecordError::Write {
        path: path.to_path_buf(),
        part: part.to_path_buf(),
        source,
    };
    let mut rec =
        Recording::new(std::io::BufWriter::new(file), wall_offset_ns()).map_err(failed)?;
    let started = Instant::now();
    let mut last: Option<StatusReply> = None;
    // Refused poses are summed and written at most once a second: a camera that lost the
    // robot refuses every frame.
    let mut refused: Refused = (0, String::new(), Instant::now());
    let mut batch = Vec::with_capacity(QUEUE);
    rec.event(now_ns(), Level::Info, "record", "recording started")
        .map_err(failed)?;
    loop {
        let over = stop.load(Ordering::Relaxed) || duration.is_some_and(|d| started.elapsed() >= d);
        if over {
            // The readers stop; what they sent before that is still written.
            readers.stop();
        }
        // In time order within the batch: the kernel stamps a vcan frame when its sender sends
        // it, so two senders' frames can arrive a fraction of a millisecond out of order.
        batch.extend(rx.try_iter().take(QUEUE));
        batch.sort_by_key(Item::stamp);
        for item in batch.drain(..) {
            write_item(&mut rec, item, &mut last, &mut refused).map_err(failed)?;
        }
        if refused.0 > 0 && refused.2.elapsed() >= Duration::from_secs(1) {
            let text = format!("{} poses refused, the last: {}", refused.0, refused.1);
            rec.event(now_ns(), Level::Warning, "pose", &text)
                .map_err(failed)?;
            refused = (0, String::new(), Instant::now());
        }
        if over {
            break;
        }
        std::thread::sleep(BATCH);
    }
    if refused.0 > 0 {
        let text = format!("{} poses refused, the last: {}", refused.0, refused.1);
        rec.event(now_ns(), Level::Warning, "pose", &text)
            .map_err(failed)?;
    }
    let lost = readers.dropped.load(Ordering::Relaxed);
    if lost > 0 {
        let text = format!("{lost} messages dropped: the recorder fell behind");
        rec.event(now_ns(), Level::Warning, "record", &text)
            .map_err(failed)?;
    }
    rec.event(now_ns(), Level::Info, "record", "recording stopped")
        .map_err(failed)?;
    let counts = rec.counts;
    let out = rec.finish().map_err(failed)?;
    let finish = |source: std::io::Error| RecordError::Finish {
        path: path.to_path_buf(),
        part: part.to_path_buf(),
        source,
    };
    let file = out.into_inner().map_err(|e| finish(e.into_error()))?;
    file.sync_all().map_err(finish)?;
    std::fs::rename(part, path).map_err(finish)?;
    Ok(RecordSummary {
        path: path.to_path_buf(),
        poses: counts[0],
        can_frames: counts[2],
        events: counts[3],
        statuses: counts[4],
        dropped: lost,
        // The readers have stopped: the pose reader's last count is in.
        camera_frames_lost: readers.lost.camera_frames.load(Ordering::Relaxed),
        can_frames_lost: readers.lost.can_frames.load(Ordering::Relaxed),
    })
}

/// The reader threads, their stop flag, the queue's count of what did not fit and the pose
/// reader's count of camera frames lost.
struct Readers {
    handles: Vec<std::thread::JoinHandle<()>>,
    quit: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    lost: Arc<Lost>,
}

/// What the sources lost before the recorder read it, as their readers last counted it.
#[derive(Debug, Default)]
struct Lost {
    camera_frames: AtomicU64,
    can_frames: AtomicU64,
}

impl Readers {
    /// Tells them to stop and waits until they have (each within one batch).
    fn stop(&mut self) {
        self.quit.store(true, Ordering::Relaxed);
        for r in self.handles.drain(..) {
            let _ = r.join();
        }
    }
}

/// Refused poses since the last note: how many, the last reason, since when.
type Refused = (u64, String, Instant);

fn write_item<W: std::io::Write + std::io::Seek>(
    rec: &mut Recording<W>,
    item: Item,
    last: &mut Option<StatusReply>,
    refused: &mut Refused,
) -> Result<(), WriteError> {
    match item {
        Item::Pose(p) => rec.pose(&p),
        Item::PoseRejected(why) => {
            refused.0 += 1;
            refused.1 = why;
            Ok(())
        }
        Item::Can {
            rx_ns,
            frame,
            decoded,
        } => rec.can(rx_ns, &frame, decoded.as_ref().map_err(Clone::clone)),
        Item::Status {
            at_ns,
            raw,
            reply,
            keep,
        } => {
            if keep {
                rec.status(at_ns, &raw)?;
            }
            for e in changes(last.as_ref(), &reply) {
                rec.event(at_ns, e.level, "softgaitd", &e.message)?;
            }
            *last = Some(*reply);
            Ok(())
        }
        Item::Note {
            at_ns,
            level,
            name,
            message,
        } => rec.event(at_ns, level, name, &message),
    }
}

/// `out` itself, or a time-named file in it when it is a directory.
fn output_path(out: &Path) -> PathBuf {
    if out.is_dir() {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        out.join(format!("softgait-{}.mcap", utc_stamp(secs)))
    } else {
        out.to_path_buf()
    }
}

fn part_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".part");
    PathBuf::from(s)
}

/// `YYYYMMDDTHHMMSSZ` of Unix seconds (the civil-from-days algorithm of H. Hinnant).
fn utc_stamp(secs: u64) -> String {
    let days = i64::try_from(secs / 86_400).unwrap_or(0);
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

fn can_reader(mut bus: Bus, offer: &Offer, lost: &Lost, quit: &AtomicBool) {
    // Said at most once a second, as the camera's.
    let (mut said_lost, mut said_at) = (0, Instant::now());
    while !quit.load(Ordering::Relaxed) {
        // Down, the bus reopens on a drain at its own interval.
        std::thread::sleep(BATCH);
        let mut open = true;
        bus.drain(|ev| {
            let item = match ev {
                BusEvent::Message { msg, at } => Item::Can {
                    rx_ns: at.mono_ns,
                    // The decoder is exact (driver-can's round-trip tests), so the frame is
                    // the bytes that were on the bus.
                    frame: msg.encode(),
                    decoded: Ok(msg),
                },
                BusEvent::Invalid { frame, error, at } => Item::Can {
                    rx_ns: at.mono_ns,
                    frame,
                    decoded: Err(error.to_string()),
                },
                BusEvent::Error { frame, at } => Item::Note {
                    at_ns: at.mono_ns,
                    level: if frame.bus_off() {
                        Level::Error
                    } else {
                        Level::Warning
                    },
                    name: "can",
                    message: format!("CAN error frame: {frame:?}"),
                },
                BusEvent::Down { errno } => Item::Note {
                    at_ns: now_ns(),
                    level: Level::Error,
                    name: "can",
                    message: format!(
                        "CAN interface down: {}",
                        std::io::Error::from_raw_os_error(errno)
                    ),
                },
                BusEvent::Reopened => Item::Note {
                    at_ns: now_ns(),
                    level: Level::Info,
                    name: "can",
                    message: "CAN interface back".into(),
                },
                BusEvent::ReadFailed { errno } => Item::Note {
                    at_ns: now_ns(),
                    level: Level::Warning,
                    name: "can",
                    message: format!(
                        "CAN read failed: {}",
                        std::io::Error::from_raw_os_error(errno)
                    ),
                },
            };
            open &= offer.send(item);
        });
        let n = bus.stats().rx_dropped;
        lost.can_frames.store(n, Ordering::Relaxed);
        if n > said_lost && said_at.elapsed() >= Duration::from_secs(1) {
            open &= note_lost(offer, Source::Can, said_lost, n);
            (said_lost, said_at) = (n, Instant::now());
        }
        if !open {
            return;
        }
    }
    let n = bus.stats().rx_dropped;
    if n > said_lost {
        note_lost(offer, Source::Can, said_lost, n);
    }
}

fn pose_reader(
    cfg: &PoseServiceConfig,
    ready: &SyncSender<Result<(), crate::pose::PoseError>>,
    offer: &Offer,
    lost: &Lost,
    quit: &AtomicBool,
) {
    // What the daemon refuses this refuses too, with two exceptions: no speed check (the
    // recording shows the camera's poses, jumps included; a teleport is for the daemon to judge)
    // and no staleness within a minute: a pose the recorder takes late (it was descheduled, the
    // machine is loaded) is still the camera's frame, stamped with its capture time. Refusing
    // those lost 5 of 62 learned transitions' poses in a loaded CI guest.
    let validation = PoseValidation {
        max_speed: None,
        max_age: LATE_POSE,
        ..PoseValidation::default()
    };
    let mut sub = match PoseSubscriber::new(cfg, validation) {
        Ok(s) => {
            let _ = ready.send(Ok(()));
            s
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let mut failing = false;
    // Frames lost since the last note, said at most once a second (a camera that drops every
    // other frame would otherwise say so 20 times a second).
    let (mut said_lost, mut said_at) = (0, Instant::now());
    while !quit.load(Ordering::Relaxed) {
        std::thread::sleep(BATCH);
        let mut open = true;
        let drained = sub.drain(now_ns(), |r| {
            open &= offer.send(match r {
                Ok(p) => Item::Pose(p),
                Err(why) => Item::PoseRejected(why.to_string()),
            });
        });
        match drained {
            Err(e) if !failing => {
                failing = true;
                open &= offer.note(Level::Warning, "pose", format!("receiving poses: {e}"));
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
            Ok(_) => failing = false,
        }
        let n = sub.stats().frames_lost;
        lost.camera_frames.store(n, Ordering::Relaxed);
        if n > said_lost && said_at.elapsed() >= Duration::from_secs(1) {
            open &= note_lost(offer, Source::Camera, said_lost, n);
            (said_lost, said_at) = (n, Instant::now());
        }
        if !open {
            return;
        }
    }
    let n = sub.stats().frames_lost;
    lost.camera_frames.store(n, Ordering::Relaxed);
    if n > said_lost {
        note_lost(offer, Source::Camera, said_lost, n);
    }
}

/// Whose frames were lost.
#[derive(Debug, Clone, Copy)]
enum Source {
    Camera,
    Can,
}

/// Says the frames lost since `said` of `lost` in all.
fn note_lost(offer: &Offer, source: Source, said: u64, lost: u64) -> bool {
    let new = lost - said;
    let (name, text) = match source {
        Source::Camera => (
            "pose",
            format!("{new} camera frames lost (gaps in the camera's sequence), {lost} in all"),
        ),
        Source::Can => (
            "can",
            format!(
                "{new} CAN frames lost (the kernel dropped them: the recorder fell behind the \
                 bus), {lost} in all"
            ),
        ),
    };
    offer.note(Level::Warning, name, text)
}

/// The daemon's status from its watch stream: every status it publishes makes its events
/// (so no mode that lasted a fraction of a second is missed between two polls), and the
/// `/status` topic keeps one at most every `every`. A stream that cannot be opened or breaks
/// is said once, and opened again every 0.5 s (a daemon restarting comes back).
fn status_reader(
    socket: &Path,
    every: Duration,
    timeout: Duration,
    offer: &Offer,
    quit: &AtomicBool,
) {
    // Said once when the daemon becomes unreachable, once when it is back.
    let mut unreachable = false;
    let mut kept: Option<Instant> = None;
    while !quit.load(Ordering::Relaxed) {
        let ended = match crate::cli_control::Watch::open(socket, timeout) {
            Ok(mut watch) => read_watch(
                &mut watch,
                every,
                timeout,
                offer,
                quit,
                &mut kept,
                &mut unreachable,
            ),
            Err(e) => StreamEnd::Broken(e.to_string()),
        };
        match ended {
            StreamEnd::Quit => return,
            StreamEnd::Broken(why) => {
                if !unreachable {
                    unreachable = true;
                    if !offer.note(Level::Warning, "record", format!("no status: {why}")) {
                        return;
                    }
                }
                let until = Instant::now() + Duration::from_millis(500);
                while Instant::now() < until && !quit.load(Ordering::Relaxed) {
                    std::thread::sleep(BATCH);
                }
            }
        }
    }
}

/// Why [`read_watch`] returned.
enum StreamEnd {
    /// Told to stop, or the writer is gone.
    Quit,
    /// The stream closed, went silent for the timeout, or sent what is not a status.
    Broken(String),
}

/// Sends each status of the stream to the writer until it breaks or the recorder stops.
fn read_watch(
    watch: &mut crate::cli_control::Watch,
    every: Duration,
    timeout: Duration,
    offer: &Offer,
    quit: &AtomicBool,
    kept: &mut Option<Instant>,
    unreachable: &mut bool,
) -> StreamEnd {
    // The daemon sends at least once a second: silence for `timeout` is a stuck daemon.
    let mut last_line = Instant::now();
    while !quit.load(Ordering::Relaxed) {
        let bytes = match watch.next_line(BATCH) {
            Ok(Some(b)) => b,
            Ok(None) if last_line.elapsed() < timeout => continue,
            Ok(None) => {
                let s = timeout.as_secs_f64();
                return StreamEnd::Broken(format!("the watch stream said nothing for {s:.0} s"));
            }
            Err(e) => return StreamEnd::Broken(e.to_string()),
        };
        last_line = Instant::now();
        // A refusal (a daemon of another version) or garbage breaks the stream: the daemon may
        // be replaced.
        let reply = match parse_reply::<StatusReply>(&bytes) {
            Ok(r) => r,
            Err(e) => return StreamEnd::Broken(e.to_string()),
        };
        let mut raw = match serde_json::from_slice::<serde_json::Value>(&bytes) {
            Ok(v) => v,
            Err(e) => return StreamEnd::Broken(e.to_string()),
        };
        if *unreachable {
            *unreachable = false;
            offer.note(Level::Info, "record", "the daemon answers again".into());
        }
        if let Some(o) = raw.as_object_mut() {
            o.remove("ok");
            o.remove("version");
        }
        let keep = kept.is_none_or(|t| t.elapsed() >= every);
        if keep {
            *kept = Some(Instant::now());
        }
        let sent = offer.send(Item::Status {
            at_ns: now_ns(),
            raw,
            reply: Box::new(reply),
            keep,
        });
        if !sent {
            return StreamEnd::Quit;
        }
    }
    StreamEnd::Quit
}

#[cfg(test)]
mod tests;
