//! Fits the rhythmic DMP baseline ([`isochron_model::dmp`]) to a training problem's demonstration,
//! with the frequency the trainer estimated, so that both policies see the same data.

use anyhow::{Result, bail};
use isochron_model::dmp::{Dmp, DmpParams};

use crate::data::Dataset;

/// Fits to trajectory `index` of `ds` at frequency `omega` (rad/s; for a torus, the slowest
/// one, whose period spans the whole pattern). The first period is skipped when the
/// trajectory holds two or more, so that the start transient (which a DMP cannot represent)
/// does not bias the weights.
pub fn fit_dmp(ds: &Dataset, index: usize, omega: f64, params: DmpParams) -> Result<Dmp> {
    let Some(t) = ds.trajectories.get(index) else {
        bail!("{}: no trajectory {index} to fit the DMP to", ds.origin);
    };
    let n = ds.n_obs();
    let len = t.len(n);
    let period = (std::f64::consts::TAU / omega / ds.dt).round() as usize;
    let skip = if len >= 2 * period { period } else { 0 };
    let phi0 = omega * ds.dt * skip as f64;
    Ok(Dmp::fit(&ds.observables, &t.data[skip * n..], ds.dt, omega, phi0, params)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Trajectory;

    #[test]
    fn fits_a_two_channel_demo_and_skips_the_transient() {
        let (dt, omega) = (0.02, 1.5);
        // A decaying offset in the first period, then a clean cycle.
        let data: Vec<f64> = (0..600)
            .flat_map(|k| {
                let t = k as f64 * dt;
                [(omega * t).sin() + 2.0 * (-5.0 * t).exp(), (omega * t).cos()]
            })
            .collect();
        let ds = Dataset {
            observables: vec!["a".into(), "b".into()],
            dt,
            trajectories: vec![Trajectory { data }],
            origin: "test".into(),
            tempo_period: None,
        };
        let d = fit_dmp(&ds, 0, omega, DmpParams::default()).unwrap();
        assert!(d.goal[0].abs() < 0.02 && d.goal[1].abs() < 0.02, "goal {:?}", d.goal);
        assert!(fit_dmp(&ds, 3, omega, DmpParams::default()).is_err());
    }
}
