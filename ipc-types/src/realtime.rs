//! Real-time scheduling of a process's hot thread, one home for every isochron process that
//! has one (isochrond's loop, isochron-rtde's bridge): the `[realtime]` config section, its
//! checks, and applying it; the claim of a CPU for one controller's loop on a host that runs
//! several ([`claim_cpu`]); the load its benchmarks and soaks measure it under ([`CpuHog`]);
//! and what interrupted its CPU ([`interrupts_on`]).

use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// `[realtime] cpu`: the CPU of the hot thread, by number, or `"auto"`: a CPU no other
/// controller's loop holds, claimed at start ([`claim_cpu`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "CpuSetting", into = "CpuSetting")]
pub enum Cpu {
    /// This CPU; refused at start when another controller's loop holds it.
    Number(usize),
    /// A free CPU, the highest-numbered first (CPU 0 serves most of a host's interrupts).
    Auto,
}

/// How `cpu` is written in TOML: a number or a word.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum CpuSetting {
    Number(usize),
    Word(String),
}

impl TryFrom<CpuSetting> for Cpu {
    type Error = String;
    fn try_from(v: CpuSetting) -> Result<Self, String> {
        match v {
            CpuSetting::Number(n) => Ok(Cpu::Number(n)),
            CpuSetting::Word(w) if w == "auto" => Ok(Cpu::Auto),
            CpuSetting::Word(w) => Err(format!("realtime.cpu must be a CPU number or \"auto\", got \"{w}\"")),
        }
    }
}

impl From<Cpu> for CpuSetting {
    fn from(c: Cpu) -> Self {
        match c {
            Cpu::Number(n) => CpuSetting::Number(n),
            Cpu::Auto => CpuSetting::Word("auto".into()),
        }
    }
}

impl std::fmt::Display for Cpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Cpu::Number(n) => write!(f, "{n}"),
            Cpu::Auto => f.write_str("auto"),
        }
    }
}

/// `[realtime]`: optional hardening; each setting falls back with a warning when not permitted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the thread (1–99; 0: normal scheduling).
    pub fifo_priority: i32,
    /// Pin the thread to this CPU, or to a free one (`"auto"`, resolved by [`claim_cpu`]).
    pub cpu: Option<Cpu>,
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
        if let Some(Cpu::Number(cpu)) = self.cpu {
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
            if let Some(cpu) = self.pinned() {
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

    /// Claims the CPU of `cpu` for `holder` ([`claim_cpu`]) and pins this config to it (`"auto"`
    /// becomes the CPU taken). None without a CPU to pin to. Keep the claim as long as the
    /// thread runs.
    pub fn claim(&mut self, holder: &str) -> Result<Option<CpuClaim>, String> {
        let Some(want) = self.cpu else { return Ok(None) };
        let claim = claim_cpu(want, holder)?;
        self.cpu = Some(Cpu::Number(claim.cpu));
        Ok(Some(claim))
    }

    /// The CPU the thread is pinned to: a number (`"auto"` until [`claim_cpu`] resolved it: none).
    pub fn pinned(&self) -> Option<usize> {
        match self.cpu {
            Some(Cpu::Number(n)) => Some(n),
            _ => None,
        }
    }

    /// Keeps the calling thread, and every thread it starts from now on, off the hot threads'
    /// CPUs: its affinity less this one's CPU and every other CPU `loops` names (the other
    /// controllers' loops on this host, [`claimed_cpus`]), as far as that leaves it a CPU. Call
    /// it on the main thread before it starts any, then [`Self::apply`] on the hot thread.
    /// Without it the scheduler puts the process's other threads on the hot CPU while the hot
    /// thread sleeps, and their wake-ups and timers then interrupt its spin. Nothing to do
    /// without a pinned CPU, or where that CPU is the only one this process may use. Returns
    /// what was refused.
    pub fn keep_other_threads_off(&self, loops: &[usize]) -> Option<String> {
        let cpu = self.pinned()?;
        // SAFETY: sched_getaffinity/sched_setaffinity on the calling thread with a zeroed,
        // correctly sized cpu_set_t; `cpu` was checked against the machine's CPUs by `validate`,
        // and `loops` holds online CPUs (below CPU_SETSIZE).
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                return Some(format!("reading this thread's CPUs ({})", std::io::Error::last_os_error()));
            }
            let mut off_all = set;
            for &c in loops.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
                libc::CPU_CLR(c, &mut off_all);
            }
            libc::CPU_CLR(cpu, &mut off_all);
            libc::CPU_CLR(cpu, &mut set);
            let keep = if libc::CPU_COUNT(&off_all) > 0 { off_all } else { set };
            if libc::CPU_COUNT(&keep) == 0 {
                return None;
            }
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &keep) != 0 {
                return Some(format!("keeping the other threads off CPU {cpu} ({})", std::io::Error::last_os_error()));
            }
        }
        None
    }
}

/// Where the CPU claims live: one lock file per CPU, shared by every isochron process of the
/// host (a tmpfs: claims do not outlive a boot).
pub const CLAIM_DIR: &str = "/dev/shm";

