//! `isochronctl soak`: the real processes (ur5e-sim and isochrond, in real time, in a
//! namespace of their own, optionally beside a CPU hog) under a cycle of faults for as long as
//! asked, watched from outside: the simulator killed and started again, a hold and a start, a
//! control cut, the daemon and the simulator stopped (SIGSTOP) for a second, commands out of
//! range, a SIGHUP reload, force noise, slow motion, a reshape, the feedback off and on, and a
//! calibration, in a seeded random order (the first round of twelve in a fixed one) and each at a random moment of its round, recorded
//! to MCAP. After each fault the
//! controller must be back to no fault and running before the next, with no joint faster than
//! its bound and the tool no faster than a quarter over its fastest in the start-up run; over the whole run no tick may be lost, the daemon must never exit, its memory
//! and open files must not grow, and it must stop cleanly. A calm tail (`--calm`) ends the run
//! without faults, and the robot's period over it must be the model's within 0.1 %. With
//! `--cells N`, N such robots run on the host at once, each in its own namespace under its own
//! faults, as a workcell runs several arms from one PC.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use ipc_types::ports::Node;
use ipc_types::{ControlKind, Lifecycle, Telemetry};

use crate::client::Client;
use crate::procs::{Env, Proc, spawn, wait_exit};

#[derive(Args)]
pub struct SoakArgs {
    /// How long to run: a duration (1h, 10min, 90s), at most 1e6 s.
    #[arg(long, value_parser = ipc_types::cli::seconds, allow_negative_numbers = true)]
    pub duration: f64,
    /// From one fault to the next (each must be recovered from within it): a duration (10,
    /// 10s, 1min), at least 8 s (a calibration takes about 6).
    #[arg(long, default_value = "10", value_parser = every, allow_negative_numbers = true)]
    pub every: f64,
    /// Where the processes' logs and `soak.json` go.
    #[arg(long, default_value = "out/soak")]
    pub out: PathBuf,
    /// Two busy threads (one per core of a 2-core machine) beside the processes all along.
    #[arg(long)]
    pub hog: bool,
    /// The last part of the run without faults, over which the robot's period is scored
    /// against the model's (e.g. 10min; 0: none). At least two periods of the motion.
    #[arg(long, value_parser = ipc_types::cli::seconds, default_value = "0", allow_negative_numbers = true)]
    pub calm: f64,
    /// Seeds the order of the faults after the first cycle and the moment of each in its round.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub seed: u64,
    /// Do not record the run to `soak.mcap` (0.6 MB per second of run).
    #[arg(long)]
    pub no_record: bool,
    /// Robots on this host at once, each a simulator and a controller in a namespace of its
    /// own under its own cycle of faults (cell k: seed + k, logs in OUT/cell-k); the soak
    /// passes when every cell does.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=8))]
    pub cells: u32,
}

/// The shortest `--every`, s: a calibration takes about 6 s, and its fault must be recovered
/// from within the round.
const MIN_EVERY_S: f64 = 8.0;

/// `--every`: a duration of at least [`MIN_EVERY_S`].
fn every(s: &str) -> Result<f64, String> {
    match ipc_types::cli::seconds(s)? {
        v if v >= MIN_EVERY_S => Ok(v),
        _ => Err(format!(
            "'{s}' leaves no room to recover: a calibration takes about 6 s; give at least {MIN_EVERY_S} s"
        )),
    }
}

/// The fault's moment in its round is drawn from [0, LATEST_START_S) s after the round begins.
const LATEST_START_S: f64 = 2.0;

