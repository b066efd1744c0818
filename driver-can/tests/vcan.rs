//! Real frames on a vcan interface between the bus layer and `sma-sim` processes.
//!
//! These tests need a vcan interface, named by SOFTGAIT_VCAN; `tests/vm/vcan-run` provides one
//! (natively, or in a throwaway VM where the kernel has no vcan) and `tests/run` runs them there
//! with `--ignored`. Without SOFTGAIT_VCAN they fail instead of passing silently. Under TCG
//! emulation (SOFTGAIT_VCAN_HOST=vm-tcg) every timeout is scaled up; the lower bounds (nothing
//! happens too early) stay exact.

use driver_can::bus::{Bus, BusConfig, BusEvent, Filters, monotonic_ns};
use driver_can::monitor::BoardMonitor;
use driver_can::protocol::{self, FC_STATUS};
use driver_can::{
    Channel, Command, Duty, EmcyCode, Faults, Frame, Message, NmtCommand, NmtState, NodeId,
};
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command as Proc, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

/// One test at a time: they share the interface, and one takes interfaces down.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn iface() -> String {
    std::env::var("SOFTGAIT_VCAN").expect(
        "SOFTGAIT_VCAN is not set: run these tests through tests/vm/vcan-run (see tests/run)",
    )
}

/// Slack factor for upper time bounds: TCG emulation is 15-50x slower than the host.
fn slow() -> f64 {
    match std::env::var("SOFTGAIT_VCAN_HOST").as_deref() {
        Ok("vm-tcg") => 4.0,
        _ => 1.0,
    }
}

fn ms(v: f64) -> Duration {
    Duration::from_secs_f64(v / 1000.0)
}

fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

/// A running `sma-sim`; SIGTERM and reaped on drop.
struct Sim {
    child: Child,
    control: std::path::PathBuf,
}

impl Sim {
    fn spawn(args: &[&str]) -> Sim {
        let control = std::env::temp_dir().join(format!(
            "sma-sim-control-{}-{}",
            std::process::id(),
            monotonic_ns()
        ));
        std::fs::write(&control, "").unwrap();
        let mut child = Proc::new(env!("CARGO_BIN_EXE_sma-sim"))
            .arg("--iface")
            .arg(iface())
            .arg("--control")
            .arg(&control)
            .args(args)
            .stdout(Stdio::piped())
            .spawn()
            .expect("sma-sim starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert!(line.starts_with("sma-sim: ready"), "sma-sim said {line:?}");
        Sim { child, control }
    }

    /// Injects a fault at runtime through the control file.
    fn inject(&self, line: &str) {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.control)
            .unwrap();
        writeln!(f, "{line}").unwrap();
    }

    /// SIGTERM, and the exit status.
    fn stop(&mut self) -> std::process::ExitStatus {
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        self.child.wait().unwrap()
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            self.stop();
        }
        let _ = std::fs::remove_file(&self.control);
    }
}

/// The daemon's side of the bus, as the real-time loop will drive it: heartbeat, commands, drain.
struct Daemon {
    bus: Bus,
    node: NodeId,
    heartbeat: bool,
    commands: Vec<Command>,
    last_tx_ns: u64,
    last_hb_ns: u64,
    period_ns: u64,
}

impl Daemon {
    fn new(daemon_node: u8) -> Daemon {
        Daemon {
            bus: Bus::open(BusConfig::new(&iface(), Filters::DAEMON)).expect("bus opens"),
            node: node(daemon_node),
            heartbeat: true,
            commands: Vec::new(),
            last_tx_ns: 0,
            last_hb_ns: 0,
            period_ns: 10_000_000,
        }
    }

    fn send(&mut self, m: Message) {
        self.bus.send(&m).expect("send");
    }

    fn command(&mut self, board: u8, seq: u8, duty: [u8; 4]) {
        let c = Command {
            node: node(board),
            seq,
            duty: duty.map(|d| Duty::new(d).unwrap()),
        };
        self.commands.retain(|x| x.node != c.node);
        self.commands.push(c);
        self.send(Message::Command(c));
    }

    /// One loop tick: heartbeat and commands every period, then every pending event to `f`.
    fn tick(&mut self, f: &mut impl FnMut(&BusEvent) -> bool) -> bool {
        let now = monotonic_ns();
        if now - self.last_tx_ns >= self.period_ns {
            self.last_tx_ns = now;
            if self.heartbeat {
                self.last_hb_ns = now;
                let hb = Message::Heartbeat {
                    node: self.node,
                    state: NmtState::Operational,
                };
                self.send(hb);
            }
            for c in self.commands.clone() {
                self.send(Message::Command(c));
            }
        }
        let mut hit = false;
        self.bus.drain(|ev| hit |= f(&ev));
        hit
    }

