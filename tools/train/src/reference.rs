//! burn's autodiff of the same network and losses: the reference that [`crate::fused`]'s
//! hand-derived step is checked against (its loss values, every parameter's gradient, Adam,
//! and the first steps of a training), and the `autodiff` rows of `cargo bench --bench
//! train_step`. Built with `--features burn` only: the trainer itself never needs it.

use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{SeedableRng, rngs::StdRng};

use crate::config::LossSwitches;
use crate::fused::Draws;
use crate::loss::{LossTables, Terms};
use crate::net::{Dense, Mlp, NetSpec, PaNet};
use crate::problem::Problem;
use crate::train::{Record, sample_batch};

/// An affine layer y = x W + b, W stored [in, out].
#[derive(Module, Debug)]
pub struct BurnDense {
    pub w: Param<Tensor<2>>,
    pub b: Param<Tensor<1>>,
}

impl BurnDense {
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.w.val()) + self.b.val().unsqueeze::<2>()
    }
}

/// Dense → ReLU → … → Dense (linear last layer).
#[derive(Module, Debug)]
pub struct BurnMlp {
    pub layers: Vec<BurnDense>,
}

impl BurnMlp {
    pub(crate) fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = burn::tensor::activation::relu(x);
            }
        }
        x
    }
}

/// Encoder h and decoder ζ, acting on normalised observables.
#[derive(Module, Debug)]
pub struct BurnNet {
    pub encoder: BurnMlp,
    pub decoder: BurnMlp,
    /// s: φ = s·atan2(b, a).
    pub encoder_scale: Param<Tensor<1>>,
    /// s′: decoder features cos(s′φ), sin(s′φ).
    pub decoder_scale: Param<Tensor<1>>,
}

impl BurnNet {
    /// z = h(x): [N, n_obs] → [N, M], phases first, in (−sπ, sπ].
    pub fn encode(&self, x: Tensor<2>, phases: usize) -> Tensor<2> {
        let out = self.encoder.forward(x);
        let [n, width] = out.dims();
        let pairs = out.clone().narrow(1, 0, 2 * phases).reshape([n, phases, 2]);
        let a = pairs.clone().narrow(2, 0, 1).reshape([n, phases]);
        let b = pairs.narrow(2, 1, 1).reshape([n, phases]);
        let phi = b.atan2(a) * self.encoder_scale.val().unsqueeze::<2>();
        if width == 2 * phases {
            return phi;
        }
        let r = out.narrow(1, 2 * phases, width - 2 * phases);
        Tensor::cat(vec![phi, r], 1)
    }

    /// x = ζ(z): [N, M] → [N, n_obs].
    pub fn decode(&self, z: Tensor<2>, phases: usize) -> Tensor<2> {
        let [_, m] = z.dims();
        let phi = z.clone().narrow(1, 0, phases) * self.decoder_scale.val().unsqueeze::<2>();
        let mut feats = vec![phi.clone().cos(), phi.sin()];
        if m > phases {
            feats.push(z.narrow(1, phases, m - phases));
        }
        self.decoder.forward(Tensor::cat(feats, 1))
    }

    pub fn scales(&self) -> (f64, f64) {
        let get = |p: &Param<Tensor<1>>| to_vec(p.val())[0] as f64;
        (get(&self.encoder_scale), get(&self.decoder_scale))
    }
}

/// Reads a tensor back as f32 values.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 tensor")
}

impl BurnNet {
    /// The burn modules of `net`, on `device`.
    pub fn from_net(net: &PaNet, device: &Device) -> Self {
        let mlp = |m: &Mlp| BurnMlp {
            layers: m
                .layers
                .iter()
                .map(|l| BurnDense {
                    w: Param::from_data(TensorData::new(l.w.clone(), [l.d_in, l.d_out]), device),
                    b: Param::from_data(TensorData::new(l.b.clone(), [l.d_out]), device),
                })
                .collect(),
        };
        let scalar = |v: f32| Param::from_data(TensorData::new(vec![v], [1]), device);
        Self {
            encoder: mlp(&net.encoder),
            decoder: mlp(&net.decoder),
            encoder_scale: scalar(net.encoder_scale),
            decoder_scale: scalar(net.decoder_scale),
        }
    }

