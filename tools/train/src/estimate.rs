//! Characteristic frequencies and the λ range, estimated from the demonstrations as the paper
//! does: frequencies by autocorrelation (cross-checked by the FFT peak), the exponent range from
//! the FFT spectrum.
//!
//! The autocorrelation says which rhythms there are, but where two rhythms mix, its peak at one
//! rhythm's period sits on the slope of the other's and moves: on the baton (bar 0.17 Hz, beat
//! 0.51 Hz) the beat's peak lies at lag 1.86 s, not 1.96 s, which reads 0.538 Hz. Each rhythm is
//! therefore refined to the nearest peak of a finely sampled, Hann-windowed power spectrum of
//! each run past its transient ([`TRANSIENT_SHARE`]), where a sinusoid's peak stays at its own
//! frequency (0.510 Hz there, 0.507 over whole takes: their tempo drifts about the nominal 0.51).

use rustfft::{FftPlanner, num_complex::Complex};

use crate::data::Dataset;

/// What the estimator found. Frequencies in Hz; the λ range in rad/s.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// One frequency per phase from the autocorrelation, slowest first. Empty where the
    /// trajectories are too short to hold a full period.
    pub autocorr_hz: Vec<f64>,
    /// The estimate: each of `autocorr_hz` moved to the highest peak of the fine spectrum within
    /// ±[`REFINE_BAND`] of it (left as it is where the spectrum has no peak there).
    pub hz: Vec<f64>,
    /// The strongest FFT peaks, slowest first.
    pub fft_hz: Vec<f64>,
    /// [λ_min, λ_max], rad/s: from the lowest non-DC frequency with significant spectral
    /// magnitude up to the frequency below which 99 % of the spectral energy lies.
    pub lambda_range: [f64; 2],
}

/// Mean (over trajectories and observables) autocorrelation and power spectrum of the
/// mean-removed signals, each trajectory zero-padded to twice its length.
fn spectra(ds: &Dataset) -> (Vec<f64>, Vec<f64>, usize) {
    let n = ds.n_obs();
    let len = ds.trajectories.iter().map(|t| t.len(n)).min().unwrap_or(0);
    let padded = (2 * len).next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(padded);
    let inv = planner.plan_fft_inverse(padded);
    let mut acf = vec![0.0; len];
    let mut power = vec![0.0; padded / 2 + 1];
    let mut count = 0.0;
    for t in &ds.trajectories {
        for i in 0..n {
            let col: Vec<f64> = t.data.chunks_exact(n).take(len).map(|r| r[i]).collect();
            let mean = col.iter().sum::<f64>() / len as f64;
            let mut buf: Vec<Complex<f64>> = col.iter().map(|v| Complex::new(v - mean, 0.0)).collect();
            buf.resize(padded, Complex::new(0.0, 0.0));
            fwd.process(&mut buf);
            for (p, c) in power.iter_mut().zip(&buf) {
                *p += c.norm_sqr();
            }
            let mut ac: Vec<Complex<f64>> = buf.iter().map(|c| Complex::new(c.norm_sqr(), 0.0)).collect();
            inv.process(&mut ac);
            let zero = ac[0].re;
            if zero > 0.0 {
                // Biased estimator (divide by the full length): long lags are damped, which
                // favours the fundamental period over its multiples.
                for (a, c) in acf.iter_mut().zip(&ac) {
                    *a += c.re / zero;
                }
                count += 1.0;
            }
        }
    }
    if count > 0.0 {
        acf.iter_mut().for_each(|a| *a /= count);
    }
    (acf, power, padded)
}

/// How far (relative) from an autocorrelation rhythm its spectral peak is looked for: wide
/// enough for the autocorrelation's bias (5 % on the baton), narrow enough to exclude the
/// neighbouring harmonics (×2/3, ×3/2 and beyond).
pub const REFINE_BAND: f64 = 0.15;

/// The share of each run that the fine spectrum leaves out at its start: the transient, whose
/// rhythm is not the cycle's. Runs start at rest or at random states, and the spectrum of the
/// whole run puts the cycle's peak where the mix of both lies: Rössler's starts near the
/// unstable focus turn at about 1 rad/s as they spiral out, and over whole runs its peak reads
/// 0.17362 Hz against the cycle's 0.17394 (−0.18 %, 0.16 rad of drift over its 80 s test
/// horizon); past the first quarter 0.17394 (−0.004 %). The lemniscate (from rest, 0.2 Hz):
/// 0.20013 → 0.19995; Stuart–Landau (on its cycle by then) 0.302394 either way.
pub const TRANSIENT_SHARE: f64 = 0.25;

