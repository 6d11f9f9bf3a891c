//! The JSON form of every recorded message, one struct per service, with a JSON Schema each so
//! that Foxglove and the other MCAP readers show named fields. Arrays carry only the entries in
//! use (a 3-D latent is 3 numbers, not 32). Non-finite numbers are written as `null` (JSON has
//! no NaN) and read back as NaN; every finite `f64` reads back bit for bit.

use anyhow::{Result, bail};
use ipc_types::{
    CommandRecord, ControlCommand, DOF, MAX_LATENT, MAX_OBS, PdTarget, Percentiles, RobotState, RunManifest,
    SimCommand, Telemetry, TickRecord, text, text_str,
};
use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize};

/// `null` (a NaN or infinity that was written) reads as NaN.
fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nans_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// A wire enum's variant name, or the unknown discriminant's description.
pub fn kind_name<K: std::fmt::Debug>(kind: Result<K, ipc_types::UnknownDiscriminant>) -> String {
    kind.map(|k| format!("{k:?}")).unwrap_or_else(|e| e.to_string())
}

/// `v` as an array of `N`, or an error naming the field.
fn array<const N: usize>(v: &[f64], what: &str) -> Result<[f64; N]> {
    match v.try_into() {
        Ok(a) => Ok(a),
        Err(_) => bail!("{what} has {} entries, expected {N}", v.len()),
    }
}

/// `v` into the first entries of `out` (the rest zero), or an error naming the field.
fn prefix<const N: usize>(v: &[f64], what: &str) -> Result<[f64; N]> {
    if v.len() > N {
        bail!("{what} has {} entries, at most {N} fit", v.len());
    }
    let mut out = [0.0; N];
    out[..v.len()].copy_from_slice(v);
    Ok(out)
}

/// `robot/state`: the robot's measured state.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct StateMsg {
    /// Message layout version.
    pub version: u32,
    /// Counts the states of the run, from 0.
    pub seq: u64,
    /// Publish time, CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// Simulated (or robot) time, s.
    #[serde(deserialize_with = "nan_if_null")]
    #[schemars(with = "Option<f64>")]
    pub sim_time: f64,
    /// Bits: 1 holding, 2 control cut, 4 at a joint limit, 8 external force.
    pub flags: u32,
    /// Joint positions, rad.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub q: Vec<f64>,
    /// Joint velocities, rad/s.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub qd: Vec<f64>,
    /// Applied joint torques, N m.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub tau: Vec<f64>,
    /// Tool site position, m.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub tool_pos: Vec<f64>,
    /// Tool site orientation (w, x, y, z).
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub tool_quat: Vec<f64>,
    /// Tool site linear velocity, m/s.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub tool_vel: Vec<f64>,
    /// The last target the servo accepted.
    pub target_seq: u64,
}

impl From<&RobotState> for StateMsg {
    fn from(s: &RobotState) -> Self {
        Self {
            version: s.version,
            seq: s.seq,
            stamp_ns: s.stamp_ns,
            sim_time: s.sim_time,
            flags: s.flags,
            q: s.q.to_vec(),
            qd: s.qd.to_vec(),
            tau: s.tau.to_vec(),
            tool_pos: s.tool_pos.to_vec(),
            tool_quat: s.tool_quat.to_vec(),
            tool_vel: s.tool_vel.to_vec(),
            target_seq: s.target_seq,
        }
    }
}

impl StateMsg {
    /// The wire message back.
    pub fn to_wire(&self) -> Result<RobotState> {
        Ok(RobotState {
            version: self.version,
            flags: self.flags,
            seq: self.seq,
            stamp_ns: self.stamp_ns,
            sim_time: self.sim_time,
            q: array::<DOF>(&self.q, "state.q")?,
            qd: array::<DOF>(&self.qd, "state.qd")?,
            tau: array::<DOF>(&self.tau, "state.tau")?,
            tool_pos: array::<3>(&self.tool_pos, "state.tool_pos")?,
            tool_quat: array::<4>(&self.tool_quat, "state.tool_quat")?,
            tool_vel: array::<3>(&self.tool_vel, "state.tool_vel")?,
            target_seq: self.target_seq,
        })
    }
}

