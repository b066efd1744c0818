//! `softgait metrics`: the daemon's status as OpenMetrics text, for node_exporter's textfile
//! collector (`softgait metrics > /var/lib/node_exporter/softgait.prom.$$ && mv ...`).
//!
//! One pure function of the status reply ([`openmetrics`]): every family has `# TYPE` and
//! `# HELP` (and `# UNIT` where it has one, its name ending in the unit), counters end in
//! `_total`, the text ends in `# EOF`. Families are always present, in a fixed order, so a
//! dashboard's query does not vanish with a state; only those of a value the daemon does not
//! have (no pose yet, no latency figures from an older daemon) are left out.
//!
//! node_exporter's textfile collector and `promtool check metrics` read the older Prometheus
//! text format, where a counter's `# TYPE` names the sample (`softgait_faults_total`), not the
//! family (`softgait_faults`); read as that format, the OpenMetrics text's counters lose their
//! type and help. [`Format::Prometheus`] (`softgait metrics --format prometheus`) writes that
//! format: the same samples, counters typed by their `_total` name, no `# UNIT`, no `# EOF`.

use crate::protocol::{Mode, StatusReply};
use std::fmt::Write;

/// Which exposition format to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Format {
    /// OpenMetrics 1.0 (`application/openmetrics-text`).
    #[default]
    Openmetrics,
    /// The Prometheus text format 0.0.4, as node_exporter's textfile collector and promtool read.
    Prometheus,
}

/// The OpenMetrics text of one status reply.
pub fn openmetrics(r: &StatusReply) -> String {
    render(r, Format::Openmetrics)
}

