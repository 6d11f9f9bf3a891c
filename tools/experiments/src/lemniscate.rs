//! The lemniscate on the UR5e (the paper's Figs. 6–7): the shipped phase-amplitude model
//! (trained by config/train/lemniscate.toml on data/lemniscate.csv) against the rhythmic DMP
//! fitted to the same demonstration, in four scenarios, in lockstep.
//!
//! The reference of every scenario is demonstration 0 (the unperturbed 20 s run, sampled every
//! 50 ms), transformed as the scenario demands:
//! - nominal and force noise: the demonstration itself, time-aligned;
//! - slow motion ×0.5: the demonstration played at half speed, ref(t) = demo(t/2);
//! - reshape ×0.5: the demonstration scaled by ½ about the model's centre (its mean position);
//! - control cut (6 s from t = 5 s, 30 s run): time alignment means nothing once the phase is
//!   meant to wait, so the score is the RMS distance from the demonstrated orbit after the cut,
//!   plus the peak tool speed after the cut relative to the demonstration's.
//!
//! Errors are tool-position errors in mm. Feedback gains are the paper's, converted to
//! continuous time: per-step 1e-3 (g = 0.020 1/s) in the time-aligned scenarios; in the cut, the
//! paper's 5e-2 (g = 1.026 1/s); in every scenario also the shipped daemon's feedback
//! (`config/isochrond.toml`: lag-aware, calibrated at start-up, scheduled gain, and its floor
//! under the amplitudes' decay). The paper-gain rows run the model's flow as trained.
//!
//! Beside the two policies, the servo's floor: demonstration 0 replayed as the desired motion
//! on its own clock ([`Replay`]), what a perfect imitation that ignores the forces on the tool
//! gets from this servo.

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Context, Result, bail};
use isochron_control::policy::{DmpPolicy, Gains, PhaseAmplitudePolicy, Policy, TickParams};
use isochron_model::PhaseAmplitudeModel;
use isochron_model::dmp::{Dmp, DmpParams};
use isochron_model::observe::Observation;
use isochron_model::run_metrics;
use ur5e::JointVec;

use crate::closed_loop::{self, Conditions, Trace};
use crate::figure::{self, Plot, Series};
use crate::{Budget, results};

const SAMPLE_DT: f64 = 0.05;
/// How long every demonstration runs before any push (`ur5e-sim demo lemniscate --push`
/// pushes from 4 s on).
const DEMO_UNPUSHED_S: f64 = 4.0;
/// The label of the servo's floor ([`Replay`]).
const REPLAY: &str = "demonstration replayed on its clock (the servo's floor)";

struct Setup {
    model_dir: std::path::PathBuf,
    obs: Observation,
    latent_dim: usize,
    dmp: Dmp,
    /// Demonstration 0: positions and velocities every 50 ms.
    demo_pos: Vec<[f64; 3]>,
    demo_vel: Vec<[f64; 3]>,
    q0: JointVec,
    centre: [f64; 3],
    /// The held-out demonstrations (perturbed starts): positions every 50 ms.
    heldout: Vec<Vec<[f64; 3]>>,
    /// The daemon's shipped config (`config/isochrond.toml`).
    shipped: isochron_runtime::config::DaemonConfig,
}

impl Setup {
    /// A position scaled by `scale` about the cycle's centre (the reshape transform).
    fn about_centre(&self, p: &[f64; 3], scale: f64) -> [f64; 3] {
        [0, 1, 2].map(|i| self.centre[i] + scale * (p[i] - self.centre[i]))
    }

    /// Demonstration 0 played at `speed` and scaled by `scale` about the centre, repeated: the
    /// reference of the time-aligned scores (period 5 s / speed).
    fn periodic(&self, speed: f64, scale: f64) -> Result<run_metrics::PeriodicReference> {
        let pos: Vec<[f64; 3]> = self.demo_pos.iter().map(|p| self.about_centre(p, scale)).collect();
        run_metrics::PeriodicReference::from_demonstration(&pos, SAMPLE_DT / speed, 5.0 / speed)
            .ok_or_else(|| anyhow::anyhow!("demonstration 0 needs two periods after 5 s"))
    }
}

