//! The one-command demo: `ur5e-sim` and `isochrond` as real processes, the shipped
//! lemniscate model, an injected control cut, and a summary of what happened. This file runs
//! the processes, their ports and the recorder (`run.mcap`, every service from the first
//! state); `analysis` scores and prints what was recorded, and replays it.

use std::path::{Path, PathBuf};

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use ipc_types::ports::Node;
use ipc_types::{ControlKind, Mode, PolicyKind, SimCommand, SimCommandKind, cli};
use isochron_control::feedback::GAIN_RANGE;
use isochron_model::ModelCard;
use isochron_model::run_metrics::PeriodicReference;
use isochron_record::RecordingSummary;

use crate::client::Client;
use crate::procs::{Env, Proc, spawn, wait_exit};

mod analysis;
mod windows;

use analysis::read_demonstration;

#[derive(Args, Clone)]
pub struct DemoArgs {
    /// Model directory.
    #[arg(long, default_value = "models/lemniscate")]
    pub model: PathBuf,
    /// The demonstration the model was trained on: one of its takes is the reference path.
    #[arg(long, default_value = "data/lemniscate.csv")]
    pub demo: PathBuf,
    /// The take (trajectory id) of the demonstration to score against; default: 0 for tool
    /// models, the first held-out take for rod models (the baton).
    #[arg(long, allow_negative_numbers = true)]
    pub take: Option<usize>,
    /// Daemon config.
    #[arg(long, default_value = "config/isochrond.toml")]
    pub daemon_config: PathBuf,
    /// How long to run, in simulated time: a duration (40, 40s, 2min), at most 1e6 s.
    #[arg(long, default_value = "40", value_parser = cli::positive_seconds, allow_negative_numbers = true)]
    pub duration: f64,
    /// When the control cut starts, in simulated time: a duration (18, 18s).
    #[arg(long, default_value = "18", value_parser = cli::seconds, allow_negative_numbers = true)]
    pub anomaly_at: f64,
    /// How long the control cut lasts: a duration (6, 6s, 500ms; 0: no cut).
    #[arg(long, default_value = "6", value_parser = cli::seconds, allow_negative_numbers = true)]
    pub anomaly: f64,
    /// Run the daemon with feedback off.
    #[arg(long)]
    pub no_feedback: bool,
    /// The daemon's policy (dmp: the baseline); default: the daemon config's.
    #[arg(long, value_enum)]
    pub policy: Option<PolicyKind>,
    /// Feedback gain g (1/s, within [0, 100]); default: the daemon config's.
    #[arg(long, value_parser = cli::number_in(GAIN_RANGE.0, GAIN_RANGE.1), allow_negative_numbers = true)]
    pub gain: Option<f64>,
    /// Loop rate of the daemon, Hz (within [1, 1000]); default: the daemon config's.
    #[arg(long, value_parser = cli::number_in(1.0, 1000.0), allow_negative_numbers = true)]
    pub rate: Option<f64>,
    /// lockstep: deterministic and faster than real time; realtime: wall-clock paced.
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    pub mode: Mode,
    /// Where the processes' records and reports go.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Also write the summary as JSON here.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// How the daemon reaches the robot: iceoryx2 straight to the simulator, or through
    /// `isochron-rtde` and the simulator speaking UR's RTDE (real time only).
    #[arg(long, value_enum, default_value_t = Via::Iceoryx2)]
    pub via: Via,
    /// The bridge's config, for `--via rtde` (its ports are replaced by free ones).
    #[arg(long, default_value = "config/isochron-rtde.toml")]
    pub bridge_config: PathBuf,
    /// The ROS 2 domain for `--via ros2` (default: one of its own, 101–231 by the process id,
    /// so that the demo never meets a robot on the ROS 2 graph, whatever $ROS_DOMAIN_ID says).
    #[arg(long, alias = "ros-domain", value_parser = cli::ros_domain_id, allow_negative_numbers = true)]
    pub domain_id: Option<u16>,
}

/// The path between the controller and the robot.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Via {
    /// Shared memory between isochrond and ur5e-sim.
    Iceoryx2,
    /// isochrond ↔ isochron-rtde (shared memory) ↔ ur5e-sim --rtde (RTDE and URScript over TCP).
    Rtde,
    /// isochrond ↔ isochron-ros2 --robot (shared memory) ↔ isochron-ros2 sim-robot (the
    /// simulator as a ROS 2 robot: joint states and a forward position controller over DDS).
    Ros2,
}

/// A process the demo starts: the program beside isochronctl, its arguments, its log's name.
pub struct Launch {
    pub program: &'static str,
    pub args: Vec<String>,
    pub log: &'static str,
}

