//! The baton task. The paper's motion-capture data is not public, so a synthetic conductor
//! stands in: a 3-beat bar at 30 beats per minute (bar 0.17 Hz, beat 0.51 Hz), the head and
//! tail of a 0.35 m rod, with human-like variability (tempo and amplitude drift as slow
//! Ornstein–Uhlenbeck processes) and 0.5 mm marker noise, captured at 360 Hz; each take starts
//! at rest and comes up to tempo in 1.5 s, as a conductor's preparatory gesture. Then the paper's
//! preprocessing: resample to 50 Hz, low-pass at 5 Hz (2nd-order Butterworth, run forward and
//! backward), velocities by central differences. Observables (12-D): head and tail positions
//! and velocities. Phase-amplitude with two phases against the DMP on held-out takes.
//!
//! Then the robot: it carries the rod by its head and follows the head model through a control
//! cut, and it follows a conductor whose tempo changes (accelerando and ritardando within
//! ±15 %), the latent fed back from the conductor's own marker.

use std::f64::consts::TAU;
use std::path::Path;

use anyhow::{Context, Result};
use biquad::{Biquad, Coefficients, DirectForm2Transposed, Q_BUTTERWORTH_F64, Type};
use isochron_control::policy::{DmpPolicy, Gains, PhaseAmplitudePolicy, Policy, TickParams};
use isochron_model::PhaseAmplitudeModel;
use isochron_model::dmp::DmpParams;
use isochron_model::eval::trajectory_rmse;
use isochron_model::observe::Observation;
use isochron_model::run_metrics;
use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

use crate::closed_loop::{self, Conditions};
use crate::figure::{self, Plot, Series};
use crate::jobs::{self, Job};
use crate::{Budget, results};

pub const CAPTURE_HZ: f64 = 360.0;
pub const CONTROL_HZ: f64 = 50.0;
pub const TAKE_S: f64 = 24.16;
pub const BAR_HZ: f64 = 0.17;
const ROD: f64 = 0.35;
pub const OBSERVABLES: [&str; 12] = [
    "head_x", "head_y", "head_z", "tail_x", "tail_y", "tail_z", "vhead_x", "vhead_y", "vhead_z", "vtail_x", "vtail_y",
    "vtail_z",
];

/// A slow Ornstein–Uhlenbeck process (unit variance, time constant `tau` s), sampled at `dt`.
fn ou(rng: &mut StdRng, n: usize, dt: f64, tau: f64) -> Vec<f64> {
    let normal = Normal::new(0.0, 1.0).expect("unit normal");
    let a = (-dt / tau).exp();
    let s = (1.0 - a * a).sqrt();
    let mut x = normal.sample(rng);
    (0..n)
        .map(|_| {
            x = a * x + s * normal.sample(rng);
            x
        })
        .collect()
}

/// One capture at 360 Hz: rows of [head xyz, tail xyz] in metres.
pub fn capture(seed: u64) -> Vec<[f64; 6]> {
    capture_with(seed, TAKE_S, &|_| 1.0).0
}

/// The follow scenario's conductor: one sine of ±15 % over 40 s (accelerando to +15 % at 10 s,
/// back, ritardando to −15 % at 30 s, back), a human conductor's range.
pub fn tempo_profile(t: f64) -> f64 {
    1.0 + 0.15 * (TAU * t / 40.0).sin()
}

/// How long the conductor takes to come up to tempo from rest (s).
pub const EASE_S: f64 = 1.5;

