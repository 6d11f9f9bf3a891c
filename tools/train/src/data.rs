//! Demonstrations: a set of trajectories of named observables sampled at a fixed Δt, read from
//! CSV or produced by [`crate::systems`]. Bad data is refused with the file and line at fault.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum DataError {
    #[error("{file}: {source}")]
    Csv { file: String, source: csv::Error },
    #[error("{file}: no column named '{column}' (the header has: {header})")]
    MissingColumn { file: String, column: String, header: String },
    #[error("{file}:{line}: column '{column}' holds '{value}', which is not a finite number")]
    NotFinite { file: String, line: u64, column: String, value: String },
    #[error("{file}:{line}: time step {got} s differs from the file's Δt {expected} s (uneven sampling)")]
    UnevenDt { file: String, line: u64, got: f64, expected: f64 },
    #[error("{file}: Δt {got} s differs from {expected} s of the other files")]
    DtMismatch { file: String, got: f64, expected: f64 },
    #[error("{file}: no Δt: give a time column or `dt` in the config")]
    NoDt { file: String },
    #[error("{file}: header differs from the first file's observables {expected:?}")]
    Observables { file: String, expected: Vec<String> },
    #[error("{origin}: trajectory {index} has {len} samples, shorter than the horizon {horizon}")]
    TooShort { origin: String, index: usize, len: usize, horizon: usize },
    #[error("{0}")]
    Empty(String),
}

/// One trajectory, row-major [T, n_obs].
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub data: Vec<f64>,
}

impl Trajectory {
    pub fn len(&self, n_obs: usize) -> usize {
        self.data.len() / n_obs
    }
}

/// A set of trajectories of the same observables at the same Δt.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub observables: Vec<String>,
    pub dt: f64,
    pub trajectories: Vec<Trajectory>,
    /// Where the data came from (files or generator), for error messages.
    pub origin: String,
    /// The tempo the runs demonstrate, s, where it is not each run's own: the mean period of a
    /// person's takes ([`crate::takes`]), whose tempo drifts from one to the next. None: each
    /// run shows its tempo itself.
    pub tempo_period: Option<f64>,
}

/// How to read CSV demonstrations.
#[derive(Debug, Clone, Default)]
pub struct CsvOptions {
    /// Observable columns to use; all columns but time and trajectory id when `None`.
    pub observables: Option<Vec<String>>,
    /// A time column (seconds) from which Δt is taken and checked.
    pub time_column: Option<String>,
    /// A column identifying trajectories within a file; otherwise one file is one trajectory.
    pub trajectory_column: Option<String>,
    /// Δt when there is no time column.
    pub dt: Option<f64>,
}

impl Dataset {
    pub fn n_obs(&self) -> usize {
        self.observables.len()
    }

    /// Splits into (first half, second half) of the trajectories, the reference protocol.
    pub fn split(&self, train_fraction: f64) -> (Dataset, Dataset) {
        let n_train = ((self.trajectories.len() as f64) * train_fraction).round() as usize;
        let n_train = n_train.clamp(1, self.trajectories.len().saturating_sub(1).max(1));
        let part = |t: &[Trajectory], what: &str| Dataset {
            observables: self.observables.clone(),
            dt: self.dt,
            trajectories: t.to_vec(),
            origin: format!("{} ({what})", self.origin),
            tempo_period: self.tempo_period,
        };
        let (a, b) = self.trajectories.split_at(n_train);
        (part(a, "train"), part(b, "test"))
    }

    /// Every trajectory must hold at least `horizon` samples.
    pub fn check_horizon(&self, horizon: usize) -> Result<(), DataError> {
        if self.trajectories.is_empty() {
            return Err(DataError::Empty(format!("{}: no trajectories", self.origin)));
        }
        let n = self.n_obs();
        for (index, t) in self.trajectories.iter().enumerate() {
            if t.len(n) < horizon {
                return Err(DataError::TooShort { origin: self.origin.clone(), index, len: t.len(n), horizon });
            }
        }
        Ok(())
    }

    /// SHA-256 of the observables' names, Δt and every sample (f64 little-endian).
    pub fn hash(&self) -> String {
        let mut h = Sha256::new();
        for name in &self.observables {
            h.update(name.as_bytes());
            h.update([0]);
        }
        h.update(self.dt.to_le_bytes());
        for t in &self.trajectories {
            h.update((t.data.len() as u64).to_le_bytes());
            for v in &t.data {
                h.update(v.to_le_bytes());
            }
        }
        h.finalize().iter().map(|b| format!("{b:02x}")).collect()
    }

