use super::*;
use crate::protocol::{LoopStatus, Mode, PlanKind, PlanSummary, Status};
use std::collections::BTreeMap;

/// Every message of a recording: topic, log time, JSON body, in file order.
fn read_back(bytes: &[u8]) -> Vec<(String, u64, serde_json::Value)> {
    mcap::MessageStream::new(bytes)
        .expect("an MCAP file")
        .map(|m| {
            let m = m.expect("a readable message");
            let body = serde_json::from_slice(&m.data).expect("JSON");
            (m.channel.topic.clone(), m.log_time, body)
        })
        .collect()
}

fn pose(capture_ns: u64, x: f64, theta: f64) -> Pose {
    Pose {
        capture_ns,
        publish_ns: capture_ns,
        sequence: 0,
        x,
        y: -2.0,
        theta,
        quality: 1.0,
        flags: crate::pose::flags::VALID,
        source_id: 0,
        reserved: 0,
    }
}

fn status(mode: Mode) -> StatusReply {
    StatusReply {
        status: Status {
            coverage: (0, 56),
            vision_fresh: true,
            ..Status::new(mode)
        },
        rt: LoopStatus::default(),
    }
}

fn plan(generation: u64) -> PlanSummary {
    PlanSummary {
        generation,
        kind: PlanKind::Task,
        walk: vec!["0000".into(), "1000".into(), "0000".into()],
        planned: [34.5, -1.0, 3.0],
        sigma: [0.5, 0.5, 1.0],
        optimal: true,
        solve_ms: 2.5,
        stuck_limbs: vec![],
    }
}

#[test]
fn a_recording_reads_back_with_its_topics_in_time_order_and_the_pose_as_foxglove_reads_it() {
    let offset = 1_700_000_000_000_000_000i128;
    let mut rec = Recording::new(std::io::Cursor::new(Vec::new()), offset).unwrap();
    let frame = driver_can::Frame::new(0x181, &[0, 1, 2, 3, 4, 5, 6, 7]).unwrap();
    for i in 0..100u64 {
        let t = 1_000_000_000 + i * 10_000_000;
        rec.pose(&pose(t, i as f64, std::f64::consts::FRAC_PI_2))
            .unwrap();
        rec.can(t + 1, &frame, Err("not a status".into())).unwrap();
    }
    rec.event(2_000_000_000, Level::Warning, "softgaitd", "limb 2 faulty")
        .unwrap();
    let reply = serde_json::json!({"status": {"mode": "walking"}, "loop": {"ticks": 5}});
    rec.status(2_000_000_001, &reply).unwrap();
    assert_eq!(rec.counts, [100, 100, 100, 1, 1]);
    let bytes = rec.finish().unwrap().into_inner();
    // The summary is there: a reader that seeks finds the statistics.
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert_eq!(summary.stats.unwrap().message_count, 302);

    let all = read_back(&bytes);
    assert_eq!(all.len(), 302);
    let mut per_topic: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (topic, t, _) in &all {
        per_topic.entry(topic.clone()).or_default().push(*t);
    }
    assert_eq!(per_topic[topic::POSE].len(), 100);
    assert_eq!(per_topic[topic::TF].len(), 100);
    assert_eq!(per_topic[topic::CAN].len(), 100);
    for times in per_topic.values() {
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
    }
    let (_, t0, first) = &all[0];
    // Wall time = monotonic + the offset; the stamp inside says the same.
    assert_eq!(*t0, 1_700_000_001_000_000_000);
    assert_eq!(first["timestamp"]["sec"], 1_700_000_001u64);
    assert_eq!(first["timestamp"]["nsec"], 0);
    assert_eq!(first["frame_id"], TABLE_FRAME);
    assert_eq!(first["pose"]["position"]["y"], -2.0);
    // A quarter turn about z.
    let q = &first["pose"]["orientation"];
    let half = std::f64::consts::FRAC_PI_4;
    assert!((q["z"].as_f64().unwrap() - half.sin()).abs() < 1e-12);
    assert!((q["w"].as_f64().unwrap() - half.cos()).abs() < 1e-12);
    let tf = &all[1].2;
    assert_eq!(tf["child_frame_id"], ROBOT_FRAME);
    assert_eq!(tf["translation"], first["pose"]["position"]);
    let can = &all[2].2;
    assert_eq!(can["id"], 0x181);
    assert_eq!(can["data"], "0001020304050607");
    assert_eq!(can["kind"], "invalid");
    let (topic, _, log) = &all[300];
    assert_eq!(topic, topic::EVENTS);
    assert_eq!(log["level"], 3);
    assert_eq!(log["message"], "limb 2 faulty");
    let (topic, _, st) = &all[301];
    assert_eq!(topic, topic::STATUS);
    assert_eq!(st["status"]["mode"], "walking");
    assert_eq!(st["loop"]["ticks"], 5);
}

