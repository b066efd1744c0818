//! The iceoryx2 pose subscriber as the loop's pose source.

use super::stats::IoStats;
use crate::pose::PoseSubscriber;
use softgait_rt::hardware::{Pose, PoseSource};
use std::sync::atomic::Ordering;

/// The iceoryx2 pose subscriber as the loop's [`PoseSource`], with its counters published.
pub struct VisionSource {
    sub: PoseSubscriber,
    stats: std::sync::Arc<IoStats>,
}

impl VisionSource {
    pub fn new(sub: PoseSubscriber, stats: std::sync::Arc<IoStats>) -> VisionSource {
        VisionSource { sub, stats }
    }
}

impl PoseSource for VisionSource {
    fn latest_pose(&mut self, now_ns: u64) -> Option<Pose> {
        let pose = self.sub.latest(now_ns);
        let s = *self.sub.stats();
        let st = &*self.stats;
        st.pose_received.store(s.received, Ordering::Relaxed);
        st.pose_accepted.store(s.accepted, Ordering::Relaxed);
        st.pose_malformed.store(s.malformed, Ordering::Relaxed);
        st.pose_not_detected
            .store(s.not_detected, Ordering::Relaxed);
        st.pose_out_of_order
            .store(s.non_monotonic + s.from_future, Ordering::Relaxed);
        st.pose_stale.store(s.stale, Ordering::Relaxed);
        st.pose_teleports.store(s.teleports, Ordering::Relaxed);
        st.pose_other_source
            .store(s.other_source, Ordering::Relaxed);
        st.pose_reanchors.store(s.reanchors, Ordering::Relaxed);
        st.pose_frames_lost.store(s.frames_lost, Ordering::Relaxed);
        if let Some(p) = self.sub.last_accepted() {
            // Stored once per new pose, not every tick.
            if st
                .pose_last_capture_ns
                .swap(p.capture_ns, Ordering::Relaxed)
                != p.capture_ns
            {
                st.pose_latest.store(p);
            }
        }
        st.pose_fresh.store(pose.is_some(), Ordering::Relaxed);
        pose
    }
}
