//! The experiments' lockstep runs: the driver is `isochron_accept::lockstep` (the one the
//! verdict's closed-loop acceptance runs); here, reading the demonstrations it is scored against.

use anyhow::{Context, Result};
use isochron_model::ModelCard;
use isochron_train::data::{CsvOptions, Dataset, load_csv};

pub use isochron_accept::lockstep::*;

/// The demonstrations in a trainer-format CSV (`trajectory`, `t`, then columns), reading the
/// observables of `card`.
pub fn demonstrations(card: &ModelCard, csv: &std::path::Path) -> Result<Dataset> {
    let opts = CsvOptions {
        observables: Some(card.observables.clone()),
        time_column: Some("t".into()),
        trajectory_column: Some("trajectory".into()),
        dt: None,
    };
    load_csv(&[csv.to_path_buf()], &opts).with_context(|| format!("the demonstrations in {}", csv.display()))
}

/// The demonstration file a model was trained on: the first `data.csv` of the training config
/// its card embeds (relative to `config/train/`, where the shipped configs live).
pub fn training_data(card: &ModelCard) -> Result<std::path::PathBuf> {
    let cfg: isochron_train::TrainConfig =
        toml::from_str(&card.training.config).context("the training config in the model card")?;
    let csv = cfg.data.csv.first().context("the model was not trained on a CSV")?;
    Ok(crate::repo_path("config/train").join(csv))
}

#[cfg(test)]
mod tests {
    use super::*;
    use isochron_control::policy::Policy;
    use isochron_model::run_metrics;

    #[test]
    fn a_window_the_run_does_not_cover_is_named_not_scored() {
        let tr = Trace { t: (0..100).map(|k| k as f64 * 0.1).collect(), ..Default::default() };
        assert_eq!(tr.too_short(2.0, 7.0, 5.0), None);
        assert_eq!(tr.too_short(5.0, f64::INFINITY, 5.0), None, "to the end: 5.0 s covered");
        let why = tr.too_short(8.0, 13.0, 5.0).unwrap();
        assert!(why.contains("covers 2.0 s from t = 8.0 s") && why.contains("needs 5.0 s"), "{why}");
    }

    /// The shipped model, daemon policy and limits in lockstep from where `isochronctl demo`
    /// starts the robot, with a protective stop or an operator's hold over [from, until) s.
    fn shipped_run(
        s: &crate::tempo::Setup,
        duration: f64,
        stop: Option<(f64, f64)>,
        hold: Option<(f64, f64)>,
    ) -> Trace {
        let model = isochron_model::PhaseAmplitudeModel::load(&s.model_dir).unwrap();
        policy_run(s, Box::new(s.shipped.phase_amplitude(model, s.obs.clone()).unwrap()), duration, stop, hold)
    }

    /// The DMP baseline as `isochrond --policy dmp` runs it (the model's `dmp.toml`).
    fn shipped_dmp(s: &crate::tempo::Setup) -> Box<dyn Policy> {
        let dmp = isochron_model::dmp::Dmp::load(&s.model_dir.join("dmp.toml")).unwrap();
        Box::new(isochron_control::policy::DmpPolicy::new(dmp, s.obs.clone()).unwrap())
    }

