//! `ur5e-sim`: the UR5e simulator process.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use glam::DVec3;
use ipc_types::cli;
use ipc_types::ports::IpcError;
use rand::{Rng, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};
use ur5e::JointVec;
use ur5e_sim::config::{Mode, SimConfig};
use ur5e_sim::demo::{self, Lemniscate, Start};

#[derive(Parser)]
#[command(
    name = "ur5e-sim",
    version,
    about = "UR5e simulator: rigid-body dynamics, joint PD servo, disturbances, shared-memory IPC",
    after_help = "Exit status: 0 done (duration reached, Shutdown command, SIGTERM/SIGINT); 1 an error (the \
                  message says which); 2 bad arguments; 3 another robot (simulator or bridge) already publishes \
                  states in this namespace."
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Run the simulator process (the default): publish states, follow PD targets.
    Run(RunArgs),
    /// Read JSON lines {"q":[6],"qdot":[6],"tau":[6]} on stdin; write {"qacc","mass_matrix",
    /// "site_pos"} per line (gravity on; servo, contacts and limits off; armature in M).
    Dynamics,
    /// Record demonstrations.
    #[command(subcommand)]
    Demo(DemoCommand),
}

#[derive(Args, Clone)]
struct RunArgs {
    /// Simulator config (default: built-in defaults, as in config/ur5e-sim.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override the config's mode.
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Stop after this much simulated time: a duration (60s, 10min, 1.5), at most 1e6 s.
    #[arg(long, value_parser = cli::seconds, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Seed of the force-noise generator.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Write every published state to this CSV file, in the columns of `isochronctl export`'s
    /// states.csv, with each column's unit and meaning in <name>.columns.csv beside it.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Write the run's summary (counts, IPC latency percentiles) as JSON here on exit.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Also answer on UR's RTDE protocol (the config's `[rtde]` host, default 127.0.0.1:30004).
    #[arg(long)]
    rtde: bool,
    /// Override the RTDE port.
    #[arg(long, allow_negative_numbers = true)]
    rtde_port: Option<u16>,
}

#[derive(Subcommand)]
enum DemoCommand {
    /// IK of a figure-eight through the home tool position → joint PD tracking → tool position
    /// and velocity recorded as CSV (trajectory, t, x, y, z, vx, vy, vz).
    Lemniscate(LemniscateArgs),
}

#[derive(Args)]
struct LemniscateArgs {
    /// The figure-eight's frequency, Hz, within (0, 5].
    #[arg(long, default_value = "0.2", value_parser = positive_up_to(5.0), allow_negative_numbers = true)]
    freq: f64,
    /// Recorded length per trajectory: a duration (20, 20s, 1min), above 0.
    #[arg(long, default_value = "20", value_parser = cli::positive_seconds, allow_negative_numbers = true)]
    duration: f64,
    /// Sampling interval of the recording: a duration (0.05, 50ms), within (0, 1] s.
    #[arg(long, default_value = "0.05", value_parser = sample_interval, allow_negative_numbers = true)]
    dt: f64,
    /// Width of the figure-eight, m, within (0, 1].
    #[arg(long, default_value = "0.2", value_parser = positive_up_to(1.0), allow_negative_numbers = true)]
    width: f64,
    /// Height of the figure-eight, m, within (0, 1].
    #[arg(long, default_value = "0.1", value_parser = positive_up_to(1.0), allow_negative_numbers = true)]
    height: f64,
    /// Centre offset from the home tool position, m (x,y,z), each within [-1, 1].
    #[arg(long, value_delimiter = ',', default_value = "0,0,0", value_parser = cli::number_in(-1.0, 1.0),
          allow_negative_numbers = true)]
    offset: Vec<f64>,
    /// Plane: xy (horizontal), xz or yz.
    #[arg(long, default_value = "xy")]
    plane: String,
    /// Number of trajectories; all but the first start from perturbed joint states.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    trajectories: usize,
    /// Standard deviation of the initial joint perturbation, rad, within [0, 1]; several
    /// values (comma-separated) are used in turn by trajectories 1, 2, … (starts at several
    /// distances).
    #[arg(long, value_delimiter = ',', default_value = "0.1", value_parser = cli::number_in(0.0, 1.0),
          allow_negative_numbers = true)]
    perturb: Vec<f64>,
    /// Push every other trajectory (2, 4, …) once: a 0.2 s tool force of this size (N, within
    /// [0, 2000]), in a random direction in the plane, at a random time in the middle of the
    /// run (0: none).
    #[arg(long, default_value = "0", value_parser = cli::number_in(0.0, 2000.0), allow_negative_numbers = true)]
    push: f64,
    /// Spread the starting points evenly over the cycle, interleaved so that any split into
    /// first and last trajectories covers the whole cycle, none at the self-crossing.
    #[arg(long)]
    spread: bool,
    /// Start every run gently: the reference begins at the tool's start position, at rest, and
    /// eases onto the figure-eight over this many seconds (0: it runs at full speed from the
    /// first tick, and the servo lunges after it). A duration (2, 2s, 500ms).
    #[arg(long, default_value = "0", value_parser = cli::seconds, allow_negative_numbers = true)]
    ease: f64,
    /// Seeds the perturbed starts and the pushes.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Simulator config for the servo (gains, feed-forward, interpolation).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    out: PathBuf,
}

