//! The Python client (`clients/python`) in a fresh venv, against the real simulator and daemon:
//! its ctypes mirrors against the Rust layouts, then subscriptions and commands live.
//!
//! Needs `python3` with `venv` and PyPI (for `iceoryx2` at the crate's version); `.ci/run`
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

/// `target/python-venv` with iceoryx2 (created once) and this checkout's package (every run).
fn venv() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target = exe.ancestors().nth(3).expect("target directory").to_path_buf();
    let venv = target.join("python-venv");
    let python = venv.join("bin/python");
    let marker = venv.join("iceoryx2-0.10.0");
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
            ]),
            "pip install iceoryx2==0.10.0",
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

    let ns = common::Namespace::new("python");
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let _daemon = ns.spawn_daemon(&["--mode", "realtime"]);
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
