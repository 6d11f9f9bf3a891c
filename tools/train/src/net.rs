//! The phase-amplitude encoder/decoder as burn modules, structured as the reference builds
//! them: ReLU MLPs, an atan2 phase head with a learnable scale s, cos/sin phase features with
//! their own scale s′, Xavier-uniform weights (ReLU gain √2) and zero biases.

use burn::module::{Module, Param};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Uniform};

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

/// An affine layer y = x W + b, W stored [in, out].
#[derive(Module, Debug)]
pub struct Dense {
    pub w: Param<Tensor<2>>,
    pub b: Param<Tensor<1>>,
}

impl Dense {
    fn init(d_in: usize, d_out: usize, rng: &mut StdRng, device: &Device) -> Self {
        let bound = 2f64.sqrt() * (6.0 / (d_in + d_out) as f64).sqrt();
        let u = Uniform::new_inclusive(-bound, bound).unwrap();
        let w: Vec<f32> = (0..d_in * d_out).map(|_| u.sample(rng) as f32).collect();
        Self {
            w: Param::from_data(TensorData::new(w, [d_in, d_out]), device),
            b: Param::from_data(TensorData::new(vec![0f32; d_out], [d_out]), device),
        }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.w.val()) + self.b.val().unsqueeze::<2>()
    }

    pub fn d_in(&self) -> usize {
        self.w.val().dims()[0]
    }
}

/// Dense → ReLU → … → Dense (linear last layer).
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Dense>,
}

impl Mlp {
    fn init(sizes: &[usize], rng: &mut StdRng, device: &Device) -> Self {
        Self { layers: sizes.windows(2).map(|w| Dense::init(w[0], w[1], rng, device)).collect() }
    }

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
pub struct PaNet {
    pub encoder: Mlp,
    pub decoder: Mlp,
    /// s: φ = s·atan2(b, a).
    pub encoder_scale: Param<Tensor<1>>,
    /// s′: decoder features cos(s′φ), sin(s′φ).
    pub decoder_scale: Param<Tensor<1>>,
}

impl PaNet {
    pub fn init(spec: &NetSpec, seed: u64, device: &Device) -> Self {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x5eed_0f_1500c4);
        let mut enc = vec![spec.n_obs];
        enc.extend(&spec.hidden);
        enc.push(spec.encoder_out());
        let mut dec = vec![spec.decoder_in()];
        dec.extend(&spec.hidden);
        dec.push(spec.n_obs);
        let one = || Param::from_data(TensorData::new(vec![1f32], [1]), device);
        Self {
            encoder: Mlp::init(&enc, &mut rng, device),
            decoder: Mlp::init(&dec, &mut rng, device),
            encoder_scale: one(),
            decoder_scale: one(),
        }
    }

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
            let w = to_vec(layer.w.val());
            let b = to_vec(layer.b.val());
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
        let device = Device::flex();
        let spec = NetSpec { n_obs: 3, phases: 2, latent_dim: 5, hidden: vec![7, 5] };
        let mut net = PaNet::init(&spec, 3, &device);
        let (s, s2) = (1.3f32, 0.8f32);
        net.encoder_scale = Param::from_data(TensorData::new(vec![s], [1]), &device);
        net.decoder_scale = Param::from_data(TensorData::new(vec![s2], [1]), &device);
        // Biases start at zero; give them values so that their path is checked too.
        for layer in net.encoder.layers.iter_mut().chain(net.decoder.layers.iter_mut()) {
            let n = layer.b.val().dims()[0];
            let b: Vec<f32> = (0..n).map(|i| 0.1 * ((i % 3) as f32 - 1.0)).collect();
            layer.b = Param::from_data(TensorData::new(b, [n]), &device);
        }
        let xs = [[0.3, -1.2, 0.5], [-2.0, 0.1, 1.7], [0.0, 0.0, 0.0], [1.5, 2.5, -0.7]];
        let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
        let z = to_vec(net.encode(Tensor::from_data(TensorData::new(flat, [4, 3]), &device), spec.phases));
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
        let x = to_vec(net.decode(Tensor::from_data(TensorData::new(flat, [2, 5]), &device), spec.phases));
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
