//! Training runs for the studies, `threads` at a time (two by default). Each step also splits
//! its batch over rayon's two-thread pool, which the runs share, so two runs share the two
//! cores rather than oversubscribe them.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Result, anyhow};
use isochron_train::{Problem, TrainConfig, artifact, train};

pub struct Job {
    pub label: String,
    pub cfg: TrainConfig,
    pub config_text: String,
    pub iterations: usize,
    /// Export the model here (ONNX + card) when set.
    pub out: Option<PathBuf>,
}

#[derive(Debug, Clone)]
pub struct Outcome {
    /// Held-out open-loop RMSE (the reference definition).
    pub rmse: f64,
    pub seconds: f64,
}

/// Runs every job, `threads` at once, and returns the outcomes in job order.
pub fn run(jobs: Vec<Job>, threads: usize) -> Result<Vec<Outcome>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Outcome>>>> = Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(job) = jobs.get(i) else { break };
                    let r = run_one(job);
                    results.lock().expect("no panics while holding the lock")[i] = Some(r);
                }
            });
        }
    });
    results
        .into_inner()
        .map_err(|_| anyhow!("a training thread panicked"))?
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(anyhow!("a training job did not run"))))
        .collect()
}

fn run_one(job: &Job) -> Result<Outcome> {
    let started = Instant::now();
    eprintln!("  training {} ({} iterations)", job.label, job.iterations);
    let pb = Problem::new(job.cfg.clone(), job.config_text.clone())?;
    let trained = train::train(&pb, job.cfg.seed, job.iterations, |_| {}, |_| {}, |_| {});
    let rmse = trained.final_rmse();
    if let Some(out) = &job.out {
        artifact::write(out, &pb, &trained, rmse)?;
    }
    let seconds = started.elapsed().as_secs_f64();
    eprintln!("  done {}: held-out RMSE {rmse:.4} in {seconds:.0} s", job.label);
    Ok(Outcome { rmse, seconds })
}

/// A config file and its text, for jobs derived from it.
pub fn load(path: &str) -> Result<(TrainConfig, String)> {
    TrainConfig::load(&crate::repo_path(path))
}
