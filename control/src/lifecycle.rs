//! The controller's state, one state machine per concern, each transition a named method:
//!
//! - [`Motion`]: the lifecycle (running, holding, a start asked for) and the hold's stop;
//! - [`PolicySync`]: how the policy stands to the robot (in step, paused, lost, never run);
//! - [`Pace`]: the speed ramp after the robot was brought to rest.
//!
//! The controller ([`crate::controller::Controller`]) decides when a transition happens; what
//! each state allows and becomes is here, free of the tick, and tested on its own.

use ipc_types::Lifecycle;
use ur5e::DOF;

/// A hold's stop: the joints and speeds of its first held tick, decelerated to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Stop {
    q0: [f64; DOF],
    qd0: [f64; DOF],
    /// Seconds since the hold began.
    t: f64,
}

impl Stop {
    /// A stop from the joints `q0` moving at `qd0`.
    pub(crate) fn from(q0: [f64; DOF], qd0: [f64; DOF]) -> Self {
        Self { q0, qd0, t: 0.0 }
    }

    /// The target `t` s into a stop of `span` s: q0 + qd0 (t − t²/2T), q̇0 (1 − t/T).
    pub(crate) fn at(&self, span: f64) -> ([f64; DOF], [f64; DOF]) {
        let t = self.t.min(span);
        let (travel, speed) = if span > 0.0 { (t - t * t / (2.0 * span), 1.0 - t / span) } else { (0.0, 0.0) };
        let mut q = self.q0;
        let mut qd = [0.0; DOF];
        for i in 0..DOF {
            q[i] += self.qd0[i] * travel;
            qd[i] = self.qd0[i] * speed;
        }
        (q, qd)
    }

    /// Where it comes to rest after `span` s.
    pub(crate) fn rest(&self, span: f64) -> [f64; DOF] {
        Self { t: span, ..*self }.at(span).0
    }
}

/// Where a start is accepted besides the start pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Rest {
    /// Nowhere else: the controller came up holding, so nothing it did brought the robot there.
    StartPoseOnly,
    /// The hold was asked of a running motion: where its stop comes to rest (the controller
    /// brought the robot there), known on its first held tick.
    WhereTheStopEnds,
    /// That pose.
    At([f64; DOF]),
}

/// A hold in progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Hold {
    /// The stop, from the first held tick with a state.
    pub(crate) stop: Option<Stop>,
    /// Where a start is accepted besides the start pose.
    pub(crate) rest: Rest,
}

impl Hold {
    /// The hold of a controller that comes up holding.
    const AT_START_UP: Hold = Hold { stop: None, rest: Rest::StartPoseOnly };

    /// The hold's target on a tick `dt` s long with the robot at `q` moving at `qd` (speeds
    /// bounded already): the stop over `span` s, begun on the first held tick.
    pub(crate) fn tick(&mut self, q: [f64; DOF], qd: [f64; DOF], span: f64, dt: f64) -> ([f64; DOF], [f64; DOF]) {
        let stop = *self.stop.get_or_insert(Stop::from(q, qd));
        if self.rest == Rest::WhereTheStopEnds {
            self.rest = Rest::At(stop.rest(span));
        }
        let target = stop.at(span);
        if let Some(st) = self.stop.as_mut() {
            st.t += dt;
        }
        target
    }

    /// The pose besides the start pose that a start accepts, once known.
    pub(crate) fn rest_pose(&self) -> Option<&[f64; DOF]> {
        match &self.rest {
            Rest::At(q) => Some(q),
            Rest::StartPoseOnly | Rest::WhereTheStopEnds => None,
        }
    }
}

/// The lifecycle of the motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Motion {
    /// Following the policy.
    Running,
    /// Holding the robot where it is.
    Holding(Hold),
    /// Holding, and a start asked for: decided against the start pose on the next good state.
    StartAsked(Hold),
}

impl Motion {
    /// How a controller comes up: holding, with a start asked for when `initial` is running
    /// (it starts on the first good state near the start pose).
    pub(crate) fn at_start_up(initial: Lifecycle) -> Self {
        match initial {
            Lifecycle::Running => Self::StartAsked(Hold::AT_START_UP),
            Lifecycle::Holding => Self::Holding(Hold::AT_START_UP),
        }
    }

    /// The lifecycle telemetry shows: a start asked for is still a hold.
    pub(crate) fn lifecycle(&self) -> Lifecycle {
        match self {
            Self::Running => Lifecycle::Running,
            Self::Holding(_) | Self::StartAsked(_) => Lifecycle::Holding,
        }
    }

    /// Following the policy.
    pub(crate) fn is_running(&self) -> bool {
        matches!(self, Self::Running)
    }

