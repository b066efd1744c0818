//! The codec against `test-vectors.json`, the vectors the Python side tests against too.
//! Runs on any host: it needs no CAN interface.

use driver_can::protocol::{self, ErrorRegister};
use driver_can::{
    Channel, Command, Duty, Emcy, EmcyCode, Faults, Message, NmtCommand, NmtState, NodeId, Status,
};
use serde_json::Value;

fn vectors() -> Vec<Value> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/test-vectors.json");
    let text = std::fs::read_to_string(path).expect("test-vectors.json is readable");
    let doc: Value = serde_json::from_str(&text).expect("test-vectors.json is JSON");
    doc["vectors"]
        .as_array()
        .expect("a 'vectors' array")
        .clone()
}

fn hex(s: &str) -> Vec<u8> {
    assert!(s.len().is_multiple_of(2), "odd hex length in {s:?}");
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex data"))
        .collect()
}

fn u8f(v: &Value, key: &str) -> u8 {
    u8::try_from(v[key].as_u64().unwrap_or_else(|| panic!("{key} in {v}"))).expect("fits u8")
}

fn node(v: &Value) -> NodeId {
    NodeId::new(u8f(v, "node")).expect("valid node")
}

/// The typed message a vector's `decoded` object describes.
fn expected(d: &Value) -> Message {
    match d["kind"].as_str().expect("kind") {
        "nmt" => Message::Nmt {
            command: [
                NmtCommand::Start,
                NmtCommand::Stop,
                NmtCommand::EnterPreOperational,
                NmtCommand::ResetNode,
                NmtCommand::ResetCommunication,
            ]
            .into_iter()
            .find(|c| c.name() == d["command"])
            .expect("known nmt command"),
            node: NodeId::new(u8f(d, "node")),
        },
        "heartbeat" => Message::Heartbeat {
            node: node(d),
            state: [
                NmtState::BootUp,
                NmtState::Stopped,
                NmtState::Operational,
                NmtState::PreOperational,
            ]
            .into_iter()
            .find(|s| s.name() == d["state"])
            .expect("known nmt state"),
        },
        "command" => {
            let mut duty = [Duty::OFF; 4];
            for (i, v) in d["duty_pct"]
                .as_array()
                .expect("duty_pct")
                .iter()
                .enumerate()
            {
                duty[i] = Duty::new(v.as_u64().expect("duty") as u8).expect("duty <= 100");
            }
            Message::Command(Command {
                node: node(d),
                seq: u8f(d, "seq"),
                duty,
            })
        }
        "status" => {
            let mut faults = Faults::NONE;
            for f in d["faults"].as_array().expect("faults") {
                let (_, bit) = Faults::NAMES
                    .iter()
                    .find(|(n, _)| *n == f.as_str().expect("fault name"))
                    .expect("known fault name");
                faults.insert(*bit);
            }
            let t = d["temperature_c"].as_f64().expect("temperature_c");
            Message::Status(Status {
                node: node(d),
                channel: Channel::new(u8f(d, "channel")).expect("channel"),
                seq_seen: u8f(d, "seq_seen"),
                duty: Duty::new(u8f(d, "duty_pct")).expect("duty"),
                current_ma: d["current_ma"].as_u64().expect("current_ma") as u16,
                temperature_dc: (t * 10.0).round() as i16,
                activated: d["activated"].as_bool().expect("activated"),
                faults,
            })
        }
        "emcy" => {
            let code = EmcyCode::from_u16(d["code_value"].as_u64().expect("code_value") as u16)
                .expect("known code");
            assert_eq!(code.name(), d["code"], "code name and value agree");
            Message::Emcy(Emcy {
                node: node(d),
                code,
                register: ErrorRegister::from_bits(u8f(d, "error_register")).expect("register"),
                channel: d["channel"]
                    .as_u64()
                    .map(|c| Channel::new(c as u8).expect("channel")),
            })
        }
        other => panic!("unknown kind {other}"),
    }
}

#[test]
fn every_vector_decodes_as_specified_and_encodes_back() {
    let vs = vectors();
    assert!(vs.len() >= 40, "the vector file lost vectors: {}", vs.len());
    let mut valid = 0;
    for v in &vs {
        let name = v["name"].as_str().expect("name");
        let id = u32::from_str_radix(v["id"].as_str().expect("id").trim_start_matches("0x"), 16)
            .expect("hex id");
        let data = hex(v["data"].as_str().expect("data"));
        let got = protocol::decode(id, &data);
        if let Some(kind) = v.get("error") {
            let err = got.expect_err(name);
            assert_eq!(err.kind(), kind, "{name}: {err}");
            assert!(!err.to_string().is_empty());
        } else {
            let want = expected(&v["decoded"]);
            assert_eq!(got, Ok(want), "{name}");
            let f = want.encode();
            assert_eq!(
                (u32::from(f.id), f.payload()),
                (id, &data[..]),
                "{name}: encode"
            );
            valid += 1;
        }
    }
    assert!(valid >= 20, "too few valid vectors: {valid}");
}

#[test]
fn fault_bits_and_emcy_codes_agree() {
    // Every EMCY code but "no error" has its own status fault bit, so the daemon can match them.
    for (name, bit) in Faults::NAMES {
        let code = [
            EmcyCode::OpenCircuit,
            EmcyCode::Overcurrent,
            EmcyCode::Overtemperature,
            EmcyCode::OnTimeLimit,
            EmcyCode::CommandTimeout,
        ]
        .into_iter()
        .find(|c| c.name() == name)
        .expect("a code per fault");
        assert_eq!(code.fault(), bit);
    }
}
