//! The closed-loop acceptance of a model: what the robot does with it, measured before anyone
//! brings it to a robot. The model runs on the simulated UR5e in lockstep, in the controller
//! isochrond builds from a daemon config (its feedback, limits and lifecycle), from the config's
//! start pose, in five scenarios:
//!
//! - **nominal**, 30 s after a start from the start pose: the tempo, the time-aligned error and
//!   drift against the demonstration, the desired path's distance from the demonstrated one, the
//!   faults and the peak speeds;
//! - **force noise** N(0, 150 N) at the tool, twelve seeds of 90 s: tempo and time-aligned error;
//! - **a control cut** of 6 s: the phase the latent runs on while the robot stands, the speed
//!   and the path of the released robot;
//! - **a push** of 300 N for 0.2 s: how soon the tool is back on its own path;
//! - **slow motion ×0.5**: the tempo and the error against the demonstration at half speed.
//!
//! The rhythmic DMP fitted to the same data runs the nominal, noise and slow scenarios beside it,
//! through the same controller: the baseline the time-aligned rows are judged against. Each
//! threshold is a constant below with the measurements it was chosen from (docs/training.md,
//! "The verdict"; docs/RESULTS.md, "The verdict").

use std::f64::consts::TAU;

use anyhow::{Context, Result, bail};
use isochron_control::policy::{DmpPolicy, Policy, TickParams};
use isochron_model::dmp::Dmp;
use isochron_model::observe::Observation;
use isochron_model::run_metrics::{self, PeriodicReference};
use isochron_model::{ModelCard, PhaseAmplitudeModel};
use isochron_runtime::config::DaemonConfig;
use ur5e::JointVec;

use crate::lockstep::{self, Conditions, Trace};

/// Samples of the scored traces: every control tick.
const SAMPLE_DT: f64 = lockstep::CONTROL_PERIOD;
/// The controller comes up holding at the start pose; the operator's start comes at this time
/// (s), as `isochronctl start` after `isochronctl wait --ready`.
pub const START_AT_S: f64 = 0.5;
/// The scored stretch of the nominal and noise runs starts this long after the start, 10 s into
/// the run as in `isochron-experiments tempo`: the start-up calibration (a second and a period)
/// done and the start's transient past.
const SETTLE_S: f64 = 9.5;
/// The nominal, noise and slow runs' length after the start (s).
const RUN_S: f64 = 30.0;
/// Force noise σ per axis, N (the paper's strongest; at 100 N every model measured kept its
/// tempo within 0.5 % and its error within 1.1× the DMP's, the undertrained ones included), and
/// the noise seeds its scores are averaged over (a single seed's tempo varied from −1.7 % to
/// +11 % on the shipped model).
pub const NOISE_N: f64 = 150.0;
pub const NOISE_SEEDS: [u64; 12] = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12];
/// The noise runs' length after the start (s): 80 s scored, sixteen periods. Under 150 N the
/// period read from 20 s of a robot's motion is no measurement: the DMP, on its own clock, read
/// −9.5 % and −22.9 % in 2 of 24 seeds and −1.5 % in their mean; from 80 s it read within
/// 0.12 % in each of 12.
pub const NOISE_RUN_S: f64 = 90.0;
/// Under noise the time-aligned error is the mean over windows of this length (s), each
/// aligned on its own: how closely the robot follows the motion, apart from the slow wander of
/// its phase under the pushes, which the tempo row scores (aligned once over 80 s, the shipped
/// model's error is 1.8× the DMP's, whose phase is a clock; in 20 s windows about 1.1×).
pub const NOISE_WINDOW_S: f64 = 20.0;
/// The cut: from, length (s after the start).
const CUT: (f64, f64) = (11.5, 6.0);
/// The push: at (s after the start), length (s), force in +y (N).
const PUSH: (f64, f64, f64) = (14.5, 0.2, 300.0);
/// Slow motion: the operator's speed, the run's length after the start and where its scored
/// stretch starts (s): three periods at half speed after the calibration's period.
const SLOW: f64 = 0.5;
const SLOW_RUN_S: f64 = 45.0;
const SLOW_SETTLE_S: f64 = 15.0;

