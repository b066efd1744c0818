//! The real-time loop's end of the pose service: drained once per tick, every sample
//! validated (NaN, out of order, stale, teleporting, another source) without allocating.

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::service::PublisherHealth;
use super::service::{PoseError, PoseService, PoseServiceConfig, iox_error};
use super::wire::{ServiceSettings, WirePose};
use softgait_rt::hardware::Pose;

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
    /// How long the source whose poses are being taken keeps its claim after its last accepted
    /// pose: until then every other source is refused ([`PoseRejection::OtherSource`]). Longer
    /// than `max_age` on purpose: a camera that stalls past the stale time (a loaded machine)
    /// must not hand the robot to a second publisher, whose poses would then lock the camera
    /// out. A replacement camera with another source id is taken once this has passed.
    pub source_claim: Duration,
}

impl Default for PoseValidation {
    fn default() -> Self {
        Self {
            max_age: Duration::from_millis(500),
            max_future: Duration::from_millis(5),
            max_speed: None,
            reanchor_after: 3,
            max_abs_position: MAX_ABS_POSITION,
            source_claim: Duration::from_secs(5),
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
    /// The camera saw no robot in this frame ([`flags::VALID`](super::flags::VALID) clear).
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
    /// From another source than the camera whose poses are being taken, while that camera holds
    /// its claim (its last pose accepted within [`PoseValidation::source_claim`]): a second publisher on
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

/// Receives poses: the daemon's end of the pose service.
///
/// Not `Send` (iceoryx2's ipc ports are single-threaded): create it on the thread that drains it.
pub struct PoseSubscriber {
    service: PoseService,
    subscriber: Subscriber<ipc::Service, WirePose, ()>,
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
            let pose = Pose::from(*sample.payload());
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

    pub(super) fn validate(&mut self, pose: &Pose, now_ns: u64) -> Result<Pose, PoseRejection> {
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
        // The camera whose poses are being taken, while it holds its claim (judged on the drain's
        // clock: a second publisher sets its own capture times).
        let tracked = self
            .last_accepted
            .filter(|last| {
                now_ns.saturating_sub(last.capture_ns) <= duration_ns(self.validation.source_claim)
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

/// Table units per second from `a` to `b` (`b` captured later). Positions far apart give a huge
/// finite speed or infinity, both of which fail any speed check.
fn speed_between(a: &Pose, b: &Pose) -> f64 {
    let dt = b.capture_ns.saturating_sub(a.capture_ns) as f64 * 1e-9;
    (b.x - a.x).hypot(b.y - a.y) / dt
}

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}
