//! sma-sim: simulated SMA driver boards on a real CAN interface (vcan in tests).
//!
//! Each board is a real protocol node with its own CAN socket: it heartbeats, obeys NMT, applies
//! commands, runs a thermal model per channel, watches the daemon's heartbeat and reports faults.
//! Faults can be injected at start-up or at a time (`--fault`), and while running by appending a
//! line to the `--control` file.

use anyhow::{Context, Result, bail};
use clap::Parser;
use driver_can::bus::{Bus, BusConfig, BusEvent, Filters, monotonic_ns};
use driver_can::sim::{Board, BoardParams, Injection, ThermalParams, babble_frame};
use driver_can::{Duty, MAX_CHANNELS, NodeId};
use std::io::{Read, Seek, SeekFrom};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "sma-sim",
    about = "Simulated SMA driver boards speaking the softgait CAN protocol"
)]
struct Args {
    /// CAN interface.
    #[arg(long, default_value = "vcan0")]
    iface: String,
    /// A board as NODE or NODE:CHANNELS (1..=4 channels, default 4); repeat for more boards.
    #[arg(long = "board", default_value = "1:4")]
    boards: Vec<String>,
    /// Node id of the daemon, whose heartbeat the boards watch.
    #[arg(long, default_value_t = 127)]
    daemon_node: u8,
    /// Milliseconds between a board's status frames (one per channel: duty, current,
    /// temperature, faults); 0 is taken as 1.
    #[arg(long, value_name = "MS", default_value_t = 20)]
    status_ms: u64,
    /// Milliseconds between a board's own heartbeats; 0 is taken as 1.
    #[arg(long, value_name = "MS", default_value_t = 50)]
    heartbeat_ms: u64,
    /// Outputs go off when the daemon's heartbeat is missing this long.
    #[arg(long, default_value_t = 100)]
    heartbeat_timeout_ms: u64,
    /// A channel is never driven above the hold ceiling continuously longer than this.
    #[arg(long, default_value_t = 2000)]
    on_time_limit_ms: u64,
    /// Duties at or below this percent are holding: not limited in time (overtemperature
    /// still guards them).
    #[arg(long, default_value_t = driver_can::sim::DEFAULT_HOLD_CEILING_PCT, value_parser = clap::value_parser!(u8).range(0..=100))]
    hold_ceiling_pct: u8,
    /// Time from ambient to activation at full duty.
    #[arg(long, default_value_t = 1000)]
    activate_ms: u64,
    /// Time from activation to relaxing, unpowered.
    #[arg(long, default_value_t = 2500)]
    relax_ms: u64,
    /// A slow (or fast) coil: NODE.CHANNEL:FACTOR heats and cools FACTOR times slower than
    /// --activate-ms and --relax-ms say (0.1..=20). Repeatable.
    #[arg(long = "slow", value_name = "NODE.CHANNEL:FACTOR")]
    slow: Vec<String>,
    /// Frames per second a babbling board sends.
    #[arg(long, default_value_t = 2000)]
    babble_fps: u32,
    /// A fault at a time: SECONDS:NODE[.CHANNEL]:KIND, KIND one of open-circuit, overcurrent,
    /// silent, babble, clear. SECONDS 0 is at start-up. Repeatable.
    #[arg(long = "fault")]
    faults: Vec<String>,
    /// A file the simulator watches: each line appended, NODE[.CHANNEL]:KIND, injects a fault now.
    #[arg(long)]
    control: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy)]
struct Fault {
    at_ns: u64,
    node: NodeId,
    channel: Option<usize>,
    what: Injection,
}

