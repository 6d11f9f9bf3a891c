//! The reduced version of every experiment (`isochron-experiments all --quick`), run end to
//! end into a scratch results file and figure directory: the pipeline works, the sections and
//! figures appear, and the lemniscate scenarios (no training involved) give sane numbers.

use crate::common;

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
    for name in ["limit-cycle", "lemniscate", "tempo", "baton", "ablation"] {
        assert!(text.contains(&format!("<!-- BEGIN isochron-experiments {name} -->")), "no {name} section");
    }
    assert!(text.contains("| phase-amplitude, scaled feedback from the marker |"), "no tempo-follow row");
    // No figure of any generated table is NaN or infinite (an experiment that diverged or
    // divided by an empty count would print one).
    for line in text.lines().filter(|l| l.starts_with('|')) {
        let lower = line.to_lowercase();
        assert!(!lower.contains("nan") && !lower.contains("inf"), "a non-finite figure: {line}");
    }
    for fig in [
        "limit_cycle_data_size",
        "limit_cycle_field",
        "lemniscate_noise",
        "lemniscate_cut",
        "baton_prediction",
        "baton_follow",
        "baton_tempo_follow",
    ] {
        for ext in ["png", "svg"] {
            let p = figures.join(format!("{fig}.{ext}"));
            assert!(std::fs::metadata(&p).map(|m| m.len() > 1000).unwrap_or(false), "{} missing", p.display());
        }
    }
    // Quick nominal runs are 8 s, shorter than a period of the stretch the tempo is scored
    // over (from 7 s): the table names the window instead of printing figures over it.
    let nominal = text.lines().find(|l| l.starts_with("| nominal | phase-amplitude, shipped feedback |")).unwrap();
    assert!(nominal.contains("— (the run covers 1.0 s from t = 7.0 s; it needs 5.0 s)"), "{nominal}");
    // The cut (quick runs are 16.5 s, the cut 5–11 s): with the shipped feedback the robot
    // resumes near the demonstration's speed and stays near the path; without feedback the
    // desired motion ran on, and the robot, its speed bounded by the tool lead, cuts across
    // the figure-eight to catch up. Measured: 0.98× and 14.4 mm against 1.27× and 32.5 mm.
    let cut_figure = |label: &str, before: &str, after: char| -> f64 {
        let line = text.lines().find(|l| l.contains("control cut") && l.contains(label)).expect(label);
        let rest = line.split(before).nth(1).expect(before);
        rest.split(after).next().unwrap().trim().parse().unwrap()
    };
    let speed = |label: &str| cut_figure(label, "peak speed after the cut ", '×');
    let off_path = |label: &str| cut_figure(label, "at most ", 'm');
    assert!(speed("shipped feedback") < 1.2, "with feedback: {}", speed("shipped feedback"));
    assert!(
        off_path("shipped feedback") < 0.6 * off_path("no feedback"),
        "off the path after the cut: {} mm with feedback, {} mm without",
        off_path("shipped feedback"),
        off_path("no feedback")
    );
    // Tempo: the shipped feedback keeps the period (measured +0.02 % over 30 s) where the
    // paper's plain feedback at g = 1.5 does not; every figure of the row is finite.
    let row = |label: &str| -> Vec<String> {
        let line = text.lines().find(|l| l.starts_with(&format!("| {label} |"))).expect(label);
        line.split('|').map(|c| c.trim().to_string()).filter(|c| !c.is_empty()).collect()
    };
    let num = |c: &str| -> f64 { c.trim_end_matches(['%', '×', ' ']).parse().unwrap_or(f64::NAN) };
    let shipped = row("shipped config");
    for c in &shipped[3..11] {
        let figures: Vec<f64> = c
            .split(['→', '/', ' '])
            .map(|t| t.trim_end_matches(['%', '×']))
            .filter(|t| !t.is_empty())
            .map(num)
            .collect();
        assert!(!figures.is_empty() && figures.iter().all(|v| v.is_finite()), "tempo figure '{c}' in {shipped:?}");
    }
    assert!(num(&shipped[4]).abs() < 1.0, "shipped period error {} %", shipped[4]);
    // The paper's plain feedback at g = 1.5 loses the tempo (measured −70 %: the motion breaks
    // up; with the earlier model it ran 56 % slow).
    assert!(num(&row("plain")[4]).abs() > 20.0, "plain g = 1.5 loses the tempo: {:?}", row("plain"));
    // Quick: one cut, from t = 12 s (measured 5 % and 0.91×); "worst / best" of one.
    let worst_recovery = num(shipped[10].split('/').next().unwrap_or(""));
    assert!(num(&shipped[9]) < 15.0 && worst_recovery < 1.5, "cut hold and recovery: {shipped:?}");
}
