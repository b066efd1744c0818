//! Which limbs are out of the gait, and why: set by the operator or by a fault, and for hardware
//! faults, whether the limb flaps (faults again soon after it came back) and so is held off for a
//! while when its hardware recovers. Plain data on the supervisor's side: the supervisor logs and
//! re-plans on what these methods return.

use crate::config::MAX_LIMBS;
use softgait_rt::hardware::limb_bit;

/// A hardware fault this soon after the same limb's previous one makes it a flapping limb (a coil
/// that trips on overtemperature each time it is used again, a loose connector).
pub const FLAP_WINDOW_NS: u64 = 60_000_000_000;
/// A flapping limb's recovery waits this long after its second fault in a row, doubling with each
/// further one up to [`FLAP_HOLD_MAX_NS`]: without it the daemon re-plans twice per trip and
/// walks a gait that fails again at once.
pub const FLAP_HOLD_NS: u64 = 5_000_000_000;
pub const FLAP_HOLD_MAX_NS: u64 = 300_000_000_000;

/// How long a limb that recovered after `faults` hardware faults in a row waits to return.
pub fn flap_hold_ns(faults: u32) -> u64 {
    match faults {
        0 | 1 => 0,
        n => FLAP_HOLD_NS
            .saturating_mul(1 << (n - 2).min(16))
            .min(FLAP_HOLD_MAX_NS),
    }
}

/// A limb whose hardware recovered but which is held off: it flapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeldOff {
    /// 1-based.
    pub limb: usize,
    /// Hardware faults in a row, each less than [`FLAP_WINDOW_NS`] after the one before.
    pub faults: u32,
    pub hold_ns: u64,
}

/// What a hardware recovery does: the limbs back now (state layout), and the ones held off.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recovered {
    pub back: u32,
    pub held: Vec<HeldOff>,
}

/// The faulty limbs of a robot with `limbs` limbs, as masks in the state layout
/// ([`limb_bit`]), with the flapping limbs' counts and hold-offs.
#[derive(Debug, Clone)]
pub struct LimbHealth {
    limbs: usize,
    /// Faulty limbs.
    stuck: u32,
    /// Of those, the ones the hardware reported (they return when the hardware recovers).
    hw_stuck: u32,
    /// Per limb (index limb - 1): hardware faults in a row less than [`FLAP_WINDOW_NS`] apart,
    /// and when the last one was.
    flaps: [(u32, u64); MAX_LIMBS],
    /// Per limb: recovered hardware held out of the gait until then (a flapping limb).
    back_at: [Option<u64>; MAX_LIMBS],
}

impl LimbHealth {
    /// Every limb healthy. `limbs` is at most [`MAX_LIMBS`] (the config's bound).
    pub fn new(limbs: usize) -> LimbHealth {
        LimbHealth {
            limbs,
            stuck: 0,
            hw_stuck: 0,
            flaps: [(0, 0); MAX_LIMBS],
            back_at: [None; MAX_LIMBS],
        }
    }

    /// The faulty limbs (stuck relaxed), state layout.
    pub fn stuck_mask(&self) -> u32 {
        self.stuck
    }

    /// The faulty limbs, 1-based, in order.
    pub fn stuck_limbs(&self) -> Vec<usize> {
        let m = self.limbs;
        (1..=m)
            .filter(|&k| self.stuck & limb_bit(m, k) != 0)
            .collect()
    }

    /// The operator marks limb `k` (1-based, in range) faulty.
    pub fn set(&mut self, k: usize) {
        self.stuck |= limb_bit(self.limbs, k);
    }

    /// The operator says limb `k` (1-based, in range) works again: whatever reported it, and any
    /// hold-off or flap count, ends.
    pub fn clear(&mut self, k: usize) {
        let bit = limb_bit(self.limbs, k);
        self.stuck &= !bit;
        self.hw_stuck &= !bit;
        self.back_at[k - 1] = None;
        self.flaps[k - 1] = (0, 0);
    }

    /// The loop reported a fault of `limbs` (state layout) at `t_ns`; a `hardware` fault returns
    /// when the hardware recovers, and counts towards flapping when it follows the limb's
    /// previous one within [`FLAP_WINDOW_NS`].
    pub fn fault(&mut self, limbs: u32, hardware: bool, t_ns: u64) {
        let m = self.limbs;
        let all = (1u32 << m) - 1;
        self.stuck |= limbs & all;
        if hardware {
            self.hw_stuck |= limbs & all;
            for k in (1..=m).filter(|&k| limbs & limb_bit(m, k) != 0) {
                let (n, last) = self.flaps[k - 1];
                let again = n > 0 && t_ns.saturating_sub(last) < FLAP_WINDOW_NS;
                self.flaps[k - 1] = (if again { n + 1 } else { 1 }, t_ns);
            }
        }
    }

