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
/// target at 0.48 m/s), no tick lost, the period kept on the simulated and the wall clock, the recording whole, a clean exit.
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
    for clock in ["calm_period_error_pct", "calm_period_wall_error_pct"] {
        assert!(r[clock].as_f64().unwrap().abs() <= 0.1, "{clock}: {r}");
    }
    assert_eq!(r["recording_lost"].as_u64(), Some(0), "{r}");
}

/// Malformed messages on every service a process reads: a wrong version, and NaN in every
/// number. Each is ignored, counted and logged, never followed; the process runs on.
#[test]
fn malformed_messages_on_every_service_are_ignored_counted_and_never_followed() {
    use ipc_types::{ControlCommand, ControlKind, PdTarget, RobotState, SimCommand, SimCommandKind, VERSION};
    let ns = common::Namespace::new("malformed");
    let dir = tempfile::tempdir().unwrap();
    let node = ns.node("malformed-test");
    let nan = f64::NAN;

    // The simulator, with this test as its controller: targets and commands.
    let report = dir.path().join("sim.json");
    let mut sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--report", report.to_str().unwrap()]);
    let states = node.robot_state().unwrap().receiver().unwrap();
    let targets = node.pd_target().unwrap().sender().unwrap();
    let commands = node.sim_commands().unwrap().publisher().unwrap();
    let first = common::wait_for(|| states.wait_latest(Duration::from_millis(100)).unwrap(), Duration::from_secs(10))
        .expect("a state from the simulator");
    let mut far = first.q;
    far[0] += 0.5;
    targets.send(PdTarget { version: VERSION + 1, seq: 1, q: far, ..Default::default() }).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    targets.send(PdTarget { seq: 2, q: [nan; 6], qd: [nan; 6], ..Default::default() }).unwrap();
    // A malformed shutdown must not stop it, nor malformed noise shake it.
    commands.send(SimCommand { version: VERSION + 1, ..SimCommand::new(SimCommandKind::Shutdown, [0.0; 4]) }).unwrap();
    commands.send(SimCommand::new(SimCommandKind::Shutdown, [nan; 4])).unwrap();
    commands.send(SimCommand::new(SimCommandKind::ForceNoise, [nan; 4])).unwrap();
    std::thread::sleep(Duration::from_millis(600));
    assert!(sim.0.try_wait().unwrap().is_none(), "the simulator runs on");
    let now = states.wait_latest(Duration::from_millis(100)).unwrap().expect("states go on");
    assert!((now.q[0] - first.q[0]).abs() < 0.01, "no target followed: joint 0 {} → {}", first.q[0], now.q[0]);
    assert!(now.is_valid(), "no NaN reached the physics: {now:?}");
    commands.send(SimCommand::new(SimCommandKind::Shutdown, [0.0; 4])).unwrap();
    assert!(common::wait_exit(&mut sim, Duration::from_secs(10)).success());
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!((r["rejected_targets"].as_u64(), r["rejected_commands"].as_u64()), (Some(2), Some(3)), "{r}");
    drop((states, targets, commands));

    // The daemon, with this test as its robot: states, and commands on its control service.
    let mut daemon = common::Child(
        ns.command("isochrond").args(["--mode", "realtime"]).stdout(std::process::Stdio::piped()).spawn().unwrap(),
    );
    let robot = node.robot_state().unwrap().sender().unwrap();
    let answers = node.pd_target().unwrap().receiver().unwrap();
    let control = node.control().unwrap().client().unwrap();
    let home = ur5e::HOME;
    let bad = [
        RobotState { version: VERSION + 1, seq: 1, q: home, ..Default::default() },
        RobotState {
            seq: 2,
            sim_time: nan,
            q: [nan; 6],
            qd: [nan; 6],
            tau: [nan; 6],
            tool_pos: [nan; 3],
            tool_quat: [nan; 4],
            tool_vel: [nan; 3],
            ..Default::default()
        },
    ];
    let ticks = node.ticks().unwrap().subscriber().unwrap();
    let served = common::wait_for(|| control.has_server().then_some(()), Duration::from_secs(20));
    assert!(served.is_some(), "the daemon serves its commands");
    while ticks.receive().unwrap().is_some() {}
    for s in bad {
        for _ in 0..10 {
            robot.send(s).unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // Every tick on them raised BAD_STATE and sent nothing.
    let (mut bad_ticks, mut sent) = (0, 0);
    while let Some(t) = ticks.receive().unwrap() {
        if t.flags & ipc_types::tick_flags::HAS_STATE != 0 && t.state_seq > 0 {
            bad_ticks += u32::from(t.faults & ipc_types::fault::BAD_STATE != 0);
            sent += u32::from(t.flags & ipc_types::tick_flags::SENT != 0);
        }
    }
    assert!(bad_ticks >= 10 && sent == 0, "{bad_ticks} ticks with BAD_STATE, {sent} targets sent");
    assert!(answers.receive().unwrap().is_none(), "no target answers a malformed state");
    // A command of another version, and values that are not numbers: refused with a reason.
    let other = ControlCommand { version: VERSION + 1, ..ControlCommand::new(ControlKind::SlowMotion, 0.5) };
    let reply = control.request(other, Duration::from_secs(2)).unwrap();
    assert!(reply.accepted == 0 && ipc_types::text_str(&reply.message).contains("version"), "{reply:?}");
    for kind in [ControlKind::SlowMotion, ControlKind::Reshape, ControlKind::FeedbackOn, ControlKind::Anomaly] {
        let reply = control.request(ControlCommand::new(kind, nan), Duration::from_secs(2)).unwrap();
        assert_eq!(reply.accepted, 0, "{kind:?} NaN: {}", ipc_types::text_str(&reply.message));
    }
    let after = control.request(ControlCommand::new(ControlKind::Status, 0.0), Duration::from_secs(2)).unwrap();
    assert_eq!((after.telemetry.speed, after.telemetry.scale), (1.0, 1.0), "nothing refused was applied");
    // A good state: the holding daemon answers with the measured joints.
    let good = RobotState { seq: 3, q: home, ..Default::default() };
    let answer = common::wait_for(
        || {
            robot.send(good).unwrap();
            std::thread::sleep(Duration::from_millis(20));
            answers.receive().unwrap()
        },
        Duration::from_secs(5),
    )
    .expect("a target once a good state comes");
    assert!(answer.q.iter().zip(&home).all(|(a, b)| (a - b).abs() < 1e-9), "{:?}", answer.q);
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
    let mut text = String::new();
    std::io::Read::read_to_string(daemon.0.stdout.as_mut().unwrap(), &mut text).unwrap();
    assert!(common::wait_exit(&mut daemon, Duration::from_secs(10)).success(), "{text}");
    // Each message is counted once, as the loop read it (a tick takes the newest waiting).
    let ignored = text.lines().find_map(|l| l.strip_prefix("malformed robot states ignored: ")).unwrap_or("");
    let ignored: u64 = ignored.trim().parse().unwrap_or(0);
    assert!((10..=20).contains(&ignored), "{ignored} counted of 20 sent: {text}");
}

/// `isochronctl wait` returns only once `status` shows the loop's snapshot: fifty times over a
/// daemon that has just started (no robot: its loop holds and reports at once).
/// Two controllers on one host: each claims its loop's CPU (`cpu = "auto"`, shipped), and one
/// configured for the CPU another's loop holds is refused at start, naming the holder and the
/// fix.
#[test]
fn a_cpu_held_by_another_controllers_loop_is_refused_naming_its_holder() {
    use std::io::BufRead;
    let a = common::Namespace::new("cpu-a");
    let mut first = common::Child(
        a.command("isochrond")
            .args(["--mode", "lockstep"])
            .env("RUST_LOG", "info")
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let log = std::io::BufReader::new(first.0.stderr.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    // Drained to the end, so that the daemon never blocks on a full pipe.
    std::thread::spawn(move || {
        for line in log.lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let line = std::iter::from_fn(|| rx.recv_timeout(Duration::from_secs(20)).ok())
        .find(|l| l.contains("loop CPU "))
        .expect("the daemon says which CPU its loop took");
    let cpu: usize = line.split("loop CPU ").nth(1).and_then(|r| r.split(':').next()).unwrap().parse().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("isochrond.toml");
    let shipped = std::fs::read_to_string(common::repo().join("config/isochrond.toml")).unwrap();
    assert!(shipped.contains("cpu = \"auto\""), "the shipped config claims a free CPU");
    std::fs::write(&config, shipped.replace("cpu = \"auto\"", &format!("cpu = {cpu}"))).unwrap();
    let b = common::Namespace::new("cpu-b");
    let mut second = common::Child(
        b.command("isochrond")
            .args(["--mode", "lockstep", "--config"])
            .arg(&config)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Refused at start, or it would wait for a robot (killed on drop).
    let status = common::wait_exit(&mut second, Duration::from_secs(10));
    let mut err = String::new();
    std::io::Read::read_to_string(&mut second.0.stderr.take().unwrap(), &mut err).unwrap();
    assert!(!status.success(), "{err}");
    assert!(err.contains(&format!("CPU {cpu} already runs the loop of")) && err.contains("cpu = \"auto\""), "{err}");
    if line.contains("claimed for this controller") {
        // (Where every CPU already ran a test's loop, the first shares one and holds no claim.)
        let holder = format!("isochrond (namespace '{}', pid {})", a.0, first.0.id());
        assert!(err.contains(&holder), "names {holder}: {err}");
    }
    assert!(first.0.try_wait().unwrap().is_none(), "the first runs on");
    if line.contains("claimed for this controller") {
        // The cell's simulator keeps off the loop's CPU (where some CPU is free of loops).
        let sim = a.spawn("ur5e-sim", &["--mode", "lockstep"]);
        let allowed = || -> Option<Vec<usize>> {
            let status = std::fs::read_to_string(format!("/proc/{}/status", sim.0.id())).ok()?;
            let list = status.lines().find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?.trim().to_string();
            Some(
                list.split(',')
                    .flat_map(|r| {
                        let (a, b) = r.split_once('-').unwrap_or((r, r));
                        a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap()
                    })
                    .collect(),
            )
        };
        let online = std::thread::available_parallelism().unwrap().get();
        let kept_off = common::wait_for(
            || {
                let cpus = allowed()?;
                let all_claimed = ipc_types::realtime::claimed_cpus().len() >= online;
                (!cpus.contains(&cpu) || all_claimed).then_some(cpus)
            },
            Duration::from_secs(5),
        );
        assert!(kept_off.is_some(), "the simulator still may run on loop CPU {cpu}: {:?}", allowed());
    }
}

#[test]
fn wait_returns_once_status_shows_the_loop() {
    let ns = common::Namespace::new("wait_status");
    for k in 0..50 {
        let mut daemon = ns.spawn_daemon(&["--mode", "realtime"]);
        let (code, text) = ns.ctl(&["wait"], "20");
        assert_eq!(code, 0, "try {k}: {text}");
        let (code, text) = ns.ctl(&["status"], "2");
        assert!(code == 0 && !text.contains("no snapshot") && text.contains("ticks"), "try {k}: {text}");
        // SAFETY: kill(2) on our own child; SIGTERM is its clean shutdown.
        unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
        assert!(common::wait_exit(&mut daemon, Duration::from_secs(10)).success(), "try {k}");
    }
}

/// The numbers a user gets wrong, through the real binaries: each a usage error (exit 2) that
/// names the value, never a panic. (Every numeric option of every binary is also checked in
/// process by each binary's `every_numeric_option_parses_safely`.)
#[test]
fn bad_numbers_on_the_command_line_are_usage_errors_not_panics() {
    let ns = common::Namespace::new("bad_numbers");
    let cases: &[(&str, &[&str])] = &[
        ("isochronctl", &["view", "--duration"]),
        ("isochronctl", &["status", "--timeout"]),
        ("isochronctl", &["anomaly", "--duration"]),
        ("isochronctl", &["record", "--duration"]),
        ("isochronctl", &["demo", "--duration"]),
        ("isochronctl", &["demo", "--anomaly"]),
        ("isochronctl", &["demo", "--gain"]),
        ("isochronctl", &["soak", "--every"]),
        ("ur5e-sim", &["--duration"]),
        ("isochron-ros2", &["--duration"]),
        ("isochron-ros2", &["--domain-id"]),
        ("isochrond", &["--rate"]),
    ];
    for (binary, args) in cases {
        for v in ["-1", "NaN", "inf", "1e30", "abc"] {
            let out = ns.command(binary).args(*args).arg(v).output().unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            let what = format!("{binary} {} {v}", args.join(" "));
            assert!(!err.contains("panicked"), "{what}: {err}");
            assert_eq!(out.status.code(), Some(2), "{what}: {err}");
            assert!(err.contains(v), "{what} names the value: {err}");
        }
    }
    // A negative value reaches the request (no daemon here: exit 3; the controller's range
    // check refuses it, `daemon_e2e`).
    let (code, text) = ns.ctl(&["slow", "--factor", "-1"], "0.2");
    assert_eq!(code, 3, "{text}");
}

/// The simulator stopped (SIGSTOP) for a second, three times at staggered moments, as the soak's
/// `SimulatorPause`: when it continues, the last target waiting for it was sent before the stop,
/// for where the arm was then; it is not followed (counted as too old), and the arm rejoins the
/// motion no faster than it ran (following it once sent the tool at 1.34× in a soak).
#[test]
fn a_stopped_simulator_follows_no_target_sent_before_its_stop() {
    let ns = common::Namespace::new("sim-stop");
    let mut sim = common::Child(
        ns.command("ur5e-sim").args(["--mode", "realtime"]).stdout(std::process::Stdio::piped()).spawn().unwrap(),
    );
    let _daemon = ns.spawn_daemon(&["--mode", "realtime", "--start"]);
    let node = ns.node("sim-stop-test");
    let states = node.robot_state().unwrap().recording_receiver().unwrap();
    let speed = |s: &ipc_types::RobotState| s.tool_vel.iter().map(|v| v * v).sum::<f64>().sqrt();
    let peak_over = |d: Duration| {
        let end = std::time::Instant::now() + d;
        let mut peak = 0.0f64;
        while std::time::Instant::now() < end {
            while let Some(s) = states.receive().unwrap() {
                peak = peak.max(speed(&s));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        peak
    };
    // Up and past the start-up calibration (one period), then one period of running motion.
    peak_over(Duration::from_secs(8));
    let running = peak_over(Duration::from_secs(5));
    assert!(running > 0.1, "the motion runs: {running} m/s");
    for k in 0..3 {
        std::thread::sleep(Duration::from_millis(370 * k));
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(sim.0.id() as i32, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_secs(1));
        // SAFETY: as above.
        unsafe { libc::kill(sim.0.id() as i32, libc::SIGCONT) };
        // The restart ramps over 1 s; a kick from an old target comes at once.
        let after = peak_over(Duration::from_secs(3));
        assert!(after <= 1.2 * running, "pause {k}: the tool moved at {after} m/s after it, {running} before");
    }
    // SAFETY: as above; SIGTERM is its clean shutdown, which prints its summary.
    unsafe { libc::kill(sim.0.id() as i32, libc::SIGTERM) };
    let mut out = String::new();
    std::io::Read::read_to_string(sim.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    let stale: u64 = out
        .split("rejected, ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of old targets in: {out}"));
    assert!(stale >= 3, "one old target after each stop at least: {out}");
}