/// The faults, in the order they come round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
enum Fault {
    /// `isochronctl anomaly --duration 3s`.
    ControlCut,
    /// Force noise σ = 100 N for 3 s.
    ForceNoise,
    /// `hold`, 2 s, `start`.
    HoldAndStart,
    /// Half speed for 3 s.
    SlowMotion,
    /// The motion reshaped to ×0.7 for 3 s.
    Reshape,
    /// The feedback off for 3 s, then on again.
    FeedbackOffAndOn,
    /// SIGHUP: gains and limits reloaded.
    Reload,
    /// `calibrate` (feedback held off for a period).
    Calibrate,
    /// The simulator killed (SIGKILL) and started again 1 s later: stale states, then states
    /// from a new robot whose sequence starts again.
    SimulatorRestart,
    /// The simulator stopped (SIGSTOP) for 1 s and continued: stale states, then the same
    /// robot again.
    SimulatorPause,
    /// The daemon stopped (SIGSTOP) for 1 s and continued: the simulator holds for lack of
    /// targets; the loop skips the deadlines it missed.
    DaemonPause,
    /// Commands out of range (speed 5, gain −1, scale NaN): each must be refused and change
    /// nothing.
    InvalidCommands,
}

/// The hardest first, so that a short soak (the test suite's) meets them.
const CYCLE: [Fault; 12] = [
    Fault::SimulatorRestart,
    Fault::HoldAndStart,
    Fault::ControlCut,
    Fault::DaemonPause,
    Fault::InvalidCommands,
    Fault::SimulatorPause,
    Fault::Reload,
    Fault::ForceNoise,
    Fault::SlowMotion,
    Fault::Reshape,
    Fault::FeedbackOffAndOn,
    Fault::Calibrate,
];

/// One fault and what followed it.
#[derive(Debug, Clone, serde::Serialize)]
struct Round {
    fault: Fault,
    at_s: f64,
    /// Seconds from the fault's end until the controller was running with no fault (None:
    /// not within the round).
    recovered_after_s: Option<f64>,
    /// The fastest tool (m/s) and joint (rad/s) from the fault's end to the round's.
    peak_tool_speed: f64,
    peak_joint_speed: f64,
}

/// What the soak saw.
#[derive(Debug, Clone, Default, serde::Serialize)]
struct Report {
    duration_s: f64,
    rounds: Vec<Round>,
    /// Tick records seen, and the ticks missing between them (sequence gaps).
    ticks_seen: u64,
    ticks_lost: u64,
    /// Deadlines the daemon missed, by its own count.
    overruns: u64,
    /// The daemon's resident memory (kB) and open file descriptors after the start-up
    /// calibration and at the end.
    rss_start_kb: u64,
    rss_end_kb: u64,
    fds_start: usize,
    fds_end: usize,
    /// The daemon's joint-speed bound (`[limits] max_joint_speed`), rad/s.
    max_joint_speed: f64,
    /// The fastest tool (m/s) from the daemon's start until it first ran with no fault (the
    /// move onto the cycle and the start-up calibration's period): the motion undisturbed.
    running_tool_speed: f64,
    /// The daemon's exit on SIGTERM at the end.
    clean_exit: bool,
    /// The calm tail: its length (s), the robot's period over it and the model's (s), and the
    /// error (%), on the simulated clock and on the wall clock (the states' CLOCK_MONOTONIC
    /// stamps: what an observer of the robot sees). None without a calm tail or without two
    /// periods in it.
    calm_s: f64,
    calm_period_s: Option<f64>,
    calm_period_wall_s: Option<f64>,
    model_period_s: f64,
    calm_period_error_pct: Option<f64>,
    calm_period_wall_error_pct: Option<f64>,
    /// The recording (None with `--no-record`), its size, and what the recorder lost.
    recording: Option<PathBuf>,
    recording_bytes: u64,
    recording_lost: Option<u64>,
    /// What failed (empty: the soak passed).
    failures: Vec<String>,
}

/// Resident memory of `pid`, kB (0 where /proc cannot tell).
fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmRSS:")).map(str::to_string))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

/// Open file descriptors of `pid` (0 where /proc cannot tell).
fn fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map(|d| d.count()).unwrap_or(0)
}

