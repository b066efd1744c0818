//! Robot poses from the vision process, over iceoryx2 shared memory.
//!
//! The vision process (`softgait-vision`, Python) measures the robot's planar pose on the table
//! and publishes one [`Pose`] per camera frame on a publish-subscribe service (default
//! [`DEFAULT_SERVICE`]), then notifies an event service of the same name so a sleeping subscriber
//! can wake. The daemon's real-time loop calls [`PoseSubscriber::drain`] once per tick: it takes
//! every pending sample without blocking or allocating, validates it (NaN, out-of-order, stale,
//! teleporting) and hands each one to a callback. iceoryx2 does not report a publisher that died,
//! so [`PoseMonitor::check_publishers`] (on a normal-priority thread: it lists files) finds dead
//! nodes on the service and removes their stale resources; a restarted publisher then reconnects
//! by itself.
//!
//! The layout of [`Pose`] is the contract with Python (`vision-bridge/src/softgait_vision/pose.py`
//! mirrors it as a `ctypes.Structure`); iceoryx2 refuses to connect the two sides when the type
//! name, size or alignment differ, and the cross-language tests check every field offset.
//! The service settings ([`ServiceSettings::DEFAULT`]) are the other half of the contract:
//! whoever creates the service first fixes them, and an opener asking for more fails.

use core::time::Duration;
use std::path::{Path, PathBuf};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event as event_factory;
use iceoryx2::service::port_factory::publish_subscribe as pubsub_factory;

/// The publish-subscribe (and event) service the vision process publishes on by default.
pub const DEFAULT_SERVICE: &str = "softgait/pose";

/// The iceoryx2 type name of [`Pose`]; bump the version whenever the layout changes so that an
/// old publisher and a new subscriber refuse to connect instead of misreading each other.
pub const POSE_TYPE_NAME: &str = "softgait::PoseV1";

/// Bits of [`Pose::flags`].
pub mod flags {
    /// The robot was found in this frame; x, y, theta are meaningful. A camera that sees the
    /// table but not the robot still publishes (with this bit clear) so that "camera alive,
    /// robot lost" differs from "camera dead".
    pub const VALID: u32 = 1 << 0;
    /// The pose comes from a simulator (`softgait-vision sim`), not a real camera.
    pub const SIMULATED: u32 = 1 << 1;
}

/// One planar pose of the robot on the table, as seen by one camera frame.
///
/// Units: x and y in the table's length unit, the same unit as the reward table's dx, dy
/// (the camera's calibration decides it); theta in radians, counter-clockwise, in (-pi, pi].
/// Times are CLOCK_MONOTONIC nanoseconds (Python's `time.monotonic_ns()`), one clock for the
/// whole system, so ages and latencies are plain differences.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("softgait::PoseV1")]
pub struct Pose {
    /// When the frame was captured (CLOCK_MONOTONIC ns).
    pub capture_ns: u64,
    /// When the publisher sent the sample (CLOCK_MONOTONIC ns); publish - capture is the
    /// vision pipeline's own latency, receive - publish the transport's.
    pub publish_ns: u64,
    /// Per-publisher frame counter, +1 per published frame; a gap means frames were lost, a
    /// decrease means the publisher restarted.
    pub sequence: u64,
    /// Position on the table.
    pub x: f64,
    /// Position on the table.
    pub y: f64,
    /// Heading in radians.
    pub theta: f64,
    /// Confidence in [0, 1]; 0 when the robot was not found.
    pub quality: f32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Which camera or tracker produced the pose (a user-chosen number).
    pub source_id: u32,
    /// Zero; keeps the size a multiple of 8 with no implicit padding.
    pub reserved: u32,
}

impl Pose {
    /// Whether [`flags::VALID`] is set.
    pub fn is_valid(&self) -> bool {
        self.flags & flags::VALID != 0
    }

    /// theta in degrees, the unit of the reward table's dtheta.
    pub fn theta_degrees(&self) -> f64 {
        self.theta.to_degrees()
    }
}

/// Byte offsets and sizes of [`Pose`], for the cross-language layout test.
pub fn pose_layout() -> [(&'static str, usize, usize); 10] {
    use core::mem::{offset_of, size_of};
    [
        ("capture_ns", offset_of!(Pose, capture_ns), size_of::<u64>()),
        ("publish_ns", offset_of!(Pose, publish_ns), size_of::<u64>()),
        ("sequence", offset_of!(Pose, sequence), size_of::<u64>()),
        ("x", offset_of!(Pose, x), size_of::<f64>()),
        ("y", offset_of!(Pose, y), size_of::<f64>()),
        ("theta", offset_of!(Pose, theta), size_of::<f64>()),
        ("quality", offset_of!(Pose, quality), size_of::<f32>()),
        ("flags", offset_of!(Pose, flags), size_of::<u32>()),
        ("source_id", offset_of!(Pose, source_id), size_of::<u32>()),
        ("reserved", offset_of!(Pose, reserved), size_of::<u32>()),
    ]
}

/// The service's settings; Python uses the same numbers (`softgait_vision.pose.SERVICE_SETTINGS`).
/// iceoryx2's defaults (2 publishers, a buffer of 2) are too small: a restarted camera needs a
/// second publisher slot until the dead one is cleaned up, and a 16-sample buffer rides out a
/// daemon tick of up to 16 camera frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServiceSettings {
    /// Samples a subscriber can hold before the oldest is overwritten.
    pub subscriber_max_buffer_size: usize,
    /// Samples a late subscriber receives on connecting.
    pub history_size: usize,
    /// Publishers at once (a camera, a restarted camera, a second camera).
    pub max_publishers: usize,
    /// Subscribers at once (the daemon, `softgait-vision echo`, tests).
    pub max_subscribers: usize,
    /// Nodes on the service.
    pub max_nodes: usize,
    /// Notifiers on the event service (one per publisher).
    pub max_notifiers: usize,
    /// Listeners on the event service (one per subscriber).
    pub max_listeners: usize,
}

