//! What a demo run can score, decided from its arguments before anything runs: the stretches
//! the tempo is scored over, and the recovery after the cut. A cut whose recovery the run would
//! clip is refused with what would fit; a stretch too short to score is marked, never printed
//! as a figure.

/// A stretch shorter than this many of the model's periods gives no period and no
/// time-aligned error: the period is read between crossings of the same phase, and a stretch
/// of one period may hold a single one.
pub const MIN_PERIODS: f64 = 1.5;
/// The recovery is scored over this long after the cut, and the tempo again from its end.
pub const RECOVERY_S: f64 = 5.0;

/// The run's scoring windows, in simulated seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Windows {
    /// The run's length.
    pub duration: f64,
    /// The model's period, 2π/ω.
    pub period: f64,
    /// The end of the start-up calibration (1 s, one period, 1 s): the tempo before the cut is
    /// scored from here.
    pub settled: f64,
    /// The control cut asked for, [start, end).
    pub cut: Option<(f64, f64)>,
}

impl Windows {
    /// The windows of a run of `duration` s with a cut of `anomaly` s at `anomaly_at` (0: no
    /// cut), for a model of frequency `omega`; refused, saying what fits, when the cut and its
    /// recovery do not fit in the run. A run too short to score the tempo (a jitter run) is
    /// not refused: its stretches are marked.
    pub fn plan(duration: f64, anomaly_at: f64, anomaly: f64, omega: f64) -> Result<Self, String> {
        if !(duration.is_finite() && duration > 0.0) {
            return Err(format!("--duration must be a positive time, got {duration}"));
        }
        if !(anomaly_at.is_finite() && anomaly_at >= 0.0 && anomaly.is_finite() && anomaly >= 0.0) {
            return Err(format!("--anomaly-at {anomaly_at} and --anomaly {anomaly} must be times ≥ 0"));
        }
        let period = std::f64::consts::TAU / omega;
        let settled = 1.0 + period + 1.0;
        let w = Self { duration, period, settled, cut: (anomaly > 0.0).then_some((anomaly_at, anomaly_at + anomaly)) };
        match w.cut {
            Some((from, until)) if until + RECOVERY_S > duration => Err(format!(
                "the cut {from}–{until} s and the {RECOVERY_S} s of recovery scored after it need --duration {} or more \
                 (or --anomaly-at {} or less)",
                until + RECOVERY_S,
                (duration - anomaly - RECOVERY_S).max(0.0)
            )),
            _ => Ok(w),
        }
    }

    /// The stretches the tempo is scored over: from the calibration's end to the cut and from
    /// the end of its recovery to the end, or the whole run after the calibration.
    pub fn stretches(&self) -> Vec<(f64, f64)> {
        match self.cut {
            Some((from, until)) => vec![(self.settled, from), (until + RECOVERY_S, self.duration)],
            None => vec![(self.settled, self.duration)],
        }
    }

    /// Whether the stretch [from, until) is long enough to score.
    pub fn scored(&self, (from, until): (f64, f64)) -> bool {
        until - from >= MIN_PERIODS * self.period
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lemniscate's ω (a 5 s period).
    const OMEGA: f64 = std::f64::consts::TAU / 5.0;

    #[test]
    fn the_main_jobs_windows_score_both_stretches() {
        let w = Windows::plan(40.0, 18.0, 6.0, OMEGA).unwrap();
        assert_eq!(w.stretches(), [(7.0, 18.0), (29.0, 40.0)]);
        assert!(w.stretches().iter().all(|s| w.scored(*s)));
    }

    #[test]
    fn a_cut_whose_recovery_is_clipped_is_refused_with_what_fits() {
        // `demo --duration 20`: the default cut at 18 s would be clipped at 20 s.
        let e = Windows::plan(20.0, 18.0, 6.0, OMEGA).unwrap_err();
        assert!(e.contains("need --duration 29 or more") && e.contains("--anomaly-at 9 or less"), "{e}");
    }

    #[test]
    fn stretches_too_short_to_score_are_marked() {
        // `demo --via rtde --duration 25 --anomaly-at 8`: 7–8 s before the cut, 19–25 s after.
        let w = Windows::plan(25.0, 8.0, 6.0, OMEGA).unwrap();
        assert!(w.stretches().iter().all(|s| !w.scored(*s)), "{:?}", w.stretches());
        // A cut during the calibration: only the stretch after it is scored.
        let w = Windows::plan(30.0, 5.0, 6.0, OMEGA).unwrap();
        let s = w.stretches();
        assert_eq!((w.scored(s[0]), w.scored(s[1])), (false, true), "{s:?}");
        // A 10 s jitter run without a cut: run, its tempo not scored.
        let w = Windows::plan(10.0, 0.0, 0.0, OMEGA).unwrap();
        assert!(!w.scored(w.stretches()[0]));
        assert!(w.scored(Windows::plan(14.5, 0.0, 0.0, OMEGA).unwrap().stretches()[0]));
        assert!(Windows::plan(f64::NAN, 0.0, 0.0, OMEGA).is_err() && Windows::plan(30.0, -1.0, 6.0, OMEGA).is_err());
    }
}
