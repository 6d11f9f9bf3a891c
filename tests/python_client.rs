//! Python against the real processes, in a fresh venv: the client (`clients/python`), its ctypes
//! mirrors against the Rust layouts, then subscriptions and commands live; SDU's `ur_rtde`,
//! a standard RTDE client, streaming from `ur5e-sim --rtde`; `rosbags`, a ROS 2 bag library,
//! reading a recording exported in the ROS 2 profile; and a Foxglove WebSocket client written
//! from the protocol on `websockets`, watching `isochronctl view`.
//!
//! Needs `python3` with `venv` and PyPI (`iceoryx2` at the crate's version, `ur_rtde`,
//! `rosbags`, `websockets`, `cyclonedds`, `mcap`); `.ci/run`
//! installs python3-venv where it is missing. The venv lives in the target directory and is
//! reused; the package itself is reinstalled on every run.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use crate::common;

fn run(cmd: &mut Command, what: &str) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{what} failed:\n{text}");
    text
}

/// `target/python-venv` with iceoryx2, ur_rtde, rosbags, websockets, cyclonedds and mcap (created once) and this checkout's package
/// (every run), made once per test binary however many tests ask.
pub(crate) fn venv() -> PathBuf {
    static VENV: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    VENV.get_or_init(make_venv).clone()
}

fn make_venv() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe.ancestors().nth(3).expect("target directory").to_path_buf();
    let venv = target.join("python-venv");
    let python = venv.join("bin/python");
    // iceoryx2 at the crate's version; SDU's ur_rtde, the RTDE client most robot code uses, to
    // check the simulator's RTDE server against; rosbags, to read the ROS 2 export; websockets,
    // for a Foxglove client; Cyclone DDS, a ROS 2 peer that is not the bridge's DDS; mcap,
    // Foxglove's own MCAP reader, for recordings whose recorder was killed.
    let marker = venv.join("iceoryx2-0.10.0+ur_rtde-1.6.5+rosbags-0.11.9+websockets-17.4+cyclonedds-11.0.1+mcap-1.6.0");
    if !marker.exists() {
        let _ = std::fs::remove_dir_all(&venv);
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv), "python3 -m venv (apt-get install python3-venv)");
        run(
            Command::new(&python).args([
                "-m",
                "pip",
                "install",
                "-q",
                "--disable-pip-version-check",
                "iceoryx2==0.10.0",
                "ur_rtde==1.6.5",
                "rosbags==0.11.9",
                "websockets==17.4",
                "cyclonedds==11.0.1",
                "mcap==1.6.0",
            ]),
            "pip install iceoryx2==0.10.0 ur_rtde==1.6.5 rosbags==0.11.9 websockets==17.4 cyclonedds==11.0.1 mcap==1.6.0",
        );
        std::fs::write(&marker, "").unwrap();
    }
    let package = common::repo().join("clients/python");
    // Built out of the source tree, so the checkout stays clean.
    let build = tempfile::tempdir().unwrap();
    let staged = build.path().join("python");
    copy_dir(&package, &staged);
    run(
        Command::new(&python)
            .args(["-m", "pip", "install", "-q", "--disable-pip-version-check", "--no-deps", "--force-reinstall"])
            .arg(&staged),
        "pip install clients/python",
    );
    python
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let name = entry.file_name();
        if name == "__pycache__" || name == "build" || name.to_string_lossy().ends_with(".egg-info") {
            continue;
        }
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &to.join(&name));
        } else {
            std::fs::copy(entry.path(), to.join(&name)).unwrap();
        }
    }
}