impl ServiceSettings {
    /// The settings both sides use.
    pub const DEFAULT: Self = Self {
        subscriber_max_buffer_size: 16,
        history_size: 1,
        max_publishers: 4,
        max_subscribers: 8,
        max_nodes: 16,
        max_notifiers: 4,
        max_listeners: 8,
    };
}

/// Where to find the pose service.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseServiceConfig {
    /// Service name (publish-subscribe and event share it).
    pub service: String,
    /// iceoryx2 config file. `None` uses iceoryx2's lookup, which depends on the current
    /// directory ($PWD/config, ~/.config, /etc): pass one explicitly on both sides in production.
    pub iceoryx2_config: Option<PathBuf>,
    /// The node's name, shown by `iox2 node list`.
    pub node_name: String,
}

impl Default for PoseServiceConfig {
    fn default() -> Self {
        Self {
            service: DEFAULT_SERVICE.to_string(),
            iceoryx2_config: None,
            node_name: "softgaitd".to_string(),
        }
    }
}

/// The default [`PoseValidation::max_abs_position`]: a million length units (a kilometre in mm).
pub const MAX_ABS_POSITION: f64 = 1e6;

/// What the subscriber accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseValidation {
    /// A pose captured longer ago than this is stale.
    pub max_age: Duration,
    /// A capture time this far in the future means the publisher uses another clock.
    pub max_future: Duration,
    /// Faster than this (table units per second) between two accepted poses is a teleport:
    /// an outlier. `None` disables the check.
    pub max_speed: Option<f64>,
    /// After this many teleports in a row the next pose is accepted as a new anchor, so that one
    /// accepted outlier cannot lock out every true pose after it (the robot was carried, the
    /// camera moved). Only a run that agrees with itself counts (each pose within `max_speed` of
    /// the run's previous one), and only once it has lasted `max_age` with no pose agreeing with
    /// the anchor: a second publisher cannot re-anchor while the real camera is live, and poses
    /// jumping about (0, 1e300, 0, ...) never do.
    pub reanchor_after: u32,
    /// |x| or |y| beyond this (table units) is no place on any table: rejected as malformed
    /// before any other check, so such a pose can neither anchor nor be learned from.
    pub max_abs_position: f64,
}

impl Default for PoseValidation {
    fn default() -> Self {
        Self {
            max_age: Duration::from_millis(500),
            max_future: Duration::from_millis(5),
            max_speed: None,
            reanchor_after: 3,
            max_abs_position: MAX_ABS_POSITION,
        }
    }
}

/// Why a received pose was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PoseRejection {
    /// x, y, theta or quality is NaN or infinite.
    #[error("pose field {field} is not finite")]
    NonFinite {
        /// The offending field.
        field: &'static str,
    },
    /// x or y beyond [`PoseValidation::max_abs_position`].
    #[error("pose field {field} = {value} is beyond any table")]
    OutOfRange {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// quality outside [0, 1].
    #[error("pose quality {quality} is outside [0, 1]")]
    QualityOutOfRange {
        /// The offending value.
        quality: f32,
    },
    /// The camera saw no robot in this frame ([`flags::VALID`] clear).
    #[error("the camera did not find the robot in frame {sequence}")]
    NotDetected {
        /// The frame.
        sequence: u64,
    },
    /// Captured no later than a pose already received.
    #[error("pose captured at {capture_ns} ns is not after the previous one at {previous_ns} ns")]
    NonMonotonic {
        /// This pose's capture time.
        capture_ns: u64,
        /// The newest capture time seen before.
        previous_ns: u64,
    },
    /// Captured in the future: the publisher does not use CLOCK_MONOTONIC.
    #[error("pose captured {ahead_ns} ns in the future (publisher on another clock?)")]
    FromFuture {
        /// How far ahead.
        ahead_ns: u64,
    },
    /// Older than [`PoseValidation::max_age`].
    #[error("pose is {age_ns} ns old")]
    Stale {
        /// Its age when drained.
        age_ns: u64,
    },
    /// Moved faster than [`PoseValidation::max_speed`] since the last accepted pose.
    #[error("pose jumped at {speed} units/s since the last accepted pose")]
    Teleport {
        /// The implied speed.
        speed: f64,
    },
    /// From another source than the camera whose poses are being taken, while that camera is
    /// live (its last pose accepted within [`PoseValidation::max_age`]): a second publisher on
    /// the service. Its poses may be plausible (near the robot, slow enough), so content checks
    /// alone cannot keep them out of the arcs' start and end poses.
    #[error("pose from source {source_id} while source {tracked} is live")]
    OtherSource {
        /// The pose's `source_id`.
        source_id: u32,
        /// The source whose poses are being taken.
        tracked: u32,
    },
}

/// Counters since the subscriber was created. Plain integers: the loop owns them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PoseStats {
    /// Samples taken from iceoryx2.
    pub received: u64,
    /// Samples handed on as valid poses.
    pub accepted: u64,
    /// [`PoseRejection::NonFinite`] and [`PoseRejection::QualityOutOfRange`].
    pub malformed: u64,
    /// [`PoseRejection::NotDetected`].
    pub not_detected: u64,
    /// [`PoseRejection::NonMonotonic`].
    pub non_monotonic: u64,
    /// [`PoseRejection::FromFuture`].
    pub from_future: u64,
    /// [`PoseRejection::Stale`].
    pub stale: u64,
    /// [`PoseRejection::Teleport`].
    pub teleports: u64,
    /// [`PoseRejection::OtherSource`].
    pub other_source: u64,
    /// Teleport runs ended by accepting a new anchor.
    pub reanchors: u64,
    /// Frames missing from the sequence (camera dropouts or subscriber buffer overflow).
    pub frames_lost: u64,
    /// Times the sequence number went backwards (publisher restarted).
    pub publisher_restarts: u64,
    /// Dead nodes removed from the service by [`PoseSubscriber::check_publishers`].
    pub dead_nodes_removed: u64,
    /// iceoryx2 receive failures swallowed by [`PoseSubscriber::latest`].
    pub receive_errors: u64,
}

