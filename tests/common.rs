//! Helpers shared by the cross-crate tests.

use std::path::{Path, PathBuf};

use isochron_train::{Problem, TrainConfig, artifact, train};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Loads a shipped training config, with optional overrides of iterations and seed.
pub fn problem(config: &str, iterations: Option<usize>, hidden: Option<Vec<usize>>) -> Problem {
    let (mut cfg, text) = TrainConfig::load(&repo().join(config)).expect("config loads");
    if let Some(i) = iterations {
        cfg.train.iterations = i;
    }
    if let Some(h) = hidden {
        cfg.model.hidden = h;
    }
    Problem::new(cfg, text).expect("problem builds")
}

/// Trains `pb` and writes the model directory into `dir`; returns the trained network's held-out RMSE.
pub fn train_and_export(pb: &Problem, dir: &Path) -> (train::Trained, f64) {
    let trained = train::train(pb, pb.cfg.seed, pb.cfg.train.iterations, |_| {}, |_| {}, |_| {});
    let rmse = trained.final_rmse();
    artifact::write(dir, pb, &trained, rmse).expect("export passes the parity check");
    (trained, rmse)
}

/// A built binary of the workspace (`cargo test --workspace` builds them all).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>");
    let p = dir.join(name);
    assert!(p.exists(), "{} is not built: run `cargo build --release --workspace` first", p.display());
    p
}

/// A test's own shared-memory namespace: the processes it starts and the ports it opens meet
/// there and nowhere else, so tests running side by side in this binary never meet.
pub struct Namespace(pub String);

impl Namespace {
    pub fn new(test: &str) -> Self {
        Self(format!("isochron-test-{test}-{}", std::process::id()))
    }

    /// A command for a workspace binary, in this namespace, run from the repository root.
    pub fn command(&self, name: &str) -> std::process::Command {
        let mut c = std::process::Command::new(bin(name));
        // From the repository root: the daemon reads `config/isochrond.toml` and the shipped
        // model from there.
        c.current_dir(repo()).env(ipc_types::service::NAMESPACE_ENV, &self.0).env("RUST_LOG", "warn");
        c
    }

    /// Starts a workspace binary.
    pub fn spawn(&self, name: &str, args: &[&str]) -> Child {
        let child = self
            .command(name)
            .args(args)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Child(child)
    }

    /// Starts `isochrond` from the repository root (it reads `config/isochrond.toml` and the
    /// shipped model).
    pub fn spawn_daemon(&self, args: &[&str]) -> Child {
        self.spawn("isochrond", args)
    }

    /// Runs `isochronctl` with these arguments and a reply timeout of `timeout_s`; its exit
    /// code and everything it printed.
    pub fn ctl(&self, args: &[&str], timeout_s: &str) -> (i32, String) {
        let out = self.command("isochronctl").args(args).args(["--timeout", timeout_s]).output().unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        (out.status.code().unwrap_or(-1), text)
    }

    /// Runs `isochronctl demo` in this namespace with `args`, the main job's 40 s and its 6 s
    /// cut at 18 s, and asserts that it succeeded.
    pub fn demo(&self, args: &[&str]) -> Demo {
        let dir = tempfile::tempdir().unwrap();
        let summary = dir.path().join("summary.json");
        let out = self
            .command("isochronctl")
            .arg("demo")
            .args(args)
            .args(["--duration", "40", "--anomaly-at", "18", "--anomaly", "6", "--out"])
            .arg(dir.path())
            .arg("--summary-json")
            .arg(&summary)
            .output()
            .unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{text}");
        let summary = serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap();
        Demo { summary, text, dir }
    }

    /// Starts `isochronctl record --out mcap` and returns once it has subscribed to every
    /// service (it says so on stderr), so that it has the run from its first message.
    pub fn recorder(&self, mcap: &Path) -> Child {
        let mut recorder = Child(
            self.command("isochronctl")
                .args(["record", "--out"])
                .arg(mcap)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let mut line = String::new();
        std::io::BufRead::read_line(&mut std::io::BufReader::new(recorder.0.stderr.as_mut().unwrap()), &mut line)
            .unwrap();
        assert!(line.starts_with("recording namespace"), "{line}");
        recorder
    }

    /// A shared-memory node of this test process.
    pub fn node(&self, name: &str) -> ipc_types::ports::Node {
        ipc_types::ports::Node::in_namespace(&self.0, name).unwrap()
    }
}

/// What `Namespace::demo` gives: the summary (`--summary-json`), everything the demo printed and
/// its `--out` directory (the processes' logs and the recording).
pub struct Demo {
    pub summary: serde_json::Value,
    pub text: String,
    pub dir: tempfile::TempDir,
}

impl Demo {
    /// A number of the summary (NaN where it has none).
    pub fn f(&self, key: &str) -> f64 {
        self.summary[key].as_f64().unwrap_or(f64::NAN)
    }
}

/// A child process that is killed when dropped (a failing test must not leak it).
pub struct Child(pub std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Polls `f` until it returns Some or `timeout` passes.
pub fn wait_for<T>(mut f: impl FnMut() -> Option<T>, timeout: std::time::Duration) -> Option<T> {
    let start = std::time::Instant::now();
    while start.elapsed() < timeout {
        if let Some(v) = f() {
            return Some(v);
        }
    }
    None
}

/// Stops a recorder of [`Namespace::recorder`] with SIGINT, as Ctrl-C does, and returns what it
/// printed: per service, what it wrote and lost.
pub fn finish_recording(mut recorder: Child) -> String {
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(recorder.0.id() as i32, libc::SIGINT) };
    assert!(wait_exit(&mut recorder, std::time::Duration::from_secs(10)).success());
    let mut out = String::new();
    std::io::Read::read_to_string(recorder.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    out
}

/// Waits for a child to exit on its own.
pub fn wait_exit(child: &mut Child, timeout: std::time::Duration) -> std::process::ExitStatus {
    let start = std::time::Instant::now();
    loop {
        if let Some(s) = child.0.try_wait().expect("wait") {
            return s;
        }
        assert!(start.elapsed() < timeout, "process did not exit within {timeout:?}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}
