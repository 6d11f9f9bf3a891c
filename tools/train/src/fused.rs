//! The training step with hand-derived gradients: the network of [`crate::net`] and the six
//! losses of [`crate::loss`], forward and backward, on flat f32 buffers that are allocated once
//! and reused, with the matrix products through the `gemm` crate.
//!
//! Why: burn's autodiff step spends about half its time outside the matrix products
//! (fresh zero-filled tensors, copies for narrow/cat, one pass per elementwise op), and each
//! of its products streams the whole batch through memory. Here the batch is processed a few
//! windows at a time ([`GROUP_SAMPLES`]), so a group's activations stay in the core's cache;
//! bias and ReLU run in place on the products' outputs; the loss gradients are written in one
//! pass; and the two cores each take half the windows, with their own buffers.
//!
//! The tests check its loss values by hand and its gradient by central differences; with
//! `--features burn`, `crate::reference` (burn's autodiff of the same losses) checks every
//! parameter's gradient entry on fixed batches.

use crate::config::LossSwitches;
use crate::linalg::{View, matmul};
use crate::loss::{LossTables, Terms};
use crate::net::{Dense, Mlp, NetSpec, PaNet};

/// One batch of training windows and its noise draws, flat and row-major (the shapes of
/// [`crate::loss::Batch`]).
#[derive(Debug, Clone, Default)]
pub struct Draws {
    /// Windows.
    pub b: usize,
    /// [B·H, n_obs], normalised.
    pub x: Vec<f32>,
    /// [B, M].
    pub eps_z0: Vec<f32>,
    /// [B·H, M].
    pub eps_dec: Vec<f32>,
    /// [B, H−1, M].
    pub eps_lat: Vec<f32>,
    /// Scratch: the uniform draws behind one of the noise buffers (its allocation reused).
    pub uniform: Vec<f64>,
}

/// Where one affine layer lives in the flat parameter vector: W [d_in, d_out] row-major,
/// then b [d_out].
#[derive(Debug, Clone, Copy)]
struct LayerAt {
    w: usize,
    b: usize,
    d_in: usize,
    d_out: usize,
}

/// Every parameter of the encoder and decoder in one flat vector, so that the gradient and
/// Adam's moments share its layout.
#[derive(Debug, Clone)]
pub struct Params {
    pub values: Vec<f32>,
    enc: Vec<LayerAt>,
    dec: Vec<LayerAt>,
    s_enc: usize,
    s_dec: usize,
}

impl Params {
    /// The parameters of `net`, copied.
    pub fn from_net(net: &PaNet) -> Self {
        let mut values = Vec::new();
        let take = |mlp: &Mlp, values: &mut Vec<f32>| -> Vec<LayerAt> {
            mlp.layers
                .iter()
                .map(|l| {
                    let w = values.len();
                    values.extend(&l.w);
                    let b = values.len();
                    values.extend(&l.b);
                    LayerAt { w, b, d_in: l.d_in, d_out: l.d_out }
                })
                .collect()
        };
        let enc = take(&net.encoder, &mut values);
        let dec = take(&net.decoder, &mut values);
        let s_enc = values.len();
        values.push(net.encoder_scale);
        let s_dec = values.len();
        values.push(net.decoder_scale);
        Self { values, enc, dec, s_enc, s_dec }
    }

    /// The network with these parameters (for evaluation and export).
    pub fn to_net(&self) -> PaNet {
        let v = &self.values;
        let mlp = |layers: &[LayerAt]| Mlp {
            layers: layers
                .iter()
                .map(|l| Dense {
                    w: v[l.w..l.w + l.d_in * l.d_out].to_vec(),
                    b: v[l.b..l.b + l.d_out].to_vec(),
                    d_in: l.d_in,
                    d_out: l.d_out,
                })
                .collect(),
        };
        PaNet {
            encoder: mlp(&self.enc),
            decoder: mlp(&self.dec),
            encoder_scale: v[self.s_enc],
            decoder_scale: v[self.s_dec],
        }
    }

    pub fn len(&self) -> usize {
        self.values.len()
    }

    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// Each parameter tensor's name and range in the flat layout, in the order of
    /// [`Params::from_net`]: `encoder.{i}.w`, `encoder.{i}.b`, …, `encoder_scale`,
    /// `decoder_scale`.
    pub fn ranges(&self) -> Vec<(String, std::ops::Range<usize>)> {
        let mut out = Vec::new();
        for (name, layers) in [("encoder", &self.enc), ("decoder", &self.dec)] {
            for (i, l) in layers.iter().enumerate() {
                out.push((format!("{name}.{i}.w"), l.w..l.w + l.d_in * l.d_out));
                out.push((format!("{name}.{i}.b"), l.b..l.b + l.d_out));
            }
        }
        out.push(("encoder_scale".into(), self.s_enc..self.s_enc + 1));
        out.push(("decoder_scale".into(), self.s_dec..self.s_dec + 1));
        out
    }
}

/// Adam as burn's `AdamConfig` defines it (β₁ 0.9, β₂ 0.999, ε scaled by the second moment's
/// bias correction), on the flat layout.
#[derive(Debug, Clone)]
pub struct Adam {
    epsilon: f32,
    time: i32,
    m: Vec<f32>,
    v: Vec<f32>,
}

impl Adam {
    const BETA_1: f32 = 0.9;
    const BETA_2: f32 = 0.999;

