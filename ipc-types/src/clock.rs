//! The shared time base: CLOCK_MONOTONIC, in nanoseconds. Stamps in messages use it, and fixed-
//! rate loops sleep to absolute deadlines on it (relative sleeps drift).

/// Now, on CLOCK_MONOTONIC, ns.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute monotonic time `deadline_ns` (clock_nanosleep with TIMER_ABSTIME,
/// retried on EINTR). Returns at once if the deadline has passed.
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sleeps_to_an_absolute_deadline() {
        let start = now_ns();
        sleep_until(start + 2_000_000);
        let late = now_ns() - (start + 2_000_000);
        assert!(late < 50_000_000, "woke {late} ns late");
        let t = now_ns();
        sleep_until(t - 1);
        assert!(now_ns() - t < 5_000_000);
    }
}