/// The processes under test and the soak's view of them.
struct Cell {
    /// Where the processes' logs go.
    out: PathBuf,
    /// The namespace its processes run in.
    env: Env,
    sim: Proc,
    daemon: Proc,
    /// `isochronctl record`, unless `--no-record`.
    recorder: Option<Proc>,
    client: Client,
    ticks: ipc_types::ports::Subscriber<ipc_types::TickRecord>,
    last_tick: Option<u64>,
    states: ipc_types::ports::Receiver<ipc_types::RobotState>,
    /// The fastest tool and joint since the last reset.
    peak: (f64, f64),
    /// While set, the states' simulated time, wall-clock stamp (s) and tool x (the calm tail).
    calm: Option<[Vec<f64>; 3]>,
    report: Report,
    started: Instant,
    _node: Node,
}

impl Cell {
    fn start_sim(out: &std::path::Path, n: usize, env: &Env) -> Result<Proc> {
        spawn("ur5e-sim", &["--mode".into(), "realtime".into()], &out.join(format!("ur5e-sim-{n}.log")), env)
    }

    /// Reads every tick record waiting and counts the gaps.
    fn drain_ticks(&mut self) -> Result<()> {
        while let Some(t) = self.ticks.receive()? {
            if let Some(last) = self.last_tick {
                self.report.ticks_lost += t.seq.saturating_sub(last + 1);
            }
            self.last_tick = Some(t.seq);
            self.report.ticks_seen += 1;
        }
        while let Some(st) = self.states.receive()? {
            let tool = st.tool_vel.iter().map(|v| v * v).sum::<f64>().sqrt();
            let joint = st.qd.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            self.peak = (self.peak.0.max(tool), self.peak.1.max(joint));
            if let Some([t, wall, x]) = self.calm.as_mut() {
                t.push(st.sim_time);
                wall.push(st.stamp_ns as f64 * 1e-9);
                x.push(st.tool_pos[0]);
            }
        }
        Ok(())
    }

    fn status(&self) -> Result<Telemetry> {
        Ok(self.client.request(ControlKind::Status, 0.0, Duration::from_secs(2))?.telemetry)
    }

    fn command(&self, kind: ControlKind, value: f64) -> Result<()> {
        let r = self.client.request(kind, value, Duration::from_secs(2))?;
        if r.accepted != 1 {
            bail!("{kind:?} {value} refused: {}", ipc_types::text_str(&r.message));
        }
        Ok(())
    }