/// What one [`PoseSubscriber::drain`] call did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DrainSummary {
    /// Samples taken.
    pub received: u32,
    /// Of which valid.
    pub accepted: u32,
    /// The newest valid pose of this call.
    pub latest: Option<Pose>,
}

/// The publishers on the service, as found by [`PoseSubscriber::check_publishers`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PublisherHealth {
    /// Publishers whose node is alive.
    pub alive_publishers: usize,
    /// Publishers whose process died (before cleanup).
    pub dead_publishers: usize,
    /// Dead nodes (publishers or subscribers) removed from the service now.
    pub dead_nodes_removed: u64,
    /// Dead nodes that could not be removed (another user's, or being cleaned elsewhere).
    pub failed_cleanups: u64,
}

/// One node with publishers on the pose service (a camera process), as
/// [`PoseMonitor::check_publisher_nodes`] found it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PublisherNode {
    /// iceoryx2's unique node id: a restarted camera is a new node.
    pub id: u128,
    /// The node's name ("" when its details could not be read).
    pub name: String,
    pub publishers: usize,
    /// false: its process died (the node's resources are removed by this check).
    pub alive: bool,
}

impl PublisherNode {
    fn of(view: &impl NodeView, publishers: usize, alive: bool) -> PublisherNode {
        PublisherNode {
            id: view.id().value(),
            name: view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string())
                .unwrap_or_default(),
            publishers,
            alive,
        }
    }
}