/// The tempo may be off the demonstration's by this share, nominal and slowed (the rule of
/// `isochron-experiments lemniscate`; measured: eleven seeds of the shipped recipe within
/// 0.01 %, a card whose ω is 1 % high −0.99 %, 20 % high −16.75 %).
pub const MAX_TEMPO_ERROR: f64 = 0.005;
/// The time-aligned error, nominal and slowed, may be at most this many times the DMP's in the
/// same scenario (measured: the shipped model 0.88× nominal, 0.93× slowed; a card whose ω is
/// 20 % high 9.3×).
pub const MAX_ALIGNED_RATIO: f64 = 1.2;
/// The desired path may lie at most this far (m RMS) beyond the DMP's from the demonstrated
/// path, or at most twice the DMP's distance, whichever allows more (measured: the shipped model
/// 0.1 mm, the DMP 2.5 mm; y and z swapped in the card 37.7 mm, x and y 663 mm).
pub const MAX_DESIRED_EXCESS_M: f64 = 0.005;
/// Under the noise, the tempo may be off by this share and the time-aligned error may be this
/// many times the DMP's. Measured over the twelve seeds: the shipped model and ten other seeds
/// of its recipe −0.45 to +2.08 %, 1.02–1.26× (20, 50 and 200 iterations of it +0.7, +1.9,
/// +1.0 %, 1.2×, 1.3×, 1.1×: on these demonstrations a short training keeps its tempo under
/// noise as well); the shipped model in daemon configs whose feedback is mistuned: without the
/// noise weighting (`noise_rad = 0`) +8.8 %, 2.5×, a constant gain +3.8 %, 1.4×, neither nor the
/// schedule's filter +11.3 %, 3.3× (the residual filtered over 0.3 s instead of 1 s +3.2 %, 1.5×,
/// passes); the DMP within 0.1 %.
pub const MAX_NOISE_TEMPO_ERROR: f64 = 0.035;
pub const MAX_NOISE_ALIGNED_RATIO: f64 = 1.6;
/// After the cut the robot moves at between these times the demonstration's peak speed (the
/// rule of `isochron-experiments tempo`: faster, a robot catching up a desired motion that ran
/// on; slower, one that did not resume).
pub const MAX_RECOVERY: f64 = 1.2;
pub const MIN_RECOVERY: f64 = 0.5;
/// During the cut the latent phase may run on by at most this share of what open loop runs
/// (ω times the cut; measured: the shipped feedback 2 %, no feedback 100 %).
pub const MAX_CUT_ADVANCE: f64 = 0.25;
/// After the push the tool must be back within 5 mm of its own path within this (s; measured:
/// the shipped model 0.50 s, the baton 0.68 s; x and y swapped in the card 1.94 s, the baton's
/// card with ω 20 % high not back in 5 s).
pub const MAX_PUSH_RETURN_S: f64 = 2.0;
/// "Back on its path": within this of it (m).
const ON_PATH_M: f64 = 0.005;

/// The demonstration the runs are scored against: one run on its cycle, positions and
/// velocities at `dt`.
#[derive(Debug, Clone)]
pub struct Demonstration {
    pub pos: Vec<[f64; 3]>,
    pub vel: Vec<[f64; 3]>,
    pub dt: f64,
    /// The tempo to keep, s, where it is not this run's own: the mean period of a person's
    /// takes, whose tempo drifts from one to the next. None: this run's.
    pub period: Option<f64>,
}

/// One row of the acceptance: a figure, the model's and the baseline's, the rule and what to try
/// when it fails.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub name: &'static str,
    pub value: String,
    pub limit: String,
    pub pass: bool,
    /// What to try when it fails.
    pub fix: &'static str,
}

/// Every row of the acceptance, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct Acceptance {
    pub rows: Vec<Row>,
    /// How many lockstep runs it took.
    pub runs: usize,
    /// Wall time of the runs, s.
    pub seconds: f64,
}

/// The observables of the tool position in the world frame, and of its velocity: a tool-site
/// model's, and a rod's (the baton: its head held at the tool site, the tool pointed along the
/// rod to its tail).
pub const TOOL_SITE: [[&str; 3]; 2] = [["x", "y", "z"], ["head_x", "head_y", "head_z"]];
pub const TOOL_SITE_VELOCITY: [[&str; 3]; 2] = [["vx", "vy", "vz"], ["vhead_x", "vhead_y", "vhead_z"]];