/// The conductor starts each take at rest: the bar's phase speed rises from 0 to the tempo
/// over [`EASE_S`] (a smoothstep), as a preparatory gesture does. So the takes hold the
/// transient from rest that a robot starts with; without it a two-phase model encodes a
/// robot at rest with its beat out of step with its bar (docs/RESULTS.md, "The
/// baton").
fn ease_in(t: f64) -> f64 {
    let u = (t / EASE_S).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// A capture of `duration_s` whose tempo is also scaled by `tempo(t)`: the rows at 360 Hz and
/// the bar phase (rad, unwrapped) after each row.
pub fn capture_with(seed: u64, duration_s: f64, tempo_factor: &dyn Fn(f64) -> f64) -> (Vec<[f64; 6]>, Vec<f64>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let n = (duration_s * CAPTURE_HZ).round() as usize;
    let dt = 1.0 / CAPTURE_HZ;
    let tempo = ou(&mut rng, n, dt, 4.0);
    let amp = ou(&mut rng, n, dt, 3.0);
    let noise = Normal::new(0.0, 5e-4).expect("noise");
    let mut phi = Normal::new(0.0, 1.0).expect("normal").sample(&mut rng) * 0.5;
    // The rod's head moves about the UR5e's home tool position, so the robot can carry it.
    let home = ur5e::tool_pose(&ur5e::JointVec::from(ur5e::HOME)).translation.vector;
    let centre = [home.x, home.y, home.z];
    let mut bar = Vec::with_capacity(n);
    let rows = (0..n)
        .map(|k| {
            // Tempo drifts by ±3 % and the gesture's size by ±6 % (1σ); the profile on top
            // (× 1 for the training takes, bit for bit).
            let t = k as f64 * dt;
            phi += TAU * BAR_HZ * (1.0 + 0.03 * tempo[k]) * tempo_factor(t) * ease_in(t) * dt;
            bar.push(phi);
            let (p0, p1) = (phi, 3.0 * phi);
            let a = 1.0 + 0.06 * amp[k];
            // Beat 1 down, 2 out to the right, 3 up and back: bar-rate sweep plus beat-rate bounce.
            let head = [
                centre[0] + a * (0.12 * p0.sin() + 0.035 * (p1 + 0.5).sin()),
                centre[1] + a * 0.03 * p0.cos(),
                centre[2] + a * (0.07 * p1.cos() + 0.03 * (p0 + 0.3).cos()),
            ];
            let u = [0.25 * (p0 + 0.4).sin(), -0.3 + 0.12 * p1.cos(), -1.0];
            let norm = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
            let mut row = [0.0; 6];
            for i in 0..3 {
                row[i] = head[i] + noise.sample(&mut rng);
                row[3 + i] = head[i] + ROD * u[i] / norm + noise.sample(&mut rng);
            }
            row
        })
        .collect();
    (rows, bar)
}

/// `x` (one value per 360 Hz capture row) at the 50 Hz samples [`preprocess`] makes.
fn at_control_rate(x: &[f64]) -> Vec<f64> {
    let n_out = ((x.len() - 1) as f64 * CONTROL_HZ / CAPTURE_HZ).floor() as usize + 1;
    (0..n_out)
        .map(|k| {
            let u = k as f64 * CAPTURE_HZ / CONTROL_HZ;
            let j = (u.floor() as usize).min(x.len() - 2);
            x[j] + (u - j as f64) * (x[j + 1] - x[j])
        })
        .collect()
}

/// Zero-phase low-pass: the biquad forward then backward, edges padded by odd reflection.
pub fn filtfilt(x: &[f64], cutoff_hz: f64, fs_hz: f64) -> Vec<f64> {
    // biquad 0.5.0's `from_params` divides f0 by 2·fs where it means fs/2 (a cutoff 4× too
    // low, caught by the test below); the Nyquist-normalised constructor is right.
    let coeffs = Coefficients::<f64>::from_normalized_params(Type::LowPass, 2.0 * cutoff_hz / fs_hz, Q_BUTTERWORTH_F64)
        .expect("cutoff below Nyquist");
    let pad = (3 * (fs_hz / cutoff_hz) as usize).min(x.len() - 1);
    let mut ext = Vec::with_capacity(x.len() + 2 * pad);
    ext.extend((1..=pad).rev().map(|k| 2.0 * x[0] - x[k]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|k| 2.0 * x[x.len() - 1] - x[x.len() - 1 - k]));
    let pass = |v: &mut Vec<f64>| {
        let mut f = DirectForm2Transposed::<f64>::new(coeffs);
        // Start from the steady state of the first sample, so the edge does not ring.
        for _ in 0..200 {
            f.run(v[0]);
        }
        for s in v.iter_mut() {
            *s = f.run(*s);
        }
        v.reverse();
    };
    pass(&mut ext);
    pass(&mut ext);
    ext[pad..pad + x.len()].to_vec()
}

/// The paper's preprocessing: 360 Hz capture → 50 Hz, low-pass 5 Hz, velocities. Rows of the
/// 12 observables.
pub fn preprocess(cap: &[[f64; 6]]) -> Vec<[f64; 12]> {
    let n_out = ((cap.len() - 1) as f64 * CONTROL_HZ / CAPTURE_HZ).floor() as usize + 1;
    let mut cols: Vec<Vec<f64>> = (0..6)
        .map(|i| {
            (0..n_out)
                .map(|k| {
                    let u = k as f64 * CAPTURE_HZ / CONTROL_HZ;
                    let j = (u.floor() as usize).min(cap.len() - 2);
                    let f = u - j as f64;
                    cap[j][i] + f * (cap[j + 1][i] - cap[j][i])
                })
                .collect()
        })
        .collect();
    for c in &mut cols {
        *c = filtfilt(c, 5.0, CONTROL_HZ);
    }
    let dt = 1.0 / CONTROL_HZ;
    (0..n_out)
        .map(|k| {
            let mut row = [0.0; 12];
            for i in 0..6 {
                row[i] = cols[i][k];
                let (a, b) = (k.saturating_sub(1), (k + 1).min(n_out - 1));
                row[6 + i] = (cols[i][b] - cols[i][a]) / ((b - a) as f64 * dt);
            }
            row
        })
        .collect()
}

/// The head's position and velocity columns, under the names the controller measures (the
/// robot carries the rod by its head: tool = head).
const HEAD: [(usize, &str); 6] = [(0, "x"), (1, "y"), (2, "z"), (6, "vx"), (7, "vy"), (8, "vz")];

/// Writes `takes` preprocessed takes in the trainer's CSV format: all 12 observables to
/// `path`, and the head alone (as x, y, z, vx, vy, vz) to `head_path`.
pub fn write_csv(path: &Path, head_path: &Path, takes: usize) -> Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d)?;
    }
    let mut w = csv::Writer::from_path(path)?;
    let mut wh = csv::Writer::from_path(head_path)?;
    let mut header = vec!["trajectory".to_string(), "t".to_string()];
    let mut head_header = header.clone();
    header.extend(OBSERVABLES.iter().map(|s| s.to_string()));
    head_header.extend(HEAD.iter().map(|h| h.1.to_string()));
    w.write_record(&header)?;
    wh.write_record(&head_header)?;
    for take in 0..takes {
        for (k, row) in preprocess(&capture(take as u64)).iter().enumerate() {
            let mut r = vec![take.to_string(), format!("{:.2}", k as f64 / CONTROL_HZ)];
            let mut rh = r.clone();
            r.extend(row.iter().map(|v| format!("{v:.6}")));
            rh.extend(HEAD.iter().map(|h| format!("{:.6}", row[h.0])));
            w.write_record(&r)?;
            wh.write_record(&rh)?;
        }
    }
    w.flush()?;
    wh.flush()?;
    Ok(())
}

