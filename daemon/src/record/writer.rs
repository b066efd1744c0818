//! The MCAP file: its channels and one method per kind of message. Generic over the output so
//! the tests write into memory and read it back with the `mcap` reader.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use driver_can::{Frame, Message};
use serde_json::{Value, json};

use super::schemas;
use crate::pose::Pose;

/// The topics, as a Foxglove layout names them.
pub mod topic {
    /// foxglove.PoseInFrame in the `table` frame: every pose the recorder accepted.
    pub const POSE: &str = "/robot/pose";
    /// foxglove.FrameTransform `table` -> `robot`, one per pose: the 3D panel follows the robot.
    pub const TF: &str = "/tf";
    /// softgait.CanFrame: every frame on the bus, raw and decoded.
    pub const CAN: &str = "/can";
    /// foxglove.Log: the run's events (modes, gaits, faults, re-plans, drift, learning, poses
    /// refused) and the recorder's own.
    pub const EVENTS: &str = "/events";
    /// softgait.Status: the daemon's status reply, from its watch stream.
    pub const STATUS: &str = "/status";
}

/// The pose's parent frame: the table the camera measures in.
pub const TABLE_FRAME: &str = "table";
pub const ROBOT_FRAME: &str = "robot";

/// foxglove.LogLevel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info = 2,
    Warning = 3,
    Error = 4,
}

/// Writing the recording failed.
#[derive(Debug, thiserror::Error)]
#[error("cannot write the recording")]
pub struct WriteError(#[from] pub mcap::McapError);

/// Channel ids and sequence numbers of an open recording.
pub struct Recording<W: Write + Seek> {
    out: mcap::Writer<W>,
    /// CLOCK_REALTIME - CLOCK_MONOTONIC at the start, ns: every source stamps on the monotonic
    /// clock (poses, the kernel's CAN receive times); the file holds wall time, as Foxglove
    /// shows it. One offset for the whole file keeps the order of the stamps.
    wall_offset_ns: i128,
    channels: [u16; 5],
    sequence: [u32; 5],
    last_ns: [u64; 5],
    /// Messages written per channel, in [`topic`] order of `channels`.
    pub counts: [u64; 5],
}

const POSE: usize = 0;
const TF: usize = 1;
const CAN: usize = 2;
const EVENTS: usize = 3;
const STATUS: usize = 4;

impl<W: Write + Seek> Recording<W> {
    /// Starts a recording: the header, the schemas and channels. `wall_offset_ns` is
    /// CLOCK_REALTIME - CLOCK_MONOTONIC (see [`wall_offset_ns`]).
    pub fn new(out: W, wall_offset_ns: i128) -> Result<Recording<W>, WriteError> {
        let mut out = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("softgait record ", env!("CARGO_PKG_VERSION")))
            // Chunks of 1 MiB: memory bounded, and a killed recorder loses at most the last one.
            .chunk_size(Some(1 << 20))
            .compression(None)
            .create(out)?;
        let none = BTreeMap::new();
        let mut channel = |schema: &str, body: String, topic: &str| -> Result<u16, WriteError> {
            let id = out.add_schema(schema, "jsonschema", body.as_bytes())?;
            Ok(out.add_channel(id, topic, "json", &none)?)
        };
        let channels = [
            channel(
                "foxglove.PoseInFrame",
                schemas::pose_in_frame(),
                topic::POSE,
            )?,
            channel(
                "foxglove.FrameTransform",
                schemas::frame_transform(),
                topic::TF,
            )?,
            channel("softgait.CanFrame", schemas::can_frame(), topic::CAN)?,
            channel("foxglove.Log", schemas::log(), topic::EVENTS)?,
            channel("softgait.Status", schemas::status(), topic::STATUS)?,
        ];
        Ok(Recording {
            out,
            wall_offset_ns,
            channels,
            sequence: [0; 5],
            last_ns: [0; 5],
            counts: [0; 5],
        })
    }

    /// A monotonic time as the file's wall time, ns since the epoch.
    pub fn wall_ns(&self, mono_ns: u64) -> u64 {
        u64::try_from((i128::from(mono_ns) + self.wall_offset_ns).max(0)).unwrap_or(u64::MAX)
    }

    fn write(&mut self, which: usize, mono_ns: u64, body: &Value) -> Result<(), WriteError> {
        // Never before the channel's previous message: the log time is the stamp, held back by
        // the rare frame stamped earlier than one already written (the body keeps its stamp).
        let t = self.wall_ns(mono_ns).max(self.last_ns[which]);
        self.last_ns[which] = t;
        let data = serde_json::to_vec(body).unwrap_or_default();
        self.sequence[which] = self.sequence[which].wrapping_add(1);
        self.out.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.channels[which],
                sequence: self.sequence[which],
                log_time: t,
                publish_time: t,
            },
            &data,
        )?;
        self.counts[which] += 1;
        Ok(())
    }

    /// A pose, stamped with its capture time; also the `table` -> `robot` transform.
    pub fn pose(&mut self, pose: &Pose) -> Result<(), WriteError> {
        let stamp = stamp(self.wall_ns(pose.capture_ns));
        // A planar pose: heading about z.
        let half = pose.theta / 2.0;
        let position = json!({"x": pose.x, "y": pose.y, "z": 0.0});
        let orientation = json!({"x": 0.0, "y": 0.0, "z": half.sin(), "w": half.cos()});
        self.write(
            POSE,
            pose.capture_ns,
            &json!({
                "timestamp": stamp,
                "frame_id": TABLE_FRAME,
                "pose": {"position": position, "orientation": orientation},
            }),
        )?;
        self.write(
            TF,
            pose.capture_ns,
            &json!({
                "timestamp": stamp,
                "parent_frame_id": TABLE_FRAME,
                "child_frame_id": ROBOT_FRAME,
                "translation": position,
                "rotation": orientation,
            }),
        )
    }

    /// A CAN frame as received (`rx_ns`: the kernel's receive time), with what it decodes to,
    /// or why it does not.
    pub fn can(
        &mut self,
        rx_ns: u64,
        frame: &Frame,
        decoded: Result<&Message, String>,
    ) -> Result<(), WriteError> {
        let hex: String = frame.payload().iter().map(|b| format!("{b:02x}")).collect();
        let (kind, decoded, error) = match decoded {
            Ok(m) => (message_kind(m), message_json(m), Value::Null),
            Err(e) => ("invalid", Value::Null, Value::String(e)),
        };
        self.write(
            CAN,
            rx_ns,
            &json!({
                "timestamp": stamp(self.wall_ns(rx_ns)),
                "id": frame.id,
                "dlc": frame.len,
                "data": hex,
                "kind": kind,
                "decoded": decoded,
                "error": error,
            }),
        )
    }

    /// An event or a note of the recorder's (`name`: who says it: `softgaitd`, `pose`, `can`,
    /// `record`).
    pub fn event(
        &mut self,
        mono_ns: u64,
        level: Level,
        name: &str,
        message: &str,
    ) -> Result<(), WriteError> {
        self.write(
            EVENTS,
            mono_ns,
            &json!({
                "timestamp": stamp(self.wall_ns(mono_ns)),
                "level": level as u8,
                "message": message,
                "name": name,
                "file": "",
                "line": 0,
            }),
        )
    }

    /// The daemon's status reply as it came (`reply`: the JSON object of `softgait status
    /// --json`, `status` and `loop`).
    pub fn status(&mut self, mono_ns: u64, reply: &Value) -> Result<(), WriteError> {
        let mut body = json!({"timestamp": stamp(self.wall_ns(mono_ns))});
        if let (Some(o), Some(r)) = (body.as_object_mut(), reply.as_object()) {
            for (k, v) in r {
                o.insert(k.clone(), v.clone());
            }
        }
        self.write(STATUS, mono_ns, &body)
    }

    /// Writes the summary and the footer: the file is complete.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.out.finish()?;
        Ok(self.out.into_inner())
    }
}

