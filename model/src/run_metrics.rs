//! Scores of a run against its demonstration: what a user checks after a run.
//!
//! A time-free path distance hides a robot that runs slow (it once hid 36 %), so the scores
//! here are timed: the realised period, the error after one best time shift with the drift of
//! that shift over the run, beside the orbit distance and the peak speed. Used by
//! `isochronctl demo` and by `isochron-experiments`.

/// Upward crossings of `x` through its mean, with hysteresis (the signal must drop below
/// −20 % of its RMS before the next crossing counts), at linearly interpolated times.
pub fn upward_crossings(t: &[f64], x: &[f64]) -> Vec<f64> {
    let n = t.len().min(x.len());
    if n < 3 {
        return Vec::new();
    }
    let mean = x[..n].iter().sum::<f64>() / n as f64;
    let rms = (x[..n].iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let hyst = 0.2 * rms;
    let mut armed = false;
    let mut out = Vec::new();
    for k in 1..n {
        let (a, b) = (x[k - 1] - mean, x[k] - mean);
        if a < -hyst || b < -hyst {
            armed = true;
        }
        if armed && a < 0.0 && b >= 0.0 {
            let f = if b > a { -a / (b - a) } else { 0.0 };
            out.push(t[k - 1] + f * (t[k] - t[k - 1]));
            armed = false;
        }
    }
    out
}

/// The realised period (s) of `x(t)`: the mean spacing of its upward crossings from the first
/// to the last. None with fewer than two crossings.
pub fn realised_period(t: &[f64], x: &[f64]) -> Option<f64> {
    mean_spacing(&upward_crossings(t, x))
}

/// The mean spacing of crossing times from the first to the last (None with fewer than two).
fn mean_spacing(c: &[f64]) -> Option<f64> {
    (c.len() >= 2).then(|| (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64)
}

/// The upward crossings of the first coordinate of `pos(t)` over the samples with t in
/// [from, until).
pub fn crossings_between(t: &[f64], pos: &[[f64; 3]], from: f64, until: f64) -> Vec<f64> {
    let ks: Vec<usize> = (0..t.len().min(pos.len())).filter(|&k| t[k] >= from && t[k] < until).collect();
    let tt: Vec<f64> = ks.iter().map(|&k| t[k]).collect();
    let x: Vec<f64> = ks.iter().map(|&k| pos[k][0]).collect();
    upward_crossings(&tt, &x)
}

/// The realised period (s) of the first coordinate of `pos(t)` over t in [from, until).
pub fn period_between(t: &[f64], pos: &[[f64; 3]], from: f64, until: f64) -> Option<f64> {
    mean_spacing(&crossings_between(t, pos, from, until))
}

/// One period of a demonstrated motion, repeated: ref(t) for any t.
#[derive(Debug, Clone)]
pub struct PeriodicReference {
    /// Samples over one period, every `dt`, starting at phase 0 of the reference.
    samples: Vec<[f64; 3]>,
    dt: f64,
    /// The demonstrated period (s).
    pub period: f64,
}

impl PeriodicReference {
    /// From a demonstration sampled every `dt` (positions): its period from the crossings of
    /// the first coordinate, and one period of samples from `start_s` on.
    pub fn from_demonstration(pos: &[[f64; 3]], dt: f64, start_s: f64) -> Option<Self> {
        let t: Vec<f64> = (0..pos.len()).map(|k| k as f64 * dt).collect();
        let x: Vec<f64> = pos.iter().map(|p| p[0]).collect();
        let period = realised_period(&t, &x)?;
        let k0 = (start_s / dt).round() as usize;
        let len = (period / dt).ceil() as usize + 1;
        if k0 + len > pos.len() {
            return None;
        }
        Some(Self { samples: pos[k0..k0 + len].to_vec(), dt, period })
    }

    /// The same cycle kept at `period` s: a demonstration's shape at another tempo (the mean
    /// of a person's takes, whose tempo drifts from one to the next).
    pub fn retimed(&self, period: f64) -> Self {
        Self { samples: self.samples.clone(), dt: self.dt * period / self.period, period }
    }

    /// The reference at time t (linear interpolation, wrapped onto the period).
    pub fn at(&self, t: f64) -> [f64; 3] {
        let u = t.rem_euclid(self.period) / self.dt;
        let k = (u.floor() as usize).min(self.samples.len() - 2);
        let f = u - k as f64;
        let (a, b) = (self.samples[k], self.samples[k + 1]);
        [0, 1, 2].map(|i| a[i] + f * (b[i] - a[i]))
    }

    /// `to − from` for two time shifts on the circle [0, period): the nearest difference.
    pub fn shift_change(&self, from: f64, to: f64) -> f64 {
        let p = self.period;
        (to - from + 0.5 * p).rem_euclid(p) - 0.5 * p
    }

    /// The closed orbit as a polyline (one period of samples).
    pub fn orbit(&self) -> &[[f64; 3]] {
        &self.samples[..self.samples.len() - 1]
    }
}

fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum()
}

/// RMS of ‖p(t_k) − ref(t_k − shift)‖ over the samples `ks`.
fn shifted_rms(t: &[f64], pos: &[[f64; 3]], ks: &[usize], r: &PeriodicReference, shift: f64) -> f64 {
    let s: f64 = ks.iter().map(|&k| dist2(&pos[k], &r.at(t[k] - shift))).sum();
    (s / ks.len().max(1) as f64).sqrt()
}

/// Where the parabola through (−1, a), (0, b), (1, c) has its minimum, within [−0.5, 0.5]
/// (0 if it is not convex): the sub-sample refinement of a scan whose least sample is b. Every
/// scan for a best shift or lag refines with it.
pub fn parabola_min_offset(a: f64, b: f64, c: f64) -> f64 {
    let den = a - 2.0 * b + c;
    if den > 0.0 { (0.5 * (a - c) / den).clamp(-0.5, 0.5) } else { 0.0 }
}

/// The shift in [0, period) with the least RMS error over `ks`: a scan every `dt/4`, refined by
/// a parabola.
fn best_shift(t: &[f64], pos: &[[f64; 3]], ks: &[usize], r: &PeriodicReference) -> (f64, f64) {
    let step = r.dt / 4.0;
    let n = (r.period / step).round() as usize;
    let cost: Vec<f64> = (0..n).map(|j| shifted_rms(t, pos, ks, r, j as f64 * step).powi(2)).collect();
    let j = (0..n).min_by(|&a, &b| cost[a].total_cmp(&cost[b])).unwrap_or(0);
    let frac = parabola_min_offset(cost[(j + n - 1) % n], cost[j], cost[(j + 1) % n]);
    let shift = (j as f64 + frac) * step;
    (shift, shifted_rms(t, pos, ks, r, shift))
}

/// The time-aligned error of a run against a periodic reference.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Alignment {
    /// The one shift (s) that best aligns the whole run with the reference, and the RMS error
    /// at it (m).
    pub shift_s: f64,
    /// RMS error at that shift, m.
    pub rms_m: f64,
    /// RMS error at that shift over the first and the last third of the run (m).
    pub first_rms_m: f64,
    /// RMS error at that shift over the last third, m.
    pub last_rms_m: f64,
    /// The best shift of the last third minus that of the first (s): how far the run fell
    /// behind (positive) or ran ahead of the reference's tempo. Zero drift: the tempo is kept.
    pub drift_s: f64,
}

