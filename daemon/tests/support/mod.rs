//! What the daemon's simulated integration tests share.

/// The paper's three-limb robot on one board (node 1, channels 0..2): the `[bus]` and `[[limb]]`
/// part of a config, which each test completes with its own timing, task and state directory.
/// The one fixture the Python harness reads too (tests/fixtures/paper-robot.toml).
#[allow(dead_code)] // not every test binary uses every helper
pub const PAPER_ROBOT_WIRING: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/paper-robot.toml"
));

/// The paper's reward table (examples/paper-rewards.csv) as text.
#[allow(dead_code)] // not every test binary uses every helper
pub fn paper_csv() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/paper-rewards.csv"
    ))
    .unwrap()
}

/// The paper's table as a simulator's true rewards: [dx, dy, dtheta degrees] indexed
/// [from * 8 + to] (three limbs).
#[allow(dead_code)]
pub fn paper_truth() -> Vec<[f64; 3]> {
    let mut r = vec![[0.0; 3]; 64];
    for line in paper_csv().lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let from = usize::from_str_radix(f[0], 2).unwrap();
        let to = usize::from_str_radix(f[1], 2).unwrap();
        r[from * 8 + to] = [
            f[2].parse().unwrap(),
            f[3].parse().unwrap(),
            f[4].parse().unwrap(),
        ];
    }
    r
}
