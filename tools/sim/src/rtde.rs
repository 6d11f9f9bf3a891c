//! `ur5e-sim --rtde`: the simulated UR5e answering on its controller's own interfaces: RTDE
//! (TCP 30004, outputs refreshed from the simulation at every state it publishes) and URScript
//! on the secondary port (30002).
//!
//! The simulator does not interpret URScript. It recognises the bridge's servo program by its
//! first line ([`isochron_rtde::servo::MARKER`]) and runs that program's register protocol
//! natively; any other script is refused (logged, `runtime_state` stays STOPPED). The robot
//! follows the program's registers, never iceoryx2 targets, as a real UR does.
//!
//! `servoj` is modelled as the commanded positions smoothed to first order with time constant
//! `lookahead_time`, the commanded velocity fed forward, into the simulator's own PD servo;
//! `gain` is checked against URScript's range but not modelled (the servo's gains apply).
//! `stopj(a)` decelerates the arm on its path from where it is: the fastest joint at `a`, the
//! others in proportion, so all stop together (URScript: "joint acceleration of leading
//! axis"), the decelerating positions fed to the PD servo.
//! The program's freedrive command stops the arm as `stopj` does, then floats it
//! ([`Sim::set_freedrive`]: gravity compensated, lightly damped) until the command changes, as
//! `freedrive_mode()` / `end_freedrive_mode()` do; stopping the program ends it too. Serving
//! RTDE, freedrive comes only this way, as on a UR (`SimCommand::Freedrive` is refused).
//! A control cut (`SimCommand::ControlCut`) shows as a safeguard stop in `safety_mode`; a
//! protective stop (`SimCommand::ProtectiveStop`) stops the program and holds the arm until the
//! dashboard (TCP 29999) unlocks it. The dashboard also powers the arm off and on, releases the
//! brakes, and plays or stops the last program received.

use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use isochron_rtde::dashboard::DashboardListener;
use isochron_rtde::fields::{robot_mode, runtime_state, safety_mode};
use isochron_rtde::secondary::ScriptListener;
use isochron_rtde::servo::{self, ServoParams};
use isochron_rtde::{RobotSnapshot, Server, Shared};
use ur5e::{DOF, JointVec, UR5E};

use crate::config::RtdeConfig;
use crate::sim::Sim;

/// What the secondary interface and the dashboard ask of the arm, and what they report:
/// shared between their threads and the physics loop.
#[derive(Debug)]
struct Control {
    robot_mode: i32,
    /// Mirrored from the simulation for the dashboard's answers.
    protective_stop: bool,
    playing: bool,
    /// The last servo program received (for `play`), and whether it just arrived.
    loaded: Option<ServoParams>,
    fresh: bool,
    requests: Vec<Ask>,
}

impl Default for Control {
    fn default() -> Self {
        Self {
            robot_mode: robot_mode::RUNNING,
            protective_stop: false,
            playing: false,
            loaded: None,
            fresh: false,
            requests: vec![],
        }
    }
}

/// A dashboard request, carried out by the physics loop.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Ask {
    PowerOn,
    PowerOff,
    BrakeRelease,
    Unlock,
    Play,
    Stop,
}

fn mode_name(m: i32) -> &'static str {
    match m {
        robot_mode::POWER_OFF => "POWER_OFF",
        robot_mode::POWER_ON => "POWER_ON",
        robot_mode::IDLE => "IDLE",
        robot_mode::RUNNING => "RUNNING",
        _ => "UNKNOWN",
    }
}

/// The dashboard's answer to `cmd` (UR's wording for the commands the bridge's users need).
fn dashboard_reply(c: &mut Control, cmd: &str) -> String {
    let ask = |c: &mut Control, a: Ask, reply: &str| {
        c.requests.push(a);
        reply.to_string()
    };
    match cmd {
        "power on" => ask(c, Ask::PowerOn, "Powering on"),
        "power off" => ask(c, Ask::PowerOff, "Powering off"),
        "brake release" => ask(c, Ask::BrakeRelease, "Brake releasing"),
        "unlock protective stop" => ask(c, Ask::Unlock, "Protective stop releasing"),
        "play" if c.loaded.is_some() => ask(c, Ask::Play, "Starting program"),
        "play" => "Failed to execute: play".into(),
        "stop" => ask(c, Ask::Stop, "Stopped"),
        "robotmode" => format!("Robotmode: {}", mode_name(c.robot_mode)),
        "safetystatus" | "safetymode" => {
            let s = if c.protective_stop { "PROTECTIVE_STOP" } else { "NORMAL" };
            format!("{}: {s}", if cmd == "safetystatus" { "Safetystatus" } else { "Safetymode" })
        }
        "programState" => {
            if c.playing {
                "PLAYING isochron_servo".into()
            } else {
                "STOPPED".into()
            }
        }
        other => format!("could not understand: '{other}'"),
    }
}