#[test]
fn python_client_mirrors_the_layouts_and_talks_to_the_live_daemon() {
    let python = venv();
    let dir = tempfile::tempdir().unwrap();
    let layouts = dir.path().join("layouts.json");
    std::fs::write(&layouts, serde_json::to_string(&ipc_types::layouts()).unwrap()).unwrap();
    let services = dir.path().join("services.json");
    std::fs::write(&services, serde_json::to_string(&ipc_types::service::SPECS).unwrap()).unwrap();
    let enums = dir.path().join("enums.json");
    std::fs::write(&enums, serde_json::to_string(&ipc_types::wire_enums()).unwrap()).unwrap();

    let ns = common::Namespace::new("python");
    // A client asked before the daemon starts waits for it (up to its timeout).
    let early = Command::new(&python)
        .current_dir(dir.path())
        .args(["-c", "import isochron; print('rate', isochron.Client().status(timeout=20).rate_hz)"])
        .env(ipc_types::service::NAMESPACE_ENV, &ns.0)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let _daemon = ns.spawn_daemon(&["--mode", "realtime"]);
    let early = early.wait_with_output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&early.stdout), String::from_utf8_lossy(&early.stderr));
    assert!(early.status.success() && text.contains("rate 50.0"), "a client started before the daemon: {text}");
    common::wait_for(|| (ns.ctl(&["status"], "1").0 == 0).then_some(()), Duration::from_secs(20))
        .expect("the daemon answers");

    // Run from outside the source tree: the installed package is what is tested.
    let tests = common::repo().join("clients/python/tests");
    let text = run(
        Command::new(&python)
            .current_dir(dir.path())
            .args(["-m", "unittest", "discover", "-v", "-s"])
            .arg(&tests)
            .env(ipc_types::service::NAMESPACE_ENV, &ns.0)
            .env("ISOCHRON_LAYOUTS", &layouts)
            .env("ISOCHRON_SERVICES", &services)
            .env("ISOCHRON_ENUMS", &enums)
            .env("ISOCHRON_LIVE", "1"),
        "the Python client's tests",
    );
    println!("{text}");
    assert!(!text.contains("skipped"), "every Python test ran:\n{text}");
    let text = run(
        Command::new(&python)
            .current_dir(dir.path())
            .arg(common::repo().join("clients/python/examples/live_phase.py"))
            .args(["--count", "5"])
            .env(ipc_types::service::NAMESPACE_ENV, &ns.0),
        "examples/live_phase.py",
    );
    assert_eq!(text.lines().filter(|l| l.starts_with("tick ")).count(), 5, "{text}");
}