fn parse_target_kind(s: &str) -> Result<(NodeId, Option<usize>, Injection)> {
    let (target, kind) = s
        .split_once(':')
        .with_context(|| format!("fault {s:?}: expected NODE[.CHANNEL]:KIND"))?;
    let (node, ch) = match target.split_once('.') {
        Some((n, c)) => (n, Some(c)),
        None => (target, None),
    };
    let node: u8 = node
        .trim()
        .parse()
        .with_context(|| format!("fault {s:?}: node {node:?} is not a number"))?;
    let node =
        NodeId::new(node).with_context(|| format!("fault {s:?}: node {node} outside 1..=127"))?;
    let channel = match ch {
        Some(c) => Some(
            c.trim()
                .parse::<usize>()
                .with_context(|| format!("fault {s:?}: channel {c:?} is not a number"))?,
        ),
        None => None,
    };
    let what = Injection::parse(kind.trim()).with_context(|| {
        format!(
            "fault {s:?}: unknown kind {kind:?} (open-circuit, overcurrent, silent, babble, clear)"
        )
    })?;
    Ok((node, channel, what))
}

fn parse_fault(s: &str, start_ns: u64) -> Result<Fault> {
    let (at, rest) = s
        .split_once(':')
        .with_context(|| format!("--fault {s:?}: expected SECONDS:NODE[.CHANNEL]:KIND"))?;
    let secs: f64 = at
        .parse()
        .with_context(|| format!("--fault {s:?}: time {at:?} is not a number of seconds"))?;
    if !(0.0..1e6).contains(&secs) {
        bail!("--fault {s:?}: time {secs} s out of range");
    }
    let (node, channel, what) = parse_target_kind(rest)?;
    Ok(Fault {
        at_ns: start_ns + (secs * 1e9) as u64,
        node,
        channel,
        what,
    })
}

/// `--slow NODE.CHANNEL:FACTOR`.
fn parse_slow(s: &str) -> Result<(NodeId, usize, f64)> {
    let (target, factor) = s
        .split_once(':')
        .with_context(|| format!("--slow {s:?}: expected NODE.CHANNEL:FACTOR"))?;
    let (n, c) = target
        .split_once('.')
        .with_context(|| format!("--slow {s:?}: expected NODE.CHANNEL:FACTOR"))?;
    let n: u8 = n
        .trim()
        .parse()
        .with_context(|| format!("--slow {s:?}: node {n:?} is not a number"))?;
    let node = NodeId::new(n).with_context(|| format!("--slow {s:?}: node {n} outside 1..=127"))?;
    let channel: usize = c
        .trim()
        .parse()
        .with_context(|| format!("--slow {s:?}: channel {c:?} is not a number"))?;
    let factor: f64 = factor
        .trim()
        .parse()
        .with_context(|| format!("--slow {s:?}: factor {factor:?} is not a number"))?;
    Ok((node, channel, factor))
}

fn parse_board(s: &str) -> Result<(NodeId, usize)> {
    let (n, c) = s.split_once(':').unwrap_or((s, "4"));
    let n: u8 = n
        .parse()
        .with_context(|| format!("--board {s:?}: node {n:?} is not a number"))?;
    let node =
        NodeId::new(n).with_context(|| format!("--board {s:?}: node {n} outside 1..=127"))?;
    let c: usize = c
        .parse()
        .with_context(|| format!("--board {s:?}: channels {c:?} is not a number"))?;
    if c == 0 || c > MAX_CHANNELS {
        bail!("--board {s:?}: {c} channels, a board has 1..={MAX_CHANNELS}");
    }
    Ok((node, c))
}

struct Sim {
    boards: Vec<(Board, Bus)>,
}

impl Sim {
    fn inject(&mut self, node: NodeId, channel: Option<usize>, what: Injection) -> Result<()> {
        let Some((b, _)) = self.boards.iter_mut().find(|(b, _)| b.node == node) else {
            bail!("no board {node}");
        };
        b.inject(what, channel)?;
        eprintln!(
            "sma-sim: board {node}{}: {what:?}",
            channel.map(|c| format!(" channel {c}")).unwrap_or_default()
        );
        Ok(())
    }
}