fn setup(model_dir: &Path) -> Result<Setup> {
    let model = PhaseAmplitudeModel::load(model_dir)?;
    let card = model.card().clone();
    let obs = Observation::for_card(&card, isochron_model::observe::DEFAULT_ROD_AXIS)?;
    // The model's own demonstrations: trajectory 0 is the unperturbed run (the reference), the
    // ones after the training split are held out.
    let data = closed_loop::training_data(&card)?;
    let ds = closed_loop::demonstrations(&card, &data)?;
    if (ds.dt - SAMPLE_DT).abs() > 1e-9 || card.observables.len() != 6 {
        bail!("expected 6 observables at 50 ms in {}", data.display());
    }
    let omega = card.omega[0];
    let dmp = isochron_train::baseline::fit_dmp(&ds, 0, omega, DmpParams::default())?;
    let d = &ds.trajectories[0].data;
    let demo_pos: Vec<[f64; 3]> = d.chunks_exact(6).map(|r| [r[0], r[1], r[2]]).collect();
    let demo_vel: Vec<[f64; 3]> = d.chunks_exact(6).map(|r| [r[3], r[4], r[5]]).collect();
    let q0 = closed_loop::joints_at(demo_pos[0])?;
    let m = &card.normalisation.mean;
    let heldout = ds.trajectories[card.training.train_trajectories..]
        .iter()
        .map(|t| t.data.chunks_exact(6).map(|r| [r[0], r[1], r[2]]).collect())
        .collect();
    Ok(Setup {
        model_dir: model_dir.to_path_buf(),
        obs,
        latent_dim: card.latent_dim,
        dmp,
        demo_pos,
        demo_vel,
        q0,
        centre: [m[0], m[1], m[2]],
        heldout,
        shipped: isochron_runtime::config::DaemonConfig::load(&crate::repo_path("config/isochrond.toml"))?,
    })
}

/// A policy's own steady cycle on the robot: its motion over 10–20 s from the demonstration's
/// start, the orbit that "on the cycle" means for it (the servo's lag keeps any robot ~9 mm off
/// the demonstrated one).
fn own_cycle(s: &Setup, policy: Box<dyn Policy>) -> Result<Vec<[f64; 3]>> {
    let tr = closed_loop::run(policy, s.obs.clone(), s.q0, &Conditions::calm(20.0), SAMPLE_DT)?;
    Ok(tr.during(10.0, 20.0).iter().map(|&k| tr.pos[k]).collect())
}

fn pa(s: &Setup, g: f64) -> Result<Box<dyn Policy>> {
    let model = PhaseAmplitudeModel::load(&s.model_dir)?;
    Ok(Box::new(PhaseAmplitudePolicy::new(model, s.obs.clone(), Gains::uniform(g, s.latent_dim, 1))))
}

/// The phase-amplitude policy of `config/isochrond.toml`: its feedback and its floor under the
/// amplitudes' decay.
fn shipped(s: &Setup) -> Result<Box<dyn Policy>> {
    Ok(Box::new(s.shipped.phase_amplitude(PhaseAmplitudeModel::load(&s.model_dir)?, s.obs.clone())?))
}

/// The same with the model's amplitudes decaying as trained (`min_decay_rate = 0`).
fn shipped_as_trained(s: &Setup) -> Result<Box<dyn Policy>> {
    let cfg = isochron_runtime::config::DaemonConfig { min_decay_rate: 0.0, ..s.shipped.clone() };
    Ok(Box::new(cfg.phase_amplitude(PhaseAmplitudeModel::load(&s.model_dir)?, s.obs.clone())?))
}

fn dmp(s: &Setup, phase: f64) -> Result<Box<dyn Policy>> {
    Ok(Box::new(DmpPolicy::new(s.dmp.clone(), s.obs.clone())?.starting_at_phase(phase)))
}

/// The servo's floor: demonstration 0 itself as the desired motion, on its own clock (its first
/// period as recorded, then its steady period repeated), played at the tick's speed and scaled
/// about the centre by its scale. A perfect open-loop imitation with a perfect phase: what any
/// policy that asks for the demonstrated motion, and does not fight the forces on the tool, can
/// at best get from this servo. Its velocities are the positions' central differences.
struct Replay {
    steady: run_metrics::PeriodicReference,
    first: Vec<[f64; 3]>,
    centre: [f64; 3],
    clock: f64,
}

impl Replay {
    /// Starting on the demonstration's clock at `clock` (s; 0: its start at rest).
    fn new(s: &Setup, clock: f64) -> Result<Self> {
        Ok(Self {
            steady: s.periodic(1.0, 1.0)?,
            first: s.demo_pos[..=(5.0 / SAMPLE_DT).round() as usize].to_vec(),
            centre: s.centre,
            clock,
        })
    }

    fn at(&self, t: f64) -> [f64; 3] {
        interpolate(&self.first, t).unwrap_or_else(|| self.steady.at(t))
    }

    fn write(&self, p: &TickParams, out: &mut [f64]) {
        let h = 0.5 * SAMPLE_DT;
        let (x, a, b) = (self.at(self.clock), self.at(self.clock - h), self.at(self.clock + h));
        for i in 0..3 {
            out[i] = self.centre[i] + p.scale * (x[i] - self.centre[i]);
            out[3 + i] = p.scale * p.speed * (b[i] - a[i]) / (2.0 * h);
        }
    }
}

impl Policy for Replay {
    fn reset(&mut self, _x: &[f64]) -> Result<(), isochron_model::eval::EvalError> {
        Ok(())
    }
    fn tick(
        &mut self,
        _x: &[f64],
        dt: f64,
        p: &TickParams,
        out: &mut [f64],
    ) -> Result<(), isochron_model::eval::EvalError> {
        self.clock += p.speed * dt;
        self.write(p, out);
        Ok(())
    }
    fn phase(&self) -> f64 {
        TAU * self.clock / self.steady.period
    }
    /// Reported as the DMP is: a clock-driven motion without feedback.
    fn kind(&self) -> ipc_types::PolicyKind {
        ipc_types::PolicyKind::Dmp
    }
}

