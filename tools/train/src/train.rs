//! The training loop: batches of trajectory windows, the six losses, Adam.

use std::time::Instant;

use rand::{Rng, SeedableRng, rngs::StdRng};

use crate::anchor::PhaseAnchor;
use crate::config::{AnchorParams, TrainParams, Windows};
use crate::fused::{self, Adam, Draws, Params, Workspace};
use crate::loss::{LossTables, Terms};
use crate::net::PaNet;
use crate::problem::Problem;

/// One logged iteration.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    pub iteration: usize,
    pub lr: f64,
    /// The six terms' total (switched-on ones), without the anchor.
    pub total: f64,
    pub terms: Terms,
    /// The phase anchor's term (weighted; 0 without one).
    pub anchor: f64,
}

/// The outcome of training.
pub struct Trained {
    pub net: PaNet,
    pub history: Vec<Record>,
    /// Every held-out evaluation, in order.
    pub evals: Vec<Eval>,
    pub wall_seconds: f64,
    /// The seed of this run: the one asked for, plus one per restart.
    pub seed: u64,
    pub iterations: usize,
    /// The runs given up before this one (`[train] restart_check`), in order.
    pub restarts: Vec<Restart>,
}

/// A run given up at the restart check: its encoder read part of the decoded cycle more than a
/// quarter turn off ([`cycle_misreads`]), the early sign of a training whose encoder describes
/// part of one lobe of the cycle as another's phases (docs/RESULTS.md, "The phase
/// anchor").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Restart {
    pub seed: u64,
    pub iteration: usize,
    /// Phases misread, of [`isochron_model::eval::ROUND_TRIP_PHASES`].
    pub misreads: usize,
    /// Wall time the run took, s.
    pub seconds: f64,
}

/// One held-out evaluation during a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eval {
    /// Iterations done.
    pub iteration: usize,
    /// Held-out open-loop RMSE (physical units).
    pub rmse: f64,
    /// Wall time spent in training steps so far, s (the evaluations themselves not counted:
    /// the time a run without them takes to get here).
    pub train_seconds: f64,
}

impl Trained {
    /// The final held-out RMSE.
    pub fn final_rmse(&self) -> f64 {
        self.evals.last().map(|e| e.rmse).unwrap_or(f64::NAN)
    }

    /// The first evaluation at or below `rmse`: time to accuracy.
    pub fn first_at_or_below(&self, rmse: f64) -> Option<Eval> {
        self.evals.iter().find(|e| e.rmse <= rmse).copied()
    }
}

/// The Laplace(0, b) draw of a uniform draw `u` in [−0.5, 0.5).
fn laplace(u: f64, b: f64) -> f32 {
    (-b * u.signum() * (1.0 - 2.0 * u.abs()).max(f64::MIN_POSITIVE).ln()) as f32
}

/// `out[i] = laplace(u[i], b)`, the two halves on the two threads: a batch takes about 1.2
/// million draws, and their logarithms on one thread were a quarter of a lemniscate step.
fn laplace_into(u: &[f64], b: f64, out: &mut [f32]) {
    let fill = |u: &[f64], out: &mut [f32]| out.iter_mut().zip(u).for_each(|(o, &u)| *o = laplace(u, b));
    let half = u.len() / 2;
    let (u0, u1) = u.split_at(half);
    let (o0, o1) = out.split_at_mut(half);
    rayon::join(|| fill(u0, o0), || fill(u1, o1));
}

/// Samples B windows of H samples (trajectories with replacement, uniform start), normalised,
/// and their noise draws, into `d` (its buffers reused).
pub(crate) fn sample_batch(pb: &Problem, t: &TrainParams, rng: &mut StdRng, d: &mut Draws) {
    let (n, h, b, m) = (pb.spec.n_obs, t.horizon, t.batch, pb.spec.latent_dim);
    d.b = b;
    d.x.clear();
    for _ in 0..b {
        let traj = &pb.train.trajectories[rng.random_range(0..pb.train.trajectories.len())];
        let start = window_start(t.windows, traj.len(n), h, rng);
        for row in traj.data[start * n..(start + h) * n].chunks_exact(n) {
            d.x.extend(row.iter().enumerate().map(|(i, v)| ((v - pb.mean[i]) / pb.std[i]) as f32));
        }
    }
    // The uniform draws in the generator's order (so a seed keeps its bits), their transform
    // in parallel.
    for (buf, len) in [(&mut d.eps_z0, b * m), (&mut d.eps_dec, b * h * m), (&mut d.eps_lat, b * (h - 1) * m)] {
        d.uniform.clear();
        d.uniform.extend((0..len).map(|_| rng.random_range(-0.5..0.5)));
        buf.resize(len, 0.0);
        laplace_into(&d.uniform, t.noise, buf);
    }
}

