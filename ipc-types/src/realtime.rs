//! Real-time scheduling of a process's hot thread, one home for every isochron process that
//! has one (isochrond's loop, isochron-rtde's bridge): the `[realtime]` config section, its
//! checks, and applying it; the load its benchmarks and soaks measure it under ([`CpuHog`]);
//! and what interrupted its CPU ([`interrupts_on`]).

use serde::{Deserialize, Serialize};

/// `[realtime]`: optional hardening; each setting falls back with a warning when not permitted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the thread (1–99; 0: normal scheduling).
    pub fifo_priority: i32,
    /// Pin the thread to this CPU.
    pub cpu: Option<usize>,
    /// Lock all pages in memory.
    pub mlockall: bool,
    /// Sleep until this long before each deadline, then spin on the clock to it (µs; 0: sleep
    /// all the way). Trades CPU (spin_us per period) for wake-up lateness.
    pub spin_us: u32,
}

/// The machine's online CPUs, at most `CPU_SETSIZE`. Not this process's affinity
/// (`available_parallelism`): a process started under `taskset` or systemd's `CPUAffinity=` may
/// still pin its hot thread to any online CPU.
fn online_cpus() -> usize {
    // SAFETY: sysconf has no preconditions.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    let n =
        if online > 0 { online as usize } else { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) };
    n.min(libc::CPU_SETSIZE as usize)
}

/// Upper bound of [`RealtimeConfig::spin_us`], µs.
pub const MAX_SPIN_US: u32 = 2_000;

impl RealtimeConfig {
    /// Checks every value that could panic or cannot work, naming the field: `period_us` is
    /// the thread's period (the spin must stay under half of it).
    pub fn validate(&self, period_us: f64) -> Result<(), String> {
        if !(0..=99).contains(&self.fifo_priority) {
            return Err(format!(
                "realtime.fifo_priority must be within 0..99 (0: normal scheduling), got {}",
                self.fifo_priority
            ));
        }
        if self.spin_us > MAX_SPIN_US || f64::from(self.spin_us) >= 0.5 * period_us {
            return Err(format!(
                "realtime.spin_us must be within 0..{MAX_SPIN_US} µs and under half the period ({:.0} µs), got {}",
                0.5 * period_us,
                self.spin_us
            ));
        }
        if let Some(cpu) = self.cpu {
            let cpus = online_cpus();
            if cpu >= cpus {
                return Err(format!("realtime.cpu must be a CPU of this machine, 0..{}, got {cpu}", cpus - 1));
            }
        }
        Ok(())
    }

    /// Applies the settings to the calling thread (pinning, SCHED_FIFO) and process (mlockall).
    /// Returns what was not permitted, each with how to grant it; the rest stays applied.
    pub fn apply(&self) -> Vec<String> {
        let mut refused = vec![];
        // SAFETY: plain libc calls on the current thread/process with valid arguments; the CPU
        // index was checked against the machine's CPUs (below CPU_SETSIZE) by `validate`.
        unsafe {
            if self.mlockall && libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
                refused.push(format!(
                    "mlockall ({}; LimitMEMLOCK=infinity or CAP_IPC_LOCK)",
                    std::io::Error::last_os_error()
                ));
            }
            if let Some(cpu) = self.cpu {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    refused.push(format!("pinning to CPU {cpu} ({})", std::io::Error::last_os_error()));
                }
            }
            if self.fifo_priority > 0 {
                let p = libc::sched_param { sched_priority: self.fifo_priority };
                if libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) != 0 {
                    refused.push(format!(
                        "SCHED_FIFO {} ({}; LimitRTPRIO={} or CAP_SYS_NICE)",
                        self.fifo_priority,
                        std::io::Error::last_os_error(),
                        self.fifo_priority
                    ));
                }
            }
        }
        refused
    }

    /// Keeps the calling thread, and every thread it starts from now on, off the hot thread's
    /// CPU: its affinity less `cpu`. Call it on the main thread before it starts any, then
    /// [`Self::apply`] on the hot thread. Without it the scheduler puts the process's other
    /// threads on the hot CPU while the hot thread sleeps, and their wake-ups and timers then
    /// interrupt its spin. Nothing to do without a pinned CPU, or where that CPU is the only
    /// one this process may use. Returns what was refused.
    pub fn keep_other_threads_off_the_cpu(&self) -> Option<String> {
        let cpu = self.cpu?;
        // SAFETY: sched_getaffinity/sched_setaffinity on the calling thread with a zeroed,
        // correctly sized cpu_set_t; `cpu` was checked against the machine's CPUs by `validate`.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                return Some(format!("reading this thread's CPUs ({})", std::io::Error::last_os_error()));
            }
            libc::CPU_CLR(cpu, &mut set);
            if libc::CPU_COUNT(&set) == 0 {
                return None;
            }
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                return Some(format!("keeping the other threads off CPU {cpu} ({})", std::io::Error::last_os_error()));
            }
        }
        None
    }
}

