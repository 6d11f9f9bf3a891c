//! The phase-amplitude encoder/decoder, structured as the reference builds them: ReLU MLPs, an
//! atan2 phase head with a learnable scale s, cos/sin phase features with their own scale s′,
//! Xavier-uniform weights (ReLU gain √2) and zero biases. Plain f32 weights: the trainer steps
//! them in [`crate::fused`], and evaluation and export read them here.

use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Uniform};
use rayon::prelude::*;

use crate::linalg::{View, matmul};

/// Sizes of the two networks.
#[derive(Debug, Clone, PartialEq)]
pub struct NetSpec {
    pub n_obs: usize,
    pub phases: usize,
    pub latent_dim: usize,
    pub hidden: Vec<usize>,
}

impl NetSpec {
    pub fn amplitudes(&self) -> usize {
        self.latent_dim - self.phases
    }
    /// Encoder outputs: a pair (a, b) per phase, then the amplitudes.
    pub fn encoder_out(&self) -> usize {
        self.latent_dim + self.phases
    }
    /// Decoder inputs: cos and sin per phase, then the amplitudes.
    pub fn decoder_in(&self) -> usize {
        self.latent_dim + self.phases
    }
}

/// An affine layer y = x W + b, W row-major [d_in, d_out].
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub d_in: usize,
    pub d_out: usize,
}

impl Dense {
    fn init(d_in: usize, d_out: usize, rng: &mut StdRng) -> Self {
        let bound = 2f64.sqrt() * (6.0 / (d_in + d_out) as f64).sqrt();
        let u = Uniform::new_inclusive(-bound, bound).unwrap();
        let w: Vec<f32> = (0..d_in * d_out).map(|_| u.sample(rng) as f32).collect();
        Self { w, b: vec![0f32; d_out], d_in, d_out }
    }
}

/// Dense → ReLU → … → Dense (linear last layer).
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Dense>,
}

/// Rows per piece of a batched forward pass: the pieces run in parallel, and a fixed size
/// keeps every row's arithmetic the same whatever the number of threads.
const FORWARD_ROWS: usize = 2048;

impl Mlp {
    fn init(sizes: &[usize], rng: &mut StdRng) -> Self {
        Self { layers: sizes.windows(2).map(|w| Dense::init(w[0], w[1], rng)).collect() }
    }

    /// The outputs of `x` ([rows, d_in] row-major), [rows, d_out].
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let (d_in, d_out) = (self.layers[0].d_in, self.layers[self.layers.len() - 1].d_out);
        assert_eq!(x.len() % d_in, 0, "rows of {d_in} inputs");
        let mut out = vec![0f32; x.len() / d_in * d_out];
        out.par_chunks_mut(FORWARD_ROWS * d_out)
            .zip(x.par_chunks(FORWARD_ROWS * d_in))
            .for_each(|(dst, src)| dst.copy_from_slice(&self.forward_piece(src)));
        out
    }

    fn forward_piece(&self, x: &[f32]) -> Vec<f32> {
        let rows = x.len() / self.layers[0].d_in;
        let last = self.layers.len() - 1;
        let mut h = x.to_vec();
        for (i, l) in self.layers.iter().enumerate() {
            let mut y: Vec<f32> = l.b.iter().copied().cycle().take(rows * l.d_out).collect();
            matmul(&mut y, true, View::rows(&h, l.d_in), View::rows(&l.w, l.d_out), rows, l.d_in, l.d_out);
            if i < last {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            h = y;
        }
        h
    }
}

/// Encoder h and decoder ζ, acting on normalised observables.
#[derive(Debug, Clone, PartialEq)]
pub struct PaNet {
    pub encoder: Mlp,
    pub decoder: Mlp,
    /// s: φ = s·atan2(b, a).
    pub encoder_scale: f32,
    /// s′: decoder features cos(s′φ), sin(s′φ).
    pub decoder_scale: f32,
}

