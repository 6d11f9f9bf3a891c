//! `isochrond`: the real-time controller daemon.
//!
//! Lifecycle: load config and model (refuse clearly if either is bad) → open the iceoryx2
//! ports → keep the process's threads off the loop's CPU (`[realtime] cpu`) → start the side
//! thread (commands, telemetry, logs) → apply the optional real-time hardening to the loop
//! thread → run it, holding → READY to systemd (configured and holding) →
//! `isochronctl start` / `hold` run and hold the motion → on SIGHUP reload gains and limits,
//! on SIGTERM/SIGINT stop the loop, print the jitter table, write the HDR log, exit 0.

mod io;
mod notify;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result, bail};
use clap::Parser;
use ipc_types::ports::{IpcError, Node};
use ipc_types::{Mode, PolicyKind};
use isochron_runtime::config::{DaemonConfig, RealtimeConfig};
use isochron_runtime::{Loop, MonotonicClock, Ports, Reload, Step, Update};
use tracing::{info, warn};

/// Exit statuses, as `--help` lists them.
mod exit {
    /// A fatal error at start-up or while running: config, model, shared memory.
    pub const ERROR: u8 = 1;
    /// Another controller already drives this robot (same namespace).
    pub const CLAIMED: u8 = 3;
}

#[derive(Parser)]
#[command(
    name = "isochrond",
    version,
    about = "Real-time phase-amplitude controller: 50 Hz loop, ONNX model via tract, shared-memory IPC",
    after_help = "Exit status: 0 stopped by SIGTERM/SIGINT; 1 a fatal error (config, model, shared memory; \
                  the message says which); 2 bad arguments; 3 another controller already drives this robot \
                  (same namespace, $ISOCHRON_NAMESPACE)."
)]
struct Cli {
    /// Daemon config (TOML).
    #[arg(long, default_value = "config/isochrond.toml")]
    config: PathBuf,
    /// Override the config's model directory.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Override the policy (dmp: the baseline).
    #[arg(long, value_enum)]
    policy: Option<PolicyKind>,
    /// Override the loop rate, Hz, within [1, 1000].
    #[arg(long, value_parser = ipc_types::cli::number_in(isochron_runtime::config::RATE_HZ.0, isochron_runtime::config::RATE_HZ.1),
          allow_negative_numbers = true)]
    rate: Option<f64>,
    /// Override the mode.
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// Override the feedback gain g, 1/s, within [0, 100].
    #[arg(long, value_parser = ipc_types::cli::number_in(isochron_control::feedback::GAIN_RANGE.0, isochron_control::feedback::GAIN_RANGE.1),
          allow_negative_numbers = true)]
    gain: Option<f64>,
    /// Start with feedback off.
    #[arg(long)]
    no_feedback: bool,
    /// Start the motion on the first robot state near the start pose instead of holding for
    /// `isochronctl start` (`[lifecycle] initial = "running"`; what the simulator demo uses).
    #[arg(long)]
    start: bool,
    /// Write the jitter table and HDR log here on shutdown.
    #[arg(long)]
    report_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        // journald and log files get plain text; colours only on a terminal.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("isochrond: error: {e:#}");
            let claimed = e.chain().any(|c| matches!(c.downcast_ref::<IpcError>(), Some(IpcError::Claimed { .. })));
            ExitCode::from(if claimed { exit::CLAIMED } else { exit::ERROR })
        }
    }
}

fn load_config(cli: &Cli) -> Result<DaemonConfig> {
    let mut cfg = DaemonConfig::load(&cli.config)?;
    if let Some(m) = &cli.model {
        cfg.model = m.clone();
    }
    if let Some(p) = cli.policy {
        cfg.policy = p;
    }
    if let Some(r) = cli.rate {
        cfg.rate_hz = r;
    }
    if let Some(m) = cli.mode {
        cfg.mode = m;
    }
    if let Some(g) = cli.gain {
        cfg.feedback.gain = g;
    }
    if cli.no_feedback {
        cfg.feedback.enabled = false;
    }
    if cli.start {
        cfg.lifecycle.initial = ipc_types::Lifecycle::Running;
    }
    if cli.report_dir.is_some() {
        cfg.report_dir = cli.report_dir.clone();
    }
    cfg.validate()?;
    Ok(cfg)
}