/// One status reply in `format`.
pub fn render(r: &StatusReply, format: Format) -> String {
    let (s, l) = (&r.status, &r.rt);
    let mut o = Out(String::with_capacity(8 * 1024), format);

    // The loop.
    o.counter(
        "softgait_loop_ticks",
        "Ticks the real-time loop ran.",
        l.ticks,
    );
    o.counter(
        "softgait_loop_overruns",
        "Loop deadlines missed (skipped, not caught up).",
        l.overruns,
    );
    o.gauge_unit(
        "softgait_loop_rate_hertz",
        "hertz",
        "The loop's configured tick rate.",
        f64::from(l.rate_hz),
    );
    if let Some(lat) = &l.latency {
        o.family(
            "softgait_loop_wakeup_latency_seconds",
            "summary",
            Some("seconds"),
            "Wake-up latency of every tick since the start, from the loop's live histogram \
             (a quantile is its bucket's upper edge: 1 us buckets to 20 ms).",
        );
        for (q, us) in [
            ("0.5", lat.p50_us),
            ("0.9", lat.p90_us),
            ("0.99", lat.p99_us),
            ("0.999", lat.p999_us),
        ] {
            o.sample(
                "softgait_loop_wakeup_latency_seconds",
                &[("quantile", q)],
                us / 1e6,
            );
        }
        o.sample_u64("softgait_loop_wakeup_latency_seconds_count", &[], lat.count);
        o.sample(
            "softgait_loop_wakeup_latency_seconds_sum",
            &[],
            lat.sum_us / 1e6,
        );
    }
    let max_us = l.latency.as_ref().map_or(l.max_late_us, |lat| lat.max_us);
    o.gauge_unit(
        "softgait_loop_wakeup_latency_max_seconds",
        "seconds",
        "The largest wake-up latency since the start.",
        max_us / 1e6,
    );
    o.gauge_unit(
        "softgait_loop_wakeup_latency_last_seconds",
        "seconds",
        "The last tick's wake-up latency.",
        l.last_late_us / 1e6,
    );

    // The bus.
    let c = &l.io.can;
    for (name, help, v) in [
        (
            "softgait_can_rx_frames",
            "CAN frames received.",
            c.rx_frames,
        ),
        ("softgait_can_tx_frames", "CAN frames sent.", c.tx_frames),
        (
            "softgait_can_tx_dropped_frames",
            "CAN frames not sent (the socket's queue was full).",
            c.tx_dropped,
        ),
        (
            "softgait_can_rx_dropped_frames",
            "CAN frames the kernel dropped before the daemon read them (receive buffer full).",
            c.rx_dropped,
        ),
        (
            "softgait_can_invalid_frames",
            "CAN frames received that do not decode.",
            c.invalid_frames,
        ),
        (
            "softgait_can_error_frames",
            "CAN error frames received.",
            c.error_frames,
        ),
        (
            "softgait_can_bus_offs",
            "Times the controller went bus-off.",
            c.bus_offs,
        ),
        (
            "softgait_can_error_passives",
            "Times the controller went error-passive.",
            c.error_passives,
        ),
        (
            "softgait_can_controller_errors",
            "Controller problems reported in error frames.",
            c.controller_errors,
        ),
        (
            "softgait_can_downs",
            "Times the CAN interface went down.",
            c.downs,
        ),
    ] {
        o.counter(name, help, v);
    }
    o.gauge(
        "softgait_can_bus_off",
        "1 while the controller is bus-off.",
        f64::from(u8::from(c.bus_off)),
    );
    o.family(
        "softgait_can_state",
        "gauge",
        None,
        "The controller's error state: 1 for the current one.",
    );
    let mut states = vec!["error-active", "error-warning", "error-passive", "bus-off"];
    if !states.contains(&c.state.as_str()) {
        states.push(c.state.as_str());
    }
    for st in states {
        o.sample(
            "softgait_can_state",
            &[("state", st)],
            f64::from(u8::from(st == c.state)),
        );
    }
    o.gauge(
        "softgait_can_limbs_faulted",
        "Limbs whose board reports a fault.",
        f64::from(c.faulted_mask.count_ones()),
    );
    o.gauge(
        "softgait_can_limbs_reporting",
        "Limbs whose board's feedback is current.",
        f64::from(c.known_mask.count_ones()),
    );

    // The poses.
    let v = &l.io.vision;
    o.gauge(
        "softgait_pose_fresh",
        "1 while the latest accepted pose is fresh.",
        f64::from(u8::from(v.fresh)),
    );
    if let Some(ms) = v.last_pose_age_ms {
        o.gauge_unit(
            "softgait_pose_age_seconds",
            "seconds",
            "Age of the latest accepted pose.",
            ms / 1e3,
        );
    }
    o.counter("softgait_pose_received", "Poses received.", v.received);
    o.counter("softgait_pose_accepted", "Poses accepted.", v.accepted);
    o.family(
        "softgait_pose_rejected",
        "counter",
        None,
        "Poses rejected, by reason.",
    );
    for (reason, n) in [
        ("malformed", v.rejected_malformed),
        ("not_detected", v.rejected_not_detected),
        ("out_of_order", v.rejected_out_of_order),
        ("stale", v.rejected_stale),
        ("teleport", v.rejected_teleport),
        ("other_source", v.rejected_other_source),
    ] {
        o.sample_u64("softgait_pose_rejected_total", &[("reason", reason)], n);
    }
    o.counter(
        "softgait_pose_reanchors",
        "Times the pose stream was re-anchored.",
        v.reanchors,
    );
    o.counter(
        "softgait_pose_frames_lost",
        "Camera frames lost (gaps in the sequence).",
        v.frames_lost,
    );
    o.family(
        "softgait_pose_publishers",
        "gauge",
        None,
        "Pose publishers, alive and dead.",
    );
    o.sample_u64(
        "softgait_pose_publishers",
        &[("state", "alive")],
        v.publishers_alive,
    );
    o.sample_u64(
        "softgait_pose_publishers",
        &[("state", "dead")],
        v.publishers_dead,
    );

    // The supervisor.
    o.family(
        "softgait_mode",
        "gauge",
        None,
        "What the robot does: 1 for the current mode.",
    );
    for m in [Mode::Exploring, Mode::Walking, Mode::Stopped] {
        o.sample(
            "softgait_mode",
            &[("mode", m.name())],
            f64::from(u8::from(m == s.mode)),
        );
    }
    let (learned, allowed) = s.coverage;
    o.gauge(
        "softgait_arcs_learned",
        "Allowed arcs with enough own samples.",
        learned as f64,
    );
    o.gauge("softgait_arcs_allowed", "Allowed arcs.", allowed as f64);
    o.gauge_unit(
        "softgait_coverage_ratio",
        "ratio",
        "Learned arcs over allowed arcs.",
        if allowed == 0 {
            0.0
        } else {
            learned as f64 / allowed as f64
        },
    );
    o.counter(
        "softgait_observations",
        "Transitions observed.",
        s.observations,
    );
    o.family(
        "softgait_samples",
        "counter",
        None,
        "Observed transitions by what learning did with them.",
    );
    for (outcome, n) in [
        ("accepted", s.accepted),
        ("rejected", s.rejected),
        ("implausible", s.implausible),
        ("passed_through", s.passed_through),
        ("without_pose", s.without_pose),
    ] {
        o.sample_u64("softgait_samples_total", &[("outcome", outcome)], n);
    }
    o.counter(
        "softgait_separated_arcs",
        "Real arcs learned from the pose held in a third state that a transition passed through.",
        s.separated,
    );
    o.counter(
        "softgait_deciding_laps",
        "Laps walked after exploring over the arcs the task's choice of gait depended on.",
        s.deciding_laps,
    );
    o.counter(
        "softgait_replans",
        "Task plans made (the first included).",
        s.replans,
    );
    o.counter(
        "softgait_faults",
        "Limb faults the loop reported.",
        s.faults,
    );
    o.counter(
        "softgait_drifts",
        "Drifts detected (the surface changed).",
        s.drifts,
    );
    o.counter(
        "softgait_dropped_events",
        "Loop events dropped because the ring was full.",
        s.dropped_events,
    );
    o.gauge(
        "softgait_faulty_limbs",
        "Limbs kept out of the gait.",
        s.faulty_limbs.len() as f64,
    );
    if let Some(p) = &s.plan {
        o.gauge(
            "softgait_plan_generation",
            "Generation of the latest plan.",
            p.generation as f64,
        );
        o.gauge_unit(
            "softgait_plan_solve_seconds",
            "seconds",
            "Time the latest plan took to solve.",
            p.solve_ms / 1e3,
        );
        o.gauge(
            "softgait_plan_transitions",
            "Transitions in one period of the latest gait.",
            p.walk.len().saturating_sub(1) as f64,
        );
    }
    if let (Some(fault), Some(adopted)) = (s.last_fault_ns, s.adopted_ns)
        && adopted >= fault
    {
        o.gauge_unit(
            "softgait_fault_to_gait_seconds",
            "seconds",
            "From the last fault to the loop adopting the gait planned without it.",
            (adopted - fault) as f64 / 1e9,
        );
    }
    if format == Format::Openmetrics {
        o.0.push_str("# EOF\n");
    }
    o.0
}

