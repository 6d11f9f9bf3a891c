//! Loading and evaluating an exported model with tract.
//!
//! A model directory holds `model.toml` (the [`ModelCard`]), `encoder.onnx` (x [N, n_obs] in
//! physical units → z [N, M], phases first, radians) and `decoder.onnx` (z [N, M] → x
//! [N, n_obs]). Loading checks the graphs against the card, so a card that disagrees with its
//! files is refused before anything runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;
use tract_onnx::prelude::*;

use crate::card::{CardError, ModelCard};
use crate::latent::Flow;
use crate::latent::phase::Cycle;

/// Why a model directory could not be loaded.
#[derive(Debug, Error)]
pub enum LoadError {
    /// The model card was refused.
    #[error(transparent)]
    Card(#[from] CardError),
    /// tract could not load or plan a graph.
    #[error("cannot load {path}: {reason}")]
    Onnx {
        /// The ONNX file.
        path: PathBuf,
        /// tract's error.
        reason: String,
    },
    /// A graph's inputs or outputs disagree with the card.
    #[error("{path} disagrees with its model card: {reason}")]
    Mismatch {
        /// The ONNX file.
        path: PathBuf,
        /// What disagrees.
        reason: String,
    },
}

/// Why an evaluation failed (wrong input length, or a runtime error inside tract).
#[derive(Debug, Error)]
pub enum EvalError {
    /// A buffer of the wrong length.
    #[error("{what} expects {expected} values per row, got a buffer of {got}")]
    Shape {
        /// "encoder" or "decoder".
        what: &'static str,
        /// The length the graph needs.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// tract failed while running the graph.
    #[error("{what} failed: {reason}")]
    Runtime {
        /// "encoder" or "decoder".
        what: &'static str,
        /// tract's error.
        reason: String,
    },
}

type Plan = Arc<TypedRunnableModel>;

/// One exported graph, planned twice: for a single row (the controller's hot path) and for a
/// symbolic batch (rollouts, evaluation).
struct Graph {
    single: Plan,
    batch: Plan,
    cols_in: usize,
    cols_out: usize,
    what: &'static str,
}

impl Graph {
    fn load(path: &Path, what: &'static str, cols_in: usize, cols_out: usize) -> Result<Self, LoadError> {
        let onnx_err = |e: TractError| LoadError::Onnx { path: path.to_path_buf(), reason: format!("{e:#}") };
        let mismatch = |reason: String| LoadError::Mismatch { path: path.to_path_buf(), reason };
        let model = tract_onnx::onnx().model_for_path(path).map_err(onnx_err)?;
        if model.inputs.len() != 1 || model.outputs.len() != 1 {
            return Err(mismatch(format!(
                "expected one input and one output, found {} and {}",
                model.inputs.len(),
                model.outputs.len()
            )));
        }
        let typed = model.clone().into_typed().map_err(onnx_err)?;
        let in_fact = typed.input_fact(0).map_err(onnx_err)?.clone();
        let out_fact = typed.output_fact(0).map_err(onnx_err)?.clone();
        check_shape(&in_fact, cols_in, "input").map_err(mismatch)?;
        check_shape(&out_fact, cols_out, "output").map_err(mismatch)?;
        if in_fact.datum_type != f32::datum_type() {
            return Err(mismatch(format!("input type is {:?}, expected f32", in_fact.datum_type)));
        }
        let batch = typed.into_optimized().map_err(onnx_err)?.into_runnable().map_err(onnx_err)?;
        let single = model
            .with_input_fact(0, f32::fact([1, cols_in]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(onnx_err)?;
        Ok(Self { single, batch, cols_in, cols_out, what })
    }

    fn run(&self, plan: &Plan, rows: usize, input: Vec<f32>) -> Result<Vec<f32>, EvalError> {
        let runtime = |e: TractError| EvalError::Runtime { what: self.what, reason: format!("{e:#}") };
        let t = Tensor::from_shape(&[rows, self.cols_in], &input).map_err(runtime)?;
        let out = plan.run(tvec!(t.into_tvalue())).map_err(runtime);
        clear_upper_vector_state();
        let out = out?;
        let view = out[0].to_plain_array_view::<f32>().map_err(runtime)?;
        if view.len() != rows * self.cols_out {
            return Err(EvalError::Shape { what: self.what, expected: rows * self.cols_out, got: view.len() });
        }
        Ok(view.iter().copied().collect())
    }

    fn eval_one(&self, input: &[f64]) -> Result<Vec<f64>, EvalError> {
        if input.len() != self.cols_in {
            return Err(EvalError::Shape { what: self.what, expected: self.cols_in, got: input.len() });
        }
        let out = self.run(&self.single, 1, input.iter().map(|&v| v as f32).collect())?;
        Ok(out.into_iter().map(f64::from).collect())
    }

    fn eval_batch(&self, input: &[f32]) -> Result<Vec<f32>, EvalError> {
        if input.len() % self.cols_in != 0 {
            return Err(EvalError::Shape { what: self.what, expected: self.cols_in, got: input.len() });
        }
        self.run(&self.batch, input.len() / self.cols_in, input.to_vec())
    }
}

/// A graph's single-row evaluation kept between calls: tract's run state (built once, not per
/// call) and the input tensor. What tract still allocates per call is the output tensor of each
/// op; everything around it writes into the caller's buffers.
struct Session {
    state: TypedSimpleState,
    input: Tensor,
    cols_in: usize,
    cols_out: usize,
    what: &'static str,
}

impl Session {
    fn new(g: &Graph) -> TractResult<Self> {
        Ok(Self {
            state: g.single.spawn()?,
            input: Tensor::zero::<f32>(&[1, g.cols_in])?,
            cols_in: g.cols_in,
            cols_out: g.cols_out,
            what: g.what,
        })
    }

    fn run(&mut self, input: &[f64], out: &mut [f64]) -> Result<(), EvalError> {
        if input.len() != self.cols_in || out.len() != self.cols_out {
            let (expected, got) =
                if input.len() != self.cols_in { (self.cols_in, input.len()) } else { (self.cols_out, out.len()) };
            return Err(EvalError::Shape { what: self.what, expected, got });
        }
        let what = self.what;
        let runtime = |e: TractError| EvalError::Runtime { what, reason: format!("{e:#}") };
        let mut view = self.input.to_plain_array_view_mut::<f32>().map_err(runtime)?;
        for (dst, src) in view.iter_mut().zip(input) {
            *dst = *src as f32;
        }
        // Per op, not only per graph: tract's own scalar code between its kernels pays too.
        let outputs = self
            .state
            .run_plan_with_eval(tvec!(self.input.clone().into_tvalue()), |ctx, op_state, node, inputs| {
                let out = tract_onnx::tract_core::plan::eval(ctx, op_state, node, inputs);
                clear_upper_vector_state();
                out
            })
            .map_err(runtime)?;
        let view = outputs[0].to_plain_array_view::<f32>().map_err(runtime)?;
        if view.len() != self.cols_out {
            return Err(EvalError::Shape { what: self.what, expected: self.cols_out, got: view.len() });
        }
        for (dst, src) in out.iter_mut().zip(view.iter()) {
            *dst = f64::from(*src);
        }
        Ok(())
    }
}

/// Ends the dirty upper state of the vector registers that tract's hand-written AVX-512
/// kernels return with (they issue no `vzeroupper`). Until it ends, every SSE-encoded
/// instruction after them pays a state-transition penalty: glibc's `exp`, `atan2` and `sincos`,
/// which the flow, the feedback and the IK call a few hundred times a tick, ran 25× slower
/// (measured: 180–200 ns per `exp` against 4–8 ns; docs/RESULTS.md, "The tick").
#[inline]
pub fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: `zero_upper` needs AVX, which the CPU was just checked to have.
        unsafe { zero_upper() }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn zero_upper() {
    std::arch::x86_64::_mm256_zeroupper();
}

/// Checks a rank-2 fact whose second dimension must be `cols` (the first may be symbolic).
fn check_shape(fact: &TypedFact, cols: usize, which: &str) -> Result<(), String> {
    let dims: Vec<String> = fact.shape.iter().map(|d| d.to_string()).collect();
    if fact.rank() != 2 {
        return Err(format!("{which} has shape [{}], expected rank 2", dims.join(", ")));
    }
    match fact.shape[1].to_i64() {
        Ok(c) if c as usize == cols => Ok(()),
        _ => Err(format!("{which} has shape [{}], the card implies [N, {cols}]", dims.join(", "))),
    }
}

/// An exported phase-amplitude model: encoder h, decoder ζ and the latent flow of its card.
pub struct PhaseAmplitudeModel {
    card: ModelCard,
    flow: Flow,
    encoder: Graph,
    decoder: Graph,
    /// The controller's per-tick evaluations ([`Self::encode_into`], [`Self::decode_into`]).
    encoder_session: Session,
    decoder_session: Session,
    dir: PathBuf,
}

impl std::fmt::Debug for PhaseAmplitudeModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PhaseAmplitudeModel").field("dir", &self.dir).field("card", &self.card.name).finish()
    }
}

impl PhaseAmplitudeModel {
    /// Loads `dir/model.toml` and the two graphs it names, checking each against the card.
    pub fn load(dir: &Path) -> Result<Self, LoadError> {
        let card = ModelCard::load(&dir.join("model.toml"))?;
        Self::from_card(card, dir)
    }

