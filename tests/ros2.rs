//! `isochron-ros2` across processes, offline: a ROS 2 peer that is not ros2-client (Cyclone
//! DDS's Python binding, `tests/ros2_dds.py`) watches the simulated robot through the bridge
//! and commands it; and the main job driven through the bridge's robot side, with the
//! simulator standing in for a ROS 2 robot (`isochron-ros2 sim-robot`). Each test has a ROS 2
//! domain of its own (above the default 0), as it has an iceoryx2 namespace.

use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common;
use crate::python_client::venv;

/// A ROS 2 domain for test `k` of this binary, away from a user's default domain 0.
fn domain(k: u32) -> String {
    (100 + (std::process::id() % 60) * 2 + k).to_string()
}

/// Thresholds from measured runs, with headroom for the suite's load: docs/RESULTS.md,
/// "ROS 2 bridge" and "The main job".
#[test]
fn a_cyclone_dds_peer_sees_the_robot_on_joint_states_and_calls_a_service() {
    let python = venv();
    let ns = common::Namespace::new("ros2-peer");
    let domain = domain(0);
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let mut daemon = ns.spawn_daemon(&["--mode", "realtime"]);
    common::wait_for(|| (ns.ctl(&["status"], "1").0 == 0).then_some(()), Duration::from_secs(20))
        .expect("the daemon answers");
    let (code, text) = ns.ctl(&["start"], "2");
    assert_eq!(code, 0, "{text}");
    let mut bridge = common::Child(
        ns.command("isochron-ros2")
            .env("ROS_DOMAIN_ID", &domain)
            .env("RMW_IMPLEMENTATION", "rmw_cyclonedds_cpp")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Past the start's 1 s speed ramp.
    std::thread::sleep(Duration::from_millis(1500));
    let out = Command::new(&python)
        .arg(common::repo().join("tests/ros2_dds.py"))
        .args(["3", "slow", "0.5", "slow", "5"])
        .env("ROS_DOMAIN_ID", &domain)
        .output()
        .unwrap();
    let json = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{json}{}", String::from_utf8_lossy(&out.stderr));
    let seen: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    println!("Cyclone DDS saw {} (delay from the state's stamp {})", seen["seen"], seen["delay_us"]);

    // 3 s of 500 Hz joint states, 50 Hz ticks, telemetry at a few Hz.
    assert!(seen["seen"]["joint_states"].as_u64() >= Some(1000), "{}", seen["seen"]);
    assert!(seen["seen"]["diagnostics"].as_u64() >= Some(1), "{}", seen["seen"]);
    let names: Vec<&str> = seen["names"].as_array().unwrap().iter().map(|n| n.as_str().unwrap()).collect();
    assert_eq!(names, isochron_record::ros2::JOINT_NAMES);
    let (first, last) = (seen["first_position"].as_array().unwrap(), seen["last_position"].as_array().unwrap());
    let moved =
        first.iter().zip(last).map(|(a, b)| (a.as_f64().unwrap() - b.as_f64().unwrap()).abs()).fold(0.0, f64::max);
    assert!(moved > 0.01, "the robot moves: {moved} rad");
    // Ticks over DDS (reliable), in order and none lost, and the phase at the model's ω.
    let seqs: Vec<u64> = seen["tick_seqs"].as_array().unwrap().iter().map(|s| s.as_u64().unwrap()).collect();
    assert!(seqs.len() >= 100 && seqs.windows(2).all(|w| w[1] == w[0] + 1), "ticks: {seqs:?}");
    let phases = seen["phases"].as_array().unwrap();
    let at = |k: usize| (phases[k][0].as_f64().unwrap(), phases[k][1].as_f64().unwrap());
    let ((t0, p0), (t1, p1)) = (at(0), at(phases.len() - 1));
    let omega = std::f64::consts::TAU / 5.0;
    assert!(
        ((p1 - p0) / (t1 - t0) / omega - 1.0).abs() < 0.05,
        "phase rate {} against ω {omega}",
        (p1 - p0) / (t1 - t0)
    );
    let status = &seen["status"];
    assert_eq!(status["level"], 0, "{status}");
    assert_eq!(status["values"]["lifecycle"], "running", "{status}");
    // The accepted speed applies; the refused one is the daemon's refusal and changes nothing.
    let answers = seen["answers"].as_array().unwrap();
    assert_eq!(answers[0]["success"], true, "{}", answers[0]);
    assert_eq!(answers[1]["success"], false, "{}", answers[1]);
    assert!(answers[1]["message"].as_str().unwrap().contains("outside [0.1, 2]"), "{}", answers[1]);
    let (code, status) = ns.ctl(&["status"], "2");
    assert!(code == 0 && status.contains("speed 0.5"), "{status}");

    // isochrond gone for 3 s and back: the peer reads ERROR within a second of the stop, and OK
    // again once the new daemon's loop runs (it sends its first snapshot within about 1 s).
    let watch = Command::new(&python)
        .arg(common::repo().join("tests/ros2_dds.py"))
        .args(["watch", "8"])
        .env("ROS_DOMAIN_ID", &domain)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2)); // the peer's discovery
    let unix = || std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64();
    let stopped = unix();
    daemon.0.kill().unwrap();
    daemon.0.wait().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let back = unix();
    let _daemon = ns.spawn_daemon(&["--mode", "realtime"]);
    let out = watch.wait_with_output().unwrap();
    let json = String::from_utf8_lossy(&out.stdout);
    let watched: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    let statuses = watched["statuses"].as_array().unwrap();
    let first = |after: f64, level: u64| {
        statuses
            .iter()
            .find(|s| s["t"].as_f64().unwrap() > after && s["level"] == level)
            .map(|s| (s["t"].as_f64().unwrap() - after, s["message"].as_str().unwrap().to_string()))
    };
    let (error_after, message) = first(stopped, 2).unwrap_or_else(|| panic!("no ERROR after the stop: {statuses:?}"));
    println!("/diagnostics ERROR {error_after:.2} s after isochrond stopped: {message}");
    assert!(error_after < 1.0 && message.starts_with("controller not answering"), "{error_after} s: {message}");
    let (ok_after, message) = first(back, 0).unwrap_or_else(|| panic!("no OK after the return: {statuses:?}"));
    println!("/diagnostics OK {ok_after:.2} s after isochrond was started again: {message}");
    assert!(ok_after < 3.0, "{ok_after} s: {message}");

    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(bridge.0.id() as i32, libc::SIGTERM) };
    assert!(common::wait_exit(&mut bridge, Duration::from_secs(10)).success());
    let mut summary = String::new();
    std::io::Read::read_to_string(bridge.0.stdout.as_mut().unwrap(), &mut summary).unwrap();
    assert!(summary.starts_with("bridged ") && summary.contains("2 service calls, 0 dropped"), "{summary}");
}