pub fn run(b: &Budget, figures: &Path, work: &Path) -> Result<String> {
    write_csv(&crate::repo_path("data/baton.csv"), &crate::repo_path("data/baton_head.csv"), 8)?;
    let (mut cfg, text) = jobs::load("config/train/baton.toml")?;
    cfg.train.eval_every = 0;
    let (mut head_cfg, head_text) = jobs::load("config/train/baton_head.toml")?;
    head_cfg.train.eval_every = 0;
    let model_dir = work.join("baton");
    let head_dir = work.join("baton_head");
    let list = vec![
        Job {
            label: "baton".into(),
            cfg: cfg.clone(),
            config_text: text.clone(),
            iterations: b.baton_iters,
            out: Some(model_dir.clone()),
        },
        Job {
            label: "baton head".into(),
            cfg: head_cfg,
            config_text: head_text,
            iterations: b.baton_iters,
            out: Some(head_dir.clone()),
        },
    ];
    let outcomes = jobs::run(list, b.threads)?;
    let outcome = &outcomes[0];
    let model = PhaseAmplitudeModel::load(&model_dir)?;
    let pb = isochron_train::Problem::new(cfg, text)?;
    let omega0 = pb.omega.iter().cloned().fold(f64::INFINITY, f64::min);
    let dmp = isochron_train::baseline::fit_dmp(&pb.train, 0, omega0, DmpParams::default())?;
    let n = OBSERVABLES.len();
    let horizon = pb.cfg.train.eval_horizon();
    let (mut pa_sum, mut dmp_sum, mut windows) = (0.0, 0.0, 0);
    let mut fig = None;
    for t in &pb.test.trajectories {
        let len = t.data.len() / n;
        for start in (0..len.saturating_sub(horizon) + 1).step_by(100) {
            let truth = &t.data[start * n..(start + horizon) * n];
            let x0 = &truth[..n];
            let pa = model.rollout(x0, horizon)?;
            let dm = dmp.rollout(&dmp.start(x0), horizon, pb.dt, 1.0, &vec![1.0; n]);
            pa_sum += trajectory_rmse(truth, &pa, n);
            dmp_sum += trajectory_rmse(truth, &dm, n);
            windows += 1;
            if fig.is_none() {
                fig = Some((truth.to_vec(), pa, dm));
            }
        }
    }
    if let Some((truth, pa, dm)) = fig {
        let xz = |v: &[f64]| v.chunks_exact(n).map(|r| (r[0], r[2])).collect::<Vec<_>>();
        figure::write(
            &figures.join("baton_prediction"),
            &Plot {
                title: format!("Baton (synthetic): rod head, held-out take, {horizon}-step open-loop prediction"),
                x_label: "head x (m)".into(),
                y_label: "head z (m)".into(),
                series: vec![
                    Series::line("capture (preprocessed)", xz(&truth)),
                    Series::line("phase-amplitude", xz(&pa)),
                    Series::line("DMP", xz(&dm)),
                ],
            },
        )?;
    }
    let rows = vec![
        vec!["phase-amplitude (P = 2, M = 32)".into(), format!("{:.4}", pa_sum / windows as f64)],
        vec!["DMP (one phase at ω₀)".into(), format!("{:.4}", dmp_sum / windows as f64)],
    ];
    let follow = follow(b, &head_dir, &model_dir, figures)?;
    let tempo = follow_tempo(b, &head_dir, figures)?;
    Ok(format!(
        "Baton (synthetic conductor, see `tools/experiments/src/baton.rs`): 8 takes of {TAKE_S} s \
         (`data/baton.csv`), 6 train and 2 held out; config/train/baton.toml, {} iterations \
         ({:.0} s); estimated ω = {:?} Hz. Open-loop prediction RMSE over {windows} windows of \
         {horizon} steps (every 100 steps of the held-out takes), all 12 observables (m, m/s); \
         the paper's figures (proposed 0.080, DMP 0.094) are on its own capture. Figure: \
         `docs/figures/baton_prediction.*`.\n\n{}\n{follow}\n\n{tempo}",
        b.baton_iters,
        outcome.seconds,
        pb.omega.iter().map(|w| format!("{:.3}", w / TAU)).collect::<Vec<_>>(),
        results::table(&["policy", "prediction RMSE"], &rows)
    ))
}