    /// Loads the graphs named by an already-parsed card, relative to `dir`.
    pub fn from_card(card: ModelCard, dir: &Path) -> Result<Self, LoadError> {
        card.validate().map_err(|reason| {
            LoadError::Card(CardError::Invalid { path: dir.join("model.toml").display().to_string(), reason })
        })?;
        let (n, m) = (card.n_obs(), card.latent_dim);
        let encoder = Graph::load(&dir.join(&card.encoder), "encoder", n, m)?;
        let decoder = Graph::load(&dir.join(&card.decoder), "decoder", m, n)?;
        let flow = card.flow().expect("validated card has a valid flow");
        let session = |g: &Graph, file: &str| {
            Session::new(g).map_err(|e| LoadError::Onnx { path: dir.join(file), reason: format!("{e:#}") })
        };
        let encoder_session = session(&encoder, &card.encoder)?;
        let decoder_session = session(&decoder, &card.decoder)?;
        Ok(Self { card, flow, encoder, decoder, encoder_session, decoder_session, dir: dir.to_path_buf() })
    }

    /// The model's card.
    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// The analytic latent flow the model runs: the card's, unless
    /// [`Self::with_min_decay`] raised its slowest amplitudes.
    pub fn flow(&self) -> &Flow {
        &self.flow
    }

