//! Demonstrations taken on the robot, one take per file: isochron recordings (`isochronctl
//! teach`, `record`) and ROS 2 bags in MCAP (`ros2 bag record -s mcap /joint_states`, or
//! `isochronctl export --ros2`). Each take becomes a trajectory of the tool's position and
//! velocity (observables x, y, z, vx, vy, vz, world frame, m and m/s) on the robot's own clock
//! (a recording's `sim_time`: the simulator's time, or a real UR's RTDE timestamp; a bag's
//! header stamps), resampled to Δt by linear interpolation, with the rest before and after the
//! motion trimmed, and optionally split into starts: the transient losses need trajectories
//! that begin all over the cycle. A bag's joints become the tool's motion by the UR5e's forward
//! kinematics, the function the simulator reports its tool with.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use crate::data::{Dataset, Trajectory};

/// The observables of a take.
pub const OBSERVABLES: [&str; 6] = ["x", "y", "z", "vx", "vy", "vz"];

/// How takes become trajectories (`[data]` of the training config).
#[derive(Debug, Clone, PartialEq)]
pub struct TakeOptions {
    /// The Δt to resample to, s.
    pub dt: f64,
    /// The rest trimmed: samples before the tool first moves faster than this, and after it
    /// last does, m/s.
    pub trim_speed: f64,
    /// Split each take into starts this long (s), one every `start_every` s; None: the whole
    /// take is one trajectory.
    pub start_length: Option<f64>,
    pub start_every: f64,
}

/// One take: times (s) and rows of [`OBSERVABLES`], as recorded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RawTake {
    pub t: Vec<f64>,
    pub rows: Vec<[f64; 6]>,
}

impl RawTake {
    /// The robot states of an isochron recording, in order, repeats and reordering dropped.
    pub fn from_recording(path: &std::path::Path) -> Result<Self> {
        let rec = isochron_record::Recording::read(path)?;
        let mut take = RawTake::default();
        for s in rec.states() {
            let s = &s.msg;
            if take.t.last().is_some_and(|&last| s.sim_time <= last) {
                continue;
            }
            take.t.push(s.sim_time);
            take.rows.push([s.tool_pos[0], s.tool_pos[1], s.tool_pos[2], s.tool_vel[0], s.tool_vel[1], s.tool_vel[2]]);
        }
        if take.t.len() < 2 {
            bail!("{}: fewer than two robot states", path.display());
        }
        Ok(take)
    }

    /// The `/joint_states` of a ROS 2 bag, in order, repeats and reordering dropped: the tool's
    /// position and velocity by forward kinematics (velocities by central differences where the
    /// bag has none), on the stamps' clock from the first.
    pub fn from_ros2_bag(path: &std::path::Path) -> Result<Self> {
        let samples = isochron_record::ros2::read_joint_states(path)?;
        let mut kept: Vec<isochron_record::ros2::JointSample> = Vec::with_capacity(samples.len());
        for s in samples {
            if kept.last().is_none_or(|last| s.stamp_ns > last.stamp_ns) {
                kept.push(s);
            }
        }
        if kept.len() < 2 {
            bail!("{}: fewer than two joint states", path.display());
        }
        let t0 = kept[0].stamp_ns;
        let t: Vec<f64> = kept.iter().map(|s| (s.stamp_ns - t0) as f64 * 1e-9).collect();
        let mut take = RawTake::default();
        for (k, s) in kept.iter().enumerate() {
            let qd = s.qd.unwrap_or_else(|| {
                let (a, b) = (k.saturating_sub(1), (k + 1).min(kept.len() - 1));
                std::array::from_fn(|j| (kept[b].q[j] - kept[a].q[j]) / (t[b] - t[a]))
            });
            let (p, _, v) = ur5e::kinematics::tool_motion(&s.q.into(), &qd.into());
            take.t.push(t[k]);
            take.rows.push([p[0], p[1], p[2], v[0], v[1], v[2]]);
        }
        Ok(take)
    }

    /// An isochron recording or a ROS 2 bag, whichever `path` is.
    pub fn read(path: &std::path::Path) -> Result<Self> {
        if path.is_dir() {
            return Self::from_ros2_bag(path);
        }
        Self::from_recording(path).or_else(|as_recording| {
            Self::from_ros2_bag(path).map_err(|as_bag| {
                anyhow::anyhow!(
                    "{}: neither an isochron recording ({as_recording:#}) nor a ROS 2 bag ({as_bag:#})",
                    path.display()
                )
            })
        })
    }

    /// Trimmed of the rest before and after, resampled every `dt` from the first moving sample.
    fn trimmed_and_resampled(&self, opts: &TakeOptions) -> Option<Vec<[f64; 6]>> {
        let moving = |r: &[f64; 6]| (r[3] * r[3] + r[4] * r[4] + r[5] * r[5]).sqrt() > opts.trim_speed;
        let first = self.rows.iter().position(moving)?;
        let last = self.rows.iter().rposition(moving)?;
        let (t0, t1) = (self.t[first], self.t[last]);
        let n = ((t1 - t0) / opts.dt).floor() as usize + 1;
        let mut out = Vec::with_capacity(n);
        let mut k = first;
        for i in 0..n {
            let t = t0 + i as f64 * opts.dt;
            while k + 1 < self.t.len() && self.t[k + 1] < t {
                k += 1;
            }
            let (a, b) = (k, (k + 1).min(self.t.len() - 1));
            let w = if b > a { ((t - self.t[a]) / (self.t[b] - self.t[a])).clamp(0.0, 1.0) } else { 0.0 };
            out.push(std::array::from_fn(|c| self.rows[a][c] + w * (self.rows[b][c] - self.rows[a][c])));
        }
        Some(out)
    }
}

