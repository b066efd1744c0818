//! What the daemon's simulated integration tests share.

/// The paper's three-limb robot on one board (node 1, channels 0..2): the `[bus]` and `[[limb]]`
/// part of a config, which each test completes with its own timing, task and state directory.
pub const PAPER_ROBOT_WIRING: &str = r#"
[bus]
interface = "vcan0"
[[limb]]
name = "front"
node = 1
channel = 0
[[limb]]
name = "left"
node = 1
channel = 1
[[limb]]
name = "right"
node = 1
channel = 2
"#;
