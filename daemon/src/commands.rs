//! The operator's commands: validate one, decide what it does, and say so in the reply. Pure
//! decisions: the caller carries out the [`Action`] (an update for the loop, a command for the
//! simulator) and reports back with [`Commands::carried_out`], so a reply never claims what
//! did not happen.

use ipc_types::{ControlCommand, ControlKind, Lifecycle, PolicyKind, SimCommand, SimCommandKind, Telemetry};

use super::Update;
use isochron_control::feedback::GAIN_RANGE;
use isochron_control::policy::TickParams;

/// Accepted range of the phase-speed factor.
pub const SPEED: (f64, f64) = (0.1, 2.0);
/// Accepted range of the motion scale.
pub const SCALE: (f64, f64) = (0.2, 1.5);
/// Accepted range of a control cut's duration, s.
pub const ANOMALY_S: (f64, f64) = (0.0, 60.0);
/// Accepted range of the force noise σ, N.
pub const NOISE_N: (f64, f64) = (0.0, 500.0);
/// Resampling rate of forwarded force noise, Hz.
const NOISE_RATE_HZ: f64 = 50.0;

/// What an accepted command asks the caller to do.
#[derive(Debug, Clone)]
pub enum Action {
    /// Nothing beyond the reply.
    Reply,
    /// Hand this to the loop.
    Loop(Update),
    /// Forward this to the simulator.
    Sim(SimCommand),
}

/// The decision on one command.
#[derive(Debug, Clone)]
pub struct Decision {
    /// What to do; `None`: refused.
    pub action: Option<Action>,
    /// What was done once the action succeeds, or why it was refused.
    pub message: String,
}

impl Decision {
    fn refuse(message: String) -> Self {
        Self { action: None, message }
    }

    fn accept(action: Action, message: String) -> Self {
        Self { action: Some(action), message }
    }
}

/// The command side's view of the controller: the settings it changes and the loop's latest
/// snapshot.
#[derive(Debug, Clone)]
pub struct Commands {
    /// Speed, scale and feedback as the loop now uses them.
    pub params: TickParams,
    /// The running policy.
    pub policy: PolicyKind,
    /// The loop's latest snapshot (it sends one after every change it applies, and at 10 Hz
    /// while holding).
    pub telemetry: Telemetry,
    /// `[lifecycle] max_start_distance_rad`: how near a start pose the robot must be.
    pub max_start_distance_rad: f64,
}

fn within(v: f64, (lo, hi): (f64, f64)) -> bool {
    v.is_finite() && v >= lo && v <= hi
}

/// A value as a reply shows it: as written where that is short, else in exponent form (1e308
/// written out is 309 digits).
fn shown(v: f64) -> String {
    let plain = format!("{v}");
    if plain.len() <= 16 { plain } else { format!("{v:e}") }
}

/// The refusal of `v`, a `what` outside `[lo, hi]`.
fn out_of(what: &str, v: f64, (lo, hi): (f64, f64)) -> Decision {
    Decision::refuse(format!("refused: {what} {} is outside [{lo}, {hi}]; give a value within it", shown(v)))
}

impl Commands {
    /// The command side of a loop starting with `params` and `policy`, whose starts accept a
    /// robot within `max_start_distance_rad` of a start pose.
    pub fn new(params: TickParams, policy: PolicyKind, max_start_distance_rad: f64) -> Self {
        Self { params, policy, telemetry: Telemetry::default(), max_start_distance_rad }
    }

