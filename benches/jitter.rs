//! Wake-up lateness of the real daemon against this machine's own floor.
//!
//! For each setting (50 Hz and 1 kHz; idle and under a two-thread CPU hog; normal scheduling
//! and the shipped `[realtime]` section) it runs, back to back:
//! - the floor: a bare loop sleeping to absolute deadlines (clock_nanosleep, and the shipped
//!   spin where the setting has it) with the same scheduling, in this process;
//! - the same floor beside the daemon's neighbours: a real-time `ur5e-sim` (publishing states
//!   at 500 Hz) running in a namespace of its own, so that the daemon is compared with a loop
//!   that shares the cores with what it shares them with;
//! - the daemon: `isochronctl demo --mode realtime` (simulator and daemon as real processes)
//!   with a daemon config of that setting, read back from the daemon's jitter report.
//!
//! `--repeats` times (default 3), interleaved, and prints the median run of each with the
//! daemon's ratio to each floor, then what interrupted the loop's CPU in the hardened runs
//! (`/proc/interrupts`). On a shared VM a burst of host preemption sets a run's p99.9 (at 50 Hz
//! a 10 s run has 500 wake-ups): the median run is the machine's, the steal column says how
//! much the host took. `cargo bench --bench jitter [-- --seconds S] [--repeats N]
//! [--cell 50:idle:hardened]... [--out DIR]` (default 10 s per run, about 15 minutes for all
//! eight cells; `--out`: where the daemon's runs write their recording, default the temporary
//! directory). `-- --work` instead runs the floor busy for 0–300 µs after each wake, as a
//! controller computing its tick; `-- --cell two-robots` a cell of two robots on this host (one
//! alone, then two at once, each daemon's lateness beside the floor). Under `cargo test` it only
//! checks the floor loop briefly.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ipc_types::realtime::CpuHog;
use isochron_runtime::config::RealtimeConfig;
use isochron_runtime::{Clock, MonotonicClock};

#[derive(Clone, Copy)]
struct Setting {
    rate_hz: u32,
    hardened: bool,
}

/// The shipped `[realtime]` section (config/isochrond.toml), its CPU resolved as the daemon's
/// claim resolves it (`"auto"`: the CPU a claim takes now, on a host without another
/// controller), so that the floor runs where the daemon's loop will.
fn shipped(root: &Path) -> RealtimeConfig {
    let mut rt = isochron_runtime::config::DaemonConfig::load(&root.join("config/isochrond.toml"))
        .expect("shipped config")
        .realtime;
    if let Some(want) = rt.cpu {
        let claim = ipc_types::realtime::claim_cpu(want, "the jitter bench's probe").expect("a CPU for the loop");
        rt.cpu = Some(ipc_types::realtime::Cpu::Number(claim.cpu));
    }
    rt
}

/// Wake-up lateness percentiles (µs) of a bare fixed-rate sleep loop on its own thread, with
/// the daemon's own scheduling and clock (`rt`; memory is not locked: this process is no
/// controller).
fn floor(rate_hz: u32, rt: Option<&RealtimeConfig>, seconds: f64) -> ipc_types::Percentiles {
    floor_working(rate_hz, rt, seconds, 0)
}

/// The floor loop, busy for `work_us` after each wake-up, as a controller computing its tick.
fn floor_working(rate_hz: u32, rt: Option<&RealtimeConfig>, seconds: f64, work_us: u64) -> ipc_types::Percentiles {
    let rt = rt.map(|r| RealtimeConfig { mlockall: false, ..r.clone() });
    std::thread::spawn(move || {
        let mut clock = MonotonicClock { spin_ns: rt.as_ref().map(|r| u64::from(r.spin_us) * 1000).unwrap_or(0) };
        if let Some(rt) = &rt {
            for refused in rt.apply() {
                eprintln!("floor: not permitted, measuring without: {refused}");
            }
        }
        let period = 1_000_000_000 / u64::from(rate_hz);
        let mut h = ipc_types::latency_histogram();
        let mut next = clock.now_ns() + period;
        let end = next + (seconds * 1e9) as u64;
        while next < end {
            clock.sleep_until(next);
            let woke = clock.now_ns();
            h.saturating_record((woke.saturating_sub(next) / 1000).max(1));
            while clock.now_ns() < woke + work_us * 1000 {
                std::hint::spin_loop();
            }
            next += period;
        }
        ipc_types::Percentiles::of(&h)
    })
    .join()
    .unwrap()
}

/// A binary of the workspace: they sit beside this bench's directory (target/<profile>/deps/..).
fn workspace_binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(|d| d.parent()).unwrap().join(name)
}