/// A TCP port free on loopback now.
fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// The recorder on its own thread (its ports belong to it); stopped when finished or dropped.
struct RecordingThread {
    stop: Arc<AtomicBool>,
    handle: Option<std::thread::JoinHandle<Result<RecordingSummary>>>,
}

impl RecordingThread {
    /// Starts recording into `path` and returns once every service is subscribed.
    fn start(path: &Path, namespace: &str) -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (p, s, ns) = (path.to_path_buf(), stop.clone(), namespace.to_string());
        let handle = std::thread::Builder::new().name("recorder".into()).spawn(move || {
            isochron_record::record(&p, &ns, None, &s, || {
                // `start` waits on the other end, or gave up and says so.
                let _ = ready_tx.send(());
            })
        })?;
        let mut rec = Self { stop, handle: Some(handle) };
        if ready_rx.recv_timeout(Duration::from_secs(10)).is_err() {
            let err = rec.finish().err().map(|e| format!("{e:#}")).unwrap_or_else(|| "it did not start".into());
            bail!("cannot record {}: {err}", path.display());
        }
        Ok(rec)
    }

    /// Stops, writes what is still waiting and closes the file.
    fn finish(&mut self) -> Result<RecordingSummary> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take().map(|h| h.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => bail!("the recorder panicked"),
            None => bail!("the recorder already stopped"),
        }
    }
}

impl Drop for RecordingThread {
    fn drop(&mut self) {
        if self.handle.is_some() {
            // Only on an error path, which reports its own error; the file is closed either way.
            let _ = self.finish();
        }
    }
}

/// The simulator (with a config of its own where the defaults, at home over iceoryx2, will
/// not do) and, through RTDE or ROS 2, the bridge.
fn peer_args(
    a: &DemoArgs,
    card: &ModelCard,
    demo: &analysis::Demonstration,
    daemon_cfg: &isochron_runtime::config::DaemonConfig,
) -> Result<(Launch, Option<Launch>)> {
    let mut sim_args =
        vec!["--mode".into(), a.mode.to_string(), "--report".into(), a.out.join("ur5e-sim.json").display().to_string()];
    let mut bridge = None;
    // The simulator's config, where the defaults (at home, iceoryx2) will not do.
    let mut sim_toml = String::new();
    let mut start_q = ur5e::HOME;
    if let (Some(tails), Some(length)) = (&demo.tail, card.rod_length_m) {
        // A rod model starts holding the rod as the take does at its start: at home its rod
        // would point elsewhere, and a two-phase latent encoded there can start out of step.
        let rod = isochron_model::observe::Rod::new(length, daemon_cfg.tool.rod_axis)?;
        let q = isochron_control::controller::joints_holding_rod(&rod, demo.pos[0], tails[0]).with_context(|| {
            format!(
                "{} (trajectory {}): the take's first pose is out of the robot's reach",
                a.demo.display(),
                demo.take
            )
        })?;
        sim_toml += &format!("initial_q = {q:?}\n");
        start_q = q;
    }
    // The daemon starts the motion only near its start pose: refuse a pair that would hold.
    let lc = &daemon_cfg.lifecycle;
    let far = (0..6).map(|i| (start_q[i] - lc.start_pose[i]).abs()).fold(0.0, f64::max);
    if far > lc.max_start_distance_rad {
        bail!(
            "the simulator starts {far:.3} rad from [lifecycle] start_pose of {} (max_start_distance_rad = {}): \
         isochrond would hold; set start_pose to {start_q:.4?}",
            a.daemon_config.display(),
            lc.max_start_distance_rad
        );
    }
    if a.mode == Mode::Lockstep {
        // The pair runs far faster than this process can follow (more so with their waits
        // spinning), so the simulator itself stops at the end: the run is exactly as long as
        // asked, and so are the jitter and latency tables.
        sim_toml += &format!("[ipc]\nmode = \"lockstep\"\nduration_s = {}\n", a.duration);
    }
    if a.via == Via::Rtde {
        if a.mode != Mode::Realtime {
            bail!("--via rtde runs in real time (a robot keeps its own clock): drop --mode lockstep");
        }
        let (port, script_port, dashboard_port) = (free_port()?, free_port()?, free_port()?);
        sim_toml += &format!(
            "[rtde]\nenabled = true\nport = {port}\nscript_port = {script_port}\ndashboard_port = {dashboard_port}\n"
        );
        let bridge_args = vec![
            "bridge".into(),
            "--config".into(),
            a.bridge_config.display().to_string(),
            "--rtde-port".into(),
            port.to_string(),
            "--script-port".into(),
            script_port.to_string(),
            "--report".into(),
            a.out.join("isochron-rtde.json").display().to_string(),
        ];
        bridge = Some(Launch { program: "isochron-rtde", args: bridge_args, log: "isochron-rtde.log" });
    }
    let mut robot = "ur5e-sim";
    if a.via == Via::Ros2 {
        if a.mode != Mode::Realtime {
            bail!("--via ros2 runs in real time (a ROS 2 robot keeps its own clock): drop --mode lockstep");
        }
        // The simulator behind a ROS 2 robot's interface, and the bridge as isochrond's robot.
        robot = "isochron-ros2";
        sim_args = vec!["sim-robot".into()];
        bridge = Some(Launch { program: "isochron-ros2", args: vec!["--robot".into()], log: "isochron-ros2.log" });
    }
    if !sim_toml.is_empty() {
        let cfg = a.out.join("ur5e-sim-demo.toml");
        std::fs::write(&cfg, sim_toml).with_context(|| format!("cannot write {}", cfg.display()))?;
        sim_args.extend(["--config".into(), cfg.display().to_string()]);
    }
    let log = if a.via == Via::Ros2 { "sim-robot.log" } else { "ur5e-sim.log" };
    Ok((Launch { program: robot, args: sim_args, log }, bridge))
}

