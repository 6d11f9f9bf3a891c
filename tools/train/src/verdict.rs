//! The verdict at the end of a training or an evaluation: every check a model must pass before
//! a user brings it to the robot, in one table, and one line that says usable or not and why.
//!
//! Two kinds of model, two kinds of verdict:
//! - the benchmark systems (limit cycle, Stuart–Landau, Rössler: generated data) keep the
//!   reference protocol's open-loop checks, with absolute thresholds;
//! - a model of demonstrations (CSV) is judged by what the robot does with it, the closed-loop
//!   acceptance of `isochron_accept` (models of the tool or of a rod), and its open-loop scores are read
//!   against the floor its data allows ([`crate::floor`]): they fail it only where the model is
//!   clearly worse than that floor.

use std::f64::consts::FRAC_PI_2;
use std::fmt;

use isochron_accept::acceptance::Acceptance;

use crate::floor::Floor;

/// Benchmark systems: each start's phase past the transient may be off by this much in the mean
/// (rad).
pub const MAX_MEAN_START_PHASE_RAD: f64 = 0.3;
/// Benchmark systems: at most this share of starts may be read more than a quarter turn off.
pub const MAX_SHARE_STARTS_OFF: f64 = 0.05;
/// Benchmark systems: the held-out RMSE may be at most this share of the held-out data's own
/// spread (RMS about its mean): above it the model predicts little more than where the data is
/// on average.
pub const MAX_RELATIVE_RMSE: f64 = 0.5;
/// Demonstrations: the held-out RMSE may be at most this many times the floor's (measured on
/// the shipped data's 100 runs: eleven seeds of the shipped recipe 0.98–1.11×; a card whose ω
/// is 20 % high 1.51×, one with x and y swapped 5.33×).
pub const MAX_RMSE_OVER_FLOOR: f64 = 1.5;
/// Demonstrations: the starts' mean phase error may exceed the floor's by at most this (rad) ...
/// (measured: eleven seeds −0.05 to +0.21 rad; x and y swapped +0.83, ω 20 % high +1.88)
pub const MAX_PHASE_OVER_FLOOR_RAD: f64 = 0.5;
/// ... and at most this share of the starts more than the floor's may lie a quarter turn off
/// (eleven seeds 0 to 7 of 100 more; x and y swapped 34 more).
pub const MAX_EXTRA_SHARE_OFF: f64 = 0.1;

/// Demonstrations: the open-loop rows are judged against the floor on at least this many scored
/// runs. A start's phase error spreads by about a radian from run to run (the shipped model: 24
/// of 100 beyond a quarter turn), so the mean of fewer runs is not known to better than the
/// 0.5 rad margin; below it the rows are reported (the quick recipe's two held-out runs read
/// 3.3× the floor's RMSE, its eight runs 1.08×).
pub const MIN_RUNS_AGAINST_FLOOR: usize = 10;

/// What to try, by row.
const FIX_RMSE: &str = "train longer, or give more demonstrations";
const FIX_PHASE: &str = "demonstrate starts nearer the cycle or in motion, or train longer";
const FIX_ROUND_TRIP: &str = "train again with another --seed";
const FIX_SCALES: &str = "train again with another --seed";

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
    /// The floor of the scored runs (demonstrations); None: a benchmark system, judged by the
    /// absolute thresholds.
    pub floor: Option<Floor>,
    /// The closed loop: None where it does not apply (a benchmark system).
    pub closed_loop: Option<ClosedLoop>,
}

/// The closed-loop acceptance's part in the verdict.
#[derive(Debug, Clone, PartialEq)]
pub enum ClosedLoop {
    /// Its rows.
    Ran(Acceptance),
    /// It could not run (a failure), and why.
    Failed(String),
    /// Not run for this model, and why (reported, not judged).
    NotRun(String),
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
    /// What to try when it fails.
    pub fix: &'static str,
}

/// Every check, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub checks: Vec<Check>,
}

