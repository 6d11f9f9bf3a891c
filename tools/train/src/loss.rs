//! The six discounted L1 losses of the paper (Sec. 3.3.2), evaluated on a batch of trajectory
//! windows with the whole horizon decoded in one batched pass (the flow is analytic).
//!
//! Where the reference code departs from the paper we follow the paper: L_Dec,Diff uses its
//! own error (the reference reuses L_Rec,Diff), and L_Dec applies the γ-weights per step
//! (the reference averages over the horizon first). See docs/DESIGN.md.

use burn::tensor::{Device, Tensor, TensorData};

use crate::config::LossSwitches;
use crate::net::{NetSpec, PaNet, to_vec};

/// The loss's constants for one (horizon, γ, κ, ω, λ, Δt), flat and row-major: the burn loss
/// makes tensors of them ([`LossConsts`]), [`crate::fused`] reads them as they are.
#[derive(Debug, Clone)]
pub struct LossTables {
    pub horizon: usize,
    pub phases: usize,
    pub m: usize,
    pub dt: f64,
    pub kappa: f64,
    /// Rollout z_k = z₀ ⊙ mult_k + add_k, [H, M].
    pub mult: Vec<f32>,
    pub add: Vec<f32>,
    /// One step of the flow, [M].
    pub step_mult: Vec<f32>,
    pub step_add: Vec<f32>,
    /// Discount weights (1 − γ)γ^k, [H].
    pub w: Vec<f32>,
    /// The same with w₀ = 0 (terms that sum from k = 1), [H].
    pub w_from1: Vec<f32>,
    /// λ-scaled factor c_k = (1 − γd)/(1 − γ) ⊙ d^k, d = [1, e^{−λΔt}], [H, M].
    pub c: Vec<f32>,
}