/// The replay from the demonstration's start at rest, or (`Some(φ)`) on its steady cycle at
/// the DMP phase φ.
fn replay(s: &Setup, phase: Option<f64>) -> Result<Box<dyn Policy>> {
    let clock = phase.map_or(0.0, |phase| 5.0 + phase / s.dmp.omega);
    Ok(Box::new(Replay::new(s, clock)?))
}

/// The DMP phase at the start of `demo`: its steady second half matched against
/// demonstration 0's (φ = ω t in demonstration 0's time), by the lag with the least squared
/// distance. Gives the baseline its best possible start.
fn start_phase(s: &Setup, demo: &[[f64; 3]]) -> f64 {
    let period = (std::f64::consts::TAU / s.dmp.omega / SAMPLE_DT).round() as usize;
    let window = 200..300.min(demo.len());
    // A candidate whose ω is low asks for lags past demonstration 0's end: only those it holds.
    let lags = period.min((s.demo_pos.len() + 1).saturating_sub(window.end));
    let lag = (0..lags)
        .min_by(|&a, &b| {
            let cost = |l: usize| -> f64 {
                window.clone().map(|k| (0..3).map(|i| (demo[k][i] - s.demo_pos[k + l][i]).powi(2)).sum::<f64>()).sum()
            };
            cost(a).total_cmp(&cost(b))
        })
        .unwrap_or(0);
    s.dmp.omega * SAMPLE_DT * lag as f64
}

/// Linear interpolation of positions sampled every 50 ms from t = 0, at time t (None outside
/// them).
fn interpolate(samples: &[[f64; 3]], t: f64) -> Option<[f64; 3]> {
    let u = t / SAMPLE_DT;
    let k = u.floor() as usize;
    if t < 0.0 || k + 1 >= samples.len() {
        return None;
    }
    let (a, b, f) = (samples[k], samples[k + 1], u - k as f64);
    Some([0, 1, 2].map(|i| a[i] + f * (b[i] - a[i])))
}

/// Linear interpolation of the demonstration at time t.
fn demo_at(s: &Setup, t: f64) -> Option<[f64; 3]> {
    interpolate(&s.demo_pos, t)
}

fn reference(s: &Setup, t: &[f64], speed: f64, scale: f64) -> Vec<[f64; 3]> {
    t.iter().map_while(|&t| demo_at(s, t * speed)).map(|p| s.about_centre(&p, scale)).collect()
}

struct Row {
    scenario: &'static str,
    policy: String,
    /// The measured tool against the reference, and the policy's desired position against it.
    robot_mm: f64,
    desired_mm: f64,
    extra: String,
}

/// The push scenario: for each policy a run without the push (its own orbit and tempo) and
/// one with it. Scored against the policy's own unpushed path: the peak distance in the 5 s
/// after the push, the time from the push until the tool stays within 5 mm of that path, and
/// the change of the best time shift against the demonstration from before the push to 5 s
/// after it (positive: the robot ends up behind its clock), as a phase (rad).
/// When the pushes come, and how long they last.
const PUSH_AT: f64 = 15.0;
const PUSH_S: f64 = 0.2;

/// The push runs' length: 30 s, or quick the 5 s after the push and one period after that, the
/// shortest run its figures fit.
fn push_duration(s: &Setup, quick: bool) -> f64 {
    if quick { PUSH_AT + 5.0 + TAU / s.dmp.omega + 0.5 } else { 30.0 }
}

fn push_rows(s: &Setup, duration: f64, paper_gain: f64) -> Result<Vec<Row>> {
    let (t_push, len) = (PUSH_AT, PUSH_S);
    let reference = s.periodic(1.0, 1.0)?;
    let mut rows = Vec::new();
    for force in [300.0, 400.0] {
        for (label, make) in [
            ("phase-amplitude, shipped feedback", 0usize),
            ("phase-amplitude, paper's nominal gain", 1),
            ("DMP", 2),
            (REPLAY, 3),
        ] {
            let policy = || -> Result<Box<dyn Policy>> {
                match make {
                    0 => shipped(s),
                    1 => pa(s, paper_gain),
                    2 => dmp(s, 0.0),
                    _ => replay(s, None),
                }
            };
            let base = Conditions::calm(duration);
            let calm = closed_loop::run(policy()?, s.obs.clone(), s.q0, &base, SAMPLE_DT)?;
            let pushed = Conditions { push: Some((t_push, t_push + len, [0.0, force, 0.0])), ..base };
            let tr = closed_loop::run(policy()?, s.obs.clone(), s.q0, &pushed, SAMPLE_DT)?;
            let own: Vec<[f64; 3]> = calm.during(10.0, t_push).iter().map(|&k| calm.pos[k]).collect();
            let dist: Vec<(f64, f64)> = tr
                .during(t_push, duration)
                .iter()
                .map(|&k| (tr.t[k], run_metrics::distance_to_orbit(&tr.pos[k], &own)))
                .collect();
            let peak = dist.iter().filter(|(t, _)| *t < t_push + 5.0).map(|d| d.1).fold(0.0, f64::max);
            let back = dist.iter().filter(|(_, d)| *d > 0.005).map(|d| d.0).fold(t_push, f64::max) - t_push;
            let before = run_metrics::time_aligned(&tr.t, &tr.pos, &reference, 10.0, t_push);
            let after = run_metrics::time_aligned(&tr.t, &tr.pos, &reference, t_push + 5.0, duration);
            let phase = match (before, after) {
                (Some(a), Some(b)) => {
                    format!("{:+.2} rad", TAU * reference.shift_change(a.shift_s, b.shift_s) / reference.period)
                }
                _ => "—".into(),
            };
            rows.push(Row {
                scenario: if force < 350.0 { "push 300 N × 0.2 s" } else { "push 400 N × 0.2 s" },
                policy: label.into(),
                robot_mm: 1e3 * peak,
                desired_mm: f64::NAN,
                extra: format!("back within 5 mm of its own path after {back:.2} s; phase change {phase}"),
            });
        }
    }
    Ok(rows)
}

