//! What `isochronctl` prints of the controller's status: every line names what it measured, and
//! says so where it has not measured yet (no placeholder shown as a measurement).

use ipc_types::{CommandReply, LagSource, Lifecycle, PolicyKind, Telemetry, text_str};

pub fn print_reply(r: &CommandReply, json: bool) {
    if json {
        println!("{}", telemetry_json(r));
    } else {
        println!("{}", text_str(&r.message));
    }
}

/// A reply as JSON: whether it was accepted, its message, and the status in the one JSON form
/// the recordings use (the `Telemetry`'s, `ipc_types::json`).
pub fn telemetry_json(r: &CommandReply) -> serde_json::Value {
    use ipc_types::json::Field;
    let mut v = r.telemetry.to_json();
    if let serde_json::Value::Object(m) = &mut v {
        m.insert("accepted".into(), (r.accepted == 1).into());
        m.insert("message".into(), text_str(&r.message).into());
    }
    v
}

pub fn policy_name(t: &Telemetry) -> &'static str {
    t.policy().map(PolicyKind::name).unwrap_or("unknown")
}

pub fn lag_source(t: &Telemetry) -> &'static str {
    t.lag_source().map(LagSource::name).unwrap_or("unknown")
}

pub fn calibration_name(t: &Telemetry) -> &'static str {
    t.calibration().map(ipc_types::CalibrationStatus::name).unwrap_or("unknown")
}

/// The joint's name (0 = base … 5 = wrist 3).
pub fn joint_name(j: u32) -> &'static str {
    ur5e::UR5E.joints.get(j as usize).map(|j| j.name).unwrap_or("unknown joint")
}

/// The lifecycle line of the status: running (and what the robot reports while it does), or
/// holding and what a start would do now.
pub fn lifecycle_text(t: &Telemetry) -> String {
    use ipc_types::state_flags::{CONTROL_CUT, STOPPED};
    let stopped = t.faults & ipc_types::fault::ROBOT_STOPPED != 0 || t.state_flags & STOPPED != 0;
    let stop_names = || ipc_types::state_flags::names(t.state_flags & STOPPED).join(", ");
    match t.lifecycle() {
        Ok(Lifecycle::Running) if stopped => format!(
            "running, the robot reports a stop ({}): its position is held, and the motion goes on when the stop is \
             cleared",
            stop_names()
        ),
        Ok(Lifecycle::Running) if t.state_flags & CONTROL_CUT != 0 => {
            "running, control cut: the robot does not follow targets; the feedback holds the phase until it does".into()
        }
        Ok(Lifecycle::Running) => "running".into(),
        Ok(Lifecycle::Holding) if t.start_distance_rad < 0.0 => {
            "holding, no recent robot state: a start would be refused until the robot (ur5e-sim, the RTDE bridge) \
             publishes states"
                .into()
        }
        Ok(Lifecycle::Holding) if stopped => format!(
            "holding, the robot reports a stop ({}): a start would be refused; clear the stop first",
            stop_names()
        ),
        Ok(Lifecycle::Holding) if t.start_distance_rad > t.max_start_distance_rad => format!(
            "holding: joint {} ({}) is {:.3} rad from the start pose (or where it was held), beyond \
             max_start_distance_rad = {} rad: a start would be refused; move the robot there first",
            t.start_joint,
            joint_name(t.start_joint),
            t.start_distance_rad,
            t.max_start_distance_rad
        ),
        Ok(Lifecycle::Holding) => format!(
            "holding: the robot is {:.3} rad from the start pose (or where it was held), within {} rad; \
             `isochronctl start` starts the motion",
            t.start_distance_rad, t.max_start_distance_rad
        ),
        Err(_) => "lifecycle unknown".into(),
    }
}

/// The feedback's state: on, off, or on but held off by a running calibration.
pub fn feedback_text(t: &Telemetry) -> &'static str {
    match (t.feedback_on == 1, t.calibration() == Ok(ipc_types::CalibrationStatus::Running)) {
        (true, true) => "on, held off while the calibration measures",
        (true, false) => "on",
        (false, _) => "off",
    }
}

/// The phase as a point of the cycle (wrapped) and the cycles run, or none before the first
/// start.
pub fn phase_text(t: &Telemetry) -> String {
    if !t.phase.is_finite() {
        return "no phase yet (the motion has not run)".into();
    }
    if t.phase_period > 0.0 {
        let cycles = (t.phase / t.phase_period).floor();
        let wrapped = t.phase - cycles * t.phase_period;
        format!("phase {wrapped:.3} of {:.3} rad, cycle {cycles:.0}", t.phase_period)
    } else {
        format!("phase {:.3} rad", t.phase)
    }
}

/// The calibration's state, with what a running one is doing.
pub fn calibration_text(t: &Telemetry) -> String {
    match t.calibration {
        1 if t.calibration_progress <= 0.0 => "running (waiting for the robot to settle onto the cycle)".into(),
        1 => format!("running ({:.0} % of its window measured)", t.calibration_progress * 100.0),
        _ => calibration_name(t).into(),
    }
}