/// `ur_rtde` connects to port 30004 of its host only: the simulator serves on a loopback address
/// of this test run's own (127.x.y.z), so a robot client or another run on this machine never
/// meets it.
#[test]
fn sdu_ur_rtde_streams_actual_q_from_the_simulator() {
    let python = venv();
    let pid = std::process::id();
    let host = format!("127.{}.{}.{}", 1 + pid % 250, (pid / 250) % 250, 2 + (pid / 62_500) % 250);
    let ns = common::Namespace::new("ur-rtde");
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("ur5e-sim.toml");
    std::fs::write(&cfg, format!("[rtde]\nenabled = true\nhost = \"{host}\"\n")).unwrap();
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", cfg.to_str().unwrap()]);
    // Up when it answers on RTDE.
    common::wait_for(
        || isochron_rtde::Client::connect(format!("{host}:30004"), Duration::from_millis(300)).ok(),
        Duration::from_secs(10),
    )
    .expect("the simulator answers on RTDE");
    let script = r#"
import sys, time, rtde_receive
fields = ["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "robot_mode", "safety_mode"]
r = rtde_receive.RTDEReceiveInterface(sys.argv[1], 500.0, fields)
time.sleep(0.2)
t0 = r.getTimestamp()
time.sleep(1.0)
print("connected", r.isConnected(), "advanced", r.getTimestamp() - t0, "mode", r.getRobotMode(), "safety", r.getSafetyMode())
print("q", *r.getActualQ())
r.disconnect()
"#;
    let text = run(Command::new(&python).args(["-c", script, &host]), "ur_rtde against ur5e-sim --rtde");
    let line =
        |key: &str| text.lines().find(|l| l.starts_with(key)).unwrap_or_else(|| panic!("no '{key}' in:\n{text}"));
    let words: Vec<&str> = line("connected").split_whitespace().collect();
    assert_eq!((words[1], words[5], words[7]), ("True", "7", "1"), "connected, running, normal safety:\n{text}");
    let advanced: f64 = words[3].parse().unwrap();
    assert!((0.9..1.1).contains(&advanced), "the robot's timestamp advanced {advanced} s in 1 s:\n{text}");
    let q: Vec<f64> = line("q ").split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect();
    for k in 0..6 {
        assert!((q[k] - ur5e::HOME[k]).abs() < 0.05, "joint {k}: ur_rtde {} vs home {}", q[k], ur5e::HOME[k]);
    }
}

/// `isochronctl export --ros2` of the recording `mcap`, read back by rosbags (`tests/ros2_bag.py`):
/// the topics with their ROS 2 types, every robot state on `/joint_states` with the driver's
/// joint names and the recorded q, q̇, τ and stamps to the bit, the tool pose in `world`, every
/// target and every tick.
pub(crate) fn the_ros2_export_reads_back_with_rosbags(ns: &common::Namespace, mcap: &Path, dir: &Path) {
    use isochron_record::ros2::{JOINT_NAMES, WORLD_FRAME};
    let out = dir.join("run-ros2.mcap");
    let (code, text) = ns.ctl(&["export", mcap.to_str().unwrap(), "--ros2", out.to_str().unwrap()], "2");
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("/joint_states "), "{text}");
    let json = run(Command::new(venv()).arg(common::repo().join("tests/ros2_bag.py")).arg(&out), "rosbags");
    let bag: serde_json::Value =
        serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {}", &json[..json.len().min(2000)]));
    let rec = isochron_record::Recording::read(mcap).unwrap();
    let topics = &bag["topics"];
    for (topic, ty, n) in [
        ("/joint_states", "sensor_msgs/msg/JointState", rec.states().len()),
        ("/isochron/tool_pose", "geometry_msgs/msg/PoseStamped", rec.states().len()),
        ("/isochron/joint_targets", "sensor_msgs/msg/JointState", rec.targets().len()),
        ("/isochron/tick", "isochron_msgs/msg/Tick", rec.ticks().len()),
    ] {
        assert_eq!(topics[topic]["type"], ty, "{topics}");
        assert_eq!(topics[topic]["count"].as_u64(), Some(n as u64), "{topic}: {topics}");
    }
    assert!(rec.states().len() > 100, "{} states", rec.states().len());
    // null: NaN (JSON has none), e.g. a holding tick's desired observation.
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()
    };
    let bits = |v: &[f64]| -> Vec<u64> {
        v.iter().map(|x| if x.is_nan() { f64::NAN.to_bits() } else { x.to_bits() }).collect()
    };
    for (s, js) in rec.states().iter().zip(bag["joint_states"].as_array().unwrap()) {
        assert_eq!(js["name"], serde_json::json!(JOINT_NAMES));
        assert_eq!(floats(&js["position"]), s.msg.q, "state {}", s.msg.seq);
        assert_eq!(floats(&js["velocity"]), s.msg.qd);
        assert_eq!(floats(&js["effort"]), s.msg.tau);
        assert_eq!(js["stamp"].as_u64(), Some(s.publish_time));
        assert_eq!(js["log_time"].as_u64(), Some(s.log_time));
    }
    for (s, pose) in rec.states().iter().zip(bag["tool_pose"].as_array().unwrap()) {
        let [w, x, y, z] = s.msg.tool_quat;
        assert_eq!(pose["frame"], WORLD_FRAME);
        assert_eq!(floats(&pose["position"]), s.msg.tool_pos);
        assert_eq!(floats(&pose["orientation"]), [x, y, z, w]);
    }
    // The recording's /tf: one transform per 20 ms of states, each a state's tool pose.
    let span_s = (rec.states().last().unwrap().publish_time - rec.states()[0].publish_time) as f64 * 1e-9;
    let frames = rec.tool_frames.len() as f64;
    assert!((frames / (span_s * 50.0) - 1.0).abs() < 0.05, "{frames} transforms in {span_s:.2} s");
    for f in &rec.tool_frames {
        let tf = &f.msg.transforms[0];
        let s = rec.states().iter().find(|s| s.publish_time == f.publish_time).expect("the state it was made from");
        let v = tf.translation.as_ref().unwrap();
        assert_eq!([v.x, v.y, v.z], s.msg.tool_pos);
        assert_eq!((tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()), ("world", "tool"));
    }
    // And its /isochron/paths at 5 Hz: the tool's path ends at the newest state, the desired
    // one follows the ticks.
    let updates = rec.paths.len() as f64;
    assert!((updates / (span_s * 5.0) - 1.0).abs() < 0.1, "{updates} path updates in {span_s:.2} s");
    let last = &rec.paths.last().unwrap().msg.entities;
    assert_eq!((last[0].id.as_str(), last[1].id.as_str()), ("tool", "desired"));
    assert!(last[0].lines[0].points.len() > 2000 && last[1].lines[0].points.len() > 200, "5 s of each");
    for (t, js) in rec.targets().iter().zip(bag["joint_targets"].as_array().unwrap()) {
        assert_eq!(floats(&js["position"]), t.msg.q, "target {}", t.msg.seq);
        assert_eq!(floats(&js["velocity"]), t.msg.qd);
    }
    for (t, tick) in rec.ticks().iter().zip(bag["ticks"].as_array().unwrap()) {
        let phases = t.msg.phases as usize;
        assert_eq!(tick["seq"].as_u64(), Some(t.msg.seq));
        assert_eq!(floats(&tick["phase"]), t.msg.latent[..phases]);
        assert_eq!(
            bits(&floats(&tick["desired"])),
            bits(&t.msg.desired[..t.msg.obs_dim as usize]),
            "tick {}",
            t.msg.seq
        );
    }
}

