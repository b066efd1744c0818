use super::*;
use core::time::Duration;
use iceoryx2::prelude::ZeroCopySend;
use std::path::PathBuf;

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
    assert_eq!(end, core::mem::size_of::<WirePose>());
    assert_eq!(core::mem::size_of::<WirePose>(), 64);
    assert_eq!(
        unsafe { <WirePose as ZeroCopySend>::type_name() },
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
fn a_second_publishers_plausible_poses_are_refused_while_the_camera_holds_its_claim() {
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
    // The camera stalls past the stale time (500 ms), as a loaded machine's can: the second
    // publisher is still refused, so it cannot take the robot and lock the camera out.
    let t = base + 2_600 * 1_000_000;
    let during_stall = Pose {
        source_id: 7,
        ..pose(t, other_seq + 1, 0.0)
    };
    assert!(matches!(
        subscriber.validate(&during_stall, t + 1_000_000),
        Err(PoseRejection::OtherSource {
            source_id: 7,
            tracked: 1
        })
    ));
    // Once its last pose is older than the source claim (5 s), another camera is taken: a
    // replacement, as after a crash.
    let t = base + 7_100 * 1_000_000;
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