pub fn status_text(t: &Telemetry) -> String {
    if t.ticks == 0 {
        // The loop sends its first snapshot after its first second (or first change).
        return "isochrond is starting: no snapshot from its loop yet (ask again in a second)".into();
    }
    let faults = ipc_types::fault::names(t.faults);
    let tracking = if t.tracking_error >= 0.0 {
        format!("tracking error {:.1} mm", t.tracking_error * 1e3)
    } else {
        "no tracking error (the last tick held the robot or had no state)".into()
    };
    let mut s = format!(
        "{}\npolicy {}, {} mode, rate {:.0} Hz, {} ticks, {} overruns, faults: {}\nfeedback {}, speed {}, scale {}\n{}, {tracking}",
        lifecycle_text(t),
        policy_name(t),
        t.mode().map(|m| m.name()).unwrap_or("unknown"),
        t.rate_hz,
        t.ticks,
        t.overruns,
        if faults.is_empty() { "none".to_string() } else { faults.join(", ") },
        feedback_text(t),
        t.speed,
        t.scale,
        phase_text(t),
    );
    if t.policy().is_ok_and(PolicyKind::has_feedback) {
        s += &format!("\ngain g = {} 1/s (schedule now ×{:.2}), ", t.feedback_gain, t.gain_schedule);
        if t.lag_source() == Ok(LagSource::None) {
            s += &format!("lag τ not known yet; calibration {}", calibration_text(t));
        } else {
            s += &format!(
                "lag τ = {:.0} ms ({}), phase bias {:+.3} rad, residual {:+.3} rad; calibration {}",
                t.lag_s * 1e3,
                lag_source(t),
                t.phase_bias,
                t.phase_residual,
                calibration_text(t)
            );
        }
    }
    s
}

pub fn stats_text(t: &Telemetry) -> String {
    ipc_types::jitter_table(t)
}

/// Whether a start would be taken now: a robot state near a start pose, no reported stop.
pub fn startable(t: &Telemetry) -> bool {
    t.lifecycle() == Ok(Lifecycle::Holding)
        && t.start_distance_rad >= 0.0
        && t.start_distance_rad <= t.max_start_distance_rad
        && t.faults & ipc_types::fault::ROBOT_STOPPED == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_names_its_faults_and_prints_no_placeholder_numbers() {
        assert!(status_text(&Telemetry::default()).contains("starting"), "no snapshot yet");
        let t = Telemetry {
            ticks: 10,
            faults: ipc_types::fault::LIMIT | ipc_types::fault::STALE_STATE,
            tracking_error: -1.0,
            ..Default::default()
        };
        let text = status_text(&t);
        assert!(text.contains("faults: stale state, limit") && !text.contains("0x"), "{text}");
        assert!(text.contains("no tracking error") && !text.contains("-1000"), "{text}");
        let t = Telemetry { ticks: 10, tracking_error: 0.0123, ..Default::default() };
        assert!(status_text(&t).contains("faults: none") && status_text(&t).contains("12.3 mm"));
        let t = Telemetry {
            ticks: 10,
            lifecycle: Lifecycle::Holding.into(),
            start_distance_rad: 0.0123,
            max_start_distance_rad: 0.2,
            phase: f64::NAN,
            ..t
        };
        let text = status_text(&t);
        assert!(text.starts_with("holding: the robot is 0.012 rad from the start pose"), "{text}");
        assert!(text.contains("`isochronctl start` starts the motion") && text.contains("no phase yet"), "{text}");
        let far = Telemetry { start_distance_rad: 0.5, start_joint: 2, ..t };
        let text = status_text(&far);
        assert!(text.contains("joint 2 (elbow) is 0.500 rad") && text.contains("a start would be refused"), "{text}");
        assert!(!text.contains("`isochronctl start` starts"), "{text}");
        let stopped = Telemetry { faults: ipc_types::fault::ROBOT_STOPPED, ..t };
        assert!(status_text(&stopped).contains("a start would be refused; clear the stop"));
        let t = Telemetry { start_distance_rad: -1.0, ..t };
        assert!(status_text(&t).starts_with("holding, no recent robot state"), "{}", status_text(&t));
        let t = Telemetry { lifecycle: Lifecycle::Running.into(), ..t };
        assert!(status_text(&t).starts_with("running\n"), "{}", status_text(&t));
        let cut = Telemetry { state_flags: ipc_types::state_flags::CONTROL_CUT, ..t };
        assert!(status_text(&cut).starts_with("running, control cut"), "{}", status_text(&cut));
    }

    #[test]
    fn the_status_shows_no_placeholder_as_a_measurement() {
        let t = Telemetry {
            ticks: 10,
            policy: PolicyKind::PhaseAmplitude.into(),
            lifecycle: Lifecycle::Running.into(),
            feedback_on: 1,
            calibration: 1,
            phase: 4.0 * std::f64::consts::TAU + 1.0,
            phase_period: std::f64::consts::TAU,
            ..Default::default()
        };
        let text = status_text(&t);
        assert!(text.contains("feedback on, held off while the calibration measures"), "{text}");
        assert!(text.contains("phase 1.000 of 6.283 rad, cycle 4"), "{text}");
        assert!(text.contains("lag τ not known yet; calibration running (waiting for the robot to settle"), "{text}");
        assert!(!text.contains("τ = 0 ms") && !text.contains("bias"), "{text}");
        let t = Telemetry { calibration: 2, lag_source: 2, lag_s: 0.2, calibration_progress: 0.0, ..t };
        let text = status_text(&t);
        assert!(text.contains("feedback on,") && text.contains("lag τ = 200 ms (calibrated)"), "{text}");
    }
}