/// What both robot scenarios run: the head model with the paper's scaled feedback (per-step
/// g = 0.02 at 20 ms, scaled by [ω, λ]/ω₀) plus `phi_ff` (None: zeros), the same model without
/// feedback, and the DMP fitted to the first head take; with the model's observation layout,
/// its slowest ω and the head takes.
struct HeadPolicies {
    obs: Observation,
    omega0: f64,
    takes: isochron_train::data::Dataset,
    train_takes: usize,
    with_feedback: Box<dyn Policy>,
    without: Box<dyn Policy>,
    dmp: Box<dyn Policy>,
}

/// The paper's baton feedback: per-step g = 0.02 at 20 ms, scaled by [ω, λ]/ω₀, plus `phi_ff`
/// (None: zeros).
fn paper_gains(card: &isochron_model::ModelCard, phi_ff: Option<Vec<f64>>) -> Gains {
    let g = Gains::continuous_from_step(0.02, 1.0 / CONTROL_HZ);
    let mut scaled = Gains::scaled(g, &card.omega, &card.lambda);
    if let Some(phi_ff) = phi_ff {
        scaled.phi_ff = phi_ff;
    }
    scaled
}

fn head_policies(head_dir: &Path, phi_ff: Option<Vec<f64>>) -> Result<HeadPolicies> {
    let model = PhaseAmplitudeModel::load(head_dir)?;
    let card = model.card().clone();
    let obs = Observation::for_card(&card, isochron_model::observe::DEFAULT_ROD_AXIS)?;
    let takes = closed_loop::demonstrations(&card, &crate::repo_path("data/baton_head.csv"))?;
    let omega0 = card.omega.iter().cloned().fold(f64::INFINITY, f64::min);
    let dmp = isochron_train::baseline::fit_dmp(&takes, 0, omega0, DmpParams::default())?;
    let scaled = paper_gains(&card, phi_ff);
    let off = Gains::uniform(0.0, card.latent_dim, card.phases);
    Ok(HeadPolicies {
        with_feedback: Box::new(PhaseAmplitudePolicy::new(PhaseAmplitudeModel::load(head_dir)?, obs.clone(), scaled)),
        without: Box::new(PhaseAmplitudePolicy::new(model, obs.clone(), off)),
        dmp: Box::new(DmpPolicy::new(dmp, obs.clone())?),
        obs,
        omega0,
        takes,
        train_takes: card.training.train_trajectories,
    })
}