#[test]
fn a_frame_stamped_before_the_last_one_keeps_its_stamp_but_not_the_files_order() {
    let mut rec = Recording::new(std::io::Cursor::new(Vec::new()), 0).unwrap();
    let frame = driver_can::Frame::new(0x181, &[0; 8]).unwrap();
    rec.can(2_000_000_500, &frame, Err("x".into())).unwrap();
    rec.can(2_000_000_100, &frame, Err("x".into())).unwrap();
    let all = read_back(&rec.finish().unwrap().into_inner());
    assert_eq!(all[1].1, 2_000_000_500, "log time held at the previous one");
    assert_eq!(
        all[1].2["timestamp"]["nsec"], 100,
        "the stamp as the kernel gave it"
    );
}

#[test]
fn a_decoded_frame_is_recorded_with_its_fields() {
    let mut rec = Recording::new(std::io::Cursor::new(Vec::new()), 0).unwrap();
    let node = driver_can::NodeId::new(2).unwrap();
    let msg = Message::Heartbeat {
        node,
        state: driver_can::NmtState::Operational,
    };
    rec.can(5, &msg.encode(), Ok(&msg)).unwrap();
    let all = read_back(&rec.finish().unwrap().into_inner());
    let can = &all[0].2;
    assert_eq!(can["kind"], "heartbeat");
    assert_eq!(can["id"], 0x702);
    assert_eq!(can["decoded"]["node"], 2);
    assert_eq!(
        can["decoded"]["state"],
        driver_can::NmtState::Operational.name()
    );
    assert!(can["error"].is_null());
}

#[test]
fn events_name_what_changed_between_two_statuses() {
    let first = status(Mode::Exploring);
    let opening = changes(None, &first);
    assert_eq!(opening.len(), 1);
    assert!(opening[0].message.contains("exploring"), "{opening:?}");
    assert!(changes(Some(&first), &first).is_empty());

    let mut walking = status(Mode::Walking);
    walking.status.plan = Some(plan(2));
    walking.status.replans = 1;
    walking.status.coverage = (56, 56);
    let said: Vec<String> = changes(Some(&first), &walking)
        .into_iter()
        .map(|e| e.message)
        .collect();
    assert!(
        said.contains(&"mode exploring -> walking".to_string()),
        "{said:?}"
    );
    assert!(
        said.iter()
            .any(|m| m.starts_with("gait 2 (task): J = (34.50, -1.00, 3.00)")
                && m.contains("walk 0000 1000 0000")),
        "{said:?}"
    );
    assert!(
        said.iter().any(|m| m.starts_with("learned 56/56")),
        "{said:?}"
    );

    let mut faulted = walking.clone();
    faulted.status.faults = 1;
    faulted.status.faulty_limbs = vec![2];
    faulted.status.last_fault = Some("limb 2: open circuit on board 1 channel 2".into());
    let events = changes(Some(&walking), &faulted);
    assert!(
        events.iter().all(|e| e.level == Level::Warning),
        "{events:?}"
    );
    assert!(
        events
            .iter()
            .any(|e| e.message == "fault: limb 2: open circuit on board 1 channel 2")
    );
    assert!(events.iter().any(|e| e.message == "limb 2 faulty"));
    let repaired = changes(Some(&faulted), &walking);
    assert!(repaired.iter().any(|e| e.message == "limb 2 repaired"));

    let mut bus_off = walking.clone();
    bus_off.rt.io.can.state = "bus-off".into();
    walking.rt.io.can.state = "error-active".into();
    let events = changes(Some(&walking), &bus_off);
    assert_eq!(events[0].message, "CAN bus bus-off");
    assert_eq!(events[0].level, Level::Warning);
}