/// Applies the `[realtime]` settings to the loop thread. What is not permitted falls back, with
/// one warning that lists it and how to grant it.
fn harden(rt: &RealtimeConfig) {
    let refused = rt.apply();
    if refused.is_empty() {
        info!(
            "real time: SCHED_FIFO {}, CPU {}, mlockall {}, spin {} µs",
            rt.fifo_priority,
            rt.pinned().map(|c| c.to_string()).unwrap_or_else(|| "any".into()),
            rt.mlockall,
            rt.spin_us
        );
    } else {
        warn!("real time: not permitted, continuing without: {}", refused.join("; "));
    }
}

/// CPU time this process used so far (user, system), s.
fn cpu_time() -> (f64, f64) {
    // SAFETY: getrusage writes into the zeroed struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    (s(u.ru_utime), s(u.ru_stime))
}

/// SIGHUP: reloads the gains, the lag and the limits from the config file as one update (the
/// model and the rate need a restart); a config that does not load keeps the running ones.
/// What the loop applied is logged when it reports it (`Event::Reloaded`).
fn reload(
    cli: &Cli,
    cfg: &DaemonConfig,
    card: &isochron_model::ModelCard,
    flow: &isochron_model::latent::Flow,
    update_tx: &crossbeam_channel::Sender<Update>,
) {
    match load_config(cli).and_then(|c| Ok((c.feedback.gains(flow)?, c))) {
        Ok((g, c)) => {
            if c.min_decay_rate != cfg.min_decay_rate {
                warn!(
                    "SIGHUP: min_decay_rate changes the model's flow and needs a restart; keeping {} 1/s",
                    cfg.min_decay_rate
                );
            }
            let update = Update::Reload(Reload { gains: g, lag: c.feedback.lag(card), limits: c.limits.clone() });
            match update_tx.try_send(update) {
                Ok(()) => info!("SIGHUP: {} read; the loop applies it before its next tick", cli.config.display()),
                Err(e) => warn!(
                    "SIGHUP: the loop did not take the reload ({}); the running gains and limits stay: send SIGHUP again",
                    if e.is_full() { "its queue of updates is full" } else { "it has stopped" }
                ),
            }
        }
        Err(e) => warn!("SIGHUP: keeping the running gains and limits: {e:#}"),
    }
}

/// What runs, for recorders: a replay rebuilds this controller from it (None when the
/// effective config is too long for the manifest).
fn manifest(cfg: &DaemonConfig, period_ns: u64) -> Result<Option<Box<ipc_types::RunManifest>>> {
    let text = cfg.to_toml()?;
    let hash = cfg.model_sha256()?;
    let m = ipc_types::RunManifest::new(ipc_types::clock::now_ns(), period_ns, &text, &hash);
    if m.is_none() {
        warn!(
            "the effective config is {} bytes, over the manifest's {}: recordings of this run cannot be replayed",
            text.len(),
            ipc_types::MANIFEST_TEXT
        );
    }
    Ok(m.map(Box::new))
}

/// What systemd's READY says. Ready means configured and holding: nothing moves before a
/// start (or, with `initial = "running"`, before the first state near the start pose).
fn ready_status(cfg: &DaemonConfig, card: &isochron_model::ModelCard) -> String {
    match cfg.lifecycle.initial {
        ipc_types::Lifecycle::Holding => format!(
            "{} Hz {} loop, model {}, holding: `isochronctl start` starts the motion",
            cfg.rate_hz, cfg.mode, card.name
        ),
        ipc_types::Lifecycle::Running => format!(
            "{} Hz {} loop, model {}, starting on the first robot state near the start pose",
            cfg.rate_hz, cfg.mode, card.name
        ),
    }
}

/// The loop's CPU is the loop's alone: claimed on the host against other controllers (held
/// while the claim lives), and this thread and those it starts keep off it and off the other
/// loops' CPUs.
fn claim_loop_cpu(cli: &Cli, cfg: &mut DaemonConfig) -> Result<Option<ipc_types::realtime::CpuClaim>> {
    let holder = format!("isochrond (namespace '{}', pid {})", ipc_types::service::namespace(), std::process::id());
    let cpu_claim = cfg.realtime.claim(&holder).map_err(|e| anyhow::anyhow!("{}: {e}", cli.config.display()))?;
    match &cpu_claim {
        Some(c) => match &c.warning {
            Some(warning) => warn!("loop CPU {}: {warning}", c.cpu),
            None => info!("loop CPU {}: claimed for this controller", c.cpu),
        },
        None => info!("loop CPU: any (`[realtime] cpu` unset)"),
    }
    if let Some(refused) = cfg.realtime.keep_other_threads_off(&ipc_types::realtime::claimed_cpus()) {
        warn!("real time: not permitted, continuing without: {refused}");
    }
    Ok(cpu_claim)
}

