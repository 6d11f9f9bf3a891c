//! The verdict on real models, through the `isochron-train` binary: the shipped lemniscate and
//! baton models are usable, and each kind of broken model is not, for its own named reason (docs/RESULTS.md,
//! "The verdict"; the thresholds and what they were chosen from: `isochron_accept::acceptance`
//! and `isochron_train::verdict`).

use std::path::Path;
use std::process::{Command, Output};

use crate::common;

fn eval(model: &Path, extra: &[&str]) -> (Output, String) {
    let out = Command::new(common::bin("isochron-train"))
        .current_dir(common::repo())
        .args(["eval", "--model"])
        .arg(model)
        .args(["--data", "data/lemniscate_transients.csv"])
        .args(extra)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    (out, stdout)
}

/// The rows that failed, by name.
fn failed(stdout: &str) -> Vec<String> {
    stdout
        .lines()
        .filter_map(|l| l.strip_prefix("  FAIL  "))
        .map(|l| l.split("  ").next().unwrap_or("").to_string())
        .collect()
}

/// The shipped model with its card edited by `edit`, in a temporary directory.
fn shipped_with(edit: impl Fn(String) -> String) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for f in ["encoder.onnx", "decoder.onnx", "model.toml"] {
        std::fs::copy(common::repo().join("models/lemniscate").join(f), dir.path().join(f)).unwrap();
    }
    let card = dir.path().join("model.toml");
    std::fs::write(&card, edit(std::fs::read_to_string(&card).unwrap())).unwrap();
    dir
}

#[test]
fn the_shipped_model_is_usable_and_require_usable_exits_0() {
    let (out, stdout) = eval(&common::repo().join("models/lemniscate"), &["--require-usable"]);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(stdout.lines().last(), Some("verdict: usable (every judged check passed)"), "{stdout}");
    // The open loop against its floor, the closed loop beside the DMP.
    for row in ["pass  held-out RMSE", "the floor's", "pass  per-start phase", "pass  tempo  ", "pass  control cut 6 s"]
    {
        assert!(stdout.contains(row), "{row}: {stdout}");
    }
}

/// The baton's rod runs the closed loop as a tool's model does, in the daemon config its training
/// config names (`[verdict] daemon_config`: the rod's axis, the start pose holding it, the
/// workspace its tail needs), scored by its head at the takes' mean tempo.
#[test]
fn the_shipped_baton_is_usable_in_its_own_daemon_config() {
    let out = Command::new(common::bin("isochron-train"))
        .current_dir(common::repo())
        .args(["eval", "--model", "models/baton", "--config", "config/train/baton.toml", "--require-usable"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("lockstep runs on the simulated UR5e in config/train/../isochrond-baton.toml"), "{stdout}");
    for row in ["pass  tempo  ", "pass  limits  ", "pass  tempo under noise", "pass  control cut 6 s", "pass  push"] {
        assert!(stdout.contains(row), "{row}: {stdout}");
    }
}

/// A card whose ω is 20 % high runs the robot 17 % fast; a card with x and y swapped sends the
/// robot off the demonstrated path; the fixture whose encoder disagrees with its decoder runs
/// without feedback and lets the phase run on through a cut. Each fails for that reason, and
/// `--require-usable` exits 1.
#[test]
fn a_corrupted_card_and_a_disagreeing_encoder_are_not_usable_each_for_its_reason() {
    let fast = shipped_with(|card| {
        let line = card.lines().find(|l| l.starts_with("omega = [")).unwrap().to_string();
        let w: f64 = line.trim_start_matches("omega = [").trim_end_matches(']').parse().unwrap();
        card.replace(&line, &format!("omega = [{}]", 1.2 * w))
    });
    let swapped = shipped_with(|card| card.replacen("    \"x\",\n    \"y\",", "    \"y\",\n    \"x\",", 1));
    let fixture = common::repo().join("tests/fixtures/lemniscate-encoder-disagrees");
    for (model, reasons) in [
        (fast.path(), &["tempo", "time-aligned error"][..]),
        (swapped.path(), &["held-out RMSE", "desired path", "time-aligned error"][..]),
        (fixture.as_path(), &["cycle round trip", "control cut 6 s"][..]),
    ] {
        let (out, stdout) = eval(model, &["--require-usable"]);
        assert_eq!(out.status.code(), Some(1), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
        let failed = failed(&stdout);
        for reason in reasons {
            assert!(failed.iter().any(|f| f == reason), "{}: {reason} not among {failed:?}\n{stdout}", model.display());
        }
        assert!(stdout.contains("try: "), "each failed row says what to try: {stdout}");
    }
}

/// Feedback without its noise weighting (`noise_rad = 0` in the daemon config) keeps the shipped
/// model's nominal tempo and holds the cut, but under 150 N of force noise it loses the tempo
/// by 9 % and its error is 2.5× the DMP's: not usable, for that reason.
#[test]
fn feedback_without_its_noise_weighting_is_not_usable_for_its_tempo_under_noise() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("isochrond.toml");
    let shipped = std::fs::read_to_string(common::repo().join("config/isochrond.toml")).unwrap();
    assert!(shipped.contains("\nnoise_rad = 0.02\n"), "the shipped config's noise weighting");
    std::fs::write(&config, shipped.replace("\nnoise_rad = 0.02\n", "\nnoise_rad = 0.0\n")).unwrap();
    let model = common::repo().join("models/lemniscate");
    let (out, stdout) = eval(&model, &["--daemon-config", config.to_str().unwrap(), "--require-usable"]);
    assert_eq!(out.status.code(), Some(1), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    let failed = failed(&stdout);
    assert!(failed.iter().any(|f| f == "tempo under noise"), "{failed:?}\n{stdout}");
    for kept in ["tempo", "time-aligned error", "control cut 6 s"] {
        assert!(!failed.iter().any(|f| f == kept), "{kept} is kept: {stdout}");
    }
}