/// The first sample of a window of `h` samples in a trajectory of `len` (≥ h).
fn window_start(w: Windows, len: usize, h: usize, rng: &mut StdRng) -> usize {
    match w {
        Windows::Random => rng.random_range(0..=len - h),
        Windows::Split => h * rng.random_range(0..len / h),
    }
}

/// Cosine decay from `lr` to `lr_final` over the run (constant when they are equal).
pub fn learning_rate(t: &TrainParams, it: usize, total: usize) -> f64 {
    let end = t.lr_final.unwrap_or(t.lr);
    let progress = it as f64 / total.max(1) as f64;
    end + 0.5 * (t.lr - end) * (1.0 + (std::f64::consts::PI * progress).cos())
}

/// The state of a run: parameters, optimiser, batch sampler. Its step is [`fused`]'s, with
/// gradients derived by hand.
pub struct Trainer<'a> {
    pb: &'a Problem,
    params: Params,
    adam: Adam,
    tables: LossTables,
    work: Workspace,
    draws: Draws,
    rng: StdRng,
    anchor: AnchorDraws,
}

/// The phase anchor's rows of one step, their buffers and their own random stream (so that
/// the six losses' batches are those of the same seed without an anchor).
struct AnchorDraws {
    rng: StdRng,
    x: Vec<f32>,
    target: Vec<f32>,
    work: fused::AnchorWork,
}

impl AnchorDraws {
    fn new(seed: u64) -> Self {
        Self {
            rng: StdRng::seed_from_u64(seed ^ 0x616e_6368_6f72),
            x: Vec::new(),
            target: Vec::new(),
            work: Default::default(),
        }
    }

    /// Draws `p.samples` anchored rows (with replacement; `p.start_share` of them from the runs'
    /// first periods), adds weight × the term's gradient to `grad` and returns the term.
    fn add(&mut self, a: &PhaseAnchor, p: AnchorParams, weight: f64, params: &Params, grad: &mut [f32]) -> f64 {
        let n = a.n_obs;
        self.x.clear();
        self.target.clear();
        for _ in 0..p.samples {
            let i = if self.rng.random::<f64>() < p.start_share {
                a.first_period[self.rng.random_range(0..a.first_period.len())]
            } else {
                self.rng.random_range(0..a.len())
            };
            self.x.extend_from_slice(&a.x[i * n..(i + 1) * n]);
            self.target.extend_from_slice(&a.target[2 * i..2 * i + 2]);
        }
        fused::anchor_loss_and_grad(params, &self.x, &self.target, weight as f32, &mut self.work, grad)
    }
}

impl<'a> Trainer<'a> {
    pub fn new(pb: &'a Problem, seed: u64) -> Self {
        let t = &pb.cfg.train;
        let params = Params::from_net(&PaNet::init(&pb.spec, seed));
        Self {
            pb,
            adam: Adam::new(params.len(), t.adam_epsilon as f32),
            params,
            tables: LossTables::new(&pb.spec, t.horizon, t.gamma, t.kappa, &pb.omega, &pb.lambda, pb.dt),
            work: Workspace::default(),
            draws: Draws::default(),
            rng: StdRng::seed_from_u64(seed),
            anchor: AnchorDraws::new(seed),
        }
    }

    /// One iteration: sample a batch, evaluate the losses (and the anchor's term, where the
    /// config weights it) and their gradient, one Adam step at `lr`.
    pub fn step(&mut self, iteration: usize, lr: f64) -> Record {
        let t = &self.pb.cfg.train;
        sample_batch(self.pb, t, &mut self.rng, &mut self.draws);
        let (total, terms) =
            fused::loss_and_grad(&self.params, &self.pb.spec, &self.tables, &self.draws, t.losses, &mut self.work);
        let anchor = match (&self.pb.anchor, t.anchor) {
            (Some(a), Some(p)) if p.weight > 0.0 => self.anchor.add(a, p, p.weight, &self.params, &mut self.work.grad),
            _ => 0.0,
        };
        self.adam.step(&mut self.params.values, &self.work.grad, lr as f32);
        Record { iteration, lr, total, terms, anchor }
    }