    pub fn new(len: usize, epsilon: f32) -> Self {
        Self { epsilon, time: 0, m: vec![0.0; len], v: vec![0.0; len] }
    }

    /// One update of `params` along `grad` at learning rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f32) {
        self.time += 1;
        let bc2 = (1.0 - Self::BETA_2.powi(self.time)).sqrt();
        let factor = bc2 / (1.0 - Self::BETA_1.powi(self.time));
        let eps = self.epsilon * bc2;
        for (((p, &g), m), v) in params.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = *m * Self::BETA_1 + g * (1.0 - Self::BETA_1);
            *v = *v * Self::BETA_2 + g * g * (1.0 - Self::BETA_2);
            *p -= lr * (*m * factor / (v.sqrt() + eps));
        }
    }
}

fn resize(buf: &mut Vec<f32>, len: usize) {
    if buf.len() != len {
        buf.resize(len, 0.0);
    }
}

/// burn's `abs` gradient: the sign, 0 at 0.
fn sign(x: f32) -> f32 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The activations of one MLP pass: `acts[i]` is layer i's output (after ReLU but for the
/// last layer), [rows, d_out].
#[derive(Default)]
struct Pass {
    acts: Vec<Vec<f32>>,
}

fn mlp_forward(pass: &mut Pass, values: &[f32], layers: &[LayerAt], input: &[f32], rows: usize) {
    pass.acts.resize_with(layers.len(), Vec::new);
    let last = layers.len() - 1;
    for (i, l) in layers.iter().enumerate() {
        let (before, after) = pass.acts.split_at_mut(i);
        let src: &[f32] = if i == 0 { input } else { &before[i - 1] };
        let dst = &mut after[0];
        resize(dst, rows * l.d_out);
        let bias = &values[l.b..l.b + l.d_out];
        dst.chunks_exact_mut(l.d_out).for_each(|row| row.copy_from_slice(bias));
        let w = &values[l.w..l.w + l.d_in * l.d_out];
        matmul(dst, true, View::rows(src, l.d_in), View::rows(w, l.d_out), rows, l.d_in, l.d_out);
        if i < last {
            dst.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
}

/// Where a backward pass writes: `g` holds the gradient by the last layer's output on entry
/// and is then overwritten, like `spare` (the two alternate); each layer's W and b gradients
/// are added to `params`.
struct Grads<'a> {
    g: &'a mut Vec<f32>,
    spare: &'a mut Vec<f32>,
    params: &'a mut [f32],
}

/// Backpropagates through the MLP of `pass`, writing the input's gradient into `g_input`
/// when asked.
fn mlp_backward(
    pass: &Pass,
    values: &[f32],
    layers: &[LayerAt],
    input: &[f32],
    rows: usize,
    grads: Grads,
    g_input: Option<&mut Vec<f32>>,
) {
    let Grads { g, spare, params } = grads;
    let mut g_input = g_input;
    for (i, l) in layers.iter().enumerate().rev() {
        let src: &[f32] = if i == 0 { input } else { &pass.acts[i - 1] };
        let (d_in, d_out) = (l.d_in, l.d_out);
        // dW += srcᵀ · g, db += Σ_rows g.
        matmul(
            &mut params[l.w..l.w + d_in * d_out],
            true,
            View::transposed(src, d_in),
            View::rows(g, d_out),
            d_in,
            rows,
            d_out,
        );
        let gb = &mut params[l.b..l.b + d_out];
        for row in g.chunks_exact(d_out) {
            gb.iter_mut().zip(row).for_each(|(a, b)| *a += b);
        }
        let w = View::transposed(&values[l.w..l.w + d_in * d_out], d_out);
        if i > 0 {
            resize(spare, rows * d_in);
            matmul(spare, false, View::rows(g, d_out), w, rows, d_out, d_in);
            // ReLU's gradient: only where the layer below was positive (a select, not a
            // conditional store, so that it vectorises).
            spare.iter_mut().zip(src).for_each(|(d, &a)| *d = if a > 0.0 { *d } else { 0.0 });
            std::mem::swap(g, spare);
        } else if let Some(out) = g_input.take() {
            resize(out, rows * d_in);
            matmul(out, false, View::rows(g, d_out), w, rows, d_out, d_in);
        }
    }
}

/// Buffers of [`anchor_loss_and_grad`], kept from step to step.
#[derive(Default)]
pub struct AnchorWork {
    pass: Pass,
    g: Vec<f32>,
    spare: Vec<f32>,
}

/// The phase anchor's term (one-phase models, [`crate::anchor`]): `weight` · the mean over the
/// rows of (a − cos θ)² + (b − sin θ)², with (a, b) the encoder's phase pair before its atan2
/// and `target` the rows' (cos θ, sin θ). Its gradient is added to `grad` (the layout of
/// `params`); only the encoder gets one. Returns the term's value.
pub fn anchor_loss_and_grad(
    params: &Params,
    x: &[f32],
    target: &[f32],
    weight: f32,
    work: &mut AnchorWork,
    grad: &mut [f32],
) -> f64 {
    let rows = target.len() / 2;
    let layers = &params.enc;
    assert_eq!(x.len(), rows * layers[0].d_in, "the anchor's rows and targets");
    assert_eq!(grad.len(), params.len(), "a gradient in the layout of the parameters");
    if rows == 0 {
        return 0.0;
    }
    mlp_forward(&mut work.pass, &params.values, layers, x, rows);
    let width = layers[layers.len() - 1].d_out;
    let out = &work.pass.acts[layers.len() - 1];
    resize(&mut work.g, rows * width);
    work.g.fill(0.0);
    let scale = weight / rows as f32;
    let mut sum = 0.0f64;
    for ((o, t), g) in out.chunks_exact(width).zip(target.chunks_exact(2)).zip(work.g.chunks_exact_mut(width)) {
        let (da, db) = (o[0] - t[0], o[1] - t[1]);
        sum += f64::from(da * da + db * db);
        g[0] = 2.0 * scale * da;
        g[1] = 2.0 * scale * db;
    }
    let grads = Grads { g: &mut work.g, spare: &mut work.spare, params: grad };
    mlp_backward(&work.pass, &params.values, layers, x, rows, grads, None);
    f64::from(weight) * sum / rows as f64
}

/// Samples per group of windows: the batch is processed a few windows at a time, so that
/// a group's activations and gradients stay in the core's L2 cache (about 1.5 MB at hidden
/// 128) instead of streaming every layer through memory.
const GROUP_SAMPLES: usize = 512;

/// One thread's buffers, kept from step to step (allocated on the first), and its share of
/// the gradient.
#[derive(Default)]
struct Lane {
    enc: Pass,
    dec: Pass,
    /// Encoded latents (wrapped) and unwrapped, [G·H, M].
    z: Vec<f32>,
    zu: Vec<f32>,
    /// Decoder inputs [2·G·H, M]: the rollout flow(z₀, k), then h(x_k) + ε; their features
    /// [2·G·H, 2P + A].
    dec_in: Vec<f32>,
    feats: Vec<f32>,
    /// Backpropagated gradients: two buffers the MLP passes alternate between; by the
    /// decoder's features and inputs; by the rollout and the unwrapped latents, [G·H, M].
    g_a: Vec<f32>,
    g_b: Vec<f32>,
    g_feats: Vec<f32>,
    g_in: Vec<f32>,
    g_zf: Vec<f32>,
    g_zu: Vec<f32>,
    phase_seq: Vec<f64>,
    /// This lane's windows' gradient, in the layout of [`Params`]; the six terms' sums.
    grad: Vec<f32>,
    terms: [f64; 6],
}

/// Buffers kept from step to step: one lane per thread.
#[derive(Default)]
pub struct Workspace {
    lanes: Vec<Lane>,
    /// The gradient of the last [`loss_and_grad`], in the layout of [`Params`].
    pub grad: Vec<f32>,
}

/// The loss of one batch and its gradient (left in `work.grad`, in the layout of `params`).
/// Returns the total of the switched-on terms and every term's value.
///
/// The windows are split in two fixed halves, one per thread (rayon's pool), and the halves'
/// gradients are summed in a fixed order: the result does not depend on scheduling.
pub fn loss_and_grad(
    params: &Params,
    spec: &NetSpec,
    k: &LossTables,
    draws: &Draws,
    on: LossSwitches,
    work: &mut Workspace,
) -> (f64, Terms) {
    let b = draws.b;
    assert_eq!(draws.x.len(), b * k.horizon * spec.n_obs, "a batch of B·H samples of n_obs");
    let lanes = if b >= 2 { 2 } else { 1 };
    work.lanes.resize_with(lanes, Lane::default);
    let group = (GROUP_SAMPLES / k.horizon).max(1);
    let run = |lane: &mut Lane, windows: std::ops::Range<usize>| {
        resize(&mut lane.grad, params.len());
        lane.grad.fill(0.0);
        lane.terms = [0.0; 6];
        let mut start = windows.start;
        while start < windows.end {
            let end = (start + group).min(windows.end);
            windows_loss_and_grad(params, spec, k, draws, start..end, on, lane);
            start = end;
        }
    };
    match work.lanes.as_mut_slice() {
        [one] => run(one, 0..b),
        [first, second] => {
            rayon::join(|| run(first, 0..b / 2), || run(second, b / 2..b));
        }
        _ => unreachable!("one or two lanes"),
    }
    resize(&mut work.grad, params.len());
    work.grad.copy_from_slice(&work.lanes[0].grad);
    let mut sums = work.lanes[0].terms;
    for lane in &work.lanes[1..] {
        work.grad.iter_mut().zip(&lane.grad).for_each(|(a, b)| *a += b);
        sums.iter_mut().zip(&lane.terms).for_each(|(a, b)| *a += b);
    }
    let terms = Terms::from_values(sums);
    (terms.total(on), terms)
}

/// One group of windows of a batch: its sizes and its slices of the draws.
struct Group<'a> {
    /// Phases, latent size, horizon, observables.
    p: usize,
    m: usize,
    h: usize,
    n: usize,
    /// Windows in the group, and their rows (windows × horizon).
    b: usize,
    rows: usize,
    x: &'a [f32],
    eps_z0: &'a [f32],
    eps_dec: &'a [f32],
    eps_lat: &'a [f32],
    /// The encoder's output and the decoder's input widths.
    e_out: usize,
    d_in: usize,
    /// The encoder's and the decoder's phase scales.
    s_enc: f32,
    s_dec: f32,
}