/// The time after which the path `pos` (sampled every 50 ms over `duration` s) stays within
/// 5 mm of `orbit`; None if it never settles there.
fn arrival(pos: &[[f64; 3]], orbit: &[[f64; 3]], duration: f64) -> Option<f64> {
    let far = (0..pos.len()).filter(|&k| run_metrics::distance_to_orbit(&pos[k], orbit) > 0.005).last();
    match far {
        None => Some(0.0),
        Some(k) if (k + 1) as f64 * SAMPLE_DT >= duration - 1e-9 => None,
        Some(k) => Some((k + 1) as f64 * SAMPLE_DT),
    }
}

/// "0.8 s (median; max 12.7 s; never: 0)".
fn arrivals_summary(arrivals: &[Option<f64>]) -> String {
    let mut on: Vec<f64> = arrivals.iter().flatten().copied().collect();
    on.sort_by(f64::total_cmp);
    let never = arrivals.len() - on.len();
    let median = on.get(on.len().saturating_sub(1) / 2).map(|t| format!("{t:.1} s")).unwrap_or("—".into());
    let max = on.last().map(|t| format!("{t:.1} s")).unwrap_or("—".into());
    format!("{median} (median; max {max}; never: {never})")
}

fn xy(tr: &[[f64; 3]]) -> Vec<(f64, f64)> {
    tr.iter().map(|p| (p[0], p[1])).collect()
}

pub fn run(b: &Budget, figures: &Path) -> Result<String> {
    let s = setup(&b.lemniscate_model)?;
    let paper_other = Gains::continuous_from_step(1e-3, 0.05);
    let paper_anomaly = Gains::continuous_from_step(5e-2, 0.05);
    let duration = if b.quick { 8.0 } else { 30.0 };
    let mut rows = time_aligned_rows(&s, figures, duration, paper_other, b.quick)?;
    rows.extend(heldout_rows(&s, figures, duration, paper_other)?);
    // Pushes: a 0.2 s tool force pulse in +y at t = 15 s, at two strengths.
    let push_s = push_duration(&s, b.quick);
    rows.extend(push_rows(&s, push_s, paper_other)?);
    // The control cut.
    let (cut_from, cut_len) = (5.0, 6.0);
    // Quick: the cut and the 5 s after it that the recovery is scored over.
    let cut_duration = if b.quick { cut_from + cut_len + 5.5 } else { 30.0 };
    rows.extend(cut_rows(&s, figures, (cut_from, cut_len), cut_duration, paper_anomaly)?);
    let table_rows: Vec<Vec<String>> = rows
        .iter()
        .map(|r| {
            let mm = |v: f64| if v.is_nan() { "—".to_string() } else { format!("{v:.1}") };
            let (a, b) = (mm(r.robot_mm), mm(r.desired_mm));
            vec![r.scenario.to_string(), r.policy.clone(), a, b, r.extra.clone()]
        })
        .collect();
    Ok(format!(
        "Lemniscate on the simulated UR5e, in-process lockstep (controller at 50 Hz, physics at \
         500 Hz), {duration} s runs from the demonstration's start at rest (under force noise the \
         verdict's runs: {noise_seeds} seeds of {noise_run} s each); the cut runs {cut_duration} s. \
         Phase-amplitude: `{}`; DMP: {} basis functions fitted to demonstration 0 \
         (first period skipped) at the model's ω. \"Shipped feedback\": the policy of \
         `config/isochrond.toml`, its floor under the amplitudes' decay included; the other \
         phase-amplitude rows run the model's flow as trained. The servo's floor: demonstration 0 \
         replayed as the desired motion on its own clock, a perfect open-loop imitation. Score: RMS tool-position error (mm) against the \
         scenario's reference (see `tools/experiments/src/lemniscate.rs` for the definitions), of the \
         measured tool (robot) and of the policy's desired position (desired); for the cut, RMS \
         distance from the demonstrated orbit after the cut; for the pushes ({PUSH_S} s in +y at \
         t = {PUSH_AT} s, {push_s} s runs), the peak distance (robot column) from the policy's own unpushed path in \
         the 5 s after the push. Figures: \
         `docs/figures/lemniscate_*.{{png,svg}}`.\n\n{}",
        b.lemniscate_model_name(),
        s.dmp.centres.len(),
        results::table(&["scenario", "policy", "robot (mm)", "desired (mm)", "notes"], &table_rows),
        noise_seeds = noise_runs(b.quick, duration).0.len(),
        noise_run = noise_runs(b.quick, duration).1,
    ))
}