    /// This model running its amplitudes at least at `rate` (1/s) ([`Flow::with_min_decay`]).
    /// The card keeps the trained λ; everything that flows the latent (the policy, its lag
    /// compensation and calibration) reads [`Self::flow`].
    pub fn with_min_decay(mut self, rate: f64) -> Self {
        self.flow = self.flow.with_min_decay(rate);
        self
    }

    /// The phase cycle of the card's learned phase scales ([`ModelCard::cycle`]).
    pub fn cycle(&self) -> Cycle {
        self.card.cycle()
    }

    /// The directory it was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// z = h(x) for one observation in physical units.
    pub fn encode(&self, x: &[f64]) -> Result<Vec<f64>, EvalError> {
        self.encoder.eval_one(x)
    }

    /// x = ζ(z) for one latent vector.
    pub fn decode(&self, z: &[f64]) -> Result<Vec<f64>, EvalError> {
        self.decoder.eval_one(z)
    }

    /// z = h(x) into `z` (length M): the controller's per-tick form, on a kept tract state.
    pub fn encode_into(&mut self, x: &[f64], z: &mut [f64]) -> Result<(), EvalError> {
        self.encoder_session.run(x, z)
    }

    /// x = ζ(z) into `x` (length n_obs): the controller's per-tick form, on a kept tract state.
    pub fn decode_into(&mut self, z: &[f64], x: &mut [f64]) -> Result<(), EvalError> {
        self.decoder_session.run(z, x)
    }