    /// The anchored start (`[train.anchor] pretrain`): that many steps of the anchor's term
    /// alone (weight 1) at the config's `lr`, before the six losses. Nothing without an anchor.
    pub fn anchored_start(&mut self) {
        let (Some(a), Some(p)) = (&self.pb.anchor, self.pb.cfg.train.anchor) else { return };
        let lr = self.pb.cfg.train.lr as f32;
        for _ in 0..p.pretrain {
            self.work.grad.resize(self.params.len(), 0.0);
            self.work.grad.fill(0.0);
            self.anchor.add(a, p, 1.0, &self.params, &mut self.work.grad);
            self.adam.step(&mut self.params.values, &self.work.grad, lr);
        }
    }

    /// The network as it stands (for evaluation and export).
    pub fn net(&self) -> PaNet {
        self.params.to_net()
    }
}

/// Trains from scratch. `on_step` sees every iteration (progress bars, logs), `on_eval` every
/// held-out evaluation, `on_restart` every run given up at the config's restart check (the
/// next seed then starts from scratch).
pub fn train(
    pb: &Problem,
    seed: u64,
    iterations: usize,
    on_step: impl FnMut(&Record),
    on_eval: impl FnMut(&Eval),
    on_restart: impl FnMut(&Restart),
) -> Trained {
    train_with(pb, seed, iterations, cycle_misreads, on_step, on_eval, on_restart)
}

/// [`train`] with the restart check's reading passed in (the tests give it their own).
fn train_with(
    pb: &Problem,
    seed: u64,
    iterations: usize,
    misreads: impl Fn(&PaNet, &crate::net::NetSpec) -> Option<usize>,
    mut on_step: impl FnMut(&Record),
    mut on_eval: impl FnMut(&Eval),
    mut on_restart: impl FnMut(&Restart),
) -> Trained {
    let t = &pb.cfg.train;
    let mut restarts = Vec::new();
    let mut seed = seed;
    loop {
        let check = (t.restart_check > 0 && restarts.len() < t.max_restarts).then_some(t.restart_check);
        match run(pb, seed, iterations, check, &misreads, &mut on_step, &mut on_eval) {
            Ok(mut trained) => {
                trained.restarts = restarts;
                return trained;
            }
            Err(r) => {
                on_restart(&r);
                restarts.push(r);
                seed += 1;
            }
        }
    }
}

/// One run from `seed`; given up (`Err`) when, after `check` iterations, the encoder misreads
/// part of the decoded cycle.
fn run(
    pb: &Problem,
    seed: u64,
    iterations: usize,
    check: Option<usize>,
    misreads: &impl Fn(&PaNet, &crate::net::NetSpec) -> Option<usize>,
    on_step: &mut impl FnMut(&Record),
    on_eval: &mut impl FnMut(&Eval),
) -> Result<Trained, Restart> {
    let t = &pb.cfg.train;
    let mut trainer = Trainer::new(pb, seed);
    let started = Instant::now();
    trainer.anchored_start();
    let mut history = Vec::with_capacity(iterations);
    let mut evals = Vec::new();
    // Seconds spent evaluating, not counted as training.
    let mut in_evals = 0.0;
    let mut evaluate = |net: &PaNet, iteration: usize| {
        let before = started.elapsed().as_secs_f64();
        let e = Eval { iteration, rmse: heldout_rmse(net, pb), train_seconds: before - in_evals };
        in_evals += started.elapsed().as_secs_f64() - before;
        on_eval(&e);
        e
    };
    for it in 0..iterations {
        let rec = trainer.step(it, learning_rate(t, it, iterations));
        on_step(&rec);
        history.push(rec);
        if t.eval_every > 0 && (it + 1) % t.eval_every == 0 && it + 1 < iterations {
            evals.push(evaluate(&trainer.net(), it + 1));
        }
        if check == Some(it + 1) {
            if let Some(n @ 1..) = misreads(&trainer.net(), &pb.spec) {
                let seconds = started.elapsed().as_secs_f64();
                return Err(Restart { seed, iteration: it + 1, misreads: n, seconds });
            }
        }
    }
    let net = trainer.net();
    evals.push(evaluate(&net, iterations));
    let wall_seconds = started.elapsed().as_secs_f64();
    Ok(Trained { net, history, evals, wall_seconds, seed, iterations, restarts: Vec::new() })
}