/// Setting up or using the pose service failed.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    /// The service name is not a valid iceoryx2 service name.
    #[error("invalid pose service name {name:?}: {detail}")]
    ServiceName {
        /// The name given.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid iceoryx2 node name {name:?}: {detail}")]
    NodeName {
        /// The name given.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The iceoryx2 config file cannot be used.
    #[error("cannot load iceoryx2 config {path}: {detail}")]
    Config {
        /// The file.
        path: PathBuf,
        /// iceoryx2's reason.
        detail: String,
    },
    /// An iceoryx2 call failed; `what` names the step.
    #[error("iceoryx2: cannot {what} on service {service:?}: {detail}")]
    Iceoryx {
        /// The step that failed.
        what: &'static str,
        /// The service.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
}

fn iox_error(what: &'static str, service: &str, e: impl core::fmt::Debug) -> PoseError {
    PoseError::Iceoryx {
        what,
        service: service.to_string(),
        detail: format!("{e:?}"),
    }
}

/// The current CLOCK_MONOTONIC time in nanoseconds, the clock of [`Pose::capture_ns`].
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        // CLOCK_MONOTONIC cannot fail on Linux; 0 makes every pose look stale rather than panic.
        return 0;
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// The node and the two services, opened (or created) with [`ServiceSettings::DEFAULT`].
struct PoseService {
    node: Node<ipc::Service>,
    pubsub: pubsub_factory::PortFactory<ipc::Service, Pose, ()>,
    event: event_factory::PortFactory<ipc::Service>,
    service: String,
}

fn load_iceoryx2_config(path: &Path) -> Result<Config, PoseError> {
    let config_error = |detail: String| PoseError::Config {
        path: path.to_path_buf(),
        detail,
    };
    if !path.is_file() {
        return Err(config_error("no such file".to_string()));
    }
    let text = path
        .to_str()
        .ok_or_else(|| config_error("the path is not UTF-8".to_string()))?;
    let file_path = FilePath::new(text.as_bytes()).map_err(|e| config_error(format!("{e:?}")))?;
    Config::from_file(&file_path).map_err(|e| config_error(format!("{e:?}")))
}

impl PoseService {
    fn check_publishers(&self) -> Result<PublisherHealth, PoseError> {
        self.check_publisher_nodes(|_| {})
    }

    /// [`PoseService::check_publishers`], handing each node with publishers to `each` first.
    fn check_publisher_nodes(
        &self,
        mut each: impl FnMut(PublisherNode),
    ) -> Result<PublisherHealth, PoseError> {
        let mut health = PublisherHealth::default();
        let dynamic = self.pubsub.dynamic_config();
        let publishers_of = |node_id: &UniqueNodeId| {
            let mut count = 0;
            dynamic.list_publishers(|details| {
                if details.node_id == *node_id {
                    count += 1;
                }
                CallbackProgression::Continue
            });
            count
        };
        let mut dead_nodes = 0;
        self.pubsub
            .nodes(|state| {
                match state {
                    NodeState::Alive(view) => {
                        let n = publishers_of(view.id());
                        health.alive_publishers += n;
                        if n > 0 {
                            each(PublisherNode::of(&view, n, true));
                        }
                    }
                    NodeState::Dead(view) => {
                        dead_nodes += 1;
                        let n = publishers_of(view.id());
                        health.dead_publishers += n;
                        if n > 0 {
                            each(PublisherNode::of(&view, n, false));
                        }
                    }
                    NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
                }
                CallbackProgression::Continue
            })
            .map_err(|e| iox_error("list the nodes", &self.service, e))?;
        if dead_nodes > 0 {
            let cleanup = self.pubsub.try_cleanup_dead_nodes();
            let event_cleanup = self.event.try_cleanup_dead_nodes();
            health.dead_nodes_removed = cleanup.cleanups + event_cleanup.cleanups;
            health.failed_cleanups = cleanup.failed_cleanups + event_cleanup.failed_cleanups;
        }
        Ok(health)
    }

    fn open(config: &PoseServiceConfig) -> Result<Self, PoseError> {
        let settings = ServiceSettings::DEFAULT;
        let service = config.service.as_str();
        let service_name = ServiceName::new(service).map_err(|e| PoseError::ServiceName {
            name: service.to_string(),
            detail: format!("{e:?}"),
        })?;
        let node_name = NodeName::new(&config.node_name).map_err(|e| PoseError::NodeName {
            name: config.node_name.clone(),
            detail: format!("{e:?}"),
        })?;
        // Disabled: iceoryx2's own SIGTERM/SIGINT handler would replace the daemon's and
        // swallow SIGTERM (see shared/notes/iceoryx2.md).
        let mut builder = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled);
        if let Some(path) = &config.iceoryx2_config {
            let iox_config = load_iceoryx2_config(path)?;
            builder = builder.config(&iox_config);
        }
        let node = builder
            .create::<ipc::Service>()
            .map_err(|e| iox_error("create a node", service, e))?;
        let pubsub = node
            .service_builder(&service_name)
            .publish_subscribe::<Pose>()
            .subscriber_max_buffer_size(settings.subscriber_max_buffer_size)
            .history_size(settings.history_size)
            .max_publishers(settings.max_publishers)
            .max_subscribers(settings.max_subscribers)
            .max_nodes(settings.max_nodes)
            .open_or_create()
            .map_err(|e| iox_error("open the publish-subscribe service", service, e))?;
        let event = node
            .service_builder(&service_name)
            .event()
            .max_notifiers(settings.max_notifiers)
            .max_listeners(settings.max_listeners)
            .max_nodes(settings.max_nodes)
            .open_or_create()
            .map_err(|e| iox_error("open the event service", service, e))?;
        Ok(Self {
            node,
            pubsub,
            event,
            service: service.to_string(),
        })
    }
}

/// Receives poses: the daemon's end of the pose service.
///
/// Not `Send` (iceoryx2's ipc ports are single-threaded): create it on the thread that drains it.
pub struct PoseSubscriber {
    service: PoseService,
    subscriber: Subscriber<ipc::Service, Pose, ()>,
    listener: Listener<ipc::Service>,
    validation: PoseValidation,
    stats: PoseStats,
    /// Newest capture time of an accepted pose or a no-robot frame, for the monotonicity check.
    newest_capture_ns: Option<u64>,
    last_sequence: Option<u64>,
    last_accepted: Option<Pose>,
    /// The run of teleports that may become a new anchor: its length, its first capture time
    /// and its newest pose.
    teleport_run: u32,
    run_since_ns: u64,
    run_last: Option<Pose>,
}

impl PoseSubscriber {
    /// Opens (or creates) the service and connects a subscriber and a wake-up listener.
    pub fn new(config: &PoseServiceConfig, validation: PoseValidation) -> Result<Self, PoseError> {
        let service = PoseService::open(config)?;
        let subscriber = service
            .pubsub
            .subscriber_builder()
            .buffer_size(ServiceSettings::DEFAULT.subscriber_max_buffer_size)
            .create()
            .map_err(|e| iox_error("create a subscriber", &service.service, e))?;
        let listener = service
            .event
            .listener_builder()
            .create()
            .map_err(|e| iox_error("create a listener", &service.service, e))?;
        Ok(Self {
            service,
            subscriber,
            listener,
            validation,
            stats: PoseStats::default(),
            newest_capture_ns: None,
            last_sequence: None,
            last_accepted: None,
            teleport_run: 0,
            run_since_ns: 0,
            run_last: None,
        })
    }

    /// Takes every pending sample without blocking and calls `on_pose` for each, in order, with
    /// the pose or the reason it was rejected. `now_ns` is the caller's CLOCK_MONOTONIC time
    /// (the loop's tick time). No allocation per sample; the one exception is the first drain
    /// after a new publisher appears, in which iceoryx2 maps its data segment (daemon/tests/
    /// pose_alloc.rs measured 37 allocations once, then none).
    pub fn drain<F: FnMut(Result<Pose, PoseRejection>)>(
        &mut self,
        now_ns: u64,
        mut on_pose: F,
    ) -> Result<DrainSummary, PoseError> {
        let mut summary = DrainSummary::default();
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(sample)) => sample,
                Ok(None) => break,
                Err(e) => return Err(iox_error("receive a pose", &self.service.service, e)),
            };
            let pose = *sample.payload();
            drop(sample);
            summary.received += 1;
            let verdict = self.validate(&pose, now_ns);
            if verdict.is_ok() {
                summary.accepted += 1;
                summary.latest = Some(pose);
            }
            on_pose(verdict);
        }
        // Wake-ups pile up in the listener while nobody waits; empty it so that `wait` means
        // "a new pose since the last drain".
        let _ = self.listener.try_wait(|_| {});
        Ok(summary)
    }

    /// The real-time loop's one call per tick: drains every pending sample (see [`Self::drain`];
    /// rejections are counted in [`Self::stats`]) and returns the newest accepted pose if it is
    /// not older than [`PoseValidation::max_age`] at `now_ns`, so a camera that went quiet yields
    /// `None` (vision lost) instead of an old pose. A receive error is counted, not returned.
    pub fn latest(&mut self, now_ns: u64) -> Option<Pose> {
        if self.drain(now_ns, |_| {}).is_err() {
            self.stats.receive_errors += 1;
        }
        let pose = self.last_accepted?;
        let age_ns = now_ns.saturating_sub(pose.capture_ns);
        (age_ns <= duration_ns(self.validation.max_age)).then_some(pose)
    }

    /// Blocks until a publisher signals a new pose or `timeout` passes; true when woken.
    /// For processes that sleep between poses (the daemon's loop drains on its own clock).
    pub fn wait(&self, timeout: Duration) -> Result<bool, PoseError> {
        let woken = self
            .listener
            .timed_wait(|_| {}, timeout)
            .map_err(|e| iox_error("wait for a pose", &self.service.service, e))?;
        Ok(woken > 0)
    }

    fn validate(&mut self, pose: &Pose, now_ns: u64) -> Result<Pose, PoseRejection> {
        self.stats.received += 1;
        let verdict = self.check(pose, now_ns);
        match verdict {
            Ok(_) => self.stats.accepted += 1,
            Err(
                PoseRejection::NonFinite { .. }
                | PoseRejection::OutOfRange { .. }
                | PoseRejection::QualityOutOfRange { .. },
            ) => self.stats.malformed += 1,
            Err(PoseRejection::NotDetected { .. }) => self.stats.not_detected += 1,
            Err(PoseRejection::NonMonotonic { .. }) => self.stats.non_monotonic += 1,
            Err(PoseRejection::FromFuture { .. }) => self.stats.from_future += 1,
            Err(PoseRejection::Stale { .. }) => self.stats.stale += 1,
            Err(PoseRejection::Teleport { .. }) => self.stats.teleports += 1,
            Err(PoseRejection::OtherSource { .. }) => self.stats.other_source += 1,
        }
        verdict
    }

    fn check(&mut self, pose: &Pose, now_ns: u64) -> Result<Pose, PoseRejection> {
        // Every sample of the tracked source is a frame, whatever its content: count lost frames
        // first. A sequence that goes back while capture time goes on is a restarted publisher;
        // one that goes back with the capture time is an out-of-order duplicate, rejected below.
        // The camera whose poses are being taken, while it is live (judged on the drain's clock:
        // a second publisher sets its own capture times).
        let tracked = self
            .last_accepted
            .filter(|last| {
                now_ns.saturating_sub(last.capture_ns) <= duration_ns(self.validation.max_age)
            })
            .map(|last| last.source_id);
        let other_source = tracked.filter(|&t| t != pose.source_id);
        // A second publisher's sequence is not the camera's.
        if other_source.is_none() {
            let later = self.newest_capture_ns.is_none_or(|t| pose.capture_ns > t);
            match self.last_sequence {
                Some(last) if pose.sequence > last => {
                    self.stats.frames_lost += pose.sequence - last - 1;
                    self.last_sequence = Some(pose.sequence);
                }
                Some(_) if later => {
                    self.stats.publisher_restarts += 1;
                    self.last_sequence = Some(pose.sequence);
                }
                Some(_) => {}
                None => self.last_sequence = Some(pose.sequence),
            }
        }
        for (field, value) in [("x", pose.x), ("y", pose.y), ("theta", pose.theta)] {
            if !value.is_finite() {
                return Err(PoseRejection::NonFinite { field });
            }
        }
        if !pose.quality.is_finite() {
            return Err(PoseRejection::NonFinite { field: "quality" });
        }
        for (field, value) in [("x", pose.x), ("y", pose.y)] {
            if value.abs() > self.validation.max_abs_position {
                return Err(PoseRejection::OutOfRange { field, value });
            }
        }
        if !(0.0..=1.0).contains(&pose.quality) {
            return Err(PoseRejection::QualityOutOfRange {
                quality: pose.quality,
            });
        }
        // Malformed poses are counted as such whoever sent them; anything else from a second
        // source stops here, before it can move the order, the teleport run or the anchor on.
        if let Some(tracked) = other_source {
            return Err(PoseRejection::OtherSource {
                source_id: pose.source_id,
                tracked,
            });
        }
        if let Some(previous_ns) = self.newest_capture_ns
            && pose.capture_ns <= previous_ns
        {
            return Err(PoseRejection::NonMonotonic {
                capture_ns: pose.capture_ns,
                previous_ns,
            });
        }
        let ahead_ns = pose.capture_ns.saturating_sub(now_ns);
        if ahead_ns > duration_ns(self.validation.max_future) {
            return Err(PoseRejection::FromFuture { ahead_ns });
        }
        if !pose.is_valid() {
            self.newest_capture_ns = Some(pose.capture_ns);
            return Err(PoseRejection::NotDetected {
                sequence: pose.sequence,
            });
        }
        let age_ns = now_ns.saturating_sub(pose.capture_ns);
        if age_ns > duration_ns(self.validation.max_age) {
            return Err(PoseRejection::Stale { age_ns });
        }
        if let (Some(max_speed), Some(last)) = (self.validation.max_speed, self.last_accepted) {
            let speed = speed_between(&last, pose);
            if speed > max_speed {
                let follows_run = self
                    .run_last
                    .is_some_and(|r| speed_between(&r, pose) <= max_speed);
                if follows_run {
                    self.teleport_run += 1;
                } else {
                    self.teleport_run = 1;
                    self.run_since_ns = pose.capture_ns;
                }
                self.run_last = Some(*pose);
                let lasted_ns = pose.capture_ns - self.run_since_ns;
                if self.teleport_run <= self.validation.reanchor_after
                    || lasted_ns < duration_ns(self.validation.max_age)
                {
                    return Err(PoseRejection::Teleport { speed });
                }
                self.stats.reanchors += 1;
            }
        }
        // Only a pose taken (or a frame that saw no robot) moves the order on: a stale or
        // teleporting one from a second publisher must not make the camera's next frame look
        // out of order.
        self.newest_capture_ns = Some(pose.capture_ns);
        self.teleport_run = 0;
        self.run_last = None;
        self.last_accepted = Some(*pose);
        Ok(*pose)
    }

    /// Counters since creation.
    pub fn stats(&self) -> &PoseStats {
        &self.stats
    }

    /// The newest accepted pose.
    pub fn last_accepted(&self) -> Option<&Pose> {
        self.last_accepted.as_ref()
    }

    /// Finds the service's publishers and whether their processes live, and removes the stale
    /// resources of dead nodes (iceoryx2 never reports a publisher that was killed: its samples
    /// just stop). Lists files under /dev/shm and /tmp/iceoryx2: call it from a normal-priority
    /// thread or every second or so, not from the real-time tick.
    pub fn check_publishers(&mut self) -> Result<PublisherHealth, PoseError> {
        let health = self.service.check_publishers()?;
        self.stats.dead_nodes_removed += health.dead_nodes_removed;
        Ok(health)
    }

    /// Publishers connected right now, as iceoryx2 counts them (dead ones included until cleaned).
    pub fn publisher_count(&self) -> usize {
        self.service.pubsub.dynamic_config().number_of_publishers()
    }

    /// The iceoryx2 node (for its id or config).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.service.node
    }
}

