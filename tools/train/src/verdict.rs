//! The verdict at the end of a training or an evaluation: every check a model must pass before
//! a user brings it to the robot, in one table, and one line that says usable or not and why.

use std::f64::consts::FRAC_PI_2;
use std::fmt;

/// Each start's phase past the transient may be off by this much in the mean (rad).
pub const MAX_MEAN_START_PHASE_RAD: f64 = 0.3;
/// At most this share of starts may be read more than a quarter turn off.
pub const MAX_SHARE_STARTS_OFF: f64 = 0.05;
/// The held-out RMSE may be at most this share of the held-out data's own spread (RMS about
/// its mean): above it the model predicts little more than where the data is on average.
pub const MAX_RELATIVE_RMSE: f64 = 0.5;

/// What a training or evaluation measured.
#[derive(Debug, Clone, Default)]
pub struct Scores {
    /// Held-out open-loop RMSE (physical units) and the held-out data's RMS about its mean.
    pub rmse: f64,
    pub data_spread: f64,
    pub trajectories: usize,
    /// Each rollout's phase error past the transient (one-phase models; None: under two periods).
    pub start_phase: Vec<Option<f64>>,
    /// The cycle round trip (rad RMS; None for a torus) and the limit the daemon applies.
    pub round_trip: Option<f64>,
    pub max_round_trip: f64,
    /// The learned phase scales s and s′, and how far from 1 they may be.
    pub scales: (f64, f64),
    pub scale_tolerance: f64,
    /// Seeds given up at the restart check (None: not known, as in `eval`).
    pub restarts: Option<usize>,
}

/// The starts' phase errors past the transient, summed up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPhases {
    /// Mean |error| (rad).
    pub mean: f64,
    /// The error of largest magnitude, signed (positive: behind).
    pub worst: f64,
    /// How many lie beyond a quarter turn (a NaN counts as beyond), of how many read.
    pub off: usize,
    pub read: usize,
}

impl StartPhases {
    /// The summary of the errors that were read (None where none was).
    pub fn of(errors: &[Option<f64>]) -> Option<Self> {
        let read: Vec<f64> = errors.iter().flatten().copied().collect();
        if read.is_empty() {
            return None;
        }
        Some(Self {
            mean: read.iter().map(|e| e.abs()).sum::<f64>() / read.len() as f64,
            worst: read.iter().copied().fold(0.0, |w: f64, e| if e.abs() > w.abs() { e } else { w }),
            off: read.iter().filter(|e| !(e.abs() <= FRAC_PI_2)).count(),
            read: read.len(),
        })
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub name: &'static str,
    pub value: String,
    pub limit: String,
    /// None: reported, not judged.
    pub pass: Option<bool>,
}

/// Every check, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub checks: Vec<Check>,
}

impl Verdict {
    pub fn new(s: &Scores) -> Self {
        let mut checks = Vec::new();
        let rel = s.rmse / s.data_spread;
        checks.push(Check {
            name: "held-out RMSE",
            value: format!(
                "{:.4} over {} runs ({:.0} % of the data's spread {:.4})",
                s.rmse,
                s.trajectories,
                100.0 * rel,
                s.data_spread
            ),
            limit: format!("≤ {:.0} % of the spread", 100.0 * MAX_RELATIVE_RMSE),
            pass: Some(rel <= MAX_RELATIVE_RMSE),
        });
        if !s.start_phase.is_empty() {
            checks.push(match StartPhases::of(&s.start_phase) {
                None => Check {
                    name: "per-start phase",
                    value: "not read (rollouts shorter than two periods)".into(),
                    limit: String::new(),
                    pass: None,
                },
                Some(p) => {
                    let allowed = (MAX_SHARE_STARTS_OFF * p.read as f64).floor() as usize;
                    Check {
                        name: "per-start phase",
                        value: format!(
                            "{:.2} rad off in the mean, {} of {} more than a quarter turn",
                            p.mean, p.off, p.read
                        ),
                        limit: format!("≤ {MAX_MEAN_START_PHASE_RAD} rad, ≤ {allowed} of {}", p.read),
                        pass: Some(p.mean <= MAX_MEAN_START_PHASE_RAD && p.off <= allowed),
                    }
                }
            });
        }
        if let Some(rt) = s.round_trip {
            checks.push(Check {
                name: "cycle round trip",
                value: format!("{rt:.3} rad RMS"),
                limit: format!("≤ {} rad (else isochrond runs it without feedback)", s.max_round_trip),
                pass: Some(rt <= s.max_round_trip),
            });
        }
        let (a, b) = s.scales;
        checks.push(Check {
            name: "phase scales",
            value: format!("s = {a:.4}, s′ = {b:.4}"),
            limit: format!("within {} of 1", s.scale_tolerance),
            pass: Some((a - 1.0).abs() <= s.scale_tolerance && (b - 1.0).abs() <= s.scale_tolerance),
        });
        if let Some(n) = s.restarts {
            checks.push(Check {
                name: "restarts",
                value: if n == 0 { "none".into() } else { format!("{n} seed(s) given up at the cycle check") },
                limit: "reported".into(),
                pass: None,
            });
        }
        Self { checks }
    }

