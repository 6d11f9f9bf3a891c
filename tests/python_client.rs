//! Python against the real processes, in a fresh venv: the client (`clients/python`), its ctypes
//! mirrors against the Rust layouts, then subscriptions and commands live; and SDU's `ur_rtde`,
//! a standard RTDE client, streaming from `ur5e-sim --rtde`.
//!
//! Needs `python3` with `venv` and PyPI (`iceoryx2` at the crate's version, `ur_rtde`); `.ci/run`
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

/// `target/python-venv` with iceoryx2 and ur_rtde (created once) and this checkout's package
/// (every run), made once per test binary however many tests ask.
fn venv() -> PathBuf {
    static VENV: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    VENV.get_or_init(make_venv).clone()
}

fn make_venv() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe.ancestors().nth(3).expect("target directory").to_path_buf();
    let venv = target.join("python-venv");
    let python = venv.join("bin/python");
    // iceoryx2 at the crate's version; SDU's ur_rtde, the RTDE client most robot code uses, to
    // check the simulator's RTDE server against.
    let marker = venv.join("iceoryx2-0.10.0+ur_rtde-1.6.5");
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
            ]),
            "pip install iceoryx2==0.10.0 ur_rtde==1.6.5",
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
