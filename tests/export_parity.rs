//! Exported ONNX graphs, reloaded with tract, agree with the trained network; a model card
//! that disagrees with its graphs is refused.

use crate::common;

use isochron_model::eval::trajectory_rmse;
use isochron_model::{ModelCard, PhaseAmplitudeModel};
use isochron_train::artifact;

#[test]
fn exported_model_matches_the_trained_network() {
    let pb = common::problem("config/train/limit_cycle_ci.toml", Some(30), Some(vec![32, 32]));
    let dir = tempfile::tempdir().unwrap();
    let (trained, net_rmse) = common::train_and_export(&pb, dir.path());

    let model = PhaseAmplitudeModel::load(dir.path()).unwrap();
    let worst = artifact::check_parity(&model, &pb, &trained).unwrap();
    assert!(worst <= artifact::PARITY_TOLERANCE, "parity {worst}");

    // The tract rollout reproduces the trained network's held-out RMSE.
    let n = pb.spec.n_obs;
    let steps = pb.cfg.train.horizon;
    let mut sum = 0.0;
    for t in &pb.test.trajectories {
        let pred = model.rollout(&t.data[..n], steps).unwrap();
        sum += trajectory_rmse(&t.data[..steps * n], &pred, n);
    }
    let tract_rmse = sum / pb.test.trajectories.len() as f64;
    assert!((tract_rmse - net_rmse).abs() < 1e-4, "tract {tract_rmse} vs the network {net_rmse}");

    // The card records what a standalone runtime needs.
    let card = model.card();
    assert_eq!(card.observables, vec!["x1", "x2"]);
    assert_eq!((card.phases, card.latent_dim), (1, 2));
    assert_eq!(card.omega, vec![2.0]);
    assert_eq!(card.lambda, vec![2.0]);
    assert!(card.training.data_hash.len() == 64);
    for f in ["losses.csv", "losses.png", "heldout.csv"] {
        assert!(dir.path().join(f).exists(), "{f}");
    }
}

#[test]
fn card_that_disagrees_with_its_graphs_is_refused() {
    let pb = common::problem("config/train/limit_cycle_ci.toml", Some(2), Some(vec![8, 8]));
    let dir = tempfile::tempdir().unwrap();
    common::train_and_export(&pb, dir.path());
    let card_path = dir.path().join("model.toml");
    let good = ModelCard::load(&card_path).unwrap();
    let refused = |card: &ModelCard| {
        std::fs::write(&card_path, card.to_toml()).unwrap();
        PhaseAmplitudeModel::load(dir.path()).unwrap_err().to_string()
    };

    // One more latent dimension (and λ, so the card itself is consistent): the graphs say M = 2.
    let mut card = good.clone();
    card.latent_dim = 3;
    card.lambda.push(3.0);
    let err = refused(&card);
    assert!(err.contains("encoder.onnx disagrees with its model card") && err.contains("[N, 3]"), "{err}");

    // A third observable: the encoder takes two columns.
    let mut card = good.clone();
    card.observables.push("x3".into());
    card.normalisation.mean.push(0.0);
    card.normalisation.std.push(1.0);
    let err = refused(&card);
    assert!(err.contains("encoder.onnx disagrees") && err.contains("input has shape [N, 2]"), "{err}");

    // Two phases and one amplitude: counts add up to M = 2, but the decoder's features would
    // not; the graphs still agree on shapes, so the card is refused by its own λ count.
    let mut card = good.clone();
    card.phases = 2;
    let err = refused(&card);
    assert!(err.contains("model.toml") && err.contains("omega has 1 values, phases = 2"), "{err}");

    // A corrupt graph.
    std::fs::write(&card_path, good.to_toml()).unwrap();
    std::fs::write(dir.path().join("decoder.onnx"), b"not a protobuf").unwrap();
    let err = PhaseAmplitudeModel::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("cannot load") && err.contains("decoder.onnx"), "{err}");
}

/// `isochron-train` reports the time to accuracy: every evaluation with the training time so
/// far (evaluations not counted), in the log and in `heldout.csv`, and the first evaluation at
/// or below `--target-rmse`.
#[test]
fn the_trainer_reports_the_time_to_each_evaluations_rmse() {
    let dir = tempfile::tempdir().unwrap();
    let run = |target: &str| {
        let out = std::process::Command::new(common::bin("isochron-train"))
            .current_dir(common::repo())
            .args(["--config", "config/train/limit_cycle_ci.toml", "--iters", "30", "--eval-every", "10", "--quiet"])
            .args(["--target-rmse", target, "--out"])
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        (String::from_utf8_lossy(&out.stdout).to_string(), String::from_utf8_lossy(&out.stderr).to_string())
    };
    let (stdout, log) = run("100");
    for it in [10, 20, 30] {
        assert!(log.contains(&format!("iteration {it}: held-out RMSE ")), "{log}");
    }
    assert!(log.contains("s of training"), "{log}");
    assert!(stdout.contains("time to accuracy: held-out RMSE ≤ 100 first at iteration 10 "), "{stdout}");
    let csv = std::fs::read_to_string(dir.path().join("heldout.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.iter().map(|r| r[0]).collect::<Vec<_>>(), vec![10.0, 20.0, 30.0], "{csv}");
    assert!(rows.windows(2).all(|w| w[1][2] > w[0][2]) && rows[0][2] > 0.0, "training time grows: {csv}");
    let (stdout, _) = run("1e-9");
    assert!(stdout.contains("time to accuracy: held-out RMSE never ≤ 0.000000001 in 30 iterations"), "{stdout}");
}

/// `eval --fresh N` scores a built-in system's model on N freshly generated trajectories, and
/// refuses a config that reads CSV.
#[test]
fn eval_scores_a_fresh_held_out_set_of_a_built_in_system() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        std::process::Command::new(common::bin("isochron-train"))
            .current_dir(common::repo())
            .args(args)
            .output()
            .unwrap()
    };
    let model = dir.path().to_str().unwrap();
    let out = run(&["--config", "config/train/limit_cycle_ci.toml", "--iters", "20", "--quiet", "--out", model]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(stdout.lines().any(|l| l.starts_with("verdict: ")), "training ends with a verdict: {stdout}");
    let out = run(&["eval", "--model", model, "--config", "config/train/limit_cycle_ci.toml", "--fresh", "40"]);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        stdout.contains("fresh held-out set: 40 trajectories") && stdout.contains("over 40 trajectories"),
        "{stdout}"
    );
    let out = run(&["eval", "--model", model, "--config", "config/train/lemniscate.toml", "--fresh", "40"]);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success() && err.contains("reads CSV files"), "{err}");
}
