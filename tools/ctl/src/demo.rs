//! The one-command demo: `ur5e-sim` and `isochrond` as real processes, the shipped
//! lemniscate model, an injected control cut, and a summary of what happened.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use ipc_types::{ControlKind, SimCommand, SimCommandKind, ports, state_flags};

use crate::client::Client;

#[derive(Args, Clone)]
pub struct DemoArgs {
    /// Model directory.
    #[arg(long, default_value = "models/lemniscate")]
    pub model: PathBuf,
    /// The demonstration the model was trained on (its trajectory 0 is the reference path).
    #[arg(long, default_value = "data/lemniscate.csv")]
    pub demo: PathBuf,
    /// Daemon config.
    #[arg(long, default_value = "config/isochrond.toml")]
    pub daemon_config: PathBuf,
    /// Simulated seconds to run.
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// When the control cut starts (s of simulated time) and how long it lasts (0: none).
    #[arg(long, default_value_t = 10.0)]
    pub anomaly_at: f64,
    #[arg(long, default_value_t = 6.0)]
    pub anomaly: f64,
    /// Run the daemon with feedback off.
    #[arg(long)]
    pub no_feedback: bool,
    /// The daemon's policy: phase_amplitude or dmp (the baseline); default: the daemon config's.
    #[arg(long)]
    pub policy: Option<String>,
    /// Feedback gain g (1/s); default: the daemon config's.
    #[arg(long)]
    pub gain: Option<f64>,
    /// Loop rate of the daemon, Hz; default: the daemon config's.
    #[arg(long)]
    pub rate: Option<f64>,
    /// lockstep: deterministic and faster than real time; realtime: wall-clock paced.
    #[arg(long, default_value = "realtime")]
    pub mode: String,
    /// Where the processes' records and reports go.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Also write the summary as JSON here.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
}

/// A child process, terminated when dropped.
struct Proc {
    name: &'static str,
    child: Child,
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let p = exe.parent().context("executable directory")?.join(name);
    if !p.exists() {
        bail!("{} is not built (cargo build --release --workspace)", p.display());
    }
    Ok(p)
}

fn spawn(name: &'static str, args: &[String], log: &Path) -> Result<Proc> {
    let out = std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let child = Command::new(sibling(name)?)
        .args(args)
        .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()))
        .stdout(Stdio::from(out))
        .stderr(Stdio::from(err))
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    Ok(Proc { name, child })
}

fn wait_exit(p: &mut Proc, timeout: Duration) -> Result<()> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(s) = p.child.try_wait()? {
            if !s.success() {
                bail!("{} exited with {s}", p.name);
            }
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    bail!("{} did not exit within {timeout:?}", p.name)
}

/// Per-sample state records written by `ur5e-sim --record`.
struct Sample {
    t: f64,
    flags: u32,
    pos: [f64; 3],
    vel: [f64; 3],
}

fn read_states(path: &Path) -> Result<Vec<Sample>> {
    let mut r = csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut out = Vec::new();
    for rec in r.records() {
        let rec = rec?;
        let f = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        out.push(Sample { t: f(1), flags: f(2) as u32, pos: [f(4), f(5), f(6)], vel: [f(7), f(8), f(9)] });
    }
    Ok(out)
}

/// Trajectory 0 of the demonstration from t ≥ 5 s (on the cycle): positions and peak speed.
fn reference_path(path: &Path) -> Result<(Vec<[f64; 3]>, f64)> {
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("cannot read the demonstration {}", path.display()))?;
    let mut pts = Vec::new();
    let mut peak: f64 = 0.0;
    for rec in r.records() {
        let rec = rec?;
        let f = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        if rec.get(0) != Some("0") || f(1) < 5.0 {
            continue;
        }
        pts.push([f(2), f(3), f(4)]);
        peak = peak.max((f(5).powi(2) + f(6).powi(2) + f(7).powi(2)).sqrt());
    }
    if pts.len() < 10 {
        bail!("{}: trajectory 0 has too few samples after 5 s", path.display());
    }
    Ok((pts, peak))
}