/// CLOCK_REALTIME - CLOCK_MONOTONIC now, ns.
pub fn wall_offset_ns() -> i128 {
    let mono = crate::pose::monotonic_now_ns();
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    i128::try_from(wall).unwrap_or(0) - i128::from(mono)
}

/// foxglove.Time of a wall time in ns.
fn stamp(wall_ns: u64) -> Value {
    json!({"sec": wall_ns / 1_000_000_000, "nsec": wall_ns % 1_000_000_000})
}

fn message_kind(m: &Message) -> &'static str {
    match m {
        Message::Nmt { .. } => "nmt",
        Message::Heartbeat { .. } => "heartbeat",
        Message::Command(_) => "command",
        Message::Status(_) => "status",
        Message::Emcy(_) => "emcy",
    }
}

/// A decoded message's fields, named as in driver-can's PROTOCOL.md.
pub fn message_json(m: &Message) -> Value {
    match m {
        Message::Nmt { command, node } => json!({
            "command": command.name(),
            "node": node.map(|n| n.get()),
        }),
        Message::Heartbeat { node, state } => json!({"node": node.get(), "state": state.name()}),
        Message::Command(c) => json!({
            "node": c.node.get(),
            "seq": c.seq,
            "duty_pct": c.duty.iter().map(|d| d.pct()).collect::<Vec<_>>(),
        }),
        Message::Status(s) => json!({
            "node": s.node.get(),
            "channel": s.channel.get(),
            "seq_seen": s.seq_seen,
            "duty_pct": s.duty.pct(),
            "current_ma": s.current_ma,
            "temperature_c": s.temperature_c(),
            "activated": s.activated,
            "faults": s.faults.bits(),
        }),
        Message::Emcy(e) => json!({
            "node": e.node.get(),
            "code": e.code.name(),
            "register": e.register.bits(),
            "channel": e.channel.map(|c| c.get()),
        }),
    }
}