    /// h over a row-major batch [N, n_obs].
    pub fn encode_batch(&self, x: &[f32]) -> Result<Vec<f32>, EvalError> {
        self.encoder.eval_batch(x)
    }

    /// ζ over a row-major batch [N, M].
    pub fn decode_batch(&self, z: &[f32]) -> Result<Vec<f32>, EvalError> {
        self.decoder.eval_batch(z)
    }

    /// How far the encoder's phase strays from the latent's along the model's own cycle
    /// (rad RMS): the cycle decoded at [`ROUND_TRIP_PHASES`] evenly spaced phases with the
    /// amplitudes at zero and encoded back, h(ζ(φ, 0)) against φ on the cycle's angle, about
    /// its circular mean. A well-trained model gives about 0.001 rad; a training whose encoder
    /// skips part of the circle (it runs open loop well but its feedback costs the tempo) more
    /// than 1. None for a torus (two or more phases): most of its grid lies off the motion,
    /// where the encoder was never trained.
    pub fn cycle_round_trip_rad(&self) -> Result<Option<f64>, EvalError> {
        if self.card.phases != 1 {
            return Ok(None);
        }
        let (m, cycle) = (self.card.latent_dim, self.cycle());
        let z = round_trip_latents(&cycle, m);
        let h = self.encode_batch(&self.decode_batch(&z)?)?;
        let residuals: Vec<f64> =
            (0..ROUND_TRIP_PHASES).map(|k| cycle.residual(f64::from(z[k * m]), f64::from(h[k * m]))).collect();
        Ok(Some(crate::latent::phase::swing_about_circular_mean(&residuals)))
    }