/// Where a card holds the tool site's x, y and z (and, where it has them, their velocities):
/// the models the closed loop judges. None for any other card.
pub fn tool_site_columns(card: &ModelCard) -> Option<([usize; 3], Option<[usize; 3]>)> {
    let column = |name: &str| card.observables.iter().position(|o| o == name);
    let find =
        |names: &[&str; 3]| -> Option<[usize; 3]> { Some([column(names[0])?, column(names[1])?, column(names[2])?]) };
    TOOL_SITE.iter().zip(&TOOL_SITE_VELOCITY).find_map(|(p, v)| Some((find(p)?, find(v))))
}

/// What to try, by row.
const FIX_START: &str =
    "set lifecycle.start_pose to where the demonstrations start, or demonstrate from the start pose";
const FIX_TEMPO: &str =
    "train longer, or give more demonstrations on the cycle; check the card's ω against the data's period";
const FIX_PATH: &str = "train longer, or give more demonstrations; check the order of the card's observables";
const FIX_NOISE: &str = "train longer, or lower feedback.gain in the daemon config";
const FIX_CUT: &str = "the feedback must be on (see the cycle round trip); train longer";
const FIX_PUSH: &str = "give demonstrations with pushes, or train longer";
const FIX_LIMITS: &str = "demonstrate within the daemon's [limits], or lower the speed";

/// A scenario's run: the policy in the daemon config's controller from the start pose, started
/// at [`START_AT_S`].
struct Scenario {
    duration: f64,
    noise: f64,
    cut: Option<(f64, f64)>,
    push: Option<(f64, f64, [f64; 3])>,
    speed: f64,
    seed: u64,
}

impl Scenario {
    fn calm() -> Self {
        Self { duration: START_AT_S + RUN_S, noise: 0.0, cut: None, push: None, speed: 1.0, seed: 7 }
    }
}

fn run(cfg: &DaemonConfig, policy: Box<dyn Policy>, obs: Observation, s: &Scenario) -> Result<Trace> {
    let c = Conditions {
        duration: s.duration,
        noise_sigma: s.noise,
        cut: s.cut,
        push: s.push,
        stop: None,
        hold: Some((0.0, START_AT_S)),
        gap: None,
        freeze: None,
        params: TickParams { speed: s.speed, scale: 1.0, feedback: cfg.feedback.enabled },
        seed: s.seed,
    };
    lockstep::run_controller(cfg.controller(policy, obs), JointVec::from(cfg.lifecycle.start_pose), &c, SAMPLE_DT)
}

/// The timed scores of one run over [from, ∞) against `r`.
struct Timed {
    period: Option<f64>,
    aligned: Option<run_metrics::Alignment>,
    /// RMS distance of the desired path from the demonstrated one, m.
    desired_m: f64,
    /// The time-aligned RMS error in [`NOISE_WINDOW_S`] windows, each aligned on its own, m.
    windowed_m: Option<f64>,
    /// The periods the mean is of (one a run).
    periods: Vec<f64>,
}

fn timed(tr: &Trace, r: &PeriodicReference, from: f64) -> Timed {
    let ks = tr.during(from, f64::INFINITY);
    let desired: Vec<usize> = ks.iter().copied().filter(|&k| tr.desired[k][0].is_finite()).collect();
    let period = run_metrics::aligned_period(&tr.t, &tr.pos, r, from, f64::INFINITY);
    Timed {
        period,
        aligned: run_metrics::time_aligned(&tr.t, &tr.pos, r, from, f64::INFINITY),
        desired_m: if desired.is_empty() {
            f64::INFINITY
        } else {
            run_metrics::orbit_rms(&tr.desired, &desired, r.orbit())
        },
        windowed_m: windowed_rms(tr, r, from),
        periods: period.into_iter().collect(),
    }
}

/// The mean time-aligned RMS error over the whole [`NOISE_WINDOW_S`] windows of the run from
/// `from` (None: no whole window, or one that cannot be aligned).
pub fn windowed_rms(tr: &Trace, r: &PeriodicReference, from: f64) -> Option<f64> {
    let end = tr.t.last().copied()?;
    let starts: Vec<f64> =
        (0..).map(|k| from + k as f64 * NOISE_WINDOW_S).take_while(|a| a + NOISE_WINDOW_S <= end + 1e-9).collect();
    let rms = starts
        .iter()
        .map(|&a| run_metrics::time_aligned(&tr.t, &tr.pos, r, a, a + NOISE_WINDOW_S).map(|al| al.rms_m))
        .collect::<Option<Vec<f64>>>()?;
    (!rms.is_empty()).then(|| rms.iter().sum::<f64>() / rms.len() as f64)
}