    /// Validates `cmd` and decides what it does. Changes nothing: see [`Self::carried_out`].
    pub fn decide(&self, cmd: &ControlCommand) -> Decision {
        if cmd.version != ipc_types::VERSION {
            return Decision::refuse(format!(
                "refused: message version {} is not this isochrond's {}: use the isochronctl (or client) of the \
                 daemon's build",
                cmd.version,
                ipc_types::VERSION
            ));
        }
        let v = cmd.value;
        let params = |p: TickParams, what: String| Decision::accept(Action::Loop(Update::Params(p)), what);
        let kind = match cmd.kind() {
            Ok(k) => k,
            Err(e) => {
                return Decision::refuse(format!(
                    "refused: {e}: this isochrond does not know the command (a client of a newer build?)"
                ));
            }
        };
        match kind {
            ControlKind::Status => Decision::accept(Action::Reply, "status".into()),
            ControlKind::Anomaly => {
                if !within(v, ANOMALY_S) {
                    return out_of("anomaly duration (s)", v, ANOMALY_S);
                }
                if !(cmd.at.is_finite() && cmd.at >= 0.0) {
                    return Decision::refuse(format!(
                        "refused: anomaly start time {} s is not a time: give the simulated time, 0 or more (0: now)",
                        shown(cmd.at)
                    ));
                }
                let c = SimCommand::new(SimCommandKind::ControlCut, [v, cmd.at, 0.0, 0.0]);
                Decision::accept(Action::Sim(c), format!("control cut of {} s", shown(v)))
            }
            ControlKind::ForceNoise => {
                if !within(v, NOISE_N) {
                    return out_of("force noise σ (N)", v, NOISE_N);
                }
                let c = SimCommand::new(SimCommandKind::ForceNoise, [v, NOISE_RATE_HZ, 0.0, 0.0]);
                Decision::accept(Action::Sim(c), format!("force noise σ = {} N", shown(v)))
            }
            ControlKind::SlowMotion => {
                if !within(v, SPEED) {
                    return out_of("speed factor", v, SPEED);
                }
                params(TickParams { speed: v, ..self.params }, format!("speed factor {}", shown(v)))
            }
            ControlKind::Reshape => {
                if !within(v, SCALE) {
                    return out_of("scale", v, SCALE);
                }
                params(TickParams { scale: v, ..self.params }, format!("scale {}", shown(v)))
            }
            ControlKind::Feedback => {
                if v != 0.0 && v != 1.0 {
                    return Decision::refuse(format!(
                        "refused: feedback takes 1 (on) or 0 (off), not {}: isochronctl feedback on|off",
                        shown(v)
                    ));
                }
                let on = v == 1.0;
                params(
                    TickParams { feedback: on, ..self.params },
                    format!("feedback {}", if on { "on" } else { "off" }),
                )
            }
            ControlKind::FeedbackGain | ControlKind::FeedbackOn => self.decide_gain(kind, v),
            ControlKind::Start => self.decide_start(),
            ControlKind::Hold => {
                Decision::accept(Action::Loop(Update::Hold), "hold: the robot comes to rest where it is".into())
            }
            ControlKind::Calibrate => self.decide_calibrate(),
        }
    }

    /// A new feedback gain, alone or with the feedback switched on.
    fn decide_gain(&self, kind: ControlKind, v: f64) -> Decision {
        if !within(v, GAIN_RANGE) {
            return out_of("feedback gain (1/s)", v, GAIN_RANGE);
        }
        if !self.policy.has_feedback() {
            return Decision::refuse(format!(
                "refused: the {} policy has no feedback gain; the phase_amplitude policy has (policy in \
                 the daemon config, or isochrond --policy)",
                self.policy
            ));
        }
        // The loop rescales the configured gains (uniform or scaled) and keeps φ_ff and
        // the schedule.
        if kind == ControlKind::FeedbackOn {
            let params = TickParams { feedback: true, ..self.params };
            return Decision::accept(
                Action::Loop(Update::FeedbackOn { params, gain: v }),
                format!("feedback on, gain {} 1/s (shape and φ_ff kept)", shown(v)),
            );
        }
        Decision::accept(Action::Loop(Update::Gain(v)), format!("feedback gain {} 1/s (shape and φ_ff kept)", shown(v)))
    }

    /// A calibration of the lag: only of a running motion, and one at a time.
    fn decide_calibrate(&self) -> Decision {
        if self.telemetry.lifecycle() == Ok(Lifecycle::Holding) {
            return Decision::refuse(
                "refused: the controller is holding; a calibration needs the motion (isochronctl start)".into(),
            );
        }
        if !self.policy.has_feedback() {
            return Decision::refuse(format!(
                "refused: the {} policy has no feedback to calibrate; the phase_amplitude policy has",
                self.policy
            ));
        }
        if self.telemetry.calibration() == Ok(ipc_types::CalibrationStatus::Running) {
            return Decision::refuse(
                "refused: a calibration is already running; `isochronctl status` shows its progress".into(),
            );
        }
        Decision::accept(Action::Loop(Update::Calibrate), "calibration (feedback held off for the window)".into())
    }