impl Verdict {
    pub fn new(s: &Scores) -> Self {
        // A model of demonstrations without a floor (a torus): its open-loop rows are reported,
        // and the closed loop decides.
        let reported = s.floor.is_none() && s.closed_loop.is_some();
        let mut checks = vec![rmse_check(s, reported)];
        if !s.start_phase.is_empty() {
            checks.push(start_phase_check(s, reported));
        }
        if s.floor.is_some() && s.trajectories < MIN_RUNS_AGAINST_FLOOR {
            for c in checks.iter_mut().filter(|c| c.pass.is_some()) {
                c.pass = None;
                c.limit = format!(
                    "reported: {} runs, fewer than the {MIN_RUNS_AGAINST_FLOOR} the floor is judged on",
                    s.trajectories
                );
            }
        }
        if let Some(rt) = s.round_trip {
            checks.push(Check {
                name: "cycle round trip",
                value: format!("{rt:.3} rad RMS"),
                limit: format!("≤ {} rad (else isochrond runs it without feedback)", s.max_round_trip),
                pass: Some(rt <= s.max_round_trip),
                fix: FIX_ROUND_TRIP,
            });
        }
        let (a, b) = s.scales;
        checks.push(Check {
            name: "phase scales",
            value: format!("s = {a:.4}, s′ = {b:.4}"),
            limit: format!("within {} of 1", s.scale_tolerance),
            pass: Some((a - 1.0).abs() <= s.scale_tolerance && (b - 1.0).abs() <= s.scale_tolerance),
            fix: FIX_SCALES,
        });
        if let Some(n) = s.restarts {
            checks.push(Check {
                name: "restarts",
                value: if n == 0 { "none".into() } else { format!("{n} seed(s) given up at the cycle check") },
                limit: "reported".into(),
                pass: None,
                fix: "",
            });
        }
        closed_loop_checks(&s.closed_loop, &mut checks);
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
            "verdict: usable (every judged check passed)".into()
        } else {
            format!("verdict: NOT usable: {}", failed.join("; "))
        }
    }
}

/// The held-out RMSE, against the floor where there is one (`reported`: the closed loop decides).
fn rmse_check(s: &Scores, reported: bool) -> Check {
    let rel = s.rmse / s.data_spread;
    match &s.floor {
        None if reported => Check {
            name: "held-out RMSE",
            value: format!(
                "{:.4} over {} runs ({:.0} % of the data's spread; no floor for a torus)",
                s.rmse,
                s.trajectories,
                100.0 * rel
            ),
            limit: "reported".into(),
            pass: None,
            fix: "",
        },
        None => Check {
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
            fix: FIX_RMSE,
        },
        Some(f) => Check {
            name: "held-out RMSE",
            value: format!(
                "{:.4} over {} runs ({:.2}× the floor's {:.4}; {:.0} % of the data's spread)",
                s.rmse,
                s.trajectories,
                s.rmse / f.rmse,
                f.rmse,
                100.0 * rel
            ),
            limit: format!("≤ {MAX_RMSE_OVER_FLOOR}× the floor"),
            pass: Some(s.rmse <= MAX_RMSE_OVER_FLOOR * f.rmse),
            fix: FIX_RMSE,
        },
    }
}

/// Where the encoder reads the held-out starts, against the floor's reading where there is one.
fn start_phase_check(s: &Scores, reported: bool) -> Check {
    match (StartPhases::of(&s.start_phase), &s.floor) {
        (None, _) => Check {
            name: "per-start phase",
            value: "not read (rollouts shorter than two periods)".into(),
            limit: String::new(),
            pass: None,
            fix: "",
        },
        (Some(p), None) if reported => Check {
            name: "per-start phase",
            value: format!(
                "{:.2} rad off in the mean, {} of {} more than a quarter turn; no floor",
                p.mean, p.off, p.read
            ),
            limit: "reported".into(),
            pass: None,
            fix: "",
        },
        (Some(p), None) => {
            let allowed = (MAX_SHARE_STARTS_OFF * p.read as f64).floor() as usize;
            Check {
                name: "per-start phase",
                value: format!("{:.2} rad off in the mean, {} of {} more than a quarter turn", p.mean, p.off, p.read),
                limit: format!("≤ {MAX_MEAN_START_PHASE_RAD} rad, ≤ {allowed} of {}", p.read),
                pass: Some(p.mean <= MAX_MEAN_START_PHASE_RAD && p.off <= allowed),
                fix: FIX_PHASE,
            }
        }
        (Some(p), Some(f)) => match StartPhases::of(&f.start_phase) {
            None => Check {
                name: "per-start phase",
                value: format!(
                    "{:.2} rad off in the mean, {} of {} more than a quarter turn; no floor read",
                    p.mean, p.off, p.read
                ),
                limit: "reported".into(),
                pass: None,
                fix: "",
            },
            Some(fl) => {
                let allowed = fl.off + (MAX_EXTRA_SHARE_OFF * p.read as f64).ceil() as usize;
                Check {
                    name: "per-start phase",
                    value: format!(
                        "{:.2} rad off in the mean, {} of {} more than a quarter turn; the floor {:.2} rad, {}",
                        p.mean, p.off, p.read, fl.mean, fl.off
                    ),
                    limit: format!("≤ the floor + {MAX_PHASE_OVER_FLOOR_RAD} rad, ≤ {allowed} of {}", p.read),
                    pass: Some(p.mean <= fl.mean + MAX_PHASE_OVER_FLOOR_RAD && p.off <= allowed),
                    fix: FIX_PHASE,
                }
            }
        },
    }
}