/// Watches the pose service's publishers from a thread other than the real-time one: iceoryx2
/// never reports a publisher that was killed (its samples just stop), so this finds dead nodes
/// and removes their stale resources. It has no subscriber port, so it takes no samples.
pub struct PoseMonitor {
    service: PoseService,
}

impl PoseMonitor {
    /// Opens (or creates) the service with its own node.
    pub fn new(config: &PoseServiceConfig) -> Result<Self, PoseError> {
        Ok(Self {
            service: PoseService::open(config)?,
        })
    }

    /// See [`PoseSubscriber::check_publishers`]. Lists files under /dev/shm and /tmp/iceoryx2:
    /// call it every second or so from a normal-priority thread.
    pub fn check_publishers(&self) -> Result<PublisherHealth, PoseError> {
        self.service.check_publishers()
    }

    /// [`PoseMonitor::check_publishers`], also handing each node with publishers (alive or
    /// dead) to `each`: counts alone cannot tell a camera that died and was replaced between
    /// two checks from one that lived on.
    pub fn check_publisher_nodes(
        &self,
        each: impl FnMut(PublisherNode),
    ) -> Result<PublisherHealth, PoseError> {
        self.service.check_publisher_nodes(each)
    }

    /// Publishers connected right now, as iceoryx2 counts them (dead ones included until cleaned).
    pub fn publisher_count(&self) -> usize {
        self.service.pubsub.dynamic_config().number_of_publishers()
    }
}