fn claim_path(dir: &Path, cpu: usize) -> PathBuf {
    dir.join(format!("isochron-cpu{cpu}.claim"))
}

/// A CPU held for one controller's loop. The claim is an advisory lock (`flock`) on the CPU's
/// file in [`CLAIM_DIR`]: it ends when the process does, however it ends, so a killed
/// controller leaves no claim behind.
#[derive(Debug)]
pub struct CpuClaim {
    /// The lock; None where every CPU already held a loop and this one shares it.
    _lock: Option<File>,
    /// The CPU.
    pub cpu: usize,
    /// What the operator should know about the choice (a CPU shared, or CPU 0); None: nothing.
    pub warning: Option<String>,
}

/// This process's CPUs (its affinity), in order.
fn allowed_cpus() -> Vec<usize> {
    // SAFETY: sched_getaffinity on the calling thread into a zeroed cpu_set_t we own.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return (0..online_cpus()).collect();
        }
        (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
    }
}

/// The lock of `cpu` taken for `holder`, or None when another process holds it.
fn try_claim(dir: &Path, cpu: usize, holder: &str) -> Result<Option<File>, String> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let path = claim_path(dir, cpu);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o666)
        .open(&path)
        .map_err(|e| format!("cannot open the CPU claim {}: {e}", path.display()))?;
    // Writable by every user (the umask took it away): controllers of several users share the
    // host's CPUs. Only the file's owner may change it, and it already is for the others.
    let _ = std::fs::set_permissions(&path, std::os::unix::fs::PermissionsExt::from_mode(0o666));
    // SAFETY: flock on a file descriptor this function owns.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        let e = std::io::Error::last_os_error();
        return match e.raw_os_error() {
            Some(libc::EWOULDBLOCK) => Ok(None),
            _ => Err(format!("cannot lock the CPU claim {}: {e}", path.display())),
        };
    }
    // The holder's name, for the refusal of a second claim (best effort: the lock is the claim).
    let _ = file.set_len(0).and_then(|()| writeln!(file, "{holder}"));
    Ok(Some(file))
}

/// Who holds `cpu`'s claim, as it wrote itself.
fn holder_of(dir: &Path, cpu: usize) -> String {
    std::fs::read_to_string(claim_path(dir, cpu))
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "another controller".into())
}

/// Claims the loop's CPU for `holder` (say who: `isochrond (namespace 'x', pid 7)`), in
/// [`CLAIM_DIR`]. A number is claimed or refused, naming its holder and the fix; `"auto"`
/// takes the highest-numbered free CPU of this process's, and where every one already runs a
/// loop it shares the first, with a warning that says what that costs.
pub fn claim_cpu(want: Cpu, holder: &str) -> Result<CpuClaim, String> {
    claim_cpu_in(Path::new(CLAIM_DIR), want, holder)
}

/// [`claim_cpu`] with the claims in `dir`.
pub fn claim_cpu_in(dir: &Path, want: Cpu, holder: &str) -> Result<CpuClaim, String> {
    match want {
        Cpu::Number(cpu) => match try_claim(dir, cpu, holder)? {
            Some(lock) => Ok(CpuClaim { _lock: Some(lock), cpu, warning: None }),
            None => Err(format!(
                "realtime.cpu = {cpu}: CPU {cpu} already runs the loop of {}; two loops on one CPU wait behind \
                 each other's spin and tick. Give this controller another CPU, or `cpu = \"auto\"` for a free one",
                holder_of(dir, cpu)
            )),
        },
        Cpu::Auto => {
            let mut cpus = allowed_cpus();
            cpus.reverse();
            for &cpu in &cpus {
                if let Some(lock) = try_claim(dir, cpu, holder)? {
                    let warning = (cpu == 0 && cpus.len() > 1).then(|| {
                        "realtime.cpu = \"auto\": every other CPU runs a controller's loop, so this one runs on CPU \
                         0, which also serves most of the host's interrupts: expect later wake-ups than on a CPU of \
                         its own"
                            .to_string()
                    });
                    return Ok(CpuClaim { _lock: Some(lock), cpu, warning });
                }
            }
            let cpu = *cpus.first().ok_or("this process may run on no CPU")?;
            Ok(CpuClaim {
                _lock: None,
                cpu,
                warning: Some(format!(
                    "realtime.cpu = \"auto\": every CPU of this process already runs a controller's loop ({} of \
                     them), so this one shares CPU {cpu} with {}: each waits behind the other's spin and tick. A host \
                     needs a CPU per controller (docs/operating.md, \"A cell of robots on one host\")",
                    cpus.len(),
                    holder_of(dir, cpu)
                )),
            })
        }
    }
}

/// The CPUs whose claim some process holds now (this one's included), in [`CLAIM_DIR`].
pub fn claimed_cpus() -> Vec<usize> {
    claimed_cpus_in(Path::new(CLAIM_DIR))
}

