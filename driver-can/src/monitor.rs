//! What the daemon knows about each board, kept up to date from bus events without allocating:
//! last heartbeat (to notice a silent board), NMT state, the latest status of every channel,
//! the faults its EMCYs reported, and how many invalid frames it sent.

use crate::bus::BusEvent;
use crate::protocol::{Channel, EmcyCode, Faults, MAX_CHANNELS, Message, NmtState, NodeId, Status};

/// One board as seen from the bus.
#[derive(Debug, Clone, Copy, Default)]
pub struct BoardView {
    /// Kernel receive time of its last heartbeat, CLOCK_MONOTONIC ns.
    pub last_heartbeat_ns: Option<u64>,
    pub state: Option<NmtState>,
    /// Latest status per channel, with its receive time.
    pub status: [Option<(Status, u64)>; MAX_CHANNELS],
    /// Faults reported by EMCY and not cleared since, per channel (board-wide ones on all).
    pub emcy_faults: [Faults; MAX_CHANNELS],
    /// Invalid frames on this board's identifiers.
    pub invalid_frames: u64,
}

/// Every node 1..=127, in a fixed table: `observe` never allocates.
#[derive(Debug, Clone)]
pub struct BoardMonitor {
    boards: [BoardView; 128],
}

impl Default for BoardMonitor {
    fn default() -> Self {
        Self::new()
    }
}

impl BoardMonitor {
    pub fn new() -> BoardMonitor {
        BoardMonitor {
            boards: [BoardView::default(); 128],
        }
    }

    pub fn board(&self, node: NodeId) -> &BoardView {
        &self.boards[usize::from(node.get())]
    }

    /// Updates the table from one bus event.
    pub fn observe(&mut self, ev: &BusEvent) {
        match *ev {
            BusEvent::Message { msg, at } => match msg {
                Message::Heartbeat { node, state } => {
                    let b = &mut self.boards[usize::from(node.get())];
                    b.last_heartbeat_ns = Some(at.mono_ns);
                    b.state = Some(state);
                    if state == NmtState::BootUp {
                        b.emcy_faults = [Faults::NONE; MAX_CHANNELS]; // a reset clears them
                    }
                }
                Message::Status(s) => {
                    self.boards[usize::from(s.node.get())].status[s.channel.index()] =
                        Some((s, at.mono_ns));
                }
                Message::Emcy(e) => {
                    let b = &mut self.boards[usize::from(e.node.get())];
                    let chans = match e.channel {
                        Some(c) => c.index()..c.index() + 1,
                        None => 0..MAX_CHANNELS,
                    };
                    for f in &mut b.emcy_faults[chans] {
                        if e.code == EmcyCode::NoError {
                            *f = Faults::NONE;
                        } else {
                            f.insert(e.code.fault());
                        }
                    }
                }
                Message::Nmt { .. } | Message::Command(_) => {}
            },
            BusEvent::Invalid { frame, .. } => {
                let n = usize::from(frame.id & 0x7F);
                if n != 0 {
                    self.boards[n].invalid_frames += 1;
                }
            }
            _ => {}
        }
    }

    /// Silent: never heard, or no heartbeat for longer than `timeout_ns` (3 heartbeat periods
    /// is the usual choice).
    pub fn is_silent(&self, node: NodeId, now_ns: u64, timeout_ns: u64) -> bool {
        self.board(node)
            .last_heartbeat_ns
            .is_none_or(|t| now_ns.saturating_sub(t) > timeout_ns)
    }

    /// The latest status of a channel.
    pub fn status(&self, node: NodeId, channel: Channel) -> Option<Status> {
        self.board(node).status[channel.index()].map(|(s, _)| s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::RxTime;
    use crate::protocol::{Duty, Emcy, ErrorRegister};

    fn at(ms: u64) -> RxTime {
        RxTime {
            mono_ns: ms * 1_000_000,
        }
    }

    #[test]
    fn heartbeats_status_and_emcy_are_tracked() {
        let n = NodeId::new(4).unwrap();
        let ch = Channel::new(1).unwrap();
        let mut m = BoardMonitor::new();
        assert!(m.is_silent(n, 0, 150_000_000), "never heard is silent");
        m.observe(&BusEvent::Message {
            msg: Message::Heartbeat {
                node: n,
                state: NmtState::Operational,
            },
            at: at(1000),
        });
        assert!(!m.is_silent(n, 1100 * 1_000_000, 150_000_000));
        assert!(m.is_silent(n, 1200 * 1_000_000, 150_000_000));
        let s = Status {
            node: n,
            channel: ch,
            seq_seen: 3,
            duty: Duty::FULL,
            current_ma: 900,
            temperature_dc: 720,
            activated: true,
            faults: Faults::NONE,
        };
        m.observe(&BusEvent::Message {
            msg: Message::Status(s),
            at: at(1001),
        });
        assert_eq!(m.status(n, ch), Some(s));
        let emcy = |code, channel| BusEvent::Message {
            msg: Message::Emcy(Emcy {
                node: n,
                code,
                register: ErrorRegister::NONE,
                channel,
            }),
            at: at(1002),
        };
        m.observe(&emcy(EmcyCode::OpenCircuit, Some(ch)));
        assert_eq!(m.board(n).emcy_faults[1], Faults::OPEN_CIRCUIT);
        assert_eq!(m.board(n).emcy_faults[0], Faults::NONE);
        m.observe(&emcy(EmcyCode::CommandTimeout, None));
        assert!(m.board(n).emcy_faults[0].contains(Faults::COMMAND_TIMEOUT));
        m.observe(&emcy(EmcyCode::NoError, Some(ch)));
        assert_eq!(m.board(n).emcy_faults[1], Faults::NONE);
    }
}
