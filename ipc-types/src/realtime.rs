//! Real-time scheduling of a process's hot thread, one home for every isochron process that
//! has one (isochrond's loop, isochron-rtde's bridge): the `[realtime]` config section, its
//! checks, and applying it; and the load its benchmarks and soaks measure it under
//! ([`CpuHog`]).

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
            let _ = t.join();
        }
    }
}