/// How many of [`isochron_model::eval::ROUND_TRIP_PHASES`] evenly spaced phases of the decoded
/// cycle ζ(φ, 0) the encoder reads back more than a quarter turn off (None for a torus: its
/// grid lies mostly off the motion). A training that ends well reads none from early on; one
/// that ends with its encoder describing part of a lobe as another's phases reads a stretch
/// of them half a turn off from its first few hundred steps (docs/RESULTS.md).
pub fn cycle_misreads(net: &PaNet, spec: &crate::net::NetSpec) -> Option<usize> {
    if spec.phases != 1 {
        return None;
    }
    let m = spec.latent_dim;
    let (s_enc, s_dec) = net.scales();
    let cycle = isochron_model::latent::phase::Cycle { s_enc, s_dec };
    let z = isochron_model::eval::round_trip_latents(&cycle, m);
    let read = net.encode(&net.decode(&z, 1), 1);
    Some(quarter_turns_off(&cycle, z.iter().step_by(m).copied(), read.iter().step_by(m).copied()))
}

/// How many `read` phases lie more than a quarter turn of the cycle from `phases`, compared on
/// the cycle's own angle as the daemon's feedback compares them ([`Cycle::residual`]).
///
/// [`Cycle::residual`]: isochron_model::latent::phase::Cycle::residual
fn quarter_turns_off(
    cycle: &isochron_model::latent::phase::Cycle,
    phases: impl Iterator<Item = f32>,
    read: impl Iterator<Item = f32>,
) -> usize {
    phases
        .zip(read)
        .filter(|&(phi, r)| {
            let turn = cycle.s_dec * cycle.residual(f64::from(phi), f64::from(r));
            !(turn.abs() <= std::f64::consts::FRAC_PI_2)
        })
        .count()
}

/// Open-loop rollout RMSE on the held-out trajectories (first `eval_steps` samples of each),
/// in physical units.
pub fn heldout_rmse(net: &PaNet, pb: &Problem) -> f64 {
    let pred = rollout(net, pb, &pb.test.trajectories.iter().map(|t| &t.data[..pb.spec.n_obs]).collect::<Vec<_>>());
    let steps = pb.cfg.train.eval_horizon();
    let n = pb.spec.n_obs;
    let mut sum = 0.0;
    for (traj, p) in pb.test.trajectories.iter().zip(&pred) {
        sum += isochron_model::eval::trajectory_rmse(&traj.data[..steps * n], p, n);
    }
    sum / pb.test.trajectories.len() as f64
}

