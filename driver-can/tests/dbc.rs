//! `sma.dbc` is rendered from this generator, so the DBC cannot drift from the codec's layout.
//! `SOFTGAIT_BLESS=1 cargo test -p driver-can --test dbc` rewrites the file after a protocol change.

use driver_can::protocol::{
    EmcyCode, FC_COMMAND, FC_EMCY, FC_HEARTBEAT, FC_STATUS, LEN_COMMAND, LEN_EMCY, LEN_HEARTBEAT,
    LEN_NMT, LEN_STATUS, MAX_CHANNELS,
};
use driver_can::{NmtCommand, NmtState, NodeId};
use std::fmt::Write;

/// Board nodes the DBC lists (the codec accepts 1..=127; analysers need concrete ids).
const BOARDS: std::ops::RangeInclusive<u8> = 1..=16;

fn render() -> String {
    let daemon = NodeId::DAEMON_DEFAULT.get();
    let boards: Vec<String> = BOARDS.map(|n| format!("Board{n}")).collect();
    let all_boards = boards.join(",");
    let mut s = String::new();
    let w = &mut s;
    writeln!(w, "VERSION \"softgait-sma-1\"\n").unwrap();
    writeln!(w, "NS_ :\n\tCM_\n\tVAL_\n\tBA_DEF_\n\tBA_\n\nBS_:\n").unwrap();
    writeln!(w, "BU_: Daemon {}\n", boards.join(" ")).unwrap();

    writeln!(w, "BO_ 0 NMT: {LEN_NMT} Daemon").unwrap();
    writeln!(w, " SG_ Command : 0|8@1+ (1,0) [0|255] \"\" {all_boards}").unwrap();
    writeln!(w, " SG_ Node : 8|8@1+ (1,0) [0|127] \"\" {all_boards}\n").unwrap();

    for n in BOARDS {
        let b = format!("Board{n}");
        writeln!(w, "BO_ {} EMCY_{n}: {LEN_EMCY} {b}", FC_EMCY + u16::from(n)).unwrap();
        writeln!(w, " SG_ ErrorCode : 0|16@1+ (1,0) [0|65535] \"\" Daemon").unwrap();
        // The defined register bits 0, 1, 3, 4, 7 are at most 155; a reserved bit below that
        // (voltage, 4) is inside the byte, which a range cannot see.
        writeln!(w, " SG_ ErrorRegister : 16|8@1+ (1,0) [0|155] \"\" Daemon").unwrap();
        writeln!(w, " SG_ Channel : 24|8@1+ (1,0) [0|255] \"\" Daemon").unwrap();
        writeln!(w, " SG_ Reserved : 32|32@1+ (1,0) [0|0] \"\" Daemon\n").unwrap();

        writeln!(
            w,
            "BO_ {} Status_{n}: {LEN_STATUS} {b}",
            FC_STATUS + u16::from(n)
        )
        .unwrap();
        let max_ch = MAX_CHANNELS - 1;
        writeln!(w, " SG_ Channel : 0|8@1+ (1,0) [0|{max_ch}] \"\" Daemon").unwrap();
        writeln!(w, " SG_ SeqSeen : 8|8@1+ (1,0) [0|255] \"\" Daemon").unwrap();
        writeln!(w, " SG_ Duty : 16|8@1+ (1,0) [0|100] \"%\" Daemon").unwrap();
        writeln!(w, " SG_ Current : 24|16@1+ (1,0) [0|65535] \"mA\" Daemon").unwrap();
        writeln!(
            w,
            " SG_ Temperature : 40|16@1- (0.1,0) [-3276.8|3276.7] \"degC\" Daemon"
        )
        .unwrap();
        for (bit, name) in [
            "Activated",
            "OpenCircuit",
            "Overcurrent",
            "Overtemperature",
            "OnTimeLimit",
            "CommandTimeout",
        ]
        .iter()
        .enumerate()
        {
            writeln!(w, " SG_ {name} : {}|1@1+ (1,0) [0|1] \"\" Daemon", 56 + bit).unwrap();
        }
        writeln!(w, " SG_ Reserved : 62|2@1+ (1,0) [0|0] \"\" Daemon\n").unwrap();

        writeln!(
            w,
            "BO_ {} Command_{n}: {LEN_COMMAND} Daemon",
            FC_COMMAND + u16::from(n)
        )
        .unwrap();
        writeln!(w, " SG_ Seq : 0|8@1+ (1,0) [0|255] \"\" {b}").unwrap();
        for ch in 0..MAX_CHANNELS {
            writeln!(
                w,
                " SG_ Duty{ch} : {}|8@1+ (1,0) [0|100] \"%\" {b}",
                8 + 8 * ch
            )
            .unwrap();
        }
        writeln!(w).unwrap();

        writeln!(
            w,
            "BO_ {} Heartbeat_{n}: {LEN_HEARTBEAT} {b}",
            FC_HEARTBEAT + u16::from(n)
        )
        .unwrap();
        writeln!(w, " SG_ State : 0|7@1+ (1,0) [0|127] \"\" Daemon").unwrap();
        writeln!(w, " SG_ Toggle : 7|1@1+ (1,0) [0|0] \"\" Daemon\n").unwrap();
    }
    let hb_daemon = FC_HEARTBEAT + u16::from(daemon);
    writeln!(
        w,
        "BO_ {hb_daemon} Heartbeat_Daemon: {LEN_HEARTBEAT} Daemon"
    )
    .unwrap();
    writeln!(w, " SG_ State : 0|7@1+ (1,0) [0|127] \"\" {all_boards}").unwrap();
    writeln!(w, " SG_ Toggle : 7|1@1+ (1,0) [0|0] \"\" {all_boards}\n").unwrap();

    writeln!(w, "CM_ \"softgait SMA driver protocol: see driver-can/PROTOCOL.md. CiA 301 identifiers; boards 1-16 listed, the protocol allows nodes 1-127. A frame is valid only if every signal is within its range and every signal with value descriptions takes one of them (Reserved and Toggle: 0 only).\";").unwrap();
    writeln!(
        w,
        "CM_ BO_ 0 \"NMT from the daemon; Node 0 addresses every board.\";"
    )
    .unwrap();
    writeln!(w, "CM_ BO_ {hb_daemon} \"The daemon's heartbeat (node {daemon}); boards switch every output off when it stops.\";").unwrap();
    for n in BOARDS {
        let (e, st, c) = (
            FC_EMCY + u16::from(n),
            FC_STATUS + u16::from(n),
            FC_COMMAND + u16::from(n),
        );
        writeln!(w, "CM_ BO_ {e} \"Fault of board {n}; Channel 255 = board-wide. Bytes 4-7 are reserved (zero).\";").unwrap();
        writeln!(w, "CM_ BO_ {st} \"Status of one channel of board {n}, every channel every status period. Bits 62-63 reserved (zero).\";").unwrap();
        writeln!(
            w,
            "CM_ SG_ {st} Duty \"Duty applied now (0 in the safe state).\";"
        )
        .unwrap();
        writeln!(
            w,
            "CM_ SG_ {st} SeqSeen \"Seq of the last command applied.\";"
        )
        .unwrap();
        writeln!(
            w,
            "CM_ BO_ {c} \"Heating duty per channel for board {n}.\";"
        )
        .unwrap();
    }
    writeln!(w).unwrap();

    let nmt: Vec<String> = [
        NmtCommand::Start,
        NmtCommand::Stop,
        NmtCommand::EnterPreOperational,
        NmtCommand::ResetNode,
        NmtCommand::ResetCommunication,
    ]
    .iter()
    .map(|c| format!("{} \"{}\"", *c as u8, c.name()))
    .collect();
    writeln!(w, "VAL_ 0 Command {} ;", nmt.join(" ")).unwrap();
    let states: Vec<String> = [
        NmtState::BootUp,
        NmtState::Stopped,
        NmtState::Operational,
        NmtState::PreOperational,
    ]
    .iter()
    .map(|s| format!("{} \"{}\"", *s as u8, s.name()))
    .collect();
    let codes: Vec<String> = [
        EmcyCode::NoError,
        EmcyCode::Overcurrent,
        EmcyCode::Overtemperature,
        EmcyCode::CommandTimeout,
        EmcyCode::OpenCircuit,
        EmcyCode::OnTimeLimit,
    ]
    .iter()
    .map(|c| format!("{} \"{}\"", *c as u16, c.name()))
    .collect();
    // [0|0] reads as "no range" to DBC tools: the one value description says 0 is the only one.
    let zero = "0 \"reserved_zero\" ;";
    for n in BOARDS {
        let e = FC_EMCY + u16::from(n);
        writeln!(w, "VAL_ {e} ErrorCode {} ;", codes.join(" ")).unwrap();
        writeln!(w, "VAL_ {e} Reserved {zero}").unwrap();
        writeln!(w, "VAL_ {} Reserved {zero}", FC_STATUS + u16::from(n)).unwrap();
        writeln!(w, "VAL_ {} Toggle {zero}", FC_HEARTBEAT + u16::from(n)).unwrap();
        writeln!(
            w,
            "VAL_ {e} Channel 0 \"channel_0\" 1 \"channel_1\" 2 \"channel_2\" 3 \"channel_3\" 255 \"board_wide\" ;"
        )
        .unwrap();
        writeln!(
            w,
            "VAL_ {} State {} ;",
            FC_HEARTBEAT + u16::from(n),
            states.join(" ")
        )
        .unwrap();
    }
    writeln!(w, "VAL_ {hb_daemon} State {} ;", states.join(" ")).unwrap();
    writeln!(w, "VAL_ {hb_daemon} Toggle {zero}").unwrap();
    s
}

#[test]
fn sma_dbc_is_rendered_from_the_codec_layout() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/sma.dbc");
    let want = render();
    if std::env::var_os("SOFTGAIT_BLESS").is_some() {
        std::fs::write(path, &want).expect("write sma.dbc");
    }
    let have = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        have == want,
        "driver-can/sma.dbc differs from the codec's layout; rerun with SOFTGAIT_BLESS=1 and review the diff"
    );
}
