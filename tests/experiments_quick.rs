//! The reduced version of every experiment (`isochron-experiments all --quick`), run end to
//! end into a scratch results file and figure directory: the pipeline works, the sections and
//! figures appear, and the lemniscate scenarios (no training involved) give sane numbers.

mod common;

use std::process::Command;

#[test]
fn every_experiment_runs_in_its_reduced_form() {
    let tmp = tempfile::tempdir().unwrap();
    let results = tmp.path().join("RESULTS.md");
    std::fs::write(&results, "# Results\n\nkept as it is\n").unwrap();
    let figures = tmp.path().join("figures");
    let out = Command::new(common::bin("isochron-experiments"))
        .current_dir(common::repo())
        .args(["all", "--quick", "--results"])
        .arg(&results)
        .arg("--figures")
        .arg(&figures)
        .arg("--work")
        .arg(tmp.path().join("work"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "isochron-experiments failed:\n{stderr}");
    let text = std::fs::read_to_string(&results).unwrap();
    assert!(text.starts_with("# Results\n\nkept as it is\n"));
    for name in ["limit-cycle", "lemniscate", "baton", "ablation"] {
        assert!(text.contains(&format!("<!-- BEGIN isochron-experiments {name} -->")), "no {name} section");
    }
    for fig in [
        "limit_cycle_data_size",
        "limit_cycle_field",
        "lemniscate_noise",
        "lemniscate_cut",
        "baton_prediction",
        "baton_follow",
    ] {
        for ext in ["png", "svg"] {
            let p = figures.join(format!("{fig}.{ext}"));
            assert!(std::fs::metadata(&p).map(|m| m.len() > 1000).unwrap_or(false), "{} missing", p.display());
        }
    }
    // The cut: without feedback the robot rushes back (peak speed well above the demo's), with
    // feedback it does not. Quick runs are 14 s, the cut 5–11 s. Measured: 1.13× / 2.03×.
    let speed = |label: &str| -> f64 {
        let line = text.lines().find(|l| l.contains("control cut") && l.contains(label)).expect(label);
        let after = line.split("peak speed after the cut ").nth(1).expect("peak speed");
        after.split('×').next().unwrap().trim().parse().unwrap()
    };
    assert!(speed("(paper)") < 1.5, "with feedback: {}", speed("(paper)"));
    assert!(speed("no feedback") > 1.7, "without feedback: {}", speed("no feedback"));
}
