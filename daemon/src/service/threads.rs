//! The supervisor's thread: it owns the supervisor, starts the control socket's thread and
//! carries out the socket's commands. Here rather than in `supervisor` so that the imports go
//! one way: `control` names `supervisor`, and this names both.

use super::control::{ControlServer, Publisher, Shared, execute, serve};
use crate::config::MAX_LIMBS;
use crate::supervisor::Supervisor;
use softgait_rt::events::LoopEvent;
use softgait_rt::program::GaitProgram;
use softgait_rt::ring::Consumer;
use softgait_rt::slot::Offer;
use tracing::warn;

/// The supervisor thread's body: polls the loop's events and the loop statistics (overrun
/// warnings, rate-limited) every `poll_ms` until `stop`, then saves the learned rewards and
/// returns the supervisor. The control socket, when given, is served by a thread of its own
/// ([`serve`]) for as long as this one runs: reads are answered from the
/// snapshot published here (the status at most every 20 ms and after each command), commands
/// come through the bounded mailbox and are carried out here one at a time, each after the
/// loop's pending events (a fault's re-plan goes first).
pub fn run_thread<const N: usize>(
    mut sup: Supervisor,
    mut events: Consumer<LoopEvent, N>,
    mut offer: Offer<GaitProgram>,
    control: Option<ControlServer>,
    stats: std::sync::Arc<crate::rt::LoopStats>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    poll_ms: u64,
) -> Supervisor {
    use std::sync::atomic::{AtomicBool, Ordering};
    let mut warn_limit = crate::rt::RateLimiter::new(5_000_000_000);
    let mut overruns_seen = 0u64;
    sup.start(&mut offer);
    let shared = Shared::new(&sup);
    let mut publisher = Publisher::default();
    publisher.publish(&sup, &shared);
    let stop_control = AtomicBool::new(false);
    // systemctl status's line; main reports a NOTIFY_SOCKET it cannot use.
    let mut unit_status = super::unit_status::StatusNotifier::new(
        super::notify::Notifier::from_env().unwrap_or_else(|_| super::notify::Notifier::disabled()),
    );
    std::thread::scope(|scope| {
        if let Some(server) = control {
            let (shared, stats, stop_control) = (&shared, &*stats, &stop_control);
            if let Err(e) = std::thread::Builder::new()
                .name("softgait-control".into())
                .spawn_scoped(scope, move || serve(server, shared, stats, stop_control))
            {
                warn!(error = %e, "the control socket thread did not start: no control socket");
            }
        }
        while !stop.load(Ordering::Acquire) {
            let now = crate::rt::monotonic_ns();
            sense(&mut sup, now, &stats);
            sup.poll(now, &mut events, &mut offer);
            let overruns = stats.overruns.load(Ordering::Relaxed);
            if overruns > overruns_seen
                && let Some(suppressed) = warn_limit.allow(now)
            {
                warn!(overruns, suppressed, "the real-time loop missed deadlines");
                overruns_seen = overruns;
            }
            // Each command after the loop's events: a fault's re-plan never waits behind socket
            // work. At most what the mailbox can hold (one intent, one map, one action per limb)
            // per round, each published, so that a flood of commands cannot keep the snapshot
            // old.
            publisher.publish(&sup, &shared);
            for _ in 0..MAX_LIMBS + 2 {
                let Some((cmd, ticket)) = shared.mailbox.take() else {
                    break;
                };
                let reply = execute(cmd, &mut sup, &mut offer);
                // Published before the reply goes out: a status asked after it shows its effect.
                publisher.publish_now(&sup, &shared);
                shared.mailbox.reply(ticket, reply);
                sup.poll(crate::rt::monotonic_ns(), &mut events, &mut offer);
            }
            publisher.publish(&sup, &shared);
            if unit_status.is_enabled() {
                let text = super::unit_status::status_text(
                    sup.status(),
                    &sup.task().objective.to_string(),
                );
                unit_status.update(crate::rt::monotonic_ns(), &text);
            }
            std::thread::sleep(std::time::Duration::from_millis(poll_ms.max(1)));
        }
        stop_control.store(true, Ordering::Release);
    });
    // Whatever the loop reported last still counts.
    sup.poll(crate::rt::monotonic_ns(), &mut events, &mut offer);
    sup.save(crate::rt::monotonic_ns());
    sup
}

/// Hands the supervisor what the loop last saw: the accepted pose and the limbs' feedback.
fn sense(sup: &mut Supervisor, now_ns: u64, stats: &crate::rt::LoopStats) {
    let io = &stats.io;
    let r = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed) as u32;
    sup.sense(
        now_ns,
        io.pose_latest.load(),
        io.pose_fresh.load(std::sync::atomic::Ordering::Relaxed),
        r(&io.hw_activated),
        r(&io.hw_known),
    );
}