impl Timed {
    /// The mean of each score over runs (a period or an alignment missing in any run: None).
    fn mean(all: Vec<Timed>) -> Timed {
        let n = all.len().max(1) as f64;
        let period = all.iter().map(|t| t.period).sum::<Option<f64>>().map(|p| p / n);
        let aligned = all.iter().map(|t| t.aligned).collect::<Option<Vec<_>>>().map(|a| {
            let mut m = a[0];
            m.rms_m = a.iter().map(|a| a.rms_m).sum::<f64>() / n;
            m.drift_s = a.iter().map(|a| a.drift_s).sum::<f64>() / n;
            m
        });
        let windowed = all.iter().map(|t| t.windowed_m).sum::<Option<f64>>().map(|w| w / n);
        Timed {
            period,
            aligned,
            desired_m: all.iter().map(|t| t.desired_m).sum::<f64>() / n,
            windowed_m: windowed,
            periods: all.into_iter().flat_map(|t| t.periods).collect(),
        }
    }
}

fn mm(v: f64) -> String {
    if v.is_finite() { format!("{:.1} mm", 1e3 * v) } else { "—".into() }
}

/// A tempo row: the period against `expected`, within `max`.
fn tempo_row(name: &'static str, t: &Timed, expected: f64, max: f64) -> Row {
    let (value, pass) = match t.period {
        Some(p) => {
            let e = p / expected - 1.0;
            (format!("period {p:.3} s ({:+.2} %) against {expected:.3} s", 100.0 * e), e.abs() <= max)
        }
        None => ("no period read (the robot does not cycle)".into(), false),
    };
    Row { name, value, limit: format!("within {:.1} %", 100.0 * max), pass, fix: FIX_TEMPO }
}

/// A time-aligned row: the model's error against the DMP's, at most `max` times it.
fn aligned_row(name: &'static str, model: &Timed, dmp: &Timed, max: f64, fix: &'static str) -> Row {
    let (m, d) = (model.aligned.map_or(f64::INFINITY, |a| a.rms_m), dmp.aligned.map_or(f64::INFINITY, |a| a.rms_m));
    let drift = model.aligned.map_or(String::new(), |a| format!(", drift {:+.0} ms", 1e3 * a.drift_s));
    Row {
        name,
        value: format!("{}{drift}; the DMP {}", mm(m), mm(d)),
        limit: format!("≤ {max}× the DMP's"),
        pass: m <= max * d,
        fix,
    }
}

