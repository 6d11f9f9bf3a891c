//! A training problem: the data, split and normalised, with ω and λ fixed — everything that is
//! decided before the first gradient step.

use anyhow::{Context, Result, bail};
use isochron::latent::flow::log_spaced;

use crate::config::TrainConfig;
use crate::data::{CsvOptions, Dataset, load_csv};
use crate::estimate::{Estimate, estimate};
use crate::net::NetSpec;
use crate::systems::Protocol;

#[derive(Debug, Clone)]
pub struct Problem {
    pub cfg: TrainConfig,
    /// The config file's text, recorded verbatim in the model card.
    pub config_text: String,
    pub spec: NetSpec,
    pub dt: f64,
    /// rad/s, one per phase.
    pub omega: Vec<f64>,
    /// rad/s, one per amplitude.
    pub lambda: Vec<f64>,
    pub lambda_range: [f64; 2],
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub train: Dataset,
    pub test: Dataset,
    pub estimate: Estimate,
    pub omega_source: &'static str,
    pub lambda_source: &'static str,
    pub data_hash: String,
    /// The head–tail distance (m) where the observables are a rod's (`isochron::observe`).
    pub rod_length_m: Option<f64>,
}

impl Problem {
    pub fn new(cfg: TrainConfig, config_text: String) -> Result<Self> {
        let data = load_data(&cfg)?;
        let (train, test) = data.split(cfg.data.train_fraction);
        train.check_horizon(cfg.train.horizon)?;
        test.check_horizon(cfg.train.eval_steps.unwrap_or(cfg.train.horizon))?;
        let phases = cfg.model.phases;
        let est = estimate(&train, phases);

        let (omega, omega_source) = match &cfg.estimation.omega {
            Some(w) => (w.clone(), "config"),
            None if est.hz.len() == phases => (est.hz.iter().map(|f| std::f64::consts::TAU * f).collect(), "estimated"),
            None => bail!(
                "could not estimate {phases} characteristic frequencies by autocorrelation from {} \
                 (found {:?} Hz; trajectories may be shorter than a period): set estimation.omega",
                train.origin,
                est.autocorr_hz
            ),
        };
        let (lambda_range, lambda_source) = match cfg.estimation.lambda_range {
            Some(r) => (r, "config"),
            None => (est.lambda_range, "estimated"),
        };
        let lambda = log_spaced(lambda_range[0], lambda_range[1], cfg.model.latent_dim - phases);
        let (mean, std) =
            if cfg.model.normalise { train.moments() } else { (vec![0.0; train.n_obs()], vec![1.0; train.n_obs()]) };
        let rows: Vec<f64> = train.trajectories.iter().flat_map(|t| t.data.iter().copied()).collect();
        let rod_length_m = isochron::observe::rod_length(&train.observables, &rows, &train.origin)?;
        let spec = NetSpec {
            n_obs: train.n_obs(),
            phases,
            latent_dim: cfg.model.latent_dim,
            hidden: cfg.model.hidden.clone(),
        };
        Ok(Self {
            data_hash: data.hash(),
            dt: data.dt,
            cfg,
            config_text,
            spec,
            omega,
            lambda,
            lambda_range,
            mean,
            std,
            train,
            test,
            estimate: est,
            omega_source,
            lambda_source,
            rod_length_m,
        })
    }
}

/// The config's data: a generator run with its seed, or CSV files.
pub fn load_data(cfg: &TrainConfig) -> Result<Dataset> {
    let d = &cfg.data;
    if let Some(system) = d.generator() {
        let r = system.reference_protocol();
        let p = Protocol {
            trajectories: d.trajectories.unwrap_or(r.trajectories),
            steps: d.steps.unwrap_or(r.steps),
            dt: d.dt.unwrap_or(r.dt),
        };
        return Ok(system.generate(p, d.seed.unwrap_or(cfg.seed)));
    }
    let opts = CsvOptions {
        observables: d.observables.clone(),
        time_column: d.time_column.clone(),
        trajectory_column: d.trajectory_column.clone(),
        dt: d.dt,
    };
    let ds = load_csv(&d.csv, &opts).context("cannot load the demonstrations")?;
    if ds.trajectories.len() < 2 {
        bail!("{}: need at least two trajectories (one to train on, one to hold out)", ds.origin);
    }
    Ok(ds)
}