    /// The plain network of these modules.
    pub fn to_net(&self) -> PaNet {
        let mlp = |m: &BurnMlp| Mlp {
            layers: m
                .layers
                .iter()
                .map(|l| {
                    let [d_in, d_out] = l.w.val().dims();
                    Dense { w: to_vec(l.w.val()), b: to_vec(l.b.val()), d_in, d_out }
                })
                .collect(),
        };
        let (s, s2) = self.scales();
        PaNet {
            encoder: mlp(&self.encoder),
            decoder: mlp(&self.decoder),
            encoder_scale: s as f32,
            decoder_scale: s2 as f32,
        }
    }
}

/// The constant tensors of the loss (the shapes broadcast over the batch).
pub struct LossConsts {
    horizon: usize,
    phases: usize,
    m: usize,
    dt: f64,
    kappa: f64,
    /// [1, H, M].
    mult: Tensor<3>,
    add: Tensor<3>,
    /// [1, 1, M].
    step_mult: Tensor<3>,
    step_add: Tensor<3>,
    /// [1, H, 1].
    w: Tensor<3>,
    w_from1: Tensor<3>,
    /// [1, H, M].
    c: Tensor<3>,
}

fn t3(v: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

impl LossConsts {
    pub fn new(t: &LossTables, device: &Device) -> Self {
        let (h, m) = (t.horizon, t.m);
        Self {
            horizon: h,
            phases: t.phases,
            m,
            dt: t.dt,
            kappa: t.kappa,
            mult: t3(t.mult.clone(), [1, h, m], device),
            add: t3(t.add.clone(), [1, h, m], device),
            step_mult: t3(t.step_mult.clone(), [1, 1, m], device),
            step_add: t3(t.step_add.clone(), [1, 1, m], device),
            w: t3(t.w.clone(), [1, h, 1], device),
            w_from1: t3(t.w_from1.clone(), [1, h, 1], device),
            c: t3(t.c.clone(), [1, h, m], device),
        }
    }
}

/// A batch: B windows of H normalised samples, and the Laplace noise draws for it.
pub struct Batch {
    /// [B·H, n_obs].
    pub x: Tensor<2>,
    pub b: usize,
    /// ε on z₀ (q₁), [B, 1, M]; on z′ for the decoder (q₂), [B·H, M]; on z′_{k−1} for L_Lat,
    /// [B, H−1, M].
    pub eps_z0: Tensor<3>,
    pub eps_dec: Tensor<2>,
    pub eps_lat: Tensor<3>,
}

impl Batch {
    /// The tensors of a batch of draws.
    pub fn new(d: &Draws, h: usize, m: usize, n_obs: usize, device: &Device) -> Self {
        let (b, tensor) = (d.b, |v: &[f32], shape: [usize; 3]| t3(v.to_vec(), shape, device));
        Self {
            x: Tensor::from_data(TensorData::new(d.x.clone(), [b * h, n_obs]), device),
            b,
            eps_z0: tensor(&d.eps_z0, [b, 1, m]),
            eps_dec: Tensor::from_data(TensorData::new(d.eps_dec.clone(), [b * h, m]), device),
            eps_lat: tensor(&d.eps_lat, [b, h - 1, m]),
        }
    }
}

/// Σ_k w_k · mean over the last axis of `err`, averaged over the batch: [B, H', F] → [1].
fn discounted(err: Tensor<3>, w: Tensor<3>, b: usize) -> Tensor<1> {
    (err.mean_dim(2) * w).sum().div_scalar(b as f32)
}

/// The total loss (switched-on terms) and each term's value.
pub fn loss(net: &BurnNet, spec: &NetSpec, k: &LossConsts, batch: &Batch, on: LossSwitches) -> (Tensor<1>, Terms) {
    let (p, m, h, b, n) = (k.phases, k.m, k.horizon, batch.b, spec.n_obs);
    let device = batch.x.device();
    let z = net.encode(batch.x.clone(), p); // [B·H, M]

    // Unwrap the encoded phases along time. The offsets are whole periods (2π|s|): constants
    // of the graph, so they are computed off-graph and carry no gradient.
    let (s_enc, _) = net.scales();
    let period = std::f64::consts::TAU * s_enc.abs().max(1e-6);
    let raw = to_vec(z.clone().narrow(1, 0, p));
    let mut offsets = vec![0f32; b * h * p];
    let mut seq = vec![0f64; h];
    for bi in 0..b {
        for pi in 0..p {
            for ki in 0..h {
                seq[ki] = raw[(bi * h + ki) * p + pi] as f64;
            }
            for (ki, o) in isochron_model::latent::phase::unwrap_offsets(&seq, period).into_iter().enumerate() {
                offsets[(bi * h + ki) * p + pi] = o as f32;
            }
        }
    }
    let offsets = Tensor::<2>::from_data(TensorData::new(offsets, [b * h, p]), &device);
    let mut parts = vec![z.clone().narrow(1, 0, p) + offsets];
    if m > p {
        parts.push(z.clone().narrow(1, p, m - p));
    }
    let zu = Tensor::cat(parts, 1).reshape([b, h, m]); // h(x_k), unwrapped

    // q₁: open-loop rollout from z₀ = h(x₀) + ε. q₂: z′_k = h(x_k) + ε. One decoder pass for both.
    let z0 = zu.clone().narrow(1, 0, 1) + batch.eps_z0.clone();
    let zf = z0 * k.mult.clone() + k.add.clone(); // [B, H, M]
    let zq2 = z + batch.eps_dec.clone();
    let both = net.decode(Tensor::cat(vec![zf.clone().reshape([b * h, m]), zq2], 0), p);
    let xrec = both.clone().narrow(0, 0, b * h).reshape([b, h, n]);
    let xdec = both.narrow(0, b * h, b * h).reshape([b, h, n]);
    let x = batch.x.clone().reshape([b, h, n]);

    let rec = discounted((x.clone() - xrec.clone()).abs(), k.w.clone(), b);
    let dec = discounted((x.clone() - xdec.clone()).abs(), k.w.clone(), b);

    // Velocity terms: Δ(x_{k+1}, x_k) = (x_{k+1} − x_k)/Δt, weighted by √Δt, k = 0..H−2.
    let vel = |y: Tensor<3>| (y.clone().narrow(1, 1, h - 1) - y.narrow(1, 0, h - 1)).div_scalar(k.dt as f32);
    let w_head = k.w.clone().narrow(1, 0, h - 1);
    let sqrt_dt = k.dt.sqrt() as f32;
    let vx = vel(x);
    let rec_diff = discounted((vx.clone() - vel(xrec)).abs(), w_head.clone(), b).mul_scalar(sqrt_dt);
    let dec_diff = discounted((vx - vel(xdec)).abs(), w_head, b).mul_scalar(sqrt_dt);

    // Latent consistency: κ·|c ⊙ (h(x_k) − flow(z₀, k))| and (2−κ)·|c ⊙ (h(x_k) − flow(z′_{k−1}, Δt))|.
    let enc = discounted((zu.clone() - zf).abs() * k.c.clone(), k.w_from1.clone(), b).mul_scalar(k.kappa as f32);
    let prev = zu.clone().narrow(1, 0, h - 1) + batch.eps_lat.clone();
    let one_step = prev * k.step_mult.clone() + k.step_add.clone();
    let lat_err = (zu.narrow(1, 1, h - 1) - one_step).abs() * k.c.clone().narrow(1, 1, h - 1);
    let lat = discounted(lat_err, k.w_from1.clone().narrow(1, 1, h - 1), b).mul_scalar(2.0 - k.kappa as f32);

    let named = [rec, enc, dec, lat, rec_diff, dec_diff];
    let terms = Terms::from_values(named.clone().map(|t| to_vec(t.detach())[0] as f64));
    let total = named
        .into_iter()
        .zip(on.flags())
        .filter(|(_, enabled)| *enabled)
        .map(|(t, _)| t)
        .reduce(|a, b| a + b)
        .expect("at least one loss term is on (LossSwitches::check, run by the config)");
    (total, terms)
}

/// The device burn runs on: Flex (pure-Rust CPU) with autodiff.
pub fn device() -> Device {
    Device::flex().autodiff()
}

/// The run of [`crate::train::Trainer`] through burn's autodiff and Adam (without the phase
/// anchor): the same batches from the same seed.
pub struct AutodiffTrainer<'a> {
    pb: &'a Problem,
    pub net: BurnNet,
    optim: burn::optim::ModuleOptimizer,
    consts: LossConsts,
    draws: Draws,
    rng: StdRng,
    device: Device,
}

