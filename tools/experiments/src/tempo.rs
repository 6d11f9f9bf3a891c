//! Feedback and tempo on the lemniscate: the trade-off between keeping the demonstrated
//! period on the nominal cycle and holding the phase in a control cut, for constant gains with
//! and without lag compensation and for the residual-scheduled, noise-weighted gain the
//! daemon ships (`config/isochrond.toml`, read as it is).
//!
//! Each feedback setting runs from the simulator config's `initial_q` at rest (where
//! `isochronctl demo` starts the robot), in lockstep:
//! - nominal, `duration` s: the realised period of the tool's x (upward crossings), the
//!   time-aligned error against the periodic demonstration after one best shift, and the drift
//!   of the best shift from the first to the last third (scored from t = 10 s, after the
//!   start-up calibration);
//! - the same under 100 N force noise at the tool: period and time-aligned error;
//! - a 6 s control cut from t = 12 s and from every twentieth of a period after it: the largest
//!   latent phase advance during the cut against open loop (ω · 6 s), the largest peak tool
//!   speed in the 5 s after it against the demonstration's, and the farthest the tool strays
//!   from the demonstrated figure-eight in those 5 s (a robot catching up a desired motion that
//!   ran on cuts across it).

use std::path::Path;

use anyhow::{Context, Result};
use isochron_control::feedback::{CalibrationConfig, Gains};
use isochron_control::policy::{PhaseAmplitudePolicy, Policy, TickParams};
use isochron_model::PhaseAmplitudeModel;
use isochron_model::observe::Observation;
use isochron_model::run_metrics::{self, PeriodicReference};
use isochron_runtime::config::DaemonConfig;
use ur5e::JointVec;

use crate::closed_loop::{self, Conditions, Trace};
use crate::{Budget, results};

const SAMPLE_DT: f64 = 0.02;
/// Where in the cycle the cuts start: this many points, evenly over one period (every 0.25 s
/// of the 5 s figure-eight). How the robot resumes depends strongly on where it stopped (in
/// eighths of a period the shipped model's recovery ranged from 0.91× to 2.09× before the
/// tool-lead bound); four points missed the worst, and eight missed a stalled restart of a
/// faster-amplitude model that twenty found (docs/RESULTS.md).
const CUT_PHASES: usize = 20;

/// One feedback setting of the sweep.
#[derive(Debug, Clone, Copy)]
pub struct Setting {
    pub label: &'static str,
    /// None: feedback off.
    pub gain: Option<f64>,
    /// Compensate the calibrated lag (start-up calibration).
    pub lag_aware: bool,
    /// Schedule: fraction of g on small residuals, the threshold (rad) and the residual's
    /// low-pass (s); None: constant.
    pub schedule: Option<(f64, f64, f64)>,
    /// Harmonics of the phase residual the calibration subtracts (0: its mean only).
    pub harmonics: usize,
    /// Gains per latent as g/ω₀ · [ω, λ] instead of uniform.
    pub scaled: bool,
    /// The feedback of `config/isochrond.toml` as it ships (the fields above are ignored).
    pub shipped: bool,
    /// Noise weighting of the gain (rad; 0: none).
    pub noise_rad: f64,
    /// The model's amplitudes decay as trained (`min_decay_rate = 0`) instead of the shipped
    /// config's floor, which every other row runs.
    pub as_trained: bool,
    /// The shipped config with the encoder's own reading of a tool at rest
    /// (`rest_phase_from_position = false`).
    pub encoder_at_rest: bool,
}

/// What one setting scored.
#[derive(Debug, Clone)]
pub struct Score {
    /// The realised period; None where the run shows fewer than two cycles.
    pub period_s: Option<f64>,
    pub alignment: run_metrics::Alignment,
    /// The nominal run under 100 N force noise: period and time-aligned error (None where the
    /// run is too short to show them).
    pub noise_period_s: Option<f64>,
    pub noise_rms_m: Option<f64>,
    pub open_loop_advance: f64,
    /// Every cut, in the order of its start.
    pub cuts: Vec<Cut>,
    pub calibration: String,
}

