//! What recording costs the controller, and whether the recorder keeps up.
//!
//! Runs the simulator and the daemon as real processes in real time (the shipped config,
//! `--rate` Hz), alternately without and with `isochronctl record` attached, and prints per run
//! the daemon's tick compute and tick-record stage (from its jitter report) and the recorder's
//! losses (from the MCAP's metadata).
//!
//! `cargo bench --bench record_overhead [-- --seconds S --rate HZ --pairs N]` (defaults 20 s,
//! 50 Hz, 2 pairs). Under `cargo test` it does nothing.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().and_then(|d| d.parent()).unwrap().join(name)
}

fn spawn(name: &str, ns: &str, args: &[&str]) -> Child {
    Command::new(bin(name))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .env(ipc_types::service::NAMESPACE_ENV, ns)
        .env("RUST_LOG", "warn")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {name}: {e} (cargo build --release --workspace first)"))
}

fn signal(child: &mut Child, sig: i32) {
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, sig) };
    let _ = child.wait();
}

/// (p50, p99, p99.9) of a row of the daemon's jitter table.
fn row(report: &str, name: &str) -> Option<(f64, f64, f64)> {
    let line = report.lines().find(|l| l.trim_start().starts_with(name))?;
    let v: Vec<f64> = line.trim_start()[name.len()..].split_whitespace().filter_map(|w| w.parse().ok()).collect();
    (v.len() == 6).then(|| (v[1], v[3], v[4]))
}

fn run(record: bool, rate: f64, seconds: f64, dir: &Path) -> String {
    let ns = format!("isochron-bench-record-{}-{record}", std::process::id());
    std::fs::create_dir_all(dir).unwrap();
    let mcap = dir.join("run.mcap");
    let mut recorder = record.then(|| spawn("isochronctl", &ns, &["record", "--out", mcap.to_str().unwrap()]));
    std::thread::sleep(Duration::from_millis(500));
    let mut sim = spawn("ur5e-sim", &ns, &["--mode", "realtime"]);
    let rate_s = rate.to_string();
    let mut daemon =
        spawn("isochrond", &ns, &["--mode", "realtime", "--rate", &rate_s, "--report-dir", dir.to_str().unwrap()]);
    std::thread::sleep(Duration::from_secs_f64(seconds));
    signal(&mut daemon, libc::SIGTERM);
    signal(&mut sim, libc::SIGINT);
    let report = std::fs::read_to_string(dir.join("jitter.txt")).unwrap_or_default();
    let f = |r: Option<(f64, f64, f64)>| r.map(|(a, b, c)| format!("{a:.0} / {b:.0} / {c:.0}")).unwrap_or("–".into());
    let losses = recorder.as_mut().map(|r| {
        signal(r, libc::SIGINT);
        match isochron_record::Recording::read(&mcap).map(|rec| rec.summary) {
            Ok(Some(s)) => format!(
                "{} lost of {} states, {} ticks, {} targets",
                s.lost(),
                s.received(isochron_record::topic::STATE),
                s.received(isochron_record::topic::TICKS),
                s.received(isochron_record::topic::TARGET)
            ),
            Ok(None) => "no summary in the file".into(),
            Err(e) => format!("unreadable: {e:#}"),
        }
    });
    format!(
        "| {} | {} | {} | {} | {} |",
        if record { "attached" } else { "none" },
        f(row(&report, "tick compute")),
        f(row(&report, "tick record")),
        f(row(&report, "wake latency")),
        losses.unwrap_or_else(|| "–".into())
    )
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str, default: f64| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let (seconds, rate, pairs) = (arg("--seconds", 20.0), arg("--rate", 50.0), arg("--pairs", 2.0) as usize);
    let out = std::env::temp_dir().join(format!("isochron-record-bench-{}", std::process::id()));
    println!("real time, {rate} Hz, {seconds} s per run, shipped config; µs p50 / p99 / p99.9");
    println!("| recorder | tick compute | tick record stage | wake latency | recorder losses |");
    println!("|---|---|---|---|---|");
    for k in 0..pairs {
        for record in [false, true] {
            println!("{}", run(record, rate, seconds, &out.join(format!("{k}-{record}"))));
        }
    }
    std::fs::remove_dir_all(out).ok();
}