/// Keeps the calling thread (and the threads it starts afterwards) off every CPU a
/// controller's loop holds on this host ([`claimed_cpus`]): its affinity is every online CPU but
/// those, or every online CPU where the loops hold them all. For a cell's other processes (the
/// simulator), which call it now and then, since loops come and go. Returns the CPUs it may
/// run on, or why it could not set them.
pub fn keep_off_loop_cpus() -> Result<Vec<usize>, String> {
    let loops = claimed_cpus();
    let mut cpus: Vec<usize> = (0..online_cpus()).filter(|c| !loops.contains(c)).collect();
    if cpus.is_empty() {
        cpus = (0..online_cpus()).collect();
    }
    // SAFETY: sched_setaffinity on the calling thread with a zeroed, correctly sized cpu_set_t
    // holding online CPUs below CPU_SETSIZE.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(format!("setting this thread's CPUs to {cpus:?} ({})", std::io::Error::last_os_error()));
        }
    }
    Ok(cpus)
}

/// [`claimed_cpus`] with the claims in `dir`.
pub fn claimed_cpus_in(dir: &Path) -> Vec<usize> {
    (0..online_cpus())
        .filter(|&cpu| {
            let Ok(file) = File::open(claim_path(dir, cpu)) else { return false };
            // SAFETY: flock on a file descriptor this closure owns; a shared lock that cannot
            // be had means a claim holds the file (closing the file drops ours).
            unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) != 0 }
        })
        .collect()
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
    fn a_held_cpu_is_refused_naming_its_holder_and_auto_takes_a_free_one_or_shares_with_a_warning() {
        let dir = tempfile::tempdir().unwrap();
        let ours = cpus();
        let top = *ours.last().unwrap();
        let first = claim_cpu_in(dir.path(), Cpu::Auto, "isochrond (namespace 'a', pid 1)").unwrap();
        assert_eq!((first.cpu, first.warning.is_none()), (top, top != 0), "the highest-numbered CPU first");
        assert_eq!(claimed_cpus_in(dir.path()), [top]);
        let err = claim_cpu_in(dir.path(), Cpu::Number(top), "isochrond (namespace 'b', pid 2)").unwrap_err();
        assert!(err.contains(&format!("CPU {top} already runs the loop of isochrond (namespace 'a', pid 1)")), "{err}");
        assert!(err.contains("cpu = \"auto\""), "the fix: {err}");
        let claims: Vec<CpuClaim> =
            (1..ours.len()).map(|i| claim_cpu_in(dir.path(), Cpu::Auto, &format!("controller {i}")).unwrap()).collect();
        let mut held: Vec<usize> = claims.iter().map(|c| c.cpu).chain([top]).collect();
        held.sort();
        assert_eq!(held, ours, "each a CPU of its own");
        let shared = claim_cpu_in(dir.path(), Cpu::Auto, "one too many").unwrap();
        assert!(shared.warning.as_deref().is_some_and(|w| w.contains("shares CPU") && w.contains("'a'")), "{shared:?}");
        drop((first, claims));
        assert_eq!(claimed_cpus_in(dir.path()), Vec::<usize>::new(), "a claim ends with its holder");
        claim_cpu_in(dir.path(), Cpu::Number(top), "b").expect("free again");
    }

    #[test]
    fn cpu_is_a_number_or_auto_in_toml() {
        #[derive(Debug, Deserialize, Serialize)]
        struct T {
            cpu: Cpu,
        }
        assert_eq!(toml::from_str::<T>("cpu = 3").unwrap().cpu, Cpu::Number(3));
        assert_eq!(toml::from_str::<T>("cpu = \"auto\"").unwrap().cpu, Cpu::Auto);
        assert!(toml::from_str::<T>("cpu = \"any\"").unwrap_err().to_string().contains("a CPU number or \"auto\""));
        assert_eq!(toml::to_string(&T { cpu: Cpu::Auto }).unwrap().trim(), "cpu = \"auto\"");
    }

    #[test]
    fn the_other_threads_keep_off_the_hot_cpu_and_what_they_start_inherits_it() {
        // On a thread of its own: affinity is per thread.
        std::thread::spawn(|| {
            let before = cpus();
            let hot = *before.last().unwrap();
            let cfg = RealtimeConfig { cpu: Some(Cpu::Number(hot)), ..Default::default() };
            assert_eq!(cfg.keep_other_threads_off(&[]), None);
            if before.len() > 1 {
                let after = cpus();
                assert!(!after.contains(&hot) && after.len() == before.len() - 1, "{before:?} → {after:?}");
                let child = std::thread::spawn(cpus).join().unwrap();
                assert_eq!(child, after, "a thread started later inherits the mask");
            }
            // Now the hot CPU is not ours at all, or it was our only one: nothing changes.
            let now = cpus();
            let only = RealtimeConfig { cpu: Some(Cpu::Number(now[0])), ..Default::default() };
            if now.len() == 1 {
                assert_eq!(only.keep_other_threads_off(&[]), None);
                assert_eq!(cpus(), now);
            }
            assert_eq!(RealtimeConfig::default().keep_other_threads_off(&[]), None);
            assert_eq!(cpus(), now, "no pinned CPU: nothing to do");
        })
        .join()
        .unwrap();
    }
}
