//! Publishing poses from Rust, for tests and the `pose_probe` example only (feature
//! `test-kit`): the daemon itself never publishes.

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;

use super::service::{PoseError, PoseService, PoseServiceConfig, iox_error};
use super::wire::WirePose;
use softgait_rt::clock::monotonic_ns as monotonic_now_ns;
use softgait_rt::hardware::Pose;

/// Publishes poses from Rust: the mirror of Python's `PosePublisher`, for tests of the daemon and
/// for the Rust-to-Python direction of the layout test.
pub struct PosePublisher {
    service: PoseService,
    publisher: Publisher<ipc::Service, WirePose, ()>,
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
            .write_payload(WirePose::from(pose))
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