/// One control cut of a setting.
#[derive(Debug, Clone, Copy)]
pub struct Cut {
    /// When it started, s.
    pub from: f64,
    /// The latent phase advance during it, rad.
    pub advance: f64,
    /// The peak tool speed in the 5 s after it against the demonstration's.
    pub recovery: f64,
    /// The farthest the tool strayed from the demonstrated orbit in those 5 s, m.
    pub off_path_m: f64,
}

impl Score {
    fn worst(&self, f: impl Fn(&Cut) -> f64) -> f64 {
        self.cuts.iter().map(f).fold(f64::NEG_INFINITY, f64::max)
    }

    /// The largest phase advance over the cuts (rad).
    pub fn worst_advance(&self) -> f64 {
        self.worst(|c| c.advance)
    }

    /// The highest recovery ratio over the cuts.
    pub fn worst_recovery(&self) -> f64 {
        self.worst(|c| c.recovery)
    }

    /// The lowest recovery ratio over the cuts (far below 1: a robot that did not resume).
    pub fn best_recovery(&self) -> f64 {
        -self.worst(|c| -c.recovery)
    }

    /// The farthest the tool strayed from the path after any cut (m).
    pub fn worst_off_path(&self) -> f64 {
        self.worst(|c| c.off_path_m)
    }
}

pub struct Setup {
    pub(crate) model_dir: std::path::PathBuf,
    pub(crate) obs: Observation,
    latent_dim: usize,
    phases: usize,
    omega: f64,
    pub(crate) reference: PeriodicReference,
    pub(crate) demo_peak: f64,
    /// The daemon's shipped config.
    pub(crate) shipped: DaemonConfig,
    pub(crate) q0: JointVec,
}

pub fn setup(model_dir: &Path, demo_csv: &Path) -> Result<Setup> {
    let model = PhaseAmplitudeModel::load(model_dir)?;
    let card = model.card().clone();
    let obs = Observation::for_card(&card, isochron_model::observe::DEFAULT_ROD_AXIS)?;
    let ds = closed_loop::demonstrations(&card, demo_csv)?;
    let d = &ds.trajectories[0].data;
    let n = card.observables.len();
    let pos: Vec<[f64; 3]> = d.chunks_exact(n).map(|r| [r[0], r[1], r[2]]).collect();
    let reference = PeriodicReference::from_demonstration(&pos, ds.dt, 5.0)
        .context("demonstration 0 needs two periods after 5 s")?;
    let k5 = (5.0 / ds.dt) as usize;
    let vel: Vec<[f64; 3]> = d.chunks_exact(n).map(|r| [r[3], r[4], r[5]]).collect();
    let demo_peak = run_metrics::peak_speed(&vel, &(k5..vel.len()).collect::<Vec<_>>());
    Ok(Setup {
        model_dir: model_dir.to_path_buf(),
        obs,
        latent_dim: card.latent_dim,
        phases: card.phases,
        omega: card.omega[0],
        reference,
        demo_peak,
        shipped: DaemonConfig::load(&crate::repo_path("config/isochrond.toml"))?,
        // Where `isochronctl demo` starts the robot, so that the two give the same figures.
        q0: {
            let path = crate::repo_path("config/ur5e-sim.toml");
            JointVec::from(ur5e_sim::config::SimConfig::load(&path)?.initial_q)
        },
    })
}

