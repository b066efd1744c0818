//! The reply lines: errors, the rendered reads and the status with the loop's counters.

use crate::protocol::{
    CanStatus, CommandReply, ErrorReply, GaitReply, GraphReply, IoStatus, LatencyStatus,
    LoopStatus, RewardsReply, RouteReply, Status, StatusReply, VisionStatus, ok_line,
};
use crate::supervisor::Supervisor;
use std::sync::Arc;
use std::sync::atomic::Ordering;

pub(super) fn bad_request(e: impl std::fmt::Display) -> String {
    ErrorReply::new(format!("bad request: {e}")).line()
}

pub(super) fn limb_error(limb: usize, m: usize) -> String {
    ErrorReply::new(format!("limb {limb}: the robot has limbs 1..={m}")).line()
}

pub(super) fn rewards_reply(sup: &Supervisor) -> String {
    match sup.rewards_csv() {
        Ok(csv) => ok_line(&RewardsReply { csv }),
        Err(e) => ErrorReply::new(format!("the learned rewards: {e}")).line(),
    }
}

pub(super) fn gait_reply(sup: &Supervisor) -> String {
    match (sup.status().plan.as_ref(), sup.gait_strip()) {
        (Some(p), Some(strip)) => ok_line(&GaitReply {
            walk: p.walk.clone(),
            strip,
        }),
        _ => ErrorReply::new("no gait yet").line(),
    }
}

pub(super) fn graph_reply(sup: &Supervisor) -> String {
    match sup.graph_svg() {
        Some(svg) => ok_line(&GraphReply { svg }),
        None => ErrorReply::new("no gait yet").line(),
    }
}

pub(super) fn route_reply(sup: &Supervisor) -> String {
    match sup.route_svg() {
        Some(svg) => ok_line(&RouteReply { svg }),
        None => ErrorReply::new("no route yet (send a map, then goto or follow)").line(),
    }
}

/// A reply line as shared bytes (newline included).
pub(super) fn line_of(text: String) -> Arc<[u8]> {
    let mut text = text;
    if !text.ends_with('\n') {
        text.push('\n');
    }
    Arc::from(text.into_bytes())
}

/// The reply of a task (or fault action) replaced by a newer one before the supervisor took it.
pub(super) fn superseded_reply(what: &str) -> String {
    ok_line(&CommandReply::superseded(what))
}

/// The status reply: the supervisor's status (from its snapshot) and the loop's counters read
/// now.
pub(super) fn status_reply(status: &Status, rate_hz: u32, stats: &crate::rt::LoopStats) -> String {
    let now = crate::rt::monotonic_ns();
    let r = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    ok_line(&StatusReply {
        status: status.clone(),
        rt: LoopStatus {
            ticks: r(&stats.ticks),
            overruns: r(&stats.overruns),
            last_late_us: r(&stats.last_late_ns) as f64 / 1e3,
            max_late_us: r(&stats.max_late_ns) as f64 / 1e3,
            rate_hz,
            io: io_status(&stats.io, now),
            latency: Some(latency_status(&stats.latency)),
        },
    })
}

/// The live histogram's figures for the status (a 21k-bucket pass: on the control thread).
pub fn latency_status(h: &softgait_rt::run::LiveHistogram) -> LatencyStatus {
    let snap = h.snapshot();
    LatencyStatus {
        count: snap.count(),
        sum_us: h.sum_ns() as f64 / 1e3,
        p50_us: snap.quantile_us(0.50),
        p90_us: snap.quantile_us(0.90),
        p99_us: snap.quantile_us(0.99),
        p999_us: snap.quantile_us(0.999),
        max_us: snap.max_ns() as f64 / 1e3,
    }
}

/// The bus and pose counters as the status reply's `loop.io`.
pub fn io_status(io: &crate::io::IoStats, now_ns: u64) -> IoStatus {
    let r = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    let last = r(&io.pose_last_capture_ns);
    IoStatus {
        can: CanStatus {
            rx_frames: r(&io.can_rx_frames),
            tx_frames: r(&io.can_tx_frames),
            tx_dropped: r(&io.can_tx_dropped),
            rx_dropped: r(&io.can_rx_dropped),
            invalid_frames: r(&io.can_invalid_frames),
            error_frames: r(&io.can_error_frames),
            bus_off: io.can_bus_off.load(Ordering::Relaxed),
            bus_offs: r(&io.can_bus_offs),
            state: crate::io::BusState::from_u8(io.can_state.load(Ordering::Relaxed))
                .name()
                .to_string(),
            error_passives: r(&io.can_error_passives),
            controller_errors: r(&io.can_controller_errors),
            downs: r(&io.can_downs),
            faulted_mask: r(&io.hw_faulted),
            known_mask: r(&io.hw_known),
        },
        vision: VisionStatus {
            fresh: io.pose_fresh.load(Ordering::Relaxed),
            last_pose_age_ms: (last != 0).then(|| now_ns.saturating_sub(last) as f64 / 1e6),
            received: r(&io.pose_received),
            accepted: r(&io.pose_accepted),
            rejected_malformed: r(&io.pose_malformed),
            rejected_not_detected: r(&io.pose_not_detected),
            rejected_out_of_order: r(&io.pose_out_of_order),
            rejected_stale: r(&io.pose_stale),
            rejected_teleport: r(&io.pose_teleports),
            rejected_other_source: r(&io.pose_other_source),
            reanchors: r(&io.pose_reanchors),
            frames_lost: r(&io.pose_frames_lost),
            publishers_alive: r(&io.pose_publishers_alive),
            publishers_dead: r(&io.pose_publishers_dead),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::{BusState, IoStats};

    #[test]
    fn the_status_names_the_controller_state() {
        let s = IoStats::default();
        s.can_state.store(BusState::BusOff as u8, Ordering::Relaxed);
        s.can_bus_off.store(true, Ordering::Relaxed);
        let j = serde_json::to_value(io_status(&s, 0)).unwrap();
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