    /// The stopping points of the stop sweeps: a 6 s stop at 12 s and at every twentieth of a
    /// period after it (as tempo's cut), as (from, until).
    fn stop_points(s: &crate::tempo::Setup) -> impl Iterator<Item = (f64, f64)> + '_ {
        (0..20).map(|k| 12.0 + k as f64 * s.reference.period / 20.0).map(|from| (from, from + 6.0))
    }

    /// How the motion went on in the 5 s after a stop that ended at `until`, and its period
    /// from then on.
    struct Resumed {
        /// Peak tool speed, × the demonstration's.
        recovery: f64,
        /// The farthest from the figure-eight, m.
        off: f64,
        period: f64,
        period_error: f64,
    }

    fn resumed(s: &crate::tempo::Setup, tr: &Trace, until: f64) -> Resumed {
        let after = tr.during(until, until + 5.0);
        let period = run_metrics::period_between(&tr.t, &tr.pos, until + 5.0, f64::INFINITY).unwrap();
        Resumed {
            recovery: tr.peak_speed(&after) / s.demo_peak,
            off: run_metrics::orbit_max(&tr.pos, &after, s.reference.orbit()),
            period,
            period_error: period / s.reference.period - 1.0,
        }
    }

    fn policy_run(
        s: &crate::tempo::Setup,
        policy: Box<dyn Policy>,
        duration: f64,
        stop: Option<(f64, f64)>,
        hold: Option<(f64, f64)>,
    ) -> Trace {
        run(policy, s.obs.clone(), s.q0, &Conditions { stop, hold, ..Conditions::calm(duration) }, 0.02).unwrap()
    }

    /// A protective stop in lockstep, deterministic: the shipped daemon config's policy and
    /// limits on the shipped lemniscate model, from where `isochronctl demo` starts the robot,
    /// stopped for 6 s at 12 s and at every twentieth of a period after it (as tempo's cut).
    /// `-- a_protective_stop --nocapture` prints each stopping point's figures.
    #[test]
    fn a_protective_stop_holds_the_robot_and_the_motion_resumes_gently_in_tempo() {
        let s = crate::tempo::setup(&crate::repo_path("models/lemniscate"), &crate::repo_path("data/lemniscate.csv"))
            .unwrap();
        let mut failed = Vec::new();
        for (from, until) in stop_points(&s) {
            let tr = shipped_run(&s, until + 25.0, Some((from, until)), None);
            // Held: the arm stops and stays stopped (the simulator's servo holds where it was,
            // settling within a second; the controller holds the measured joints, ROBOT_STOPPED).
            let creep = tr.peak_speed(&tr.during(from + 1.0, until));
            // After the unlock the motion goes on from where it stopped, its speed ramped over
            // 1 s: no lunge, on the figure-eight, in tempo. Measured: creep 0.2-0.3 mm/s,
            // recovery 0.90-0.91x, 17.0-24.8 mm off the path (where the robot rests, 14-20 mm,
            // the servo's tracking error when it stopped, the desired motion begins and joins
            // the path over START_BLEND_S = 0.4 s; sent onto the path at once, 14.3-20.4 mm with a
            // LIMIT fault at every restart; over the whole 1 s ramp, 18.5-27.1), period -0.001 %,
            // 8.8 mm RMS from the figure-eight after.
            let Resumed { recovery, off, period, period_error } = resumed(&s, &tr, until);
            let rms = run_metrics::orbit_rms(&tr.pos, &tr.during(until + 5.0, until + 25.0), s.reference.orbit());
            eprintln!(
                "stop at {from:.2} s: creep {:.1} mm/s, recovery {recovery:.2}x, {:.1} mm off the path, \
                 period {:+.3} %, {:.1} mm RMS from the figure-eight after",
                creep * 1e3,
                off * 1e3,
                period_error * 100.0,
                rms * 1e3
            );
            let at = format!("stop at {from:.2} s");
            let checks = [
                (creep < 1e-3, format!("{at}: the arm moved at {creep} m/s while stopped")),
                (
                    (299..=301).contains(&tr.stopped_ticks),
                    format!("{at}: {} ticks held for a stop of 300", tr.stopped_ticks),
                ),
                ((0.5..=1.2).contains(&recovery), format!("{at}: resumed at {recovery}× the demonstration's peak")),
                (off < 0.025, format!("{at}: {:.1} mm off the figure-eight after the stop", off * 1e3)),
                (period_error.abs() < 0.0002, format!("{at}: period {period} s")),
                (rms < 0.012, format!("{at}: {:.1} mm from the figure-eight", rms * 1e3)),
            ];
            failed.extend(checks.into_iter().filter(|(ok, _)| !ok).map(|(_, why)| why));
        }
        assert!(failed.is_empty(), "{}", failed.join("\n"));
    }

    /// One interruption at each stopping point of the stop sweeps, on the shipped model and
    /// config: `conditions(from)` gives the run and the simulated time the interruption ends.
    /// Prints each point's figures (`what` at `from`) and returns every failed check, named:
    /// the motion resumed at 0.5–1.2× the demonstration's peak, within 25 mm of the
    /// figure-eight, in tempo.
    fn interruption_sweep(
        s: &crate::tempo::Setup,
        what: &str,
        conditions: impl Fn(f64) -> (Conditions, f64),
    ) -> Vec<String> {
        let mut failed = Vec::new();
        for (from, _) in stop_points(s) {
            let (c, until) = conditions(from);
            let model = isochron_model::PhaseAmplitudeModel::load(&s.model_dir).unwrap();
            let policy = Box::new(s.shipped.phase_amplitude(model, s.obs.clone()).unwrap());
            let tr = run(policy, s.obs.clone(), s.q0, &c, 0.02).unwrap();
            let Resumed { recovery, off, period, period_error } = resumed(s, &tr, until);
            eprintln!(
                "{what} at {from:.2} s: recovery {recovery:.2}x, {:.1} mm off the path, period {:+.3} %",
                off * 1e3,
                period_error * 100.0
            );
            let at = format!("{what} at {from:.2} s");
            let checks = [
                ((0.5..=1.2).contains(&recovery), format!("{at}: resumed at {recovery}× the demonstration's peak")),
                (off < 0.025, format!("{at}: {:.1} mm off the figure-eight after it", off * 1e3)),
                (period_error.abs() < 0.0002, format!("{at}: period {period} s")),
            ];
            failed.extend(checks.into_iter().filter(|(ok, _)| !ok).map(|(_, why)| why));
        }
        failed
    }

    /// A gap of 1 s in the states (as when the simulator or the RTDE bridge stalls) at twenty
    /// points of the cycle, in lockstep on the shipped config: nothing is sent through it, the
    /// robot holds on its own target timeout, and the motion goes on from where it stands,
    /// ramped, not from z = h(x) at full speed. `-- a_gap_in_the_states --nocapture` prints
    /// each gap's figures.
    #[test]
    fn a_gap_in_the_states_is_resumed_from_where_the_robot_stands() {
        let s = crate::tempo::setup(&crate::repo_path("models/lemniscate"), &crate::repo_path("data/lemniscate.csv"))
            .unwrap();
        // Measured: recovery 0.91x, 16.3-24.9 mm off the path (where the robot holds, the
        // servo's tracking error as for a stop), period -0.001 %. With the motion lost instead
        // (restarted at full speed from z = h(x)): 0.91-1.37x, 13.5-25.0 mm, the 1.37x at
        // 13.00 s as a stalled RTDE bridge gave through a safeguard stop.
        let failed = interruption_sweep(&s, "gap", |from| {
            let until = from + 1.0;
            (Conditions { gap: Some((from, until)), ..Conditions::calm(until + 25.0) }, until)
        });
        assert!(failed.is_empty(), "{}", failed.join("\n"));
    }

    /// The simulator stopped (SIGSTOP) for 1 s at twenty points of the cycle, as the soak's
    /// `SimulatorPause`: the arm frozen mid-motion, then moving on from there while it holds
    /// (its simulated time stands still meanwhile). `-- a_frozen_robot --nocapture` prints each
    /// point's figures.
    #[test]
    fn a_frozen_robot_is_resumed_from_where_it_stands() {
        let s = crate::tempo::setup(&crate::repo_path("models/lemniscate"), &crate::repo_path("data/lemniscate.csv"))
            .unwrap();
        // Measured: recovery 0.90-0.91x, 10.8-15.3 mm off the path, period -0.001 %.
        let failed = interruption_sweep(&s, "freeze", |from| {
            (Conditions { freeze: Some((from, 1.0)), ..Conditions::calm(from + 26.0) }, from)
        });
        assert!(failed.is_empty(), "{}", failed.join("\n"));
    }

    /// The DMP baseline (`isochrond --policy dmp`) stopped as the shipped policy is above, at
    /// twenty points: it too goes on from where the robot came to rest, in tempo.
    /// `-- the_dmp_baseline_resumes --nocapture` prints each stopping point's figures.
    #[test]
    fn the_dmp_baseline_resumes_from_where_a_stop_left_it() {
        let s = crate::tempo::setup(&crate::repo_path("models/lemniscate"), &crate::repo_path("data/lemniscate.csv"))
            .unwrap();
        let mut failed = Vec::new();
        for (from, until) in stop_points(&s) {
            let tr = policy_run(&s, shipped_dmp(&s), until + 25.0, Some((from, until)), None);
            let Resumed { recovery, off, period, period_error } = resumed(&s, &tr, until);
            // Measured: recovery 0.86x, 19.6-27.1 mm off the path, period +0.000 %; restarting at
            // the demonstrated sample nearest the tool instead (Policy::reset), 23.5-47.9 mm.
            eprintln!(
                "dmp stop at {from:.2} s: recovery {recovery:.2}x, {:.1} mm off the path, period {:+.3} %",
                off * 1e3,
                period_error * 100.0
            );
            let at = format!("dmp stop at {from:.2} s");
            let checks = [
                ((0.5..=1.2).contains(&recovery), format!("{at}: resumed at {recovery}× the demonstration's peak")),
                (off < 0.030, format!("{at}: {:.1} mm off the figure-eight after the stop", off * 1e3)),
                (period_error.abs() < 0.0002, format!("{at}: period {period} s")),
            ];
            failed.extend(checks.into_iter().filter(|(ok, _)| !ok).map(|(_, why)| why));
        }
        assert!(failed.is_empty(), "{}", failed.join("\n"));
    }

    /// A start from holding at the start pose (after resting 0.3 to 4.1 s) and a start after a
    /// hold at twenty points of the cycle, in lockstep on the shipped config's policy and limits:
    /// no fault from the start on, no refused calibration, and one period after the start the
    /// tracking error (measured to desired) within 1.2× of the steady motion's.
    /// `-- a_start_raises --nocapture` prints each start's figures.
    #[test]
    fn a_start_raises_no_fault_and_tracks_as_in_steady_motion_within_a_period() {
        let s = crate::tempo::setup(&crate::repo_path("models/lemniscate"), &crate::repo_path("data/lemniscate.csv"))
            .unwrap();
        let period = s.reference.period;
        let starts = (0..20).map(|k| (0.0, 0.3 + 0.2 * k as f64));
        let after_holds = (0..20).map(|k| 12.0 + k as f64 * period / 20.0).map(|from| (from, from + 3.0));
        let mut failed = Vec::new();
        for (from, until) in starts.chain(after_holds) {
            let tr = shipped_run(&s, until + 6.0 * period, None, Some((from, until)));
            let tracking = |a: f64, b: f64| {
                let ks = tr.during(a, b);
                let d2 = ks.iter().map(|&k| (0..3).map(|i| (tr.pos[k][i] - tr.desired[k][i]).powi(2)).sum::<f64>());
                (d2.sum::<f64>() / ks.len() as f64).sqrt()
            };
            let (first, steady) =
                (tracking(until + period, until + 2.0 * period), tracking(until + 3.0 * period, until + 6.0 * period));
            let faults = tr.during(until, f64::INFINITY).iter().filter(|&&k| tr.faults[k] != 0).count();
            let start = if from == 0.0 {
                format!("start at {until:.1} s from the start pose")
            } else {
                format!("hold at {from:.2} s, start at {until:.2} s")
            };
            eprintln!(
                "{start}: {faults} fault ticks, {} refused calibrations, tracking {:.1} mm a period after the start, {:.1} mm steady",
                tr.calibrations_refused,
                first * 1e3,
                steady * 1e3
            );
            if faults > 0 || tr.calibrations_refused > 0 || first > 1.2 * steady {
                failed.push(start);
            }
        }
        assert!(failed.is_empty(), "{failed:#?}");
    }

    /// The operator's hold and start, in lockstep on the shipped config's policy and limits:
    /// `isochronctl hold` at six points of the figure-eight's third period, `start` 6 s later.
    #[test]
    fn a_hold_brings_the_robot_to_rest_within_half_a_second_and_a_start_resumes_in_tempo() {
        let s = crate::tempo::setup(&crate::repo_path("models/lemniscate"), &crate::repo_path("data/lemniscate.csv"))
            .unwrap();
        for from in [10.0, 11.3, 12.6, 13.9, 15.2, 16.5] {
            let until = from + 6.0;
            let tr = shipped_run(&s, until + 25.0, None, Some((from, until)));
            let moving = tr.peak_speed(&tr.during(from - 0.5, from));
            let rest = tr.peak_speed(&tr.during(from + 0.5, until));
            let joints = tr.during(from, until).iter().map(|&k| tr.joint_speed[k]).fold(0.0, f64::max);
            let recovery = tr.peak_speed(&tr.during(until, until + 5.0)) / s.demo_peak;
            let period =
                |a: f64| run_metrics::period_between(&tr.t, &tr.pos, a, a + 20.0).unwrap() / s.reference.period - 1.0;
            // From 2 s after the start: a crossing in the speed ramp's first second comes late
            // by design (up to half the ramp), which a window from the start counts as tempo.
            let (next, settled) = (period(until + 2.0), period(until + 5.0));
            // Measured (stop_s = 0.1 s): moving at up to 0.095-0.131 m/s in the 0.5 s before, at
            // rest 3.8-4.8 mm/s after 0.5 s (3-4 % of the speed; the last of it decays with the
            // simulated servo's 0.2 s lag), no joint faster than at the hold, recovery
            // 0.91x, period over 20 s from 2 s after the start -0.002 to -0.001 %, from 5 s on
            // -0.001 %.
            // The row of docs/RESULTS.md "Stops and restarts" (`-- a_hold_brings --nocapture`).
            eprintln!(
                "| {from:.1} | {moving:.3} | {:.1} | {joints:.3} | {recovery:.2}× | {:+.3} % | {:+.3} % |",
                rest * 1e3,
                next * 100.0,
                settled * 100.0
            );
            let at = format!("hold at {from} s");
            assert!(moving > 0.09, "{at}: the robot was moving at {moving} m/s");
            assert!(rest < 0.05 * moving && rest < 0.006, "{at}: the tool moved at {rest} m/s 0.5 s into the hold");
            assert!(joints <= s.shipped.limits.max_joint_speed, "{at}: a joint moved at {joints} rad/s");
            assert!((0.5..=1.2).contains(&recovery), "{at}: resumed at {recovery}x the demonstration's peak");
            assert!(next.abs() < 0.0002 && settled.abs() < 0.0002, "{at}: period {next:+e}, from 5 s on {settled:+e}");
        }
    }
}