/// The loss terms of `windows` (normalised by the whole batch, so that groups add up) and
/// their gradient, added to the lane's: forward through the encoder and the decoder, the
/// observation and latent terms with their gradients, and back.
fn windows_loss_and_grad(
    params: &Params,
    spec: &NetSpec,
    k: &LossTables,
    draws: &Draws,
    windows: std::ops::Range<usize>,
    on: LossSwitches,
    work: &mut Lane,
) {
    let (m, h, n) = (spec.latent_dim, k.horizon, spec.n_obs);
    let (w0, b) = (windows.start, windows.len());
    let v = &params.values;
    let g = Group {
        p: spec.phases,
        m,
        h,
        n,
        b,
        rows: b * h,
        x: &draws.x[w0 * h * n..(w0 + b) * h * n],
        eps_z0: &draws.eps_z0[w0 * m..(w0 + b) * m],
        eps_dec: &draws.eps_dec[w0 * h * m..(w0 + b) * h * m],
        eps_lat: &draws.eps_lat[w0 * (h - 1) * m..(w0 + b) * (h - 1) * m],
        e_out: spec.encoder_out(),
        d_in: spec.decoder_in(),
        s_enc: v[params.s_enc],
        s_dec: v[params.s_dec],
    };
    encode(&g, params, work);
    decode(&g, params, k, work);
    observation_terms(&g, k, draws, on, work);
    latent_terms(&g, k, draws, on, work);
    backward(&g, params, k, work);
}