/// The takes as one dataset: each take trimmed, resampled and split, in file order; its tempo
/// the takes' mean period (from the upward crossings of x over each whole take).
pub fn dataset(takes: &[(String, RawTake)], opts: &TakeOptions) -> Result<Dataset> {
    let mut trajectories = Vec::new();
    let mut periods = Vec::new();
    for (name, take) in takes {
        let rows = take
            .trimmed_and_resampled(opts)
            .with_context(|| format!("{name}: the tool never moves faster than {} m/s", opts.trim_speed))?;
        let t: Vec<f64> = (0..rows.len()).map(|k| k as f64 * opts.dt).collect();
        let x: Vec<f64> = rows.iter().map(|r| r[0]).collect();
        periods.extend(isochron_model::run_metrics::realised_period(&t, &x));
        let windows: Vec<&[[f64; 6]]> = match opts.start_length {
            None => vec![&rows[..]],
            Some(len) => {
                let (len, every) =
                    ((len / opts.dt).round() as usize, ((opts.start_every / opts.dt).round() as usize).max(1));
                if rows.len() < len {
                    bail!(
                        "{name}: {:.1} s of motion, shorter than a start ({:.1} s)",
                        rows.len() as f64 * opts.dt,
                        len as f64 * opts.dt
                    );
                }
                (0..=rows.len() - len).step_by(every).map(|s| &rows[s..s + len]).collect()
            }
        };
        trajectories.extend(windows.into_iter().map(|w| Trajectory { data: w.iter().flatten().copied().collect() }));
    }
    Ok(Dataset {
        observables: OBSERVABLES.iter().map(|s| s.to_string()).collect(),
        dt: opts.dt,
        trajectories,
        origin: takes.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", "),
        tempo_period: (!periods.is_empty()).then(|| periods.iter().sum::<f64>() / periods.len() as f64),
    })
}

/// Reads the recordings and bags at `paths` as takes ([`dataset`]).
pub fn load_recordings(paths: &[PathBuf], opts: &TakeOptions) -> Result<Dataset> {
    let takes = paths.iter().map(|p| Ok((p.display().to_string(), RawTake::read(p)?))).collect::<Result<Vec<_>>>()?;
    dataset(&takes, opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A take at 500 Hz: 1 s at rest, then x = sin t for `moving` s, then 1 s at rest.
    fn take(moving: f64) -> RawTake {
        let mut t = RawTake::default();
        for k in 0..((moving + 2.0) * 500.0) as usize {
            let s = k as f64 / 500.0;
            let m = (s - 1.0).clamp(0.0, moving);
            let v = if (1.0..1.0 + moving).contains(&s) { m.cos() } else { 0.0 };
            t.t.push(s);
            t.rows.push([m.sin(), 0.0, 0.0, v, 0.0, 0.0]);
        }
        t
    }

    #[test]
    fn a_take_is_trimmed_of_its_rest_resampled_and_split_into_starts() {
        let opts = TakeOptions { dt: 0.05, trim_speed: 0.01, start_length: None, start_every: 1.0 };
        let ds = dataset(&[("a".into(), take(10.0))], &opts).unwrap();
        assert_eq!(ds.trajectories.len(), 1);
        let rows: Vec<&[f64]> = ds.trajectories[0].data.chunks_exact(6).collect();
        // The motion from its first sample, every 50 ms, interpolated between the 2 ms samples.
        assert!((rows.len() as i64 - 200).abs() <= 1, "{}", rows.len());
        for (i, r) in rows.iter().enumerate() {
            let s = i as f64 * 0.05;
            assert!((r[0] - s.sin()).abs() < 1e-5 && (r[3] - s.cos()).abs() < 1e-5, "{i}: {r:?}");
        }
        let split = TakeOptions { start_length: Some(4.0), start_every: 2.0, ..opts };
        let ds = dataset(&[("a".into(), take(10.0)), ("b".into(), take(6.0))], &split).unwrap();
        // 10 s: starts at 0, 2, 4, 6 s; 6 s: at 0 and 2 s.
        assert_eq!(ds.trajectories.len(), 6);
        assert!(ds.trajectories.iter().all(|t| t.len(6) == 80));
        let short = TakeOptions { start_length: Some(8.0), ..split };
        let err = dataset(&[("b".into(), take(6.0))], &short).unwrap_err().to_string();
        assert!(err.contains("b: 6.0 s of motion, shorter than a start (8.0 s)"), "{err}");
        let mut still = take(0.0);
        still.rows.iter_mut().for_each(|r| r[3] = 0.001);
        let err = dataset(&[("c".into(), still)], &opts).unwrap_err().to_string();
        assert!(err.contains("never moves faster than 0.01 m/s"), "{err}");
    }
}