/// isochrond's arguments: the demo's overrides of the daemon config.
fn daemon_args(a: &DemoArgs) -> Vec<String> {
    let mut dargs = vec![
        "--config".into(),
        a.daemon_config.display().to_string(),
        "--model".into(),
        a.model.display().to_string(),
        "--mode".into(),
        a.mode.to_string(),
        "--report-dir".into(),
        a.out.display().to_string(),
        // The demo starts the motion itself: the simulated robot starts at the start pose.
        "--start".into(),
    ];
    if a.no_feedback {
        dargs.push("--no-feedback".into());
    }
    if let Some(r) = a.rate {
        // One word, `--rate=R`: a value is never read as a flag whatever its sign.
        dargs.push(format!("--rate={r}"));
    }
    if let Some(p) = a.policy {
        dargs.extend(["--policy".into(), p.to_string()]);
    }
    if let Some(g) = a.gain {
        dargs.push(format!("--gain={g}"));
    }
    dargs
}

/// Follows simulated time through the state channel until the run's end, or fails when a
/// process exits early or the run stalls.
fn follow(
    a: &DemoArgs,
    states: &ipc_types::ports::Receiver<ipc_types::RobotState>,
    sim: &mut Proc,
    bridge: &mut Option<Proc>,
) -> Result<()> {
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
            // In lockstep the simulator ends the run itself at the duration.
            if a.mode == Mode::Lockstep && s.success() {
                break;
            }
            bail!("{} exited early ({s})", sim.name);
        }
        if let Some(b) = bridge.as_mut()
            && let Some(s) = b.child.try_wait()?
        {
            bail!("{} exited early ({s}); see its log in {}", b.name, a.out.display());
        }
    }
    Ok(())
}