/// The robot carries the rod by its head and follows the head model (trained on the head's
/// position and velocity) with the paper's scaled feedback (per-step g = 0.02 at 20 ms, scaled
/// by [ω, λ]/ω₀) and φ_ff = [0.3, 1.2] rad, through a 6 s control cut; against the same model
/// without feedback and the DMP.
fn follow(b: &Budget, head_dir: &Path, pose_dir: &Path, figures: &Path) -> Result<String> {
    let phi_ff = vec![0.3, 1.2];
    let HeadPolicies { obs, omega0, takes, train_takes, with_feedback, without, dmp } =
        head_policies(head_dir, Some(phi_ff.clone()))?;
    // The 12-D model: the rod's head and tail, so the robot orients the rod too.
    let pose_model = PhaseAmplitudeModel::load(pose_dir)?;
    let pose_card = pose_model.card().clone();
    let pose_obs = Observation::for_card(&pose_card, isochron_model::observe::DEFAULT_ROD_AXIS)?;
    let pose_gains = paper_gains(&pose_card, Some(phi_ff));
    let pose_takes = closed_loop::demonstrations(&pose_card, &crate::repo_path("data/baton.csv"))?;
    let rod = pose_obs.rod.context("the baton model observes a rod")?;
    let rows = pose_takes.trajectories[train_takes].data.chunks_exact(pose_card.n_obs());
    let take_heads: Vec<[f64; 3]> = rows.clone().map(|r| [r[0], r[1], r[2]]).collect();
    let take_tails: Vec<[f64; 3]> = rows.map(|r| [r[3], r[4], r[5]]).collect();
    let take = &takes.trajectories[train_takes].data;
    let path: Vec<[f64; 3]> = take.chunks_exact(6).map(|r| [r[0], r[1], r[2]]).collect();
    let peak = take.chunks_exact(6).map(|r| (r[3] * r[3] + r[4] * r[4] + r[5] * r[5]).sqrt()).fold(0.0, f64::max);
    let q0 = closed_loop::joints_at(path[0])?;
    let (cut_from, cut_len) = (8.0, 6.0);
    // Quick: the cut and the 5 s after it that the recovery is scored over.
    let duration = if b.quick { cut_from + cut_len + 5.5 } else { TAKE_S };
    // And the same model under the daemon's shipped baton config (lag-aware feedback).
    let mut shipped_cfg =
        isochron_runtime::config::DaemonConfig::load(&crate::repo_path("config/isochrond-baton.toml"))?;
    shipped_cfg.model = pose_dir.to_path_buf();
    let (shipped, _, shipped_obs) = shipped_cfg.build_policy()?;
    shipped_cfg.model = head_dir.to_path_buf();
    let (shipped_head, _, _) = shipped_cfg.build_policy()?;
    let policies: Vec<(&str, Box<dyn Policy>, &Observation, bool)> = vec![
        ("phase-amplitude, head and tail (12-D), config/isochrond-baton.toml", shipped, &shipped_obs, true),
        (
            "phase-amplitude, head and tail (12-D), scaled feedback + φ_ff",
            Box::new(PhaseAmplitudePolicy::new(pose_model, pose_obs.clone(), pose_gains)),
            &pose_obs,
            true,
        ),
        ("phase-amplitude, head (6-D), config/isochrond-baton.toml", shipped_head, &obs, true),
        ("phase-amplitude, head (6-D), scaled feedback + φ_ff", with_feedback, &obs, true),
        ("phase-amplitude, head (6-D), no feedback", without, &obs, false),
        ("DMP, head (6-D; phase of the nearest sample)", dmp, &obs, false),
    ];
    let mut rows = Vec::new();
    let mut traces = Vec::new();
    for (label, policy, obs, feedback) in policies {
        let c = Conditions {
            cut: Some((cut_from, cut_from + cut_len)),
            params: TickParams { speed: 1.0, scale: 1.0, feedback },
            seed: 3,
            ..Conditions::calm(duration)
        };
        let tr = closed_loop::run(policy, obs.clone(), q0, &c, 1.0 / CONTROL_HZ)?;
        let (before, after) = (tr.during(2.0, cut_from), tr.during(cut_from + cut_len, duration));
        let rms = |ks: &[usize]| 1e3 * run_metrics::orbit_rms(&tr.pos, ks, &path);
        let axes: Vec<[f64; 3]> = tr.rot.iter().map(|q| rod.axis_of(q)).collect();
        let axis = |ks: &[usize]| {
            run_metrics::rod_axis_rms(&tr.pos, &axes, ks, &take_heads, &take_tails, rod.length_m).to_degrees()
        };
        rows.push(vec![
            label.to_string(),
            format!("{:.1}", rms(&before)),
            format!("{:.1}", rms(&after)),
            format!("{:.1}", axis(&before)),
            format!("{:.1}", axis(&after)),
            format!("{:.2}×", tr.peak_speed(&after) / peak),
            format!("{:.2}", tr.phase_advance(cut_from, cut_from + cut_len)),
        ]);
        traces.push((label, tr));
    }
    figure::write(
        &figures.join("baton_follow"),
        &Plot {
            title: format!("Baton head on the UR5e, control cut {cut_from}–{} s: tool z(t)", cut_from + cut_len),
            x_label: "t (s)".into(),
            y_label: "z (m)".into(),
            series: traces.iter().map(|(l, tr)| Series::line(*l, tr.series(2))).collect(),
        },
    )?;
    Ok(format!(
        "**The robot follows the baton**, holding the rod by its head at the tool site (the rod \
         along the tool's z, straight down at home): the 12-D model above (head and tail: the \
         controller points the rod from head to tail, the roll held, within a 45° cone), and a \
         head model (config/train/baton_head.toml on `data/baton_head.csv`, the head's position \
         and velocity; the rod held straight down). {duration} s from the held-out take's first \
         head position at rest, the rod straight down, control cut {cut_from}–{} s. Head: RMS \
         distance (mm) of the tool from the held-out take's head path; axis: RMS angle (°) \
         between the robot's rod and the take's at the take's sample nearest in both head and \
         tail; the phase column is the first (bar) phase's advance during the cut (open loop: \
         {:.2} rad).\n\n{}",
        cut_from + cut_len,
        omega0 * cut_len,
        results::table(
            &[
                "policy",
                "head before the cut (2 s on)",
                "head after the cut",
                "axis before (°)",
                "axis after (°)",
                "peak speed after / take's",
                "phase during cut (rad)"
            ],
            &rows
        )
    ))
}