    pub fn usable(&self) -> bool {
        self.checks.iter().all(|c| c.pass != Some(false))
    }

    /// One line: usable, or not and which checks failed.
    pub fn line(&self) -> String {
        let failed: Vec<String> = self
            .checks
            .iter()
            .filter(|c| c.pass == Some(false))
            .map(|c| format!("{}: {} ({})", c.name, c.value, c.limit))
            .collect();
        if failed.is_empty() {
            "verdict: usable (every check passed)".into()
        } else {
            format!("verdict: NOT usable: {}", failed.join("; "))
        }
    }
}

impl fmt::Display for Verdict {
    /// The table, then the verdict's line.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = self.checks.iter().map(|c| c.name.chars().count()).max().unwrap_or(0);
        let v = self.checks.iter().map(|c| c.value.chars().count()).max().unwrap_or(0);
        for c in &self.checks {
            let mark = match c.pass {
                Some(true) => "pass",
                Some(false) => "FAIL",
                None => "    ",
            };
            let pad = |s: &str, n: usize| format!("{s}{}", " ".repeat(n.saturating_sub(s.chars().count())));
            writeln!(f, "  {mark}  {}  {}  {}", pad(c.name, w), pad(&c.value, v), c.limit)?;
        }
        write!(f, "{}", self.line())
    }
}

/// RMS distance of the rows of `data` (row-major, `n` columns) from their mean.
pub fn spread(data: &[&[f64]], n: usize) -> f64 {
    let rows: usize = data.iter().map(|d| d.len() / n).sum();
    let mut mean = vec![0.0; n];
    for row in data.iter().flat_map(|d| d.chunks_exact(n)) {
        mean.iter_mut().zip(row).for_each(|(m, v)| *m += v / rows as f64);
    }
    let sq: f64 = data
        .iter()
        .flat_map(|d| d.chunks_exact(n))
        .map(|r| r.iter().zip(&mean).map(|(v, m)| (v - m).powi(2)).sum::<f64>())
        .sum();
    (sq / rows.max(1) as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn good() -> Scores {
        Scores {
            rmse: 0.05,
            data_spread: 1.0,
            trajectories: 20,
            start_phase: (0..100).map(|i| Some(0.1 * ((i % 5) as f64 - 2.0))).collect(),
            round_trip: Some(0.001),
            max_round_trip: 0.1,
            scales: (1.0005, 0.999),
            scale_tolerance: 0.05,
            restarts: Some(0),
        }
    }

    #[test]
    fn every_check_passed_is_usable_and_each_failure_is_named_with_its_figure() {
        let v = Verdict::new(&good());
        assert!(v.usable(), "{v}");
        assert_eq!(v.checks.len(), 5);
        assert_eq!(v.line(), "verdict: usable (every check passed)");

        // Six starts of a hundred half a turn off: more than 5 of 100.
        let mut s = good();
        for e in s.start_phase.iter_mut().take(6) {
            *e = Some(3.0);
        }
        let v = Verdict::new(&s);
        assert!(!v.usable());
        assert!(v.line().contains("per-start phase") && v.line().contains("6 of 100"), "{}", v.line());
        // Five are allowed while the mean stays within 0.3 rad: 5 × 3.0 / 100 = 0.15.
        s.start_phase[5] = Some(0.0);
        s.start_phase.iter_mut().skip(6).for_each(|e| *e = Some(0.0));
        assert_eq!(Verdict::new(&s).checks[1].pass, Some(true));
        // A mean over 0.3 rad from small errors alone fails too.
        let mut s = good();
        s.start_phase.iter_mut().for_each(|e| *e = Some(0.4));
        assert_eq!(Verdict::new(&s).checks[1].pass, Some(false));

        let mut s = good();
        s.round_trip = Some(0.385);
        s.scales = (0.926, 1.0);
        s.rmse = 0.6;
        let v = Verdict::new(&s);
        let line = v.line();
        for name in ["held-out RMSE", "cycle round trip: 0.385", "phase scales: s = 0.9260"] {
            assert!(line.contains(name), "{name} in {line}");
        }
        // A NaN never passes.
        let mut s = good();
        s.rmse = f64::NAN;
        s.start_phase[0] = Some(f64::NAN);
        let v = Verdict::new(&s);
        assert_eq!(v.checks[0].pass, Some(false));
        assert_eq!(v.checks[1].pass, Some(false), "a NaN phase counts as off");
    }

    #[test]
    fn the_starts_summary_reads_only_what_was_read() {
        assert_eq!(StartPhases::of(&[None, None]), None);
        let p = StartPhases::of(&[Some(0.2), None, Some(-3.0), Some(1.0)]).unwrap();
        assert_eq!((p.off, p.read, p.worst), (1, 3, -3.0));
        assert!((p.mean - 4.2 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_spread_is_the_rms_distance_from_the_mean() {
        let a = [0.0, 0.0, 2.0, 0.0];
        let b = [0.0, 2.0, 2.0, 2.0];
        // Mean (1, 1); every row is √2 from it.
        assert!((spread(&[&a, &b], 2) - 2f64.sqrt()).abs() < 1e-12);
    }
}
