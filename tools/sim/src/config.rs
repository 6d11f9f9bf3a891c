//! `config/ur5e-sim.toml`: physics, servo, IPC and initial state.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub physics: Physics,
    pub servo: ServoConfig,
    pub ipc: IpcConfig,
    pub rtde: RtdeConfig,
    /// The simulated hand that guides the arm in freedrive (`SimCommandKind::HandTake`).
    pub hand: crate::hand::HandConfig,
    /// Initial joint positions, rad (default: the home keyframe).
    pub initial_q: [f64; 6],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Physics {
    /// Integration rate, Hz (500 as the Menagerie model; 1000 also works).
    pub rate_hz: f64,
    pub gravity: bool,
    pub joint_limits: bool,
    pub integrator: Integrator,
}

/// How a physics step integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// MuJoCo's `implicitfast`: velocity gains implicit, then semi-implicit Euler. Stable with
    /// the Menagerie gains at 500 Hz.
    Implicit,
    /// Classic explicit RK4: for conservation checks with the servo off.
    Rk4,
}

/// Servo gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Gains {
    /// kp 2000 / kv 400 (shoulder, elbow) and 500 / 100 (wrists): heavily over-damped.
    Menagerie,
    /// Same kp, kv for ζ = 1 at the home pose's joint inertia.
    CriticallyDamped,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    pub gains: Gains,
    /// Feed the target velocity q̇* forward: τ = kp (q* − q) + kv (q̇* − q̇).
    pub velocity_feedforward: bool,
    /// Interpolate linearly from the previous target to the new one over one target period
    /// (causal: one period of delay), instead of holding each target.
    pub interpolate: bool,
    /// Add the gravity torques g(q) to the servo output.
    pub gravity_compensation: bool,
}

/// How the simulator paces itself (the controller's mode, one enum for both).
pub use ipc_types::Mode;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    pub mode: Mode,
    pub state_rate_hz: f64,
    /// Hold the current position when no target arrives for this long (real time), s.
    pub target_timeout_s: f64,
    /// The controller's period (lockstep step, and the interpolation span), s.
    pub control_period_s: f64,
    /// Stop after this much simulated time (0: run until stopped).
    pub duration_s: f64,
    /// Lockstep: poll for the answering target this long before sleeping on its event, µs
    /// (0: sleep at once). The controller answers within its tick, so a spin a little longer
    /// than the tick takes the target without a kernel wake-up (docs/RESULTS.md, "IPC latency in
    /// lockstep").
    pub lockstep_spin_us: u32,
}

/// `[rtde]`: answer on UR's RTDE protocol, as the robot's controller does.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtdeConfig {
    /// Serve RTDE (also `ur5e-sim --rtde`).
    pub enabled: bool,
    /// The address to listen on.
    pub host: String,
    /// The RTDE port (a UR controller's is 30004).
    pub port: u16,
    /// The secondary interface's port, where URScript programs arrive (a UR's is 30002).
    pub script_port: u16,
    /// The dashboard server's port (a UR's is 29999).
    pub dashboard_port: u16,
}

impl Default for RtdeConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            host: "127.0.0.1".into(),
            port: isochron_rtde::protocol::PORT,
            script_port: isochron_rtde::secondary::PORT,
            dashboard_port: isochron_rtde::dashboard::PORT,
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            physics: Physics::default(),
            servo: ServoConfig::default(),
            ipc: IpcConfig::default(),
            rtde: RtdeConfig::default(),
            hand: crate::hand::HandConfig::default(),
            initial_q: ur5e::HOME,
        }
    }
}

impl Default for Physics {
    fn default() -> Self {
        Self { rate_hz: 500.0, gravity: true, joint_limits: true, integrator: Integrator::Implicit }
    }
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self { gains: Gains::Menagerie, velocity_feedforward: false, interpolate: false, gravity_compensation: false }
    }
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Realtime,
            state_rate_hz: 500.0,
            target_timeout_s: 0.2,
            control_period_s: 0.02,
            duration_s: 0.0,
            lockstep_spin_us: 400,
        }
    }
}

impl SimConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let cfg: SimConfig =
            toml::from_str(&text).with_context(|| format!("invalid simulator config {}", path.display()))?;
        cfg.validate().with_context(|| format!("invalid simulator config {}", path.display()))?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        let p = &self.physics;
        if !(p.rate_hz.is_finite() && (50.0..=20_000.0).contains(&p.rate_hz)) {
            bail!("physics.rate_hz must be within 50..20000 Hz, got {}", p.rate_hz);
        }
        self.hand.validate().map_err(anyhow::Error::msg)?;
        let i = &self.ipc;
        if !(i.state_rate_hz > 0.0 && i.state_rate_hz <= p.rate_hz) {
            bail!("ipc.state_rate_hz must be positive and at most physics.rate_hz");
        }
        if !(i.control_period_s > 0.0 && i.control_period_s >= 1.0 / p.rate_hz - 1e-12) {
            bail!("ipc.control_period_s must be at least one physics step");
        }
        if !(i.target_timeout_s > 0.0) || !(i.duration_s >= 0.0) {
            bail!("ipc.target_timeout_s must be positive and ipc.duration_s non-negative");
        }
        if i.lockstep_spin_us > ipc_types::realtime::MAX_SPIN_US {
            bail!(
                "ipc.lockstep_spin_us must be within 0..{} µs, got {}",
                ipc_types::realtime::MAX_SPIN_US,
                i.lockstep_spin_us
            );
        }
        if self.rtde.enabled && i.mode != Mode::Realtime {
            bail!("[rtde] needs ipc.mode = \"realtime\": a robot's controller runs on its own clock");
        }
        for (k, q) in self.initial_q.iter().enumerate() {
            let (lo, hi) = ur5e::UR5E.joints[k].range;
            if !(q.is_finite() && *q >= lo && *q <= hi) {
                bail!("initial_q[{k}] = {q} is outside the joint range [{lo}, {hi}]");
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ur5e-sim` without `--config` runs the built-in defaults, and the shipped file says
    /// it is the same: it must be, value for value.
    #[test]
    fn the_shipped_config_is_the_built_in_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/ur5e-sim.toml");
        let shipped = SimConfig::load(&path).unwrap();
        let as_toml = |c: &SimConfig| toml::Value::try_from(c).unwrap();
        assert_eq!(as_toml(&shipped), as_toml(&SimConfig::default()));
        let bad = SimConfig { ipc: IpcConfig { lockstep_spin_us: 5_000, ..IpcConfig::default() }, ..shipped };
        let err = bad.validate().unwrap_err().to_string();
        assert!(err.contains("ipc.lockstep_spin_us"), "{err}");
    }
}