/// `isochronctl view` beside a real-time simulator and daemon, watched for 3 s by a Foxglove
/// WebSocket client written from the protocol (`tests/foxglove_view.py`): the SDK's
/// subprotocol, the recorder's JSON channels with their schema names and Foxglove's
/// well-known schemas for the 3D panel, every channel streaming at its rate, the ticks in
/// order with the latent phase advancing at the model's ω; a client that offers only the
/// protocol's older name (`foxglove.websocket.v1`, as `@foxglove/ws-protocol`'s does) served as
/// well; and a clean stop on SIGINT.
#[test]
fn a_foxglove_client_watches_the_live_view() {
    let python = venv();
    let ns = common::Namespace::new("view");
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let _daemon = ns.spawn_daemon(&["--mode", "realtime"]);
    common::wait_for(|| (ns.ctl(&["status"], "1").0 == 0).then_some(()), Duration::from_secs(20))
        .expect("the daemon answers");
    let (code, text) = ns.ctl(&["start"], "2");
    assert_eq!(code, 0, "{text}");
    let mut view = common::Child(
        ns.command("isochronctl")
            .args(["view", "--port", "0"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(view.0.stderr.as_mut().unwrap()), &mut line).unwrap();
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).unwrap_or_else(|| panic!("{line}"));
    // Past the start's 1 s speed ramp.
    std::thread::sleep(Duration::from_millis(1500));
    let json = run(Command::new(&python).arg(common::repo().join("tests/foxglove_view.py")).args([url, "3"]), "client");
    let seen: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    assert_eq!(seen["subprotocol"], "foxglove.sdk.v1");
    assert_eq!(seen["server"], "isochron");
    let channels = &seen["channels"];
    for (topic, encoding, schema) in [
        ("robot/state", "json", "isochron.RobotState"),
        ("controller/ticks", "json", "isochron.TickRecord"),
        ("telemetry", "json", "isochron.Telemetry"),
        ("/tf", "protobuf", "foxglove.FrameTransforms"),
        ("/isochron/paths", "protobuf", "foxglove.SceneUpdate"),
    ] {
        assert_eq!(channels[topic]["encoding"], encoding, "{topic}: {channels}");
        assert_eq!(channels[topic]["schemaName"], schema, "{topic}: {channels}");
    }
    // 3 s at 500 Hz states, 50 Hz ticks and transforms, 5 Hz paths, 1 Hz telemetry.
    let received = &seen["received"];
    for (topic, at_least) in
        [("robot/state", 1000), ("controller/ticks", 100), ("/tf", 100), ("/isochron/paths", 10), ("telemetry", 1)]
    {
        assert!(received[topic].as_u64() >= Some(at_least), "{topic}: {received}");
    }
    let ticks = seen["ticks"].as_array().unwrap();
    let seqs: Vec<u64> = ticks.iter().map(|t| t["seq"].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "ticks in order, none lost: {seqs:?}");
    let (first, last) = (&ticks[0], &ticks[ticks.len() - 1]);
    let dt = (last["log_time"].as_u64().unwrap() - first["log_time"].as_u64().unwrap()) as f64 * 1e-9;
    let rate = (last["phase"].as_f64().unwrap() - first["phase"].as_f64().unwrap()) / dt;
    let omega = std::f64::consts::TAU / 5.0;
    println!("received in 3 s: {received}; phase {rate:.4} rad/s against ω {omega:.4}");
    assert!((rate / omega - 1.0).abs() < 0.05, "the phase advances at {rate:.4} rad/s, the model's ω {omega:.4}");
    let legacy = "foxglove.websocket.v1";
    let json = run(
        Command::new(&python).arg(common::repo().join("tests/foxglove_view.py")).args([url, "2", legacy]),
        "a client of the older name",
    );
    let seen: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    assert_eq!((seen["subprotocol"].as_str(), seen["server"].as_str()), (Some(legacy), Some("isochron")), "{seen}");
    for (topic, at_least) in [("robot/state", 600), ("controller/ticks", 60), ("/tf", 60), ("/isochron/paths", 5)] {
        assert!(seen["received"][topic].as_u64() >= Some(at_least), "{legacy}: {topic}: {}", seen["received"]);
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(view.0.id() as i32, libc::SIGINT) };
    assert!(common::wait_exit(&mut view, Duration::from_secs(10)).success());
    let mut out = String::new();
    std::io::Read::read_to_string(view.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    assert!(out.starts_with("served "), "{out}");
}