/// Scores `pos(t)` for the samples with t in [from, until) against `r`.
pub fn time_aligned(t: &[f64], pos: &[[f64; 3]], r: &PeriodicReference, from: f64, until: f64) -> Option<Alignment> {
    let ks: Vec<usize> = (0..t.len().min(pos.len())).filter(|&k| t[k] >= from && t[k] < until).collect();
    if ks.len() < 6 {
        return None;
    }
    let third = ks.len() / 3;
    let (first, last) = (&ks[..third], &ks[ks.len() - third..]);
    let (shift, rms) = best_shift(t, pos, &ks, r);
    let (s1, _) = best_shift(t, pos, first, r);
    let (s2, _) = best_shift(t, pos, last, r);
    let drift = r.shift_change(s1, s2);
    Some(Alignment {
        shift_s: shift,
        rms_m: rms,
        first_rms_m: shifted_rms(t, pos, first, r, shift),
        last_rms_m: shifted_rms(t, pos, last, r, shift),
        drift_s: drift,
    })
}

/// The period (s) the run keeps against `r`, read from the timing of the whole motion rather
/// than from single crossings (which force noise multiplies): the best time shift of each
/// one-period window of [from, until), the windows half a period apart, unwrapped and fitted by
/// a line of slope s; a run at period p follows r(t·P/p), so that p = P / (1 − s). None with
/// fewer than three windows.
pub fn aligned_period(t: &[f64], pos: &[[f64; 3]], r: &PeriodicReference, from: f64, until: f64) -> Option<f64> {
    let end = t.last().copied().unwrap_or(f64::NEG_INFINITY).min(until);
    let mut points: Vec<(f64, f64)> = Vec::new();
    let mut start = from;
    while start + r.period <= end + 1e-9 {
        let ks: Vec<usize> =
            (0..t.len().min(pos.len())).filter(|&k| t[k] >= start && t[k] < start + r.period).collect();
        if ks.len() < 6 {
            return None;
        }
        let (shift, _) = best_shift(t, pos, &ks, r);
        let unwrapped = match points.last() {
            Some(&(_, prev)) => prev + r.shift_change(prev.rem_euclid(r.period), shift),
            None => shift,
        };
        points.push((start + 0.5 * r.period, unwrapped));
        start += 0.5 * r.period;
    }
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mt, ms) = points.iter().fold((0.0, 0.0), |(a, b), (t, s)| (a + t / n, b + s / n));
    let (num, den) = points.iter().fold((0.0, 0.0), |(a, b), (t, s)| (a + (t - mt) * (s - ms), b + (t - mt).powi(2)));
    let slope = num / den;
    (slope < 1.0).then(|| r.period / (1.0 - slope))
}

