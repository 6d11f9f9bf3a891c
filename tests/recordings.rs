//! Recordings that survive their recorder: `isochronctl record` killed with SIGKILL at twenty
//! moments leaves files that Foxglove's Python reader (PyPI `mcap`) and isochron's own open,
//! missing at most the last 1.5 s; `isochronctl recover` gives each its summary.

use std::path::PathBuf;
use std::time::Duration;

use crate::{common, python_client};

fn unix_now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// Each file's line from `tests/mcap_read.py`.
fn read_with_pypi_mcap(files: &[PathBuf]) -> Vec<serde_json::Value> {
    let out = std::process::Command::new(python_client::venv())
        .arg(common::repo().join("tests/mcap_read.py"))
        .args(files)
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "PyPI mcap could not read every file:\n{text}");
    text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect()
}

#[test]
fn a_recorder_killed_at_any_moment_leaves_a_file_the_standard_readers_open() {
    let ns = common::Namespace::new("record-kill");
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let dir = tempfile::tempdir().unwrap();
    // (file, when the recorder was ready, when it was killed), Unix ns.
    let mut kills = Vec::new();
    for k in 0..20 {
        let path = dir.path().join(format!("killed-{k:02}.mcap"));
        let mut recorder = ns.recorder(&path);
        let ready = unix_now_ns();
        // 0.2 to 1.7 s after it is ready, at steps of the golden ratio: moments in every part
        // of the recorder's one-second commit interval, before its first commit and after.
        let after = 0.2 + 1.5 * ((k as f64 * 0.618_033_988_75) % 1.0);
        std::thread::sleep(Duration::from_secs_f64(after));
        let killed = unix_now_ns();
        recorder.0.kill().unwrap();
        recorder.0.wait().unwrap();
        kills.push((path, ready, killed));
    }
    let files: Vec<PathBuf> = kills.iter().map(|k| k.0.clone()).collect();
    let read = read_with_pypi_mcap(&files);
    let mut recovered = Vec::new();
    for ((path, ready, killed), r) in kills.iter().zip(&read) {
        let messages = r["messages"].as_u64().unwrap();
        let last = r["last_log_time"].as_u64().unwrap().max(*ready);
        let lost_s = killed.saturating_sub(last) as f64 * 1e-9;
        assert!(lost_s <= 1.5, "{}: the last {lost_s:.2} s lost: {r}", path.display());
        assert_eq!(r["summary"], false, "a killed recorder wrote no summary: {r}");
        // isochron's reader takes it as it is (one without messages is named as empty).
        match isochron_record::Recording::read(path) {
            Ok(rec) => assert_eq!(
                rec.states().len() as u64 + rec.tool_frames.len() as u64 + rec.paths.len() as u64,
                messages,
                "{r}"
            ),
            Err(e) => assert!(messages == 0 && format!("{e:#}").contains("no isochron states"), "{e:#}: {r}"),
        }
        let out = path.with_extension("recovered.mcap");
        let (code, text) = ns.ctl(&["--json", "recover", path.to_str().unwrap()], "2");
        assert_eq!(code, 0, "{text}");
        let report: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            (report["messages"].as_u64(), &report["torn"]),
            (Some(messages), &serde_json::Value::Null),
            "{report}"
        );
        recovered.push(out);
    }
    for r in read_with_pypi_mcap(&recovered) {
        assert_eq!(r["summary"], true, "{r}");
        assert_eq!(r["statistics_count"], r["messages"], "{r}");
    }
    let kept: Vec<u64> = read.iter().map(|r| r["messages"].as_u64().unwrap()).collect();
    eprintln!("messages kept after each kill: {kept:?}");
}