fn policy(s: &Setup, set: &Setting) -> Result<Box<dyn Policy>> {
    let model = PhaseAmplitudeModel::load(&s.model_dir)?;
    let min_decay_rate = if set.as_trained { 0.0 } else { s.shipped.min_decay_rate };
    if set.shipped {
        let mut cfg = DaemonConfig { min_decay_rate, ..s.shipped.clone() };
        cfg.feedback.rest_phase_from_position &= !set.encoder_at_rest;
        return Ok(Box::new(cfg.phase_amplitude(model, s.obs.clone())?));
    }
    let model = model.with_min_decay(min_decay_rate);
    let g = set.gain.unwrap_or(0.0);
    let mut gains = if set.scaled {
        Gains::scaled(g, model.flow().omega(), model.flow().lambda())
    } else {
        Gains::uniform(g, s.latent_dim, s.phases)
    };
    if let Some((fraction, threshold, filter)) = set.schedule {
        gains = gains.scheduled(fraction, threshold, filter);
    }
    gains.noise_rad = set.noise_rad;
    let p = PhaseAmplitudePolicy::new(model, s.obs.clone(), gains);
    Ok(Box::new(if set.lag_aware {
        p.with_calibration(CalibrationConfig { at_startup: true, harmonics: set.harmonics, ..Default::default() })
    } else {
        p
    }))
}

fn calibration_note(tr: &Trace) -> String {
    tr.calibration.clone().unwrap_or_else(|| "—".into())
}

/// Runs one setting: nominal and cut.
pub fn score(s: &Setup, set: &Setting, duration: f64, cuts: usize) -> Result<Score> {
    let params = TickParams { speed: 1.0, scale: 1.0, feedback: set.gain.is_some() || set.shipped };
    let nominal = Conditions { params, ..Conditions::calm(duration) };
    let tr = closed_loop::run(policy(s, set)?, s.obs.clone(), s.q0, &nominal, SAMPLE_DT)?;
    let from = 10.0;
    let period_s = run_metrics::period_between(&tr.t, &tr.pos, from, f64::INFINITY);
    let alignment = run_metrics::time_aligned(&tr.t, &tr.pos, &s.reference, from, f64::INFINITY)
        .context("the nominal run is too short to score")?;
    let noisy = Conditions { noise_sigma: 100.0, ..nominal };
    let tn = closed_loop::run(policy(s, set)?, s.obs.clone(), s.q0, &noisy, SAMPLE_DT)?;
    let noise_period_s = run_metrics::period_between(&tn.t, &tn.pos, from, f64::INFINITY);
    let noise_rms_m = run_metrics::time_aligned(&tn.t, &tn.pos, &s.reference, from, f64::INFINITY).map(|a| a.rms_m);
    // The cut at `cuts` points spread over one period from t = 12 s: the worst counts.
    let cut_len = 6.0;
    let mut each = Vec::new();
    for k in 0..cuts {
        let cut_from = 12.0 + k as f64 * s.reference.period / cuts as f64;
        let cut =
            Conditions { duration: cut_from + cut_len + 8.0, cut: Some((cut_from, cut_from + cut_len)), ..nominal };
        let tc = closed_loop::run(policy(s, set)?, s.obs.clone(), s.q0, &cut, SAMPLE_DT)?;
        let after = tc.during(cut_from + cut_len, cut_from + cut_len + 5.0);
        let advance = tc.phase_advance(cut_from, cut_from + cut_len);
        let recovery = run_metrics::peak_speed(&tc.vel, &after) / s.demo_peak;
        let off_path_m = run_metrics::orbit_max(&tc.pos, &after, s.reference.orbit());
        each.push(Cut { from: cut_from, advance, recovery, off_path_m });
    }
    Ok(Score {
        period_s,
        alignment,
        noise_period_s,
        noise_rms_m,
        open_loop_advance: s.omega * cut_len,
        cuts: each,
        calibration: calibration_note(&tr),
    })
}