/// Mean power spectrum of the mean-removed, Hann-windowed signals past each run's
/// [`TRANSIENT_SHARE`], zero-padded to at least 16× their length so that a peak is sampled
/// finely; returns it with its bin width (Hz).
fn fine_spectrum(ds: &Dataset) -> (Vec<f64>, f64) {
    let n = ds.n_obs();
    let full = ds.trajectories.iter().map(|t| t.len(n)).min().unwrap_or(0);
    let skip = (TRANSIENT_SHARE * full as f64) as usize;
    let len = full - skip;
    if len < 2 {
        return (Vec::new(), 0.0);
    }
    let padded = (16 * len).next_power_of_two();
    let fwd = FftPlanner::<f64>::new().plan_fft_forward(padded);
    let hann: Vec<f64> =
        (0..len).map(|k| 0.5 - 0.5 * (std::f64::consts::TAU * k as f64 / (len - 1) as f64).cos()).collect();
    let mut power = vec![0.0; padded / 2 + 1];
    let mut buf = vec![Complex::new(0.0, 0.0); padded];
    for t in &ds.trajectories {
        for i in 0..n {
            let col: Vec<f64> = t.data.chunks_exact(n).skip(skip).take(len).map(|r| r[i]).collect();
            let mean = col.iter().sum::<f64>() / len as f64;
            buf.iter_mut().for_each(|c| *c = Complex::new(0.0, 0.0));
            for (b, (v, w)) in buf.iter_mut().zip(col.iter().zip(&hann)) {
                *b = Complex::new((v - mean) * w, 0.0);
            }
            fwd.process(&mut buf);
            for (p, c) in power.iter_mut().zip(&buf) {
                *p += c.norm_sqr();
            }
        }
    }
    (power, 1.0 / (padded as f64 * ds.dt))
}

/// The highest spectral peak within ±[`REFINE_BAND`] of `hz`, placed between bins by a parabola
/// through the log power of its bin and the two beside it; None where the band holds no peak.
fn refine(power: &[f64], df: f64, hz: f64) -> Option<f64> {
    if power.len() < 3 || df <= 0.0 {
        return None;
    }
    let lo = (((1.0 - REFINE_BAND) * hz / df).floor() as usize).max(1);
    let hi = (((1.0 + REFINE_BAND) * hz / df).ceil() as usize).min(power.len() - 2);
    let (i, _) = peaks(power).into_iter().filter(|&(i, _)| i >= lo && i <= hi).max_by(|a, b| a.1.total_cmp(&b.1))?;
    let (a, b, c) = (power[i - 1].max(1e-300).ln(), power[i].ln(), power[i + 1].max(1e-300).ln());
    // The peak of the log power: the minimum of its negative.
    let shift = isochron_model::run_metrics::parabola_min_offset(-a, -b, -c);
    Some((i as f64 + shift) * df)
}

/// Local maxima (index, value) of a sequence, excluding the end points.
fn peaks(v: &[f64]) -> Vec<(usize, f64)> {
    (1..v.len().saturating_sub(1)).filter(|&i| v[i] > v[i - 1] && v[i] >= v[i + 1]).map(|i| (i, v[i])).collect()
}

/// Picks `count` periods (as lags) from autocorrelation peaks: highest first, skipping a peak
/// whose lag is a whole multiple of one already chosen (a harmonic of a faster rhythm).
fn pick_lags(acf: &[f64], count: usize) -> Vec<usize> {
    let first_zero = acf.iter().position(|&a| a < 0.0).unwrap_or(acf.len());
    let mut cands: Vec<(usize, f64)> =
        peaks(acf).into_iter().filter(|&(i, a)| i > first_zero && a > 0.05 && i < acf.len() * 3 / 4).collect();
    cands.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut chosen: Vec<usize> = Vec::new();
    for (lag, _) in cands {
        if chosen.len() == count {
            break;
        }
        let harmonic = chosen.iter().any(|&c| {
            let ratio = lag as f64 / c as f64;
            ratio > 1.5 && (ratio - ratio.round()).abs() < 0.06
        });
        if !harmonic {
            chosen.push(lag);
        }
    }
    chosen.sort_unstable_by(|a, b| b.cmp(a));
    chosen
}