/// A policy fed by the conductor's marker instead of the robot: at control tick k it sees
/// `marker[k]` (the head's position and velocity, 50 Hz), whatever the robot does. The robot
/// then executes the decoded motion; the feedback couples the latent to the conductor.
struct FedByMarker {
    inner: Box<dyn Policy>,
    marker: Vec<[f64; 6]>,
    tick: usize,
}

impl FedByMarker {
    fn now(&self) -> [f64; 6] {
        self.marker[self.tick.min(self.marker.len() - 1)]
    }
}

impl Policy for FedByMarker {
    fn reset(&mut self, _robot: &[f64]) -> Result<(), isochron_model::eval::EvalError> {
        let x = self.now();
        self.inner.reset(&x)
    }
    fn tick(
        &mut self,
        _robot: &[f64],
        dt: f64,
        p: &TickParams,
        out: &mut [f64],
    ) -> Result<(), isochron_model::eval::EvalError> {
        let x = self.now();
        self.tick += 1;
        self.inner.tick(&x, dt, p, out)
    }
    fn phase(&self) -> f64 {
        self.inner.phase()
    }
    fn kind(&self) -> ipc_types::PolicyKind {
        self.inner.kind()
    }
    fn feedback(&self) -> Option<&dyn isochron_control::policy::Feedback> {
        self.inner.feedback()
    }
}

/// How long the tempo-changing conductor conducts (s): one profile period and a bit.
const FOLLOW_S: f64 = 44.0;
/// The seed of its capture (not one of the training or held-out takes).
const FOLLOW_SEED: u64 = 100;