impl PaNet {
    pub fn init(spec: &NetSpec, seed: u64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_0f_1500c4);
        let mut enc = vec![spec.n_obs];
        enc.extend(&spec.hidden);
        enc.push(spec.encoder_out());
        let mut dec = vec![spec.decoder_in()];
        dec.extend(&spec.hidden);
        dec.push(spec.n_obs);
        Self {
            encoder: Mlp::init(&enc, &mut rng),
            decoder: Mlp::init(&dec, &mut rng),
            encoder_scale: 1.0,
            decoder_scale: 1.0,
        }
    }

    /// z = h(x): [N, n_obs] → [N, M] row-major, phases first, in (−sπ, sπ].
    pub fn encode(&self, x: &[f32], phases: usize) -> Vec<f32> {
        self.latent_of_head(&self.encoder.forward(x), phases)
    }

    /// z from the encoder's raw output [N, M + P] (each phase's pair (a, b), then the
    /// amplitudes): φ = s·atan2(b, a).
    pub fn latent_of_head(&self, out: &[f32], phases: usize) -> Vec<f32> {
        let width = self.encoder.layers[self.encoder.layers.len() - 1].d_out;
        let m = width - phases;
        let mut z = Vec::with_capacity(out.len() / width * m);
        for row in out.chunks_exact(width) {
            z.extend(row.chunks_exact(2).take(phases).map(|ab| ab[1].atan2(ab[0]) * self.encoder_scale));
            z.extend_from_slice(&row[2 * phases..]);
        }
        z
    }

    /// x = ζ(z): [N, M] → [N, n_obs] row-major.
    pub fn decode(&self, z: &[f32], phases: usize) -> Vec<f32> {
        let m = self.decoder.layers[0].d_in - phases;
        assert_eq!(z.len() % m, 0, "rows of {m} latents");
        let mut feats = Vec::with_capacity(z.len() / m * (m + phases));
        for row in z.chunks_exact(m) {
            let phi = row[..phases].iter().map(|&p| p * self.decoder_scale);
            feats.extend(phi.clone().map(f32::cos));
            feats.extend(phi.map(f32::sin));
            feats.extend_from_slice(&row[phases..]);
        }
        self.decoder.forward(&feats)
    }

    pub fn scales(&self) -> (f64, f64) {
        (self.encoder_scale as f64, self.decoder_scale as f64)
    }
}

#[cfg(test)]
mod tests {
    //! The encoder's atan2 head and the decoder's features against a scalar evaluation of the
    //! same weights: x W + b with W [in, out], ReLU between layers only, φ = s·atan2(b, a) of
    //! each output pair (a, b), amplitudes passed through, and the decoder fed
    //! [cos s′φ, sin s′φ, r].

    use super::*;

    fn scalar_mlp(mlp: &Mlp, x: &[f64]) -> Vec<f64> {
        let mut h = x.to_vec();
        for (i, layer) in mlp.layers.iter().enumerate() {
            let (w, b) = (&layer.w, &layer.b);
            let out = b.len();
            let mut y: Vec<f64> = (0..out)
                .map(|o| b[o] as f64 + h.iter().enumerate().map(|(k, v)| v * w[k * out + o] as f64).sum::<f64>())
                .collect();
            if i + 1 < mlp.layers.len() {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            h = y;
        }
        h
    }

    #[test]
    fn the_phase_head_and_the_decoder_features_are_the_papers() {
        let spec = NetSpec { n_obs: 3, phases: 2, latent_dim: 5, hidden: vec![7, 5] };
        let mut net = PaNet::init(&spec, 3);
        let (s, s2) = (1.3f32, 0.8f32);
        net.encoder_scale = s;
        net.decoder_scale = s2;
        // Biases start at zero; give them values so that their path is checked too.
        for layer in net.encoder.layers.iter_mut().chain(net.decoder.layers.iter_mut()) {
            layer.b.iter_mut().enumerate().for_each(|(i, b)| *b = 0.1 * ((i % 3) as f32 - 1.0));
        }
        let xs = [[0.3, -1.2, 0.5], [-2.0, 0.1, 1.7], [0.0, 0.0, 0.0], [1.5, 2.5, -0.7]];
        let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
        let z = net.encode(&flat, spec.phases);
        for (r, x) in xs.iter().enumerate() {
            let out = scalar_mlp(&net.encoder, x);
            assert_eq!(out.len(), spec.encoder_out());
            for p in 0..spec.phases {
                let phi = s as f64 * out[2 * p + 1].atan2(out[2 * p]);
                assert!((z[r * 5 + p] as f64 - phi).abs() < 1e-5, "phase {p} of row {r}");
                assert!(phi.abs() <= s as f64 * std::f64::consts::PI + 1e-6);
            }
            for a in 0..3 {
                assert!((z[r * 5 + 2 + a] as f64 - out[4 + a]).abs() < 1e-5, "amplitude {a} of row {r}");
            }
        }
        let zs = [[0.4, -2.9, 0.1, -0.3, 1.0], [3.1, 1.0, 0.0, 0.5, -1.5]];
        let flat: Vec<f32> = zs.iter().flatten().map(|&v| v as f32).collect();
        let x = net.decode(&flat, spec.phases);
        for (r, z) in zs.iter().enumerate() {
            let s2 = s2 as f64;
            let feats = [(s2 * z[0]).cos(), (s2 * z[1]).cos(), (s2 * z[0]).sin(), (s2 * z[1]).sin(), z[2], z[3], z[4]];
            let want = scalar_mlp(&net.decoder, &feats);
            for j in 0..3 {
                assert!((x[r * 3 + j] as f64 - want[j]).abs() < 1e-4, "decoded {j} of row {r}");
            }
        }
    }
}