pub fn run(a: &DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let card = ModelCard::load(&a.model.join("model.toml"))
        .with_context(|| format!("no usable model in {} (train one: see docs/training.md)", a.model.display()))?;
    let windows =
        windows::Windows::plan(a.duration, a.anomaly_at, a.anomaly, card.omega[0]).map_err(crate::UsageError)?;
    let demo = read_demonstration(&a.demo, &card, a.take.unwrap_or_else(|| analysis::default_take(&card)))?;
    // The daemon reads the same file; its limits are what the run is checked against.
    let daemon_cfg = isochron_runtime::config::DaemonConfig::load(&a.daemon_config)?;
    let reference = PeriodicReference::from_demonstration(&demo.pos, demo.dt, 5.0)
        .with_context(|| format!("{}: trajectory {} needs two periods after 5 s", a.demo.display(), demo.take))?;
    let mcap = a.out.join("run.mcap");
    // A namespace of its own, so a demo never drives another robot on this machine; through
    // ROS 2 its own domain too: the bridge drives whatever robot its domain holds.
    let ros_domain = (a.via == Via::Ros2).then(|| a.domain_id.unwrap_or(101 + (std::process::id() % 131) as u16));
    if let Some(domain) = ros_domain {
        eprintln!("demo: ROS 2 domain {domain} (ROS_DOMAIN_ID={domain} to watch it)");
    }
    let env = Env { namespace: format!("isochron-demo-{}", std::process::id()), ros_domain };

    // The recorder subscribes before the peers start, so it has every state and tick from the
    // first: what a replay needs.
    let mut recorder = RecordingThread::start(&mcap, &env.namespace)?;

    let (robot, bridge) = peer_args(a, &card, &demo, &daemon_cfg)?;
    let robot_log = a.out.join(robot.log);
    let mut sim = spawn(robot.program, &robot.args, &robot_log, &env)?;
    // Through RTDE or ROS 2 the state comes from the bridge, which connects to the simulator.
    let (mut bridge, bridge_log) = match bridge {
        Some(b) => (Some(spawn(b.program, &b.args, &a.out.join(b.log), &env)?), Some(a.out.join(b.log))),
        None => (None, None),
    };
    // Wait for the simulator's first state, so its command channel is connected.
    let node = Node::in_namespace(&env.namespace, &format!("isochron-demo-{}", std::process::id()))?;
    let states = node.robot_state()?.receiver()?;
    let sim_cmd = node.sim_commands()?.publisher()?;
    let t0 = Instant::now();
    while states.wait_latest(Duration::from_millis(100))?.is_none() {
        if t0.elapsed() > Duration::from_secs(10) {
            bail!("no robot state within 10 s; see {}", bridge_log.as_ref().unwrap_or(&robot_log).display());
        }
    }
    // In lockstep the pair runs far faster than this process can react, so the cut is handed
    // to the simulator before the controller starts; in real time it goes through the daemon
    // like an operator's `isochronctl anomaly`. Either way it is placed in simulated time.
    if a.mode == Mode::Lockstep && a.anomaly > 0.0 {
        sim_cmd.send(SimCommand::new(SimCommandKind::ControlCut, [a.anomaly, a.anomaly_at, 0.0, 0.0]))?;
    }
    let dargs = daemon_args(a);
    let mut daemon = spawn("isochrond", &dargs, &a.out.join("isochrond.log"), &env)?;

    let client = Client::in_namespace(&env.namespace)?;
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
    let peers = match a.via {
        Via::Iceoryx2 => "ur5e-sim",
        Via::Rtde => "ur5e-sim --rtde, isochron-rtde",
        Via::Ros2 => "isochron-ros2 sim-robot, isochron-ros2 --robot",
    };
    eprintln!(
        "demo: {peers} and isochrond running ({} mode, feedback {}); {} s of {}, control cut of {} s at t = {} s",
        a.mode,
        if a.no_feedback { "off" } else { "on" },
        a.duration,
        card.name,
        a.anomaly,
        a.anomaly_at
    );
    // Follow simulated time through the state channel; inject the cut at anomaly_at.
    if a.mode == Mode::Realtime && a.anomaly > 0.0 {
        let cmd = ipc_types::ControlCommand {
            at: a.anomaly_at,
            ..ipc_types::ControlCommand::new(ControlKind::Anomaly, a.anomaly)
        };
        let r = client.send(cmd, Duration::from_secs(2)).map_err(|e| anyhow::anyhow!("{e}"))?;
        if r.accepted != 1 {
            bail!("the daemon refused the anomaly: {}", ipc_types::text_str(&r.message));
        }
    }
    follow(a, &states, &mut sim, &mut bridge)?;
    // The lag the feedback ended with, before the daemon goes.
    let status = client.request(ControlKind::Status, 0.0, Duration::from_secs(2)).ok();
    // Stop the daemon with SIGTERM (its jitter table goes to its log), then the simulator.
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(daemon.child.id() as i32, libc::SIGTERM) };
    wait_exit(&mut daemon, Duration::from_secs(10))?;
    if let Some(b) = bridge.as_mut() {
        // SAFETY: as above.
        unsafe { libc::kill(b.child.id() as i32, libc::SIGTERM) };
        wait_exit(b, Duration::from_secs(5))?;
    }
    // A simulator that misses it is killed just below.
    let _ = sim_cmd.send(SimCommand::new(SimCommandKind::Shutdown, [0.0; 4]));
    if wait_exit(&mut sim, Duration::from_secs(3)).is_err() {
        // SAFETY: as above.
        unsafe { libc::kill(sim.child.id() as i32, libc::SIGINT) };
        wait_exit(&mut sim, Duration::from_secs(5))?;
    }
    let recorded = recorder.finish()?;
    if recorded.lost() > 0 {
        eprintln!("demo: the recorder lost {} messages:\n{}", recorded.lost(), recorded.table());
    }
    analysis::report(a, &card, &demo, &reference, &daemon_cfg, &windows, &mcap, &recorded, status)
}