/// The floor with a real-time simulator beside it (its own namespace; nobody answers it, so it
/// holds and publishes states, as it does for the daemon).
fn floor_beside_the_simulator(rate_hz: u32, rt: Option<&RealtimeConfig>, seconds: f64) -> ipc_types::Percentiles {
    let mut child = std::process::Command::new(workspace_binary("ur5e-sim"))
        .args(["--mode", "realtime"])
        .env(ipc_types::service::NAMESPACE_ENV, format!("isochron-jitter-floor-{}", std::process::id()))
        .env("RUST_LOG", "error")
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("ur5e-sim is built (cargo build --release --workspace)");
    std::thread::sleep(std::time::Duration::from_millis(500));
    let p = floor(rate_hz, rt, seconds);
    let _ = child.kill();
    let _ = child.wait();
    p
}

/// Time the hypervisor took this virtual machine's CPUs away (the `steal` column of
/// /proc/stat), ms; 0 where the kernel does not say. A steal burst during a run sets its tail:
/// at 50 Hz a 10 s run has 500 samples, so p99 is its fifth-latest wake-up.
fn steal_ms() -> f64 {
    let ticks = std::fs::read_to_string("/proc/stat")
        .ok()
        .and_then(|s| s.lines().next().and_then(|l| l.split_whitespace().nth(8)).and_then(|v| v.parse::<f64>().ok()))
        .unwrap_or(0.0);
    // USER_HZ is 100 on Linux.
    ticks * 10.0
}