/// The closed loop's rows, or why it did not run.
fn closed_loop_checks(closed_loop: &Option<ClosedLoop>, checks: &mut Vec<Check>) {
    match closed_loop {
        None => {}
        Some(ClosedLoop::Ran(a)) => checks.extend(a.rows.iter().map(|r| Check {
            name: r.name,
            value: r.value.clone(),
            limit: r.limit.clone(),
            pass: Some(r.pass),
            fix: r.fix,
        })),
        Some(ClosedLoop::Failed(why)) => checks.push(Check {
            name: "closed loop",
            value: format!("could not run: {why}"),
            limit: "runs".into(),
            pass: Some(false),
            fix: "see the error; --daemon-config names the daemon config the model runs in",
        }),
        Some(ClosedLoop::NotRun(why)) => checks.push(Check {
            name: "closed loop",
            value: format!("not run: {why}"),
            limit: "reported".into(),
            pass: None,
            fix: "",
        }),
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
            if c.pass == Some(false) && !c.fix.is_empty() {
                writeln!(f, "        {}  try: {}", pad("", w), c.fix)?;
            }
        }
        write!(f, "{}", self.line())
    }
}

/// The observables a start is read by: those before the first velocity (a name starting with
/// `v`), or all of them.
pub fn position_dims(observables: &[String]) -> usize {
    observables.iter().position(|o| o.starts_with('v')).unwrap_or(observables.len()).max(1)
}

/// The floor of the scored runs for a one-phase model of the demonstrations `data` (None for a
/// torus, or where the data's runs share no cycle, said on stderr).
pub fn data_floor(
    card: &isochron_model::ModelCard,
    data: &crate::data::Dataset,
    runs: &[&[f64]],
    steps: usize,
) -> Option<Floor> {
    if card.phases != 1 {
        return None;
    }
    let norm = (card.normalisation.mean.as_slice(), card.normalisation.std.as_slice());
    match crate::floor::floor(data, runs, norm, position_dims(&card.observables), steps) {
        Ok(f) => Some(f),
        Err(e) => {
            eprintln!("warning: no floor for the open-loop scores: {e:#}");
            None
        }
    }
}

/// The closed-loop acceptance of the model in `model_dir`, trained on `ds`: its first run is the
/// demonstration it is scored against and the one the DMP baseline is fitted to, at the tempo
/// the data demonstrate (recorded takes: their mean, [`crate::data::Dataset::tempo_period`];
/// other data: [`demonstrated_period`]).
pub fn closed_loop(
    model_dir: &std::path::Path,
    ds: &crate::data::Dataset,
    daemon: &isochron_accept::DaemonConfig,
) -> ClosedLoop {
    let run = || -> anyhow::Result<ClosedLoop> {
        let card = isochron_model::ModelCard::load(&model_dir.join("model.toml"))?;
        let Some((p, v)) = isochron_accept::acceptance::tool_site_columns(&card) else {
            return Ok(ClosedLoop::NotRun(format!(
                "it judges models of the tool position (x, y, z) or of a rod held by its head (head_x, …); this one observes {}",
                card.observables.join(", ")
            )));
        };
        let n = ds.n_obs();
        let first = ds.trajectories.first().ok_or_else(|| anyhow::anyhow!("no demonstration"))?;
        let rows: Vec<&[f64]> = first.data.chunks_exact(n).collect();
        let pos: Vec<[f64; 3]> = rows.iter().map(|r| p.map(|i| r[i])).collect();
        let vel: Vec<[f64; 3]> = match v {
            Some(v) => rows.iter().map(|r| v.map(|i| r[i])).collect(),
            None => (0..pos.len())
                .map(|k| {
                    let (a, b) = (k.saturating_sub(1), (k + 1).min(pos.len() - 1));
                    let h = ds.dt * (b - a) as f64;
                    [0, 1, 2].map(|i| (pos[b][i] - pos[a][i]) / h)
                })
                .collect(),
        };
        // The baseline at the data's own frequency, not the card's (which is under test).
        let omega = crate::floor::data_omega(ds)?;
        let dmp = crate::baseline::fit_dmp(ds, 0, omega, isochron_model::dmp::DmpParams::default())?;
        let period = ds.tempo_period.or_else(|| demonstrated_period(ds, p[0]));
        let demo = isochron_accept::acceptance::Demonstration { pos, vel, dt: ds.dt, period };
        Ok(ClosedLoop::Ran(isochron_accept::acceptance::accept(model_dir, daemon, &demo, &dmp)?))
    };
    run().unwrap_or_else(|e| ClosedLoop::Failed(format!("{e:#}")))
}

