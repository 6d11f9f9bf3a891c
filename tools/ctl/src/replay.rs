//! Deterministic replay: the recorded states, at the ticks that used them, through a controller
//! rebuilt from the recorded manifest, compared target by target with what was sent.
//!
//! The tick is a pure function of the state it reads, the state's age, the loop period, the
//! params in force and the controller's own history, so a run replays bit for bit, lockstep
//! or real time, as long as the recording has every state a tick used and starts at the
//! controller's first tick. What the tick record cannot carry (a SIGHUP reload of gains, lag
//! and limits) ends the comparison at the tick it happened, with the reason in the report.
//!
//! A what-if (`model` or `gain`) feeds the same recorded states through another controller. The
//! robot's states stay those of the recorded run: the report says how differently the other
//! controller would have commanded that very trajectory, not how a new run would have gone.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use ipc_types::{Lifecycle, PdTarget, RobotState, tick_flags};
use isochron_control::controller::Controller;
use isochron_control::policy::TickParams;
use isochron_runtime::config::DaemonConfig;
use isochron_runtime::{Step, Update};
use serde::Serialize;

use isochron_record::Recording;

/// What to replay through.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Another model directory (a what-if).
    pub model: Option<PathBuf>,
    /// Another full feedback gain g, 1/s, held for the whole run (a what-if).
    pub gain: Option<f64>,
}

impl ReplayOptions {
    /// Replays through something other than what was recorded.
    pub fn is_what_if(&self) -> bool {
        self.model.is_some() || self.gain.is_some()
    }
}

/// How the replayed targets compare with the recorded ones.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// The model directory replayed through.
    pub model: String,
    /// Replaying through another model or gain.
    pub what_if: bool,
    /// Ticks in the recording, and ticks replayed.
    pub ticks_recorded: usize,
    /// Ticks replayed (all of them unless `stopped`).
    pub ticks_replayed: usize,
    /// Recorded targets compared with the replay's.
    pub targets_compared: usize,
    /// Of those, equal in every bit of every q and q̇.
    pub bit_exact: usize,
    /// Of those, within 1e-9 rad (rad/s) in every joint.
    pub within_1e9: usize,
    /// Ticks where one sent a target and the other did not.
    pub send_mismatches: usize,
    /// Ticks whose fault bits differ.
    pub fault_mismatches: usize,
    /// Largest joint-position difference, rad, and the RMS over all joints and targets.
    pub max_q_diff_rad: f64,
    /// RMS joint-position difference, rad.
    pub rms_q_diff_rad: f64,
    /// Largest distance between the tool positions the two targets put the robot at, m.
    pub max_tool_diff_m: f64,
    /// RMS of that distance, m.
    pub rms_tool_diff_m: f64,
    /// Sent targets whose record was lost (compared with the tick record's copy instead).
    pub targets_from_tick_records: usize,
    /// Why the replay stopped before the last tick, if it did.
    pub stopped: Option<String>,
    /// Updates the replay's controller refused (a calibration asked while one ran, as the
    /// daemon's did; or a what-if's policy without feedback).
    pub updates_refused: usize,
    /// The first refusal: its tick and why.
    pub first_refusal: Option<String>,
}

impl ReplayReport {
    /// Every compared target matched bit for bit, and every tick was replayed.
    pub fn all_bit_exact(&self) -> bool {
        self.stopped.is_none() && self.compared_bit_exact()
    }

    /// Every target compared was bit for bit the recorded one, and every tick sent and faulted
    /// as recorded (the replay may have stopped early: see `stopped`).
    pub fn compared_bit_exact(&self) -> bool {
        self.targets_compared > 0
            && self.bit_exact == self.targets_compared
            && self.send_mismatches == 0
            && self.fault_mismatches == 0
    }

    /// For the terminal.
    pub fn text(&self) -> String {
        let pct =
            |n: usize| if self.targets_compared > 0 { 100.0 * n as f64 / self.targets_compared as f64 } else { 0.0 };
        let mut s = format!(
            "replay{} through {}: {} of {} ticks, {} targets compared\n  bit for bit: {} ({:.2} %)\n  within 1e-9 rad: {} ({:.2} %)\n  sent/held mismatches {}, fault mismatches {}\n  joint difference: max {:.3e} rad, RMS {:.3e} rad; tool position difference: max {:.2} mm, RMS {:.2} mm",
            if self.what_if { " (what-if)" } else { "" },
            self.model,
            self.ticks_replayed,
            self.ticks_recorded,
            self.targets_compared,
            self.bit_exact,
            pct(self.bit_exact),
            self.within_1e9,
            pct(self.within_1e9),
            self.send_mismatches,
            self.fault_mismatches,
            self.max_q_diff_rad,
            self.rms_q_diff_rad,
            self.max_tool_diff_m * 1e3,
            self.rms_tool_diff_m * 1e3,
        );
        if self.targets_from_tick_records > 0 {
            s += &format!(
                "\n  {} targets were not in the recording; compared with their tick records' copies",
                self.targets_from_tick_records
            );
        }
        if let Some(why) = &self.stopped {
            s += &format!("\n  stopped early: {why}");
        }
        if let Some(first) = &self.first_refusal {
            s += &format!(
                "\n  {} updates refused by the replay's controller, the first at {first}",
                self.updates_refused
            );
        }
        s
    }
}