#[test]
fn utc_stamps_name_the_right_day() {
    assert_eq!(utc_stamp(0), "19700101T000000Z");
    // 2024-02-29 23:59:59, a leap day.
    assert_eq!(utc_stamp(1_709_251_199), "20240229T235959Z");
    assert_eq!(utc_stamp(1_797_595_200), "20261218T120000Z");
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("softgait-record-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn options(out: PathBuf, pose: Option<PoseServiceConfig>) -> RecordOptions {
    RecordOptions {
        out,
        socket: None,
        can: None,
        pose,
        status_interval: Duration::from_millis(100),
        status_timeout: Duration::from_secs(1),
        duration: None,
    }
}

/// A real iceoryx2 publisher, the recorder subscribed as the daemon is: the poses it published
/// are in the file, in order, and the file appears only once complete.
#[test]
fn record_takes_the_poses_a_publisher_sends_over_iceoryx2() {
    let dir = scratch("poses");
    let cfg = PoseServiceConfig {
        service: format!("softgait/test/record/{}", std::process::id()),
        iceoryx2_config: None,
        node_name: "record-test".into(),
    };
    let out = dir.join("run.mcap");
    let stop = Arc::new(AtomicBool::new(false));
    let recorder = {
        let (opts, stop) = (options(out.clone(), Some(cfg.clone())), stop.clone());
        std::thread::spawn(move || record(&opts, &stop))
    };
    let mut publisher = crate::pose::PosePublisher::new(&cfg).unwrap();
    // Wait for the recorder's subscriber (a pose sent before it connects is history, or lost).
    let deadline = Instant::now() + Duration::from_secs(30);
    while publisher.subscriber_count() == 0 {
        assert!(Instant::now() < deadline, "the recorder never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }
    // A pose the recorder takes late (captured 2 s before it is sent: a stalled camera, a
    // descheduled recorder) is still the camera's frame: recorded, not refused as stale.
    let late = publisher
        .publish(
            now_ns() - 2_000_000_000,
            -1.0,
            1.0,
            0.0,
            1.0,
            crate::pose::flags::VALID,
            7,
        )
        .unwrap();
    let mut sent = vec![late];
    for i in 0..50 {
        let p = publisher
            .publish(
                now_ns(),
                f64::from(i),
                1.0,
                0.0,
                1.0,
                crate::pose::flags::VALID,
                7,
            )
            .unwrap();
        sent.push(p);
        // A 20 Hz camera: the recorder drains every 50 ms, and its subscriber's 16 samples
        // hold 0.8 s of them, however late a loaded machine wakes it.
        std::thread::sleep(Duration::from_millis(50));
    }
    // A burst of 200 between two drains overflows the subscriber's 16 samples: what is lost is
    // counted from the camera's sequence and said, never silently missing.
    let mut burst = Vec::new();
    for i in 0..200 {
        let p = publisher
            .publish(
                now_ns(),
                100.0 + f64::from(i),
                1.0,
                0.0,
                1.0,
                crate::pose::flags::VALID,
                7,
            )
            .unwrap();
        burst.push(p.x);
    }
    // A pose with a NaN is refused: said in the log, not drawn.
    publisher
        .publish(
            now_ns(),
            f64::NAN,
            1.0,
            0.0,
            1.0,
            crate::pose::flags::VALID,
            7,
        )
        .unwrap();
    assert!(!out.exists(), "the file appears only once complete");
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::Relaxed);
    let summary = recorder.join().unwrap().unwrap();
    assert_eq!(summary.path, out);
    assert_eq!(summary.dropped, 0);
    // Every frame published is recorded, refused (the NaN) or counted lost.
    assert_eq!(summary.poses + 1 + summary.camera_frames_lost, 51 + 200 + 1);
    assert!(summary.camera_frames_lost > 0, "{summary:?}");
    assert!(!part_path(&out).exists());
    let all = read_back(&std::fs::read(&out).unwrap());
    let xs: Vec<f64> = all
        .iter()
        .filter(|(t, _, _)| t == topic::POSE)
        .map(|(_, _, b)| b["pose"]["position"]["x"].as_f64().unwrap())
        .collect();
    assert_eq!(xs[..51], sent.iter().map(|p| p.x).collect::<Vec<_>>());
    // The burst's recorded frames are some of the burst, in order, the newest among them.
    let tail = &xs[51..];
    assert!(
        tail.iter().all(|x| burst.contains(x)) && tail.is_sorted(),
        "{tail:?}"
    );
    assert_eq!(tail.last(), burst.last());
    let logs: Vec<String> = all
        .iter()
        .filter(|(t, _, _)| t == topic::EVENTS)
        .map(|(_, _, b)| b["message"].as_str().unwrap().to_string())
        .collect();
    assert!(
        logs.iter()
            .any(|m| m.starts_with("1 poses refused, the last: pose field x is not finite")),
        "{logs:?}"
    );
    let lost = summary.camera_frames_lost;
    assert!(
        logs.iter().any(|m| m.ends_with(&format!(
            "camera frames lost (gaps in the camera's sequence), {lost} in all"
        ))),
        "{logs:?}"
    );
    assert_eq!(logs.last().unwrap(), "recording stopped");
    // A second recording into the same name is refused, the first kept.
    let again = record(&options(out.clone(), Some(cfg)), &AtomicBool::new(true));
    assert!(
        matches!(again, Err(RecordError::Exists { .. })),
        "{again:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_directory_gets_a_time_named_file_and_a_missing_interface_leaves_no_file() {
    let dir = scratch("dir");
    let mut opts = options(dir.clone(), None);
    opts.socket = Some(dir.join("no-daemon.sock"));
    opts.duration = Some(Duration::from_millis(300));
    let summary = record(&opts, &AtomicBool::new(false)).unwrap();
    let name = summary
        .path
        .file_name()
        .unwrap()
        .to_str()
        .unwrap()
        .to_string();
    assert!(
        name.starts_with("softgait-") && name.ends_with("Z.mcap"),
        "{name}"
    );
    let logs: Vec<String> = read_back(&std::fs::read(&summary.path).unwrap())
        .into_iter()
        .filter(|(t, _, _)| t == topic::EVENTS)
        .map(|(_, _, b)| b["message"].as_str().unwrap().to_string())
        .collect();
    assert!(
        logs.iter().any(|m| m.starts_with("no status: ")),
        "{logs:?}"
    );

    let mut opts = options(dir.join("bus.mcap"), None);
    opts.can = Some("softgait-no-such-can".into());
    let err = record(&opts, &AtomicBool::new(false)).unwrap_err();
    assert!(matches!(err, RecordError::Can(_)), "{err:?}");
    assert!(!dir.join("bus.mcap").exists() && !dir.join("bus.mcap.part").exists());
    let nothing = record(&options(dir.join("x.mcap"), None), &AtomicBool::new(false));
    assert!(matches!(nothing, Err(RecordError::Nothing)));
    let _ = std::fs::remove_dir_all(&dir);
}