/// The register protocol's state between physics steps.
#[derive(Debug, Default)]
struct Follow {
    params: Option<ServoParams>,
    last_counter: Option<i32>,
    last_cmd: Option<JointVec>,
    /// The smoothed reference and the commanded velocity.
    reference: Option<JointVec>,
    velocity: JointVec,
    /// Not following: stopping or stopped (`stopj`).
    stopping: Option<Stopping>,
    /// In the program's freedrive.
    freedrive: bool,
}

/// `stopj(a)` from joints `from` at velocity `v0`: v(t) = v0 (1 − t/T), T = max|v0ᵢ| / a, so the
/// leading joint decelerates at `a`, every joint stops at T, and the arm stays on its path.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stopping {
    from: JointVec,
    v0: JointVec,
    duration: f64,
    elapsed: f64,
}

impl Stopping {
    fn new(from: JointVec, v0: JointVec, decel: f64) -> Self {
        let duration = if decel > 0.0 { v0.amax() / decel } else { 0.0 };
        Self { from, v0, duration, elapsed: 0.0 }
    }

    /// Stopped: `stopj` has returned.
    fn done(&self) -> bool {
        self.elapsed >= self.duration
    }

    /// Advances by `dt`: the positions and velocities the servo is given.
    fn step(&mut self, dt: f64) -> (JointVec, JointVec) {
        self.elapsed += dt;
        let t = self.elapsed.min(self.duration);
        if self.duration <= 0.0 {
            return (self.from, JointVec::zeros());
        }
        let q = self.from + self.v0 * (t - t * t / (2.0 * self.duration));
        (q, self.v0 * (1.0 - t / self.duration))
    }
}

/// The RTDE server, the script listener and what they share with the simulation.
pub struct RtdeSide {
    _server: Server,
    _scripts: ScriptListener,
    _dashboard: DashboardListener,
    shared: Arc<Shared>,
    control: Arc<Mutex<Control>>,
    follow: Follow,
}

impl RtdeSide {
    /// Listens on the configured host and ports.
    pub fn start(cfg: &RtdeConfig) -> Result<Self> {
        let shared = Arc::new(Shared::default());
        let addr = format!("{}:{}", cfg.host, cfg.port);
        let server = Server::start(&addr, shared.clone())
            .with_context(|| format!("cannot serve RTDE on {addr} (is another simulator or robot client on it?)"))?;
        let control = Arc::new(Mutex::new(Control::default()));
        let c = control.clone();
        let script_addr = format!("{}:{}", cfg.host, cfg.script_port);
        let scripts = ScriptListener::start(&script_addr, move |text| {
            let mut c = c.lock().unwrap_or_else(|e| e.into_inner());
            match ServoParams::parse(&text) {
                Some(Ok(params)) => {
                    tracing::info!("URScript: the isochron servo program arrived ({params:?})");
                    c.loaded = Some(params);
                    c.fresh = true;
                }
                Some(Err(e)) => tracing::warn!("URScript: refused the servo program: {e}"),
                None => {
                    let first = text.lines().find(|l| !l.trim().is_empty()).unwrap_or("").trim();
                    tracing::warn!(
                        "URScript: refused a script starting '{first}': the simulator runs only the isochron servo \
                         program ('{}')",
                        servo::MARKER
                    );
                }
            }
        })
        .with_context(|| format!("cannot listen for URScript on {script_addr}"))?;
        let c = control.clone();
        let dashboard_addr = format!("{}:{}", cfg.host, cfg.dashboard_port);
        let dashboard = DashboardListener::start(&dashboard_addr, move |cmd| {
            dashboard_reply(&mut c.lock().unwrap_or_else(|e| e.into_inner()), cmd)
        })
        .with_context(|| format!("cannot serve the dashboard on {dashboard_addr}"))?;
        tracing::info!(
            "RTDE: serving on {}, URScript on {}, dashboard on {}",
            server.local_addr(),
            scripts.local_addr(),
            dashboard.local_addr()
        );
        Ok(Self {
            _server: server,
            _scripts: scripts,
            _dashboard: dashboard,
            shared,
            control,
            follow: Follow::default(),
        })
    }

