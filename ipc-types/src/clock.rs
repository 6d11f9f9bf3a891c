//! The shared time base: CLOCK_MONOTONIC, in nanoseconds. Stamps in messages use it, and fixed-
//! rate loops sleep to absolute deadlines on it (relative sleeps drift). Tools that write
//! wall-clock times (MCAP log times, ROS 2 headers, Foxglove) map stamps with [`UnixOffset`].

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

/// Now, on the Unix (wall) clock, ns since the epoch (0 for a clock set before 1970).
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// The Unix clock minus CLOCK_MONOTONIC, read once: maps a message's monotonic stamp to wall
/// time, so that every stamp a process writes moves with the one clock (a wall-clock step
/// while it runs shifts none of them apart).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnixOffset {
    offset_ns: i128,
}

impl UnixOffset {
    /// The offset now.
    pub fn now() -> Self {
        Self { offset_ns: unix_now_ns() as i128 - now_ns() as i128 }
    }

    /// A given offset (tests, replays).
    pub fn from_ns(offset_ns: i128) -> Self {
        Self { offset_ns }
    }

    /// The Unix time (ns) of a CLOCK_MONOTONIC stamp, clamped at the epoch.
    pub fn unix_ns(&self, stamp_ns: u64) -> u64 {
        (stamp_ns as i128 + self.offset_ns).clamp(0, u64::MAX as i128) as u64
    }

    /// The same, with a zero stamp (a sender that set none) read as now.
    pub fn unix_ns_or_now(&self, stamp_ns: u64) -> u64 {
        if stamp_ns == 0 { unix_now_ns() } else { self.unix_ns(stamp_ns) }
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

    #[test]
    fn a_monotonic_stamp_maps_to_the_unix_clock_now() {
        let offset = UnixOffset::now();
        let mapped = offset.unix_ns(now_ns()) as i128;
        assert!((mapped - unix_now_ns() as i128).abs() < 50_000_000, "{mapped} against {}", unix_now_ns());
        assert_eq!(UnixOffset::from_ns(-10).unix_ns(5), 0);
        assert_eq!(UnixOffset::from_ns(1_000).unix_ns(5), 1_005);
        assert!(offset.unix_ns_or_now(0).abs_diff(unix_now_ns()) < 50_000_000, "no stamp: now");
        assert_eq!(UnixOffset::from_ns(1_000).unix_ns_or_now(5), 1_005);
    }
}