/// x̂_k = ζ(flow(h(x₀), kΔt)) for each initial state, `eval_steps` samples, physical units.
pub fn rollout(net: &PaNet, pb: &Problem, x0s: &[&[f64]]) -> Vec<Vec<f64>> {
    let (n, m, p) = (pb.spec.n_obs, pb.spec.latent_dim, pb.spec.phases);
    let steps = pb.cfg.train.eval_horizon();
    let x: Vec<f32> =
        x0s.iter().flat_map(|x0| x0.iter().enumerate().map(|(i, v)| ((v - pb.mean[i]) / pb.std[i]) as f32)).collect();
    let z0 = net.encode(&x, p);
    let flow = isochron_model::latent::Flow::new(pb.omega.clone(), pb.lambda.clone()).expect("valid rates");
    let mut zs = Vec::with_capacity(x0s.len() * steps * m);
    for z in z0.chunks_exact(m) {
        let z: Vec<f64> = z.iter().map(|&v| v as f64).collect();
        zs.extend(flow.rollout(&z, pb.dt, steps).into_iter().map(|v| v as f32));
    }
    let xs = net.decode(&zs, p);
    xs.chunks_exact(steps * n)
        .map(|c| c.iter().enumerate().map(|(j, &v)| v as f64 * pb.std[j % n] + pb.mean[j % n]).collect())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_phase_counts_as_misread_beyond_a_quarter_turn_on_the_cycles_own_angle() {
        use isochron_model::latent::phase::Cycle;
        use std::f32::consts::{PI, TAU};
        let plain = Cycle { s_enc: 1.0, s_dec: 1.0 };
        let phases: Vec<f32> = (0..8).map(|j| j as f32 * 0.8).collect();
        // Read back right, some of them a whole turn away (the same phase).
        let right = phases.iter().enumerate().map(|(j, p)| p + 0.3 - if j % 3 == 0 { TAU } else { 0.0 });
        assert_eq!(quarter_turns_off(&plain, phases.iter().copied(), right), 0);
        // A stretch of three read half a turn off, and a NaN.
        let wrong = phases.iter().enumerate().map(|(j, p)| match j {
            2..=4 => p + PI,
            6 => f32::NAN,
            _ => *p,
        });
        assert_eq!(quarter_turns_off(&plain, phases.iter().copied(), wrong), 4);
        // A cycle with learned scales: the decoded motion at z encodes to s·(s′z) (mod 2π·s).
        // Read right on its angle, though a plain circle would see up to 2.7 rad of difference.
        let scaled = Cycle { s_enc: 1.0, s_dec: 0.7 };
        let phases: Vec<f32> = (0..8).map(|j| j as f32 * TAU / 0.7 / 8.0).collect();
        let read: Vec<f32> = phases.iter().map(|p| (0.7 * p).rem_euclid(TAU)).collect();
        assert_eq!(quarter_turns_off(&scaled, phases.iter().copied(), read.iter().copied()), 0);
        assert!(quarter_turns_off(&plain, phases.iter().copied(), read.iter().copied()) >= 2);
        let half = read.iter().map(|r| r + PI);
        assert_eq!(quarter_turns_off(&scaled, phases.iter().copied(), half), 8);
    }

    #[test]
    fn a_run_that_misreads_its_cycle_at_the_check_restarts_with_the_next_seed() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/train/limit_cycle_ci.toml");
        let (mut cfg, text) = crate::TrainConfig::load(&path).expect("the shipped config");
        cfg.train.iterations = 4;
        cfg.train.restart_check = 2;
        cfg.train.max_restarts = 3;
        let pb = Problem::new(cfg, text).expect("its problem");
        // The first two runs misread, the third reads its cycle back.
        let calls = std::cell::Cell::new(0);
        let fake = |_: &PaNet, _: &crate::net::NetSpec| {
            calls.set(calls.get() + 1);
            Some(if calls.get() <= 2 { 7 } else { 0 })
        };
        let (mut steps, mut seen) = (0, Vec::new());
        let trained = train_with(&pb, 10, 4, fake, |_| steps += 1, |_| {}, |r| seen.push(*r));
        assert_eq!((trained.seed, calls.get()), (12, 3));
        assert_eq!(seen, trained.restarts);
        assert_eq!(
            trained.restarts.iter().map(|r| (r.seed, r.iteration, r.misreads)).collect::<Vec<_>>(),
            [(10, 2, 7), (11, 2, 7)]
        );
        assert_eq!(steps, 2 + 2 + 4, "two given-up runs of two steps, then the whole run");
        // The kept run is the one that seed gives without a check.
        let plain = train_with(&pb, 12, 4, |_: &PaNet, _: &crate::net::NetSpec| None, |_| {}, |_| {}, |_| {});
        let totals = |t: &Trained| t.history.iter().map(|r| r.total).collect::<Vec<_>>();
        assert_eq!(totals(&trained), totals(&plain));
        assert!(plain.restarts.is_empty(), "a torus (no reading) never restarts");
        // Out of restarts, the last seed trains to the end whatever it reads.
        let always = |_: &PaNet, _: &crate::net::NetSpec| Some(5);
        let last = train_with(&pb, 10, 4, always, |_| {}, |_| {}, |_| {});
        assert_eq!((last.seed, last.restarts.len(), last.history.len()), (13, 3, 4));
    }

    #[test]
    fn split_windows_are_the_reference_chunks_and_random_ones_cover_everything() {
        let mut rng = StdRng::seed_from_u64(1);
        let split: std::collections::BTreeSet<usize> =
            (0..200).map(|_| window_start(Windows::Split, 500, 250, &mut rng)).collect();
        assert_eq!(split.into_iter().collect::<Vec<_>>(), vec![0, 250]);
        let random: Vec<usize> = (0..2000).map(|_| window_start(Windows::Random, 500, 250, &mut rng)).collect();
        assert!(random.iter().all(|&s| s <= 250));
        assert!(random.iter().filter(|&&s| s == 0).count() < 30, "a trajectory's start rarely starts a window");
    }
}