impl<'a> AutodiffTrainer<'a> {
    pub fn new(pb: &'a Problem, seed: u64) -> Self {
        let t = &pb.cfg.train;
        let device = device();
        device.seed(seed);
        let tables = LossTables::new(&pb.spec, t.horizon, t.gamma, t.kappa, &pb.omega, &pb.lambda, pb.dt);
        Self {
            pb,
            net: BurnNet::from_net(&PaNet::init(&pb.spec, seed), &device),
            optim: AdamConfig::new().with_epsilon(t.adam_epsilon as f32).init(),
            consts: LossConsts::new(&tables, &device),
            draws: Draws::default(),
            rng: StdRng::seed_from_u64(seed),
            device,
        }
    }

    /// As [`crate::train::Trainer::step`].
    pub fn step(&mut self, iteration: usize, lr: f64) -> Record {
        let t = &self.pb.cfg.train;
        sample_batch(self.pb, t, &mut self.rng, &mut self.draws);
        let batch = Batch::new(&self.draws, t.horizon, self.pb.spec.latent_dim, self.pb.spec.n_obs, &self.device);
        let (total, terms) = loss(&self.net, &self.pb.spec, &self.consts, &batch, t.losses);
        let total_value = to_vec(total.clone().detach())[0] as f64;
        let grads = GradientsParams::from_grads(total.backward(), &self.net);
        // Module clones share their parameter tensors; the step returns the updated module.
        self.net = self.optim.step(lr, self.net.clone(), grads);
        Record { iteration, lr, total: total_value, terms, anchor: 0.0 }
    }
}

