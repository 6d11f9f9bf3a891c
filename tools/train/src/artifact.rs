//! The exported model directory: `encoder.onnx`, `decoder.onnx`, `model.toml`, plus the loss
//! curves (`losses.csv`, `losses.png`). After writing, the graphs are reloaded with tract and
//! compared to the trained network; export fails if they disagree.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use isochron_model::card::{CARD_FORMAT, Estimation, ModelCard, Network, Normalisation, Training};
use isochron_model::{PhaseAmplitudeModel, latent::phase};

use crate::export;
use crate::loss::Terms;
use crate::problem::Problem;
use crate::train::Trained;

/// Largest tolerated difference between tract and the trained network: amplitude units for z,
/// normalised units (physical / std) for x, and for a phase the arc between the two angles of
/// its head's output pair (before the phase scale s) on the pair's circle.
pub const PARITY_TOLERANCE: f64 = 1e-4;

/// The card for a trained model.
pub fn card(pb: &Problem, tr: &Trained, heldout_rmse: f64) -> ModelCard {
    let (s_enc, s_dec) = tr.net.scales();
    let tail = tr.history.len().min(50).max(1);
    let mut final_losses = BTreeMap::new();
    for (i, name) in Terms::NAMES.iter().enumerate() {
        let v = tr.history.iter().rev().take(tail).map(|r| r.terms.values()[i]).sum::<f64>() / tail as f64;
        final_losses.insert(name.to_string(), v);
    }
    final_losses.insert("total".into(), tr.history.iter().rev().take(tail).map(|r| r.total).sum::<f64>() / tail as f64);
    ModelCard {
        format: CARD_FORMAT,
        name: pb.cfg.name.clone(),
        observables: pb.train.observables.clone(),
        dt: pb.dt,
        phases: pb.spec.phases,
        latent_dim: pb.spec.latent_dim,
        omega: pb.omega.clone(),
        lambda: pb.lambda.clone(),
        encoder: "encoder.onnx".into(),
        decoder: "decoder.onnx".into(),
        rod_length_m: pb.rod_length_m,
        normalisation: Normalisation { mean: pb.mean.clone(), std: pb.std.clone() },
        network: Network {
            hidden: pb.spec.hidden.clone(),
            encoder_phase_scale: s_enc,
            decoder_phase_scale: s_dec,
            opset: export::OPSET,
        },
        estimation: Estimation {
            autocorr_hz: pb.estimate.autocorr_hz.clone(),
            refined_hz: pb.estimate.hz.clone(),
            fft_hz: pb.estimate.fft_hz.clone(),
            fft_lambda_range: pb.estimate.lambda_range.to_vec(),
            omega_source: pb.omega_source.into(),
            lambda_source: pb.lambda_source.into(),
        },
        training: Training {
            config: pb.config_text.clone(),
            seed: tr.seed,
            iterations: tr.iterations,
            gamma: pb.cfg.train.gamma,
            horizon: pb.cfg.train.horizon,
            data_hash: pb.data_hash.clone(),
            train_trajectories: pb.train.trajectories.len(),
            test_trajectories: pb.test.trajectories.len(),
            final_losses,
            heldout_rmse,
            wall_seconds: tr.wall_seconds,
        },
    }
}

/// Writes the model directory and checks tract parity. Returns the loaded model.
pub fn write(dir: &Path, pb: &Problem, tr: &Trained, heldout_rmse: f64) -> Result<PhaseAmplitudeModel> {
    export::write(dir, &tr.net, &pb.spec, &pb.mean, &pb.std)?;
    let card = card(pb, tr, heldout_rmse);
    std::fs::write(dir.join("model.toml"), card.to_toml()).context("cannot write model.toml")?;
    write_history(dir, tr)?;
    crate::plot::loss_curves(&dir.join("losses.png"), tr).context("cannot plot the loss curves")?;
    let model = PhaseAmplitudeModel::load(dir).context("the exported model does not load")?;
    check_parity(&model, pb, tr)?;
    Ok(model)
}

fn write_history(dir: &Path, tr: &Trained) -> Result<()> {
    let mut w = csv::Writer::from_path(dir.join("losses.csv"))?;
    let mut header = vec!["iteration", "lr", "total"];
    header.extend(Terms::NAMES);
    header.push("anchor");
    w.write_record(&header)?;
    for r in &tr.history {
        let mut row = vec![r.iteration.to_string(), format!("{:e}", r.lr), r.total.to_string()];
        row.extend(r.terms.values().iter().map(|v| v.to_string()));
        row.push(r.anchor.to_string());
        w.write_record(&row)?;
    }
    w.flush()?;
    let mut w = csv::Writer::from_path(dir.join("heldout.csv"))?;
    w.write_record(["iteration", "heldout_rmse", "train_seconds"])?;
    for e in &tr.evals {
        w.write_record([e.iteration.to_string(), e.rmse.to_string(), format!("{:.3}", e.train_seconds)])?;
    }
    w.flush()?;
    Ok(())
}

/// Compares tract's encoder and decoder with the trained network on every held-out sample.
pub fn check_parity(model: &PhaseAmplitudeModel, pb: &Problem, tr: &Trained) -> Result<f64> {
    let (n, m, p) = (pb.spec.n_obs, pb.spec.latent_dim, pb.spec.phases);
    let xs: Vec<f64> = pb.test.trajectories.iter().flat_map(|t| t.data.iter().copied()).take(20_000 * n).collect();
    let xn: Vec<f32> = xs.iter().enumerate().map(|(j, v)| ((v - pb.mean[j % n]) / pb.std[j % n]) as f32).collect();
    let head = tr.net.encoder.forward(&xn);
    let z_net = tr.net.latent_of_head(&head, p);
    let xs32: Vec<f32> = xs.iter().map(|&v| v as f32).collect();
    let z_tract = model.encode_batch(&xs32)?;
    // A phase is s·atan2(b, a) of a pair (a, b), and what must agree is the pair: so compare
    // the angle before the scale s, as an arc on the pair. A pair on the branch cut (b = 0)
    // reads +sπ in the network and −sπ through the graph's composed atan2, 2π(1 − s) apart after
    // the scale: 0.033 rad in a 20-step baton training with s = 0.995. And where a pair is short,
    // rounding turns its angle far without meaning anything.
    let (width, s) = (pb.spec.encoder_out(), tr.net.encoder_scale as f64);
    let mut worst: f64 = 0.0;
    for (j, (a, b)) in z_net.iter().zip(&z_tract).enumerate() {
        let d = if j % m < p {
            let pair = &head[(j / m) * width + 2 * (j % m)..][..2];
            let length = (pair[0] as f64).hypot(pair[1] as f64);
            phase::shortest(*a as f64 / s, *b as f64 / s).abs() * length
        } else {
            (a - b).abs() as f64
        };
        worst = worst.max(d);
    }
    let x_net = tr.net.decode(&z_net, p);
    let x_tract = model.decode_batch(&z_net)?;
    for (j, (a, b)) in x_net.iter().zip(&x_tract).enumerate() {
        let physical = *a as f64 * pb.std[j % n] + pb.mean[j % n];
        worst = worst.max((physical - *b as f64).abs() / pb.std[j % n]);
    }
    if !(worst <= PARITY_TOLERANCE) {
        bail!("tract and the trained network differ by {worst:.3e} (> {PARITY_TOLERANCE:e}) on held-out inputs");
    }
    Ok(worst)
}