/// `robot/target`: a joint-space PD target the controller sent.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TargetMsg {
    /// Message layout version.
    pub version: u32,
    /// Counts the controller's targets, from 1.
    pub seq: u64,
    /// Publish time, CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// The state it answers.
    pub state_seq: u64,
    /// ns from the controller first seeing that state to sending this target.
    pub handling_ns: u64,
    /// Target joint positions, rad.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub q: Vec<f64>,
    /// Target joint velocities, rad/s.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub qd: Vec<f64>,
}

impl From<&PdTarget> for TargetMsg {
    fn from(t: &PdTarget) -> Self {
        Self {
            version: t.version,
            seq: t.seq,
            stamp_ns: t.stamp_ns,
            state_seq: t.state_seq,
            handling_ns: t.handling_ns,
            q: t.q.to_vec(),
            qd: t.qd.to_vec(),
        }
    }
}

impl TargetMsg {
    /// The wire message back.
    pub fn to_wire(&self) -> Result<PdTarget> {
        Ok(PdTarget {
            version: self.version,
            flags: 0,
            seq: self.seq,
            stamp_ns: self.stamp_ns,
            state_seq: self.state_seq,
            handling_ns: self.handling_ns,
            q: array::<DOF>(&self.q, "target.q")?,
            qd: array::<DOF>(&self.qd, "target.qd")?,
        })
    }
}

/// `controller/ticks`: one tick of the controller.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TickMsg {
    /// Message layout version.
    pub version: u32,
    /// Counts the controller's ticks, from 1.
    pub seq: u64,
    /// Publish time, CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// The state the tick used (valid with flag 1).
    pub state_seq: u64,
    /// How long the controller had held that state, ns.
    pub state_age_ns: u64,
    /// The target sent (valid with flag 2).
    pub target_seq: u64,
    /// Fault bits: 1 stale state, 2 bad state, 4 limit, 8 overrun.
    pub faults: u32,
    /// Bits: 1 had a state, 2 sent a target, 4 feedback on, 8 calibration requested, 16 reloaded.
    pub flags: u32,
    /// How many of the latent's first entries are phases.
    pub phases: u32,
    /// Phase-speed factor in force.
    pub speed: f64,
    /// Motion scale in force.
    pub scale: f64,
    /// Full feedback gain g in force, 1/s.
    pub gain: f64,
    /// The latent after the flow, before the feedback (phases unwrapped, rad).
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub latent_flowed: Vec<f64>,
    /// The latent after the feedback: what was decoded.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub latent: Vec<f64>,
    /// The feedback's correction, latent − latent_flowed.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub correction: Vec<f64>,
    /// The desired observation (robot units; null where the tick held).
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub desired: Vec<f64>,
    /// The measured observation (robot units).
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub measured: Vec<f64>,
    /// Target joint positions sent, rad.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub target_q: Vec<f64>,
    /// Target joint velocities sent, rad/s.
    #[serde(deserialize_with = "nans_if_null")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub target_qd: Vec<f64>,
    /// Stage times, ns: state read, encode, flow + feedback, decode, IK + limits, publish, tick
    /// record (the last is the previous tick's).
    pub stage_ns: Vec<u64>,
}

impl From<&TickRecord> for TickMsg {
    fn from(r: &TickRecord) -> Self {
        let m = (r.latent_dim as usize).min(MAX_LATENT);
        let n = (r.obs_dim as usize).min(MAX_OBS);
        Self {
            version: r.version,
            seq: r.seq,
            stamp_ns: r.stamp_ns,
            state_seq: r.state_seq,
            state_age_ns: r.state_age_ns,
            target_seq: r.target_seq,
            faults: r.faults,
            flags: r.flags,
            phases: r.phases,
            speed: r.speed,
            scale: r.scale,
            gain: r.gain,
            latent_flowed: r.latent_flowed[..m].to_vec(),
            latent: r.latent[..m].to_vec(),
            correction: r.correction[..m].to_vec(),
            desired: r.desired[..n].to_vec(),
            measured: r.measured[..n].to_vec(),
            target_q: r.target_q.to_vec(),
            target_qd: r.target_qd.to_vec(),
            stage_ns: r.stage_ns.to_vec(),
        }
    }
}