/// A scenario's conditions: `noise` N of force noise, the operator's speed and scale, the
/// feedback on.
fn conditions(duration: f64, noise: f64, speed: f64, scale: f64) -> Conditions {
    Conditions { noise_sigma: noise, params: TickParams { speed, scale, feedback: true }, ..Conditions::calm(duration) }
}

/// The force-noise runs: the verdict's seeds and length (`isochron_accept::acceptance`), or with
/// `--quick` two of its seeds of `duration`.
fn noise_runs(quick: bool, duration: f64) -> (&'static [u64], f64) {
    use isochron_accept::acceptance::{NOISE_RUN_S, NOISE_SEEDS};
    if quick { (&NOISE_SEEDS[..2], duration) } else { (&NOISE_SEEDS, NOISE_RUN_S) }
}

/// The time-aligned scenarios (nominal, force noise, slow motion, reshape): each policy's
/// error against the demonstration, its period, time-aligned error and size. Under force
/// noise the runs are the verdict's (`isochron_accept::acceptance`): every figure the mean over
/// its noise seeds, each run `NOISE_RUN_S` long, the time-aligned error in its windows (one
/// seed's tempo on the shipped model ranged from −1.7 % to +11 %, so a single run is no
/// measurement there); [`noise_runs`].
fn time_aligned_rows(s: &Setup, figures: &Path, duration: f64, paper_other: f64, quick: bool) -> Result<Vec<Row>> {
    use isochron_accept::acceptance::{NOISE_WINDOW_S, windowed_rms};
    let mut rows = Vec::new();
    for (name, stem, noise, speed, scale) in [
        ("nominal", "lemniscate_nominal", 0.0, 1.0, 1.0),
        ("force noise N(0, 100 N)", "lemniscate_noise", 100.0, 1.0, 1.0),
        ("force noise N(0, 150 N)", "lemniscate_noise_strong", 150.0, 1.0, 1.0),
        ("slow motion ×0.5", "lemniscate_slow", 0.0, 0.5, 1.0),
        ("reshape ×0.5", "lemniscate_reshape", 0.0, 1.0, 0.5),
    ] {
        let (seeds, duration): (&[u64], f64) = if noise > 0.0 { noise_runs(quick, duration) } else { (&[7], duration) };
        // Each policy's runs, one per seed: the paper's feedback, the shipped daemon's, the DMP,
        // the demonstration replayed.
        let mut runs: [Vec<Trace>; 4] = Default::default();
        for &seed in seeds {
            let c = Conditions { seed, ..conditions(duration, noise, speed, scale) };
            runs[0].push(closed_loop::run(pa(s, paper_other)?, s.obs.clone(), s.q0, &c, SAMPLE_DT)?);
            runs[1].push(closed_loop::run(shipped(s)?, s.obs.clone(), s.q0, &c, SAMPLE_DT)?);
            runs[2].push(closed_loop::run(dmp(s, 0.0)?, s.obs.clone(), s.q0, &c, SAMPLE_DT)?);
            runs[3].push(closed_loop::run(replay(s, None)?, s.obs.clone(), s.q0, &c, SAMPLE_DT)?);
        }
        let r = reference(s, &runs[0][0].t, speed, scale);
        // The tempo and the size: scored from the end of the start-up calibration (1 s + one
        // period at this speed) plus 1 s, against the demonstration played at `speed` and
        // scaled by `scale` — period 5 s / speed, the orbit `scale` times the size.
        let scored_from = 2.0 + TAU / (s.dmp.omega * speed);
        let periodic = s.periodic(speed, scale)?;
        let size = |pos: &[[f64; 3]]| -> f64 {
            let d2: f64 = pos.iter().map(|p| (0..2).map(|i| (p[i] - s.centre[i]).powi(2)).sum::<f64>()).sum();
            (d2 / pos.len().max(1) as f64).sqrt()
        };
        let demo_size = size(&s.demo_pos[100..]);
        let over_seeds = if seeds.len() > 1 { format!("; the mean over noise seeds {seeds:?}") } else { String::new() };
        for (policy, trs) in
            ["phase-amplitude", "phase-amplitude, shipped feedback", "DMP", REPLAY].into_iter().zip(&runs)
        {
            let n = trs.len() as f64;
            let mean = |f: &dyn Fn(&Trace) -> Option<f64>| trs.iter().map(f).sum::<Option<f64>>().map(|v| v / n);
            // Tempo, alignment and size need at least one period of the scored stretch.
            let scores = match trs[0].too_short(scored_from, f64::INFINITY, periodic.period) {
                Some(why) => format!("period, time-aligned error and size {why}"),
                None => {
                    // Read from the timing of the whole motion, as the verdict reads it (single
                    // crossings, which force noise multiplies, read the DMP, on its own clock,
                    // 3.7 % fast at 150 N); from the crossings where the run holds fewer than
                    // three half-period windows (slow motion).
                    let timed =
                        mean(&|tr| run_metrics::aligned_period(&tr.t, &tr.pos, &periodic, scored_from, f64::INFINITY));
                    let crossed =
                        || mean(&|tr| run_metrics::period_between(&tr.t, &tr.pos, scored_from, f64::INFINITY));
                    let period = match (timed, crossed()) {
                        (Some(p), _) => format!("{p:.3} s from the time alignment"),
                        (None, Some(p)) => format!("{p:.3} s from the crossings"),
                        (None, None) => "—".into(),
                    };
                    let aligned =
                        |tr: &Trace| run_metrics::time_aligned(&tr.t, &tr.pos, &periodic, scored_from, f64::INFINITY);
                    let rms = mean(&|tr| aligned(tr).map(|a| a.rms_m));
                    let drift = mean(&|tr| aligned(tr).map(|a| a.drift_s));
                    let windowed = mean(&|tr| windowed_rms(tr, &periodic, scored_from));
                    let aligned = match (rms, drift, windowed) {
                        (_, Some(drift), Some(w)) if noise > 0.0 => {
                            format!(
                                "{:.1} mm in {NOISE_WINDOW_S:.0} s windows each aligned on its own, drift {:+.0} ms",
                                1e3 * w,
                                1e3 * drift
                            )
                        }
                        (Some(rms), Some(drift), _) => {
                            format!("{:.1} mm after the best shift, drift {:+.0} ms", 1e3 * rms, 1e3 * drift)
                        }
                        _ => "—".into(),
                    };
                    let sized = mean(&|tr| {
                        let pos: Vec<[f64; 3]> =
                            tr.during(scored_from, f64::INFINITY).iter().map(|&k| tr.pos[k]).collect();
                        Some(size(&pos) / demo_size)
                    });
                    format!(
                        "period {period} (reference {:.3} s), time-aligned {aligned}, size ×{:.2}",
                        periodic.period,
                        sized.unwrap_or(f64::NAN)
                    )
                }
            };
            let faults = trs.iter().map(|tr| tr.fault_ticks).sum::<usize>() as f64 / n;
            rows.push(Row {
                scenario: name,
                policy: policy.into(),
                robot_mm: 1e3 * trs.iter().map(|tr| run_metrics::rms_distance(&tr.pos, &r)).sum::<f64>() / n,
                desired_mm: 1e3
                    * trs.iter().map(|tr| run_metrics::rms_distance(&tr.desired[1..], &r[1..])).sum::<f64>()
                    / n,
                extra: format!("{scores}; {faults:.0} ticks held or limited{over_seeds}"),
            });
        }
        figure::write(
            &figures.join(stem),
            &Plot {
                title: format!("Lemniscate, {name}: tool path (top view)"),
                x_label: "x (m)".into(),
                y_label: "y (m)".into(),
                series: vec![
                    Series::line("reference", xy(&r)),
                    Series::line("phase-amplitude", xy(&runs[0][0].pos)),
                    Series::line("DMP", xy(&runs[2][0].pos)),
                ],
            },
        )?;
    }
    Ok(rows)
}

