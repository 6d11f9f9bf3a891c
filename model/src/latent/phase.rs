//! Phase arithmetic on the circle, with the convention that wrapped phases lie in (−π, π].

use std::f64::consts::{PI, TAU};

/// Wraps an angle into (−π, π].
pub fn wrap(angle: f64) -> f64 {
    // rem_euclid gives [0, 2π); shift so that exactly −π maps to +π.
    let a = (angle + PI).rem_euclid(TAU) - PI;
    if a <= -PI { a + TAU } else { a }
}

/// Wraps an angle into (−period/2, period/2]: for a decoder whose features cos(s′φ), sin(s′φ)
/// repeat every 2π/s′, wrapping with that period changes nothing it computes.
pub fn wrap_period(angle: f64, period: f64) -> f64 {
    let half = period / 2.0;
    let a = (angle + half).rem_euclid(period) - half;
    if a <= -half { a + period } else { a }
}

/// Shortest signed angle from `from` to `to`, in (−π, π].
pub fn shortest(from: f64, to: f64) -> f64 {
    wrap(to - from)
}

/// RMS of angles about their circular mean (rad): each taken as the shortest angle from the
/// mean, so that values on both sides of ±π count as close. 0 for an empty slice.
pub fn swing_about_circular_mean(angles: &[f64]) -> f64 {
    if angles.is_empty() {
        return 0.0;
    }
    let (s, c) = angles.iter().fold((0.0, 0.0), |(s, c), a| (s + a.sin(), c + a.cos()));
    let mean = s.atan2(c);
    (angles.iter().map(|a| shortest(mean, *a).powi(2)).sum::<f64>() / angles.len() as f64).sqrt()
}

/// A model's phase cycle. The decoder's features cos(s′φ), sin(s′φ) repeat every 2π/s′ of
/// latent phase; the encoder emits s·atan2, which repeats every 2π·s. Training brings s·s′
/// near 1 but not to it, and s′ absorbs the error of the estimated ω (the decoded motion runs
/// at s′ω). Comparing z with h on a plain 2π circle then drifts by 2π(1/s′ − 1) per cycle,
/// 4 mrad per cycle at s′ = 0.99933, which the feedback turns into lost tempo (0.5 %). On the
/// cycle's own angle, s′z against h/s, both advance exactly 2π per cycle of the motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cycle {
    /// The encoder's phase scale s.
    pub s_enc: f64,
    /// The decoder's phase scale s′.
    pub s_dec: f64,
}

impl Cycle {
    /// Scales of exactly 1: latent phase and cycle angle coincide.
    pub const UNIT: Cycle = Cycle { s_enc: 1.0, s_dec: 1.0 };

    /// The angle on the cycle (the decoder's) of latent phase `z`.
    pub fn angle(&self, z: f64) -> f64 {
        self.s_dec * z
    }

    /// Latent phase per cycle, 2π/s′.
    pub fn period(&self) -> f64 {
        TAU / self.s_dec
    }

    /// The shortest residual, in latent phase, from latent phase `z` to encoded phase `h`,
    /// compared on the cycle's angle: a motion decoded at z and encoded back gives 0 on every
    /// cycle, not a residual that grows by 2π(1/s′ − 1) per cycle.
    pub fn residual(&self, z: f64, h: f64) -> f64 {
        shortest(self.s_dec * z, h / self.s_enc) / self.s_dec
    }
}

/// Unwraps a sequence of angles in place: whenever consecutive samples jump by more than half a
/// `period`, whole periods are added so that the sequence becomes continuous. `period` is 2π
/// for a plain angle (and 2π·s for a phase head scaled by s).
pub fn unwrap_in_place(angles: &mut [f64], period: f64) {
    let mut offset = 0.0;
    for k in 1..angles.len() {
        let raw_prev = angles[k - 1] - offset;
        let jump = angles[k] - raw_prev;
        offset += -period * (jump / period).round();
        angles[k] += offset;
    }
}

