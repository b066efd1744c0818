//! Drift detection: has the surface changed under the robot?
//!
//! After each complete period of the running gait, the observed period reward (the sum of its
//! transitions' body-frame samples, the paper's J(L) as measured) is compared with the planned
//! one (the sum of the learned means). The residual of each component is standardised by the
//! period's standard deviation from the learned per-arc variances (sigma^2 = sum of the arcs'
//! variances, each floored), and fed to a two-sided CUSUM (Page's test):
//!
//!   S+ = max(0, S+ + z - k),   S- = max(0, S- - z - k),   drift when S+ > h or S- > h.
//!
//! k (slack) tolerates small offsets; h (threshold) sets the false-alarm rate; both are in
//! standard deviations and come from the config. The decision and its evidence are returned as
//! data so they can go to the log and the status.

use crate::config::Drift as DriftConfig;
use crate::executor::Observation;

/// Reward component names, for evidence.
pub const COMPONENTS: [&str; 3] = ["x", "y", "theta"];

/// One period's test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeriodReport {
    /// Periods seen since the last reset.
    pub period: u32,
    pub observed: [f64; 3],
    pub planned: [f64; 3],
    /// Standardised residual per component.
    pub z: [f64; 3],
    pub s_pos: [f64; 3],
    pub s_neg: [f64; 3],
    /// Set when the detector decides the surface changed.
    pub drift: Option<DriftEvidence>,
}

/// Why the detector fired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriftEvidence {
    /// 0 = x, 1 = y, 2 = theta.
    pub component: usize,
    /// +1: the robot gets more than planned in that component, -1 less.
    pub direction: i8,
    /// The CUSUM statistic that crossed the threshold.
    pub statistic: f64,
    pub threshold: f64,
    pub periods: u32,
}

impl std::fmt::Display for DriftEvidence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} reward {} than planned: CUSUM {:.2} > {:.2} after {} periods",
            COMPONENTS[self.component.min(2)],
            if self.direction > 0 {
                "higher"
            } else {
                "lower"
            },
            self.statistic,
            self.threshold,
            self.periods
        )
    }
}

/// Two-sided CUSUM on each reward component.
#[derive(Debug, Clone)]
pub struct DriftDetector {
    k: f64,
    h: f64,
    min_periods: u32,
    s_pos: [f64; 3],
    s_neg: [f64; 3],
    periods: u32,
}

impl DriftDetector {
    pub fn new(cfg: &DriftConfig) -> DriftDetector {
        DriftDetector {
            k: cfg.slack_sigma,
            h: cfg.threshold_sigma,
            min_periods: cfg.min_periods,
            s_pos: [0.0; 3],
            s_neg: [0.0; 3],
            periods: 0,
        }
    }

    /// Starts over (after a re-plan or re-exploration).
    pub fn reset(&mut self) {
        self.s_pos = [0.0; 3];
        self.s_neg = [0.0; 3];
        self.periods = 0;
    }

    /// Tests one complete period. `sigma` must be > 0 per component (floored by the caller).
    pub fn observe_period(
        &mut self,
        observed: [f64; 3],
        planned: [f64; 3],
        sigma: [f64; 3],
    ) -> PeriodReport {
        self.periods += 1;
        let mut z = [0.0; 3];
        let mut drift: Option<DriftEvidence> = None;
        for c in 0..3 {
            z[c] = (observed[c] - planned[c]) / sigma[c].max(f64::MIN_POSITIVE);
            self.s_pos[c] = (self.s_pos[c] + z[c] - self.k).max(0.0);
            self.s_neg[c] = (self.s_neg[c] - z[c] - self.k).max(0.0);
            if self.periods < self.min_periods {
                continue;
            }
            for (stat, direction) in [(self.s_pos[c], 1), (self.s_neg[c], -1)] {
                if stat > self.h && drift.is_none_or(|d| stat - self.h > d.statistic - d.threshold)
                {
                    drift = Some(DriftEvidence {
                        component: c,
                        direction,
                        statistic: stat,
                        threshold: self.h,
                        periods: self.periods,
                    });
                }
            }
        }
        PeriodReport {
            period: self.periods,
            observed,
            planned,
            z,
            s_pos: self.s_pos,
            s_neg: self.s_neg,
            drift,
        }
    }
}

/// Sums one gait period's observed rewards from the observation stream. A period counts only
/// if every one of its transitions, in walk order, had a sample (vision was fresh throughout).
#[derive(Debug, Clone, Default)]
pub struct PeriodAccumulator {
    generation: u64,
    next_pos: u16,
    sum: [f64; 3],
    ok: bool,
}