/// The encoder and its atan2 head, and the phases unwrapped along each window.
fn encode(g: &Group, params: &Params, work: &mut Lane) {
    let (p, m, h, b, rows, x, e_out, s_enc) = (g.p, g.m, g.h, g.b, g.rows, g.x, g.e_out, g.s_enc);
    let v = &params.values;
    // Encoder and the atan2 head.
    mlp_forward(&mut work.enc, v, &params.enc, x, rows);
    let out = work.enc.acts.last().expect("an encoder layer");
    resize(&mut work.z, rows * m);
    for (zr, o) in work.z.chunks_exact_mut(m).zip(out.chunks_exact(e_out)) {
        for pi in 0..p {
            zr[pi] = o[2 * pi + 1].atan2(o[2 * pi]) * s_enc;
        }
        zr[p..].copy_from_slice(&o[2 * p..]);
    }

    // Unwrapped along each window by whole periods 2π|s|: constants, no gradient (loss.rs).
    let period = std::f64::consts::TAU * (s_enc as f64).abs().max(1e-6);
    work.zu.clone_from(&work.z);
    work.phase_seq.resize(h, 0.0);
    for bi in 0..b {
        for pi in 0..p {
            for ki in 0..h {
                work.phase_seq[ki] = work.z[(bi * h + ki) * m + pi] as f64;
            }
            for (ki, o) in
                isochron_model::latent::phase::unwrap_offsets(&work.phase_seq, period).into_iter().enumerate()
            {
                work.zu[(bi * h + ki) * m + pi] += o as f32;
            }
        }
    }
}

/// The decoder's inputs (q₁'s rollout and q₂'s encodings), their features and the decoder.
fn decode(g: &Group, params: &Params, k: &LossTables, work: &mut Lane) {
    let (p, m, h, b, rows, eps_z0, eps_dec, d_in, s_dec) =
        (g.p, g.m, g.h, g.b, g.rows, g.eps_z0, g.eps_dec, g.d_in, g.s_dec);
    let v = &params.values;
    // Decoder inputs: q₁'s rollout from z₀ = h(x₀) + ε, then q₂'s h(x_k) + ε (wrapped).
    resize(&mut work.dec_in, 2 * rows * m);
    let (zf, zq2) = work.dec_in.split_at_mut(rows * m);
    for bi in 0..b {
        for ki in 0..h {
            let r = (bi * h + ki) * m;
            for i in 0..m {
                let z0 = work.zu[bi * h * m + i] + eps_z0[bi * m + i];
                zf[r + i] = z0 * k.mult[ki * m + i] + k.add[ki * m + i];
            }
        }
    }
    zq2.iter_mut().zip(work.z.iter().zip(eps_dec)).for_each(|(d, (z, e))| *d = z + e);
    resize(&mut work.feats, 2 * rows * d_in);
    for (f, z) in work.feats.chunks_exact_mut(d_in).zip(work.dec_in.chunks_exact(m)) {
        for pi in 0..p {
            let (sin, cos) = (z[pi] * s_dec).sin_cos();
            f[pi] = cos;
            f[p + pi] = sin;
        }
        f[2 * p..].copy_from_slice(&z[p..]);
    }
    mlp_forward(&mut work.dec, v, &params.dec, &work.feats, 2 * rows);
}

