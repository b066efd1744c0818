//! The pose publishers' liveness, checked off the loop (it lists files): iceoryx2 reports no
//! dead publisher, so dead nodes are found and cleaned here.

use iceoryx2::prelude::*;

use super::service::{PoseError, PoseService, PoseServiceConfig, PublisherHealth, PublisherNode};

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

    /// See [`PoseSubscriber::check_publishers`](super::PoseSubscriber::check_publishers). Lists
    /// files under /dev/shm and /tmp/iceoryx2: call it every second or so from a normal-priority
    /// thread.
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