impl PeriodAccumulator {
    /// Adds a transition and its sample (None: no pose). Returns the period's total when `o`
    /// closes a complete period of generation `generation`.
    pub fn push(
        &mut self,
        generation: u64,
        o: &Observation,
        sample: Option<[f64; 3]>,
    ) -> Option<[f64; 3]> {
        let Some(pos) = o.walk_pos else {
            return None; // transit onto the walk: not part of any period
        };
        if o.generation != generation {
            return None;
        }
        if generation != self.generation || pos == 0 {
            self.generation = generation;
            self.next_pos = 0;
            self.sum = [0.0; 3];
            self.ok = pos == 0;
        }
        if pos != self.next_pos {
            self.ok = false;
        }
        self.next_pos = pos.wrapping_add(1);
        match sample {
            Some(s) => (0..3).for_each(|c| self.sum[c] += s[c]),
            None => self.ok = false,
        }
        if o.period_end {
            let done = self.ok.then_some(self.sum);
            self.ok = false;
            return done;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> DriftConfig {
        DriftConfig {
            slack_sigma: 0.5,
            threshold_sigma: 5.0,
            min_periods: 3,
        }
    }

    /// Deterministic noise in [-1, 1].
    fn noise(i: u32) -> f64 {
        let x = (i.wrapping_mul(2_654_435_761) >> 8) as f64 / (1u32 << 24) as f64;
        2.0 * x - 1.0
    }

    #[test]
    fn no_alarm_on_the_planned_surface() {
        let mut d = DriftDetector::new(&cfg());
        for i in 0..500 {
            let obs = [
                4.0 + 0.8 * noise(i),
                0.3 * noise(i + 7),
                2.0 * noise(i + 13),
            ];
            let r = d.observe_period(obs, [4.0, 0.0, 0.0], [0.8, 0.3, 2.0]);
            assert!(r.drift.is_none(), "false alarm at period {i}: {r:?}");
        }
    }

    #[test]
    fn detects_a_drop_in_x_within_a_few_periods() {
        let mut d = DriftDetector::new(&cfg());
        for i in 0..20 {
            let r = d.observe_period([4.0 + 0.5 * noise(i), 0.0, 0.0], [4.0, 0.0, 0.0], [1.0; 3]);
            assert!(r.drift.is_none());
        }
        // The surface turns slippery: x per period halves (a 2 sigma drop).
        let mut fired = None;
        for i in 0..20 {
            let r = d.observe_period([2.0 + 0.5 * noise(i), 0.0, 0.0], [4.0, 0.0, 0.0], [1.0; 3]);
            if let Some(e) = r.drift {
                fired = Some((i, e));
                break;
            }
        }
        let (after, e) = fired.expect("drift detected");
        assert!(after <= 5, "took {after} periods");
        assert_eq!((e.component, e.direction), (0, -1));
        assert!(e.statistic > e.threshold);
        assert!(e.to_string().contains("x reward lower than planned"));
    }

    #[test]
    fn min_periods_holds_the_alarm_back() {
        let mut d = DriftDetector::new(&cfg());
        let r1 = d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        let r2 = d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        let r3 = d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3]);
        assert!(r1.drift.is_none() && r2.drift.is_none());
        assert!(r3.drift.is_some());
        d.reset();
        assert!(
            d.observe_period([100.0, 0.0, 0.0], [0.0; 3], [1.0; 3])
                .drift
                .is_none()
        );
    }

    fn ob(generation: u64, pos: u16, end: bool) -> Observation {
        Observation {
            generation,
            walk_pos: Some(pos),
            period_end: end,
            from: 0,
            to: 1,
            started_ns: 0,
            matched_ns: 0,
            ended_ns: 0,
            start: None,
            end: None,
        }
    }

    #[test]
    fn periods_count_only_when_complete() {
        let mut a = PeriodAccumulator::default();
        let s = Some([1.0, 0.5, -1.0]);
        // Joining mid-period: the first partial period does not count.
        assert_eq!(a.push(1, &ob(1, 1, false), s), None);
        assert_eq!(a.push(1, &ob(1, 2, true), s), None);
        // A full period of three.
        assert_eq!(a.push(1, &ob(1, 0, false), s), None);
        assert_eq!(a.push(1, &ob(1, 1, false), s), None);
        assert_eq!(a.push(1, &ob(1, 2, true), s), Some([3.0, 1.5, -3.0]));
        // One missing pose spoils the period.
        a.push(1, &ob(1, 0, false), s);
        a.push(1, &ob(1, 1, false), None);
        assert_eq!(a.push(1, &ob(1, 2, true), s), None);
        // Another generation's observations are ignored.
        assert_eq!(a.push(2, &ob(1, 0, true), s), None);
    }
}