/// The four observation terms, and their gradient by the decoder's outputs.
fn observation_terms(g: &Group, k: &LossTables, draws: &Draws, on: LossSwitches, work: &mut Lane) {
    let (h, n, b, rows, x) = (g.h, g.n, g.b, g.rows, g.x);
    // The four observation terms and their gradient by the decoder's outputs (rollout rows
    // first, then q₂'s): the L1 gradient is the sign, each weighted as the loss weights it.
    let y = work.dec.acts.last().expect("a decoder layer");
    let g_y = &mut work.g_a;
    resize(g_y, 2 * rows * n);
    g_y.fill(0.0);
    let per_obs = 1.0 / (draws.b * n) as f64;
    let (dt, sqrt_dt) = (k.dt as f32, k.dt.sqrt());
    let gate = |flag: bool| if flag { 1.0f32 } else { 0.0 };
    let mut sums = [[0.0f64; 2]; 2];
    for (half, (on_abs, on_diff)) in [(on.rec, on.rec_diff), (on.dec, on.dec_diff)].into_iter().enumerate() {
        let off = half * rows * n;
        let [sum, sum_diff] = &mut sums[half];
        for bi in 0..b {
            for ki in 0..h {
                let r = (bi * h + ki) * n;
                let w = k.w[ki] as f64;
                let coef = (w * per_obs) as f32 * gate(on_abs);
                for j in 0..n {
                    let e = y[off + r + j] - x[r + j];
                    *sum += w * e.abs() as f64;
                    g_y[off + r + j] += coef * sign(e);
                }
                if ki + 1 < h {
                    // Δ(y)_k = (y_{k+1} − y_k)/Δt against the data's, weighted by √Δt.
                    let coef = (w * per_obs * sqrt_dt / k.dt) as f32 * gate(on_diff);
                    for j in 0..n {
                        let e = (x[r + n + j] - x[r + j]) / dt - (y[off + r + n + j] - y[off + r + j]) / dt;
                        *sum_diff += w * e.abs() as f64;
                        let g = coef * sign(e);
                        g_y[off + r + n + j] -= g;
                        g_y[off + r + j] += g;
                    }
                }
            }
        }
    }
    // In the order of Terms::values.
    let terms = &mut work.terms;
    terms[0] += sums[0][0] * per_obs;
    terms[4] += sums[0][1] * per_obs * sqrt_dt;
    terms[2] += sums[1][0] * per_obs;
    terms[5] += sums[1][1] * per_obs * sqrt_dt;
}

/// The latent terms, and their gradient by the unwrapped latents and by the rollout.
fn latent_terms(g: &Group, k: &LossTables, draws: &Draws, on: LossSwitches, work: &mut Lane) {
    let (m, h, b, rows, eps_lat) = (g.m, g.h, g.b, g.rows, g.eps_lat);
    let gate = |flag: bool| if flag { 1.0f32 } else { 0.0 };
    // The latent terms, by the unwrapped latents and by the rollout.
    let (g_zu, g_zf) = (&mut work.g_zu, &mut work.g_zf);
    resize(g_zu, rows * m);
    resize(g_zf, rows * m);
    g_zu.fill(0.0);
    g_zf.fill(0.0);
    let per_latent = 1.0 / (draws.b * m) as f64;
    let (mut enc_sum, mut lat_sum) = (0.0f64, 0.0f64);
    let (zf, zu) = (&work.dec_in[..rows * m], &work.zu);
    for bi in 0..b {
        for ki in 0..h {
            let r = (bi * h + ki) * m;
            let w1 = k.w_from1[ki] as f64;
            for i in 0..m {
                let c = k.c[ki * m + i] as f64;
                // κ·|c ⊙ (h(x_k) − flow(z₀, k))|
                let e = zu[r + i] - zf[r + i];
                enc_sum += w1 * c * e.abs() as f64;
                let g = (k.kappa * w1 * c * per_latent) as f32 * gate(on.enc) * sign(e);
                g_zu[r + i] += g;
                g_zf[r + i] -= g;
                if ki >= 1 {
                    // (2 − κ)·|c ⊙ (h(x_k) − flow(h(x_{k−1}) + ε, Δt))|
                    let prev = zu[r - m + i] + eps_lat[(bi * (h - 1) + ki - 1) * m + i];
                    let e = zu[r + i] - (prev * k.step_mult[i] + k.step_add[i]);
                    lat_sum += w1 * c * e.abs() as f64;
                    let g = ((2.0 - k.kappa) * w1 * c * per_latent) as f32 * gate(on.lat) * sign(e);
                    g_zu[r + i] += g;
                    g_zu[r - m + i] -= g * k.step_mult[i];
                }
            }
        }
    }
    work.terms[1] += k.kappa * enc_sum * per_latent;
    work.terms[3] += (2.0 - k.kappa) * lat_sum * per_latent;
}