/// Runs the acceptance of the model in `model_dir`: `cfg` is the daemon config it would run
/// in (its `model` and `policy` are replaced), `demo` the demonstration it is scored against,
/// `dmp` the baseline fitted to the same data.
pub fn accept(model_dir: &std::path::Path, cfg: &DaemonConfig, demo: &Demonstration, dmp: &Dmp) -> Result<Acceptance> {
    let started = std::time::Instant::now();
    let model = PhaseAmplitudeModel::load(model_dir)?;
    let card = model.card().clone();
    if tool_site_columns(&card).is_none() {
        bail!(
            "the closed loop judges models of the tool site (x, y, z) or of a rod held by its head (head_x, …); {} observes {:?}",
            card.name,
            card.observables
        );
    }
    let cfg =
        DaemonConfig { model: model_dir.to_path_buf(), policy: ipc_types::PolicyKind::PhaseAmplitude, ..cfg.clone() };
    // A torus: the slowest frequency, whose period spans the whole pattern.
    let omega = card.omega.iter().copied().fold(f64::INFINITY, f64::min);
    let period = TAU / omega;
    let retimed = |r: PeriodicReference, speed: f64| match demo.period {
        Some(p) => r.retimed(p / speed),
        None => r,
    };
    let reference = PeriodicReference::from_demonstration(&demo.pos, demo.dt, period)
        .context("the demonstration needs two periods after its first")?;
    let reference = retimed(reference, 1.0);
    let slow_ref = PeriodicReference::from_demonstration(&demo.pos, demo.dt / SLOW, period / SLOW)
        .context("the demonstration needs two periods after its first")?;
    let slow_ref = retimed(slow_ref, SLOW);
    let k0 = (period / demo.dt).round() as usize;
    let demo_peak = run_metrics::peak_speed(&demo.vel, &(k0..demo.vel.len()).collect::<Vec<_>>());
    let obs = Observation::for_card(&card, cfg.tool.rod_axis)?;

    let pa = || -> Result<Box<dyn Policy>> {
        Ok(Box::new(cfg.phase_amplitude(PhaseAmplitudeModel::load(model_dir)?, obs.clone())?))
    };
    let baseline = || -> Result<Box<dyn Policy>> { Ok(Box::new(DmpPolicy::new(dmp.clone(), obs.clone())?)) };
    let noisy: Vec<Scenario> = NOISE_SEEDS
        .iter()
        .map(|&seed| Scenario { noise: NOISE_N, seed, duration: START_AT_S + NOISE_RUN_S, ..Scenario::calm() })
        .collect();
    let slow = Scenario { speed: SLOW, duration: START_AT_S + SLOW_RUN_S, ..Scenario::calm() };
    let t = |s: f64| START_AT_S + s;
    let cut =
        Scenario { duration: t(CUT.0 + CUT.1 + 5.0), cut: Some((t(CUT.0), t(CUT.0 + CUT.1))), ..Scenario::calm() };
    let push = Scenario {
        duration: t(PUSH.0 + 5.0),
        push: Some((t(PUSH.0), t(PUSH.0 + PUSH.1), [0.0, PUSH.2, 0.0])),
        ..Scenario::calm()
    };
    // Independent runs, on every core: the model's, then the DMP's.
    let calm = Scenario::calm();
    let mut jobs: Vec<(bool, &Scenario)> = vec![(true, &calm), (true, &slow), (true, &cut), (true, &push)];
    jobs.extend(noisy.iter().map(|s| (true, s)));
    jobs.extend([(false, &calm), (false, &slow)]);
    jobs.extend(noisy.iter().map(|s| (false, s)));
    let runs = jobs.len();
    let mut traces = run_all(&jobs, &pa, &baseline, &cfg, &obs)?.into_iter();
    let mut next = || traces.next().expect("one trace a run");
    let (nominal, slowed, cut_tr, push_tr) = (next(), next(), next(), next());
    let noise: Vec<Trace> = noisy.iter().map(|_| next()).collect();
    let (dmp_nominal, dmp_slow) = (next(), next());
    let dmp_noise: Vec<Trace> = noisy.iter().map(|_| next()).collect();

    let from = t(SETTLE_S);
    let (m, d) = (timed(&nominal, &reference, from), timed(&dmp_nominal, &reference, from));
    let over_seeds = |trs: &[Trace]| Timed::mean(trs.iter().map(|tr| timed(tr, &reference, from)).collect());
    let (mn, dn) = (over_seeds(&noise), over_seeds(&dmp_noise));
    let slow_from = t(SLOW_SETTLE_S);
    let (ms, ds) = (timed(&slowed, &slow_ref, slow_from), timed(&dmp_slow, &slow_ref, slow_from));
    let mut rows = Vec::new();

    rows.push(start_row(&nominal));
    rows.push(tempo_row("tempo", &m, reference.period, MAX_TEMPO_ERROR));
    rows.push(aligned_row("time-aligned error", &m, &d, MAX_ALIGNED_RATIO, FIX_PATH));
    let allowed = (2.0 * d.desired_m).max(d.desired_m + MAX_DESIRED_EXCESS_M);
    rows.push(Row {
        name: "desired path",
        value: format!("{} from the demonstrated path; the DMP {}", mm(m.desired_m), mm(d.desired_m)),
        limit: format!("≤ {} (the DMP's + {}, or twice it)", mm(allowed), mm(MAX_DESIRED_EXCESS_M)),
        pass: m.desired_m <= allowed,
        fix: FIX_PATH,
    });
    rows.push(limits_row(&nominal, demo_peak, cfg.limits.max_joint_speed));
    rows.push(noise_tempo_row(&mn, &dn, reference.period));
    rows.push(noise_error_row(&mn, &dn));
    rows.push(cut_row(&cut_tr, omega, &reference, demo_peak));
    rows.push(push_row(&nominal, &push_tr, from, reference.period));
    rows.push(tempo_row("tempo slowed ×0.5", &ms, slow_ref.period, MAX_TEMPO_ERROR));
    rows.push(aligned_row("error slowed ×0.5", &ms, &ds, MAX_ALIGNED_RATIO, FIX_PATH));
    Ok(Acceptance { rows, runs, seconds: started.elapsed().as_secs_f64() })
}