/// Perturbed starts: the held-out demonstrations began from perturbed joint states; the robot
/// starts at rest where each began and is scored against it, transient included.
fn heldout_rows(s: &Setup, figures: &Path, duration: f64, paper_other: f64) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    let cond = |noise: f64, speed: f64, scale: f64| conditions(duration, noise, speed, scale);
    // Each policy's own cycle ([`own_cycle`]).
    let (orbit_pa, orbit_shipped, orbit_trained, orbit_dmp, orbit_replay) = (
        own_cycle(s, pa(s, paper_other)?)?,
        own_cycle(s, shipped(s)?)?,
        own_cycle(s, shipped_as_trained(s)?)?,
        own_cycle(s, dmp(s, 0.0)?)?,
        own_cycle(s, replay(s, None)?)?,
    );
    let labels = [
        "phase-amplitude",
        "phase-amplitude, shipped feedback",
        "phase-amplitude, shipped feedback, amplitudes decaying as trained",
        "DMP, phase given by the demonstration",
        "DMP, phase of the nearest sample",
        "demonstration 0 replayed at the phase given by the demonstration (the servo's floor)",
    ];
    // Per policy: Σ robot and desired RMS against the demonstration, Σ first-5-s RMS from it
    // and from the policy's cycle, the arrival times on the cycle (None: never), and the phase
    // errors once on it.
    let mut acc = vec![(0.0, 0.0, 0.0, 0.0, Vec::<Option<f64>>::new(), Vec::<f64>::new()); labels.len()];
    let mut demonstrated = Vec::new();
    let clock = s.periodic(1.0, 1.0)?;
    let demo_t: Vec<f64> = (0..s.demo_pos.len()).map(|k| k as f64 * SAMPLE_DT).collect();
    for (i, demo) in s.heldout.iter().enumerate() {
        let c = cond(0.0, 1.0, 1.0);
        let q = closed_loop::joints_at(demo[0])?;
        let tr_pa = closed_loop::run(pa(s, paper_other)?, s.obs.clone(), q, &c, SAMPLE_DT)?;
        let tr_shipped = closed_loop::run(shipped(s)?, s.obs.clone(), q, &c, SAMPLE_DT)?;
        let tr_trained = closed_loop::run(shipped_as_trained(s)?, s.obs.clone(), q, &c, SAMPLE_DT)?;
        let tr_dmp = closed_loop::run(dmp(s, start_phase(s, demo))?, s.obs.clone(), q, &c, SAMPLE_DT)?;
        let own = Box::new(DmpPolicy::new(s.dmp.clone(), s.obs.clone())?);
        let tr_own = closed_loop::run(own, s.obs.clone(), q, &c, SAMPLE_DT)?;
        let tr_replay = closed_loop::run(replay(s, Some(start_phase(s, demo)))?, s.obs.clone(), q, &c, SAMPLE_DT)?;
        // The demonstration itself: how soon the demonstrator's robot reached the cycle, the
        // transient the model imitates. Over its first 4 s only: half the runs were pushed,
        // from 4 s on (`ur5e-sim demo lemniscate --push`).
        let first4 = &demo[..demo.len().min((DEMO_UNPUSHED_S / SAMPLE_DT).round() as usize)];
        demonstrated.push(arrival(first4, &s.demo_pos[100..], SAMPLE_DT * first4.len() as f64));
        // The demonstration's phase on demonstration 0's clock: its best time shift over 1–4 s,
        // on the cycle and before any push (the demonstrator tracked a clock-driven reference,
        // so the shift holds for the whole run).
        let demo_shift = run_metrics::time_aligned(&demo_t[..demo.len()], demo, &clock, 1.0, DEMO_UNPUSHED_S)
            .context("a held-out demonstration shorter than 4 s")?
            .shift_s;
        for (j, (tr, orbit)) in [
            (&tr_pa, &orbit_pa),
            (&tr_shipped, &orbit_shipped),
            (&tr_trained, &orbit_trained),
            (&tr_dmp, &orbit_dmp),
            (&tr_own, &orbit_dmp),
            (&tr_replay, &orbit_replay),
        ]
        .into_iter()
        .enumerate()
        {
            let arrival = arrival(&tr.pos, orbit, duration);
            let first5 = tr.during(0.0, 5.0);
            let a = &mut acc[j];
            a.0 += run_metrics::rms_distance(&tr.pos, demo);
            a.1 += run_metrics::rms_distance(&tr.desired[1..], &demo[1..]);
            a.2 += run_metrics::rms_distance(&tr.pos[..first5.len()], &demo[..first5.len()]);
            a.3 += run_metrics::orbit_rms(&tr.pos, &first5, orbit);
            a.4.push(arrival);
            // The phase error once on the cycle (10 s to the end): the run's best shift on the
            // same clock against the demonstration's (positive: behind it).
            if let Some(al) = run_metrics::time_aligned(&tr.t, &tr.pos, &clock, 10.0, duration) {
                a.5.push(TAU * clock.shift_change(demo_shift, al.shift_s) / clock.period);
            }
        }
        if i == 0 {
            figure::write(
                &figures.join("lemniscate_heldout_start"),
                &Plot {
                    title: "Lemniscate, held-out perturbed start: tool path (top view)".into(),
                    x_label: "x (m)".into(),
                    y_label: "y (m)".into(),
                    series: vec![
                        Series::line("held-out demonstration", xy(demo)),
                        Series::line("phase-amplitude, shipped feedback", xy(&tr_shipped.pos)),
                        Series::line("DMP", xy(&tr_dmp.pos)),
                    ],
                },
            )?;
        }
    }
    let n = s.heldout.len().max(1) as f64;
    rows.push(Row {
        scenario: "held-out starts",
        policy: "the held-out demonstrations themselves (what the model imitates)".into(),
        robot_mm: f64::NAN,
        desired_mm: f64::NAN,
        extra: format!(
            "within 5 mm of demonstration 0's cycle after {}, scored over the first {DEMO_UNPUSHED_S} s (never: not by then)",
            arrivals_summary(&demonstrated)
        ),
    });
    for (label, (robot, desired, first_demo, first_cycle, arrivals, phase_errors)) in labels.iter().zip(acc) {
        let mean_abs = phase_errors.iter().map(|e| e.abs()).sum::<f64>() / phase_errors.len().max(1) as f64;
        let worst = phase_errors.iter().copied().fold(0.0f64, |w, e| if e.abs() > w.abs() { e } else { w });
        rows.push(Row {
            scenario: "held-out starts",
            policy: label.to_string(),
            robot_mm: 1e3 * robot / n,
            desired_mm: 1e3 * desired / n,
            extra: format!(
                "mean of {}: first 5 s {:.1} mm from the demonstration, {:.1} mm from its cycle; within 5 mm of its cycle after {}; phase on the cycle (10 s on) against the demonstration's: {:.2} rad off in the mean, worst {:+.2} (positive: behind)",
                s.heldout.len(),
                1e3 * first_demo / n,
                1e3 * first_cycle / n,
                arrivals_summary(&arrivals),
                mean_abs,
                worst
            ),
        });
    }
    Ok(rows)
}

