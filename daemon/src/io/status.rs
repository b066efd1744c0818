//! The io's counters as the status's `"io"` object: the serde side, read off the loop.

use super::stats::{BusState, IoStats};
use std::sync::atomic::{AtomicU64, Ordering};

impl IoStats {
    /// The counters as JSON, for the status's `"io"`.
    pub fn to_json(&self, now_ns: u64) -> serde_json::Value {
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let last = r(&self.pose_last_capture_ns);
        serde_json::json!({
            "can": {
                "rx_frames": r(&self.can_rx_frames),
                "tx_frames": r(&self.can_tx_frames),
                "tx_dropped": r(&self.can_tx_dropped),
                "rx_dropped": r(&self.can_rx_dropped),
                "invalid_frames": r(&self.can_invalid_frames),
                "error_frames": r(&self.can_error_frames),
                "bus_off": self.can_bus_off.load(Ordering::Relaxed),
                "bus_offs": r(&self.can_bus_offs),
                "state": BusState::from_u8(self.can_state.load(Ordering::Relaxed)).name(),
                "error_passives": r(&self.can_error_passives),
                "controller_errors": r(&self.can_controller_errors),
                "downs": r(&self.can_downs),
                "faulted_mask": r(&self.hw_faulted),
                "known_mask": r(&self.hw_known),
            },
            "vision": {
                "fresh": self.pose_fresh.load(Ordering::Relaxed),
                "last_pose_age_ms": (last != 0).then(|| now_ns.saturating_sub(last) as f64 / 1e6),
                "received": r(&self.pose_received),
                "accepted": r(&self.pose_accepted),
                "rejected_malformed": r(&self.pose_malformed),
                "rejected_not_detected": r(&self.pose_not_detected),
                "rejected_out_of_order": r(&self.pose_out_of_order),
                "rejected_stale": r(&self.pose_stale),
                "rejected_teleport": r(&self.pose_teleports),
                "rejected_other_source": r(&self.pose_other_source),
                "reanchors": r(&self.pose_reanchors),
                "frames_lost": r(&self.pose_frames_lost),
                "publishers_alive": r(&self.pose_publishers_alive),
                "publishers_dead": r(&self.pose_publishers_dead),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_names_the_controller_state() {
        let s = IoStats::default();
        s.can_state.store(BusState::BusOff as u8, Ordering::Relaxed);
        s.can_bus_off.store(true, Ordering::Relaxed);
        let j = s.to_json(0);
        assert_eq!(j["can"]["state"], "bus-off");
        assert_eq!(j["can"]["bus_off"], true);
        for st in [
            BusState::ErrorActive,
            BusState::ErrorWarning,
            BusState::ErrorPassive,
            BusState::BusOff,
        ] {
            assert_eq!(BusState::from_u8(st as u8), st);
        }
    }
}
