//! Zero allocations per drain-and-send cycle, counted by a global allocator, on real vcan frames.
//! Needs SOFTGAIT_VCAN (tests/vm/vcan-run provides it; tests/run runs this with --ignored).

use driver_can::bus::{Bus, BusConfig, BusEvent, Filters};
use driver_can::monitor::BoardMonitor;
use driver_can::{Channel, Command, Duty, Faults, Message, NmtState, NodeId, Status};

#[global_allocator]
static GLOBAL: alloc_count::Counting = alloc_count::Counting;

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn a_drain_and_send_cycle_allocates_nothing() {
    let iface = std::env::var("SOFTGAIT_VCAN")
        .expect("SOFTGAIT_VCAN is not set: run via tests/vm/vcan-run");
    let mut daemon = Bus::open(BusConfig::new(&iface, Filters::DAEMON)).unwrap();
    let mut boards = Bus::open(BusConfig::new(&iface, Filters::BOARD)).unwrap();
    let node = NodeId::new(20).unwrap();
    let me = NodeId::new(126).unwrap();
    let status = |ch: u8| {
        Message::Status(Status {
            node,
            channel: Channel::new(ch).unwrap(),
            seq_seen: 1,
            duty: Duty::FULL,
            current_ma: 1000,
            temperature_dc: 700,
            activated: true,
            faults: Faults::NONE,
        })
    };
    let (mut to_daemon, mut to_boards, mut sent) = (0u64, 0u64, 0u64);
    let mut monitor = BoardMonitor::new(); // the daemon's view of the boards, updated per event
    let mut cycle = |daemon: &mut Bus, boards: &mut Bus, seq: u8| {
        // The boards' side: four status frames and a heartbeat.
        for ch in 0..4 {
            sent += u64::from(boards.send(&status(ch)).is_ok());
        }
        let _ = boards.send(&Message::Heartbeat {
            node,
            state: NmtState::Operational,
        });
        // The daemon's tick: drain everything, then commands and the heartbeat.
        daemon.drain(|e| {
            monitor.observe(&e);
            to_daemon += u64::from(matches!(e, BusEvent::Message { .. }));
        });
        let cmd = Command {
            node,
            seq,
            duty: [Duty::saturating(seq % 101), Duty::OFF, Duty::OFF, Duty::OFF],
        };
        let _ = daemon.send(&Message::Command(cmd));
        let _ = daemon.send(&Message::Heartbeat {
            node: me,
            state: NmtState::Operational,
        });
        boards.drain(|e| to_boards += u64::from(matches!(e, BusEvent::Message { .. })));
    };
    cycle(&mut daemon, &mut boards, 0); // warm-up: lazy statics, first syscalls
    let cycles = 2000u32;
    alloc_count::reset();
    alloc_count::arm();
    for i in 0..cycles {
        cycle(&mut daemon, &mut boards, i as u8);
    }
    alloc_count::disarm();
    let allocs = alloc_count::allocations();
    daemon.drain(|e| to_daemon += u64::from(matches!(e, BusEvent::Message { .. })));
    println!(
        "allocations: {allocs} in {cycles} drain-and-send cycles ({to_daemon} frames to the daemon, {to_boards} to the boards)"
    );
    assert_eq!(allocs, 0, "the real-time path allocated");
    assert!(monitor.status(node, Channel::new(3).unwrap()).is_some());
    assert!(
        to_daemon >= u64::from(cycles) * 5 * 9 / 10,
        "frames got lost: {to_daemon}"
    );
    assert!(
        to_boards >= u64::from(cycles) * 2 * 9 / 10,
        "frames got lost: {to_boards}"
    );
    assert!(sent > 0);
}