/// The tempo under noise: the mean period over the seeds, the seed furthest off beside it.
fn noise_tempo_row(model: &Timed, dmp: &Timed, expected: f64) -> Row {
    let mut row = tempo_row("tempo under noise", model, expected, MAX_NOISE_TEMPO_ERROR);
    row.fix = FIX_NOISE;
    let worst =
        model.periods.iter().map(|p| p / expected - 1.0).fold(0.0, |w: f64, e| if e.abs() > w.abs() { e } else { w });
    let dmp_period = dmp.period.map_or("—".into(), |p| format!("{p:.3} s"));
    row.value = format!(
        "{}, the mean of {} seeds (furthest {:+.2} %); the DMP {dmp_period}",
        row.value,
        NOISE_SEEDS.len(),
        100.0 * worst
    );
    row
}

/// The error under noise: the model's windowed time-aligned error against the DMP's.
fn noise_error_row(model: &Timed, dmp: &Timed) -> Row {
    let (m, d) = (model.windowed_m.unwrap_or(f64::INFINITY), dmp.windowed_m.unwrap_or(f64::INFINITY));
    Row {
        name: "error under noise",
        value: format!("{} in {NOISE_WINDOW_S:.0} s windows, each aligned on its own; the DMP {}", mm(m), mm(d)),
        limit: format!("≤ {MAX_NOISE_ALIGNED_RATIO}× the DMP's"),
        pass: m <= MAX_NOISE_ALIGNED_RATIO * d,
        fix: FIX_NOISE,
    }
}

/// Runs the jobs (the model's policy or the DMP's, the scenario) on one worker per core, each
/// taking the next job when it is done. One thread a core, not one a job: a robot process
/// beside the verdict (a simulator, a daemon) keeps its share of the CPUs (with a thread per
/// job it got 2 in 31, fell behind real time and ran the robot slow through the RTDE bridge).
fn run_all(
    jobs: &[(bool, &Scenario)],
    pa: &(dyn Fn() -> Result<Box<dyn Policy>> + Sync),
    baseline: &(dyn Fn() -> Result<Box<dyn Policy>> + Sync),
    cfg: &DaemonConfig,
    obs: &Observation,
) -> Result<Vec<Trace>> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get()).min(jobs.len()).max(1);
    let next = AtomicUsize::new(0);
    let results: Vec<Vec<(usize, Result<Trace>)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&(is_model, s)) = jobs.get(k) else { break done };
                        let policy = if is_model { pa() } else { baseline() };
                        done.push((k, policy.and_then(|p| run(cfg, p, obs.clone(), s))));
                    }
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_default()).collect()
    });
    let mut traces: Vec<Option<Result<Trace>>> = (0..jobs.len()).map(|_| None).collect();
    for (k, r) in results.into_iter().flatten() {
        traces[k] = Some(r);
    }
    traces.into_iter().map(|t| t.unwrap_or_else(|| Err(anyhow::anyhow!("a lockstep run panicked")))).collect()
}

/// The start: accepted at the start pose, and no fault in its first seconds.
fn start_row(nominal: &Trace) -> Row {
    let first = nominal.during(START_AT_S, START_AT_S + 2.0);
    let start_faults = first.iter().filter(|&&k| nominal.faults[k] != 0).count();
    Row {
        name: "start",
        value: match &nominal.start_refused {
            Some(why) => format!("refused: {why}"),
            None => format!(
                "from the start pose, {start_faults} fault ticks in its first 2 s{}",
                fault_names(nominal, &first)
            ),
        },
        limit: "accepted, no fault".into(),
        pass: nominal.start_refused.is_none() && start_faults == 0,
        fix: FIX_START,
    }
}