/// The settings of the sweep: the paper's plain feedback, the lag compensation with a mean
/// bias and with the harmonics, constant and scheduled gains, and the shipped config.
pub fn settings(quick: bool) -> Vec<Setting> {
    let base = Setting {
        label: "off",
        gain: None,
        lag_aware: false,
        schedule: None,
        harmonics: 0,
        scaled: false,
        shipped: false,
        noise_rad: 0.0,
        as_trained: false,
        encoder_at_rest: false,
    };
    let plain = |g| Setting { label: "plain", gain: Some(g), ..base };
    let mean =
        |g, schedule| Setting { label: "lag-aware, mean bias", gain: Some(g), lag_aware: true, schedule, ..base };
    // The rows below subtract four harmonics of the residual.
    let wave =
        |g, schedule| Setting { label: "lag-aware", gain: Some(g), lag_aware: true, schedule, harmonics: 4, ..base };
    let shipped = Setting { label: "shipped config", shipped: true, ..base };
    // Scheduled rows keep the nominal gain β·g at 0.075 1/s and low-pass the residual over
    // 0.3 s; `weighted` adds the noise weighting.
    let sched = |g: f64, rho0| Setting { label: "+ schedule", ..wave(g, Some((0.075 / g, rho0, 0.3))) };
    let weighted = |sigma0| Setting { label: "+ schedule + noise weight", noise_rad: sigma0, ..sched(5.0, 0.15) };
    let filtered = |filter_s| Setting { schedule: Some((0.015, 0.15, filter_s)), ..weighted(0.02) };
    if quick {
        return vec![base, plain(1.5), shipped];
    }
    vec![
        base,
        plain(Gains::continuous_from_step(1e-3, 0.05)),
        plain(Gains::continuous_from_step(5e-2, 0.05)),
        plain(1.5),
        mean(0.3, None),
        mean(1.5, None),
        wave(0.3, None),
        wave(1.5, None),
        wave(5.0, None),
        sched(1.5, 0.15),
        sched(3.0, 0.15),
        sched(5.0, 0.15),
        sched(7.0, 0.15),
        sched(10.0, 0.15),
        sched(5.0, 0.1),
        sched(5.0, 0.25),
        Setting { label: "+ schedule", ..wave(5.0, Some((0.005, 0.15, 0.3))) },
        Setting { label: "+ schedule", ..wave(5.0, Some((0.03, 0.15, 0.3))) },
        Setting { label: "+ schedule", ..wave(5.0, Some((0.015, 0.15, 0.1))) },
        Setting { label: "+ schedule", ..wave(5.0, Some((0.015, 0.15, 0.6))) },
        weighted(0.01),
        weighted(0.02),
        weighted(0.05),
        weighted(0.1),
        Setting { label: "+ schedule + noise weight, scaled", scaled: true, ..weighted(0.02) },
        // The residual's filter with the noise weight: 0.3 s was shipped before 1 s.
        filtered(0.6),
        filtered(1.5),
        filtered(2.0),
        Setting { label: "shipped config, amplitudes as trained", as_trained: true, ..shipped },
        Setting { label: "shipped config, a tool at rest read by the encoder", encoder_at_rest: true, ..shipped },
        shipped,
    ]
}

/// A realised period against the reference's in %, followed by `unit` ("+0.01 %" with " %"),
/// or "—" where none was measured.
fn period_error(period_s: Option<f64>, reference_s: f64, unit: &str) -> String {
    period_s.map_or("—".into(), |p| format!("{:+.2}{unit}", 100.0 * (p / reference_s - 1.0)))
}

fn gain_text(s: &Setup, set: &Setting) -> String {
    match (set.shipped, set.gain) {
        (true, _) => format!("{}", s.shipped.feedback.gain),
        (false, Some(g)) => format!("{}", (g * 1e3).round() / 1e3),
        (false, None) => "—".into(),
    }
}

fn schedule_text(s: &Setup, set: &Setting) -> String {
    let f = &s.shipped.feedback;
    match (set.shipped, set.schedule) {
        (true, _) => {
            format!("{} / {} / {} / {}", f.nominal_fraction, f.threshold_rad, f.schedule_filter_s, f.noise_rad)
        }
        (false, Some((b, r, lp))) => format!("{} / {r} / {lp} / {}", (b * 1e4).round() / 1e4, set.noise_rad),
        (false, None) => "—".into(),
    }
}