    /// The open-loop prediction from x₀: x̂_k = ζ(flow(h(x₀), k·dt)) for k = 0..steps, decoded
    /// in one batched pass. Row-major [steps, n_obs].
    pub fn rollout(&self, x0: &[f64], steps: usize) -> Result<Vec<f64>, EvalError> {
        let z0 = self.encode(x0)?;
        let z: Vec<f32> = self.flow.rollout(&z0, self.card.dt, steps).into_iter().map(|v| v as f32).collect();
        Ok(self.decode_batch(&z)?.into_iter().map(f64::from).collect())
    }
}

/// Phases at which [`PhaseAmplitudeModel::cycle_round_trip_rad`] samples the cycle.
pub const ROUND_TRIP_PHASES: usize = 256;

/// The latents the round trip decodes: [`ROUND_TRIP_PHASES`] evenly spaced phases over one
/// period of `cycle`, amplitudes at zero, row-major [K, M] (one-phase models). The trainer's
/// restart check reads the same points back on its own network.
pub fn round_trip_latents(cycle: &Cycle, latent_dim: usize) -> Vec<f32> {
    let mut z = vec![0f32; ROUND_TRIP_PHASES * latent_dim];
    for (k, row) in z.chunks_exact_mut(latent_dim).enumerate() {
        row[0] = (cycle.period() * k as f64 / ROUND_TRIP_PHASES as f64) as f32;
    }
    z
}

/// The phase error (rad) of an open-loop prediction once past the transient: the time shift
/// that best aligns `pred` with `truth` (row-major [T, n], sampled every `dt`) over the second
/// half of the rollout, searched within half a period 2π/`omega` either way and refined by a
/// parabola, times ω. Positive: the prediction runs behind the truth. None when the rollout is
/// shorter than two periods. An RMSE averaged over trajectories hides a few half-turn misses
/// among many good starts; this reads each start on its own.
pub fn rollout_phase_error(truth: &[f64], pred: &[f64], n: usize, dt: f64, omega: f64) -> Option<f64> {
    let steps = truth.len().min(pred.len()) / n;
    let half = (std::f64::consts::PI / omega / dt).round() as usize;
    if half == 0 || steps < 4 * half {
        return None;
    }
    // pred(k) against truth(k − lag), k over [steps/2, steps − half): every lag stays in range.
    let window = steps / 2..steps - half;
    let cost = |lag: isize| -> f64 {
        window
            .clone()
            .map(|k| {
                let j = (k as isize - lag) as usize;
                (0..n).map(|i| (pred[k * n + i] - truth[j * n + i]).powi(2)).sum::<f64>()
            })
            .sum()
    };
    let h = half as isize;
    let costs: Vec<f64> = (-h..=h).map(cost).collect();
    let best = (0..costs.len()).min_by(|&a, &b| costs[a].total_cmp(&costs[b]))?;
    let frac = if best > 0 && best + 1 < costs.len() {
        crate::run_metrics::parabola_min_offset(costs[best - 1], costs[best], costs[best + 1])
    } else {
        0.0
    };
    Some(omega * dt * (best as f64 - h as f64 + frac))
}

/// RMSE of one trajectory as the reference defines it: sqrt(mean over time of ‖x_k − x̂_k‖²).
/// Both buffers are row-major [T, n].
pub fn trajectory_rmse(truth: &[f64], pred: &[f64], n: usize) -> f64 {
    assert_eq!(truth.len(), pred.len());
    let steps = truth.len() / n;
    let sq: f64 = truth.iter().zip(pred).map(|(a, b)| (a - b) * (a - b)).sum();
    (sq / steps as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rollout_that_runs_behind_its_truth_reads_as_a_positive_phase_error() {
        let (dt, omega) = (0.05, 1.25);
        let signal = |t: f64| [(omega * t).sin(), (2.0 * omega * t).cos()];
        let truth: Vec<f64> = (0..300).flat_map(|k| signal(k as f64 * dt)).collect();
        for lag in [0.0, 0.7, -2.3] {
            // pred(t) = truth(t − lag/ω): behind by `lag` rad.
            let pred: Vec<f64> = (0..300).flat_map(|k| signal(k as f64 * dt - lag / omega)).collect();
            let e = rollout_phase_error(&truth, &pred, 2, dt, omega).unwrap();
            assert!((e - lag).abs() < 0.01, "{lag} rad read as {e}");
        }
        assert_eq!(rollout_phase_error(&truth[..200], &truth[..200], 2, dt, omega), None, "under two periods");
    }

    #[test]
    fn rmse_definition() {
        // Two steps, 2-D: errors (3,4) and (0,0): sqrt((25 + 0)/2).
        let r = trajectory_rmse(&[0.0, 0.0, 1.0, 1.0], &[3.0, 4.0, 1.0, 1.0], 2);
        assert!((r - (12.5f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn kept_sessions_agree_with_the_one_off_evaluation_and_check_lengths() {
        let mut model =
            PhaseAmplitudeModel::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/lemniscate")).unwrap();
        let (n, m) = (model.card().n_obs(), model.card().latent_dim);
        let x: Vec<f64> = (0..n).map(|i| 0.01 * i as f64 + model.card().normalisation.mean[i]).collect();
        let (mut z, mut back) = (vec![0.0; m], vec![0.0; n]);
        for _ in 0..3 {
            model.encode_into(&x, &mut z).unwrap();
            model.decode_into(&z, &mut back).unwrap();
        }
        assert_eq!(z, model.encode(&x).unwrap());
        assert_eq!(back, model.decode(&z).unwrap());
        let err = model.encode_into(&x[1..], &mut z).unwrap_err();
        assert!(matches!(err, EvalError::Shape { what: "encoder", expected, got } if expected == n && got == n - 1));
        assert!(model.decode_into(&z, &mut back[1..]).is_err());
    }

    #[test]
    fn missing_dir_is_a_card_error() {
        let err = PhaseAmplitudeModel::load(Path::new("/nonexistent/model")).unwrap_err();
        assert!(err.to_string().contains("cannot read model card"), "{err}");
    }
}