/// Table units per second from `a` to `b` (`b` captured later). Positions far apart give a huge
/// finite speed or infinity, both of which fail any speed check.
fn speed_between(a: &Pose, b: &Pose) -> f64 {
    let dt = b.capture_ns.saturating_sub(a.capture_ns) as f64 * 1e-9;
    (b.x - a.x).hypot(b.y - a.y) / dt
}

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Publishes poses from Rust: the mirror of Python's `PosePublisher`, for tests of the daemon and
/// for the Rust-to-Python direction of the layout test.
pub struct PosePublisher {
    service: PoseService,
    publisher: Publisher<ipc::Service, Pose, ()>,
    notifier: Notifier<ipc::Service>,
    sequence: u64,
}

impl PosePublisher {
    /// Opens (or creates) the service and connects a publisher and a notifier.
    pub fn new(config: &PoseServiceConfig) -> Result<Self, PoseError> {
        let service = PoseService::open(config)?;
        let publisher = service
            .pubsub
            .publisher_builder()
            .create()
            .map_err(|e| iox_error("create a publisher", &service.service, e))?;
        let notifier = service
            .event
            .notifier_builder()
            .create()
            .map_err(|e| iox_error("create a notifier", &service.service, e))?;
        Ok(Self {
            service,
            publisher,
            notifier,
            sequence: 0,
        })
    }