/// Each percentile's median over runs (the middle run's; the upper middle for an even count).
fn median(runs: &[ipc_types::Percentiles]) -> ipc_types::Percentiles {
    let mid = |f: fn(&ipc_types::Percentiles) -> f64| {
        let mut v: Vec<f64> = runs.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    ipc_types::Percentiles {
        count: runs.iter().map(|p| p.count).sum(),
        p50: mid(|p| p.p50),
        p90: mid(|p| p.p90),
        p99: mid(|p| p.p99),
        p999: mid(|p| p.p999),
        max: mid(|p| p.max),
    }
}

/// Adds one run's interrupt counts to a cell's.
fn add(total: &mut BTreeMap<String, u64>, run: Vec<(String, u64)>) {
    for (name, n) in run {
        *total.entry(name).or_default() += n;
    }
}

/// A cell's interrupt counts, the most frequent first.
fn sorted(total: BTreeMap<String, u64>) -> Vec<(String, u64)> {
    let mut v: Vec<(String, u64)> = total.into_iter().collect();
    v.sort_by(|a, b| b.1.cmp(&a.1));
    v
}

/// The daemon's wake latency (µs) from `isochronctl demo` with this setting.
fn daemon(root: &Path, s: Setting, seconds: f64, out: &Path) -> Option<ipc_types::Percentiles> {
    let text = std::fs::read_to_string(root.join("config/isochrond.toml")).unwrap();
    let text = if s.hardened {
        text
    } else {
        let mut t = String::new();
        for line in text.lines() {
            let key = line.split('=').next().unwrap_or("").trim();
            let line = match key {
                "fifo_priority" => "fifo_priority = 0",
                "cpu" => "",
                "mlockall" => "mlockall = false",
                "spin_us" => "spin_us = 0",
                _ => line,
            };
            t += line;
            t += "\n";
        }
        t
    };
    let cfg = out.join("isochrond.toml");
    std::fs::create_dir_all(out).unwrap();
    std::fs::write(&cfg, text).unwrap();
    let status = demo(root, s, seconds, &cfg, out).status().ok()?;
    if !status.success() {
        eprintln!("isochronctl demo failed ({status}); see {}", out.display());
        return None;
    }
    wake_latency(out)
}

/// `isochronctl demo` in real time without a cut, for `seconds`, with the daemon config `cfg`,
/// writing into `out` (each demo runs its robot in a namespace of its own).
fn demo(root: &Path, s: Setting, seconds: f64, cfg: &Path, out: &Path) -> std::process::Command {
    let mut c = std::process::Command::new(workspace_binary("isochronctl"));
    c.current_dir(root)
        .args(["demo", "--mode", "realtime", "--anomaly", "0", "--duration"])
        .arg(seconds.to_string())
        .arg("--rate")
        .arg(s.rate_hz.to_string())
        .arg("--daemon-config")
        .arg(cfg)
        .arg("--out")
        .arg(out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    c
}

/// `--cell two-robots`: one robot alone, then two at once (each a simulator and a daemon in a
/// namespace of its own, the shipped configs: each loop claims a CPU of its own), interleaved,
/// at 50 Hz; each daemon's wake-up lateness against the floor of the same run.
fn cell_study(root: &Path, rt: &RealtimeConfig, seconds: f64, repeats: usize, out: &Path) {
    let s = Setting { rate_hz: 50, hardened: true };
    let cfg = root.join("config/isochrond.toml");
    let f = |p: &ipc_types::Percentiles| format!("{:.0} / {:.0} / {:.0} / {:.0}", p.p50, p.p99, p.p999, p.max);
    let (mut floors, mut alone, mut first, mut second) = (vec![], vec![], vec![], vec![]);
    for r in 0..repeats {
        floors.push(floor(s.rate_hz, Some(rt), seconds));
        let dir = out.join(format!("cell-alone-{r}"));
        let Some(a) =
            demo(root, s, seconds, &cfg, &dir).status().ok().filter(|st| st.success()).and_then(|_| wake_latency(&dir))
        else {
            eprintln!("the lone robot's demo failed; see {}", dir.display());
            return;
        };
        alone.push(a);
        let dirs = [out.join(format!("cell-a-{r}")), out.join(format!("cell-b-{r}"))];
        let children: Vec<_> = dirs.iter().filter_map(|d| demo(root, s, seconds, &cfg, d).spawn().ok()).collect();
        let ok = children.into_iter().map(|mut c| c.wait().is_ok_and(|st| st.success())).fold(true, |a, b| a && b);
        match (ok, wake_latency(&dirs[0]), wake_latency(&dirs[1])) {
            (true, Some(a), Some(b)) => {
                first.push(a);
                second.push(b);
            }
            _ => {
                eprintln!("a demo of the pair failed; see {} and {}", dirs[0].display(), dirs[1].display());
                return;
            }
        }
    }
    println!(
        "\na cell of robots on one host: isochrond's wake-up lateness at 50 Hz, µs (p50 / p99 / p99.9 / max), the median of {repeats} interleaved runs of {seconds} s, shipped configs"
    );
    println!("| run | floor | isochrond | p99 against the lone robot's |");
    println!("|---|---|---|---|");
    let (fl, lone) = (median(&floors), median(&alone));
    println!("| one robot alone | {} | {} | – |", f(&fl), f(&lone));
    for (name, runs) in [("two robots: the first", &first), ("two robots: the second", &second)] {
        let d = median(runs);
        println!("| {name} | {} | {} | {:+.0} µs |", f(&fl), f(&d), d.p99 - lone.p99);
    }
}

/// The wake-up lateness in a demo's `jitter.txt`.
fn wake_latency(out: &Path) -> Option<ipc_types::Percentiles> {
    let report = std::fs::read_to_string(out.join("jitter.txt")).ok()?;
    let line = report.lines().find(|l| l.starts_with("wake latency"))?;
    let v: Vec<f64> = line.split_whitespace().skip(2).filter_map(|w| w.parse().ok()).collect();
    (v.len() == 6).then(|| ipc_types::Percentiles {
        count: v[0] as u64,
        p50: v[1],
        p90: v[2],
        p99: v[3],
        p999: v[4],
        max: v[5],
    })
}

/// `--work`: what a tick's computing costs the wake-up. The floor loop at 50 Hz, busy for 0 to
/// 300 µs after each wake (the daemon's tick is about 300 µs), idle and under the 2-core hog,
/// with normal and the shipped scheduling.
fn work_study(rt: &RealtimeConfig, seconds: f64) {
    println!(
        "wake-up lateness at 50 Hz, µs (p50 / p90 / p99 / max), {seconds} s per run, busy for the given time after each wake"
    );
    println!("| load | scheduling | 0 µs | 30 µs | 100 µs | 300 µs |");
    println!("|---|---|---|---|---|---|");
    for hog in [false, true] {
        for hardened in [false, true] {
            let _hog = hog.then(|| CpuHog::start(2));
            let cells: Vec<String> = [0, 30, 100, 300]
                .iter()
                .map(|&w| {
                    let p = floor_working(50, hardened.then_some(rt), seconds, w);
                    format!("{:.0} / {:.0} / {:.0} / {:.0}", p.p50, p.p90, p.p99, p.max)
                })
                .collect();
            println!(
                "| {} | {} | {} |",
                if hog { "2-core hog" } else { "idle" },
                if hardened { "hardened" } else { "normal" },
                cells.join(" | ")
            );
        }
    }
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let full = std::env::args().any(|a| a == "--bench");
    let rt = shipped(&root);
    if !full {
        let p = floor(1000, None, 0.05);
        assert!(p.count > 10 && p.max > 0.0, "the floor loop ran: {p:?}");
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let seconds: f64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    if args.iter().any(|a| a == "--work") {
        work_study(&rt, seconds);
        return;
    }
    let value = |flag: &str| args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1));
    let cells: Vec<&String> =
        args.iter().zip(args.iter().skip(1)).filter(|(a, _)| *a == "--cell").map(|(_, c)| c).collect();
    let repeats: usize = value("--repeats").and_then(|v| v.parse().ok()).filter(|&n| n > 0).unwrap_or(3);
    let base = value("--out").map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    let out = base.join(format!("isochron-jitter-{}", std::process::id()));
    if cells.iter().any(|c| *c == "two-robots") {
        cell_study(&root, &rt, seconds, repeats, &out);
        return;
    }
    println!(
        "wake-up lateness, µs (p50 / p99 / p99.9 / max), the median of {repeats} interleaved runs of {seconds} s; hardened = the shipped [realtime]: \
         SCHED_FIFO {}, CPU {}, spin {} µs; the daemon's runs write to {}",
        rt.fifo_priority,
        rt.pinned().map_or("any".into(), |c| c.to_string()),
        rt.spin_us,
        base.display()
    );
    println!(
        "| rate | load | scheduling | floor | floor beside the simulator | daemon | daemon / floor (p99, p99.9) | daemon / floor beside the simulator (p99, p99.9) | CPU stolen by the host in the {repeats} runs, floor / daemon (ms) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let f = |p: &ipc_types::Percentiles| format!("{:.0} / {:.0} / {:.0} / {:.0}", p.p50, p.p99, p.p999, p.max);
    // What interrupted the loop's CPU, per hardened cell: (cell, floor's, daemon's).
    let mut served = vec![];
    for rate_hz in [50, 1000] {
        for hog in [false, true] {
            for hardened in [false, true] {
                let load = if hog { "2-core hog" } else { "idle" };
                let scheduling = if hardened { "hardened" } else { "normal" };
                let cell = format!("{rate_hz}:{}:{scheduling}", if hog { "hog" } else { "idle" });
                if !cells.is_empty() && !cells.contains(&&cell) {
                    continue;
                }
                let s = Setting { rate_hz, hardened };
                let _hog = hog.then(|| CpuHog::start(2));
                let loop_cpu = rt.pinned().filter(|_| hardened);
                let irqs = || loop_cpu.map(ipc_types::realtime::interrupts_on).unwrap_or_default();
                let (mut fls, mut besides, mut ds) = (vec![], vec![], vec![]);
                let (mut stolen_floor, mut stolen_daemon) = (0.0, 0.0);
                let (mut irq_floor, mut irq_daemon) = (BTreeMap::new(), BTreeMap::new());
                // Interleaved, so that a burst of host preemption lands in one run of one of
                // them, and the median run sets the cell.
                for r in 0..repeats {
                    let stolen = steal_ms();
                    let before = irqs();
                    fls.push(floor(rate_hz, hardened.then_some(&rt), seconds));
                    add(&mut irq_floor, ipc_types::realtime::interrupts_between(&before, &irqs()));
                    stolen_floor += steal_ms() - stolen;
                    besides.push(floor_beside_the_simulator(rate_hz, hardened.then_some(&rt), seconds));
                    let stolen = steal_ms();
                    let dir = out.join(format!("{rate_hz}-{hog}-{hardened}-{r}"));
                    let before = irqs();
                    let Some(d) = daemon(&root, s, seconds, &dir) else { break };
                    ds.push(d);
                    add(&mut irq_daemon, ipc_types::realtime::interrupts_between(&before, &irqs()));
                    stolen_daemon += steal_ms() - stolen;
                }
                if ds.len() < repeats {
                    continue;
                }
                let (fl, beside, d) = (median(&fls), median(&besides), median(&ds));
                let ratio = |a: f64, b: f64| if b > 0.0 { format!("{:.1}×", a / b) } else { "–".into() };
                println!(
                    "| {rate_hz} Hz | {load} | {scheduling} | {} | {} | {} | {}, {} | {}, {} | {stolen_floor:.0} / {stolen_daemon:.0} |",
                    f(&fl),
                    f(&beside),
                    f(&d),
                    ratio(d.p99, fl.p99),
                    ratio(d.p999, fl.p999),
                    ratio(d.p99, beside.p99),
                    ratio(d.p999, beside.p999)
                );
                if loop_cpu.is_some() {
                    served.push((format!("{rate_hz} Hz | {load}"), sorted(irq_floor), sorted(irq_daemon)));
                }
            }
        }
    }
    if let (Some(cpu), false) = (rt.pinned(), served.is_empty()) {
        // Counts over the whole run: the daemon's also covers its start-up and the demo's end,
        // some seconds more than the floor's.
        println!(
            "\ninterrupts served by the loop's CPU {cpu} in the hardened runs, the five most frequent (count over the {repeats} runs)"
        );
        println!("| rate | load | floor | daemon |");
        println!("|---|---|---|---|");
        let top =
            |v: &[(String, u64)]| v.iter().take(5).map(|(n, c)| format!("{n} {c}")).collect::<Vec<_>>().join(", ");
        for (cell, fl, d) in &served {
            println!("| {cell} | {} | {} |", top(fl), top(d));
        }
    }
    std::fs::remove_dir_all(out).ok();
}