#[cfg(test)]
mod tests {
    //! The fused step against burn's autodiff of [`loss`] on fixed batches: the six loss
    //! values, and every parameter's gradient to 1e-5 of that tensor's largest entry; Adam
    //! against burn's; and the first steps of the two trainers on the shipped lemniscate recipe.

    use super::*;
    use crate::config::TrainConfig;
    use crate::fused::{Adam, AnchorWork, Params, Workspace, anchor_loss_and_grad, loss_and_grad};
    use crate::train::Trainer;

    use crate::fused::tests::{anchor_rows, draws, spec, tables};

    /// A network with non-trivial biases and scales, on `device`.
    fn net(device: &Device) -> BurnNet {
        BurnNet::from_net(&crate::fused::tests::net(), device)
    }

    #[test]
    fn the_fused_gradient_is_autodiffs_for_every_parameter() {
        // 5 windows of 9 samples: two lanes (2 and 3 windows), each a single group.
        let (b, h) = (5, 9);
        let device = Device::flex().autodiff();
        let net = net(&device);
        let k = tables(h);
        let all = LossSwitches { rec: true, enc: true, dec: true, lat: true, rec_diff: true, dec_diff: true };
        let some = LossSwitches { enc: false, rec_diff: false, ..all };
        for (seed, on) in [(1, all), (2, all), (3, some)] {
            let d = draws(b, h, seed);
            let batch = Batch::new(&d, h, spec().latent_dim, spec().n_obs, &device);
            let (total, terms) = loss(&net, &spec(), &LossConsts::new(&k, &device), &batch, on);
            let want_total = to_vec(total.clone().detach())[0] as f64;
            let grads = total.backward();

            let params = Params::from_net(&net.to_net());
            let mut work = Workspace::default();
            let (got_total, got_terms) = loss_and_grad(&params, &spec(), &k, &d, on, &mut work);
            for ((name, got), want) in Terms::NAMES.iter().zip(got_terms.values()).zip(terms.values()) {
                assert!((got - want).abs() <= 1e-5 * want.abs().max(1e-3), "seed {seed}, {name}: {got} vs {want}");
            }
            assert!((got_total - want_total).abs() <= 1e-5 * want_total, "total {got_total} vs {want_total}");

            let mut want = Vec::new();
            let mut push = |t: Option<Vec<f32>>, len: usize| want.extend(t.unwrap_or(vec![0.0; len]));
            for mlp in [&net.encoder, &net.decoder] {
                for l in &mlp.layers {
                    let [i, o] = l.w.val().dims();
                    push(l.w.val().grad(&grads).map(to_vec), i * o);
                    push(l.b.val().grad(&grads).map(to_vec), o);
                }
            }
            push(net.encoder_scale.val().grad(&grads).map(to_vec), 1);
            push(net.decoder_scale.val().grad(&grads).map(to_vec), 1);
            assert_eq!(want.len(), work.grad.len());
            for (name, range) in params.ranges() {
                let (got, want) = (&work.grad[range.clone()], &want[range]);
                let scale = want.iter().fold(0f32, |a, v| a.max(v.abs()));
                assert!(scale > 0.0 || !on.enc, "seed {seed}: {name} has a gradient");
                for (j, (g, w)) in got.iter().zip(want).enumerate() {
                    assert!((g - w).abs() <= 1e-5 * scale.max(1e-6), "seed {seed}, {name}[{j}]: {g} vs autodiff {w}");
                }
            }
        }
    }