/// Interrupts a CPU has served, by source, as `/proc/interrupts` counts them: a device line by
/// its name (`virtio1-req.0`), the kernel's own by their mnemonic (`LOC` timer, `RES`
/// reschedule, `CAL` function call, `TLB` shootdown). Empty where the file cannot be read.
/// Two readings around a run say what interrupted a hot thread pinned there.
pub fn interrupts_on(cpu: usize) -> Vec<(String, u64)> {
    std::fs::read_to_string("/proc/interrupts").map(|t| parse_interrupts(&t, cpu)).unwrap_or_default()
}

/// [`interrupts_on`] of a `/proc/interrupts` text.
fn parse_interrupts(text: &str, cpu: usize) -> Vec<(String, u64)> {
    let mut lines = text.lines();
    let cpus = lines.next().map(|h| h.split_whitespace().count()).unwrap_or(0);
    if cpu >= cpus {
        return vec![];
    }
    lines
        .filter_map(|line| {
            let mut words = line.split_whitespace();
            let label = words.next()?.trim_end_matches(':');
            let counts: Vec<&str> = words.by_ref().take(cpus).collect();
            let count = counts.get(cpu)?.parse::<u64>().ok()?;
            // A numbered line ends with its device's name; the kernel's keep their mnemonic.
            let rest: Vec<&str> = words.collect();
            let name =
                if label.chars().all(|c| c.is_ascii_digit()) { rest.last().copied().unwrap_or(label) } else { label };
            Some((name.to_string(), count))
        })
        .collect()
}

/// What a CPU served between two [`interrupts_on`] readings, the most frequent first, zeros
/// left out.
pub fn interrupts_between(before: &[(String, u64)], after: &[(String, u64)]) -> Vec<(String, u64)> {
    let mut d: Vec<(String, u64)> = after
        .iter()
        .filter_map(|(name, n)| {
            let was = before.iter().find(|(b, _)| b == name).map_or(0, |(_, b)| *b);
            (*n > was).then(|| (name.clone(), n - was))
        })
        .collect();
    d.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
    d
}

/// Busy threads until dropped: the CPU load under which the jitter bench and `isochronctl
/// soak --hog` measure the real-time settings (two of them fill a 2-core machine).
pub struct CpuHog {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl CpuHog {
    /// Starts `threads` busy threads at normal scheduling.
    pub fn start(threads: usize) -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let threads = (0..threads)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                    }
                })
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for CpuHog {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            // A hog thread that panicked has stopped hogging: nothing is left to undo.
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's CPUs.
    fn cpus() -> Vec<usize> {
        // SAFETY: sched_getaffinity on the calling thread into a zeroed cpu_set_t we own.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set), 0);
            (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
        }
    }

    #[test]
    fn interrupts_are_read_per_cpu_by_device_name_or_mnemonic() {
        let text = "           CPU0       CPU1       \n \
            36:          0     583886  PCI-MSIX-0000:00:02.0   1-edge      virtio1-req.0\n \
            39:      52911          0  PCI-MSIX-0000:00:03.0   2-edge      virtio2-output.0\n\
            LOC:   10324932    8069989   Local timer interrupts\n\
            ERR:          0\n";
        let cpu1 = parse_interrupts(text, 1);
        assert_eq!(
            cpu1,
            vec![("virtio1-req.0".into(), 583886), ("virtio2-output.0".into(), 0), ("LOC".into(), 8069989)]
        );
        assert_eq!(parse_interrupts(text, 0)[0], ("virtio1-req.0".into(), 0));
        assert!(parse_interrupts(text, 2).is_empty(), "no such CPU");
        let later = vec![("virtio1-req.0".into(), 583986), ("virtio2-output.0".into(), 0), ("LOC".into(), 8070989)];
        assert_eq!(interrupts_between(&cpu1, &later), vec![("LOC".into(), 1000), ("virtio1-req.0".into(), 100)]);
    }

    #[test]
    fn the_other_threads_keep_off_the_hot_cpu_and_what_they_start_inherits_it() {
        // On a thread of its own: affinity is per thread.
        std::thread::spawn(|| {
            let before = cpus();
            let hot = *before.last().unwrap();
            let cfg = RealtimeConfig { cpu: Some(hot), ..Default::default() };
            assert_eq!(cfg.keep_other_threads_off_the_cpu(), None);
            if before.len() > 1 {
                let after = cpus();
                assert!(!after.contains(&hot) && after.len() == before.len() - 1, "{before:?} → {after:?}");
                let child = std::thread::spawn(cpus).join().unwrap();
                assert_eq!(child, after, "a thread started later inherits the mask");
            }
            // Now the hot CPU is not ours at all, or it was our only one: nothing changes.
            let now = cpus();
            let only = RealtimeConfig { cpu: Some(now[0]), ..Default::default() };
            if now.len() == 1 {
                assert_eq!(only.keep_other_threads_off_the_cpu(), None);
                assert_eq!(cpus(), now);
            }
            assert_eq!(RealtimeConfig::default().keep_other_threads_off_the_cpu(), None);
            assert_eq!(cpus(), now, "no pinned CPU: nothing to do");
        })
        .join()
        .unwrap();
    }
}