/// A finite number within (0, hi].
fn positive_up_to(hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |s| match cli::number(s)? {
        v if v > 0.0 && v <= hi => Ok(v),
        _ => Err(format!("'{s}' is outside (0, {hi}]")),
    }
}

/// `--dt`: a duration within (0, 1] s.
fn sample_interval(s: &str) -> Result<f64, String> {
    match cli::positive_seconds(s)? {
        v if v <= 1.0 => Ok(v),
        _ => Err(format!("'{s}' is over 1 s")),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        // journald and log files get plain text; colours only on a terminal.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Run(a)) => run(a),
        Some(Command::Dynamics) => dynamics(),
        Some(Command::Demo(DemoCommand::Lemniscate(a))) => lemniscate(a),
        None => run(cli.run),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ur5e-sim: error: {e:#}");
            let claimed = e.chain().any(|c| matches!(c.downcast_ref::<IpcError>(), Some(IpcError::Claimed { .. })));
            ExitCode::from(if claimed { 3 } else { 1 })
        }
    }
}

fn load(config: &Option<PathBuf>) -> Result<SimConfig> {
    match config {
        Some(p) => SimConfig::load(p),
        None => Ok(SimConfig::default()),
    }
}

fn run(a: RunArgs) -> Result<()> {
    let mut cfg = load(&a.config)?;
    if let Some(m) = a.mode {
        cfg.ipc.mode = m;
    }
    if let Some(d) = a.duration {
        cfg.ipc.duration_s = d;
    }
    cfg.rtde.enabled |= a.rtde;
    if let Some(p) = a.rtde_port {
        cfg.rtde.port = p;
    }
    cfg.validate()?;
    let stop = Arc::new(AtomicBool::new(false));
    // Both: systemd stops a service with SIGTERM, a terminal with SIGINT.
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let recorder = a.record.as_deref().map(ur5e_sim::run::Recorder::create).transpose()?;
    let summary = ur5e_sim::run::run(&cfg, a.seed, stop, recorder)?;
    println!(
        "ur5e-sim: {:.2} s simulated ({:.2} s skipped while stopped), {} steps, {} states, {} targets ({} rejected, {} too \
         old to follow), {} holds, {} malformed commands ignored",
        summary.sim_time,
        summary.skipped_s,
        summary.steps,
        summary.states,
        summary.targets,
        summary.rejected_targets,
        summary.stale_targets,
        summary.holds,
        summary.rejected_commands
    );
    let l = &summary.ipc_latency_us;
    println!(
        "ur5e-sim: IPC latency (state published → its target received, minus the controller's handling), µs: \
         p50 {} p90 {} p99 {} p99.9 {} max {} ({} targets)",
        l.p50, l.p90, l.p99, l.p999, l.max, l.count
    );
    if let Some(path) = &a.report {
        std::fs::write(path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

#[derive(Deserialize)]
struct DynIn {
    q: [f64; 6],
    qdot: [f64; 6],
    tau: [f64; 6],
}

#[derive(Serialize)]
struct DynOut {
    qacc: [f64; 6],
    mass_matrix: [[f64; 6]; 6],
    site_pos: [f64; 3],
}

fn dynamics() -> Result<()> {
    let stdin = std::io::stdin();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for (n, line) in stdin.lock().lines().enumerate() {
        let line = line.context("cannot read stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        let input: DynIn = serde_json::from_str(&line)
            .with_context(|| format!("line {}: expected {{\"q\":[6],\"qdot\":[6],\"tau\":[6]}}", n + 1))?;
        if input.q.iter().chain(&input.qdot).chain(&input.tau).any(|v| !v.is_finite()) {
            bail!("line {}: non-finite number", n + 1);
        }
        let (q, qd, tau) = (JointVec::from(input.q), JointVec::from(input.qdot), JointVec::from(input.tau));
        let m = ur5e::mass_matrix(&q);
        let p = ur5e::tool_pose(&q).translation.vector;
        let o = DynOut {
            qacc: ur5e::forward_dynamics(&q, &qd, &tau).into(),
            mass_matrix: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
            site_pos: [p.x, p.y, p.z],
        };
        serde_json::to_writer(&mut out, &o)?;
        writeln!(out)?;
    }
    out.flush()?;
    Ok(())
}

fn lemniscate(a: LemniscateArgs) -> Result<()> {
    let cfg = load(&a.config)?;
    let (u, v) = match a.plane.as_str() {
        "xy" => (DVec3::X, DVec3::Y),
        "xz" => (DVec3::X, DVec3::Z),
        "yz" => (DVec3::Y, DVec3::Z),
        other => bail!("--plane must be xy, xz or yz, not '{other}'"),
    };
    if a.offset.len() != 3 {
        bail!("--offset takes three comma-separated numbers (m)");
    }
    if !(a.freq > 0.0 && a.duration > 0.0 && a.dt > 0.0 && a.trajectories > 0) {
        bail!("--freq, --duration, --dt and --trajectories must be positive");
    }
    let mut lem = Lemniscate { freq_hz: a.freq, width: a.width, height: a.height, u, v, ..Lemniscate::paper() };
    lem.centre += DVec3::new(a.offset[0], a.offset[1], a.offset[2]);
    if a.perturb.is_empty() || a.perturb.iter().any(|p| !(p.is_finite() && *p >= 0.0)) {
        bail!("--perturb takes non-negative joint perturbations (rad), e.g. 0.1 or 0.03,0.06,0.1");
    }
    if !(a.ease.is_finite() && (0.0..=10.0).contains(&a.ease)) {
        bail!("--ease is a time in [0, 10] s, got {}", a.ease);
    }
    if !(a.push.is_finite() && (0.0..=1000.0).contains(&a.push)) {
        bail!("--push is a force in [0, 1000] N, got {}", a.push);
    }
    let mut rng = StdRng::seed_from_u64(a.seed ^ 0x7075_7368);
    let mut recs = Vec::new();
    for i in 0..a.trajectories {
        let sigma = if i == 0 { 0.0 } else { a.perturb[(i - 1) % a.perturb.len()] };
        let push = (a.push > 0.0 && i > 0 && i % 2 == 0 && a.duration > 8.0).then(|| {
            let t = rng.random_range(4.0..a.duration - 4.0);
            let angle = rng.random_range(0.0..std::f64::consts::TAU);
            let d = lem.u * angle.cos() + lem.v * angle.sin();
            (t, [a.push * d.x, a.push * d.y, a.push * d.z])
        });
        // Stride 3 interleaves the phases of the first (training) and last (held-out) runs;
        // the 1/16 offset keeps every start off the self-crossing (phases 0 and 1/2).
        let n = a.trajectories;
        let phase = if a.spread { 1.0 / 16.0 + ((3 * i) % n) as f64 / n as f64 } else { 0.0 };
        let start = Start { joint_sigma: sigma, phase, seed: a.seed + i as u64, push, ease_s: a.ease };
        let rec = demo::track(&cfg, &lem, a.duration, a.dt, start)?;
        let (rms, max) = rec.tracking_error(5.0, 15.0f64.min(a.duration));
        eprintln!("trajectory {i}: tool error over 5–15 s RMS {:.1} mm, max {:.1} mm", rms * 1e3, max * 1e3);
        recs.push(rec);
    }
    demo::write_csv(&a.out, &recs)?;
    println!("wrote {} trajectories × {} samples to {}", recs.len(), recs[0].t.len(), a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// Every numeric option: `-1` reaches its parser, NaN and the infinities are refused, each
    /// has help (`ipc_types::cli::problems`).
    #[test]
    fn every_numeric_option_parses_safely() {
        let problems = ipc_types::cli::problems(&super::Cli::command());
        assert!(problems.is_empty(), "{problems:#?}");
    }
}