/// Back through the decoder, the rollout and the encoder, into the parameters' gradient.
fn backward(g: &Group, params: &Params, k: &LossTables, work: &mut Lane) {
    let (p, m, h, b, rows, x, e_out, d_in, s_enc, s_dec) =
        (g.p, g.m, g.h, g.b, g.rows, g.x, g.e_out, g.d_in, g.s_enc, g.s_dec);
    let v = &params.values;
    // Back through the decoder to its features, then to its inputs (the cos/sin features).
    let dec_rows = 2 * rows;
    mlp_backward(
        &work.dec,
        v,
        &params.dec,
        &work.feats,
        dec_rows,
        Grads { g: &mut work.g_a, spare: &mut work.g_b, params: &mut work.grad },
        Some(&mut work.g_feats),
    );
    resize(&mut work.g_in, dec_rows * m);
    let mut g_s_dec = 0.0f64;
    for ((gi, gf), z) in
        work.g_in.chunks_exact_mut(m).zip(work.g_feats.chunks_exact(d_in)).zip(work.dec_in.chunks_exact(m))
    {
        for pi in 0..p {
            let (sin, cos) = (z[pi] * s_dec).sin_cos();
            let g = -sin * gf[pi] + cos * gf[p + pi];
            gi[pi] = g * s_dec;
            g_s_dec += (z[pi] * g) as f64;
        }
        gi[p..].copy_from_slice(&gf[2 * p..]);
    }
    work.grad[params.s_dec] += g_s_dec as f32;

    // To the encoded latent: the rollout's gradient flows back to z₀ = zu at k = 0 (plus ε),
    // q₂'s and the latent terms' to z (the unwrapping offsets are constants).
    let (g_rollout, g_q2) = work.g_in.split_at(rows * m);
    let (g_zu, g_zf) = (&mut work.g_zu, &mut work.g_zf);
    g_zf.iter_mut().zip(g_rollout).for_each(|(a, b)| *a += b);
    for bi in 0..b {
        for i in 0..m {
            let g0: f32 = (0..h).map(|ki| g_zf[(bi * h + ki) * m + i] * k.mult[ki * m + i]).sum();
            g_zu[bi * h * m + i] += g0;
        }
    }
    g_zu.iter_mut().zip(g_q2).for_each(|(a, b)| *a += b);

    // Through the atan2 head, φ = s·atan2(b, a), into the encoder's outputs.
    let out = work.enc.acts.last().expect("an encoder layer");
    let g_out = &mut work.g_a;
    resize(g_out, rows * e_out);
    let mut g_s_enc = 0.0f64;
    for ((go, o), gz) in g_out.chunks_exact_mut(e_out).zip(out.chunks_exact(e_out)).zip(work.g_zu.chunks_exact(m)) {
        for pi in 0..p {
            let (a, bb) = (o[2 * pi], o[2 * pi + 1]);
            let den = a * a + bb * bb;
            go[2 * pi] = gz[pi] * s_enc * (-bb / den);
            go[2 * pi + 1] = gz[pi] * s_enc * (a / den);
            g_s_enc += (gz[pi] * bb.atan2(a)) as f64;
        }
        go[2 * p..].copy_from_slice(&gz[p..]);
    }
    work.grad[params.s_enc] += g_s_enc as f32;
    mlp_backward(
        &work.enc,
        v,
        &params.enc,
        x,
        rows,
        Grads { g: &mut work.g_a, spare: &mut work.g_b, params: &mut work.grad },
        None,
    );
}

#[cfg(test)]
pub(crate) mod tests {
    //! The fused step checked without another implementation: its six loss values against a
    //! scalar re-computation from the network's own encoder and decoder outputs, its gradient
    //! against central differences of its own loss along random directions in each parameter
    //! tensor, a batch split into groups against the same batch in halves, and Adam against
    //! its update rule in f64. With `--features burn`, `crate::reference` also checks every
    //! gradient entry against burn's autodiff.

    use rand::{Rng, SeedableRng, rngs::StdRng};

    use super::*;

    pub(crate) fn spec() -> NetSpec {
        NetSpec { n_obs: 3, phases: 2, latent_dim: 5, hidden: vec![7, 6] }
    }

    /// A network with non-trivial biases and scales.
    pub(crate) fn net() -> PaNet {
        let mut net = PaNet::init(&spec(), 11);
        for layer in net.encoder.layers.iter_mut().chain(net.decoder.layers.iter_mut()) {
            layer.b.iter_mut().enumerate().for_each(|(i, b)| *b = 0.1 * ((i % 3) as f32 - 0.8));
        }
        net.encoder_scale = 1.2;
        net.decoder_scale = 0.9;
        net
    }

    pub(crate) fn draws(b: usize, h: usize, seed: u64) -> Draws {
        let m = spec().latent_dim;
        let mut rng = StdRng::seed_from_u64(seed);
        let mut uniform = |len: usize, scale: f32| (0..len).map(|_| scale * rng.random_range(-1.0f32..1.0)).collect();
        // Smooth windows (circles in the first two observables), so velocities are sensible.
        let x = (0..b * h)
            .flat_map(|i| {
                let th = 0.7 * (i % h) as f32 + 1.9 * (i / h) as f32;
                [1.5 * th.cos(), 1.5 * th.sin(), 0.3 * (2.0 * th).sin()]
            })
            .collect();
        Draws {
            b,
            x,
            eps_z0: uniform(b * m, 0.05),
            eps_dec: uniform(b * h * m, 0.05),
            eps_lat: uniform(b * (h - 1) * m, 0.05),
            uniform: Vec::new(),
        }
    }

    /// 37 rows of observations and the anchor's (cos θ, sin θ) targets for them.
    pub(crate) fn anchor_rows() -> (Vec<f32>, Vec<f32>) {
        let rows = 37;
        let mut rng = StdRng::seed_from_u64(4);
        let x: Vec<f32> = (0..rows * spec().n_obs).map(|_| rng.random_range(-2.0f32..2.0)).collect();
        let target: Vec<f32> = (0..rows)
            .flat_map(|_| {
                let th: f32 = rng.random_range(-3.2f32..3.2);
                [th.cos(), th.sin()]
            })
            .collect();
        (x, target)
    }

    pub(crate) fn tables(h: usize) -> LossTables {
        LossTables::new(&spec(), h, 0.9, 0.7, &[2.0, 5.0], &[3.0, 1.0, 0.5], 0.1)
    }

    const ALL: LossSwitches =
        LossSwitches { rec: true, enc: true, dec: true, lat: true, rec_diff: true, dec_diff: true };