/// Reads what was appended to the control file since the last call.
struct Control {
    path: PathBuf,
    offset: u64,
    partial: String,
}

impl Control {
    fn poll(&mut self) -> Vec<String> {
        let Ok(mut f) = std::fs::File::open(&self.path) else {
            return Vec::new();
        };
        let len = f.metadata().map(|m| m.len()).unwrap_or(0);
        if len < self.offset {
            self.offset = 0; // truncated: start over
        }
        if len == self.offset || f.seek(SeekFrom::Start(self.offset)).is_err() {
            return Vec::new();
        }
        let mut buf = String::new();
        if f.read_to_string(&mut buf).is_err() {
            return Vec::new();
        }
        self.offset += buf.len() as u64;
        self.partial.push_str(&buf);
        let mut lines = Vec::new();
        while let Some(i) = self.partial.find('\n') {
            let line: String = self.partial.drain(..=i).collect();
            let line = line.trim();
            if !line.is_empty() && !line.starts_with('#') {
                lines.push(line.to_owned());
            }
        }
        lines
    }
}

fn main() -> Result<()> {
    let args = Args::parse();
    let term = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&term))
            .context("installing signal handlers")?;
    }
    let ms = Duration::from_millis;
    let params = BoardParams {
        channels: MAX_CHANNELS,
        thermal: ThermalParams {
            activate_time: ms(args.activate_ms),
            relax_time: ms(args.relax_ms),
            ..ThermalParams::default()
        },
        daemon_node: NodeId::new(args.daemon_node)
            .with_context(|| format!("--daemon-node {} outside 1..=127", args.daemon_node))?,
        status_period: ms(args.status_ms.max(1)),
        heartbeat_period: ms(args.heartbeat_ms.max(1)),
        heartbeat_timeout: ms(args.heartbeat_timeout_ms),
        on_time_limit: ms(args.on_time_limit_ms),
        hold_ceiling: Duty::saturating(args.hold_ceiling_pct),
        babble_fps: args.babble_fps,
    };
    // Every argument is checked before any socket opens.
    let start = monotonic_ns();
    let mut layout: Vec<(NodeId, usize)> = Vec::new();
    for s in &args.boards {
        let (node, channels) = parse_board(s)?;
        if layout.iter().any(|(n, _)| *n == node) {
            bail!("--board {s:?}: node {node} given twice");
        }
        layout.push((node, channels));
    }
    let mut timed: Vec<Fault> = args
        .faults
        .iter()
        .map(|f| parse_fault(f, start))
        .collect::<Result<_>>()?;
    for (f, text) in timed.iter().zip(&args.faults) {
        let Some((_, channels)) = layout.iter().find(|(n, _)| *n == f.node) else {
            bail!(
                "--fault {text:?}: no board {} (boards: {:?})",
                f.node,
                args.boards
            );
        };
        if let Some(c) = f.channel
            && c >= *channels
        {
            bail!(
                "--fault {text:?}: board {} has no channel {c} (it has {channels})",
                f.node
            );
        }
    }
    let slow: Vec<(NodeId, usize, f64)> = args
        .slow
        .iter()
        .map(|s| parse_slow(s))
        .collect::<Result<_>>()?;
    for ((node, ..), text) in slow.iter().zip(&args.slow) {
        if !layout.iter().any(|(n, _)| n == node) {
            bail!(
                "--slow {text:?}: no board {node} (boards: {:?})",
                args.boards
            );
        }
    }
    // The boards are made (and --slow applied) before any socket opens.
    let mut boards = Vec::new();
    for (node, channels) in layout {
        let mut board = Board::new(node, BoardParams { channels, ..params }, start)?;
        for ((_, channel, factor), text) in slow
            .iter()
            .zip(&args.slow)
            .filter(|((n, ..), _)| *n == node)
        {
            board
                .set_slowness(*channel, *factor)
                .with_context(|| format!("--slow {text:?}"))?;
        }
        boards.push(board);
    }
    let mut sim = Sim { boards: Vec::new() };
    for board in boards {
        let bus = Bus::open(BusConfig::new(&args.iface, Filters::BOARD))
            .with_context(|| format!("board {}", board.node))?;
        sim.boards.push((board, bus));
    }
    timed.sort_by_key(|f| f.at_ns);
    let mut control = args.control.clone().map(|path| {
        // Only what is appended after start-up counts.
        let offset = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        Control {
            path,
            offset,
            partial: String::new(),
        }
    });
    let mut next_control_ns = start;
    let mut babble_i = 0u64;
    let mut dropped = 0u64;
    println!(
        "sma-sim: ready on {} with boards {}",
        args.iface,
        sim.boards
            .iter()
            .map(|(b, _)| b.node.to_string())
            .collect::<Vec<_>>()
            .join(",")
    );

    while !term.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        while let Some(f) = timed.first().copied().filter(|f| f.at_ns <= now) {
            timed.remove(0);
            sim.inject(f.node, f.channel, f.what)?;
        }
        if let Some(c) = control.as_mut()
            && now >= next_control_ns
        {
            next_control_ns = now + 20_000_000;
            for line in c.poll() {
                match parse_target_kind(&line).and_then(|(n, ch, w)| sim.inject(n, ch, w)) {
                    Ok(()) => {}
                    Err(e) => eprintln!("sma-sim: control line {line:?} ignored: {e:#}"),
                }
            }
        }
        let mut babbling = false;
        for (board, bus) in &mut sim.boards {
            bus.drain(|ev| match ev {
                BusEvent::Message { msg, at } => board.on_message(&msg, at.mono_ns),
                BusEvent::Down { errno } => {
                    eprintln!(
                        "sma-sim: board {}: {} is down (errno {errno})",
                        board.node, args.iface
                    )
                }
                BusEvent::Reopened => eprintln!("sma-sim: board {}: interface back", board.node),
                _ => {}
            });
            let now = monotonic_ns();
            for m in board.step(now) {
                if let driver_can::Message::Emcy(e) = m {
                    let ch = e.channel.map_or("board".into(), |c| format!("channel {c}"));
                    eprintln!("sma-sim: board {} {ch}: EMCY {}", e.node, e.code.name());
                }
                if bus.send(m).is_err() {
                    dropped += 1;
                }
            }
            let due = board.babble_due(now).min(10_000);
            babbling |= board.is_babbling();
            for _ in 0..due {
                babble_i += 1;
                if bus.send_frame(&babble_frame(board.node, babble_i)).is_err() {
                    dropped += 1;
                }
            }
        }
        // Sleep until a board needs stepping or a frame arrives (at most 5 ms: thermal steps).
        let now = monotonic_ns();
        let next = sim
            .boards
            .iter()
            .map(|(b, _)| b.next_deadline_ns())
            .min()
            .unwrap_or(now);
        let max_ms = if babbling { 1 } else { 5 };
        let wait_ms = (next.saturating_sub(now) / 1_000_000).min(max_ms) as i32;
        let mut fds: Vec<libc::pollfd> = sim
            .boards
            .iter()
            .filter_map(|(_, bus)| bus.raw_fd())
            .map(|fd| libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        // SAFETY: fds is a valid array of pollfd for the duration of the call.
        unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, wait_ms.max(0)) };
    }
    eprintln!("sma-sim: stopping, every output off ({dropped} frames dropped on full queues)");
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    #[test]
    fn every_option_has_help() {
        let cmd = super::Args::command();
        cmd.clone().debug_assert();
        let bare: Vec<_> = cmd
            .get_arguments()
            .filter(|a| !a.is_hide_set() && a.get_help().is_none())
            .map(|a| a.get_id().to_string())
            .collect();
        assert_eq!(bare, Vec::<String>::new());
    }
}