/// The robot follows a conductor whose tempo changes (`tempo_profile`): the head model's latent
/// is fed back from the conductor's marker (scaled feedback as in the cut scenario, φ_ff = 0:
/// the marker is read now, no servo lies between it and the latent), and the robot executes
/// the decoded head. Scored by the bar phase's error against the conductor's over time, the
/// phase-amplitude model with and without the feedback and the DMP (open loop once started).
fn follow_tempo(b: &Budget, head_dir: &Path, figures: &Path) -> Result<String> {
    let HeadPolicies { obs, with_feedback, without, dmp, .. } = head_policies(head_dir, None)?;
    let duration = if b.quick { 12.0 } else { FOLLOW_S };
    let (cap, bar) = capture_with(FOLLOW_SEED, duration, &tempo_profile);
    let rows = preprocess(&cap);
    let bar = at_control_rate(&bar);
    let marker: Vec<[f64; 6]> = rows.iter().map(|r| [r[0], r[1], r[2], r[6], r[7], r[8]]).collect();
    let q0 = closed_loop::joints_at([marker[0][0], marker[0][1], marker[0][2]])?;
    let fed = |inner: Box<dyn Policy>| -> Box<dyn Policy> {
        Box::new(FedByMarker { inner, marker: marker.clone(), tick: 0 })
    };
    let policies: Vec<(&str, Box<dyn Policy>, bool)> = vec![
        ("phase-amplitude, scaled feedback from the marker", fed(with_feedback), true),
        ("phase-amplitude, no feedback", fed(without), false),
        ("DMP (phase of the marker's first sample)", fed(dmp), false),
    ];
    // The phase error is counted from t0 (the start's transient over): each policy's bar phase
    // advance against the conductor's, in rad (one bar is 2π).
    let t0 = 4.0;
    let k0 = (t0 * CONTROL_HZ) as usize;
    let mut rows_out = Vec::new();
    let mut series = Vec::new();
    for (label, policy, feedback) in policies {
        let c = Conditions {
            params: TickParams { speed: 1.0, scale: 1.0, feedback },
            seed: 3,
            ..Conditions::calm(duration)
        };
        let tr = closed_loop::run(policy, obs.clone(), q0, &c, 1.0 / CONTROL_HZ)?;
        let n = tr.t.len().min(bar.len());
        let err: Vec<(f64, f64)> =
            (k0..n).map(|k| (tr.t[k], (tr.phase[k] - tr.phase[k0]) - (bar[k] - bar[k0]))).collect();
        let worst = err.iter().map(|e| e.1.abs()).fold(0.0, f64::max);
        let rms = (err.iter().map(|e| e.1 * e.1).sum::<f64>() / err.len().max(1) as f64).sqrt();
        let end = err.last().map(|e| e.1).unwrap_or(f64::NAN);
        let ks: Vec<usize> = (k0..n).collect();
        let to_marker =
            (ks.iter().map(|&k| (0..3).map(|a| (tr.pos[k][a] - marker[k][a]).powi(2)).sum::<f64>()).sum::<f64>()
                / ks.len().max(1) as f64)
                .sqrt();
        rows_out.push(vec![
            label.to_string(),
            format!("{rms:.2}"),
            format!("{worst:.2}"),
            format!("{end:+.2}"),
            format!("{:.1}", 1e3 * to_marker),
        ]);
        series.push(Series::line(label, err));
    }
    figure::write(
        &figures.join("baton_tempo_follow"),
        &Plot {
            title: "Baton, a conductor who speeds up and slows down (±15 %): bar phase error against the conductor"
                .into(),
            x_label: "t (s)".into(),
            y_label: "phase error (rad)".into(),
            series,
        },
    )?;
    let nominal_drift = 0.15 * BAR_HZ * 40.0 * 2.0;
    Ok(format!(
        "**The robot follows a conductor who changes tempo** (a new take, seed {FOLLOW_SEED}, \
         {duration} s, the tempo × (1 + 0.15 sin(2π t / 40 s)) on top of the takes' drift: at \
         constant tempo the bar phase would fall up to {nominal_drift:.2} rad behind or ahead). The \
         head model's latent is fed back from the conductor's marker (per-step g = 0.02 at 20 ms \
         scaled by [ω, λ]/ω₀, φ_ff = 0); the robot, starting at rest at the marker's first point, \
         executes the decoded head. Phase error: each policy's bar-phase advance since t = {t0} s \
         minus the conductor's (rad; one bar is 2π); tool to marker: RMS distance of the robot's \
         tool from the conductor's head at the same time, from t = {t0} s (the servo's lag is in \
         it). Figure: `docs/figures/baton_tempo_follow.*`.\n\n{}",
        results::table(
            &["policy", "phase error RMS (rad)", "worst (rad)", "at the end (rad)", "tool to marker (mm)"],
            &rows_out
        )
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_low_pass_keeps_the_motion_and_removes_the_noise() {
        let fs = 50.0;
        let x: Vec<f64> =
            (0..1000).map(|k| (TAU * 0.5 * k as f64 / fs).sin() + 0.2 * (TAU * 15.0 * k as f64 / fs).sin()).collect();
        let y = filtfilt(&x, 5.0, fs);
        let slow: Vec<f64> = (0..1000).map(|k| (TAU * 0.5 * k as f64 / fs).sin()).collect();
        let err = (100..900).map(|k| (y[k] - slow[k]).abs()).fold(0.0, f64::max);
        assert!(err < 0.01, "residual {err}");
        // At the cutoff, forward + backward halves the amplitude (−3 dB twice).
        let at: Vec<f64> = (0..1000).map(|k| (TAU * 5.0 * k as f64 / fs).sin()).collect();
        let y = filtfilt(&at, 5.0, fs);
        let gain = (2.0 * y[200..800].iter().map(|v| v * v).sum::<f64>() / 600.0).sqrt();
        assert!((gain - 0.5).abs() < 0.02, "gain at the cutoff {gain}");
    }

    #[test]
    fn a_take_starts_at_rest_and_comes_up_to_tempo() {
        // The head's travel over the first 0.1 s, against its mean over 0.1 s windows of a bar
        // at tempo (the marker noise, 0.5 mm, is on both).
        let cap = capture(3);
        let n = (0.1 * CAPTURE_HZ) as usize;
        let travel = |k: usize| (0..3).map(|a| (cap[k + n][a] - cap[k][a]).powi(2)).sum::<f64>().sqrt();
        let windows: Vec<usize> = (0..59).map(|w| (5.0 * CAPTURE_HZ) as usize + w * n).collect();
        let at_tempo = windows.iter().map(|&k| travel(k)).sum::<f64>() / windows.len() as f64;
        assert!(travel(0) < 0.1 * at_tempo, "start {} m, at tempo {at_tempo} m", travel(0));
        assert_eq!(ease_in(0.0), 0.0);
        assert_eq!(ease_in(EASE_S), 1.0);
    }

    #[test]
    fn the_tempo_profile_moves_the_bar_phase_by_its_integral_and_the_takes_are_unchanged() {
        // A profile of 1 gives the training takes bit for bit.
        assert_eq!(capture_with(3, TAKE_S, &|_| 1.0).0, capture(3));
        // ±15 % over 40 s: after 20 s the bar is ahead of the plain take by ∫ 0.15 sin = 0.15 ·
        // 40/π of bar-time (the takes' own drift is the same draw in both).
        let (_, plain) = capture_with(7, 20.0, &|_| 1.0);
        let (_, fast) = capture_with(7, 20.0, &tempo_profile);
        let want = 0.15 * 40.0 / std::f64::consts::PI;
        let got = (fast.last().unwrap() - plain.last().unwrap()) / (TAU * BAR_HZ);
        assert!((got - want).abs() < 0.1 * want, "{got} s of bar-time ahead, want {want}");
        assert_eq!(at_control_rate(&plain).len(), preprocess(&capture_with(7, 20.0, &|_| 1.0).0).len());
    }

    #[test]
    fn preprocessing_gives_50_hz_rows_with_consistent_velocities() {
        let rows = preprocess(&capture(0));
        assert_eq!(rows.len(), (TAKE_S * CONTROL_HZ).round() as usize);
        // Rod length is kept (up to noise and filtering).
        for r in &rows {
            let l = ((r[0] - r[3]).powi(2) + (r[1] - r[4]).powi(2) + (r[2] - r[5]).powi(2)).sqrt();
            assert!((l - ROD).abs() < 0.01, "rod length {l}");
        }
        let k = 300;
        assert!(((rows[k + 1][0] - rows[k - 1][0]) * 25.0 - rows[k][6]).abs() < 1e-9);
    }
}