    /// The six terms of a tiny batch whose encoded phases cross the branch cut, against the
    /// paper's sums in f64 from the network's own h and ζ: the weights, the ranges of k, κ,
    /// the λ-scaled c_k, the unwrapping with the learned scale and the noise draws.
    #[test]
    fn each_term_matches_a_hand_computation() {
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
        let scale = 1.2f32;
        let rows = |v: Vec<f32>, width: usize| -> Vec<Vec<f64>> {
            v.chunks(width).map(|r| r.iter().map(|&v| v as f64).collect()).collect()
        };
        let (net, z) = (0..200)
            .find_map(|seed| {
                let mut net = PaNet::init(&spec, seed);
                net.encoder_scale = scale;
                net.decoder_scale = 0.9;
                let z = rows(net.encode(&xs, P), M);
                let wraps = (0..B * H)
                    .filter(|&i| i % H > 0 && (z[i][0] - z[i - 1][0]).abs() > std::f64::consts::PI * scale as f64)
                    .count();
                (wraps > 0).then_some((net, z))
            })
            .expect("a seed whose encoded phases wrap");
        let k = LossTables::new(&spec, H, GAMMA, KAPPA, &[OMEGA], &[LAMBDA], DT);
        let eps = |len: usize, f: f32| (0..len).map(|i| f * ((i % 5) as f32 - 2.0)).collect::<Vec<f32>>();
        let (e0, ed, el) = (eps(B * M, 0.01), eps(B * H * M, 0.02), eps(B * (H - 1) * M, 0.03));
        let d = Draws {
            b: B,
            x: xs.clone(),
            eps_z0: e0.clone(),
            eps_dec: ed.clone(),
            eps_lat: el.clone(),
            uniform: Vec::new(),
        };
        let params = Params::from_net(&net);
        let (total, terms) = loss_and_grad(&params, &spec, &k, &d, ALL, &mut Workspace::default());

        // By hand, in f64.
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
        let dd = (-LAMBDA * DT).exp();
        let c = |kk: usize, i: usize| if i < P { 1.0 } else { (1.0 - GAMMA * dd) / (1.0 - GAMMA) * dd.powi(kk as i32) };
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
            rows(net.decode(&flat, P), N)
        };
        let xrec = decode(&zf);
        // The decoder's second input is h(x) + ε as encoded (wrapped), not unwrapped.
        let zq2: Vec<Vec<f64>> = (0..B * H).map(|r| (0..M).map(|i| z[r][i] + ed[r * M + i] as f64).collect()).collect();
        let xdec = decode(&zq2);
        let xr = rows(xs, N);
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
            assert!((got - want).abs() <= 1e-4 * want.abs().max(1e-3), "{name}: fused {got}, by hand {want}");
        }
        let sum: f64 = want.values().iter().sum();
        assert!((total - sum).abs() <= 1e-4 * sum, "total {total} vs {sum}");
        // A switched-off term leaves the total but is still reported.
        let off = LossSwitches { lat: false, ..ALL };
        let (total_off, terms_off) = loss_and_grad(&params, &spec, &k, &d, off, &mut Workspace::default());
        assert!((total_off - (sum - want.lat)).abs() <= 1e-4 * sum);
        assert_eq!(terms_off.lat, terms.lat);
    }

    /// The directional derivative of `f` at `params` along ±1 steps in `range`: a central
    /// difference of step `h`, and the gradient's dot product with the same direction.
    fn along(
        params: &Params,
        range: std::ops::Range<usize>,
        grad: &[f32],
        h: f32,
        seed: u64,
        mut f: impl FnMut(&Params) -> f64,
    ) -> (f64, f64) {
        let mut rng = StdRng::seed_from_u64(seed);
        let dir: Vec<f32> = range.clone().map(|_| if rng.random_bool(0.5) { 1.0 } else { -1.0 }).collect();
        let shifted = |sign: f32| {
            let mut p = params.clone();
            p.values[range.clone()].iter_mut().zip(&dir).for_each(|(v, d)| *v += sign * h * d);
            p
        };
        let numeric = (f(&shifted(1.0)) - f(&shifted(-1.0))) / (2.0 * h as f64);
        let analytic = grad[range].iter().zip(&dir).map(|(g, d)| f64::from(g * d)).sum();
        (numeric, analytic)
    }

    /// Every parameter tensor's gradient, the six losses' and the anchor's, against central
    /// differences of the fused loss itself along three random ±1 directions per tensor.
    /// Measured on this net at a step of 1e-4: at most 4.5e-3 of the directional derivative,
    /// 1.1e-3 absolute (the f32 loss's rounding: at 3e-5 it grows, at 3e-4 the kinks of the
    /// ReLUs and |·| and the atan2 head's curvature take over, at 1e-3 up to 4e-2). A missing
    /// or wrong term is off by far more than the bound, 1 % plus 2e-3.
    #[test]
    fn the_gradient_matches_central_differences_in_every_tensor() {
        const STEP: f32 = 1e-4;
        let within = |numeric: f64, analytic: f64| (numeric - analytic).abs() <= 1e-2 * analytic.abs() + 2e-3;
        let (b, h) = (5, 9);
        let k = tables(h);
        let params = Params::from_net(&net());
        let some = LossSwitches { enc: false, rec_diff: false, ..ALL };
        let mut worst = 0f64;
        for (seed, on) in [(1, ALL), (3, some)] {
            let d = draws(b, h, seed);
            let mut work = Workspace::default();
            loss_and_grad(&params, &spec(), &k, &d, on, &mut work);
            let grad = work.grad.clone();
            for (t, (name, range)) in params.ranges().into_iter().enumerate() {
                for dir in 0..3 {
                    let (numeric, analytic) = along(&params, range.clone(), &grad, STEP, 100 * t as u64 + dir, |p| {
                        loss_and_grad(p, &spec(), &k, &d, on, &mut Workspace::default()).0
                    });
                    worst = worst.max((numeric - analytic).abs() / analytic.abs().max(1e-3));
                    assert!(
                        within(numeric, analytic),
                        "seed {seed}, {name}, direction {dir}: differences {numeric}, gradient {analytic}"
                    );
                }
            }
        }
        // The anchor's term: only the encoder has a gradient.
        let (x, target) = anchor_rows();
        let anchor =
            |p: &Params, grad: &mut [f32]| anchor_loss_and_grad(p, &x, &target, 0.7, &mut AnchorWork::default(), grad);
        let mut grad = vec![0.0; params.len()];
        anchor(&params, &mut grad);
        for (t, (name, range)) in params.ranges().into_iter().enumerate() {
            if !name.starts_with("encoder.") {
                assert!(grad[range].iter().all(|&g| g == 0.0), "{name}: the anchor reaches only the encoder");
                continue;
            }
            let (numeric, analytic) =
                along(&params, range, &grad, STEP, 7 + t as u64, |p| anchor(p, &mut vec![0.0; p.len()]));
            worst = worst.max((numeric - analytic).abs() / analytic.abs().max(1e-3));
            assert!(within(numeric, analytic), "anchor, {name}: differences {numeric}, gradient {analytic}");
        }
        eprintln!("worst relative difference {worst:.2e}");
    }

    #[test]
    fn a_batch_in_several_groups_per_lane_has_the_gradient_of_its_halves() {
        // H = 100 makes groups of 5 windows: each lane of 6 windows runs a group of 5 and one
        // of 1. Each half alone (two lanes of 3) is one group per lane; the whole batch's
        // terms and gradient are the halves' means.
        let (b, h) = (12, 100);
        assert_eq!(GROUP_SAMPLES / h, 5);
        let k = tables(h);
        let params = Params::from_net(&net());
        let d = draws(b, h, 5);
        let (n, m) = (spec().n_obs, spec().latent_dim);
        let half = |r: std::ops::Range<usize>| Draws {
            b: r.len(),
            x: d.x[r.start * h * n..r.end * h * n].to_vec(),
            eps_z0: d.eps_z0[r.start * m..r.end * m].to_vec(),
            eps_dec: d.eps_dec[r.start * h * m..r.end * h * m].to_vec(),
            eps_lat: d.eps_lat[r.start * (h - 1) * m..r.end * (h - 1) * m].to_vec(),
            uniform: Vec::new(),
        };
        let mut whole = Workspace::default();
        let (_, terms) = loss_and_grad(&params, &spec(), &k, &d, ALL, &mut whole);
        let (mut first, mut second) = (Workspace::default(), Workspace::default());
        let (_, t1) = loss_and_grad(&params, &spec(), &k, &half(0..6), ALL, &mut first);
        let (_, t2) = loss_and_grad(&params, &spec(), &k, &half(6..12), ALL, &mut second);
        for ((w, a), b) in terms.values().iter().zip(t1.values()).zip(t2.values()) {
            let want = (a + b) / 2.0;
            assert!((w - want).abs() <= 1e-5 * want.abs(), "{w} vs {want}");
        }
        for (name, range) in params.ranges() {
            let want: Vec<f32> = range.clone().map(|i| (first.grad[i] + second.grad[i]) / 2.0).collect();
            let scale = want.iter().fold(0f32, |a, v| a.max(v.abs()));
            assert!(scale > 0.0, "{name} has a gradient");
            for (g, w) in whole.grad[range].iter().zip(&want) {
                assert!((g - w).abs() <= 1e-5 * scale, "{name}: {g} vs halves {w}");
            }
        }
    }

    /// Three steps against Adam's rule in f64 as burn writes it: m ← β₁m + (1−β₁)g,
    /// v ← β₂v + (1−β₂)g², θ ← θ − lr·m̂/(√v̂ + ε) with m̂, v̂ bias-corrected.
    #[test]
    fn adam_follows_its_update_rule() {
        let (lr, eps) = (1e-2f32, 1e-8f32);
        let mut theta = vec![0.5f32, -1.0, 2.0, 0.0];
        let mut adam = Adam::new(theta.len(), eps);
        let mut want: Vec<f64> = theta.iter().map(|&v| v as f64).collect();
        let (mut m, mut v) = (vec![0f64; 4], vec![0f64; 4]);
        for t in 1..=3 {
            let g: Vec<f32> = theta.iter().enumerate().map(|(i, &p)| p * (i as f32 + 1.0) - 0.3).collect();
            adam.step(&mut theta, &g, lr);
            for i in 0..4 {
                let g = g[i] as f64;
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let (mh, vh) = (m[i] / (1.0 - 0.9f64.powi(t)), v[i] / (1.0 - 0.999f64.powi(t)));
                want[i] -= lr as f64 * mh / (vh.sqrt() + eps as f64);
            }
            for (a, b) in theta.iter().zip(&want) {
                assert!((*a as f64 - b).abs() <= 1e-6, "step {t}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn the_flat_parameters_come_back_as_the_same_network() {
        let net = net();
        assert_eq!(Params::from_net(&net).to_net(), net);
    }
}