    #[test]
    fn the_anchors_gradient_is_autodiffs_and_reaches_only_the_encoder() {
        let device = Device::flex().autodiff();
        let net = net(&device);
        let (x, target) = anchor_rows();
        let rows = target.len() / 2;
        let weight = 0.7f32;
        // The reference: weight · mean over rows of the squared distance of the first pair.
        let out =
            net.encoder.forward(Tensor::<2>::from_data(TensorData::new(x.clone(), [rows, spec().n_obs]), &device));
        let pair = out.narrow(1, 0, 2);
        let t = Tensor::<2>::from_data(TensorData::new(target.clone(), [rows, 2]), &device);
        let d = pair - t;
        let total = (d.clone() * d).sum_dim(1).mean().mul_scalar(weight);
        let want_total = to_vec(total.clone().detach())[0] as f64;
        let grads = total.backward();

        let params = Params::from_net(&net.to_net());
        let mut grad = vec![0.0; params.len()];
        let got = anchor_loss_and_grad(&params, &x, &target, weight, &mut AnchorWork::default(), &mut grad);
        assert!((got - want_total).abs() <= 1e-5 * want_total, "{got} vs autodiff {want_total}");
        let range = |name: String| params.ranges().into_iter().find(|(n, _)| *n == name).expect("a tensor").1;
        for (i, l) in net.encoder.layers.iter().enumerate() {
            for (want, range) in [
                (l.w.val().grad(&grads).map(to_vec).unwrap(), range(format!("encoder.{i}.w"))),
                (l.b.val().grad(&grads).map(to_vec).unwrap(), range(format!("encoder.{i}.b"))),
            ] {
                let scale = want.iter().fold(0f32, |a, v| a.max(v.abs()));
                assert!(scale > 0.0, "layer {i} has a gradient");
                for (g, w) in grad[range].iter().zip(&want) {
                    assert!((g - w).abs() <= 1e-5 * scale, "encoder layer {i}: {g} vs autodiff {w}");
                }
            }
        }
        let decoder_start = range("decoder.0.w".into()).start;
        assert!(grad[decoder_start..].iter().all(|&g| g == 0.0), "no gradient reaches the decoder or the scales");
    }