/// Estimates `phases` characteristic frequencies and the λ range from `ds`.
pub fn estimate(ds: &Dataset, phases: usize) -> Estimate {
    let (acf, power, padded) = spectra(ds);
    let df = 1.0 / (padded as f64 * ds.dt);
    let lags = pick_lags(&acf, phases);
    let autocorr_hz: Vec<f64> = lags.iter().map(|&l| 1.0 / (l as f64 * ds.dt)).collect();
    let (fine, fine_df) = fine_spectrum(ds);
    let hz = autocorr_hz.iter().map(|&f| refine(&fine, fine_df, f).unwrap_or(f)).collect();

    let mut fft_peaks: Vec<(usize, f64)> = peaks(&power).into_iter().filter(|&(i, _)| i > 0).collect();
    fft_peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut fft_hz: Vec<f64> = fft_peaks.iter().take(phases).map(|&(i, _)| i as f64 * df).collect();
    fft_hz.sort_by(f64::total_cmp);

    let total: f64 = power[1..].iter().sum();
    let peak = power[1..].iter().cloned().fold(0.0, f64::max);
    let lo_bin = (1..power.len()).find(|&i| power[i] >= 0.01 * peak).unwrap_or(1);
    let mut acc = 0.0;
    let hi_bin = (1..power.len())
        .find(|&i| {
            acc += power[i];
            acc >= 0.99 * total
        })
        .unwrap_or(power.len() - 1);
    let to_rad = |bin: usize| std::f64::consts::TAU * bin as f64 * df;
    Estimate { autocorr_hz, hz, fft_hz, lambda_range: [to_rad(lo_bin), to_rad(hi_bin.max(lo_bin))] }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Trajectory;

    fn signal(f: impl Fn(f64) -> [f64; 2], dt: f64, steps: usize) -> Dataset {
        let data = (0..steps).flat_map(|k| f(k as f64 * dt)).collect();
        Dataset {
            observables: vec!["a".into(), "b".into()],
            dt,
            trajectories: vec![Trajectory { data }],
            origin: "t".into(),
            tempo_period: None,
        }
    }

    #[test]
    fn finds_a_single_rhythm() {
        let tau = std::f64::consts::TAU;
        let ds = signal(|t| [(tau * 0.2 * t).sin(), (2.0 * tau * 0.2 * t).cos()], 0.05, 400);
        let e = estimate(&ds, 1);
        assert_eq!(e.autocorr_hz.len(), 1);
        assert!((e.autocorr_hz[0] - 0.2).abs() < 0.005, "{e:?}");
        assert!((e.hz[0] - 0.2).abs() < 0.001, "{e:?}");
        assert!((e.fft_hz[0] - 0.2).abs() < 0.02 || (e.fft_hz[0] - 0.4).abs() < 0.02, "{e:?}");
        assert!(e.lambda_range[0] <= e.lambda_range[1]);
    }

    #[test]
    fn finds_two_rhythms_of_a_torus() {
        let tau = std::f64::consts::TAU;
        let ds =
            signal(|t| [(tau * 0.17 * t).sin() + 0.6 * (tau * 0.51 * t).sin(), (tau * 0.51 * t).cos()], 0.02, 3000);
        let e = estimate(&ds, 2);
        assert_eq!(e.autocorr_hz.len(), 2, "{e:?}");
        // The autocorrelation finds both rhythms; the beat's peak is pulled off by the bar's.
        assert!((e.autocorr_hz[0] - 0.17).abs() < 0.01, "{e:?}");
        assert!((e.autocorr_hz[1] - 0.51).abs() < 0.02, "{e:?}");
        // The spectrum puts each where it is.
        assert!((e.hz[0] - 0.17).abs() < 0.002, "{e:?}");
        assert!((e.hz[1] - 0.51).abs() < 0.002, "{e:?}");
    }

    #[test]
    fn reads_the_rhythm_of_the_cycle_not_of_the_transient_towards_it() {
        // Rössler's training split (the config's seed): starts near the unstable focus turn at
        // about 1 rad/s as they spiral out to the cycle, whose frequency is 0.1739436 Hz
        // (its period from a tight integration, rtol 1e-11). Over whole runs the peak read
        // 0.17362 Hz.
        let system = crate::systems::System::Rossler;
        let (train, _) = system.generate(system.reference_protocol(), 0).split(0.5);
        let e = estimate(&train, 1);
        assert!((e.hz[0] - 0.1739436).abs() < 2e-5, "{e:?}");
    }

    #[test]
    fn half_a_period_gives_no_autocorrelation_estimate() {
        let ds = signal(|t| [(2.0 * t).cos(), (2.0 * t).sin()], std::f64::consts::PI / 200.0, 100);
        let e = estimate(&ds, 1);
        assert!(e.autocorr_hz.is_empty() && e.hz.is_empty());
    }
}
