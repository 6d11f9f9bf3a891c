//! End to end with real processes: `ur5e-sim` (lockstep), `isochrond` with the shipped
//! lemniscate model, and `isochronctl demo` driving them over iceoryx2.

mod common;

use std::process::Command;

fn demo(extra: &[&str], name: &str) -> serde_json::Value {
    let out_dir = tempfile::tempdir().unwrap();
    let summary = out_dir.path().join(format!("{name}.json"));
    let out = Command::new(common::bin("isochronctl"))
        .current_dir(common::repo())
        .args(["demo", "--mode", "lockstep", "--duration", "24", "--anomaly-at", "8", "--anomaly", "6", "--out"])
        .arg(out_dir.path())
        .arg("--summary-json")
        .arg(&summary)
        .args(extra)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "demo failed");
    serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap()
}

#[test]
fn figure_eight_with_anomaly_feedback_on_and_off() {
    let on = demo(&[], "feedback_on");
    let off = demo(&["--no-feedback"], "feedback_off");
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap();
    // Thresholds from measured runs (docs/RESULTS.md), with headroom.
    assert!(f(&on, "path_rmse_m") < 0.02, "tracking {}", f(&on, "path_rmse_m"));
    // With feedback the latent phase stalls during the cut; without it, it runs on open loop.
    assert!(f(&on, "phase_advance_during_cut") < 0.5 * f(&on, "open_loop_phase_advance"), "{on}");
    assert!((f(&off, "phase_advance_during_cut") - f(&off, "open_loop_phase_advance")).abs() < 0.2, "{off}");
    // After recovery the tool stays within 1.5x the demonstration's peak speed with feedback.
    assert!(f(&on, "recovery_speed_ratio") <= 1.5, "{on}");
    // ... and it does move again (no stall in a spurious equilibrium).
    assert!(f(&on, "recovery_speed_ratio") >= 0.5, "{on}");
    assert!(f(&off, "recovery_speed_ratio") > f(&on, "recovery_speed_ratio"), "without feedback it jumps: {off}");
}