/// Distance from `p` to the closed polyline `orbit`.
pub fn distance_to_orbit(p: &[f64; 3], orbit: &[[f64; 3]]) -> f64 {
    let mut best = f64::INFINITY;
    for k in 0..orbit.len() {
        let (a, b) = (orbit[k], orbit[(k + 1) % orbit.len()]);
        let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
        let len2: f64 = ab.iter().map(|v| v * v).sum();
        let s =
            if len2 > 0.0 { (ab.iter().zip(&ap).map(|(x, y)| x * y).sum::<f64>() / len2).clamp(0.0, 1.0) } else { 0.0 };
        best = best.min((0..3).map(|i| (ap[i] - s * ab[i]).powi(2)).sum::<f64>().sqrt());
    }
    best
}

/// RMS distance (m) of `points[k]`, k in `ks`, from the closed polyline `orbit`.
pub fn orbit_rms(points: &[[f64; 3]], ks: &[usize], orbit: &[[f64; 3]]) -> f64 {
    let d2: f64 = ks.iter().map(|&k| distance_to_orbit(&points[k], orbit).powi(2)).sum();
    (d2 / ks.len().max(1) as f64).sqrt()
}

/// The largest distance (m) of `points[k]`, k in `ks`, from the closed polyline `orbit` (0
/// when `ks` is empty): how far a robot strays from its path, e.g. catching up after a cut.
pub fn orbit_max(points: &[[f64; 3]], ks: &[usize], orbit: &[[f64; 3]]) -> f64 {
    ks.iter().map(|&k| distance_to_orbit(&points[k], orbit)).fold(0.0, f64::max)
}