fn run(cli: Cli) -> Result<()> {
    let started = std::time::Instant::now();
    let mut cfg = load_config(&cli)?;
    let (controller, card) = cfg.build_controller()?;
    // The flow the policy runs, for gains reloaded on SIGHUP (scaled gains follow its rates).
    let flow = card.flow()?.with_min_decay(cfg.min_decay_rate);
    let period_ns = cfg.period_ns();
    let manifest = manifest(&cfg, period_ns)?;

    let stop = Arc::new(AtomicBool::new(false));
    let hup = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    signal_hook::flag::register(signal_hook::consts::SIGHUP, hup.clone()).context("cannot install SIGHUP handler")?;

    let (update_tx, update_rx) = crossbeam_channel::bounded(16);
    let (event_tx, event_rx) = crossbeam_channel::bounded(64);
    let params = cfg.initial_params();
    let _cpu_claim = claim_loop_cpu(&cli, &mut cfg)?;
    // The command service first: it is this controller's claim on the robot, so a second
    // controller stops here, before anything of it reaches the robot.
    let side = io::Side::start(io::SideArgs {
        updates: update_tx.clone(),
        events: event_rx,
        manifest,
        stop: stop.clone(),
        params,
        policy: cfg.policy,
        max_start_distance_rad: cfg.lifecycle.max_start_distance_rad,
    })?;

    let watchdog = notify::Watchdog::from_env().map(|w| w.into_runtime());
    let rt_cfg = cfg.realtime.clone();
    let looped = Loop { step: Step { controller, params }, period_ns, mode: cfg.mode };
    let stop_loop = stop.clone();
    // Shared-memory ports belong to the thread that made them: the loop opens its own.
    let (started_tx, started_rx) = crossbeam_channel::bounded::<Result<(), IpcError>>(1);
    let handle = std::thread::Builder::new()
        .name("isochrond-rt".into())
        .spawn(move || {
            let ports = (|| -> Result<_, IpcError> {
                let node = Node::new("isochrond")?;
                let states = node.robot_state()?.receiver()?;
                let targets = node.pd_target()?.sender()?;
                let records = node.ticks()?.publisher()?;
                Ok((node, states, targets, records))
            })();
            let (_node, states, targets, records) = match ports {
                Ok(p) => p,
                // `main` waits on the other end until it hears; had it gone, there is nobody to tell.
                Err(e) => {
                    let _ = started_tx.send(Err(e));
                    return isochron_runtime::stats::LoopStats::new();
                }
            };
            harden(&rt_cfg);
            // As above.
            let _ = started_tx.send(Ok(()));
            looped.run(Ports {
                clock: MonotonicClock { spin_ns: u64::from(rt_cfg.spin_us) * 1000 },
                states,
                targets,
                records,
                updates: update_rx,
                events: event_tx,
                stop: &stop_loop,
                watchdog,
            })
        })
        .context("cannot start the loop thread")?;
    match started_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            stop.store(true, Ordering::Relaxed);
            side.join();
            return Err(anyhow::Error::new(e).context("the loop cannot open its shared-memory ports"));
        }
        Err(_) => bail!("the loop thread ended during start-up"),
    }
    let status = ready_status(&cfg, &card);
    info!("ready: {status}");
    notify::ready(&status);

    while !stop.load(Ordering::Relaxed) && !handle.is_finished() {
        std::thread::sleep(std::time::Duration::from_millis(50));
        if hup.swap(false, Ordering::Relaxed) {
            notify::reloading();
            reload(&cli, &cfg, &card, &flow, &update_tx);
            notify::reloaded();
        }
    }
    notify::stopping();
    stop.store(true, Ordering::Relaxed);
    let stats = handle.join().map_err(|_| anyhow::anyhow!("the loop thread panicked"))?;
    side.join();
    let (user, system) = cpu_time();
    let table = format!(
        "{}CPU time: user {user:.2} s, system {system:.2} s in {:.1} s\nmalformed robot states ignored: {}\n",
        stats.table(),
        started.elapsed().as_secs_f64(),
        stats.malformed_states
    );
    println!("isochrond: {} Hz {} loop stopped\n{table}", cfg.rate_hz, cfg.mode);
    if let Some(dir) = &cfg.report_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        std::fs::write(dir.join("jitter.txt"), &table)?;
        stats.write_hdr_log(&dir.join("jitter.hlog"))?;
        info!("wrote {}/jitter.txt and jitter.hlog", dir.display());
    }
    notify::status("stopped");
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