impl TickMsg {
    /// The wire message back.
    pub fn to_wire(&self) -> Result<TickRecord> {
        let mut stage_ns = [0u64; 7];
        if self.stage_ns.len() != stage_ns.len() {
            bail!("tick.stage_ns has {} entries, expected {}", self.stage_ns.len(), stage_ns.len());
        }
        stage_ns.copy_from_slice(&self.stage_ns);
        Ok(TickRecord {
            version: self.version,
            faults: self.faults,
            seq: self.seq,
            stamp_ns: self.stamp_ns,
            state_seq: self.state_seq,
            state_age_ns: self.state_age_ns,
            target_seq: self.target_seq,
            flags: self.flags,
            latent_dim: self.latent.len() as u32,
            obs_dim: self.measured.len() as u32,
            phases: self.phases,
            speed: self.speed,
            scale: self.scale,
            gain: self.gain,
            latent_flowed: prefix(&self.latent_flowed, "tick.latent_flowed")?,
            latent: prefix(&self.latent, "tick.latent")?,
            correction: prefix(&self.correction, "tick.correction")?,
            desired: prefix(&self.desired, "tick.desired")?,
            measured: prefix(&self.measured, "tick.measured")?,
            target_q: array::<DOF>(&self.target_q, "tick.target_q")?,
            target_qd: array::<DOF>(&self.target_qd, "tick.target_qd")?,
            stage_ns,
        })
    }
}

/// Percentiles of one latency histogram.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct PercentilesMsg {
    /// Samples.
    pub count: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p999_us: f64,
    /// Largest sample, µs.
    pub max_us: f64,
}

impl From<&Percentiles> for PercentilesMsg {
    fn from(p: &Percentiles) -> Self {
        Self { count: p.count, p50_us: p.p50, p90_us: p.p90, p99_us: p.p99, p999_us: p.p999, max_us: p.max }
    }
}

/// `telemetry`: the controller's status, once a second and after every change. The one JSON
/// form of [`Telemetry`]: the recording writes it, `isochronctl --json` prints it.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct TelemetryMsg {
    /// Message layout version.
    pub version: u32,
    /// Fault bits of the last tick (and overrun for the last second).
    pub faults: u32,
    /// The fault bits by name (`ipc_types::fault::NAMES`).
    pub fault_names: Vec<String>,
    /// Ticks since start.
    pub ticks: u64,
    /// Missed deadlines since start.
    pub overruns: u64,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// realtime or lockstep.
    pub mode: String,
    /// phase_amplitude or dmp.
    pub policy: String,
    /// holding or running.
    pub lifecycle: String,
    /// While holding: the joints' largest distance from the nearest pose a start accepts, rad
    /// (null: running, or no robot state).
    pub start_distance_rad: Option<f64>,
    /// The joint of `start_distance_rad` (0 = base … 5 = wrist 3; null with it).
    pub start_joint: Option<u32>,
    /// A start is taken within this distance, rad (`[lifecycle] max_start_distance_rad`).
    pub max_start_distance_rad: f64,
    /// The last robot state's flags (`ipc_types::state_flags`).
    pub state_flags: u32,
    /// The flags by name (a control cut, a reported stop, …).
    pub state_flag_names: Vec<String>,
    /// Interactive feedback on.
    pub feedback_on: bool,
    /// Full feedback gain g, 1/s.
    pub feedback_gain: f64,
    /// Phase-speed factor.
    pub speed: f64,
    /// Motion scale.
    pub scale: f64,
    /// First phase on the last tick, unwrapped, rad (null: the motion has not run yet).
    pub phase: Option<f64>,
    /// Distance of the measured from the desired tool position, m (null: the last tick held
    /// the robot or had no state).
    pub tracking_error_m: Option<f64>,
    /// The feedback lag τ in use, s.
    pub lag_s: f64,
    /// Where the lag came from: none, config or calibrated.
    pub lag_source: String,
    /// The calibration: not run, running, done or refused.
    pub calibration: String,
    /// While it runs: 0 settling onto the cycle, then the fraction of its window measured.
    pub calibration_progress: f64,
    /// The period of `phase` along the model's cycle, rad (null: none known).
    pub phase_period: Option<f64>,
    /// The bias subtracted from the first phase's residual, rad.
    pub phase_bias: f64,
    /// The first phase's residual on the last tick, rad.
    pub phase_residual: f64,
    /// The gain schedule's multiplier on the last tick.
    pub gain_schedule: f64,
    /// Wake-up lateness.
    pub wake_latency: PercentilesMsg,
    /// Tick compute.
    pub compute: PercentilesMsg,
    /// State age.
    pub state_age: PercentilesMsg,
    /// The tick compute by stage, by the stage's name (`ipc_types::STAGES`).
    pub stages: std::collections::BTreeMap<String, PercentilesMsg>,
}

