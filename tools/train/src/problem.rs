//! A training problem: the data, split and normalised, with ω and λ fixed — everything that is
//! decided before the first gradient step.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use isochron_model::latent::flow::log_spaced;

use crate::anchor::PhaseAnchor;
use crate::config::{DataConfig, TrainConfig};
use crate::data::{CsvOptions, Dataset, load_csv};
use crate::estimate::{Estimate, estimate};
use crate::net::NetSpec;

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
    /// The head–tail distance (m) where the observables are a rod's (`isochron_model::observe`).
    pub rod_length_m: Option<f64>,
    /// The training runs' phases, where the config asks for the anchor (`[train.anchor]`).
    pub anchor: Option<PhaseAnchor>,
}

impl Problem {
    pub fn new(cfg: TrainConfig, config_text: String) -> Result<Self> {
        let data = load_data(&cfg)?;
        let (train, test) = data.split(cfg.data.train_fraction);
        train.check_horizon(cfg.train.horizon)?;
        test.check_horizon(cfg.train.eval_horizon())?;
        let phases = cfg.model.phases;
        let est = estimate(&train, phases);

        let (omega, omega_source) = match (&cfg.estimation.omega, data.tempo_period) {
            (Some(w), _) => (w.clone(), "config"),
            // A person's takes: their mean period over each whole take, not the spectrum of the
            // starts cut from them (15 s starts read three takes 1.4 % fast).
            (None, Some(p)) if phases == 1 => (vec![std::f64::consts::TAU / p], "the takes' mean period"),
            (None, _) if est.hz.len() == phases => {
                (est.hz.iter().map(|f| std::f64::consts::TAU * f).collect(), "estimated")
            }
            (None, _) => bail!(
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
        let rod_length_m = isochron_model::observe::rod_length(&train.observables, &rows, &train.origin)?;
        let spec = NetSpec {
            n_obs: train.n_obs(),
            phases,
            latent_dim: cfg.model.latent_dim,
            hidden: cfg.model.hidden.clone(),
        };
        let anchor = match cfg.train.anchor {
            Some(_) => Some(PhaseAnchor::new(&train, omega[0], &mean, &std).context("train.anchor")?),
            None => None,
        };
        Ok(Self {
            anchor,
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

    /// Holds out `paths` (CSV in the config's columns) instead of the config's split: the
    /// trajectories every evaluation, the final RMSE and the model card then score. The data
    /// must match the training data's observables and Δt.
    pub fn hold_out(&mut self, paths: &[PathBuf]) -> Result<()> {
        let opts = csv_options(&self.cfg.data, Some(self.train.observables.clone()));
        let test = load_csv(paths, &opts).context("cannot load the held-out data")?;
        if (test.dt - self.dt).abs() > 1e-9 * self.dt {
            bail!("{}: Δt = {} s, but the training data's is {} s", test.origin, test.dt, self.dt);
        }
        test.check_horizon(self.cfg.train.eval_horizon())?;
        self.test = test;
        Ok(())
    }
}

/// How the config reads CSV files, for these observables (None: every column but time and id).
fn csv_options(d: &DataConfig, observables: Option<Vec<String>>) -> CsvOptions {
    CsvOptions {
        observables,
        time_column: d.time_column.clone(),
        trajectory_column: d.trajectory_column.clone(),
        dt: d.dt,
    }
}

/// The config's data: a generator run with its seed, CSV files, or recorded takes.
pub fn load_data(cfg: &TrainConfig) -> Result<Dataset> {
    let d = &cfg.data;
    if let Some((system, p)) = d.generated() {
        return Ok(system.generate(p, d.seed.unwrap_or(cfg.seed)));
    }
    let ds = if d.recordings.is_empty() {
        load_csv(&d.csv, &csv_options(d, d.observables.clone())).context("cannot load the demonstrations")?
    } else {
        let opts = crate::takes::TakeOptions {
            dt: d.dt.unwrap_or_default(),
            trim_speed: d.trim_speed.unwrap_or(0.01),
            start_length: d.start_length,
            start_every: d.start_every.or(d.start_length).unwrap_or(1.0),
        };
        crate::takes::load_recordings(&d.recordings, &opts).context("cannot load the takes")?
    };
    if ds.trajectories.len() < 2 {
        bail!("{}: need at least two trajectories (one to train on, one to hold out)", ds.origin);
    }
    Ok(ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lemniscate() -> Problem {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/train/lemniscate.toml");
        let (cfg, text) = TrainConfig::load(&path).expect("the shipped config");
        Problem::new(cfg, text).expect("its problem")
    }

    #[test]
    fn a_held_out_file_replaces_the_split_and_must_match_the_training_data() {
        let mut pb = lemniscate();
        assert_eq!((pb.train.trajectories.len(), pb.test.trajectories.len()), (6, 2));
        let csv = std::fs::read_to_string(pb.cfg.data.csv[0].clone()).expect("the data");
        let dir = tempfile::tempdir().unwrap();
        // One run (trajectory 7), its columns reordered: matched by name.
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let run7: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect::<Vec<_>>()).filter(|r| r[0] == "7").collect();
        let order = [1, 0, 7, 6, 5, 4, 3, 2];
        let write = |name: &str, rows: &[Vec<String>]| {
            let path = dir.path().join(name);
            let mut text = order.iter().map(|&i| header[i]).collect::<Vec<_>>().join(",") + "\n";
            for r in rows {
                text += &(order.iter().map(|&i| r[i].as_str()).collect::<Vec<_>>().join(",") + "\n");
            }
            std::fs::write(&path, text).unwrap();
            path
        };
        let rows: Vec<Vec<String>> = run7.iter().map(|r| r.iter().map(|s| s.to_string()).collect()).collect();
        pb.hold_out(&[write("run7.csv", &rows)]).expect("one held-out run");
        assert_eq!(pb.test.trajectories.len(), 1);
        assert_eq!(pb.test.observables, pb.train.observables);
        // Its first sample in the config's order x, y, z, vx, vy, vz (columns 2–7 of the data).
        let first: Vec<f64> = run7[0][2..8].iter().map(|v| v.parse().unwrap()).collect();
        assert_eq!(pb.test.trajectories[0].data[..6], first[..]);

        // Twice the time step: refused, naming both.
        let slow: Vec<Vec<String>> = rows
            .iter()
            .map(|r| {
                let mut r = r.clone();
                r[1] = format!("{:.6}", 2.0 * r[1].parse::<f64>().unwrap());
                r
            })
            .collect();
        let err = pb.hold_out(&[write("slow.csv", &slow)]).unwrap_err().to_string();
        assert!(err.contains("Δt = 0.1") && err.contains("0.05"), "{err}");
        // Too short for the evaluation's rollout.
        let err = format!("{:#}", pb.hold_out(&[write("short.csv", &rows[..50])]).unwrap_err());
        assert!(err.contains("300"), "{err}");
        assert_eq!(pb.test.trajectories.len(), 1, "a refused file leaves the held-out set as it was");
    }
}
