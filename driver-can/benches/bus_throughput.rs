//! Figures: decode speed (anywhere) and frames per second through the bus layer (needs vcan:
//! SOFTGAIT_VCAN, as tests/vm/vcan-run sets; where it is missing only the codec figure prints).
//! `cargo bench -p driver-can --bench bus_throughput`, or the built binary under vcan-run.

use driver_can::bus::{Bus, BusConfig, BusEvent, Filters};
use driver_can::{Channel, Duty, Faults, Message, NodeId, Status, protocol};
use std::hint::black_box;
use std::time::{Duration, Instant};

fn status(ch: u8, seq: u8) -> Message {
    Message::Status(Status {
        node: NodeId::new(1).unwrap_or(NodeId::DAEMON_DEFAULT),
        channel: Channel::new(ch % 4).unwrap_or(Channel::new(0).unwrap()),
        seq_seen: seq,
        duty: Duty::FULL,
        current_ma: 1000,
        temperature_dc: 700,
        activated: true,
        faults: Faults::NONE,
    })
}

fn main() {
    let host = std::env::var("SOFTGAIT_VCAN_HOST").unwrap_or_else(|_| "host".into());
    let frames: Vec<_> = (0..256u32)
        .map(|i| status(i as u8, i as u8).encode())
        .collect();
    let n = 2_000_000u32;
    let t = Instant::now();
    let mut ok = 0u32;
    for i in 0..n {
        ok += u32::from(Message::decode(black_box(&frames[(i & 255) as usize])).is_ok());
    }
    let dt = t.elapsed().as_secs_f64();
    println!(
        "codec ({host}): {:.1} M status frames decoded/s ({ok} ok)",
        f64::from(n) / dt / 1e6
    );
    let _ = protocol::decode(0, &[]);

    let Ok(iface) = std::env::var("SOFTGAIT_VCAN") else {
        println!("bus: SOFTGAIT_VCAN not set, no vcan figure (run under tests/vm/vcan-run)");
        return;
    };
    let mut tx = match Bus::open(BusConfig::new(&iface, Filters::ALL)) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("bus_throughput: {e}");
            std::process::exit(1);
        }
    };
    let mut rx = Bus::open(BusConfig::new(&iface, Filters::DAEMON)).expect("second socket");
    for batch in [1usize, 16, 64] {
        let (mut sent, mut full, mut got) = (0u64, 0u64, 0u64);
        let t = Instant::now();
        let mut seq = 0u8;
        while t.elapsed() < Duration::from_secs(2) {
            for _ in 0..batch {
                seq = seq.wrapping_add(1);
                match tx.send(&status(seq, seq)) {
                    Ok(()) => sent += 1,
                    Err(_) => full += 1,
                }
            }
            rx.drain(|e| got += u64::from(matches!(e, BusEvent::Message { .. })));
        }
        std::thread::sleep(Duration::from_millis(20));
        rx.drain(|e| got += u64::from(matches!(e, BusEvent::Message { .. })));
        let dt = t.elapsed().as_secs_f64();
        println!(
            "bus on {iface} ({host}), batches of {batch:>2}: {:.0} frames/s sent and drained ({sent} sent, {got} received, {full} refused: queue full)",
            got as f64 / dt
        );
    }
}
