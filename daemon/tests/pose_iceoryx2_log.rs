//! The pose service opens iceoryx2 without its "No config file was loaded" warning (issue 13):
//! with no `pose.iceoryx2_config` the node is built with iceoryx2's defaults given explicitly,
//! not left to iceoryx2's lookup of config files. Its own test binary, so that no other test has
//! made iceoryx2 load its global config first (the warning comes once per process).

use iceoryx2::prelude::{LogLevel, set_log_level, set_logger};
use softgait::pose::{PoseMonitor, PosePublisher, PoseServiceConfig};
use std::sync::Mutex;

/// Keeps what iceoryx2 logs (bounded: the first 256 messages).
struct Capture(Mutex<Vec<String>>);

impl iceoryx2_log::Log for Capture {
    fn log(&self, level: LogLevel, origin: std::fmt::Arguments, message: std::fmt::Arguments) {
        if let Ok(mut v) = self.0.lock()
            && v.len() < 256
        {
            v.push(format!("{level:?} {origin}: {message}"));
        }
    }
}

static CAPTURE: Capture = Capture(Mutex::new(Vec::new()));

#[test]
fn opening_the_pose_service_without_a_config_file_logs_no_warning() {
    assert!(set_logger(&CAPTURE), "another logger was set first");
    set_log_level(LogLevel::Trace);
    let config = PoseServiceConfig {
        service: format!("softgait/test/iox-log/{}", std::process::id()),
        iceoryx2_config: None,
        node_name: "pose-log-test".to_string(),
    };
    let monitor = PoseMonitor::new(&config).unwrap();
    let publisher = PosePublisher::new(&config).unwrap();
    drop((publisher, monitor));
    let logged = CAPTURE.0.lock().unwrap();
    // The capture works: opening a node logs something at trace level.
    assert!(!logged.is_empty(), "nothing captured");
    assert!(
        !logged.iter().any(|m| m.contains("No config file")),
        "{:#?}",
        logged
            .iter()
            .filter(|m| m.contains("config"))
            .collect::<Vec<_>>()
    );
}