impl LossTables {
    pub fn new(spec: &NetSpec, horizon: usize, gamma: f64, kappa: f64, omega: &[f64], lambda: &[f64], dt: f64) -> Self {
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
        let step_mult = (0..m).map(|i| if i < p { 1.0 } else { (-lambda[i - p] * dt).exp() as f32 }).collect();
        let step_add = (0..m).map(|i| if i < p { (omega[i] * dt) as f32 } else { 0.0 }).collect();
        let w: Vec<f32> = (0..horizon).map(|k| ((1.0 - gamma) * gamma.powi(k as i32)) as f32).collect();
        let mut w_from1 = w.clone();
        w_from1[0] = 0.0;
        Self { horizon, phases: p, m, dt, kappa, mult, add, step_mult, step_add, w, w_from1, c }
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
    pub fn new(d: &crate::fused::Draws, h: usize, m: usize, n_obs: usize, device: &Device) -> Self {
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

    /// The terms from their values in the order of [`Terms::NAMES`].
    pub fn from_values([rec, enc, dec, lat, rec_diff, dec_diff]: [f64; 6]) -> Self {
        Self { rec, enc, dec, lat, rec_diff, dec_diff }
    }

    /// The sum of the terms `on` switches on.
    pub fn total(&self, on: LossSwitches) -> f64 {
        self.values().iter().zip(on.flags()).filter(|(_, enabled)| *enabled).map(|(v, _)| v).sum()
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

#[cfg(test)]
mod tests {
    //! The six terms against a scalar re-computation from the network's own encoder and
    //! decoder outputs: the weights, the ranges of k, κ, the λ-scaled c_k, the unwrapping with
    //! the learned scale and the noise draws, on a tiny batch whose phases cross the branch cut.

    use burn::module::Param;

    use super::*;

    const B: usize = 2;
    const H: usize = 8;
    const N: usize = 2;
    const M: usize = 2;
    const P: usize = 1;
    const GAMMA: f64 = 0.9;
    const KAPPA: f64 = 0.7;
    const OMEGA: f64 = 2.0;
    const LAMBDA: f64 = 3.0;
    const DT: f64 = 0.1;

    fn t2(v: Vec<f32>, shape: [usize; 2], device: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v, shape), device)
    }

    fn rows(t: Tensor<2>, width: usize) -> Vec<Vec<f64>> {
        to_vec(t).chunks(width).map(|r| r.iter().map(|&v| v as f64).collect()).collect()
    }

    #[test]
    fn each_term_matches_a_hand_computation() {
        let device = Device::flex();
        let spec = NetSpec { n_obs: N, phases: P, latent_dim: M, hidden: vec![6] };
        // Windows along circles of the observation plane, so that the encoded phase turns
        // with them; the first seed whose phases cross the branch cut exercises unwrapping.
        let xs: Vec<f32> = (0..B * H)
            .flat_map(|i| {
                let (b, k) = (i / H, i % H);
                let th = 0.9 * k as f64 + 1.3 * b as f64;
                [(2.0 * th.cos()) as f32, (2.0 * th.sin() + 0.3) as f32]
            })
            .collect();
        let x = t2(xs.clone(), [B * H, N], &device);
        let scale = 1.2f32;
        let (net, z) = (0..200)
            .find_map(|seed| {
                let mut net = PaNet::init(&spec, seed, &device);
                net.encoder_scale = Param::from_data(TensorData::new(vec![scale], [1]), &device);
                net.decoder_scale = Param::from_data(TensorData::new(vec![0.9f32], [1]), &device);
                let z = rows(net.encode(x.clone(), P), M);
                let wraps = (0..B * H)
                    .filter(|&i| i % H > 0 && (z[i][0] - z[i - 1][0]).abs() > std::f64::consts::PI * scale as f64)
                    .count();
                (wraps > 0).then_some((net, z))
            })
            .expect("a seed whose encoded phases wrap");
        let k = LossConsts::new(&LossTables::new(&spec, H, GAMMA, KAPPA, &[OMEGA], &[LAMBDA], DT), &device);
        let eps = |len: usize, f: f32| (0..len).map(|i| f * ((i % 5) as f32 - 2.0)).collect::<Vec<f32>>();
        let batch = Batch {
            x: x.clone(),
            b: B,
            eps_z0: t3(eps(B * M, 0.01), [B, 1, M], &device),
            eps_dec: t2(eps(B * H * M, 0.02), [B * H, M], &device),
            eps_lat: t3(eps(B * (H - 1) * M, 0.03), [B, H - 1, M], &device),
        };
        let on = LossSwitches { rec: true, enc: true, dec: true, lat: true, rec_diff: true, dec_diff: true };
        let (total, terms) = loss(&net, &spec, &k, &batch, on);

        // By hand, in f64.
        let (e0, ed, el) = (eps(B * M, 0.01), eps(B * H * M, 0.02), eps(B * (H - 1) * M, 0.03));
        let period = std::f64::consts::TAU * scale as f64;
        let mut zu = z.clone();
        for b in 0..B {
            let mut offset = 0.0;
            for kk in 1..H {
                let jump = z[b * H + kk][0] - z[b * H + kk - 1][0];
                if jump > period / 2.0 {
                    offset -= period;
                } else if jump < -period / 2.0 {
                    offset += period;
                }
                zu[b * H + kk][0] = z[b * H + kk][0] + offset;
            }
        }
        let w = |kk: usize| (1.0 - GAMMA) * GAMMA.powi(kk as i32);
        let d = (-LAMBDA * DT).exp();
        let c = |kk: usize, i: usize| if i < P { 1.0 } else { (1.0 - GAMMA * d) / (1.0 - GAMMA) * d.powi(kk as i32) };
        let flow = |z: &[f64], t: f64| vec![z[0] + OMEGA * t, z[1] * (-LAMBDA * t).exp()];
        let mut zf = vec![];
        for b in 0..B {
            let z0: Vec<f64> = (0..M).map(|i| zu[b * H][i] + e0[b * M + i] as f64).collect();
            for kk in 0..H {
                zf.push(flow(&z0, kk as f64 * DT));
            }
        }
        let decode = |zs: &[Vec<f64>]| {
            let flat: Vec<f32> = zs.iter().flatten().map(|&v| v as f32).collect();
            rows(net.decode(t2(flat, [zs.len(), M], &device), P), N)
        };
        let xrec = decode(&zf);
        // The decoder's second input is h(x) + ε as encoded (wrapped), not unwrapped.
        let zq2: Vec<Vec<f64>> = (0..B * H).map(|r| (0..M).map(|i| z[r][i] + ed[r * M + i] as f64).collect()).collect();
        let xdec = decode(&zq2);
        let xr: Vec<Vec<f64>> = xs.chunks(N).map(|r| r.iter().map(|&v| v as f64).collect()).collect();
        let mean_abs = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| (p - q).abs()).sum::<f64>() / a.len() as f64;
        let (mut rec, mut dec, mut rec_diff, mut dec_diff, mut enc, mut lat) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for b in 0..B {
            for kk in 0..H {
                let r = b * H + kk;
                rec += w(kk) * mean_abs(&xr[r], &xrec[r]);
                dec += w(kk) * mean_abs(&xr[r], &xdec[r]);
                if kk + 1 < H {
                    let v = |y: &[Vec<f64>]| (0..N).map(|j| (y[r + 1][j] - y[r][j]) / DT).collect::<Vec<f64>>();
                    rec_diff += w(kk) * mean_abs(&v(&xr), &v(&xrec));
                    dec_diff += w(kk) * mean_abs(&v(&xr), &v(&xdec));
                }
                if kk >= 1 {
                    let e: Vec<f64> = (0..M).map(|i| (zu[r][i] - zf[r][i]).abs() * c(kk, i)).collect();
                    enc += w(kk) * e.iter().sum::<f64>() / M as f64;
                    let prev: Vec<f64> =
                        (0..M).map(|i| zu[r - 1][i] + el[(b * (H - 1) + kk - 1) * M + i] as f64).collect();
                    let one = flow(&prev, DT);
                    let e: Vec<f64> = (0..M).map(|i| (zu[r][i] - one[i]).abs() * c(kk, i)).collect();
                    lat += w(kk) * e.iter().sum::<f64>() / M as f64;
                }
            }
        }
        let n = B as f64;
        let want = Terms {
            rec: rec / n,
            dec: dec / n,
            rec_diff: rec_diff / n * DT.sqrt(),
            dec_diff: dec_diff / n * DT.sqrt(),
            enc: KAPPA * enc / n,
            lat: (2.0 - KAPPA) * lat / n,
        };
        for ((name, got), want) in Terms::NAMES.iter().zip(terms.values()).zip(want.values()) {
            assert!((got - want).abs() <= 1e-4 * want.abs().max(1e-3), "{name}: loss {got}, by hand {want}");
        }
        let sum: f64 = want.values().iter().sum();
        let total = to_vec(total)[0] as f64;
        assert!((total - sum).abs() <= 1e-4 * sum, "total {total} vs {sum}");
        // A switched-off term leaves the total but is still reported.
        let off = LossSwitches { lat: false, ..on };
        let (total_off, terms_off) = loss(&net, &spec, &k, &batch, off);
        assert!((to_vec(total_off)[0] as f64 - (sum - want.lat)).abs() <= 1e-4 * sum);
        assert_eq!(terms_off.lat, terms.lat);
    }
}
