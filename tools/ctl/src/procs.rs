//! The processes the CLI starts (the demo's and the soak's): spawned from beside this
//! executable with their output in a log file, terminated when dropped.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// A child process, terminated when dropped.
pub struct Proc {
    pub name: &'static str,
    pub child: Child,
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // Cleaning up a child still running: one that exited meanwhile needs neither.
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A workspace binary beside this one.
pub fn sibling(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let p = exe.parent().context("executable directory")?.join(name);
    if !p.exists() {
        bail!("{} is not built (cargo build --release --workspace)", p.display());
    }
    Ok(p)
}

/// The environment of the processes a demo or a soak starts: their own namespace, so that they never drive
/// another robot on this machine, and for ROS 2 their own domain.
#[derive(Debug, Clone)]
pub struct Env {
    /// The isochron namespace (`$ISOCHRON_NAMESPACE` of every process started).
    pub namespace: String,
    /// The ROS 2 domain (`$ROS_DOMAIN_ID`), where ROS 2 processes take part.
    pub ros_domain: Option<u16>,
}

/// Starts `name` with `args` in `env`, its stdout and stderr in `log`.
pub fn spawn(name: &'static str, args: &[String], log: &Path, env: &Env) -> Result<Proc> {
    let out = std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let mut cmd = Command::new(sibling(name)?);
    cmd.env(ipc_types::service::NAMESPACE_ENV, &env.namespace);
    if let Some(domain) = env.ros_domain {
        cmd.env("ROS_DOMAIN_ID", domain.to_string());
    }
    let child = cmd
        .args(args)
        .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()))
        .stdout(Stdio::from(out))
        .stderr(Stdio::from(err))
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    Ok(Proc { name, child })
}

/// Waits for `p` to exit with success.
pub fn wait_exit(p: &mut Proc, timeout: Duration) -> Result<()> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Some(s) = p.child.try_wait()? {
            if !s.success() {
                bail!("{} exited with {s}", p.name);
            }
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    bail!("{} did not exit within {timeout:?}", p.name)
}