/// Distance from `p` to the closed polyline `path`.
fn path_distance(p: &[f64; 3], path: &[[f64; 3]]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..path.len() {
        let (a, b) = (path[i], path[(i + 1) % path.len()]);
        let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
        let len2 = ab.iter().map(|v| v * v).sum::<f64>().max(1e-18);
        let s = (ap.iter().zip(&ab).map(|(x, y)| x * y).sum::<f64>() / len2).clamp(0.0, 1.0);
        let d = (0..3).map(|k| (ap[k] - s * ab[k]).powi(2)).sum::<f64>().sqrt();
        best = best.min(d);
    }
    best
}

/// The figures the demo reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub feedback: bool,
    pub mode: String,
    /// RMS distance from the tool to the demonstrated figure-eight, outside the cut and the
    /// 3 s after it, from 5 s on (m).
    pub path_rmse_m: f64,
    pub demo_peak_speed: f64,
    /// Peak tool speed in the 5 s after the cut ends, and its ratio to the demonstration's.
    pub recovery_peak_speed: f64,
    pub recovery_speed_ratio: f64,
    /// Latent phase advance during the cut (rad) against the open-loop ω·duration.
    pub phase_advance_during_cut: f64,
    pub open_loop_phase_advance: f64,
    pub cut_start: f64,
    pub cut_end: f64,
    pub jitter: String,
}

/// Phase at time t from the daemon's tick record (t, phase).
fn phase_at(ticks: &[(f64, f64)], t: f64) -> f64 {
    ticks.iter().find(|(tt, _)| *tt >= t).or(ticks.last()).map(|x| x.1).unwrap_or(f64::NAN)
}