    /// A start: refused while running, with no robot state, while the robot reports a stop,
    /// or with the robot too far from the start pose.
    fn decide_start(&self) -> Decision {
        if self.telemetry.lifecycle() == Ok(Lifecycle::Running) {
            return Decision::refuse("refused: the motion is already running (`isochronctl hold` stops it)".into());
        }
        let d = self.telemetry.start_distance_rad;
        if self.telemetry.ticks == 0 || d < 0.0 {
            return Decision::refuse(
                "refused: no robot state yet: start the robot (or ur5e-sim, or the RTDE bridge) first".into(),
            );
        }
        if self.telemetry.faults & ipc_types::fault::ROBOT_STOPPED != 0 {
            return Decision::refuse(
                "refused: the robot reports a stop (protective or emergency stop, or not running its program): \
                 clear it first"
                    .into(),
            );
        }
        let max = self.max_start_distance_rad;
        if d > max {
            let joint = self.telemetry.start_joint as usize;
            let name = ur5e::UR5E.joints.get(joint).map(|j| j.name).unwrap_or("unknown");
            return Decision::refuse(format!(
                "refused: joint {joint} ({name}) is {d:.3} rad from the start pose, or from where a hold left the \
                 robot (lifecycle.max_start_distance_rad = {max} rad): move the robot there first (by hand, the \
                 teach pendant, or ur5e-sim's start), or raise max_start_distance_rad"
            ));
        }
        Decision::accept(Action::Loop(Update::Start), "start: the motion starts from where the robot is".into())
    }

    /// Records that `action` was carried out, so that the next decision and the reply's
    /// snapshot show it before the loop's next telemetry does.
    pub fn carried_out(&mut self, action: &Action) {
        match action {
            Action::Loop(Update::Params(p)) => self.params = *p,
            Action::Loop(Update::Gain(g)) => self.telemetry.feedback_gain = *g,
            Action::Loop(Update::FeedbackOn { params, gain }) => {
                self.params = *params;
                self.telemetry.feedback_gain = *gain;
            }
            Action::Loop(Update::Calibrate) => {
                self.telemetry.calibration = ipc_types::CalibrationStatus::Running.into()
            }
            // Start and hold: the loop's next snapshot tells (it decides a start on its state).
            _ => {}
        }
    }