impl From<&Telemetry> for TelemetryMsg {
    fn from(t: &Telemetry) -> Self {
        let name = |r: Result<&'static str, _>| r.unwrap_or("unknown").to_string();
        Self {
            version: t.version,
            faults: t.faults,
            fault_names: ipc_types::fault::names(t.faults).iter().map(|n| n.to_string()).collect(),
            ticks: t.ticks,
            overruns: t.overruns,
            rate_hz: t.rate_hz,
            mode: name(t.mode().map(|m| m.name())),
            policy: name(t.policy().map(|p| p.name())),
            lifecycle: name(t.lifecycle().map(|l| l.name())),
            start_distance_rad: (t.start_distance_rad >= 0.0).then_some(t.start_distance_rad),
            start_joint: (t.start_distance_rad >= 0.0).then_some(t.start_joint),
            max_start_distance_rad: t.max_start_distance_rad,
            state_flags: t.state_flags,
            state_flag_names: ipc_types::state_flags::names(t.state_flags).iter().map(|n| n.to_string()).collect(),
            feedback_on: t.feedback_on == 1,
            feedback_gain: t.feedback_gain,
            speed: t.speed,
            scale: t.scale,
            phase: t.phase.is_finite().then_some(t.phase),
            tracking_error_m: (t.tracking_error >= 0.0).then_some(t.tracking_error),
            lag_s: t.lag_s,
            lag_source: name(t.lag_source().map(|s| s.name())),
            calibration: name(t.calibration().map(|c| c.name())),
            calibration_progress: t.calibration_progress,
            phase_period: (t.phase_period > 0.0).then_some(t.phase_period),
            phase_bias: t.phase_bias,
            phase_residual: t.phase_residual,
            gain_schedule: t.gain_schedule,
            wake_latency: (&t.wake_latency).into(),
            compute: (&t.compute).into(),
            state_age: (&t.state_age).into(),
            stages: ipc_types::STAGES.iter().zip(&t.stages).map(|(n, p)| (n.to_string(), p.into())).collect(),
        }
    }
}

/// `sim/command`: a command to the simulator.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct SimCommandMsg {
    /// Message layout version.
    pub version: u32,
    /// The command's kind, by name (e.g. `ControlCut`).
    pub kind: String,
    /// The kind's discriminant.
    pub kind_code: u32,
    /// The kind's arguments.
    pub value: Vec<f64>,
}

impl From<&SimCommand> for SimCommandMsg {
    fn from(c: &SimCommand) -> Self {
        Self { version: c.version, kind: kind_name(c.kind()), kind_code: c.kind, value: c.value.to_vec() }
    }
}

/// `control/log`: an operator's command with the controller's answer.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct CommandMsg {
    /// Message layout version.
    pub version: u32,
    /// Counts the commands the controller answered, from 1.
    pub seq: u64,
    /// When it was answered, CLOCK_MONOTONIC ns.
    pub stamp_ns: u64,
    /// Accepted (true) or refused.
    pub accepted: bool,
    /// The command's kind, by name (e.g. `SlowMotion`).
    pub kind: String,
    /// The kind's discriminant.
    pub kind_code: u32,
    /// Its argument.
    pub value: f64,
    /// For an anomaly: when it starts, simulated s (0: now).
    pub at: f64,
    /// The answer's text.
    pub message: String,
}