/// The recorded controller, rebuilt from the recording's manifest (and `opts`).
fn rebuild(rec: &Recording, opts: &ReplayOptions) -> Result<(Controller, DaemonConfig, u64)> {
    let Some(manifest) = rec.manifests().first() else {
        bail!(
            "the recording has no controller manifest (record before starting isochrond, as `isochronctl demo` does)"
        );
    };
    let m = &manifest.msg;
    let mut cfg: DaemonConfig =
        toml::from_str(m.config_text()).context("the recording's manifest holds an unreadable daemon config")?;
    // The loop thread's scheduling is not the tick's business, and may name CPUs this machine lacks.
    cfg.realtime = Default::default();
    if let Some(model) = &opts.model {
        cfg.model = model.clone();
    }
    if let Some(g) = opts.gain {
        cfg.feedback.gain = g;
    }
    cfg.validate().context("the recording's daemon config")?;
    if opts.model.is_none() {
        let now = cfg.model_sha256()?;
        if now != m.model_sha256() {
            bail!(
                "the model in {} changed since the recording (SHA-256 {} then, {} now); pass --model to replay \
                 through it as a what-if",
                cfg.model.display(),
                m.model_sha256(),
                now
            );
        }
    }
    if cfg.period_ns() != m.period_ns {
        bail!("the manifest's period {} ns does not match its config's rate {} Hz", m.period_ns, cfg.rate_hz);
    }
    let (controller, _card) = cfg.build_controller()?;
    Ok((controller, cfg, m.period_ns))
}

fn tool_distance(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let p = |q: &[f64; 6]| ur5e::tool_pose(&ur5e::JointVec::from(*q)).translation.vector;
    (p(a) - p(b)).norm()
}

