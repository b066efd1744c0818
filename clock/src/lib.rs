//! The one clock of softgait: CLOCK_MONOTONIC in nanoseconds. Used by the daemon, the loop and
//! driver-can's bus (which converts the kernel's frame timestamps onto it); the vision process
//! stamps poses with Python's `time.monotonic_ns()`, the same clock.

/// CLOCK_MONOTONIC now, nanoseconds.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// The loop period for a rate in Hz (a rate of 0 is taken as 1 Hz).
pub fn period_ns(rate_hz: u32) -> u64 {
    1_000_000_000 / u64::from(rate_hz.max(1))
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `t_ns` (TIMER_ABSTIME, so a late wake-up does
/// not shift later deadlines). Signals interrupt the sleep; it resumes to the same deadline.
pub fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: ts is valid; a null remainder is allowed with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_and_an_absolute_sleep() {
        assert_eq!(period_ns(1000), 1_000_000);
        assert_eq!(period_ns(0), 1_000_000_000);
        let t0 = monotonic_ns();
        sleep_until_ns(t0 + 2_000_000);
        assert!(monotonic_ns() >= t0 + 2_000_000);
    }
}