impl From<&CommandRecord> for CommandMsg {
    fn from(c: &CommandRecord) -> Self {
        Self {
            version: c.version,
            seq: c.seq,
            stamp_ns: c.stamp_ns,
            accepted: c.accepted == 1,
            kind: kind_name(c.command.kind()),
            kind_code: c.command.kind,
            value: c.command.value,
            at: c.command.at,
            message: text_str(&c.message).to_string(),
        }
    }
}

impl CommandMsg {
    /// The wire message back.
    pub fn to_wire(&self) -> CommandRecord {
        CommandRecord {
            version: self.version,
            accepted: self.accepted as u32,
            seq: self.seq,
            stamp_ns: self.stamp_ns,
            command: ControlCommand { version: self.version, kind: self.kind_code, value: self.value, at: self.at },
            message: text(&self.message),
        }
    }
}

/// `controller/manifest`: what the controller runs.
#[derive(Debug, Clone, Serialize, Deserialize, JsonSchema)]
pub struct ManifestMsg {
    /// Message layout version.
    pub version: u32,
    /// When the controller started, CLOCK_MONOTONIC ns.
    pub started_ns: u64,
    /// The loop period, ns.
    pub period_ns: u64,
    /// SHA-256 of the model's files.
    pub model_sha256: String,
    /// The effective daemon config, TOML.
    pub config: String,
}

impl From<&RunManifest> for ManifestMsg {
    fn from(m: &RunManifest) -> Self {
        Self {
            version: m.version,
            started_ns: m.started_ns,
            period_ns: m.period_ns,
            model_sha256: m.model_sha256().to_string(),
            config: m.config_text().to_string(),
        }
    }
}

/// The JSON Schema of `T`, as MCAP stores it.
pub fn schema_of<T: JsonSchema>() -> Vec<u8> {
    serde_json::to_vec(&schemars::schema_for!(T)).expect("a schema serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_ticks_and_targets_survive_json_bit_for_bit_and_nan_as_null() {
        let mut s = RobotState { seq: 7, stamp_ns: 123, sim_time: 0.1 + 0.2, ..Default::default() };
        s.q = [1.0 / 3.0, -2e-300, f64::MIN_POSITIVE, 1e300, std::f64::consts::PI, -0.0];
        s.qd[2] = f64::NAN;
        let json = serde_json::to_string(&StateMsg::from(&s)).unwrap();
        assert!(json.contains("null"), "{json}");
        let back = serde_json::from_str::<StateMsg>(&json).unwrap().to_wire().unwrap();
        assert!(back.qd[2].is_nan());
        assert_eq!(back.q.map(f64::to_bits), s.q.map(f64::to_bits));
        assert_eq!((back.sim_time.to_bits(), back.seq, back.stamp_ns), (s.sim_time.to_bits(), 7, 123));

        let mut r = TickRecord { seq: 3, latent_dim: 3, obs_dim: 6, phases: 1, ..Default::default() };
        r.latent[..3].copy_from_slice(&[12.566370614359172, 0.1, -0.2]);
        r.desired[0] = f64::NAN;
        let msg = TickMsg::from(&r);
        assert_eq!((msg.latent.len(), msg.desired.len()), (3, 6));
        let back = serde_json::from_str::<TickMsg>(&serde_json::to_string(&msg).unwrap()).unwrap().to_wire().unwrap();
        assert_eq!(back.latent.map(f64::to_bits), r.latent.map(f64::to_bits));
        assert!(back.desired[0].is_nan());

        let bad = TargetMsg { q: vec![0.0; 5], ..TargetMsg::from(&PdTarget::default()) };
        assert_eq!(bad.to_wire().unwrap_err().to_string(), "target.q has 5 entries, expected 6");
    }

    #[test]
    fn schemas_name_the_fields() {
        let s: serde_json::Value = serde_json::from_slice(&schema_of::<TickMsg>()).unwrap();
        assert_eq!(s["type"], "object");
        assert!(s["properties"]["latent"].is_object() && s["properties"]["stage_ns"].is_object(), "{s}");
    }
}