/// Replays `rec` through its own controller (or the what-if of `opts`).
pub fn replay(rec: &Recording, opts: &ReplayOptions) -> Result<ReplayReport> {
    let Some(first) = rec.ticks().first() else { bail!("the recording has no tick records") };
    if first.msg.seq != 1 {
        bail!(
            "the recording starts at tick {} of the controller: its state before that is not recorded (start the \
             recorder before isochrond, as `isochronctl demo` does)",
            first.msg.seq
        );
    }
    let (controller, cfg, period_ns) = rebuild(rec, opts)?;
    let mut step = Step { controller, params: cfg.initial_params() };
    let mut report = ReplayReport {
        model: cfg.model.display().to_string(),
        what_if: opts.is_what_if(),
        ticks_recorded: rec.ticks().len(),
        ..Default::default()
    };
    let states: HashMap<u64, &RobotState> = rec.states().iter().map(|s| (s.msg.seq, &s.msg)).collect();
    let targets: HashMap<u64, &PdTarget> = rec.targets().iter().map(|t| (t.msg.seq, &t.msg)).collect();
    let dt = period_ns as f64 * 1e-9;
    let (mut sum_q2, mut n_q, mut sum_tool2) = (0.0, 0usize, 0.0);
    let mut expected_seq = 1;
    for logged in rec.ticks() {
        let r = &logged.msg;
        if r.seq != expected_seq {
            report.stopped = Some(format!("tick {expected_seq} is not in the recording (lost), the next is {}", r.seq));
            break;
        }
        expected_seq += 1;
        if r.flags & tick_flags::RELOADED != 0 {
            report.stopped = Some(format!(
                "the daemon reloaded its gains, lag or limits (SIGHUP) before tick {}, which a replay cannot redo",
                r.seq
            ));
            break;
        }
        let state = if r.flags & tick_flags::HAS_STATE != 0 {
            match states.get(&r.state_seq) {
                Some(s) => Some(**s),
                None => {
                    report.stopped =
                        Some(format!("state {} (used by tick {}) is not in the recording", r.state_seq, r.seq));
                    break;
                }
            }
        } else {
            None
        };
        // What the daemon applied before this tick, redone through the same updates: the
        // recorded settings, the gain where it changed, a calibration where one was asked for.
        let params = TickParams { speed: r.speed, scale: r.scale, feedback: r.flags & tick_flags::FEEDBACK_ON != 0 };
        let mut updates = vec![Update::Params(params)];
        let gain_now = step.controller.policy().feedback().map(|f| f.status().gain);
        if opts.gain.is_none() && gain_now.is_some_and(|g| g != r.gain) {
            updates.push(Update::Gain(r.gain));
        }
        if r.flags & tick_flags::CALIBRATE != 0 {
            updates.push(Update::Calibrate);
        }
        // A start or a hold: the recorded tick held, or ran, where the replay's controller
        // would not. A start is decided on the tick's state, as it was in the daemon.
        let held = r.flags & tick_flags::HOLDING != 0;
        match (held, step.controller.lifecycle()) {
            (true, Lifecycle::Running) => updates.push(Update::Hold),
            (false, Lifecycle::Holding) => updates.push(Update::Start),
            _ => {}
        }
        for u in updates {
            if let Some(why) = step.apply(u).refused {
                report.updates_refused += 1;
                report.first_refusal.get_or_insert_with(|| format!("tick {}: {why}", r.seq));
            }
        }
        let age_s = if state.is_some() { r.state_age_ns as f64 * 1e-9 } else { u64::MAX as f64 * 1e-9 };
        let out = step.tick(state.as_ref(), age_s, dt);
        report.ticks_replayed += 1;
        let sent = r.flags & tick_flags::SENT != 0;
        if out.faults != r.faults {
            report.fault_mismatches += 1;
        }
        if out.send != sent {
            report.send_mismatches += 1;
            continue;
        }
        if !sent {
            continue;
        }
        let (q, qd) = match targets.get(&r.target_seq) {
            Some(t) => (t.q, t.qd),
            None => {
                report.targets_from_tick_records += 1;
                (r.target_q, r.target_qd)
            }
        };
        report.targets_compared += 1;
        let pairs = || out.q.iter().zip(&q).chain(out.qd.iter().zip(&qd));
        if pairs().all(|(a, b)| a.to_bits() == b.to_bits()) {
            report.bit_exact += 1;
        }
        if pairs().all(|(a, b)| (a - b).abs() <= 1e-9) {
            report.within_1e9 += 1;
        }
        for (a, b) in out.q.iter().zip(&q) {
            let d = (a - b).abs();
            report.max_q_diff_rad = report.max_q_diff_rad.max(d);
            sum_q2 += d * d;
            n_q += 1;
        }
        let tool = tool_distance(&out.q, &q);
        report.max_tool_diff_m = report.max_tool_diff_m.max(tool);
        sum_tool2 += tool * tool;
    }
    if n_q > 0 {
        report.rms_q_diff_rad = (sum_q2 / n_q as f64).sqrt();
        report.rms_tool_diff_m = (sum_tool2 / report.targets_compared as f64).sqrt();
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::TickRecord;
    use isochron_record::reader::Logged;

    fn ticks(from: u64) -> Recording {
        let tick = |seq| Logged { log_time: 0, publish_time: 0, msg: TickRecord { seq, ..Default::default() } };
        let mut r = Recording::default();
        r.push(tick(from));
        r.push(tick(from + 1));
        r
    }

    #[test]
    fn a_recording_from_mid_run_or_without_a_manifest_is_refused_with_the_fix() {
        let err = replay(&ticks(5), &ReplayOptions::default()).unwrap_err().to_string();
        assert!(err.contains("starts at tick 5") && err.contains("start the recorder before isochrond"), "{err}");
        let err = replay(&ticks(1), &ReplayOptions::default()).unwrap_err().to_string();
        assert!(err.contains("no controller manifest"), "{err}");
        let err = replay(&Recording::default(), &ReplayOptions::default()).unwrap_err().to_string();
        assert!(err.contains("no tick records"), "{err}");
    }

    #[test]
    fn a_replay_that_matched_until_it_stopped_is_not_a_mismatch() {
        let full = ReplayReport { targets_compared: 601, bit_exact: 601, ..Default::default() };
        assert!(full.all_bit_exact() && full.compared_bit_exact());
        let stopped = ReplayReport { stopped: Some("a SIGHUP reload".into()), ..full.clone() };
        assert!(!stopped.all_bit_exact() && stopped.compared_bit_exact());
        let differs = ReplayReport { bit_exact: 600, ..stopped };
        assert!(!differs.compared_bit_exact());
    }
}