/// The demonstrations' tempo: the mean period of their runs (upward crossings of column
/// `column`), the runs more than 10 % off the median set aside; None where no run shows two
/// crossings. A person's takes each run at their own tempo (the baton's six: 5.85 to 6.06 s),
/// so no one of them is the reference; a run from a resting start can read a spurious crossing
/// in its transient (6 of the lemniscate's 100 runs read 3.3 to 3.8 s; the other 94 average
/// 5.000 s).
pub fn demonstrated_period(ds: &crate::data::Dataset, column: usize) -> Option<f64> {
    let n = ds.n_obs();
    let mut periods: Vec<f64> = ds
        .trajectories
        .iter()
        .filter_map(|tr| {
            let x: Vec<f64> = tr.data.chunks_exact(n).map(|r| r[column]).collect();
            let t: Vec<f64> = (0..x.len()).map(|k| k as f64 * ds.dt).collect();
            isochron_model::run_metrics::realised_period(&t, &x)
        })
        .collect();
    periods.sort_by(f64::total_cmp);
    let median = *periods.get(periods.len() / 2)?;
    let kept: Vec<f64> = periods.into_iter().filter(|p| (p / median - 1.0).abs() <= 0.1).collect();
    Some(kept.iter().sum::<f64>() / kept.len() as f64)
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
            floor: None,
            closed_loop: None,
        }
    }

    #[test]
    fn every_check_passed_is_usable_and_each_failure_is_named_with_its_figure() {
        let v = Verdict::new(&good());
        assert!(v.usable(), "{v}");
        assert_eq!(v.checks.len(), 5);
        assert_eq!(v.line(), "verdict: usable (every judged check passed)");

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

    /// A model of demonstrations is read against its data's floor: as good as the floor passes
    /// however far that is from the absolute goals; clearly worse fails, naming the floor.
    #[test]
    fn against_the_floor_only_a_model_clearly_worse_than_it_fails() {
        let mut s = good();
        // The shipped lemniscate's kind of figures: 68 % of the spread, a quarter of the starts
        // beyond a quarter turn, as its floor.
        s.rmse = 0.68;
        s.start_phase = (0..100).map(|i| Some(if i < 24 { 2.0 } else { 0.4 })).collect();
        s.floor =
            Some(Floor { rmse: 0.6, start_phase: (0..100).map(|i| Some(if i < 15 { 2.5 } else { 0.45 })).collect() });
        let v = Verdict::new(&s);
        assert!(v.usable(), "{v}");
        assert!(v.checks[0].value.contains("the floor's 0.6000"), "{}", v.checks[0].value);
        // Twice the floor's RMSE fails, and the table says what to try.
        s.rmse = 1.2;
        let v = Verdict::new(&s);
        assert_eq!(v.checks[0].pass, Some(false));
        assert!(v.to_string().contains("try: train longer"), "{v}");
        // Starts read a turn worse than the floor fail.
        s.rmse = 0.68;
        s.start_phase = (0..100).map(|_| Some(1.4)).collect();
        assert_eq!(Verdict::new(&s).checks[1].pass, Some(false), "{}", Verdict::new(&s));
        // On two runs the same figures are reported, not judged.
        s.trajectories = 2;
        let v = Verdict::new(&s);
        assert_eq!((v.checks[0].pass, v.checks[1].pass), (None, None), "{v}");
        assert!(v.checks[0].limit.contains("fewer than the 10"), "{v}");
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
