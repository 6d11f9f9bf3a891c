//! Bad input and vanished peers, with real processes: each is a clear error or a safe hold.

use crate::common;

use std::time::Duration;

fn daemon_fails(ns: &common::Namespace, model: &std::path::Path) -> String {
    let out =
        ns.command("isochrond").args(["--model", model.to_str().unwrap(), "--mode", "lockstep"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "isochrond should refuse {}", model.display());
    String::from_utf8_lossy(&out.stderr).to_string()
}

#[test]
fn bad_models_refused_commands_and_vanished_peers() {
    let ns = common::Namespace::new("daemon_faults");
    let dir = tempfile::tempdir().unwrap();

    // A missing model, and one whose encoder is not ONNX: clear errors naming the file.
    let err = daemon_fails(&ns, &dir.path().join("nowhere"));
    assert!(err.contains("cannot load the model") && err.contains("model.toml"), "{err}");
    let bad = dir.path().join("bad");
    std::fs::create_dir(&bad).unwrap();
    for f in ["model.toml", "decoder.onnx"] {
        std::fs::copy(common::repo().join("models/lemniscate").join(f), bad.join(f)).unwrap();
    }
    std::fs::write(bad.join("encoder.onnx"), b"\x08\x07garbage").unwrap();
    let err = daemon_fails(&ns, &bad);
    assert!(err.contains("encoder.onnx"), "{err}");

    // The DMP policy without its file, and an unknown policy: clear errors.
    let nodmp = dir.path().join("nodmp");
    std::fs::create_dir(&nodmp).unwrap();
    for f in ["model.toml", "encoder.onnx", "decoder.onnx"] {
        std::fs::copy(common::repo().join("models/lemniscate").join(f), nodmp.join(f)).unwrap();
    }
    let out = ns
        .command("isochrond")
        .args(["--model", nodmp.to_str().unwrap(), "--mode", "lockstep", "--policy", "dmp"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(err.contains("dmp.toml") && err.contains("cannot read the DMP file"), "{err}");
    let out = ns.command("isochrond").args(["--mode", "lockstep", "--policy", "spline"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "a bad argument: {err}");
    assert!(err.contains("phase_amplitude") && err.contains("dmp"), "lists the known policies: {err}");

    // No daemon: exit code 3 and a message that says so.
    let (code, text) = ns.ctl(&["status"], "1");
    assert_eq!(code, 3, "{text}");
    assert!(text.contains("not running"), "{text}");

    // A client started before the daemon waits for it, up to its --timeout (every command
    // does; `wait` does only that).
    let mut early = common::Child(ns.command("isochronctl").args(["wait", "--timeout", "20"]).spawn().unwrap());
    std::thread::sleep(Duration::from_millis(500));

    // Simulator and daemon in lockstep.
    let sim = ns.spawn("ur5e-sim", &["--mode", "lockstep"]);
    let mut daemon = ns.spawn_daemon(&["--mode", "lockstep"]);
    let ok = common::wait_for(|| (ns.ctl(&["status"], "1").0 == 0).then_some(()), Duration::from_secs(20));
    assert!(ok.is_some(), "daemon answers");
    let early = common::wait_exit(&mut early, Duration::from_secs(20));
    assert_eq!(early.code(), Some(0), "`isochronctl wait`, started before the daemon, returns once it runs");

    // Out-of-range values are refused with a reason (exit 4); in-range ones are applied.
    let (code, text) = ns.ctl(&["slow", "--factor", "5"], "1");
    assert_eq!(code, 4, "{text}");
    assert!(text.contains("refused") && text.contains("[0.1, 2]"), "{text}");
    let (code, text) = ns.ctl(&["reshape", "--scale", "0.01"], "1");
    assert_eq!(code, 4, "{text}");
    let (code, text) = ns.ctl(&["slow", "--factor", "0.5"], "1");
    assert_eq!(code, 0, "{text}");
    let (code, text) = ns.ctl(&["--json", "status"], "1");
    assert_eq!(code, 0, "{text}");
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["speed"].as_f64(), Some(0.5));

    // The simulator vanishes: the daemon keeps running and reports a stale state.
    drop(sim);
    let stale = common::wait_for(
        || {
            let (_, t) = ns.ctl(&["--json", "status"], "1");
            let v: serde_json::Value = serde_json::from_str(t.trim()).ok()?;
            (v["faults"].as_u64()? & ipc_types::fault::STALE_STATE as u64 != 0).then_some(())
        },
        Duration::from_secs(10),
    );
    assert!(stale.is_some(), "stale fault raised after the simulator died");
    assert!(daemon.0.try_wait().unwrap().is_none(), "the daemon survives its peer");

    // A new simulator: the daemon recovers by itself.
    let _sim2 = ns.spawn("ur5e-sim", &["--mode", "lockstep"]);
    let recovered = common::wait_for(
        || {
            let (_, t) = ns.ctl(&["--json", "status"], "1");
            let v: serde_json::Value = serde_json::from_str(t.trim()).ok()?;
            (v["faults"].as_u64()? & ipc_types::fault::STALE_STATE as u64 == 0).then_some(())
        },
        Duration::from_secs(15),
    );
    assert!(recovered.is_some(), "faults cleared once states return");

    // One controller per robot: a second daemon in the namespace refuses to start, names the
    // claim, and leaves the first undisturbed.
    let ticks =
        |t: &str| -> Option<u64> { serde_json::from_str::<serde_json::Value>(t.trim()).ok()?["ticks"].as_u64() };
    let before = ticks(&ns.ctl(&["--json", "status"], "1").1).expect("status");
    let out = ns.command("isochrond").args(["--mode", "lockstep"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(err.contains("another controller for this robot is running"), "{err}");
    // The snapshot in replies is refreshed once a second.
    std::thread::sleep(Duration::from_millis(1500));
    let after = ticks(&ns.ctl(&["--json", "status"], "1").1).expect("the first still answers");
    assert!(after > before, "the first keeps ticking: {before} → {after}");
    assert!(daemon.0.try_wait().unwrap().is_none());

    // A SIGKILLed daemon leaves its claim behind; the next one removes it and starts.
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGKILL) };
    common::wait_exit(&mut daemon, Duration::from_secs(5));
    let mut daemon = ns.spawn_daemon(&["--mode", "lockstep"]);
    let ok = common::wait_for(|| (ns.ctl(&["status"], "1").0 == 0).then_some(()), Duration::from_secs(20));
    assert!(ok.is_some() && daemon.0.try_wait().unwrap().is_none(), "a restart after SIGKILL is not blocked");

    // SIGTERM: a clean exit with the jitter table.
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
    let status = common::wait_exit(&mut daemon, Duration::from_secs(10));
    assert!(status.success(), "{status:?}");
}

/// A short `isochronctl soak` (the long one is `--duration 1h`; docs/RESULTS.md): real time,
/// the simulator killed and restarted, a hold and a start, a control cut, then a calm tail;
/// every fault recovered from within its round, the restarted arm no faster than the motion
/// (before the controller sent nothing without a current state, it took the old robot's last
/// target at 0.48 m/s), no tick lost, the period kept, the recording whole, a clean exit.
#[test]
fn a_short_soak_recovers_from_every_fault_it_meets() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(common::bin("isochronctl"))
        .current_dir(common::repo())
        .args(["soak", "--duration", "43s", "--every", "8", "--calm", "11s", "--out"])
        .arg(dir.path())
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("soak.json")).unwrap()).unwrap();
    let faults: Vec<&str> = r["rounds"].as_array().unwrap().iter().map(|x| x["fault"].as_str().unwrap()).collect();
    assert_eq!(faults[..3], ["simulator_restart", "hold_and_start", "control_cut"], "{r}");
    let restart_tool = r["rounds"][0]["peak_tool_speed"].as_f64().unwrap();
    assert!(restart_tool < 1.25 * r["running_tool_speed"].as_f64().unwrap() && restart_tool < 0.25, "{r}");
    assert_eq!((r["ticks_lost"].as_u64(), r["clean_exit"].as_bool()), (Some(0), Some(true)), "{r}");
    assert!(r["ticks_seen"].as_u64() > Some(1000), "{r}");
    assert!(r["calm_period_error_pct"].as_f64().unwrap().abs() <= 0.1, "{r}");
    assert_eq!(r["recording_lost"].as_u64(), Some(0), "{r}");
}
