//! The journald path end to end, as journald would receive it: tracing-journald sends to the
//! fixed path /run/systemd/journal/socket (it has no option for another), so the test runs
//! itself again in a user and mount namespace of its own (`unshare -Urm`) with a private tmpfs
//! on /run, binds that socket there, logs through `softgait::service::log::journald_layer()` while
//! the real supervisor takes a limb fault, and decodes the datagrams (journald's native
//! protocol). Where namespaces are not allowed the test says so and checks nothing.

mod support;
use softgait::config::Config;
use softgait::supervisor::Supervisor;
use softgait_rt::events::{FaultEvent, FaultKind, LoopEvent};
use softgait_rt::hardware::cause;
use softgait_rt::ring::ring;
use softgait_rt::slot::slot;
use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::Command;
use support::PAPER_ROBOT_WIRING;

const CHILD: &str = "journald_child_in_its_own_namespace";

#[test]
fn a_fault_reaches_journald_as_a_warning_with_limb_and_cause() {
    if !Command::new("unshare")
        .args(["-Urm", "true"])
        .status()
        .is_ok_and(|s| s.success())
    {
        eprintln!("SKIPPED: no user and mount namespace here (unshare -Urm): journald not checked");
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let out = Command::new("unshare")
        .args(["-Urm", "sh", "-c"])
        .arg(
            "mount -t tmpfs tmpfs /run && mkdir -p /run/systemd/journal && \
             exec \"$0\" --ignored --exact \"$1\" --nocapture --test-threads 1",
        )
        .arg(&exe)
        .arg(CHILD)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // The child really ran (not filtered out).
    assert!(stdout.contains("1 passed"), "{stdout}\n{stderr}");
}

/// One journal entry: its fields (tracing-journald writes every value length-prefixed).
fn decode(mut d: &[u8]) -> BTreeMap<String, String> {
    let mut fields = BTreeMap::new();
    while !d.is_empty() {
        let Some(end) = d.iter().position(|&b| b == b'\n' || b == b'=') else {
            panic!("no field name in {d:?}");
        };
        let name = String::from_utf8_lossy(&d[..end]).into_owned();
        let value;
        if d[end] == b'=' {
            let rest = &d[end + 1..];
            let nl = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
            value = rest[..nl].to_vec();
            d = rest.get(nl + 1..).unwrap_or(&[]);
        } else {
            let rest = &d[end + 1..];
            let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
            value = rest[8..8 + len].to_vec();
            assert_eq!(rest[8 + len], b'\n');
            d = &rest[8 + len + 1..];
        }
        fields.insert(name, String::from_utf8_lossy(&value).into_owned());
    }
    fields
}

#[test]
#[ignore = "run by a_fault_reaches_journald_... inside its namespace"]
fn journald_child_in_its_own_namespace() {
    let socket = Path::new("/run/systemd/journal/socket");
    let journal = UnixDatagram::bind(socket).unwrap();
    journal.set_nonblocking(true).unwrap();
    let layer = softgait::service::log::journald_layer().unwrap();
    use tracing_subscriber::layer::SubscriberExt;
    let subscriber = tracing_subscriber::registry().with(layer);

    let dir = std::env::temp_dir().join(format!("softgait-journald-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let text = format!(
        "{PAPER_ROBOT_WIRING}\n[task]\nobjective = \"+x\"\neps_y = 1\neps_theta = 5\n\
         l_max = 15\n[learning]\nprior = \"{}/../examples/paper-rewards.csv\"\n\
         [state]\ndir = \"{}\"\n",
        env!("CARGO_MANIFEST_DIR"),
        dir.display()
    );
    let cfg = Config::parse(&text, "test.toml", Path::new("/")).unwrap();
    tracing::subscriber::with_default(subscriber, || {
        let mut sup = Supervisor::new(cfg).unwrap();
        let (mut offer, _take) = slot();
        let (mut tx, mut rx) = ring::<LoopEvent, 64>();
        sup.start(&mut offer);
        // Limb 3's board reports an open coil.
        let mut causes = [0u8; softgait_rt::MAX_LIMBS];
        causes[2] = cause::OPEN_CIRCUIT;
        tx.push(LoopEvent::Fault(FaultEvent {
            t_ns: 1_000_000,
            kind: FaultKind::Hardware,
            limbs: 0b001,
            causes,
        }));
        sup.poll(2_000_000, &mut rx, &mut offer);
        assert_eq!(sup.status().faulty_limbs, vec![3]);
    });

    let mut entries = Vec::new();
    let mut buf = vec![0u8; 64 * 1024];
    while let Ok(n) = journal.recv(&mut buf) {
        // tracing-journald's connection check is an empty datagram.
        if n > 0 {
            entries.push(decode(&buf[..n]));
        }
    }
    let find = |message: &str| {
        entries
            .iter()
            .rfind(|e| e.get("MESSAGE").is_some_and(|m| m.starts_with(message)))
            .unwrap_or_else(|| panic!("no {message:?} in {entries:#?}"))
    };
    let fault = find("limb fault: re-planning without those limbs");
    assert_eq!(fault["PRIORITY"], "4", "{fault:?}");
    assert_eq!(fault["LIMB"], "3");
    assert_eq!(fault["CAUSE"], "hardware: open circuit");
    assert_eq!(fault["SYSLOG_IDENTIFIER"], "softgaitd");
    assert!(fault["FAULT"].contains("limb 3 (right): open circuit"));
    // No prefix: the fields are LIMB and CAUSE, not F_LIMB.
    assert!(!fault.keys().any(|k| k.starts_with("F_")), "{fault:?}");
    // journalctl's default view (MESSAGE only) still says which limb and why, as the text log.
    assert_eq!(
        fault["MESSAGE"],
        "limb fault: re-planning without those limbs fault=hardware fault: limb 3 (right): open \
         circuit limb=3 cause=hardware: open circuit"
    );
    let replan = find("re-planned");
    assert_eq!(replan["PRIORITY"], "6", "{replan:?}");
    assert_eq!(replan["MODE"], "walking");
    assert_eq!(replan["WHY"], "limb fault");
    assert!(replan["GAIT"].starts_with("#2 "), "{replan:?}");
    assert!(
        replan["MESSAGE"].starts_with("re-planned why=\"limb fault\" solve_ms="),
        "{replan:?}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