/// The offsets (multiples of `period`) that [`unwrap_in_place`] would add to each sample,
/// without touching the input. Used by the trainer, where the offsets are constants of the
/// graph (their gradient is zero).
pub fn unwrap_offsets(angles: &[f64], period: f64) -> Vec<f64> {
    let mut out = vec![0.0; angles.len()];
    let mut offset = 0.0;
    for k in 1..angles.len() {
        let jump = angles[k] - angles[k - 1];
        offset -= period * (jump / period).round();
        out[k] = offset;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_swing_about_the_circular_mean_counts_both_sides_of_pi_as_close() {
        // ±0.1 about π: 0.1 RMS, where a plain RMS about the mean (0) would read about π.
        let a: Vec<f64> = (0..100).map(|k| wrap(PI + if k % 2 == 0 { 0.1 } else { -0.1 })).collect();
        assert!((swing_about_circular_mean(&a) - 0.1).abs() < 1e-9, "{}", swing_about_circular_mean(&a));
        // A sinusoid of amplitude 0.5 about 1 rad: 0.5/√2.
        let b: Vec<f64> = (0..256).map(|k| 1.0 + 0.5 * (TAU * k as f64 / 256.0).sin()).collect();
        assert!((swing_about_circular_mean(&b) - 0.5 / 2f64.sqrt()).abs() < 0.01);
        assert_eq!(swing_about_circular_mean(&[]), 0.0);
    }

    #[test]
    fn wrap_period_keeps_the_features_of_its_period() {
        let s = 1.013;
        let period = TAU / s;
        for a in [-40.0, -3.2, 0.0, 3.1, 7.7, 1e4] {
            let w = wrap_period(a, period);
            assert!(w > -period / 2.0 && w <= period / 2.0, "{a} -> {w}");
            assert!(((s * w).cos() - (s * a).cos()).abs() < 1e-9 && ((s * w).sin() - (s * a).sin()).abs() < 1e-9);
        }
        assert_eq!(wrap_period(PI, TAU), wrap(PI));
    }

    #[test]
    fn a_cycle_with_learned_scales_compares_without_drift() {
        // The shipped baton's scales; the latent runs 40 cycles of the decoded motion, and the
        // encoder reads back the decoder's angle, as a consistent pair does.
        let c = Cycle { s_enc: 1.000776, s_dec: 0.999318 };
        for k in 0..4000 {
            let z = -1.0 + k as f64 * 40.0 * c.period() / 4000.0;
            let h = c.s_enc * wrap(c.angle(z));
            assert!(c.residual(z, h).abs() < 1e-9, "z = {z}: residual {}", c.residual(z, h));
        }
        // A 2π wrap would have drifted by 40 · 2π(1/s′ − 1) = 0.17 rad.
        let z = -1.0 + 40.0 * c.period();
        assert!((shortest(z, c.s_enc * wrap(c.angle(z))) - shortest(-1.0, c.s_enc * wrap(c.angle(-1.0)))).abs() > 0.1);
        // An offset shows as itself, in latent phase.
        assert!((c.residual(2.0, c.s_enc * wrap(c.angle(2.0 + 0.05))) - 0.05).abs() < 1e-9);
        assert_eq!(Cycle::UNIT.residual(3.0, -3.0), shortest(3.0, -3.0));
    }

    #[test]
    fn wrap_range_and_edges() {
        assert_eq!(wrap(PI), PI);
        assert_eq!(wrap(-PI), PI);
        assert!((wrap(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap(-0.5) + 0.5).abs() < 1e-15);
        for i in -1000..1000 {
            let a = i as f64 * 0.37;
            let w = wrap(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(((a - w) / TAU - ((a - w) / TAU).round()).abs() < 1e-9);
        }
    }

    #[test]
    fn shortest_crosses_the_cut() {
        assert!((shortest(3.0, -3.0) - (TAU - 6.0)).abs() < 1e-12);
        assert!((shortest(-3.0, 3.0) + (TAU - 6.0)).abs() < 1e-12);
        assert!((shortest(0.1, 0.3) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn unwrap_recovers_a_ramp() {
        let truth: Vec<f64> = (0..200).map(|k| -2.0 + 0.3 * k as f64).collect();
        let mut w: Vec<f64> = truth.iter().map(|&a| wrap(a)).collect();
        let offsets = unwrap_offsets(&w, TAU);
        let via_offsets: Vec<f64> = w.iter().zip(&offsets).map(|(a, o)| a + o).collect();
        unwrap_in_place(&mut w, TAU);
        for ((a, b), t) in w.iter().zip(&via_offsets).zip(&truth) {
            assert!((a - t).abs() < 1e-9 && (b - t).abs() < 1e-9);
        }
    }

    #[test]
    fn unwrap_descending_ramp() {
        let truth: Vec<f64> = (0..100).map(|k| 1.0 - 0.5 * k as f64).collect();
        let mut w: Vec<f64> = truth.iter().map(|&a| wrap(a)).collect();
        unwrap_in_place(&mut w, TAU);
        for (a, t) in w.iter().zip(&truth) {
            assert!((a - t).abs() < 1e-9);
        }
    }
}