    #[test]
    fn adam_matches_burns_adam() {
        let device = Device::flex().autodiff();
        let mut net = net(&device);
        let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
        let mut params = Params::from_net(&net.to_net());
        let mut adam = Adam::new(params.len(), 1e-8);
        let k = tables(6);
        let on = LossSwitches { rec: true, enc: true, dec: true, lat: true, rec_diff: true, dec_diff: true };
        for step in 0..3 {
            let d = draws(2, 6, 20 + step);
            let batch = Batch::new(&d, 6, spec().latent_dim, spec().n_obs, &device);
            let (total, _) = loss(&net, &spec(), &LossConsts::new(&k, &device), &batch, on);
            let grads = GradientsParams::from_grads(total.backward(), &net);
            // Both step along burn's gradient, so only the optimisers are compared.
            let flat = Params::from_net(&net.to_net());
            let mut g = Vec::new();
            for mlp in [&net.encoder, &net.decoder] {
                for l in &mlp.layers {
                    g.extend(to_vec(grads.get::<2>(l.w.id).expect("w grad")));
                    g.extend(to_vec(grads.get::<1>(l.b.id).expect("b grad")));
                }
            }
            g.extend(to_vec(grads.get::<1>(net.encoder_scale.id).expect("s grad")));
            g.extend(to_vec(grads.get::<1>(net.decoder_scale.id).expect("s' grad")));
            assert_eq!(flat.values, params.values, "step {step}: the two start equal");
            net = optim.step(1e-2, net.clone(), grads);
            adam.step(&mut params.values, &g, 1e-2);
            let burn = Params::from_net(&net.to_net());
            for (a, b) in params.values.iter().zip(&burn.values) {
                assert!((a - b).abs() <= 1e-6, "step {step}: {a} vs burn {b}");
            }
            params = burn;
        }
        // The flat parameters come back as the same network.
        let back = Params::from_net(&BurnNet::from_net(&params.to_net(), &Device::flex()).to_net());
        assert_eq!(back.values, params.values);
    }

    /// Measured (seed 3): the six terms agree to 3e-8 relative at the first step, 9e-8 at the
    /// second and 4e-6 at the third; then Adam, which scales every parameter's step to about lr
    /// whatever its gradient's size, turns rounding in near-zero gradients into full steps, and
    /// the difference grows some thirtyfold per step (1.2e-4 at the fourth, then the runs part;
    /// how soon depends on the data: with ω read over whole runs the fourth was still 1e-6).
    #[test]
    fn the_fused_and_the_autodiff_trainer_take_the_same_first_steps() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/train/lemniscate_transients.toml");
        let (cfg, text) = TrainConfig::load(&path).expect("the shipped config");
        let pb = Problem::new(cfg, text).expect("its problem");
        let (mut fused, mut reference) = (Trainer::new(&pb, 3), AutodiffTrainer::new(&pb, 3));
        for it in 0..3 {
            let (a, b) = (fused.step(it, 3e-3), reference.step(it, 3e-3));
            for (name, (x, y)) in Terms::NAMES.iter().zip(a.terms.values().into_iter().zip(b.terms.values())) {
                assert!((x - y).abs() <= 1e-5 * y.abs(), "step {it}, {name}: fused {x}, autodiff {y}");
            }
        }
    }
}
