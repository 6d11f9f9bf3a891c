//! The six discounted L1 losses of the paper (Sec. 3.3.2), evaluated on a batch of trajectory
//! windows with the whole horizon decoded in one batched pass (the flow is analytic).
//!
//! Where the reference code departs from the paper we follow the paper: L_Dec,Diff uses its
//! own error (the reference reuses L_Rec,Diff), and L_Dec applies the γ-weights per step
//! (the reference averages over the horizon first). See docs/DESIGN.md.

use burn::tensor::{Device, Tensor, TensorData};

use crate::config::LossSwitches;
use crate::net::{NetSpec, PaNet, to_vec};

/// The constant tensors of the loss for one (horizon, γ, ω, λ, Δt).
pub struct LossConsts {
    horizon: usize,
    phases: usize,
    m: usize,
    dt: f64,
    kappa: f64,
    /// Rollout z_k = z₀ ⊙ mult_k + add_k, [1, H, M].
    mult: Tensor<3>,
    add: Tensor<3>,
    /// One step of the flow, [1, 1, M].
    step_mult: Tensor<3>,
    step_add: Tensor<3>,
    /// Discount weights (1 − γ)γ^k, [1, H, 1].
    w: Tensor<3>,
    /// The same with w₀ = 0 (terms that sum from k = 1), [1, H, 1].
    w_from1: Tensor<3>,
    /// λ-scaled factor c_k = (1 − γd)/(1 − γ) ⊙ d^k, d = [1, e^{−λΔt}], [1, H, M].
    c: Tensor<3>,
}

fn t3(v: Vec<f32>, shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v, shape), device)
}

impl LossConsts {
    pub fn new(
        spec: &NetSpec,
        horizon: usize,
        gamma: f64,
        kappa: f64,
        omega: &[f64],
        lambda: &[f64],
        dt: f64,
        device: &Device,
    ) -> Self {
        let (p, m) = (spec.phases, spec.latent_dim);
        let (mut mult, mut add, mut c) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..horizon {
            let t = k as f64 * dt;
            for i in 0..m {
                if i < p {
                    mult.push(1.0);
                    add.push((omega[i] * t) as f32);
                    c.push(1.0);
                } else {
                    let d = (-lambda[i - p] * dt).exp();
                    mult.push((-lambda[i - p] * t).exp() as f32);
                    add.push(0.0);
                    c.push(((1.0 - gamma * d) / (1.0 - gamma) * d.powi(k as i32)) as f32);
                }
            }
        }
        let step_mult: Vec<f32> =
            (0..m).map(|i| if i < p { 1.0 } else { (-lambda[i - p] * dt).exp() as f32 }).collect();
        let step_add: Vec<f32> = (0..m).map(|i| if i < p { (omega[i] * dt) as f32 } else { 0.0 }).collect();
        let w: Vec<f32> = (0..horizon).map(|k| ((1.0 - gamma) * gamma.powi(k as i32)) as f32).collect();
        let mut w1 = w.clone();
        w1[0] = 0.0;
        Self {
            horizon,
            phases: p,
            m,
            dt,
            kappa,
            mult: t3(mult, [1, horizon, m], device),
            add: t3(add, [1, horizon, m], device),
            step_mult: t3(step_mult, [1, 1, m], device),
            step_add: t3(step_add, [1, 1, m], device),
            w: t3(w, [1, horizon, 1], device),
            w_from1: t3(w1, [1, horizon, 1], device),
            c: t3(c, [1, horizon, m], device),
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

/// Values of the six terms (each before its on/off switch).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Terms {
    pub rec: f64,
    pub enc: f64,
    pub dec: f64,
    pub lat: f64,
    pub rec_diff: f64,
    pub dec_diff: f64,
}

impl Terms {
    pub const NAMES: [&'static str; 6] = ["rec", "enc", "dec", "lat", "rec_diff", "dec_diff"];

    pub fn values(&self) -> [f64; 6] {
        [self.rec, self.enc, self.dec, self.lat, self.rec_diff, self.dec_diff]
    }
}

/// Σ_k w_k · mean over the last axis of `err`, averaged over the batch: [B, H', F] → [1].
fn discounted(err: Tensor<3>, w: Tensor<3>, b: usize) -> Tensor<1> {
    (err.mean_dim(2) * w).sum().div_scalar(b as f32)
}

/// The total loss (switched-on terms) and each term's value.
pub fn loss(net: &PaNet, spec: &NetSpec, k: &LossConsts, batch: &Batch, on: LossSwitches) -> (Tensor<1>, Terms) {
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
            for (ki, o) in isochron::latent::phase::unwrap_offsets(&seq, period).into_iter().enumerate() {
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

    let named =
        [(on.rec, rec), (on.enc, enc), (on.dec, dec), (on.lat, lat), (on.rec_diff, rec_diff), (on.dec_diff, dec_diff)];
    let values: Vec<f64> = named.iter().map(|(_, t)| to_vec(t.clone().detach())[0] as f64).collect();
    let total = named
        .into_iter()
        .filter(|(enabled, _)| *enabled)
        .map(|(_, t)| t)
        .reduce(|a, b| a + b)
        .expect("at least one loss term is on");
    let terms = Terms {
        rec: values[0],
        enc: values[1],
        dec: values[2],
        lat: values[3],
        rec_diff: values[4],
        dec_diff: values[5],
    };
    (total, terms)
}