    /// One physics step of the arm's controller: the dashboard's requests, the servo program's
    /// start and stop, then the program's registers → the servo's target.
    pub fn servo_step(&mut self, sim: &mut Sim) {
        {
            let mut c = self.control.lock().unwrap_or_else(|e| e.into_inner());
            let stop_program = |f: &mut Follow, sim: &mut Sim| {
                if std::mem::take(&mut f.freedrive) {
                    tracing::info!("the program stops: freedrive ends");
                    sim.set_freedrive(false);
                }
                if f.params.take().is_some() {
                    sim.hold();
                }
            };
            for ask in std::mem::take(&mut c.requests) {
                match ask {
                    Ask::Unlock if sim.disturbance.protective_stop => {
                        sim.disturbance.protective_stop = false;
                        tracing::info!("dashboard: protective stop unlocked");
                    }
                    Ask::Unlock => {}
                    Ask::PowerOff => {
                        c.robot_mode = robot_mode::POWER_OFF;
                        stop_program(&mut self.follow, sim);
                        sim.hold();
                    }
                    Ask::PowerOn if c.robot_mode == robot_mode::POWER_OFF => c.robot_mode = robot_mode::POWER_ON,
                    Ask::BrakeRelease if c.robot_mode == robot_mode::POWER_ON => c.robot_mode = robot_mode::RUNNING,
                    Ask::PowerOn | Ask::BrakeRelease => {}
                    Ask::Play => c.fresh = true,
                    Ask::Stop => stop_program(&mut self.follow, sim),
                }
            }
            // A protective stop stops the program, as on a UR; it is started again after the unlock.
            if sim.disturbance.protective_stop && self.follow.params.is_some() {
                tracing::warn!("protective stop: the servo program stops");
                stop_program(&mut self.follow, sim);
            }
            if c.fresh {
                c.fresh = false;
                if c.robot_mode != robot_mode::RUNNING || sim.disturbance.protective_stop {
                    tracing::warn!(
                        "URScript: the servo program cannot start: robot {}{}",
                        mode_name(c.robot_mode),
                        if sim.disturbance.protective_stop { ", in a protective stop" } else { "" }
                    );
                } else {
                    tracing::info!("URScript: the servo program plays");
                    self.follow = Follow { params: c.loaded, ..Default::default() };
                }
            }
            c.protective_stop = sim.disturbance.protective_stop;
            c.playing = self.follow.params.is_some();
        }
        let Some(params) = self.follow.params else { return };
        let inputs = self.shared.inputs();
        let f = &mut self.follow;
        let command = inputs.int[servo::COMMAND_REGISTER];
        if command == servo::COMMAND_FREEDRIVE {
            if !f.freedrive {
                f.reference = None;
                let s = f.stopping.get_or_insert_with(|| Stopping::new(sim.q, sim.qd, params.stop_decel));
                let (q, v) = s.step(sim.dt);
                if s.done() {
                    // freedrive_mode(), at rest after the program's stopj.
                    tracing::info!("URScript: freedrive_mode() at t = {:.2} s", sim.t);
                    f.stopping = None;
                    f.freedrive = true;
                    sim.set_freedrive(true);
                } else {
                    sim.offer_target(q, v);
                }
            }
            return;
        }
        if std::mem::take(&mut f.freedrive) {
            tracing::info!("URScript: end_freedrive_mode() at t = {:.2} s: the arm holds where it was let go", sim.t);
            sim.set_freedrive(false);
        }
        if command != servo::COMMAND_SERVO {
            if f.stopping.is_none() {
                f.reference = None;
                f.stopping = Some(Stopping::new(sim.q, sim.qd, params.stop_decel));
            }
            if let Some((q, v)) = f.stopping.as_mut().map(|s| s.step(sim.dt)) {
                sim.offer_target(q, v);
            }
            return;
        }
        f.stopping = None;
        let counter = inputs.int[servo::COUNTER_REGISTER];
        if f.last_counter != Some(counter) {
            let q = JointVec::from_fn(|i, _| inputs.double[servo::TARGET_REGISTER + i]);
            let in_range = q.iter().zip(&UR5E.joints).all(|(v, j)| v.is_finite() && *v >= j.range.0 && *v <= j.range.1);
            if !in_range {
                tracing::warn!("servo program: target {counter} is outside the joint ranges; stopping");
                sim.hold();
                f.stopping = Some(Stopping::new(sim.q, JointVec::zeros(), params.stop_decel));
                return;
            }
            f.velocity = match f.last_cmd {
                Some(prev) => (q - prev) / params.period_s,
                None => JointVec::zeros(),
            };
            f.last_cmd = Some(q);
            f.last_counter = Some(counter);
            self.shared.update_snapshot(|s| s.output_int[servo::ECHO_REGISTER] = counter);
        }
        let Some(cmd) = f.last_cmd else { return };
        // servoj: the commanded position, smoothed over the lookahead time.
        let r = f.reference.get_or_insert(sim.q);
        let alpha = (sim.dt / params.lookahead_s).min(1.0);
        *r += (cmd - *r) * alpha + f.velocity * sim.dt * (1.0 - alpha);
        let (r, v) = (*r, f.velocity);
        sim.offer_target(r, v);
    }