    /// Per-observable mean and standard deviation over every sample.
    pub fn moments(&self) -> (Vec<f64>, Vec<f64>) {
        let n = self.n_obs();
        let mut sum = vec![0.0; n];
        let mut sq = vec![0.0; n];
        let mut count = 0usize;
        for t in &self.trajectories {
            for row in t.data.chunks_exact(n) {
                for i in 0..n {
                    sum[i] += row[i];
                    sq[i] += row[i] * row[i];
                }
                count += 1;
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / count as f64).collect();
        let std = sq.iter().zip(&mean).map(|(s, m)| (s / count as f64 - m * m).max(0.0).sqrt().max(1e-9)).collect();
        (mean, std)
    }

    /// Writes the dataset as CSV with `trajectory` and `t` columns (the format [`load_csv`] reads).
    pub fn write_csv(&self, path: &Path) -> Result<(), csv::Error> {
        let mut w = csv::Writer::from_path(path)?;
        let mut header = vec!["trajectory".to_string(), "t".to_string()];
        header.extend(self.observables.iter().cloned());
        w.write_record(&header)?;
        let n = self.n_obs();
        for (i, t) in self.trajectories.iter().enumerate() {
            for (k, row) in t.data.chunks_exact(n).enumerate() {
                let mut rec = vec![i.to_string(), format!("{}", k as f64 * self.dt)];
                rec.extend(row.iter().map(|v| format!("{v}")));
                w.write_record(&rec)?;
            }
        }
        w.flush()?;
        Ok(())
    }
}

/// Reads demonstrations from CSV files (a header naming the columns, one row per sample).
pub fn load_csv(paths: &[PathBuf], opts: &CsvOptions) -> Result<Dataset, DataError> {
    if paths.is_empty() {
        return Err(DataError::Empty("no CSV files given".into()));
    }
    let mut observables: Option<Vec<String>> = None;
    let mut dt: Option<f64> = opts.dt;
    let mut trajectories = Vec::new();
    for path in paths {
        let file = path.display().to_string();
        let (names, file_dt, trajs) = read_one(path, opts, &file)?;
        match &observables {
            None => observables = Some(names),
            Some(expected) if *expected != names => {
                return Err(DataError::Observables { file, expected: expected.clone() });
            }
            _ => {}
        }
        match (dt, file_dt) {
            (None, Some(d)) => dt = Some(d),
            (Some(expected), Some(got)) if (got - expected).abs() > 1e-6 * expected.abs() => {
                return Err(DataError::DtMismatch { file, got, expected });
            }
            (None, None) => return Err(DataError::NoDt { file }),
            _ => {}
        }
        trajectories.extend(trajs);
    }
    let origin = paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ");
    Ok(Dataset {
        observables: observables.unwrap_or_default(),
        dt: dt.unwrap_or(0.0),
        trajectories,
        origin,
        tempo_period: None,
    })
}

type FileContents = (Vec<String>, Option<f64>, Vec<Trajectory>);

fn read_one(path: &Path, opts: &CsvOptions, file: &str) -> Result<FileContents, DataError> {
    let csv_err = |source| DataError::Csv { file: file.to_string(), source };
    let mut rdr = csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(path).map_err(csv_err)?;
    let header: Vec<String> = rdr.headers().map_err(csv_err)?.iter().map(str::to_string).collect();
    let find = |column: &str| {
        header.iter().position(|h| h == column).ok_or_else(|| DataError::MissingColumn {
            file: file.to_string(),
            column: column.to_string(),
            header: header.join(", "),
        })
    };
    let time_ix = opts.time_column.as_deref().map(find).transpose()?;
    let traj_ix = opts.trajectory_column.as_deref().map(find).transpose()?;
    let names: Vec<String> = match &opts.observables {
        Some(names) => names.clone(),
        None => header
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i) != time_ix && Some(*i) != traj_ix)
            .map(|(_, h)| h.clone())
            .collect(),
    };
    let obs_ix: Vec<usize> = names.iter().map(|n| find(n)).collect::<Result<_, _>>()?;

    // Trajectories in order of first appearance; each keeps its samples and times.
    let mut order: Vec<String> = Vec::new();
    let mut rows: BTreeMap<String, (Vec<f64>, Vec<(u64, f64)>)> = BTreeMap::new();
    for rec in rdr.records() {
        let rec = rec.map_err(csv_err)?;
        let line = rec.position().map(|p| p.line()).unwrap_or(0);
        let number = |ix: usize| -> Result<f64, DataError> {
            let raw = rec.get(ix).unwrap_or("");
            match raw.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(DataError::NotFinite {
                    file: file.to_string(),
                    line,
                    column: header[ix].clone(),
                    value: raw.to_string(),
                }),
            }
        };
        let key = traj_ix.map(|i| rec.get(i).unwrap_or("").to_string()).unwrap_or_default();
        if !rows.contains_key(&key) {
            order.push(key.clone());
        }
        let entry = rows.entry(key).or_default();
        for &i in &obs_ix {
            entry.0.push(number(i)?);
        }
        if let Some(ti) = time_ix {
            entry.1.push((line, number(ti)?));
        }
    }
    let mut file_dt = None;
    let mut trajectories = Vec::new();
    for key in order {
        let (data, times) = rows.remove(&key).expect("key recorded");
        if times.len() >= 2 {
            let expected = times[1].1 - times[0].1;
            if !(expected > 0.0) {
                return Err(DataError::UnevenDt {
                    file: file.to_string(),
                    line: times[1].0,
                    got: expected,
                    expected: f64::NAN,
                });
            }
            for w in times.windows(2) {
                let got = w[1].1 - w[0].1;
                if (got - expected).abs() > 1e-3 * expected {
                    return Err(DataError::UnevenDt { file: file.to_string(), line: w[1].0, got, expected });
                }
            }
            file_dt.get_or_insert(expected);
        }
        trajectories.push(Trajectory { data });
    }
    Ok((names, file_dt, trajectories))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::File::create(&p).unwrap().write_all(text.as_bytes()).unwrap();
        p
    }

    fn opts() -> CsvOptions {
        CsvOptions { time_column: Some("t".into()), trajectory_column: Some("trajectory".into()), ..Default::default() }
    }

    #[test]
    fn round_trip_through_csv() {
        let dir = tempfile::tempdir().unwrap();
        let ds = Dataset {
            observables: vec!["a".into(), "b".into()],
            dt: 0.05,
            trajectories: vec![
                Trajectory { data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] },
                Trajectory { data: vec![0.5, -1.0, 0.25, 1e-3] },
            ],
            origin: "mem".into(),
            tempo_period: None,
        };
        let p = dir.path().join("d.csv");
        ds.write_csv(&p).unwrap();
        let back = load_csv(&[p], &opts()).unwrap();
        assert_eq!(back.observables, ds.observables);
        assert!((back.dt - 0.05).abs() < 1e-12);
        assert_eq!(back.trajectories, ds.trajectories);
    }

    #[test]
    fn bad_files_name_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let cases = [
            ("nan.csv", "trajectory,t,a\n0,0,1\n0,0.1,NaN\n", "nan.csv:3: column 'a' holds 'NaN'"),
            ("ragged.csv", "trajectory,t,a\n0,0,1\n0,0.1\n", "ragged.csv"),
            ("uneven.csv", "trajectory,t,a\n0,0,1\n0,0.1,2\n0,0.3,3\n", "uneven.csv:4: time step"),
            ("text.csv", "trajectory,t,a\n0,0,1\n0,0.1,abc\n", "holds 'abc'"),
        ];
        for (name, text, want) in cases {
            let p = write(dir.path(), name, text);
            let err = load_csv(&[p], &opts()).unwrap_err().to_string();
            assert!(err.contains(want), "{name}: {err}");
        }
        let p = write(dir.path(), "missing.csv", "trajectory,t,a\n0,0,1\n");
        let o = CsvOptions { observables: Some(vec!["b".into()]), ..opts() };
        let err = load_csv(&[p], &o).unwrap_err().to_string();
        assert!(err.contains("no column named 'b'") && err.contains("trajectory, t, a"), "{err}");
    }

    #[test]
    fn short_trajectories_are_refused() {
        let ds = Dataset {
            observables: vec!["a".into()],
            dt: 0.1,
            trajectories: vec![Trajectory { data: vec![0.0; 10] }],
            origin: "demo.csv".into(),
            tempo_period: None,
        };
        let err = ds.check_horizon(20).unwrap_err().to_string();
        assert!(err.contains("demo.csv") && err.contains("10 samples"), "{err}");
        assert!(ds.check_horizon(10).is_ok());
    }

    #[test]
    fn no_dt_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(dir.path(), "nodt.csv", "a\n1\n2\n");
        let err = load_csv(&[p], &CsvOptions::default()).unwrap_err().to_string();
        assert!(err.contains("no Δt"), "{err}");
    }
}
