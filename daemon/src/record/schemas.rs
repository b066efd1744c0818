//! The JSON schemas of the recording's channels. The pose, transform and log channels use
//! Foxglove's well-known schemas (foxglove.PoseInFrame, foxglove.FrameTransform, foxglove.Log),
//! so Foxglove's 3D, plot and log panels take them as they are; the CAN frames and the status
//! are softgait's own.

/// foxglove.Time: `{sec, nsec}` since the Unix epoch.
const TIME: &str = r#"{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}}"#;

const VECTOR3: &str = r#"{"type":"object","title":"foxglove.Vector3","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;

const QUATERNION: &str = r#"{"type":"object","title":"foxglove.Quaternion","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;

pub fn pose_in_frame() -> String {
    format!(
        r#"{{"title":"foxglove.PoseInFrame","description":"A timestamped pose for an object or reference frame in 3D space","type":"object","properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"pose":{{"title":"foxglove.Pose","type":"object","properties":{{"position":{VECTOR3},"orientation":{QUATERNION}}}}}}}}}"#
    )
}

pub fn frame_transform() -> String {
    format!(
        r#"{{"title":"foxglove.FrameTransform","description":"A transform between two reference frames in 3D space","type":"object","properties":{{"timestamp":{TIME},"parent_frame_id":{{"type":"string"}},"child_frame_id":{{"type":"string"}},"translation":{VECTOR3},"rotation":{QUATERNION}}}}}"#
    )
}

/// foxglove.Log; `level` is foxglove.LogLevel: 1 debug, 2 info, 3 warning, 4 error, 5 fatal.
pub fn log() -> String {
    format!(
        r#"{{"title":"foxglove.Log","description":"A log message","type":"object","properties":{{"timestamp":{TIME},"level":{{"title":"foxglove.LogLevel","type":"integer","oneOf":[{{"title":"UNKNOWN","const":0}},{{"title":"DEBUG","const":1}},{{"title":"INFO","const":2}},{{"title":"WARNING","const":3}},{{"title":"ERROR","const":4}},{{"title":"FATAL","const":5}}]}},"message":{{"type":"string"}},"name":{{"type":"string"}},"file":{{"type":"string"}},"line":{{"type":"integer","minimum":0}}}}}}"#
    )
}

/// One classic CAN frame as the kernel delivered it (`data` as hex), and what it decodes to.
pub fn can_frame() -> String {
    format!(
        r#"{{"title":"softgait.CanFrame","type":"object","properties":{{"timestamp":{TIME},"id":{{"type":"integer"}},"dlc":{{"type":"integer"}},"data":{{"type":"string"}},"kind":{{"type":"string"}},"decoded":{{"type":["object","null"]}},"error":{{"type":["string","null"]}}}}}}"#
    )
}

/// The daemon's status reply, as `softgait status --json` prints it.
pub fn status() -> String {
    format!(
        r#"{{"title":"softgait.Status","type":"object","properties":{{"timestamp":{TIME},"status":{{"type":"object"}},"loop":{{"type":"object"}}}}}}"#
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_schema_is_json() {
        for s in [
            super::pose_in_frame(),
            super::frame_transform(),
            super::log(),
            super::can_frame(),
            super::status(),
        ] {
            let v: serde_json::Value = serde_json::from_str(&s).expect(&s);
            assert_eq!(v["type"], "object");
            assert!(v["properties"]["timestamp"].is_object(), "{s}");
        }
    }
}