pub fn run(b: &Budget) -> Result<String> {
    let s = setup(&b.lemniscate_model, &crate::repo_path("data/lemniscate.csv"))?;
    let duration = if b.quick { 30.0 } else { 60.0 };
    let mut rows = Vec::new();
    let mut shipped_cuts = Vec::new();
    for set in settings(b.quick) {
        let sc = score(&s, &set, duration, if b.quick { 1 } else { CUT_PHASES })?;
        let a = sc.alignment;
        rows.push(vec![
            set.label.to_string(),
            gain_text(&s, &set),
            schedule_text(&s, &set),
            sc.period_s.map_or("—".into(), |p| format!("{p:.3}")),
            period_error(sc.period_s, s.reference.period, ""),
            format!("{:.1}", 1e3 * a.rms_m),
            format!("{:.1} → {:.1}", 1e3 * a.first_rms_m, 1e3 * a.last_rms_m),
            format!("{:+.0}", 1e3 * a.drift_s),
            format!(
                "{} / {}",
                period_error(sc.noise_period_s, s.reference.period, " %"),
                sc.noise_rms_m.map_or("—".into(), |m| format!("{:.1}", 1e3 * m))
            ),
            format!("{:.0} %", 100.0 * sc.worst_advance() / sc.open_loop_advance),
            format!("{:.2}× / {:.2}×", sc.worst_recovery(), sc.best_recovery()),
            format!("{:.1}", 1e3 * sc.worst_off_path()),
            sc.calibration,
        ]);
        if set.shipped && !set.as_trained && !set.encoder_at_rest {
            shipped_cuts = sc
                .cuts
                .iter()
                .map(|c| {
                    vec![
                        format!("{:.3}", c.from),
                        format!("{:+.2} ({:.0} %)", c.advance, 100.0 * c.advance / sc.open_loop_advance),
                        format!("{:.2}×", c.recovery),
                        format!("{:.1}", 1e3 * c.off_path_m),
                    ]
                })
                .collect();
        }
    }
    Ok(format!(
        "Lemniscate, `{}`, in-process lockstep (50 Hz control, 500 Hz physics), from the \
         simulator config's `initial_q` (config/ur5e-sim.toml, where `isochronctl demo` starts), at rest. Nominal: {duration} s, scored from t = 10 s against \
         demonstration 0 repeated with its period {:.3} s. Cut: 6 s from t = 12 s and from every twentieth of a period after it, {CUT_PHASES} points (the worst is shown; `isochronctl demo --mode lockstep --anomaly-at T` with the same T gives the same figures). Lag-aware rows \
         calibrate at start-up (feedback off for at least 1 s and until the motion is on the model's cycle, then one period). \"time-aligned\": RMS tool error \
         after the one best shift; \"first → last third\": the same at that shift over the first and \
         last third; drift: best shift of the last third minus the first's (positive: falling \
         behind). Cut advance: latent phase advance during the cut against open loop; recovery: peak \
         tool speed in the 5 s after the cut against the demonstration's, at the worst and the best \
         of the cut points (a best far below 1× would be a robot that does not resume); off the path: the farthest the tool strays from the demonstrated figure-eight in those 5 s (a robot catching up a desired motion that ran on cuts across it). Every run has the daemon's limits, the tool-lead bound among them (config/isochrond.toml `[limits]`), and its floor under the amplitudes' decay (`min_decay_rate` = {} 1/s) unless the row says \"as trained\".\n\n{}\n\nThe shipped \
         config at each cut point:\n\n{}",
        b.lemniscate_model_name(),
        s.reference.period,
        s.shipped.min_decay_rate,
        results::table(
            &[
                "feedback",
                "g (1/s)",
                "schedule β / ρ₀ (rad) / low-pass (s) / σ₀ (rad)",
                "period (s)",
                "period error (%)",
                "time-aligned (mm)",
                "first → last third (mm)",
                "drift (ms)",
                "100 N noise: period error / time-aligned (mm)",
                "cut advance",
                "recovery worst / best",
                "off the path after the cut, worst (mm)",
                "calibration",
            ],
            &rows
        ),
        results::table(
            &["cut from (s)", "phase advance (rad)", "recovery", "off the path after it (mm)"],
            &shipped_cuts
        )
    ))
}