/// The text being written, and its format.
struct Out(String, Format);

impl Out {
    fn family(&mut self, name: &str, typ: &str, unit: Option<&str>, help: &str) {
        let name = match (self.1, typ) {
            (Format::Prometheus, "counter") => format!("{name}_total"),
            _ => name.to_string(),
        };
        let _ = writeln!(self.0, "# TYPE {name} {typ}");
        if let Some(u) = unit
            && self.1 == Format::Openmetrics
        {
            let _ = writeln!(self.0, "# UNIT {name} {u}");
        }
        let _ = writeln!(self.0, "# HELP {name} {}", escape(help, false));
    }

    fn sample(&mut self, name: &str, labels: &[(&str, &str)], v: f64) {
        self.sample_text(name, labels, &number(v));
    }

    fn sample_u64(&mut self, name: &str, labels: &[(&str, &str)], v: u64) {
        self.sample_text(name, labels, &v.to_string());
    }

    fn sample_text(&mut self, name: &str, labels: &[(&str, &str)], v: &str) {
        self.0.push_str(name);
        if !labels.is_empty() {
            let ls: Vec<String> = labels
                .iter()
                .map(|(k, v)| format!("{k}=\"{}\"", escape(v, true)))
                .collect();
            let _ = write!(self.0, "{{{}}}", ls.join(","));
        }
        let _ = writeln!(self.0, " {v}");
    }