    /// The hold in progress, if any.
    pub(crate) fn hold_mut(&mut self) -> Option<&mut Hold> {
        match self {
            Self::Running => None,
            Self::Holding(h) | Self::StartAsked(h) => Some(h),
        }
    }

    /// The hold in progress, if any.
    pub(crate) fn hold(&self) -> Option<&Hold> {
        match self {
            Self::Running => None,
            Self::Holding(h) | Self::StartAsked(h) => Some(h),
        }
    }

    /// An operator's start: asked for while holding (asking twice is asking once); refused
    /// while running.
    pub(crate) fn ask_start(self) -> Result<Self, &'static str> {
        match self {
            Self::Running => Err("the motion is already running"),
            Self::Holding(h) | Self::StartAsked(h) => Ok(Self::StartAsked(h)),
        }
    }

    /// An operator's hold: a running motion stops where it is, and where the stop ends becomes
    /// a pose a start accepts; a hold drops a start asked for and keeps its stop.
    pub(crate) fn hold_here(self) -> Self {
        match self {
            Self::Running => Self::Holding(Hold { stop: None, rest: Rest::WhereTheStopEnds }),
            Self::Holding(h) | Self::StartAsked(h) => Self::Holding(h),
        }
    }

    /// The start asked for, decided: `near` (the robot within the start's distance) runs,
    /// else the hold goes on without it. Without a start asked for, nothing changes.
    pub(crate) fn decide_start(self, near: bool) -> Self {
        match self {
            Self::StartAsked(_) if near => Self::Running,
            Self::StartAsked(h) => Self::Holding(h),
            other => other,
        }
    }
}

/// How the policy stands to the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PolicySync {
    /// Never run since it was set: the next good state starts it from the robot, and its phase
    /// is its initial value, which no robot was read for.
    Fresh,
    /// Running in step with the robot.
    InStep,
    /// Interrupted only by a reported stop or a hold after it ran: the next good state resumes
    /// the motion from where it stopped ([`crate::policy::Policy::resume`]).
    Paused,
    /// Interrupted by a fault, a failure or a changed state source: the next good state starts
    /// it afresh from the robot, z = h(x); there is no motion to resume.
    Lost,
}

impl PolicySync {
    /// The policy ran on this tick.
    pub(crate) fn ran(self) -> Self {
        Self::InStep
    }

    /// A reported stop or a hold: a motion in step can be resumed.
    pub(crate) fn pause(self) -> Self {
        match self {
            Self::InStep => Self::Paused,
            other => other,
        }
    }

    /// A fault or failure: whatever ran is lost (a policy never run stays fresh).
    pub(crate) fn lose(self) -> Self {
        match self {
            Self::Fresh => Self::Fresh,
            _ => Self::Lost,
        }
    }

    /// Not in step: the next good state starts or resumes the policy.
    pub(crate) fn needs_start(self) -> bool {
        self != Self::InStep
    }

    /// Its phase is a reading of the robot, not the policy's initial value.
    pub(crate) fn has_run(self) -> bool {
        self != Self::Fresh
    }
}

/// The motion's speed after the robot was brought to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Pace {
    /// At the operator's speed.
    Full,
    /// The robot was brought to rest (a hold, a reported stop, a changed source): the next
    /// running tick ramps the speed up from rest.
    AtRest,
    /// Ramping the speed up: seconds since the ramp began.
    Ramping(f64),
}

impl Pace {
    /// The robot was brought to rest.
    pub(crate) fn rest(self) -> Self {
        Self::AtRest
    }