/// RMS angle (rad) between a robot's rod and a demonstrated one: at each sample k of `ks`, the
/// robot's rod runs from `heads[k]` along the unit `axes[k]` for `length` m, and is compared
/// with the take's sample nearest in head and tail together (time-free, like [`orbit_rms`]).
pub fn rod_axis_rms(
    heads: &[[f64; 3]],
    axes: &[[f64; 3]],
    ks: &[usize],
    take_heads: &[[f64; 3]],
    take_tails: &[[f64; 3]],
    length: f64,
) -> f64 {
    let angle = |a: [f64; 3], b: [f64; 3]| {
        let dot: f64 = (0..3).map(|i| a[i] * b[i]).sum();
        let cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
        cross.iter().map(|v| v * v).sum::<f64>().sqrt().atan2(dot)
    };
    let s: f64 = ks
        .iter()
        .map(|&k| {
            let (h, a) = (heads[k], axes[k]);
            let tail = [h[0] + length * a[0], h[1] + length * a[1], h[2] + length * a[2]];
            let near = (0..take_heads.len().min(take_tails.len()))
                .min_by(|&i, &j| {
                    let d = |i: usize| dist2(&h, &take_heads[i]) + dist2(&tail, &take_tails[i]);
                    d(i).total_cmp(&d(j))
                })
                .unwrap_or(0);
            let (th, tt) = (take_heads[near], take_tails[near]);
            angle(a, [tt[0] - th[0], tt[1] - th[1], tt[2] - th[2]]).powi(2)
        })
        .sum();
    (s / ks.len().max(1) as f64).sqrt()
}

/// RMS of ‖a_k − b_k‖ (m) over the samples where both exist.
pub fn rms_distance(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let n = a.len().min(b.len());
    let s: f64 = (0..n).map(|k| dist2(&a[k], &b[k])).sum();
    (s / n.max(1) as f64).sqrt()
}

/// The largest ‖v_k‖ over `ks`.
pub fn peak_speed(vel: &[[f64; 3]], ks: &[usize]) -> f64 {
    ks.iter().map(|&k| vel[k].iter().map(|v| v * v).sum::<f64>().sqrt()).fold(0.0, f64::max)
}