    /// Runs ticks until `f` returns true for an event (Some(elapsed)) or `timeout` passes (None).
    fn until(
        &mut self,
        timeout: Duration,
        mut f: impl FnMut(&BusEvent) -> bool,
    ) -> Option<Duration> {
        let start = monotonic_ns();
        let end = start + timeout.as_nanos() as u64;
        while monotonic_ns() < end {
            if self.tick(&mut f) {
                return Some(Duration::from_nanos(monotonic_ns() - start));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        None
    }

    /// Runs ticks for `d`, handing every event to `f`.
    fn run_for(&mut self, d: Duration, mut f: impl FnMut(&BusEvent)) {
        self.until(d, |e| {
            f(e);
            false
        });
    }
}

fn status_of(e: &BusEvent, board: u8, ch: u8) -> Option<driver_can::Status> {
    match e {
        BusEvent::Message {
            msg: Message::Status(s),
            ..
        } if s.node == node(board) && s.channel == Channel::new(ch).unwrap() => Some(*s),
        _ => None,
    }
}

fn heartbeat_of(e: &BusEvent, board: u8) -> Option<NmtState> {
    match e {
        BusEvent::Message {
            msg: Message::Heartbeat { node: n, state },
            ..
        } if *n == node(board) => Some(*state),
        _ => None,
    }
}

fn emcy_of(e: &BusEvent, board: u8) -> Option<driver_can::Emcy> {
    match e {
        BusEvent::Message {
            msg: Message::Emcy(x),
            ..
        } if x.node == node(board) => Some(*x),
        _ => None,
    }
}

fn start(d: &mut Daemon, board: u8) {
    let s = slow();
    d.until(ms(2000.0 * s), |e| {
        heartbeat_of(e, board) == Some(NmtState::PreOperational)
    })
    .expect("the board heartbeats pre-operational after boot");
    d.send(Message::Nmt {
        command: NmtCommand::Start,
        node: Some(node(board)),
    });
    d.until(ms(1000.0 * s), |e| {
        heartbeat_of(e, board) == Some(NmtState::Operational)
    })
    .expect("operational after NMT start");
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn nmt_start_then_duty_activates_after_the_thermal_delay_and_relaxes_after_duty_zero() {
    let _g = serial();
    let s = slow();
    let timeout = format!("{}", (200.0 * s) as u64);
    let _sim = Sim::spawn(&[
        "--board",
        "10:2",
        "--daemon-node",
        "120",
        "--activate-ms",
        "600",
        "--relax-ms",
        "900",
        "--heartbeat-timeout-ms",
        &timeout,
    ]);
    let mut d = Daemon::new(120);
    d.until(ms(2000.0 * s), |e| {
        heartbeat_of(e, 10) == Some(NmtState::PreOperational)
    })
    .expect("pre-operational heartbeat");
    // Pre-operational: commands are ignored and no status is sent.
    d.command(10, 1, [100, 0, 0, 0]);
    let mut statuses = 0;
    d.run_for(ms(300.0), |e| {
        statuses += usize::from(status_of(e, 10, 0).is_some())
    });
    assert_eq!(statuses, 0, "status frames before NMT start");
    d.commands.clear();

    d.send(Message::Nmt {
        command: NmtCommand::Start,
        node: None,
    });
    let st = d.until(ms(1000.0 * s), |e| status_of(e, 10, 0).is_some());
    assert!(st.is_some(), "status after NMT start");
    let mut cold = None;
    d.run_for(ms(100.0), |e| cold = status_of(e, 10, 0).or(cold));
    let cold = cold.expect("status of channel 0");
    assert!(!cold.activated && cold.duty == Duty::OFF, "{cold:?}");
    assert!(cold.faults.is_empty(), "{cold:?}");

    d.command(10, 2, [100, 0, 0, 0]);
    let mut last = None;
    let t_act = d
        .until(ms(3000.0 * s), |e| {
            let st = status_of(e, 10, 0);
            last = st.or(last);
            st.is_some_and(|x| x.activated)
        })
        .unwrap_or_else(|| panic!("channel 0 never activated; last status {last:?}"));
    assert!(
        t_act >= ms(450.0),
        "activated after {t_act:?}, the thermal delay is 600 ms"
    );
    let hot = last.unwrap();
    assert_eq!((hot.seq_seen, hot.duty), (2, Duty::FULL), "{hot:?}");
    assert!((900..=1100).contains(&hot.current_ma), "{hot:?}");
    assert!(hot.temperature_c() >= 69.0, "{hot:?}");
    let mut other = None;
    d.run_for(ms(60.0), |e| other = status_of(e, 10, 1).or(other));
    assert!(
        !other.expect("channel 1 status").activated,
        "channel 1 was never driven"
    );

    d.command(10, 3, [0, 0, 0, 0]);
    let t_rel = d
        .until(ms(4000.0 * s), |e| {
            status_of(e, 10, 0).is_some_and(|x| !x.activated)
        })
        .expect("channel 0 relaxes after duty 0");
    assert!(
        t_rel >= ms(650.0),
        "relaxed after {t_rel:?}, the relax delay is 900 ms"
    );
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn outputs_go_off_when_the_daemon_heartbeat_stops() {
    let _g = serial();
    let s = slow();
    let timeout_ms = 100.0 * s;
    let _sim = Sim::spawn(&[
        "--board",
        "11:1",
        "--daemon-node",
        "121",
        "--heartbeat-timeout-ms",
        &format!("{}", timeout_ms as u64),
    ]);
    let mut d = Daemon::new(121);
    start(&mut d, 11);
    d.command(11, 5, [60, 0, 0, 0]);
    d.until(ms(1000.0 * s), |e| {
        status_of(e, 11, 0).is_some_and(|x| x.duty.pct() == 60)
    })
    .expect("duty 60 applied");

    // The daemon dies for the heartbeat but its commands keep coming: outputs must go off anyway.
    d.heartbeat = false;
    let last_hb = d.last_hb_ns;
    let mut emcy_at = None;
    d.until(ms(timeout_ms * 5.0 + 500.0), |e| {
        if let (Some(x), BusEvent::Message { at, .. }) = (emcy_of(e, 11), e)
            && x.code == EmcyCode::CommandTimeout
        {
            assert_eq!(x.channel, None, "command timeout is board-wide");
            emcy_at = Some(at.mono_ns);
            return true;
        }
        false
    })
    .expect("EMCY command timeout");
    let after = Duration::from_nanos(emcy_at.unwrap().saturating_sub(last_hb));
    assert!(
        after >= ms(timeout_ms),
        "outputs off after {after:?}, before the timeout"
    );
    assert!(
        after <= ms(timeout_ms + 150.0 * s),
        "outputs off only after {after:?}"
    );
    let mut off = None;
    d.until(ms(500.0 * s), |e| {
        let x = status_of(e, 11, 0);
        off = off.or(x);
        x.is_some()
    });
    let off = off.expect("status after the timeout");
    assert_eq!(off.duty, Duty::OFF, "{off:?}");
    assert!(off.faults.contains(Faults::COMMAND_TIMEOUT), "{off:?}");

    // The heartbeat returns: the fault clears, and the commands drive the output again.
    d.heartbeat = true;
    d.until(ms(1000.0 * s), |e| {
        emcy_of(e, 11).is_some_and(|x| x.code == EmcyCode::NoError && x.channel.is_none())
    })
    .expect("EMCY no_error once the heartbeat is back");
    d.until(ms(1000.0 * s), |e| {
        status_of(e, 11, 0).is_some_and(|x| x.duty.pct() == 60 && x.faults.is_empty())
    })
    .expect("driven again by the next command");
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn injected_open_circuit_and_overcurrent_give_emcy_with_their_channel() {
    let _g = serial();
    let s = slow();
    let sim = Sim::spawn(&[
        "--board",
        "12:4",
        "--daemon-node",
        "122",
        "--heartbeat-timeout-ms",
        &format!("{}", (200.0 * s) as u64),
        "--fault",
        "0:12.3:overcurrent",
    ]);
    let mut d = Daemon::new(122);
    start(&mut d, 12);
    d.command(12, 1, [0, 0, 80, 0]);
    d.until(ms(1000.0 * s), |e| {
        status_of(e, 12, 2).is_some_and(|x| x.current_ma > 500)
    })
    .expect("channel 2 drives current");

    sim.inject("12.2:open-circuit");
    let mut emcy = None;
    d.until(ms(2000.0 * s), |e| {
        let x = emcy_of(e, 12).filter(|x| x.code == EmcyCode::OpenCircuit);
        emcy = emcy.or(x);
        x.is_some()
    })
    .expect("EMCY open circuit");
    assert_eq!(emcy.unwrap().channel, Channel::new(2), "{emcy:?}");
    d.until(ms(500.0 * s), |e| {
        status_of(e, 12, 2)
            .is_some_and(|x| x.faults.contains(Faults::OPEN_CIRCUIT) && x.current_ma == 0)
    })
    .expect("status shows the open circuit");

    // Channel 3 was shorted at start-up: driving it trips the output.
    d.command(12, 2, [0, 0, 80, 100]);
    let mut emcy = None;
    d.until(ms(2000.0 * s), |e| {
        let x = emcy_of(e, 12).filter(|x| x.code == EmcyCode::Overcurrent);
        emcy = emcy.or(x);
        x.is_some()
    })
    .expect("EMCY overcurrent");
    assert_eq!(emcy.unwrap().channel, Channel::new(3));
    d.until(ms(500.0 * s), |e| {
        status_of(e, 12, 3)
            .is_some_and(|x| x.faults.contains(Faults::OVERCURRENT) && x.duty == Duty::OFF)
    })
    .expect("the shorted output is off");
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn a_silent_board_is_noticed_while_the_others_keep_heartbeating() {
    let _g = serial();
    let s = slow();
    let _sim = Sim::spawn(&[
        "--board",
        "13:1",
        "--board",
        "14:1",
        "--daemon-node",
        "123",
        "--heartbeat-ms",
        "50",
        "--fault",
        "1.0:14:silent",
    ]);
    let mut d = Daemon::new(123);
    let mut mon = BoardMonitor::new();
    let mut seen_14 = 0;
    let lost_after = ms(150.0 * s).as_nanos() as u64;
    let mut lost_at = None;
    // Watch (1 s + boot) plus long enough to call node 14 lost: 3 heartbeat periods.
    let t0 = monotonic_ns();
    d.run_for(ms(2500.0 * s), |e| {
        mon.observe(e);
        seen_14 += usize::from(heartbeat_of(e, 14).is_some());
        let now = monotonic_ns();
        if seen_14 > 0 && lost_at.is_none() && mon.is_silent(node(14), now, lost_after) {
            lost_at = Some(now - t0);
        }
        assert!(
            now - t0 < ms(500.0 * s).as_nanos() as u64 || !mon.is_silent(node(13), now, lost_after),
            "node 13 must keep heartbeating"
        );
    });
    let now = monotonic_ns();
    assert!(
        seen_14 >= 3,
        "node 14 heartbeated before going silent ({seen_14} seen)"
    );
    let lost_at = Duration::from_nanos(lost_at.expect("node 14 noticed as silent"));
    assert!(
        lost_at >= ms(1000.0),
        "node 14 called silent at {lost_at:?}, before it went silent"
    );
    assert!(mon.is_silent(node(14), now, lost_after));
    assert!(
        !mon.is_silent(node(13), now, lost_after),
        "node 13 must keep heartbeating"
    );
    assert_eq!(mon.board(node(13)).state, Some(NmtState::PreOperational));
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn garbage_and_a_babbling_board_do_not_disturb_good_frames() {
    let _g = serial();
    let s = slow();
    let fps = if s > 1.0 { "800" } else { "4000" };
    let _sim = Sim::spawn(&[
        "--board",
        "15:2",
        "--board",
        "16:1",
        "--daemon-node",
        "124",
        "--heartbeat-timeout-ms",
        &format!("{}", (300.0 * s) as u64),
        "--babble-fps",
        fps,
        "--fault",
        "0:16:babble",
    ]);
    let mut d = Daemon::new(124);
    start(&mut d, 15);
    d.command(15, 9, [40, 0, 0, 0]);
    // A second socket sends garbage of every kind: extended ids, remote frames, wrong lengths,
    // reserved bits, ids that are not ours.
    let raw = socketcan::CanSocket::open(&iface()).unwrap();
    use socketcan::{EmbeddedFrame, ExtendedId, Socket, StandardId};
    let std_frame = |id: u16, data: &[u8]| {
        socketcan::CanFrame::new(StandardId::new(id).unwrap(), data).unwrap()
    };
    let garbage = [
        socketcan::CanFrame::new(ExtendedId::new(0x181).unwrap(), &[0; 8]).unwrap(),
        socketcan::CanFrame::new_remote(StandardId::new(0x18F).unwrap(), 8).unwrap(),
        std_frame(0x18F, &[0; 3]),
        std_frame(0x18F, &[0, 0, 0, 0, 0, 0, 0, 0x80]),
        std_frame(0x08F, &[1, 2]),
        std_frame(0x281, &[0; 8]),
        std_frame(0x70F, &[0x85]),
    ];

    let (mut good, mut bad_16, mut bad_other, mut wrong) = (0u32, 0u32, 0u32, Vec::new());
    let window = ms(2000.0 * s);
    let t0 = monotonic_ns();
    let mut next_garbage = 0;
    while monotonic_ns() - t0 < window.as_nanos() as u64 {
        for f in &garbage {
            if next_garbage % 4 == 0 {
                let _ = raw.write_frame(f);
            }
        }
        next_garbage += 1;
        d.tick(&mut |e| {
            match e {
                BusEvent::Message {
                    msg: Message::Status(st),
                    ..
                } if st.node == node(15) => {
                    if st.channel.get() < 2 && (st.seq_seen == 9 || st.seq_seen == 0) {
                        good += 1;
                    } else {
                        wrong.push(*st);
                    }
                }
                BusEvent::Invalid { frame, .. } if frame.id & 0x7F == 16 => bad_16 += 1,
                BusEvent::Invalid { frame, error, .. } => {
                    assert!(
                        frame.id & 0x7F == 0x0F || frame.id & 0x7F == 0x01,
                        "{frame:?}: {error}"
                    );
                    bad_other += 1;
                }
                _ => {}
            }
            false
        });
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(wrong.is_empty(), "misdecoded status frames: {wrong:?}");
    // 2 channels every 20 ms: 100 frames/s. Allow start-up and a slow guest, but not starvation.
    let expect = 100.0 * window.as_secs_f64() / s;
    assert!(
        f64::from(good) >= 0.5 * expect,
        "only {good} good status frames, expected ~{expect}"
    );
    assert!(
        bad_16 > 50,
        "the babble was not seen ({bad_16} invalid frames of node 16)"
    );
    assert!(bad_other > 10, "the garbage was not seen ({bad_other})");
    let st = d.bus.stats();
    assert!(st.rx_invalid >= u64::from(bad_16 + bad_other));
}

/// A reader that falls behind a flood loses frames in the kernel, and says how many: every frame
/// sent is either read or counted in `rx_dropped` (SO_RXQ_OVFL). Before, the loss was silent.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn frames_a_flood_overflows_are_counted_as_dropped() {
    let _g = serial();
    let mut tx = Bus::open(BusConfig::new(&iface(), Filters::ALL)).unwrap();
    let mut rx = Bus::open(BusConfig::new(&iface(), Filters::DAEMON)).unwrap();
    // Far more than the default receive buffer holds (a few hundred frames), unread meanwhile.
    let flood: u32 = 3000;
    let (mut sent, mut waits) = (0u32, 0u32);
    while sent < flood {
        match tx.send_frame(&Frame::new(0x1FF, &[sent as u8]).unwrap()) {
            Ok(()) => sent += 1,
            Err(driver_can::bus::SendError::QueueFull) if waits < 10_000 => {
                waits += 1;
                std::thread::sleep(Duration::from_micros(200));
            }
            Err(e) => panic!("sending frame {sent}: {e:?}"),
        }
    }
    let mut ours = 0u32;
    let mut read_all = |rx: &mut Bus| loop {
        let mut n = 0;
        rx.drain(|e| {
            n += 1;
            if let BusEvent::Invalid { frame, .. } = e
                && frame.id == 0x1FF
            {
                ours += 1;
            }
        });
        if n == 0 {
            break;
        }
    };
    read_all(&mut rx);
    // The kernel stamps its drop count on the next frame it queues: the frames already in the
    // buffer were queued before the drops. On a live bus the next heartbeat carries it.
    tx.send_frame(&Frame::new(0x1FF, &[0]).unwrap()).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    read_all(&mut rx);
    let flood = flood + 1;
    let st = rx.stats();
    println!(
        "flood of {flood}: {ours} read, {} dropped by the kernel",
        st.rx_dropped
    );
    assert!(
        st.rx_dropped > 0,
        "{ours} of {flood} read and none dropped: no overflow?"
    );
    assert!(ours > 0 && ours < flood, "{ours} of {flood} read");
    assert!(
        u64::from(ours) + st.rx_dropped >= u64::from(flood),
        "{flood} sent, {ours} read, {} counted dropped: some lost silently",
        st.rx_dropped
    );
}

/// Every test vector crosses vcan: valid frames decode as specified, invalid ones give their
/// error kind, and the kernel filter keeps identifiers that are not ours away entirely.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn the_test_vectors_cross_vcan() {
    let _g = serial();
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/test-vectors.json")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut tx = Bus::open(BusConfig::new(&iface(), Filters::ALL)).unwrap();
    let mut rx = Bus::open(BusConfig::new(&iface(), Filters::ALL)).unwrap();
    let (mut checked, mut filtered) = (0, 0);
    for v in doc["vectors"].as_array().unwrap() {
        let id =
            u16::from_str_radix(v["id"].as_str().unwrap().trim_start_matches("0x"), 16).unwrap();
        let hex = v["data"].as_str().unwrap();
        let data: Vec<u8> = (0..hex.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
            .collect();
        let Some(frame) = Frame::new(id, &data) else {
            continue;
        }; // id above 11 bits: cannot be sent
        tx.send_frame(&frame).unwrap();
        let mut got = None;
        for _ in 0..200 {
            rx.drain(|e| got = got.or(Some(e)));
            if got.is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let ours = [0x000u16, 0x080, 0x180, 0x200, 0x700].contains(&(id & 0x780)) || id == 0;
        let name = v["name"].as_str().unwrap();
        match got {
            None => {
                assert!(!ours, "{name}: frame {id:#x} did not arrive");
                filtered += 1;
            }
            Some(BusEvent::Message { msg, at }) => {
                assert!(
                    v.get("decoded").is_some(),
                    "{name}: decoded, but the vector says error"
                );
                assert_eq!(Ok(msg), protocol::decode(u32::from(id), &data), "{name}");
                // The kernel's receive time, on CLOCK_MONOTONIC: just before we read it.
                let now = monotonic_ns();
                assert!(at.mono_ns <= now, "{name}: timestamp {at:?} in the future");
                let age = now - at.mono_ns;
                assert!(age < 500_000_000, "{name}: timestamp {age} ns old");
                checked += 1;
            }
            Some(BusEvent::Invalid { error, .. }) => {
                assert_eq!(Some(error.kind()), v["error"].as_str(), "{name}");
                checked += 1;
            }
            Some(other) => panic!("{name}: unexpected {other:?}"),
        }
    }
    assert!(
        checked >= 40 && filtered >= 3,
        "checked {checked}, filtered {filtered}"
    );
}

fn ip(args: &str) {
    let ok = Proc::new("ip")
        .args(args.split(' '))
        .status()
        .expect("ip runs");
    assert!(ok.success(), "ip {args}");
}

/// The interface goes down and comes back; then it is deleted and re-created (a new ifindex).
/// Both times the bus reports it and carries frames again, without being reopened by the caller.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn the_bus_reopens_when_the_interface_comes_back() {
    let _g = serial();
    let s = slow();
    let name = "vcanreopen";
    let _ = Proc::new("ip")
        .args(["link", "del", name])
        .stderr(Stdio::null())
        .status();
    ip(&format!("link add dev {name} type vcan"));
    ip(&format!("link set up {name}"));
    let mut cfg = BusConfig::new(name, Filters::ALL);
    cfg.reopen_interval = ms(20.0);
    let mut rx = Bus::open(cfg.clone()).unwrap();
    let mut tx = Bus::open(cfg).unwrap();
    let hb = Message::Heartbeat {
        node: node(9),
        state: NmtState::Operational,
    };
    let wait = |rx: &mut Bus, tx: &mut Bus, want: &dyn Fn(&BusEvent) -> bool| -> bool {
        for _ in 0..(500.0 * s) as usize {
            let _ = tx.send(&hb); // tx reopens itself too: it drains
            tx.drain(|_| {});
            let mut hit = false;
            rx.drain(|e| hit |= want(&e));
            if hit {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    };
    let is_hb = |e: &BusEvent| matches!(e, BusEvent::Message { msg, .. } if *msg == hb);
    assert!(wait(&mut rx, &mut tx, &is_hb), "frames flow at first");

    for (down, up) in [
        (
            format!("link set down {name}"),
            format!("link set up {name}"),
        ),
        (
            format!("link del {name}"),
            format!("link add dev {name} type vcan"),
        ),
    ] {
        ip(&down);
        assert!(
            wait(&mut rx, &mut tx, &|e| matches!(e, BusEvent::Down { .. })),
            "after `ip {down}` the bus reports Down"
        );
        assert!(!rx.is_up());
        ip(&up);
        ip(&format!("link set up {name}"));
        assert!(
            wait(&mut rx, &mut tx, &|e| matches!(e, BusEvent::Reopened)),
            "after `ip {up}` the bus reopens"
        );
        assert!(
            wait(&mut rx, &mut tx, &is_hb),
            "frames flow again after `ip {up}`"
        );
    }
    assert_eq!(rx.stats().reopens, 2);
    ip(&format!("link del {name}"));
}

/// Error frames (here written to vcan by a raw socket, as a controller's driver would) arrive
/// as events with their meaning, between ordinary frames.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn error_frames_arrive_as_bus_events() {
    let _g = serial();
    use driver_can::bus::err;
    use socketcan::{CanErrorFrame, Socket};
    let mut rx = Bus::open(BusConfig::new(&iface(), Filters::DAEMON)).unwrap();
    let raw = socketcan::CanSocket::open(&iface()).unwrap();
    let frames = [
        CanErrorFrame::new_error(err::BUS_OFF, &[0; 8]).unwrap(),
        CanErrorFrame::new_error(
            err::CONTROLLER,
            &[0, err::CTRL_TX_PASSIVE, 0, 0, 0, 0, 128, 0],
        )
        .unwrap(),
        CanErrorFrame::new_error(err::RESTARTED, &[0; 8]).unwrap(),
    ];
    for f in &frames {
        raw.write_frame(f).unwrap();
    }
    let status = Message::Status(driver_can::Status {
        node: node(3),
        channel: Channel::new(0).unwrap(),
        seq_seen: 0,
        duty: Duty::OFF,
        current_ma: 0,
        temperature_dc: 250,
        activated: false,
        faults: Faults::NONE,
    });
    let mut tx = Bus::open(BusConfig::new(&iface(), Filters::ALL)).unwrap();
    tx.send(&status).unwrap();
    let mut got = Vec::new();
    for _ in 0..200 {
        rx.drain(|e| got.push(e));
        if got.len() >= 4 {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let errs: Vec<_> = got
        .iter()
        .filter_map(|e| match e {
            BusEvent::Error { frame, .. } => Some(*frame),
            _ => None,
        })
        .collect();
    assert_eq!(errs.len(), 3, "{got:?}");
    assert!(errs[0].bus_off());
    assert!(errs[1].error_passive() && errs[1].tx_errors == 128);
    assert!(errs[2].restarted());
    assert!(
        got.iter()
            .any(|e| matches!(e, BusEvent::Message { msg, .. } if *msg == status))
    );
    let _ = FC_STATUS;
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn sma_sim_stops_cleanly_on_sigterm() {
    let _g = serial();
    let mut sim = Sim::spawn(&["--board", "17:1"]);
    std::thread::sleep(ms(200.0));
    let st = sim.stop();
    assert!(st.success(), "sma-sim exit status {st:?}");
}

/// A frame that waited in the socket is stamped with its arrival, not with when it was read.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn receive_timestamps_are_the_kernels_arrival_times() {
    let _g = serial();
    let mut tx = Bus::open(BusConfig::new(&iface(), Filters::ALL)).unwrap();
    let mut rx = Bus::open(BusConfig::new(&iface(), Filters::ALL)).unwrap();
    let hb = Message::Heartbeat {
        node: node(8),
        state: NmtState::Stopped,
    };
    let sent = monotonic_ns();
    tx.send(&hb).unwrap();
    std::thread::sleep(ms(100.0));
    let mut at = None;
    let read = monotonic_ns();
    rx.drain(|e| {
        if let BusEvent::Message { msg, at: t } = e
            && msg == hb
        {
            at = Some(t.mono_ns);
        }
    });
    let at = at.expect("the heartbeat arrived");
    // Realtime -> monotonic conversion is good to microseconds, not nanoseconds.
    let slack = 1_000_000;
    assert!(
        at + slack >= sent,
        "stamped {} ns before it was sent",
        sent - at
    );
    assert!(
        at + 80_000_000 <= read,
        "stamped {} ns before the read: not the arrival",
        read - at
    );
}

/// A channel commanded to heat for longer than its on-time limit is switched off at the limit
/// and stays off while the command lasts; commanding duty 0 clears it.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn a_channel_never_heats_past_its_on_time_limit() {
    let _g = serial();
    let s = slow();
    let _sim = Sim::spawn(&[
        "--board",
        "18:1",
        "--daemon-node",
        "125",
        "--on-time-limit-ms",
        "300",
        "--activate-ms",
        "5000",
        "--heartbeat-timeout-ms",
        &format!("{}", (200.0 * s) as u64),
    ]);
    let mut d = Daemon::new(125);
    start(&mut d, 18);
    let sent = monotonic_ns();
    d.command(18, 1, [100, 0, 0, 0]);
    let mut at = None;
    d.until(ms(1500.0 * s), |e| {
        if let (Some(x), BusEvent::Message { at: t, .. }) = (emcy_of(e, 18), e)
            && x.code == EmcyCode::OnTimeLimit
        {
            assert_eq!(x.channel, Channel::new(0));
            at = Some(t.mono_ns);
            return true;
        }
        false
    })
    .expect("EMCY on-time limit");
    let after = Duration::from_nanos(at.unwrap() - sent);
    // At the limit: the board switches off up to 1 ms early, never late (the slack is the
    // EMCY's way to us through a loaded or emulated machine).
    assert!(
        after >= ms(290.0),
        "switched off after {after:?}, well before the 300 ms limit"
    );
    assert!(
        after <= ms(300.0 + 40.0 * s),
        "switched off only after {after:?}"
    );
    // Still commanded to 100 %: it must stay off.
    let mut heated = 0;
    let mut seen = 0;
    d.run_for(ms(400.0), |e| {
        if let Some(x) = status_of(e, 18, 0) {
            seen += 1;
            assert!(x.faults.contains(Faults::ON_TIME_LIMIT), "{x:?}");
            heated += usize::from(!x.duty.is_off());
        }
    });
    assert!(
        seen > 0 && heated == 0,
        "{heated} of {seen} status frames show heating past the limit"
    );
    d.command(18, 2, [0, 0, 0, 0]);
    d.until(ms(1000.0 * s), |e| {
        emcy_of(e, 18).is_some_and(|x| x.code == EmcyCode::NoError && x.channel == Channel::new(0))
    })
    .expect("EMCY no_error after duty 0");
}

#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn a_coil_held_too_hot_trips_overtemperature_and_comes_back_when_cool() {
    // Holding at full duty with no on-time limit (the hold ceiling at 100 %) settles the coil
    // near 126 degC with this timing: the board's overtemperature check (120 degC) is then the
    // only guard, and it must cut the output, say so, and give it back once the coil is cool.
    let _g = serial();
    let s = slow();
    let _sim = Sim::spawn(&[
        "--board",
        "19:1",
        "--daemon-node",
        "126",
        "--hold-ceiling-pct",
        "100",
        "--activate-ms",
        "300",
        "--relax-ms",
        "300",
        "--heartbeat-timeout-ms",
        &format!("{}", (200.0 * s) as u64),
    ]);
    let mut d = Daemon::new(126);
    start(&mut d, 19);
    d.command(19, 1, [100, 0, 0, 0]);
    let mut hottest = f32::MIN;
    let mut track = |e: &BusEvent| {
        if let Some(x) = status_of(e, 19, 0) {
            hottest = hottest.max(x.temperature_c());
        }
    };
    d.until(ms(4000.0 * s), |e| {
        track(e);
        emcy_of(e, 19)
            .is_some_and(|x| x.code == EmcyCode::Overtemperature && x.channel == Channel::new(0))
    })
    .expect("EMCY overtemperature on channel 0");
    d.until(ms(500.0 * s), |e| {
        track(e);
        status_of(e, 19, 0)
            .is_some_and(|x| x.faults.contains(Faults::OVERTEMPERATURE) && x.duty.is_off())
    })
    .expect("status shows the overtemperature with the output off, though 100 % is commanded");
    // It cools while still commanded: below the relax temperature the fault clears by itself.
    d.until(ms(4000.0 * s), |e| {
        track(e);
        emcy_of(e, 19).is_some_and(|x| x.code == EmcyCode::NoError && x.channel == Channel::new(0))
    })
    .expect("EMCY no_error once the coil has cooled");
    d.command(19, 2, [0, 0, 0, 0]);
    d.run_for(ms(200.0), &mut track);
    // Status frames sample the temperature every period, so the peak seen is a little under the
    // trip point; unguarded, the coil would have reached 126 degC.
    assert!(
        (115.0..121.0).contains(&hottest),
        "the hottest status showed {hottest} degC; the limit is 120"
    );
}

/// A reset that clears a latched overcurrent reports it: the boot-up heartbeat, then EMCY
/// no_error for the channel with an empty error register (PROTOCOL.md: faults send one when
/// they clear); after the restart the status says seq_seen 0 until a command is applied.
#[test]
#[ignore = "needs vcan: run through tests/vm/vcan-run (tests/run does)"]
fn a_reset_that_clears_a_latched_overcurrent_sends_emcy_no_error() {
    let _g = serial();
    let s = slow();
    let _sim = Sim::spawn(&[
        "--board",
        "15:4",
        "--daemon-node",
        "124",
        "--heartbeat-timeout-ms",
        &format!("{}", (200.0 * s) as u64),
        "--fault",
        "0:15.1:overcurrent",
    ]);
    let mut d = Daemon::new(124);
    start(&mut d, 15);
    d.command(15, 7, [0, 100, 0, 0]);
    d.until(ms(2000.0 * s), |e| {
        emcy_of(e, 15).is_some_and(|x| x.code == EmcyCode::Overcurrent)
    })
    .expect("EMCY overcurrent");
    d.until(ms(1000.0 * s), |e| {
        status_of(e, 15, 1)
            .is_some_and(|x| x.faults.contains(Faults::OVERCURRENT) && x.seq_seen == 7)
    })
    .expect("latched, in the status");

    d.commands.clear();
    d.send(Message::Nmt {
        command: NmtCommand::ResetNode,
        node: Some(node(15)),
    });
    let mut seen = Vec::new();
    d.until(ms(2000.0 * s), |e| {
        if let Some(st) = heartbeat_of(e, 15) {
            seen.push(format!("heartbeat {st:?}"));
        }
        if let Some(x) = emcy_of(e, 15) {
            seen.push(format!(
                "emcy {:?} {:?} {:#04x}",
                x.code,
                x.channel,
                x.register.bits()
            ));
        }
        let boot = seen.iter().position(|s| s == "heartbeat BootUp");
        boot.is_some_and(|b| seen[b..].iter().any(|s| s.starts_with("emcy")))
    })
    .unwrap_or_else(|| panic!("no EMCY after the reset: {:?}", &seen[..seen.len().min(8)]));
    let boot = seen.iter().position(|s| s == "heartbeat BootUp");
    let cleared = seen
        .iter()
        .position(|s| s == "emcy NoError Some(Channel(1)) 0x00");
    assert!(
        matches!((boot, cleared), (Some(b), Some(c)) if b < c),
        "boot-up, then EMCY no_error for channel 1 with register 0: {seen:?}"
    );
    // Started again: the status of a fresh board, nothing applied yet.
    start(&mut d, 15);
    d.until(ms(1000.0 * s), |e| {
        status_of(e, 15, 1).is_some_and(|x| x.faults == Faults::NONE && x.seq_seen == 0)
    })
    .expect("after the reset: no fault, seq_seen 0");
}