/// The control cut `cut` = (from, length) s, in runs of `duration` s: how far each policy's
/// phase runs on, how fast and how far off the path the released robot goes.
fn cut_rows(
    s: &Setup,
    figures: &Path,
    (cut_from, cut_len): (f64, f64),
    cut_duration: f64,
    paper_anomaly: f64,
) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    let params = |speed: f64, scale: f64, feedback: bool| TickParams { speed, scale, feedback };
    let orbit: Vec<[f64; 3]> = s.demo_pos[100..].to_vec(); // after the first period
    let demo_peak =
        (100..s.demo_vel.len()).map(|k| s.demo_vel[k].iter().map(|v| v * v).sum::<f64>().sqrt()).fold(0.0, f64::max);
    let mut cut_traces: Vec<(String, Trace)> = Vec::new();
    for (label, policy, feedback) in [
        (format!("phase-amplitude, feedback g = {paper_anomaly:.3} (paper)"), pa(s, paper_anomaly)?, true),
        ("phase-amplitude, shipped feedback".to_string(), shipped(s)?, true),
        ("phase-amplitude, no feedback".to_string(), pa(s, 0.0)?, false),
        ("DMP".to_string(), dmp(s, 0.0)?, true),
    ] {
        let c = Conditions {
            cut: Some((cut_from, cut_from + cut_len)),
            params: params(1.0, 1.0, feedback),
            ..Conditions::calm(cut_duration)
        };
        let tr = closed_loop::run(policy, s.obs.clone(), s.q0, &c, SAMPLE_DT)?;
        let after = tr.during(cut_from + cut_len, f64::INFINITY);
        // How far the robot strays to catch up a desired motion that ran on.
        let off_path =
            run_metrics::orbit_max(&tr.pos, &tr.during(cut_from + cut_len, cut_from + cut_len + 5.0), &orbit);
        rows.push(Row {
            scenario: "control cut 6 s",
            policy: label.clone(),
            robot_mm: 1e3 * run_metrics::orbit_rms(&tr.pos, &after, &orbit),
            desired_mm: 1e3 * run_metrics::orbit_rms(&tr.desired, &after, &orbit),
            extra: format!(
                "peak speed after the cut {:.2}× demo, at most {:.1} mm off the path in the 5 s after it; phase advanced {:.2} rad during the cut{}",
                tr.peak_speed(&after) / demo_peak,
                1e3 * off_path,
                tr.phase_advance(cut_from, cut_from + cut_len),
                match (&tr.calibration, label.contains("shipped")) {
                    (Some(c), true) => format!("; calibration {c}"),
                    _ => String::new(),
                }
            ),
        });
        cut_traces.push((label, tr));
    }
    figure::write(
        &figures.join("lemniscate_cut"),
        &Plot {
            title: format!("Lemniscate, control cut {cut_from}–{} s: tool x(t)", cut_from + cut_len),
            x_label: "t (s)".into(),
            y_label: "x (m)".into(),
            series: cut_traces.iter().map(|(l, tr)| Series::line(l.clone(), tr.series(0))).collect(),
        },
    )?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The twenty held-out starts, in lockstep with the shipped config: with its floor under
    /// the amplitudes' decay the robot settles on its cycle within 2 s from every one, and the
    /// slowest of them settles sooner than with the flow as trained (λ down to 0.039 1/s, a
    /// 26 s time constant).
    #[test]
    fn the_decay_floor_brings_every_held_out_start_onto_its_cycle_within_two_seconds() {
        let s = setup(&crate::repo_path("models/lemniscate")).unwrap();
        let c = Conditions::calm(30.0);
        let slowest = |policy: fn(&Setup) -> Result<Box<dyn Policy>>| {
            let orbit = own_cycle(&s, policy(&s).unwrap()).unwrap();
            let mut worst = 0.0f64;
            for run in &s.heldout {
                let q = closed_loop::joints_at(run[0]).unwrap();
                let tr = closed_loop::run(policy(&s).unwrap(), s.obs.clone(), q, &c, SAMPLE_DT).unwrap();
                worst = worst.max(arrival(&tr.pos, &orbit, c.duration).unwrap_or(f64::INFINITY));
            }
            worst
        };
        let (floored, trained) = (slowest(shipped), slowest(shipped_as_trained));
        // Measured: 1.4 s with the floor (1 1/s), 2.7 s as trained (the model trained before the
        // phase anchor: 1.4 and 28.2 s).
        assert!(floored < 2.0, "with the floor: the slowest start on its cycle after {floored} s");
        assert!(trained > floored, "as trained: the slowest start on its cycle after {trained} s, floored {floored} s");
    }
}
