//! `isochron-train`: train a phase-amplitude model from a config, or evaluate an exported one.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use isochron::PhaseAmplitudeModel;
use isochron::model::trajectory_rmse;
use isochron_train::config::LossSwitches;
use isochron_train::data::{CsvOptions, load_csv};
use isochron_train::{Problem, TrainConfig, artifact, train};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "isochron-train",
    version,
    about = "Learn a phase-amplitude model from demonstrations and export it as ONNX + model card",
    after_help = "Exit status: 0 done; 1 an error (config, data, training, export or its parity check; the \
                  message says which); 2 bad arguments."
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    train: TrainArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Train a model (the default when no subcommand is given).
    Train(TrainArgs),
    /// Held-out open-loop RMSE of an exported model, computed with tract.
    Eval(EvalArgs),
    /// Write a config's demonstrations (generated or loaded) to CSV.
    Data(DataArgs),
    /// Fit the rhythmic DMP baseline to a config's first training trajectory (dmp.toml).
    Dmp(DmpArgs),
}

#[derive(Args)]
struct DmpArgs {
    #[arg(long)]
    config: PathBuf,
    #[arg(long)]
    seed: Option<u64>,
    /// Number of basis functions (width h = N).
    #[arg(long, default_value_t = 50)]
    basis: usize,
    /// Output file, e.g. models/lemniscate/dmp.toml.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Clone)]
struct TrainArgs {
    /// Training config (TOML), e.g. config/train/limit_cycle.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed for the data generator, the initial weights and the batches (default: the config's).
    #[arg(long)]
    seed: Option<u64>,
    /// Number of iterations (default: the config's).
    #[arg(long)]
    iters: Option<usize>,
    /// Output directory (default: out/<name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Switch loss terms off, e.g. --without rec,rec_diff (for the ablation).
    #[arg(long, value_delimiter = ',')]
    without: Vec<String>,
    /// No progress bar (logs every 10 % instead).
    #[arg(long)]
    quiet: bool,
    /// Evaluate on the held-out trajectories every N iterations (default: the config's
    /// `eval_every`; 0: only at the end). Each evaluation prints the training time so far.
    #[arg(long)]
    eval_every: Option<usize>,
    /// Also print the training time to the first evaluation at or below this held-out RMSE
    /// (time to accuracy; the reference's limit cycle: 0.048).
    #[arg(long)]
    target_rmse: Option<f64>,
    /// Score these trajectories (CSV in the config's columns) instead of the config's held-out
    /// split, e.g. only its unpushed runs: every evaluation, the final RMSE and the card use
    /// them. What trains stays the config's training split.
    #[arg(long, num_args = 1..)]
    eval_data: Vec<PathBuf>,
}

#[derive(Args)]
struct EvalArgs {
    /// Model directory holding model.toml, encoder.onnx and decoder.onnx.
    #[arg(long)]
    model: PathBuf,
    /// Held-out trajectories as CSV (same format as training data) ...
    #[arg(long, num_args = 1..)]
    data: Vec<PathBuf>,
    /// ... or a training config, whose held-out split is used (seed from the model card).
    #[arg(long, conflicts_with = "data")]
    config: Option<PathBuf>,
    /// CSV time column (default "t" when present).
    #[arg(long, default_value = "t")]
    time_column: String,
    /// CSV trajectory-id column (default "trajectory" when present).
    #[arg(long, default_value = "trajectory")]
    trajectory_column: String,
    /// Rollout length (default: the card's training horizon, or the whole trajectory).
    #[arg(long)]
    steps: Option<usize>,
}

#[derive(Args)]
struct DataArgs {
    #[arg(long)]
    config: PathBuf,
    #[arg(long)]
    seed: Option<u64>,
    /// Which split: all, train or test.
    #[arg(long, default_value = "all")]
    split: String,
    #[arg(long)]
    out: PathBuf,
}

/// Prints how well the encoder reads the model's own cycle back, and warns when isochrond would
/// run the model without feedback for it (one phase only; see
/// `PhaseAmplitudeModel::cycle_round_trip_rad`).
fn report_round_trip(model: &isochron::PhaseAmplitudeModel) -> Result<()> {
    let Some(swing) = model.cycle_round_trip_rad()? else { return Ok(()) };
    let max = isochron::feedback::CalibrationConfig::default().max_swing_rad;
    println!("cycle round trip: the encoder reads the decoded cycle back within {swing:.3} rad RMS");
    if !(swing <= max) {
        eprintln!(
            "warning: that is more than feedback.calibration.max_swing_rad = {max} rad: the encoder and the decoder \
             disagree about the phase, so isochrond runs this model without feedback; retrain it with another --seed"
        );
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    isochron_train::alloc::keep_freed_pages();
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Train(a)) => run_train(a),
        Some(Command::Eval(a)) => run_eval(a),
        Some(Command::Data(a)) => run_data(a),
        Some(Command::Dmp(a)) => run_dmp(a),
        None => run_train(cli.train),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("isochron-train: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn problem(config: &std::path::Path, seed: Option<u64>) -> Result<Problem> {
    let (mut cfg, text) = TrainConfig::load(config)?;
    if let Some(s) = seed {
        cfg.seed = s;
    }
    Problem::new(cfg, text)
}

fn run_train(a: TrainArgs) -> Result<()> {
    let Some(config) = a.config else { bail!("--config is required (e.g. --config config/train/limit_cycle.toml)") };
    let mut pb = problem(&config, a.seed)?;
    if !a.without.is_empty() {
        let terms: Vec<&str> = a.without.iter().map(String::as_str).collect();
        pb.cfg.train.losses = LossSwitches::without(&terms)?;
        if pb.cfg.train.losses == LossSwitches::without(&["rec", "enc", "dec", "lat", "rec_diff", "dec_diff"])? {
            bail!("--without switched every loss term off");
        }
    }
    if !a.eval_data.is_empty() {
        pb.hold_out(&a.eval_data)?;
    }
    let iters = a.iters.unwrap_or(pb.cfg.train.iterations);
    if let Some(n) = a.eval_every {
        pb.cfg.train.eval_every = n;
    }
    if let Some(r) = a.target_rmse {
        if !(r.is_finite() && r > 0.0) {
            bail!("--target-rmse must be a positive number, got {r}");
        }
    }
    let out = a.out.unwrap_or_else(|| PathBuf::from("out").join(&pb.cfg.name));
    let est = &pb.estimate;
    println!(
        "data: {} train / {} test trajectories, dt = {:.6} s, hash {}",
        pb.train.trajectories.len(),
        pb.test.trajectories.len(),
        pb.dt,
        &pb.data_hash[..12]
    );
    println!(
        "estimate: autocorrelation {:?} Hz, at the spectrum's peaks {:?} Hz, FFT peaks {:?} Hz, FFT λ range [{:.4}, {:.4}] rad/s",
        est.autocorr_hz, est.hz, est.fft_hz, est.lambda_range[0], est.lambda_range[1]
    );
    println!(
        "using: ω = {:?} rad/s ({}), λ ∈ [{:.4}, {:.4}] rad/s × {} ({})",
        pb.omega,
        pb.omega_source,
        pb.lambda_range[0],
        pb.lambda_range[1],
        pb.lambda.len(),
        pb.lambda_source
    );
    println!(
        "model: hidden {:?}, P = {}, M = {}; {iters} iterations, seed {}",
        pb.spec.hidden, pb.spec.phases, pb.spec.latent_dim, pb.cfg.seed
    );

    let bar = if a.quiet { ProgressBar::hidden() } else { ProgressBar::new(iters as u64) };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} [{elapsed_precise}<{eta_precise}] {msg}")
            .expect("valid template"),
    );
    let tenth = (iters / 10).max(1);
    // Off a terminal indicatif hides the bar and drops its `println` with it: the held-out and
    // restart lines then go to stderr, as with --quiet.
    let quiet = a.quiet;
    let trained = train::train(
        &pb,
        pb.cfg.seed,
        iters,
        |r| {
            bar.set_position(r.iteration as u64 + 1);
            if r.iteration % 10 == 0 {
                bar.set_message(format!("loss {:.4}", r.total));
            }
            if quiet && (r.iteration + 1) % tenth == 0 {
                eprintln!("iteration {} loss {:.5}", r.iteration + 1, r.total);
            }
        },
        |e| {
            let line = format!(
                "iteration {}: held-out RMSE {:.4} after {:.1} s of training",
                e.iteration, e.rmse, e.train_seconds
            );
            if quiet || bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
        },
        |r| {
            let line = format!(
                "seed {}: at iteration {} the encoder reads {} of {} phases of the decoded cycle more than a quarter \
                 turn off, the start of a training that fails; restarting with seed {} ({:.0} s spent)",
                r.seed,
                r.iteration,
                r.misreads,
                isochron::model::ROUND_TRIP_PHASES,
                r.seed + 1,
                r.seconds
            );
            if quiet || bar.is_hidden() { eprintln!("{line}") } else { bar.println(line) }
        },
    );
    bar.finish_and_clear();
    let burn_rmse = trained.final_rmse();
    let model = artifact::write(&out, &pb, &trained, burn_rmse)?;
    let (tract_rmse, phase) = heldout_rmse(
        &model,
        &pb.test.trajectories.iter().map(|t| t.data.as_slice()).collect::<Vec<_>>(),
        pb.cfg.train.eval_horizon(),
    )?;
    println!(
        "trained {iters} iterations in {:.1} s ({:.1} ms/iteration), seed {}",
        trained.wall_seconds,
        1e3 * trained.wall_seconds / iters.max(1) as f64,
        trained.seed
    );
    if !trained.restarts.is_empty() {
        let spent: f64 = trained.restarts.iter().map(|r| r.seconds).sum();
        println!(
            "  after {} restart(s) at the cycle check ({:.0} s more); `--seed {}` trains this model directly",
            trained.restarts.len(),
            spent,
            trained.seed
        );
    }
    println!(
        "held-out RMSE {tract_rmse:.5} (tract, {} trajectories); burn gives {burn_rmse:.5}",
        pb.test.trajectories.len()
    );
    report_phase(&phase);
    if let Some(target) = a.target_rmse {
        match trained.first_at_or_below(target) {
            Some(e) => println!(
                "time to accuracy: held-out RMSE ≤ {target} first at iteration {} ({:.4}), after {:.1} s of training",
                e.iteration, e.rmse, e.train_seconds
            ),
            None => println!(
                "time to accuracy: held-out RMSE never ≤ {target} in {iters} iterations (best {:.4})",
                trained.evals.iter().map(|e| e.rmse).fold(f64::INFINITY, f64::min)
            ),
        }
    }
    report_round_trip(&model)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// Mean over trajectories of the open-loop rollout RMSE (reference definition), via tract,
/// and for a one-phase model each rollout's phase error past the transient
/// ([`isochron::model::rollout_phase_error`]; None where a rollout is under two periods).
fn heldout_rmse(model: &PhaseAmplitudeModel, trajectories: &[&[f64]], steps: usize) -> Result<(f64, Vec<Option<f64>>)> {
    let card = model.card();
    let n = card.n_obs();
    let mut sum = 0.0;
    let mut phase = Vec::new();
    for t in trajectories {
        let len = (t.len() / n).min(steps);
        let pred = model.rollout(&t[..n], len)?;
        sum += trajectory_rmse(&t[..len * n], &pred, n);
        if card.phases == 1 {
            phase.push(isochron::model::rollout_phase_error(&t[..len * n], &pred, n, card.dt, card.omega[0]));
        }
    }
    Ok((sum / trajectories.len() as f64, phase))
}

/// Prints the rollouts' phase errors past the transient (one-phase models).
fn report_phase(phase: &[Option<f64>]) {
    let read: Vec<f64> = phase.iter().flatten().copied().collect();
    if !read.is_empty() {
        let mean = read.iter().map(|e| e.abs()).sum::<f64>() / read.len() as f64;
        let worst = read.iter().copied().fold(0.0f64, |w, e| if e.abs() > w.abs() { e } else { w });
        let off = read.iter().filter(|e| e.abs() > std::f64::consts::FRAC_PI_2).count();
        println!(
            "phase past the transient (second half of each rollout against its truth): {mean:.2} rad off in the mean, \
             worst {worst:+.2} (positive: behind); {off} of {} more than a quarter turn off",
            read.len()
        );
    } else if !phase.is_empty() {
        println!("phase past the transient: not read (the rollouts are shorter than two periods)");
    }
}

fn run_eval(a: EvalArgs) -> Result<()> {
    let model = PhaseAmplitudeModel::load(&a.model)?;
    let card = model.card();
    let trajectories: Vec<Vec<f64>> = if let Some(config) = &a.config {
        let pb = problem(config, Some(card.training.seed))?;
        if pb.data_hash != card.training.data_hash {
            eprintln!("warning: the config's data hash differs from the model card's (not the data it was trained on)");
        }
        pb.test.trajectories.into_iter().map(|t| t.data).collect()
    } else {
        if a.data.is_empty() {
            bail!("give held-out data with --data FILE.csv ... or --config CONFIG.toml");
        }
        let header = csv::Reader::from_path(&a.data[0])
            .with_context(|| format!("cannot read {}", a.data[0].display()))?
            .headers()?
            .clone();
        let has = |c: &str| header.iter().any(|h| h == c);
        let opts = CsvOptions {
            observables: Some(card.observables.clone()),
            time_column: has(&a.time_column).then(|| a.time_column.clone()),
            trajectory_column: has(&a.trajectory_column).then(|| a.trajectory_column.clone()),
            dt: Some(card.dt),
        };
        load_csv(&a.data, &opts)?.trajectories.into_iter().map(|t| t.data).collect()
    };
    if trajectories.is_empty() {
        bail!("no held-out trajectories");
    }
    let steps = a.steps.unwrap_or(if card.training.horizon > 0 { card.training.horizon } else { usize::MAX });
    let refs: Vec<&[f64]> = trajectories.iter().map(Vec::as_slice).collect();
    let (rmse, phase) = heldout_rmse(&model, &refs, steps)?;
    println!(
        "model {} ({}): held-out open-loop RMSE {rmse:.5} over {} trajectories",
        card.name,
        a.model.display(),
        refs.len()
    );
    report_phase(&phase);
    report_round_trip(&model)?;
    Ok(())
}

fn run_data(a: DataArgs) -> Result<()> {
    let pb = problem(&a.config, a.seed)?;
    let ds = match a.split.as_str() {
        "train" => pb.train,
        "test" => pb.test,
        "all" => {
            let mut all = pb.train;
            all.trajectories.extend(pb.test.trajectories);
            all
        }
        other => bail!("--split must be all, train or test, not '{other}'"),
    };
    ds.write_csv(&a.out).with_context(|| format!("cannot write {}", a.out.display()))?;
    println!("wrote {} trajectories to {}", ds.trajectories.len(), a.out.display());
    Ok(())
}

fn run_dmp(a: DmpArgs) -> Result<()> {
    let pb = problem(&a.config, a.seed)?;
    let omega = pb.omega.iter().cloned().fold(f64::INFINITY, f64::min);
    let params = isochron::dmp::DmpParams { n_basis: a.basis, ..Default::default() };
    let dmp = isochron_train::baseline::fit_dmp(&pb.train, 0, omega, params)?;
    // Open-loop rollout RMSE on the held-out trajectories, as for the model.
    let n = dmp.n_obs();
    let steps = pb.cfg.train.eval_horizon();
    let mut sum = 0.0;
    for t in &pb.test.trajectories {
        let len = (t.data.len() / n).min(steps);
        let start = dmp.start(&t.data[..n]);
        let pred = dmp.rollout(&start, len, pb.dt, 1.0, &vec![1.0; n]);
        sum += trajectory_rmse(&t.data[..len * n], &pred, n);
    }
    dmp.save(&a.out).with_context(|| format!("cannot write {}", a.out.display()))?;
    println!(
        "DMP: {} observables, {} basis functions, ω = {omega:.4} rad/s; held-out open-loop RMSE {:.5}; wrote {}",
        n,
        a.basis,
        sum / pb.test.trajectories.len().max(1) as f64,
        a.out.display()
    );
    Ok(())
}