    /// Shows the simulation's state now on the outputs.
    pub fn update(&self, sim: &Sim) {
        let pose = ur5e::tool_pose(&sim.q);
        let jac = ur5e::jacobian(&sim.q);
        let twist = jac * sim.qd;
        let p = pose.translation.vector;
        let r = pose.rotation.scaled_axis();
        let reference = sim.servo.reference();
        let playing = self.follow.params.is_some();
        let robot = self.control.lock().unwrap_or_else(|e| e.into_inner()).robot_mode;
        let arr = |v: &JointVec| -> [f64; DOF] { (*v).into() };
        self.shared.publish_snapshot(|s: &mut RobotSnapshot| {
            s.timestamp = sim.t;
            s.actual_q = arr(&sim.q);
            s.actual_qd = arr(&sim.qd);
            s.actual_current = arr(&sim.tau);
            s.target_moment = arr(&sim.tau);
            s.target_q = arr(&reference.q);
            s.target_qd = arr(&reference.qd);
            s.actual_tcp_pose = [p.x, p.y, p.z, r.x, r.y, r.z];
            s.actual_tcp_speed = [twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]];
            s.output_int[servo::FREEDRIVE_REGISTER] = i32::from(self.follow.freedrive);
            s.runtime_state = if playing { runtime_state::PLAYING } else { runtime_state::STOPPED };
            // A control cut (the paper's anomaly) is what a safeguard stop is on a real UR: the
            // arm ignores its program's motion until the stop clears, then resumes.
            let cut = sim.disturbance.control_cut(sim.t);
            (s.safety_mode, s.safety_status_bits) = if sim.disturbance.protective_stop {
                (safety_mode::PROTECTIVE_STOP, 1 << 2)
            } else if cut {
                (safety_mode::SAFEGUARD_STOP, 1 << 4)
            } else {
                (safety_mode::NORMAL, 1)
            };
            s.robot_mode = robot;
            // Bit 1 of robot_status_bits: a program is running.
            s.robot_status_bits = if playing { 0b11 } else { 0b01 };
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stopj_decelerates_the_leading_joint_at_its_rate_and_stops_every_joint_on_the_path() {
        // Joint 0 at 0.6 rad/s leads, joint 3 at −0.2 rad/s; a = 3 rad/s²: both stop at 0.2 s.
        let v0 = JointVec::from([0.6, 0.0, 0.0, -0.2, 0.0, 0.0]);
        let from = JointVec::from(ur5e::HOME);
        let mut s = Stopping::new(from, v0, 3.0);
        let dt = 0.002;
        let (mut q, mut v) = (from, v0);
        let mut steps = 0;
        while v.amax() > 0.0 {
            let before = v;
            (q, v) = s.step(dt);
            // The leading joint's speed falls by a·dt per step, the others in proportion.
            assert!((before[0] - v[0] - 3.0 * dt).abs() < 1e-12, "{before} → {v}");
            assert!((v[3] / v[0] + 1.0 / 3.0).abs() < 1e-9 || v[0] == 0.0, "{v}");
            steps += 1;
        }
        assert_eq!(steps, 100, "0.2 s at 2 ms");
        // v0² / (2a) on the leading joint, and on the line from the start along v0.
        let d = q - from;
        assert!((d[0] - 0.6 * 0.6 / 6.0).abs() < 1e-9 && (d[3] + 0.2 * 0.2 / 6.0 * 3.0).abs() < 1e-9, "{d}");
        assert_eq!(s.step(dt), (q, JointVec::zeros()), "then it holds");
        // At rest (or with no deceleration given) it holds where it is.
        assert_eq!(Stopping::new(from, JointVec::zeros(), 3.0).step(dt), (from, JointVec::zeros()));
    }
}