pub fn run(a: &DemoArgs) -> Result<()> {
    if a.mode != "realtime" && a.mode != "lockstep" {
        bail!("--mode must be realtime or lockstep");
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let card = std::fs::read_to_string(a.model.join("model.toml"))
        .with_context(|| format!("no model in {} (train one: see README)", a.model.display()))?;
    // Only the first characteristic frequency is needed (for the open-loop phase advance).
    let omega = card
        .parse::<toml::Table>()
        .ok()
        .and_then(|t| t.get("omega")?.as_array()?.first()?.as_float())
        .unwrap_or(f64::NAN);
    let (path, demo_peak) = reference_path(&a.demo)?;
    let states_csv = a.out.join("states.csv");
    let ticks_csv = a.out.join("ticks.csv");
    // A namespace of its own, so a demo never drives another robot on this machine.
    let ns = format!("isochron-demo-{}", std::process::id());
    // SAFETY: set before any other thread exists in this process.
    unsafe { std::env::set_var(ipc_types::service::NAMESPACE_ENV, &ns) };

    let mut sim = spawn(
        "ur5e-sim",
        &["--mode".into(), a.mode.clone(), "--record".into(), states_csv.display().to_string()],
        &a.out.join("ur5e-sim.log"),
    )?;
    // Wait for the simulator's first state, so its command channel is connected.
    let node = ports::node(&format!("isochron-demo-{}", std::process::id()))?;
    let states = ports::robot_state(&node)?.receiver()?;
    let sim_cmd =
        ports::sim_command(&node)?.publisher_builder().create().map_err(|e| anyhow::anyhow!("iceoryx2: {e:?}"))?;
    let t0 = Instant::now();
    while states.wait_latest(Duration::from_millis(100))?.is_none() {
        if t0.elapsed() > Duration::from_secs(10) {
            bail!("ur5e-sim published no state within 10 s; see {}", a.out.join("ur5e-sim.log").display());
        }
    }
    // In lockstep the pair runs far faster than this process can react, so the cut is handed
    // to the simulator before the controller starts; in real time it goes through the daemon
    // like an operator's `isochronctl anomaly`. Either way it is placed in simulated time.
    if a.mode == "lockstep" && a.anomaly > 0.0 {
        sim_cmd
            .send_copy(SimCommand::new(SimCommandKind::ControlCut, [a.anomaly, a.anomaly_at, 0.0, 0.0]))
            .map_err(|e| anyhow::anyhow!("iceoryx2: {e:?}"))?;
    }
    let mut dargs = vec![
        "--config".into(),
        a.daemon_config.display().to_string(),
        "--model".into(),
        a.model.display().to_string(),
        "--mode".into(),
        a.mode.clone(),
        "--report-dir".into(),
        a.out.display().to_string(),
        "--record".into(),
        ticks_csv.display().to_string(),
    ];
    if a.no_feedback {
        dargs.push("--no-feedback".into());
    }
    if let Some(r) = a.rate {
        dargs.extend(["--rate".into(), r.to_string()]);
    }
    if let Some(p) = &a.policy {
        dargs.extend(["--policy".into(), p.clone()]);
    }
    if let Some(g) = a.gain {
        dargs.extend(["--gain".into(), g.to_string()]);
    }
    let mut daemon = spawn("isochrond", &dargs, &a.out.join("isochrond.log"))?;

    let client = Client::new()?;
    let start = Instant::now();
    loop {
        match client.request(ControlKind::Status, 0.0, Duration::from_millis(500)) {
            Ok(_) => break,
            Err(_) if start.elapsed() < Duration::from_secs(20) => {
                if let Some(s) = daemon.child.try_wait()? {
                    bail!("isochrond exited during start-up ({s}); see {}", a.out.join("isochrond.log").display());
                }
            }
            Err(e) => bail!("{e}"),
        }
    }
    eprintln!(
        "demo: ur5e-sim and isochrond running ({} mode, feedback {}); {} s of figure-eight, control cut of {} s at t = {} s",
        a.mode,
        if a.no_feedback { "off" } else { "on" },
        a.duration,
        a.anomaly,
        a.anomaly_at
    );
    // Follow simulated time through the state channel; inject the cut at anomaly_at.
    let node = ports::node(&format!("isochron-demo-{}", std::process::id()))?;
    let states = ports::robot_state(&node)?.receiver()?;
    let sim_cmd =
        ports::sim_command(&node)?.publisher_builder().create().map_err(|e| anyhow::anyhow!("iceoryx2: {e:?}"))?;
    if a.mode == "realtime" && a.anomaly > 0.0 {
        let cmd = ipc_types::ControlCommand {
            at: a.anomaly_at,
            ..ipc_types::ControlCommand::new(ControlKind::Anomaly, a.anomaly)
        };
        let r = client.send(cmd, Duration::from_secs(2)).map_err(|e| anyhow::anyhow!("{e}"))?;
        if r.accepted != 1 {
            bail!("the daemon refused the anomaly: {}", ipc_types::text_str(&r.message));
        }
    }
    let mut last_t = 0.0;
    let wall = Instant::now();
    while last_t < a.duration {
        if let Some(s) = states.wait_latest(Duration::from_millis(50))? {
            last_t = s.sim_time;
        }
        if wall.elapsed() > Duration::from_secs_f64(a.duration * 3.0 + 30.0) {
            bail!("the run did not reach t = {} s (stuck at {last_t:.2} s)", a.duration);
        }
        if let Some(s) = sim.child.try_wait()? {
            bail!("ur5e-sim exited early ({s})");
        }
    }
    // Stop the daemon with SIGTERM (its jitter table goes to its log), then the simulator.
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(daemon.child.id() as i32, libc::SIGTERM) };
    wait_exit(&mut daemon, Duration::from_secs(10))?;
    let _ = sim_cmd.send_copy(SimCommand::new(SimCommandKind::Shutdown, [0.0; 4]));
    if wait_exit(&mut sim, Duration::from_secs(3)).is_err() {
        // SAFETY: as above.
        unsafe { libc::kill(sim.child.id() as i32, libc::SIGINT) };
        wait_exit(&mut sim, Duration::from_secs(5))?;
    }

    let samples: Vec<Sample> = read_states(&states_csv)?.into_iter().filter(|s| s.t <= a.duration).collect();
    let mut ticks: Vec<(f64, f64)> = Vec::new(); // (sim time, phase)
    let mut r = csv::Reader::from_path(&ticks_csv)?;
    for rec in r.records() {
        let rec = rec?;
        if let (Some(Ok(t)), Some(Ok(p))) = (rec.get(1).map(str::parse::<f64>), rec.get(2).map(str::parse::<f64>)) {
            if t.is_finite() {
                ticks.push((t, p));
            }
        }
    }
    let cut: Vec<f64> = samples.iter().filter(|s| s.flags & state_flags::CONTROL_CUT != 0).map(|s| s.t).collect();
    let (cut_start, cut_end) = (cut.first().copied().unwrap_or(f64::NAN), cut.last().copied().unwrap_or(f64::NAN));
    let excluded = |t: f64| cut_start.is_finite() && t >= cut_start && t <= cut_end + 3.0;
    let errs: Vec<f64> =
        samples.iter().filter(|s| s.t >= 5.0 && !excluded(s.t)).map(|s| path_distance(&s.pos, &path)).collect();
    let path_rmse = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len().max(1) as f64).sqrt();
    let speed = |s: &Sample| (s.vel[0].powi(2) + s.vel[1].powi(2) + s.vel[2].powi(2)).sqrt();
    let recovery_peak = samples.iter().filter(|s| s.t > cut_end && s.t <= cut_end + 5.0).map(speed).fold(0.0, f64::max);
    let jitter = std::fs::read_to_string(a.out.join("jitter.txt")).unwrap_or_default();
    let s = Summary {
        feedback: !a.no_feedback,
        mode: a.mode.clone(),
        path_rmse_m: path_rmse,
        demo_peak_speed: demo_peak,
        recovery_peak_speed: recovery_peak,
        recovery_speed_ratio: recovery_peak / demo_peak,
        phase_advance_during_cut: phase_at(&ticks, cut_end) - phase_at(&ticks, cut_start),
        open_loop_phase_advance: omega * (cut_end - cut_start),
        cut_start,
        cut_end,
        jitter,
    };
    println!(
        "isochron demo ({} mode, feedback {}), {} states recorded",
        s.mode,
        if s.feedback { "on" } else { "off" },
        samples.len()
    );
    println!(
        "  tracking: RMS distance from the demonstrated figure-eight {:.1} mm (t ≥ 5 s, outside the cut and 3 s after it)",
        s.path_rmse_m * 1e3
    );
    if cut_start.is_finite() {
        println!(
            "  anomaly: control cut {:.2}–{:.2} s; latent phase advanced {:.2} rad during it (open loop: {:.2} rad)",
            s.cut_start, s.cut_end, s.phase_advance_during_cut, s.open_loop_phase_advance
        );
        println!(
            "  recovery: peak tool speed {:.3} m/s in the 5 s after the cut = {:.2}× the demonstration's peak {:.3} m/s",
            s.recovery_peak_speed, s.recovery_speed_ratio, s.demo_peak_speed
        );
    }
    println!(
        "  jitter (isochrond, {} loop):\n{}",
        s.mode,
        s.jitter.lines().map(|l| format!("    {l}")).collect::<Vec<_>>().join("\n")
    );
    println!("  records: {} and {}", states_csv.display(), ticks_csv.display());
    if let Some(p) = &a.summary_json {
        std::fs::write(p, serde_json::to_string_pretty(&s)?)?;
    }
    Ok(())
}