    /// A running tick `dt` s long with a ramp of `ramp_s` s (0: none): the pace after it, the
    /// factor on the operator's speed (None: the full speed, untouched) and whether the robot
    /// restarts from rest on this tick.
    pub(crate) fn tick(self, ramp_s: f64, dt: f64) -> (Self, Option<f64>, bool) {
        let (t, began) = match self {
            Self::AtRest if ramp_s > 0.0 => (0.0, true),
            Self::Ramping(t) => (t, false),
            Self::Full | Self::AtRest => return (Self::Full, None, false),
        };
        let t = t + dt;
        let factor = (t / ramp_s).min(1.0);
        let next = if factor < 1.0 { Self::Ramping(t) } else { Self::Full };
        (next, Some(factor), began)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const Q: [f64; DOF] = [0.1, -1.2, 1.3, -1.7, -1.5, 0.2];

    #[test]
    fn a_controller_comes_up_holding_with_a_start_asked_for_only_when_it_should_run() {
        assert_eq!(Motion::at_start_up(Lifecycle::Running), Motion::StartAsked(Hold::AT_START_UP));
        assert_eq!(Motion::at_start_up(Lifecycle::Holding), Motion::Holding(Hold::AT_START_UP));
        for initial in [Lifecycle::Running, Lifecycle::Holding] {
            let m = Motion::at_start_up(initial);
            assert_eq!((m.lifecycle(), m.is_running()), (Lifecycle::Holding, false));
            assert_eq!(m.hold().and_then(Hold::rest_pose), None, "only the start pose is accepted");
        }
    }

    #[test]
    fn a_start_is_asked_while_holding_refused_while_running_and_decided_by_the_distance() {
        let held = Motion::Holding(Hold::AT_START_UP);
        let asked = held.ask_start().unwrap();
        assert_eq!(asked, Motion::StartAsked(Hold::AT_START_UP));
        assert_eq!(asked.ask_start().unwrap(), asked, "asking twice is asking once");
        assert_eq!(Motion::Running.ask_start(), Err("the motion is already running"));
        assert_eq!(asked.decide_start(true), Motion::Running);
        assert_eq!(asked.decide_start(false), held, "a refused start keeps the hold");
        assert_eq!(held.decide_start(true), held, "no start asked: nothing to decide");
        assert_eq!(Motion::Running.decide_start(false), Motion::Running);
    }

    #[test]
    fn a_hold_of_a_running_motion_accepts_a_start_where_its_stop_comes_to_rest() {
        let mut m = Motion::Running.hold_here();
        assert_eq!(m, Motion::Holding(Hold { stop: None, rest: Rest::WhereTheStopEnds }));
        let qd = [0.2, 0.0, -0.1, 0.0, 0.0, 0.0];
        let h = m.hold_mut().unwrap();
        let (first, _) = h.tick(Q, qd, 0.5, 0.02);
        assert_eq!(first, Q, "the stop begins at the measured joints");
        let rest = *h.rest_pose().unwrap();
        assert!((rest[0] - (Q[0] + 0.2 * 0.25)).abs() < 1e-12 && (rest[2] - (Q[2] - 0.1 * 0.25)).abs() < 1e-12);
        // Later ticks go on with the same stop, whatever the robot does.
        let (next, qd_next) = h.tick([0.0; DOF], [0.0; DOF], 0.5, 0.02);
        assert!(next[0] > Q[0] && qd_next[0] < 0.2 && qd_next[0] > 0.0, "{next:?} {qd_next:?}");
        for _ in 0..100 {
            h.tick(Q, qd, 0.5, 0.02);
        }
        assert_eq!(h.tick(Q, qd, 0.5, 0.02), (rest, [0.0; DOF]), "at rest after the span");
        // A second hold, or a start asked and dropped, keeps that stop and that pose.
        let asked = m.ask_start().unwrap();
        assert_eq!(asked.hold_here(), m);
        assert_eq!(m.hold_here(), m);
    }

    #[test]
    fn a_policy_is_resumed_after_a_pause_and_started_afresh_after_a_loss() {
        use PolicySync::*;
        assert!(Fresh.needs_start() && !Fresh.has_run());
        assert_eq!((Fresh.pause(), Fresh.lose()), (Fresh, Fresh), "a policy never run stays fresh");
        assert_eq!(Fresh.ran(), InStep);
        assert!(!InStep.needs_start() && InStep.has_run());
        assert_eq!((InStep.pause(), InStep.lose()), (Paused, Lost));
        assert!(Paused.needs_start() && Paused.has_run());
        assert_eq!((Paused.pause(), Paused.lose(), Paused.ran()), (Paused, Lost, InStep));
        assert_eq!((Lost.pause(), Lost.lose(), Lost.ran()), (Lost, Lost, InStep), "a pause does not undo a loss");
    }

    #[test]
    fn the_speed_ramps_from_rest_over_its_span_and_not_without_one() {
        let (mut pace, mut factors) = (Pace::Full.rest(), Vec::new());
        let (next, f, began) = pace.tick(0.1, 0.02);
        assert!(began && matches!(next, Pace::Ramping(_)));
        factors.push(f.unwrap());
        pace = next;
        while pace != Pace::Full {
            let (next, f, began) = pace.tick(0.1, 0.02);
            assert!(!began);
            factors.push(f.unwrap());
            pace = next;
        }
        let want = [0.2, 0.4, 0.6, 0.8, 1.0];
        assert!(factors.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9), "{factors:?}");
        assert_eq!(Pace::Full.tick(0.1, 0.02), (Pace::Full, None, false));
        assert_eq!(Pace::AtRest.tick(0.0, 0.02), (Pace::Full, None, false), "no ramp: at once at full speed");
        // Brought to rest again mid-ramp: the ramp begins anew.
        assert_eq!(Pace::Ramping(0.06).rest().tick(0.1, 0.02).2, true);
    }
}