/// The largest joint speed |q̇ᵢ| over the samples `ks` (rad/s): what a joint-speed bound is
/// checked against.
pub fn peak_joint_speed(qd: &[[f64; 6]], ks: &[usize]) -> f64 {
    ks.iter().flat_map(|&k| qd[k].iter()).map(|v| v.abs()).fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rod_axis_error_is_the_angle_to_the_nearest_demonstrated_rod() {
        // A take of a vertical rod moving along x; the robot's rod at x = 0.5 tilted by 0.1 rad
        // (its head on the take's path): its nearest sample is the one under it.
        let heads: Vec<[f64; 3]> = (0..11).map(|i| [0.1 * i as f64, 0.0, 1.0]).collect();
        let tails: Vec<[f64; 3]> = heads.iter().map(|h| [h[0], 0.0, 0.65]).collect();
        let tilt = [0.1f64.sin(), 0.0, -0.1f64.cos()];
        let e = rod_axis_rms(&[[0.5, 0.0, 1.0]], &[tilt], &[0], &heads, &tails, 0.35);
        assert!((e - 0.1).abs() < 1e-12, "{e}");
        let e = rod_axis_rms(&[[0.5, 0.0, 1.0]], &[[0.0, 0.0, -1.0]], &[0], &heads, &tails, 0.35);
        assert!(e.abs() < 1e-12, "{e}");
    }

    fn figure_eight(t: f64, period: f64) -> [f64; 3] {
        let w = std::f64::consts::TAU / period;
        [0.1 * (w * t).sin(), 0.5 + 0.05 * (2.0 * w * t).sin(), 0.4]
    }

    #[test]
    fn the_period_comes_from_the_crossings() {
        let t: Vec<f64> = (0..3000).map(|k| k as f64 * 0.02).collect();
        let x: Vec<f64> = t.iter().map(|&t| figure_eight(t, 5.05)[0] + 1e-3 * (37.0 * t).sin()).collect();
        let p = realised_period(&t, &x).unwrap();
        assert!((p - 5.05).abs() < 3e-3, "{p}");
        assert!(realised_period(&t[..100], &x[..100]).is_none(), "2 s hold less than two crossings");
    }

    #[test]
    fn the_aligned_period_reads_a_run_s_tempo_through_noise_that_breaks_the_crossings() {
        let demo: Vec<[f64; 3]> = (0..400).map(|k| figure_eight(k as f64 * 0.05, 5.0)).collect();
        let r = PeriodicReference::from_demonstration(&demo, 0.05, 5.0).unwrap();
        let t: Vec<f64> = (0..1500).map(|k| k as f64 * 0.02).collect();
        // Noise of 30 % of the amplitude at the control rate, deterministic.
        let noisy = |period: f64| -> Vec<[f64; 3]> {
            t.iter()
                .enumerate()
                .map(|(k, &t)| {
                    let p = figure_eight(t + 0.7, period);
                    let e = 0.03 * ((k as f64 * 12.9898).sin() * 43758.5453).fract();
                    [p[0] + e, p[1] - e, p[2]]
                })
                .collect()
        };
        for period in [5.0, 3.75, 6.25, 5.025] {
            let pos = noisy(period);
            let p = aligned_period(&t, &pos, &r, 0.0, 30.0).unwrap();
            // Within 0.3 % at 25 % off (one window then holds 0.8 or 1.25 of the run's cycles),
            // 0.1 % within 0.5 % of the reference's period.
            let tolerance = if (period / 5.0 - 1.0).abs() < 0.01 { 1e-3 } else { 3e-3 };
            assert!((p / period - 1.0).abs() < tolerance, "period {period}: read {p}");
            let crossings = period_between(&t, &pos, 0.0, 30.0).unwrap();
            assert!((crossings / period - 1.0).abs() > 0.02, "the crossings read {crossings} for {period}");
        }
        assert_eq!(aligned_period(&t, &noisy(5.0), &r, 0.0, 9.0), None, "under three windows");
    }

    #[test]
    fn alignment_finds_the_shift_and_the_drift_of_a_slow_run() {
        let demo: Vec<[f64; 3]> = (0..400).map(|k| figure_eight(k as f64 * 0.05, 5.0)).collect();
        let r = PeriodicReference::from_demonstration(&demo, 0.05, 5.0).unwrap();
        assert!((r.period - 5.0).abs() < 1e-6);
        let t: Vec<f64> = (0..3000).map(|k| k as f64 * 0.02).collect();
        // In tempo, 0.3 s behind: shift 0.3, no drift, no error.
        let late: Vec<[f64; 3]> = t.iter().map(|&t| figure_eight(t - 0.3, 5.0)).collect();
        let a = time_aligned(&t, &late, &r, 0.0, 60.0).unwrap();
        assert!((a.shift_s - 0.3).abs() < 2e-3 && a.drift_s.abs() < 2e-3 && a.rms_m < 1e-3, "{a:?}");
        // 1 % slow: over the 40 s between the thirds' centres it falls 0.4 s behind.
        let slow: Vec<[f64; 3]> = t.iter().map(|&t| figure_eight(t, 5.05)).collect();
        let a = time_aligned(&t, &slow, &r, 0.0, 60.0).unwrap();
        assert!((a.drift_s - 0.396).abs() < 0.03, "{a:?}");
    }

    #[test]
    fn orbit_distance_is_the_distance_to_the_nearest_segment() {
        let square = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
        assert!((distance_to_orbit(&[0.5, 0.2, 0.0], &square) - 0.2).abs() < 1e-12);
        assert!((distance_to_orbit(&[0.5, 0.5, 0.3], &square) - (0.25f64 + 0.09).sqrt()).abs() < 1e-12);
        let points = [[0.5, 0.2, 0.0], [0.5, 0.5, 0.3], [0.0, 0.0, 0.0]];
        assert!((orbit_max(&points, &[0, 2], &square) - 0.2).abs() < 1e-12);
        assert!((orbit_max(&points, &[0, 1, 2], &square) - (0.25f64 + 0.09).sqrt()).abs() < 1e-12);
        assert_eq!(orbit_max(&points, &[], &square), 0.0);
        assert!((rms_distance(&[[0.0; 3], [3.0, 4.0, 0.0]], &[[0.0; 3], [0.0; 3]]) - (12.5f64).sqrt()).abs() < 1e-12);
        assert!((peak_speed(&[[3.0, 4.0, 0.0], [1.0, 0.0, 0.0]], &[0, 1]) - 5.0).abs() < 1e-12);
    }
}