    /// The hardware of `limbs` recovered at `t_ns`. Of the hardware-faulted ones, those that did
    /// not flap are back now; a flapping one is held off for [`flap_hold_ns`] (once: a further
    /// recovery while held off does not move its return), see [`LimbHealth::due`].
    /// The limbs back are still faulty until [`LimbHealth::returned`] takes them.
    pub fn recovered(&mut self, limbs: u32, t_ns: u64) -> Recovered {
        let m = self.limbs;
        let mut out = Recovered::default();
        for k in (1..=m).filter(|&k| limbs & self.hw_stuck & limb_bit(m, k) != 0) {
            let faults = self.flaps[k - 1].0;
            let hold = flap_hold_ns(faults);
            if hold == 0 {
                out.back |= limb_bit(m, k);
            } else if self.back_at[k - 1].is_none() {
                out.held.push(HeldOff {
                    limb: k,
                    faults,
                    hold_ns: hold,
                });
                self.back_at[k - 1] = Some(t_ns.saturating_add(hold));
            }
        }
        out
    }

    /// The held-off limbs whose hold-off is over at `now_ns` (their hold-off ends here).
    pub fn due(&mut self, now_ns: u64) -> u32 {
        let m = self.limbs;
        let mut due = 0;
        for k in 1..=m {
            if self.back_at[k - 1].is_some_and(|t| now_ns >= t) {
                self.back_at[k - 1] = None;
                due |= limb_bit(m, k);
            }
        }
        due
    }

    /// Of `back`, the hardware-faulted limbs, which are no longer faulty: the limbs that return.
    pub fn returned(&mut self, back: u32) -> u32 {
        let back = back & self.hw_stuck;
        self.hw_stuck &= !back;
        self.stuck &= !back;
        back
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: usize = 3;
    const S: u64 = 1_000_000_000;

    /// Limb 2's hardware fails at `t` and recovers 1 s later; what the recovery does.
    fn trip(h: &mut LimbHealth, t: u64) -> Recovered {
        let bit = limb_bit(M, 2);
        h.fault(bit, true, t);
        assert_eq!(h.stuck_limbs(), [2]);
        h.recovered(bit, t + S)
    }

    #[test]
    fn a_flapping_limb_is_held_off_doubling_up_to_the_max() {
        let mut h = LimbHealth::new(M);
        let bit = limb_bit(M, 2);
        // The first fault is not flapping: back at once.
        let r = trip(&mut h, 0);
        assert_eq!(
            r,
            Recovered {
                back: bit,
                held: vec![]
            }
        );
        assert_eq!(h.returned(r.back), bit);
        assert_eq!(h.stuck_mask(), 0);
        let mut t = 10 * S;
        let mut expected = FLAP_HOLD_NS;
        for faults in 2..=12 {
            let r = trip(&mut h, t);
            assert_eq!(r.back, 0, "fault {faults}: back at once");
            assert_eq!(
                r.held,
                [HeldOff {
                    limb: 2,
                    faults,
                    hold_ns: expected
                }]
            );
            // Another recovery while held off changes nothing.
            assert_eq!(h.recovered(bit, t + 2 * S), Recovered::default());
            assert_eq!(h.due(t + S + expected - 1), 0);
            assert_eq!(h.due(t + S + expected), bit);
            assert_eq!(h.due(t + S + expected), 0, "due once");
            assert_eq!(h.returned(bit), bit);
            assert_eq!(h.stuck_mask(), 0);
            // The next fault comes within the window of this one.
            t += FLAP_WINDOW_NS - S;
            expected = (expected * 2).min(FLAP_HOLD_MAX_NS);
        }
        assert_eq!(expected, FLAP_HOLD_MAX_NS);
    }

    #[test]
    fn the_operators_clear_ends_the_hold_off_and_the_count() {
        let mut h = LimbHealth::new(M);
        let bit = limb_bit(M, 2);
        let r = trip(&mut h, 0);
        h.returned(r.back);
        assert_eq!(trip(&mut h, 10 * S).held.len(), 1);
        h.clear(2);
        assert_eq!(h.stuck_mask(), 0);
        assert_eq!(h.due(u64::MAX), 0, "no hold-off left");
        // Counting starts over: the next fault is a first one again.
        assert_eq!(trip(&mut h, 20 * S).back, bit);
    }

    #[test]
    fn faults_further_apart_than_the_window_do_not_count_as_flapping() {
        let mut h = LimbHealth::new(M);
        let bit = limb_bit(M, 2);
        let mut t = 0;
        for _ in 0..5 {
            let r = trip(&mut h, t);
            assert_eq!(r.back, bit);
            h.returned(r.back);
            t += FLAP_WINDOW_NS;
        }
        // Exactly the window after the last one: a first fault again; then one within it.
        h.fault(bit, true, t);
        h.fault(bit, true, t + FLAP_WINDOW_NS - 1);
        let held = h.recovered(bit, t + FLAP_WINDOW_NS).held;
        assert_eq!((held[0].faults, held[0].hold_ns), (2, FLAP_HOLD_NS));
    }

    #[test]
    fn only_hardware_faults_return_with_the_hardware() {
        let mut h = LimbHealth::new(M);
        h.set(1);
        h.fault(limb_bit(M, 3), false, 0);
        assert_eq!(h.stuck_limbs(), [1, 3]);
        let all = (1 << M) - 1;
        assert_eq!(h.recovered(all, S), Recovered::default());
        assert_eq!(h.returned(all), 0);
        assert_eq!(h.stuck_limbs(), [1, 3]);
        h.clear(1);
        h.clear(3);
        assert_eq!(h.stuck_mask(), 0);
    }
}