    fn counter(&mut self, name: &str, help: &str, v: u64) {
        self.family(name, "counter", None, help);
        self.sample_u64(&format!("{name}_total"), &[], v);
    }

    fn gauge(&mut self, name: &str, help: &str, v: f64) {
        self.family(name, "gauge", None, help);
        self.sample(name, &[], v);
    }

    fn gauge_unit(&mut self, name: &str, unit: &str, help: &str, v: f64) {
        self.family(name, "gauge", Some(unit), help);
        self.sample(name, &[], v);
    }
}

/// A number as OpenMetrics writes it (`NaN`, `+Inf`, `-Inf`; Rust's shortest round-trip text
/// otherwise, never an exponent).
fn number(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "+Inf" } else { "-Inf" }.into()
    } else {
        format!("{v}")
    }
}

/// Escapes `\` and newlines (and `"` in a label value), as OpenMetrics requires.
fn escape(s: &str, label: bool) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '"' if label => out.push_str("\\\""),
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{
        CanStatus, IoStatus, LatencyStatus, LoopStatus, PlanKind, PlanSummary, Status, VisionStatus,
    };

    fn reply() -> StatusReply {
        StatusReply {
            status: Status {
                mode: Mode::Walking,
                plan: Some(PlanSummary {
                    generation: 5,
                    kind: PlanKind::Task,
                    walk: vec!["000".into(), "011".into(), "111".into(), "000".into()],
                    planned: [34.5, -1.0, 3.0],
                    sigma: [0.5; 3],
                    optimal: true,
                    solve_ms: 12.5,
                    stuck_limbs: vec![],
                }),
                running_generation: Some(5),
                coverage: (42, 56),
                observations: 300,
                accepted: 280,
                rejected: 7,
                implausible: 3,
                passed_through: 2,
                separated: 4,
                without_pose: 10,
                last_period: None,
                drifts: 1,
                faulty_limbs: vec![2],
                last_fault: Some("limb 2".into()),
                vision_fresh: true,
                waiting_for_poses: false,
                last_fault_ns: Some(1_000_000_000),
                adopted_ns: Some(1_004_500_000),
                last_error: None,
                dropped_events: 0,
                faults: 4,
                replans: 6,
                navigation: None,
                deciding: None,
                deciding_laps: 2,
            },
            rt: LoopStatus {
                ticks: 123_456,
                overruns: 9,
                last_late_us: 12.0,
                max_late_us: 310.0,
                rate_hz: 1000,
                io: IoStatus {
                    can: CanStatus {
                        rx_frames: 1000,
                        tx_frames: 2000,
                        tx_dropped: 1,
                        rx_dropped: 7,
                        invalid_frames: 2,
                        error_frames: 3,
                        bus_off: false,
                        bus_offs: 1,
                        state: "error-warning".into(),
                        error_passives: 0,
                        controller_errors: 5,
                        downs: 0,
                        faulted_mask: 0b010,
                        known_mask: 0b111,
                    },
                    vision: VisionStatus {
                        fresh: true,
                        last_pose_age_ms: Some(33.0),
                        received: 500,
                        accepted: 490,
                        rejected_malformed: 1,
                        rejected_not_detected: 2,
                        rejected_out_of_order: 3,
                        rejected_stale: 4,
                        rejected_teleport: 0,
                        rejected_other_source: 0,
                        reanchors: 1,
                        frames_lost: 6,
                        publishers_alive: 1,
                        publishers_dead: 0,
                    },
                },
                latency: Some(LatencyStatus {
                    count: 123_456,
                    sum_us: 1_234_560.0,
                    p50_us: 8.0,
                    p90_us: 15.0,
                    p99_us: 40.0,
                    p999_us: 120.0,
                    max_us: 310.0,
                }),
            },
        }
    }

    /// The sample lines (not comments), as `name{labels} value`.
    fn samples(text: &str) -> Vec<&str> {
        text.lines().filter(|l| !l.starts_with('#')).collect()
    }

    #[test]
    fn the_figures_are_the_status_reply() {
        let t = openmetrics(&reply());
        let s = samples(&t);
        for want in [
            "softgait_loop_ticks_total 123456",
            "softgait_loop_overruns_total 9",
            "softgait_loop_rate_hertz 1000",
            "softgait_loop_wakeup_latency_seconds{quantile=\"0.5\"} 0.000008",
            "softgait_loop_wakeup_latency_seconds{quantile=\"0.99\"} 0.00004",
            "softgait_loop_wakeup_latency_seconds{quantile=\"0.999\"} 0.00012",
            "softgait_loop_wakeup_latency_seconds_count 123456",
            "softgait_loop_wakeup_latency_seconds_sum 1.23456",
            "softgait_loop_wakeup_latency_max_seconds 0.00031",
            "softgait_can_rx_frames_total 1000",
            "softgait_can_tx_dropped_frames_total 1",
            "softgait_can_invalid_frames_total 2",
            "softgait_can_rx_dropped_frames_total 7",
            "softgait_separated_arcs_total 4",
            "softgait_deciding_laps_total 2",
            "softgait_can_bus_offs_total 1",
            "softgait_can_state{state=\"error-active\"} 0",
            "softgait_can_state{state=\"error-warning\"} 1",
            "softgait_can_limbs_faulted 1",
            "softgait_can_limbs_reporting 3",
            "softgait_pose_age_seconds 0.033",
            "softgait_pose_rejected_total{reason=\"stale\"} 4",
            "softgait_pose_rejected_total{reason=\"out_of_order\"} 3",
            "softgait_pose_frames_lost_total 6",
            "softgait_pose_publishers{state=\"alive\"} 1",
            "softgait_mode{mode=\"walking\"} 1",
            "softgait_mode{mode=\"exploring\"} 0",
            "softgait_arcs_learned 42",
            "softgait_arcs_allowed 56",
            "softgait_coverage_ratio 0.75",
            "softgait_samples_total{outcome=\"rejected\"} 7",
            "softgait_replans_total 6",
            "softgait_faults_total 4",
            "softgait_drifts_total 1",
            "softgait_faulty_limbs 1",
            "softgait_plan_generation 5",
            "softgait_plan_solve_seconds 0.0125",
            "softgait_plan_transitions 3",
            "softgait_fault_to_gait_seconds 0.0045",
        ] {
            assert!(s.contains(&want), "no `{want}` in:\n{t}");
        }
        // Every family once, and every sample under its own family's TYPE.
        let mut families = Vec::new();
        let mut current = "";
        for line in t.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let (name, typ) = rest.split_once(' ').unwrap();
                assert!(!families.contains(&name), "{name} twice");
                assert!(name.starts_with("softgait_"), "{name}");
                families.push(name);
                current = name;
                // Counters are named without the suffix their samples carry.
                assert!(!name.ends_with("_total"), "{name}");
                assert!(["counter", "gauge", "summary"].contains(&typ), "{typ}");
            } else if !line.starts_with('#') {
                let sample = line.split(['{', ' ']).next().unwrap();
                assert!(sample.starts_with(current), "{sample} under {current}");
            }
        }
        assert_eq!(t.matches("# HELP ").count(), families.len());
        assert!(t.ends_with("\n# EOF\n"), "{t}");
        assert_eq!(t.matches("# EOF").count(), 1);
    }

    #[test]
    fn units_are_named_and_counters_end_in_total() {
        let t = openmetrics(&reply());
        let mut typ = std::collections::HashMap::new();
        for line in t.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let (name, ty) = rest.split_once(' ').unwrap();
                typ.insert(name.to_string(), ty.to_string());
            }
            if let Some(rest) = line.strip_prefix("# UNIT ") {
                let (name, unit) = rest.split_once(' ').unwrap();
                assert!(name.ends_with(&format!("_{unit}")), "{line}");
            }
        }
        for line in samples(&t) {
            let name = line.split(['{', ' ']).next().unwrap();
            if let Some(family) = name.strip_suffix("_total") {
                assert_eq!(
                    typ.get(family).map(String::as_str),
                    Some("counter"),
                    "{line}"
                );
            } else if typ.get(name).map(String::as_str) == Some("counter") {
                panic!("counter sample without _total: {line}");
            }
        }
        assert!(t.contains("# UNIT softgait_loop_wakeup_latency_seconds seconds\n"));
    }

    #[test]
    fn what_the_daemon_does_not_have_is_left_out_not_zero() {
        let mut r = reply();
        r.rt.latency = None;
        r.rt.io.vision.last_pose_age_ms = None;
        r.status.plan = None;
        r.status.adopted_ns = None;
        r.status.mode = Mode::Stopped;
        r.rt.io.can.state = "weird".into();
        let t = openmetrics(&r);
        assert!(!t.contains("softgait_loop_wakeup_latency_seconds"), "{t}");
        assert!(!t.contains("softgait_pose_age_seconds"), "{t}");
        assert!(!t.contains("softgait_plan_"), "{t}");
        assert!(!t.contains("softgait_fault_to_gait_seconds"), "{t}");
        // The maximum falls back to the loop's own counter; an unknown state is shown.
        assert!(t.contains("\nsoftgait_loop_wakeup_latency_max_seconds 0.00031\n"));
        assert!(t.contains("\nsoftgait_can_state{state=\"weird\"} 1\n"));
        assert!(t.contains("\nsoftgait_mode{mode=\"stopped\"} 1\n"));
        assert!(t.ends_with("# EOF\n"));
    }

    #[test]
    fn the_prometheus_format_has_the_same_samples_and_types_counters_by_their_total_name() {
        let om = openmetrics(&reply());
        let prom = render(&reply(), Format::Prometheus);
        assert_eq!(samples(&om), samples(&prom));
        assert!(
            prom.contains("\n# TYPE softgait_faults_total counter\n"),
            "{prom}"
        );
        assert!(
            prom.contains("\n# HELP softgait_faults_total Limb faults"),
            "{prom}"
        );
        assert!(
            prom.contains("\n# TYPE softgait_pose_rejected_total counter\n"),
            "{prom}"
        );
        assert!(prom.contains("\n# TYPE softgait_loop_wakeup_latency_seconds summary\n"));
        assert!(
            !prom.contains("# UNIT") && !prom.contains("# EOF"),
            "{prom}"
        );
        // Every counter's TYPE names a sample that exists.
        for line in prom.lines() {
            if let Some(name) = line
                .strip_prefix("# TYPE ")
                .and_then(|r| r.strip_suffix(" counter"))
            {
                assert!(samples(&prom).iter().any(|s| s.starts_with(name)), "{name}");
            }
        }
    }

    #[test]
    fn numbers_and_label_values_are_written_as_openmetrics_reads_them() {
        assert_eq!(number(f64::NAN), "NaN");
        assert_eq!(number(f64::INFINITY), "+Inf");
        assert_eq!(number(f64::NEG_INFINITY), "-Inf");
        assert_eq!(number(1e-7), "0.0000001");
        assert_eq!(number(3.0), "3");
        assert_eq!(escape("a\"b\\c\nd", true), "a\\\"b\\\\c\\nd");
        assert_eq!(escape("a\"b", false), "a\"b");
    }
}