/// The main job through ROS 2: `isochronctl demo --via ros2` runs the simulator as a ROS 2
/// robot (joint states out, a forward position controller's commands in), the bridge as
/// isochrond's robot, and isochrond, with the 6 s cut at 18 s.
#[test]
fn the_demo_drives_a_ros2_robot_through_the_bridge_and_keeps_the_tempo() {
    let ns = common::Namespace::new("demo-ros2");
    let demo = ns.demo(&["--via", "ros2", "--domain-id", &domain(1)]);
    let (v, text, dir) = (&demo.summary, &demo.text, &demo.dir);
    let f = |k: &str| demo.f(k);
    // Measured +0.00 % (the same as over iceoryx2); the goal is 0.1 %.
    assert!(f("period_error").abs() < 0.002, "period {} s: {text}", f("period_s"));
    assert_eq!(v["lag_source"], "calibrated", "{text}");
    // Time-aligned error measured 9.1 and 9.0 mm before and after the cut (iceoryx2: 9.1, 9.0).
    for st in v["stretches"].as_array().unwrap().iter().filter(|s| s["scored"] == true) {
        let rms = st["alignment"]["rms_m"].as_f64().unwrap();
        assert!(rms < 0.0115, "{rms} m from {} s: {text}", st["from_s"]);
    }
    assert!(f("phase_advance_during_cut") < 0.3 * f("open_loop_phase_advance"), "the phase waits: {text}");
    assert!((0.5..=2.5).contains(&f("recovery_speed_ratio")), "{text}");
    assert!(f("recovery_peak_joint_speed") <= f("max_joint_speed"), "{text}");
    let bridge = std::fs::read_to_string(dir.path().join("isochron-ros2.log")).unwrap();
    assert!(bridge.contains("0 clamped, 0 withheld") && bridge.contains("0 dropped"), "{bridge}");
}