    /// Publishes a pose captured at `capture_ns`; fills in sequence and publish time.
    #[allow(clippy::too_many_arguments)]
    pub fn publish(
        &mut self,
        capture_ns: u64,
        x: f64,
        y: f64,
        theta: f64,
        quality: f32,
        flags: u32,
        source_id: u32,
    ) -> Result<Pose, PoseError> {
        let service = &self.service.service;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| iox_error("loan a sample", service, e))?;
        let pose = Pose {
            capture_ns,
            publish_ns: monotonic_now_ns(),
            sequence: self.sequence,
            x,
            y,
            theta,
            quality,
            flags,
            source_id,
            reserved: 0,
        };
        sample
            .write_payload(pose)
            .send()
            .map_err(|e| iox_error("send a pose", service, e))?;
        self.notifier
            .notify()
            .map_err(|e| iox_error("notify the subscribers", service, e))?;
        self.sequence += 1;
        Ok(pose)
    }

    /// Subscribers connected right now.
    pub fn subscriber_count(&self) -> usize {
        self.service.pubsub.dynamic_config().number_of_subscribers()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(capture_ns: u64, sequence: u64, x: f64) -> Pose {
        Pose {
            capture_ns,
            publish_ns: capture_ns,
            sequence,
            x,
            y: 0.0,
            theta: 0.0,
            quality: 1.0,
            flags: flags::VALID,
            source_id: 0,
            reserved: 0,
        }
    }

    fn unique_service(tag: &str) -> PoseServiceConfig {
        PoseServiceConfig {
            service: format!("softgait/test/{tag}/{}", std::process::id()),
            iceoryx2_config: None,
            node_name: "pose-test".to_string(),
        }
    }

    #[test]
    fn layout_has_no_implicit_padding() {
        let layout = pose_layout();
        let mut end = 0;
        for (name, offset, size) in layout {
            assert_eq!(offset, end, "field {name} does not follow the previous one");
            end = offset + size;
        }
        assert_eq!(end, core::mem::size_of::<Pose>());
        assert_eq!(core::mem::size_of::<Pose>(), 64);
        assert_eq!(
            unsafe { <Pose as ZeroCopySend>::type_name() },
            POSE_TYPE_NAME
        );
    }

    #[test]
    fn rust_round_trip_validates_and_counts() {
        let config = unique_service("roundtrip");
        let validation = PoseValidation {
            max_speed: Some(100.0),
            ..PoseValidation::default()
        };
        let mut subscriber = PoseSubscriber::new(&config, validation).unwrap();
        let mut publisher = PosePublisher::new(&config).unwrap();
        let t0 = monotonic_now_ns();
        publisher
            .publish(t0, 1.0, 2.0, 0.5, 0.9, flags::VALID, 7)
            .unwrap();
        publisher
            .publish(t0 + 1_000_000, f64::NAN, 0.0, 0.0, 1.0, flags::VALID, 7)
            .unwrap();
        publisher
            .publish(t0, 1.0, 2.0, 0.5, 1.0, flags::VALID, 7)
            .unwrap();
        publisher
            .publish(t0 + 2_000_000, 1.0, 2.0, 0.5, 0.0, 0, 7)
            .unwrap();
        // 10 units in 1 ms is 10,000 units/s: a teleport.
        publisher
            .publish(t0 + 3_000_000, 11.0, 2.0, 0.5, 1.0, flags::VALID, 7)
            .unwrap();
        publisher
            .publish(t0 + 4_000_000, 1.001, 2.0, 0.5, 1.0, flags::VALID, 7)
            .unwrap();
        assert!(subscriber.wait(Duration::from_millis(100)).unwrap());
        let mut verdicts = Vec::new();
        let summary = subscriber
            .drain(t0 + 5_000_000, |v| verdicts.push(v))
            .unwrap();
        assert_eq!(summary.received, 6, "{verdicts:?}");
        assert_eq!(summary.accepted, 2, "{verdicts:?}");
        assert_eq!(summary.accepted, 2);
        assert_eq!(verdicts[0].unwrap().source_id, 7);
        assert_eq!(verdicts[0].unwrap().sequence, 0);
        assert_eq!(verdicts[1], Err(PoseRejection::NonFinite { field: "x" }));
        assert!(matches!(
            verdicts[2],
            Err(PoseRejection::NonMonotonic { .. })
        ));
        assert_eq!(verdicts[3], Err(PoseRejection::NotDetected { sequence: 3 }));
        assert!(matches!(verdicts[4], Err(PoseRejection::Teleport { .. })));
        assert_eq!(summary.latest.unwrap().x, 1.001);
        let stats = *subscriber.stats();
        assert_eq!(
            (
                stats.malformed,
                stats.non_monotonic,
                stats.not_detected,
                stats.teleports
            ),
            (1, 1, 1, 1)
        );
        let health = subscriber.check_publishers().unwrap();
        assert_eq!((health.alive_publishers, health.dead_publishers), (1, 0));
        let monitor = PoseMonitor::new(&config).unwrap();
        assert_eq!(monitor.check_publishers().unwrap(), health);
        assert_eq!(monitor.publisher_count(), 1);
        // Rejected samples are still frames: none was lost.
        assert_eq!((stats.frames_lost, stats.publisher_restarts), (0, 0));
    }

    #[test]
    fn publisher_nodes_tell_a_replaced_camera_from_one_that_lived_on() {
        let config = unique_service("nodes");
        let monitor = PoseMonitor::new(&config).unwrap();
        let camera = |name: &str| {
            PosePublisher::new(&PoseServiceConfig {
                node_name: name.to_string(),
                ..config.clone()
            })
            .unwrap()
        };
        let nodes = || {
            let mut v = Vec::new();
            let h = monitor.check_publisher_nodes(|n| v.push(n)).unwrap();
            (h, v)
        };
        let a = camera("camera-a");
        let (h, first) = nodes();
        assert_eq!(h.alive_publishers, 1);
        assert_eq!(first.len(), 1, "{first:?}");
        assert_eq!((first[0].name.as_str(), first[0].alive), ("camera-a", true));
        assert_eq!(first[0].publishers, 1);
        // The camera replaced between two checks: the count is the same, the node is not.
        drop(a);
        let _b = camera("camera-b");
        let (h, second) = nodes();
        assert_eq!(h.alive_publishers, 1);
        assert_eq!(second.len(), 1, "{second:?}");
        assert_eq!(
            (second[0].name.as_str(), second[0].alive),
            ("camera-b", true)
        );
        assert_ne!(second[0].id, first[0].id);
        // The monitor's own node has no publisher: it is not listed.
        assert!(second.iter().all(|n| n.publishers > 0));
    }

    #[test]
    fn latest_gives_the_newest_fresh_pose_then_none_when_the_camera_is_quiet() {
        let config = unique_service("latest");
        let validation = PoseValidation {
            max_age: Duration::from_millis(100),
            ..PoseValidation::default()
        };
        let mut subscriber = PoseSubscriber::new(&config, validation).unwrap();
        let mut publisher = PosePublisher::new(&config).unwrap();
        let t = monotonic_now_ns();
        assert_eq!(subscriber.latest(t), None);
        for i in 0..3 {
            publisher
                .publish(t + i, i as f64, 0.0, 0.0, 1.0, flags::VALID, 0)
                .unwrap();
        }
        publisher
            .publish(t + 3, f64::NAN, 0.0, 0.0, 1.0, flags::VALID, 0)
            .unwrap();
        assert_eq!(subscriber.latest(t + 10).map(|p| p.x), Some(2.0));
        // Nothing new: the same pose while it is fresh, then None.
        assert_eq!(subscriber.latest(t + 50_000_000).map(|p| p.x), Some(2.0));
        assert_eq!(subscriber.latest(t + 200_000_000), None);
        assert_eq!(subscriber.stats().malformed, 1);
    }

    #[test]
    fn stale_and_future_poses_are_rejected() {
        let config = unique_service("stale");
        let mut subscriber = PoseSubscriber::new(&config, PoseValidation::default()).unwrap();
        let mut publisher = PosePublisher::new(&config).unwrap();
        let now = 10_000_000_000;
        publisher
            .publish(now - 2_000_000_000, 0.0, 0.0, 0.0, 1.0, flags::VALID, 0)
            .unwrap();
        publisher
            .publish(now + 1_000_000_000, 0.0, 0.0, 0.0, 1.0, flags::VALID, 0)
            .unwrap();
        let mut verdicts = Vec::new();
        subscriber.drain(now, |v| verdicts.push(v)).unwrap();
        assert!(matches!(
            verdicts[0],
            Err(PoseRejection::Stale {
                age_ns: 2_000_000_000
            })
        ));
        assert!(matches!(verdicts[1], Err(PoseRejection::FromFuture { .. })));
    }

    /// Validates `poses` (capture time in ms, x) in order, each drained 1 ms after capture;
    /// returns the x of every accepted one.
    fn accepted_x(subscriber: &mut PoseSubscriber, poses: &[(u64, f64)]) -> Vec<f64> {
        let base = monotonic_now_ns();
        let mut out = Vec::new();
        for (seq, &(ms, x)) in poses.iter().enumerate() {
            let p = pose(base + ms * 1_000_000, seq as u64, x);
            match subscriber.validate(&p, p.capture_ns + 1_000_000) {
                Ok(p) => out.push(p.x),
                Err(
                    PoseRejection::Teleport { .. }
                    | PoseRejection::NonMonotonic { .. }
                    | PoseRejection::OutOfRange { .. },
                ) => {}
                Err(e) => panic!("pose {seq} at {ms} ms: unexpected {e}"),
            }
        }
        out
    }

    fn teleport_checked(tag: &str) -> PoseSubscriber {
        let validation = PoseValidation {
            max_speed: Some(1.0),
            max_age: Duration::from_millis(500),
            ..PoseValidation::default()
        };
        PoseSubscriber::new(&unique_service(tag), validation).unwrap()
    }

    #[test]
    fn a_run_of_teleports_that_agrees_with_itself_reanchors_once_it_outlasts_the_stale_time() {
        let mut subscriber = teleport_checked("reanchor");
        // The robot at 0, then carried to 50 and seen there every 100 ms.
        let mut poses = vec![(0, 0.0)];
        poses.extend((1..=8).map(|k| (100 * k, 50.0)));
        let accepted = accepted_x(&mut subscriber, &poses);
        // Rejected for 500 ms (the stale time): 100..500 ms; from 600 ms on the new anchor.
        assert_eq!(accepted, vec![0.0, 50.0, 50.0, 50.0], "{accepted:?}");
        assert_eq!(subscriber.stats().reanchors, 1);
        assert_eq!(subscriber.stats().teleports, 5);
    }

    #[test]
    fn a_second_publisher_cannot_reanchor_or_crowd_out_the_camera_while_it_is_live() {
        let mut subscriber = teleport_checked("second-publisher");
        let mut poses = Vec::new();
        for ms in (0..3_000u64).step_by(2) {
            if ms % 100 == 0 {
                // The attacker's pose stamped just after the camera's frame, drained before it:
                // it must not make the camera's frame look out of order. (The camera came first:
                // whoever publishes first anchors, as iceoryx2 cannot tell publishers apart.)
                if ms > 0 {
                    poses.push((ms + 1, 50.0));
                }
                // The real camera: the robot creeps along at 0.1 units/s.
                poses.push((ms, ms as f64 * 1e-4));
            } else if ms % 4 == 0 {
                // The attacker at 500 Hz: a steady fake robot at 50 (agrees with itself)...
                poses.push((ms, 50.0));
            } else {
                // ...and values jumping between -50 and 1e300.
                poses.push((ms, if ms % 8 == 2 { -50.0 } else { 1e300 }));
            }
        }
        let accepted = accepted_x(&mut subscriber, &poses);
        assert_eq!(subscriber.stats().reanchors, 0);
        assert!(accepted.iter().all(|x| x.abs() < 1.0), "{accepted:?}");
        // Every camera frame taken, and nothing else.
        let camera = (0..3_000u64).step_by(100).map(|ms| ms as f64 * 1e-4);
        assert_eq!(accepted, camera.collect::<Vec<_>>());
        assert_eq!(subscriber.stats().non_monotonic, 0);
    }

    #[test]
    fn a_second_publishers_plausible_poses_are_refused_while_the_camera_is_live() {
        // What content checks cannot catch: a second publisher whose poses sit where the robot
        // is (a robot that walked back near the origin, and an attacker publishing 0). Taken,
        // they became the start or end of arcs, and the drift test re-explored the robot.
        let mut subscriber = teleport_checked("plausible-second");
        let base = monotonic_now_ns();
        let (mut camera_seq, mut other_seq, mut taken) = (0, 0, Vec::new());
        for ms in (0..2_000u64).step_by(10) {
            let p = if ms % 20 == 0 {
                camera_seq += 1;
                Pose {
                    source_id: 1,
                    ..pose(base + ms * 1_000_000, camera_seq, 0.001)
                }
            } else {
                other_seq += 1;
                Pose {
                    source_id: 7,
                    ..pose(base + ms * 1_000_000, other_seq, 0.0)
                }
            };
            if let Ok(p) = subscriber.validate(&p, p.capture_ns + 1_000_000) {
                taken.push(p.source_id);
            }
        }
        assert_eq!(taken, vec![1; 100], "only the camera's poses");
        let stats = *subscriber.stats();
        assert_eq!(stats.other_source, 100);
        assert_eq!(
            (stats.frames_lost, stats.publisher_restarts),
            (0, 0),
            "{stats:?}"
        );
        // The camera stops. Once its last pose is older than the stale time (500 ms), another
        // camera is taken: a replacement, as after a crash.
        let t = base + 2_600 * 1_000_000;
        let replacement = Pose {
            source_id: 2,
            ..pose(t, 1, 0.001)
        };
        assert!(subscriber.validate(&replacement, t + 1_000_000).is_ok());
        let old = Pose {
            source_id: 1,
            ..pose(t + 10_000_000, 101, 0.001)
        };
        assert!(matches!(
            subscriber.validate(&old, t + 11_000_000),
            Err(PoseRejection::OtherSource {
                source_id: 1,
                tracked: 2
            })
        ));
    }

    #[test]
    fn poses_that_jump_about_never_reanchor() {
        let mut subscriber = teleport_checked("jumping");
        let mut poses = vec![(0, 0.0)];
        let values = [1e300, -1e300, 50.0, 1e300, 0.0 + 40.0];
        poses.extend((1..3_000u64).map(|ms| (ms, values[ms as usize % values.len()])));
        let accepted = accepted_x(&mut subscriber, &poses);
        assert_eq!(accepted, vec![0.0]);
        assert_eq!(subscriber.stats().reanchors, 0);
    }

    #[test]
    fn bad_names_give_clear_errors() {
        let config = PoseServiceConfig {
            service: String::new(),
            ..PoseServiceConfig::default()
        };
        let err = PoseSubscriber::new(&config, PoseValidation::default())
            .err()
            .unwrap();
        assert!(
            err.to_string().contains("invalid pose service name"),
            "{err}"
        );
        let config = PoseServiceConfig {
            iceoryx2_config: Some(PathBuf::from("/nonexistent/iceoryx2.toml")),
            ..unique_service("config")
        };
        let err = PoseSubscriber::new(&config, PoseValidation::default())
            .err()
            .unwrap();
        assert!(
            err.to_string().contains("/nonexistent/iceoryx2.toml"),
            "{err}"
        );
    }
}
