//! A short fixed-seed limit-cycle training reaches a held-out RMSE measured from real runs
//! (see docs/RESULTS.md for the measurement and the command).

use crate::common;

/// Measured: seed 1, config/train/limit_cycle_ci.toml gives 0.1259 here (an untrained
/// network gives about 0.35); the bound
/// leaves headroom for floating-point differences between machines.
const THRESHOLD: f64 = 0.15;

#[test]
fn short_training_reaches_the_measured_rmse() {
    let pb = common::problem("config/train/limit_cycle_ci.toml", None, None);
    let dir = tempfile::tempdir().unwrap();
    let (_, rmse) = common::train_and_export(&pb, dir.path());
    println!("held-out RMSE {rmse:.5}");
    assert!(rmse <= THRESHOLD, "held-out RMSE {rmse} above {THRESHOLD}");
}

/// Two trainings of the same config and seed write bit-identical ONNX graphs (measured: also
/// for the full 1000 iterations of this config, and the shipped lemniscate model retrained on
/// another day reproduced every closed-loop figure; docs/RESULTS.md).
#[test]
fn the_same_seed_gives_bit_identical_graphs() {
    let pb = common::problem("config/train/limit_cycle_ci.toml", Some(60), None);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    common::train_and_export(&pb, a.path());
    common::train_and_export(&pb, b.path());
    for graph in ["encoder.onnx", "decoder.onnx"] {
        let read = |d: &tempfile::TempDir| std::fs::read(d.path().join(graph)).unwrap();
        assert!(read(&a) == read(&b), "{graph} differs between two runs of one seed");
    }
}

/// The shipped lemniscate recipe (its phase anchor included) trains the same bits from the
/// same seed: every step's losses and both exported graphs, at a short length (10 steps after
/// 50 of the anchor).
#[test]
fn the_lemniscate_recipe_gives_the_same_bits_for_the_same_seed() {
    let mut pb = common::problem("config/train/lemniscate_transients.toml", Some(10), None);
    assert!(pb.anchor.is_some(), "the shipped recipe anchors the phase");
    // 50 anchor steps of the recipe's 500: the same code, a lighter load beside the real-time
    // tests that share the two cores.
    if let Some(a) = pb.cfg.train.anchor.as_mut() {
        a.pretrain = 50;
    }
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (ta, _) = common::train_and_export(&pb, a.path());
    let (tb, _) = common::train_and_export(&pb, b.path());
    let losses = |t: &isochron_train::train::Trained| {
        t.history.iter().map(|r| (r.total.to_bits(), r.anchor.to_bits())).collect::<Vec<_>>()
    };
    assert_eq!(losses(&ta), losses(&tb), "the losses of two runs of one seed");
    for graph in ["encoder.onnx", "decoder.onnx"] {
        let read = |d: &tempfile::TempDir| std::fs::read(d.path().join(graph)).unwrap();
        assert!(read(&a) == read(&b), "{graph} differs between two runs of one seed");
    }
}