    /// Waits `secs`, reading ticks and checking that the daemon lives.
    fn wait(&mut self, secs: f64) -> Result<()> {
        let until = Instant::now() + Duration::from_secs_f64(secs.max(0.0));
        while Instant::now() < until {
            self.drain_ticks()?;
            if let Some(s) = self.daemon.child.try_wait()? {
                bail!("isochrond exited during the soak ({s})");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    }

    /// Sends `during`, waits `secs`, then sends `after`.
    fn for_a_while(&mut self, during: (ControlKind, f64), secs: f64, after: (ControlKind, f64)) -> Result<()> {
        self.command(during.0, during.1)?;
        self.wait(secs)?;
        self.command(after.0, after.1)
    }

    /// Carries out `fault`; returns when its own disturbance is over.
    fn inject(&mut self, fault: Fault, sims: &mut usize) -> Result<()> {
        match fault {
            Fault::ControlCut => {
                self.command(ControlKind::Anomaly, 3.0)?;
                self.wait(3.0)
            }
            Fault::ForceNoise => {
                self.for_a_while((ControlKind::ForceNoise, 100.0), 3.0, (ControlKind::ForceNoise, 0.0))
            }
            Fault::HoldAndStart => self.for_a_while((ControlKind::Hold, 0.0), 2.0, (ControlKind::Start, 0.0)),
            Fault::SlowMotion => self.for_a_while((ControlKind::SlowMotion, 0.5), 3.0, (ControlKind::SlowMotion, 1.0)),
            Fault::Reshape => self.for_a_while((ControlKind::Reshape, 0.7), 3.0, (ControlKind::Reshape, 1.0)),
            Fault::FeedbackOffAndOn => {
                self.for_a_while((ControlKind::Feedback, 0.0), 3.0, (ControlKind::Feedback, 1.0))
            }
            Fault::Reload => {
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(self.daemon.child.id() as i32, libc::SIGHUP) };
                Ok(())
            }
            Fault::Calibrate => self.command(ControlKind::Calibrate, 0.0),
            Fault::SimulatorPause | Fault::DaemonPause => {
                let pid = if fault == Fault::SimulatorPause { self.sim.child.id() } else { self.daemon.child.id() };
                // SAFETY: kill(2) on our own child.
                unsafe { libc::kill(pid as i32, libc::SIGSTOP) };
                std::thread::sleep(Duration::from_secs(1));
                // SAFETY: as above.
                unsafe { libc::kill(pid as i32, libc::SIGCONT) };
                Ok(())
            }
            Fault::InvalidCommands => {
                let before = self.status()?;
                for (kind, value) in
                    [(ControlKind::SlowMotion, 5.0), (ControlKind::FeedbackOn, -1.0), (ControlKind::Reshape, f64::NAN)]
                {
                    let r = self.client.request(kind, value, Duration::from_secs(2))?;
                    if r.accepted == 1 {
                        bail!("{kind:?} {value} was accepted");
                    }
                }
                let after = self.status()?;
                let same = |t: &Telemetry| (t.speed, t.scale, t.feedback_on, t.feedback_gain);
                if same(&before) != same(&after) {
                    bail!("refused commands changed the settings: {:?} → {:?}", same(&before), same(&after));
                }
                Ok(())
            }
            Fault::SimulatorRestart => {
                // The fault is the kill; a simulator that already died is the same fault.
                let _ = self.sim.child.kill();
                let _ = self.sim.child.wait();
                self.wait(1.0)?;
                *sims += 1;
                self.sim = Self::start_sim(&self.out, *sims, &self.env)?;
                Ok(())
            }
        }
    }

    /// Runs without faults until `duration` s from the start, recording the robot's tool, and
    /// scores its period against the model's.
    fn calm_tail(&mut self, duration: f64) -> Result<()> {
        self.drain_ticks()?;
        self.calm = Some(Default::default());
        self.wait(duration - self.started.elapsed().as_secs_f64())?;
        let [t, wall, x] = self.calm.take().unwrap_or_default();
        let r = &mut self.report;
        let error = |p: Option<f64>| p.map(|p| 100.0 * (p / r.model_period_s - 1.0));
        r.calm_period_s = isochron_model::run_metrics::realised_period(&t, &x);
        r.calm_period_wall_s = isochron_model::run_metrics::realised_period(&wall, &x);
        (r.calm_period_error_pct, r.calm_period_wall_error_pct) = (error(r.calm_period_s), error(r.calm_period_wall_s));
        for (clock, e) in [("simulated", r.calm_period_error_pct), ("wall", r.calm_period_wall_error_pct)] {
            match e {
                Some(e) if e.abs() <= 0.1 => {}
                Some(e) => r.failures.push(format!(
                    "the period over the calm tail is {e:+.3} % off the model's on the {clock} clock (at most 0.1 %)"
                )),
                None => r.failures.push(format!("no two periods of motion in the calm tail on the {clock} clock")),
            }
        }
        Ok(())
    }

    /// Waits until the controller runs with no fault, at most until `deadline`; the time it
    /// took, if it did.
    fn recovery(&mut self, deadline: Instant) -> Result<Option<f64>> {
        let from = Instant::now();
        loop {
            self.wait(0.1)?;
            let t = self.status()?;
            let running = t.lifecycle() == Ok(Lifecycle::Running);
            // OVERRUN is the last second's deadline misses, counted apart.
            if running && t.faults & !ipc_types::fault::OVERRUN == 0 && t.calibration != 1 {
                return Ok(Some(from.elapsed().as_secs_f64()));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }
}

/// The faults in the order they come: the first cycle as [`CYCLE`] (the hardest first, for a
/// short soak), then each further one shuffled by `seed`.
fn order(rounds: usize, seed: u64) -> Vec<Fault> {
    use rand::{SeedableRng, seq::SliceRandom};
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut faults = Vec::with_capacity(rounds + CYCLE.len());
    while faults.len() < rounds {
        let mut cycle = CYCLE;
        if !faults.is_empty() {
            cycle.shuffle(&mut rng);
        }
        faults.extend(cycle);
    }
    faults.truncate(rounds);
    faults
}

pub fn run(a: &SoakArgs) -> Result<bool> {
    // A calibration holds the feedback off for about 6 s (1 s to settle, one 5 s period).
    let config = isochron_runtime::config::DaemonConfig::load(std::path::Path::new("config/isochrond.toml"))
        .context("the soak runs isochrond on config/isochrond.toml: run it from the repository root")?;
    let card = isochron_model::card::ModelCard::load(&config.model.join("model.toml"))?;
    // The decoded motion runs one cycle (2π/s′ of latent phase) per cycle.period()/ω s.
    let model_period_s = card.cycle().period() / card.omega[0];
    check_calm(a, model_period_s)?;
    let _hog = a.hog.then(|| ipc_types::realtime::CpuHog::start(2));
    if a.cells == 1 {
        return run_cell(a, &a.out, a.seed, 0, &config, model_period_s);
    }
    // One thread per cell: each opens its own shared-memory ports (they belong to their thread).
    let results: Vec<Result<bool>> = std::thread::scope(|scope| {
        let cells: Vec<_> = (0..a.cells)
            .map(|k| {
                let (out, config) = (a.out.join(format!("cell-{k}")), &config);
                scope.spawn(move || run_cell(a, &out, a.seed + u64::from(k), k, config, model_period_s))
            })
            .collect();
        cells
            .into_iter()
            .map(|c| c.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a cell's thread panicked"))))
            .collect()
    });
    let mut passed = true;
    for (k, r) in results.into_iter().enumerate() {
        match r {
            Ok(p) => {
                println!("cell {k}: {}", if p { "passed" } else { "FAILED" });
                passed &= p;
            }
            Err(e) => {
                println!("cell {k}: error: {e:#}");
                passed = false;
            }
        }
    }
    Ok(passed)
}

/// One cell's soak: its simulator, controller and recorder in namespace `isochron-soak-PID-k`,
/// their logs in `out`, its faults drawn from `seed`.
fn run_cell(
    a: &SoakArgs,
    out: &std::path::Path,
    seed: u64,
    k: u32,
    config: &isochron_runtime::config::DaemonConfig,
    model_period_s: f64,
) -> Result<bool> {
    use rand::{Rng, SeedableRng};
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let env = Env { namespace: format!("isochron-soak-{}-{k}", std::process::id()), ros_domain: None };
    let node = Node::in_namespace(&env.namespace, &format!("isochron-soak-{}", std::process::id()))?;
    let ticks = node.ticks()?.subscriber()?;
    let states = node.robot_state()?.recording_receiver()?;
    // The recorder first, so that the recording holds the daemon's whole run (replayable).
    let recording = (!a.no_record).then(|| out.join("soak.mcap"));
    let recorder = match &recording {
        Some(path) => {
            let args = ["record".to_string(), "--out".into(), path.display().to_string()];
            let r = spawn("isochronctl", &args, &out.join("record.log"), &env)?;
            std::thread::sleep(Duration::from_millis(500));
            Some(r)
        }
        None => None,
    };
    let sim = Cell::start_sim(out, 0, &env)?;
    let daemon = spawn("isochrond", &["--start".into()], &out.join("isochrond.log"), &env)?;
    let client = Client::in_namespace(&env.namespace)?;
    let mut cell = Cell {
        out: out.to_path_buf(),
        env,
        sim,
        daemon,
        recorder,
        client,
        ticks,
        last_tick: None,
        states,
        peak: (0.0, 0.0),
        calm: None,
        report: Report {
            duration_s: a.duration,
            max_joint_speed: config.limits.max_joint_speed,
            calm_s: a.calm,
            model_period_s,
            recording,
            ..Default::default()
        },
        started: Instant::now(),
        _node: node,
    };
    eprintln!(
        "soak: ur5e-sim and isochrond in namespace {}; a fault every {} s for {} s, then {} s calm",
        cell.env.namespace,
        a.every,
        a.duration - a.calm,
        a.calm
    );
    // Up, past the start-up calibration (1 s, until on the cycle, one period).
    let up = Instant::now() + Duration::from_secs(30);
    if cell.recovery(up)?.is_none() {
        bail!("isochrond did not run without a fault within 30 s; see {}", out.join("isochrond.log").display());
    }
    cell.drain_ticks()?;
    cell.report.running_tool_speed = cell.peak.0;
    cell.report.rss_start_kb = rss_kb(cell.daemon.child.id());
    cell.report.fds_start = fds(cell.daemon.child.id());
    let faulty_s = a.duration - a.calm;
    let rounds = ((faulty_s - cell.started.elapsed().as_secs_f64()) / a.every).floor().max(0.0) as usize;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut sims = 0;
    for fault in order(rounds, seed) {
        let round_end = Instant::now() + Duration::from_secs_f64(a.every);
        cell.wait(rng.random_range(0.0..LATEST_START_S))?;
        let at_s = cell.started.elapsed().as_secs_f64();
        if let Err(e) = cell.inject(fault, &mut sims) {
            cell.report.failures.push(format!("{fault:?} at {at_s:.0} s: {e:#}"));
        }
        cell.drain_ticks()?;
        cell.peak = (0.0, 0.0);
        let recovered_after_s = cell.recovery(round_end)?;
        if recovered_after_s.is_none() {
            cell.report
                .failures
                .push(format!("{fault:?} at {at_s:.0} s: not running without a fault by the round's end"));
        }
        cell.wait(round_end.saturating_duration_since(Instant::now()).as_secs_f64())?;
        let (peak_tool_speed, peak_joint_speed) = cell.peak;
        let max_joint_speed = config.limits.max_joint_speed;
        // The servo may overshoot its target's speed a little; 10 % over the bound is not that.
        if peak_joint_speed > 1.1 * max_joint_speed {
            cell.report.failures.push(format!(
                "{fault:?} at {at_s:.0} s: a joint moved at {peak_joint_speed:.2} rad/s (bound {max_joint_speed})"
            ));
        }
        // A restarted or released robot must rejoin the motion, not race to where it was.
        let running = cell.report.running_tool_speed;
        if peak_tool_speed > 1.25 * running {
            cell.report.failures.push(format!(
                "{fault:?} at {at_s:.0} s: the tool moved at {peak_tool_speed:.3} m/s, {:.2}× its {running:.3} m/s \
                 before any fault (at most 1.25×)",
                peak_tool_speed / running
            ));
        }
        cell.report.rounds.push(Round { fault, at_s, recovered_after_s, peak_tool_speed, peak_joint_speed });
    }
    if a.calm > 0.0 {
        cell.calm_tail(a.duration)?;
    }
    finish(cell, a)
}

/// The calm tail holds two periods of the motion at least, and leaves time for faults.
fn check_calm(a: &SoakArgs, model_period_s: f64) -> Result<()> {
    if a.calm > 0.0 && a.calm < 2.0 * model_period_s {
        return Err(crate::UsageError(format!(
            "--calm {} s holds less than two periods of the motion ({model_period_s:.2} s each)",
            a.calm
        ))
        .into());
    }
    if a.calm >= a.duration {
        return Err(crate::UsageError(format!(
            "--calm {} s leaves no time for faults in --duration {} s",
            a.calm, a.duration
        ))
        .into());
    }
    Ok(())
}

/// Stops the daemon and the simulator and writes the report; whether the soak passed.
fn finish(mut cell: Cell, a: &SoakArgs) -> Result<bool> {
    cell.drain_ticks()?;
    let t = cell.status()?;
    cell.report.overruns = t.overruns;
    cell.report.rss_end_kb = rss_kb(cell.daemon.child.id());
    cell.report.fds_end = fds(cell.daemon.child.id());
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(cell.daemon.child.id() as i32, libc::SIGTERM) };
    cell.report.clean_exit = wait_exit(&mut cell.daemon, Duration::from_secs(10)).is_ok();
    if let Some(mut rec) = cell.recorder.take() {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(rec.child.id() as i32, libc::SIGTERM) };
        let exited = wait_exit(&mut rec, Duration::from_secs(60));
        let log = std::fs::read_to_string(cell.out.join("record.log")).unwrap_or_default();
        // The recorder's summary: "lost N messages (…)" when it fell behind, nothing otherwise.
        let lost = log.lines().find_map(|l| l.strip_prefix("lost ")?.split_whitespace().next()?.parse().ok());
        cell.report.recording_lost = exited.is_ok().then_some(lost.unwrap_or(0));
        if let Err(e) = exited {
            cell.report.failures.push(format!("the recorder did not stop cleanly: {e:#}"));
        }
        if let Some(path) = &cell.report.recording {
            cell.report.recording_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        }
    }
    let path = cell.out.join("soak.json");
    let r = &mut cell.report;
    if !r.clean_exit {
        r.failures.push("isochrond did not exit 0 on SIGTERM".into());
    }
    if let Some(lost) = r.recording_lost.filter(|&l| l > 0) {
        r.failures.push(format!("the recording lost {lost} messages"));
    }
    if r.ticks_lost > 0 {
        r.failures.push(format!("{} ticks lost of {}", r.ticks_lost, r.ticks_seen + r.ticks_lost));
    }
    // tract's op outputs are freed each tick; anything that accumulates would show here.
    if r.fds_end > r.fds_start {
        r.failures.push(format!("isochrond's open files grew from {} to {}", r.fds_start, r.fds_end));
    }
    if r.rss_end_kb > r.rss_start_kb + 1024 {
        r.failures.push(format!("isochrond's memory grew from {} to {} kB", r.rss_start_kb, r.rss_end_kb));
    }
    let worst = r.rounds.iter().filter_map(|x| x.recovered_after_s).fold(0.0, f64::max);
    println!(
        "soak {}: {:.0} s{}, {} faults ({} recovered, the slowest in {worst:.1} s; fastest joint after one {:.2} rad/s, \
         fastest tool {:.3} m/s against {:.3} before any), {} ticks seen, {} lost, {} overruns, isochrond {} → {} kB and {} → {} open files, {}",
        cell.env.namespace,
        cell.started.elapsed().as_secs_f64(),
        if a.hog { " under a 2-thread hog" } else { "" },
        r.rounds.len(),
        r.rounds.iter().filter(|x| x.recovered_after_s.is_some()).count(),
        r.rounds.iter().map(|x| x.peak_joint_speed).fold(0.0, f64::max),
        r.rounds.iter().map(|x| x.peak_tool_speed).fold(0.0, f64::max),
        r.running_tool_speed,
        r.ticks_seen,
        r.ticks_lost,
        r.overruns,
        r.rss_start_kb,
        r.rss_end_kb,
        r.fds_start,
        r.fds_end,
        if r.clean_exit { "clean exit" } else { "no clean exit" }
    );
    if let (Some(e), Some(w)) = (r.calm_period_error_pct, r.calm_period_wall_error_pct) {
        println!(
            "  calm tail: {:.0} s, period {:.4} s simulated ({e:+.3} %), {:.4} s wall-clock ({w:+.3} %), against the \
             model's {:.4} s",
            r.calm_s,
            r.calm_period_s.unwrap_or(f64::NAN),
            r.calm_period_wall_s.unwrap_or(f64::NAN),
            r.model_period_s
        );
    }
    if let Some(path) = &r.recording {
        println!(
            "  recorded to {} ({:.0} MB, {} messages lost)",
            path.display(),
            r.recording_bytes as f64 / 1e6,
            r.recording_lost.map(|l| l.to_string()).unwrap_or_else(|| "? (the recorder failed)".into())
        );
    }
    for f in &r.failures {
        println!("  FAIL {f}");
    }
    std::fs::write(&path, serde_json::to_string_pretty(&r)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(r.failures.is_empty())
}