    /// The snapshot a reply carries: the loop's latest, with the settings as now decided.
    pub fn snapshot(&self) -> Telemetry {
        Telemetry {
            speed: self.params.speed,
            scale: self.params.scale,
            feedback_on: self.params.feedback as u32,
            ..self.telemetry
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn commands(policy: PolicyKind) -> Commands {
        let mut c = Commands::new(TickParams { speed: 1.0, scale: 1.0, feedback: true }, policy, 0.2);
        c.telemetry.lifecycle = Lifecycle::Running.into();
        c
    }

    #[test]
    fn values_outside_their_range_are_refused_with_the_range() {
        let c = commands(PolicyKind::PhaseAmplitude);
        for (kind, v, range) in [
            (ControlKind::SlowMotion, 3.0, "[0.1, 2]"),
            (ControlKind::Reshape, f64::NAN, "[0.2, 1.5]"),
            (ControlKind::FeedbackGain, -1.0, "[0, 100]"),
            (ControlKind::Anomaly, 61.0, "[0, 60]"),
            (ControlKind::ForceNoise, 1e4, "[0, 500]"),
        ] {
            let d = c.decide(&ControlCommand::new(kind, v));
            assert!(d.action.is_none() && d.message.contains(range), "{kind:?}: {}", d.message);
        }
        let d = c.decide(&ControlCommand { kind: 42, ..ControlCommand::new(ControlKind::Status, 0.0) });
        assert!(d.message.starts_with("refused: unknown ControlKind 42: "), "{}", d.message);
        let d = c.decide(&ControlCommand { version: 1, ..ControlCommand::new(ControlKind::Status, 0.0) });
        assert!(d.action.is_none() && d.message.contains("version 1"), "{}", d.message);
    }

    #[test]
    fn an_accepted_change_shows_in_the_snapshot_only_once_carried_out() {
        let mut c = commands(PolicyKind::PhaseAmplitude);
        let d = c.decide(&ControlCommand::new(ControlKind::SlowMotion, 0.5));
        let Some(Action::Loop(Update::Params(p))) = &d.action else { panic!("{d:?}") };
        assert_eq!((p.speed, p.scale, p.feedback), (0.5, 1.0, true));
        assert_eq!(c.snapshot().speed, 1.0, "not carried out yet");
        c.carried_out(d.action.as_ref().unwrap());
        assert_eq!(c.snapshot().speed, 0.5);
        // The next change starts from the carried-out settings.
        let d = c.decide(&ControlCommand::new(ControlKind::Feedback, 0.0));
        let Some(Action::Loop(Update::Params(p))) = d.action else { panic!() };
        assert_eq!((p.speed, p.feedback), (0.5, false));
    }

    #[test]
    fn feedback_on_with_a_gain_is_all_or_nothing() {
        let mut c =
            Commands::new(TickParams { speed: 1.0, scale: 1.0, feedback: false }, PolicyKind::PhaseAmplitude, 0.2);
        for bad in [-1.0, f64::INFINITY, f64::NAN, 101.0] {
            let d = c.decide(&ControlCommand::new(ControlKind::FeedbackOn, bad));
            assert!(d.action.is_none() && d.message.contains("[0, 100]"), "{bad}: {}", d.message);
        }
        assert_eq!(c.snapshot().feedback_on, 0, "a refused gain leaves the feedback off");
        let d = c.decide(&ControlCommand::new(ControlKind::FeedbackOn, 2.5));
        let Some(Action::Loop(Update::FeedbackOn { params, gain })) = &d.action else { panic!("{d:?}") };
        assert_eq!((params.feedback, params.speed, *gain), (true, 1.0, 2.5));
        c.carried_out(d.action.as_ref().unwrap());
        let t = c.snapshot();
        assert_eq!((t.feedback_on, t.feedback_gain), (1, 2.5));
    }

    #[test]
    fn the_dmp_refuses_feedback_commands_and_a_running_calibration_refuses_another() {
        let c = commands(PolicyKind::Dmp);
        for kind in [ControlKind::FeedbackGain, ControlKind::FeedbackOn, ControlKind::Calibrate] {
            let d = c.decide(&ControlCommand::new(kind, 1.0));
            assert!(d.action.is_none() && d.message.contains("dmp policy has no feedback"), "{}", d.message);
        }
        let mut c = commands(PolicyKind::PhaseAmplitude);
        let d = c.decide(&ControlCommand::new(ControlKind::Calibrate, 0.0));
        c.carried_out(d.action.as_ref().unwrap());
        let again = c.decide(&ControlCommand::new(ControlKind::Calibrate, 0.0));
        assert!(again.action.is_none() && again.message.contains("already running"), "{}", again.message);
    }

    #[test]
    fn a_start_needs_a_robot_state_near_a_start_pose_and_a_hold_is_always_accepted() {
        let mut c =
            Commands::new(TickParams { speed: 1.0, scale: 1.0, feedback: true }, PolicyKind::PhaseAmplitude, 0.2);
        c.telemetry.lifecycle = Lifecycle::Holding.into();
        c.telemetry.start_distance_rad = -1.0;
        let start = ControlCommand::new(ControlKind::Start, 0.0);
        let d = c.decide(&start);
        assert!(d.action.is_none() && d.message.contains("no robot state yet"), "{}", d.message);
        c.telemetry.ticks = 10;
        c.telemetry.start_distance_rad = 0.35;
        c.telemetry.start_joint = 2;
        let d = c.decide(&start);
        assert!(
            d.action.is_none() && d.message.contains("joint 2 (elbow) is 0.350 rad from the start pose"),
            "{}",
            d.message
        );
        assert!(d.message.contains("max_start_distance_rad = 0.2 rad") && d.message.contains("move the robot"));
        let d = c.decide(&ControlCommand::new(ControlKind::Calibrate, 0.0));
        assert!(d.action.is_none() && d.message.contains("holding"), "{}", d.message);
        c.telemetry.start_distance_rad = 0.05;
        c.telemetry.faults = ipc_types::fault::ROBOT_STOPPED;
        let d = c.decide(&start);
        assert!(d.action.is_none() && d.message.contains("reports a stop"), "{}", d.message);
        c.telemetry.faults = 0;
        let d = c.decide(&start);
        assert!(matches!(d.action, Some(Action::Loop(Update::Start))), "{}", d.message);
        c.carried_out(d.action.as_ref().unwrap());
        assert_eq!(c.snapshot().lifecycle, u32::from(Lifecycle::Holding), "until the loop says it runs");
        c.telemetry.lifecycle = Lifecycle::Running.into();
        let again = c.decide(&start);
        assert!(again.action.is_none() && again.message.contains("already running"), "{}", again.message);
        for _ in 0..2 {
            let d = c.decide(&ControlCommand::new(ControlKind::Hold, 0.0));
            assert!(matches!(d.action, Some(Action::Loop(Update::Hold))), "{}", d.message);
        }
    }

    /// Every command kind, with the extreme values a client can send, in every state the
    /// controller can be in: each reply is whole (fits a reply's text) and a 1e308 is not
    /// written out in 309 digits.
    #[test]
    fn every_reply_fits_whole() {
        let values = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN,
            -f64::MIN_POSITIVE,
            -0.0,
            0.0,
            1.0,
            0.1234567890123456,
            -1e-300,
        ];
        let mut longest = String::new();
        let mut replies = 0;
        for policy in PolicyKind::ALL {
            for lifecycle in Lifecycle::ALL {
                for (ticks, distance, joint) in [(0, -1.0, 0), (10, 0.05, 0), (10, 0.999, 5), (10, 0.999, u32::MAX)] {
                    for (faults, calibration) in [(0, 0), (ipc_types::fault::ROBOT_STOPPED, 1), (0, 3)] {
                        let mut c = Commands::new(TickParams::default(), *policy, 0.2);
                        c.telemetry = Telemetry {
                            lifecycle: (*lifecycle).into(),
                            ticks,
                            start_distance_rad: distance,
                            start_joint: joint,
                            faults,
                            calibration,
                            ..Telemetry::default()
                        };
                        let kinds = ControlKind::ALL.iter().map(|k| u32::from(*k)).chain([0, 42, u32::MAX]);
                        for kind in kinds {
                            for (v, at) in values.iter().flat_map(|v| values.iter().map(move |a| (*v, *a))) {
                                for version in [ipc_types::VERSION, 0, u32::MAX] {
                                    let cmd = ControlCommand { version, kind, value: v, at };
                                    let m = c.decide(&cmd).message;
                                    replies += 1;
                                    if m.len() > longest.len() {
                                        longest = m;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        println!("{replies} replies, the longest {} bytes: {longest}", longest.len());
        assert!(longest.len() <= ipc_types::TEXT_LEN, "{} bytes: {longest}", longest.len());
        assert_eq!(ipc_types::text_str(&ipc_types::text(&longest)), longest, "whole through the wire's text");
        let d = commands(PolicyKind::PhaseAmplitude).decide(&ControlCommand::new(ControlKind::SlowMotion, 1e308));
        assert!(d.message.contains("1e308 is outside [0.1, 2]"), "{}", d.message);
    }

    #[test]
    fn simulator_commands_carry_their_arguments() {
        let c = commands(PolicyKind::PhaseAmplitude);
        let d = c.decide(&ControlCommand { at: 12.5, ..ControlCommand::new(ControlKind::Anomaly, 2.0) });
        let Some(Action::Sim(s)) = d.action else { panic!("{d:?}") };
        assert_eq!((s.kind(), s.value), (Ok(SimCommandKind::ControlCut), [2.0, 12.5, 0.0, 0.0]));
        let d = c.decide(&ControlCommand { at: -1.0, ..ControlCommand::new(ControlKind::Anomaly, 2.0) });
        assert!(d.action.is_none(), "{}", d.message);
    }
}