/// The faults raised on the samples `ks`, by name (" (limit, …)"), or nothing where none was.
fn fault_names(tr: &Trace, ks: &[usize]) -> String {
    let bits = ks.iter().fold(0, |b, &k| b | tr.faults[k]);
    if bits == 0 { String::new() } else { format!(" ({})", ipc_types::fault::names(bits).join(", ")) }
}

/// Speeds and limits over the nominal run.
fn limits_row(nominal: &Trace, demo_peak: f64, max_joint_speed: f64) -> Row {
    let ks = nominal.during(START_AT_S, f64::INFINITY);
    let faults = ks.iter().filter(|&&k| nominal.faults[k] != 0).count();
    let joint = ks.iter().map(|&k| nominal.joint_speed[k]).fold(0.0, f64::max);
    Row {
        name: "limits",
        value: format!(
            "{faults} fault ticks{}; tool up to {:.3} m/s ({:.2}× the demonstration's), joints {joint:.2} rad/s",
            fault_names(nominal, &ks),
            nominal.peak_speed(&ks),
            nominal.peak_speed(&ks) / demo_peak
        ),
        limit: format!("no fault, joints ≤ {:.2} rad/s", max_joint_speed),
        pass: faults == 0 && joint <= max_joint_speed,
        fix: FIX_LIMITS,
    }
}

/// The cut: how far the phase ran on while the robot stood, and how the robot came back.
fn cut_row(cut_tr: &Trace, omega: f64, reference: &PeriodicReference, demo_peak: f64) -> Row {
    let t = |s: f64| START_AT_S + s;
    let (a, b) = (t(CUT.0), t(CUT.0 + CUT.1));
    let advance = cut_tr.phase_advance(a, b);
    let open_loop = omega * CUT.1;
    let after = cut_tr.during(b, b + 5.0);
    let recovery = cut_tr.peak_speed(&after) / demo_peak;
    let off = run_metrics::orbit_max(&cut_tr.pos, &after, reference.orbit());
    Row {
        name: "control cut 6 s",
        value: format!(
            "phase ran on {advance:.2} rad ({:.0} % of open loop); then {recovery:.2}× the demonstration's speed, {} off its path",
            100.0 * advance / open_loop,
            mm(off)
        ),
        limit: format!("≤ {:.0} % of open loop, {MIN_RECOVERY}–{MAX_RECOVERY}×", 100.0 * MAX_CUT_ADVANCE),
        pass: advance.abs() <= MAX_CUT_ADVANCE * open_loop && (MIN_RECOVERY..=MAX_RECOVERY).contains(&recovery),
        fix: FIX_CUT,
    }
}

/// The push, against the run's own path before it (the nominal run's, identical until then):
/// from the scored stretch's start, or a whole period before the push where that is longer (a
/// rod's bar is longer than the stretch).
fn push_row(nominal: &Trace, push_tr: &Trace, from: f64, period: f64) -> Row {
    let t = |s: f64| START_AT_S + s;
    let (p0, p1) = (t(PUSH.0), t(PUSH.0 + PUSH.1));
    let own: Vec<[f64; 3]> = nominal.during(from.min(p0 - period), p0).iter().map(|&k| nominal.pos[k]).collect();
    let dist: Vec<(f64, f64)> = push_tr
        .during(p0, f64::INFINITY)
        .iter()
        .map(|&k| (push_tr.t[k], run_metrics::distance_to_orbit(&push_tr.pos[k], &own)))
        .collect();
    let peak = dist.iter().map(|d| d.1).fold(0.0, f64::max);
    let back = dist.iter().filter(|(_, d)| *d > ON_PATH_M).map(|d| d.0).fold(p1, f64::max) - p0;
    let settled = dist.last().is_some_and(|d| d.1 <= ON_PATH_M);
    Row {
        name: "push 300 N × 0.2 s",
        value: if settled {
            format!("{} off its path at most, back within {} after {back:.2} s", mm(peak), mm(ON_PATH_M))
        } else {
            format!("{} off its path at most, not back within {} in 5 s", mm(peak), mm(ON_PATH_M))
        },
        limit: format!("back within {MAX_PUSH_RETURN_S} s"),
        pass: settled && back <= MAX_PUSH_RETURN_S,
        fix: FIX_PUSH,
    }
}
