//! `isochron-experiments`: regenerates the paper's experiments on this machine — the results
//! sections of docs/RESULTS.md and the figures in docs/figures/.
//!
//! Each subcommand runs one experiment and rewrites its own section; `all` runs them in turn.
//! `--quick` is the reduced version CI runs (a few iterations, shorter runs): it checks that
//! every experiment runs end to end, and its numbers mean nothing.

mod ablation;
mod baton;
mod closed_loop;
mod figure;
mod jobs;
mod lemniscate;
mod limit_cycle;
mod results;
mod tempo;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "isochron-experiments",
    version,
    about = "Reproduce the paper's experiments: results and figures",
    after_help = "Exit status: 0 done; 1 an error (the message says which); 2 bad arguments."
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
    /// Reduced runs (CI): checks the pipeline, not the numbers.
    #[arg(long, global = true)]
    quick: bool,
    /// The results file whose sections are rewritten (default: the repository's
    /// docs/RESULTS.md, wherever this runs from).
    #[arg(long, global = true)]
    results: Option<PathBuf>,
    /// Where figures go, PNG and SVG (default: the repository's docs/figures).
    #[arg(long, global = true)]
    figures: Option<PathBuf>,
    /// Scratch directory for trained models (default: the repository's out/experiments).
    #[arg(long, global = true)]
    work: Option<PathBuf>,
    /// Training runs in parallel (their steps share rayon's two-thread pool).
    #[arg(long, global = true, default_value_t = 2, allow_negative_numbers = true)]
    threads: usize,
    /// The lemniscate model that `lemniscate` and `tempo` score (default: the shipped
    /// models/lemniscate), to compare a candidate with the same scenarios. Needs `--results`
    /// and `--figures`, so that a candidate's figures never overwrite the shipped model's.
    #[arg(long, global = true)]
    lemniscate_model: Option<PathBuf>,
}

#[derive(Subcommand, Clone, Copy, PartialEq)]
enum Cmd {
    /// Limit cycle: RMSE vs data size and vs α, learned vector field.
    LimitCycle,
    /// Lemniscate on the UR5e: phase-amplitude vs DMP in four scenarios.
    Lemniscate,
    /// Baton (synthetic 3-beat conductor): two-phase model vs DMP.
    Baton,
    /// Loss ablation on the limit cycle (10 variants, 2 seeds).
    Ablation,
    /// Feedback and tempo on the lemniscate: period, time-aligned error and drift against the
    /// cut's phase hold and recovery, across gains, lag compensation and the schedule.
    Tempo,
    /// Everything above, in turn.
    All,
}

/// A path in the repository, wherever the command runs from (the experiments read the
/// shipped models, data and configs).
pub fn repo_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

/// How much each experiment may spend.
pub struct Budget {
    pub quick: bool,
    /// The lemniscate model scored by `lemniscate` and `tempo`.
    pub lemniscate_model: PathBuf,
    pub threads: usize,
    pub seeds: Vec<u64>,
    pub study_iters: usize,
    pub ablation_iters: usize,
    pub baton_iters: usize,
}

impl Budget {
    /// How the results name the lemniscate model: as given, or the shipped one's repository path.
    pub fn lemniscate_model_name(&self) -> String {
        if self.lemniscate_model == repo_path("models/lemniscate") {
            "models/lemniscate".into()
        } else {
            self.lemniscate_model.display().to_string()
        }
    }

    fn new(quick: bool, threads: usize, lemniscate_model: PathBuf) -> Self {
        let (seeds, study_iters, ablation_iters, baton_iters) =
            if quick { (vec![0], 30, 30, 20) } else { (vec![0, 1], 3000, 2000, 1500) };
        Self { quick, lemniscate_model, threads, seeds, study_iters, ablation_iters, baton_iters }
    }
}

fn main() -> std::process::ExitCode {
    // The experiments train models: freed pages are kept for the next step, as in isochron-train.
    isochron_train::alloc::keep_freed_pages();
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("isochron-experiments: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> Result<()> {
    if cli.lemniscate_model.is_some() && (cli.results.is_none() || cli.figures.is_none()) {
        anyhow::bail!(
            "--lemniscate-model needs --results and --figures: a candidate's results go beside docs/RESULTS.md, \
             not into it (e.g. --results out/candidate.md --figures out/candidate-figures)"
        );
    }
    let or_repo = |p: &Option<PathBuf>, rel: &str| p.clone().unwrap_or_else(|| repo_path(rel));
    let b = Budget::new(cli.quick, cli.threads, or_repo(&cli.lemniscate_model, "models/lemniscate"));
    let all = cli.command == Cmd::All;
    let mut flags = if cli.quick { " --quick".to_string() } else { String::new() };
    if let Some(m) = &cli.lemniscate_model {
        flags += &format!(" --lemniscate-model {}", m.display());
    }
    let (results_path, figures, work) = (
        or_repo(&cli.results, "docs/RESULTS.md"),
        or_repo(&cli.figures, "docs/figures"),
        or_repo(&cli.work, "out/experiments"),
    );
    let started = Instant::now();
    let step = |name: &str, f: &dyn Fn() -> Result<String>| -> Result<()> {
        let t = Instant::now();
        eprintln!("experiment {name}…");
        let body = f()?;
        let secs = t.elapsed().as_secs_f64();
        let body = format!("{body}\n({name}: {secs:.0} s on this machine.)\n");
        results::write_section(&results_path, name, &format!("isochron-experiments {name}{flags}"), &body)?;
        println!("{body}");
        Ok(())
    };
    if all || cli.command == Cmd::LimitCycle {
        step("limit-cycle", &|| limit_cycle::run(&b, &figures, &work))?;
    }
    if all || cli.command == Cmd::Lemniscate {
        step("lemniscate", &|| lemniscate::run(&b, &figures))?;
    }
    if all || cli.command == Cmd::Tempo {
        step("tempo", &|| tempo::run(&b))?;
    }
    if all || cli.command == Cmd::Baton {
        step("baton", &|| baton::run(&b, &figures, &work))?;
    }
    if all || cli.command == Cmd::Ablation {
        step("ablation", &|| ablation::run(&b))?;
    }
    eprintln!("done in {:.1} min", started.elapsed().as_secs_f64() / 60.0);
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
