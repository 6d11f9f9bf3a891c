//! The controller's runtime: the fixed-rate loop and the operator's commands, free of any
//! transport. The loop is handed its [`Clock`], its [`StateInput`] and its [`TargetOutput`]
//! (copper-rs style), so `isochrond` runs it on CLOCK_MONOTONIC and iceoryx2 ports, and a unit
//! test runs the very same loop on a fake clock and scripted states.
//!
//! After start-up the loop only reads the newest state, runs the tick, writes the target and
//! the tick's [`TickRecord`] (introspection: what it read, computed and sent), records timings
//! into preallocated histograms and talks to the side thread over bounded channels with
//! non-blocking sends. Its own code allocates nothing; tract allocates each op's
//! output tensor (67 allocations per tick for the shipped model; docs/DESIGN.md).
//!
//! [`Step`] is the tick as every driver runs it, updates applied in one way: this loop, the
//! replay of a recording (`isochron-record`) and the experiments' closed loop.
//!
//! Lifecycle of a run: [`Loop::run`] ticks until `stop` is set, then returns its
//! [`LoopStats`]. In [`Mode::Realtime`] it sleeps to absolute deadlines and counts overruns; in
//! [`Mode::Lockstep`] it ticks once per new state (and once per stale limit without one, so the
//! fault is raised; with no current state no target is sent).

pub mod commands;
#[cfg(feature = "daemon")]
mod shm;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender, TrySendError};
use ipc_types::{Lifecycle, MAX_LATENT, MAX_OBS, Mode, PdTarget, RobotState, Telemetry, TickRecord, fault, tick_flags};

use crate::control::{Controller, Limits, StartRefusal, TickOutput};
use crate::feedback::{CalibrationState, Lag};
use crate::policy::{Gains, TickParams};
use crate::stats::LoopStats;

/// The loop's time base, in nanoseconds.
pub trait Clock {
    /// Now, ns.
    fn now_ns(&mut self) -> u64;
    /// Sleeps until the absolute time `deadline_ns`; returns at once if it has passed.
    fn sleep_until(&mut self, deadline_ns: u64);
}

/// CLOCK_MONOTONIC, the time base every isochron process shares. With `spin_ns` > 0 it sleeps
/// until that long before a deadline and spins on the clock for the rest: the kernel's wake-up
/// lateness then lands in the spin instead of in the tick.
pub struct MonotonicClock {
    /// How long before each deadline to stop sleeping and spin, ns.
    pub spin_ns: u64,
}

impl Clock for MonotonicClock {
    fn now_ns(&mut self) -> u64 {
        ipc_types::clock::now_ns()
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        if self.spin_ns > 0 {
            ipc_types::clock::sleep_until(deadline_ns.saturating_sub(self.spin_ns));
            while ipc_types::clock::now_ns() < deadline_ns {
                std::hint::spin_loop();
            }
        } else {
            ipc_types::clock::sleep_until(deadline_ns)
        }
    }
}

/// Where the loop reads the robot's state.
pub trait StateInput {
    /// Why a read failed.
    type Error: std::fmt::Display;
    /// The newest state waiting, if any.
    fn latest(&mut self) -> Result<Option<RobotState>, Self::Error>;
    /// Waits up to `timeout` for a state, then returns the newest, if any.
    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<RobotState>, Self::Error>;
}

/// Where the loop sends its targets.
pub trait TargetOutput {
    /// Why a send failed.
    type Error: std::fmt::Display;
    /// Sends one target.
    fn send(&mut self, target: PdTarget) -> Result<(), Self::Error>;
}

/// Where the loop publishes one [`TickRecord`] per tick.
pub trait TickRecords {
    /// Why a send failed.
    type Error: std::fmt::Display;
    /// Sends one record (must not allocate or block).
    fn send(&mut self, record: &TickRecord) -> Result<(), Self::Error>;
}

/// The supervisor's watchdog, pinged from the loop itself: a stalled loop must trip it.
pub struct Watchdog {
    /// Ping at least this often, ns.
    pub interval_ns: u64,
    /// Sends one ping (must not allocate or block).
    pub ping: Box<dyn FnMut() + Send>,
}

/// Changes the side thread asks of the loop.
#[derive(Debug, Clone)]
pub enum Update {
    /// Speed, scale, feedback on/off.
    Params(TickParams),
    /// The whole feedback shape (SIGHUP).
    Gains(Gains),
    /// A new full gain g that keeps the shape.
    Gain(f64),
    /// Feedback on with a new full gain, together (`isochronctl feedback on --gain`).
    FeedbackOn {
        /// The settings, feedback on.
        params: TickParams,
        /// The full gain g (1/s).
        gain: f64,
    },
    /// A lag set by hand (SIGHUP with `lag_s`).
    Lag(Lag),
    /// Measure the lag now.
    Calibrate,
    /// New limits (SIGHUP).
    Limits(Limits),
    /// Start the motion (`isochronctl start`): decided against the start pose on the next good
    /// state.
    Start,
    /// Bring the robot to rest and hold it (`isochronctl hold`).
    Hold,
}

/// What the loop tells the side thread (formatted there, not here).
#[derive(Debug, Clone, Copy)]
pub enum Event {
    /// A status snapshot: once a second and after every change the loop applied.
    Telemetry(Telemetry),
    /// Deadlines missed by the last tick.
    Overrun {
        /// Whole periods skipped.
        missed: u64,
    },
    /// The fault bits changed.
    Faults {
        /// The bits now.
        now: u32,
        /// The bits before.
        before: u32,
    },
    /// The lag calibration changed state (started, finished, refused).
    Calibration(CalibrationState),
    /// A port failed (the tick then holds, as for a stale state).
    PortFailed(&'static str),
    /// The policy refused an update the side thread had accepted (why).
    UpdateRefused(&'static str),
    /// A start was refused on the robot's state (the controller holds on).
    StartRefused(StartRefusal),
    /// The controller started or began to hold.
    Lifecycle(Lifecycle),
    /// The calibrated lag τ (s) is at least `[limits] max_tool_lead_s` (s): the tool-lead
    /// bound will hold the robot back on the nominal motion.
    LagExceedsToolLead {
        /// The calibrated lag, s.
        tau: f64,
        /// The bound's speed term, s.
        lead_s: f64,
    },
}

/// One tick as every driver runs it (the daemon's [`Loop`], a recording's replay, the
/// experiments' closed loop): the controller and the operator's settings, with the updates
/// applied between ticks in one way.
pub struct Step {
    /// The tick with its safety rules.
    pub controller: Controller,
    /// Speed, scale, feedback on/off.
    pub params: TickParams,
}

/// What applying an [`Update`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Applied {
    /// The [`tick_flags`] a recording needs to redo it beyond the params it records
    /// (`RELOADED`, `CALIBRATE`).
    pub flags: u32,
    /// The policy's refusal, if it refused (the settings stay as they were).
    pub refused: Option<&'static str>,
}

impl Step {
    /// Applies `u` before the next tick.
    pub fn apply(&mut self, u: Update) -> Applied {
        let policy = self.controller.policy_mut();
        let (flags, result) = match u {
            Update::Params(p) => {
                self.params = p;
                (0, Ok(()))
            }
            Update::Gains(g) => (tick_flags::RELOADED, policy.set_gains(g)),
            Update::Gain(g) => (0, policy.set_gain(g)),
            Update::FeedbackOn { params, gain } => {
                let r = policy.set_gain(gain);
                if r.is_ok() {
                    self.params = params;
                }
                (0, r)
            }
            Update::Lag(l) => (tick_flags::RELOADED, policy.set_lag(l)),
            // Flagged even when refused: a replay redoes the request and meets the same refusal.
            Update::Calibrate => (tick_flags::CALIBRATE, policy.calibrate()),
            Update::Limits(l) => (tick_flags::RELOADED, self.controller.set_limits(l)),
            // A recording's HOLDING flag redoes both.
            Update::Start => (0, self.controller.request_start()),
            Update::Hold => {
                self.controller.request_hold();
                (0, Ok(()))
            }
        };
        Applied { flags, refused: result.err() }
    }

    /// One tick on `state`, received `age_s` ago, advancing by `dt`.
    pub fn tick(&mut self, state: Option<&RobotState>, age_s: f64, dt: f64) -> TickOutput {
        self.controller.tick(state, age_s, dt, &self.params)
    }
}

/// The loop: the tick and its rate.
pub struct Loop {
    /// The controller and the operator's settings.
    pub step: Step,
    /// Tick period, ns.
    pub period_ns: u64,
    /// How the loop paces itself.
    pub mode: Mode,
}

/// What the loop is connected to.
pub struct Ports<'a, C, S, T, R> {
    /// The time base.
    pub clock: C,
    /// Robot states in.
    pub states: S,
    /// Targets out.
    pub targets: T,
    /// Tick records out.
    pub records: R,
    /// Updates from the side thread.
    pub updates: Receiver<Update>,
    /// Events to the side thread.
    pub events: Sender<Event>,
    /// Set to end the run.
    pub stop: &'a AtomicBool,
    /// The supervisor's watchdog, if one asked.
    pub watchdog: Option<Watchdog>,
}

fn send<T>(tx: &Sender<T>, v: T) {
    match tx.try_send(v) {
        Ok(()) | Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {}
    }
}

impl Loop {
    /// Ticks until `ports.stop` is set; returns the run's timing statistics.
    pub fn run<C: Clock, S: StateInput, T: TargetOutput, R: TickRecords>(
        mut self,
        ports: Ports<'_, C, S, T, R>,
    ) -> LoopStats {
        let Ports { mut clock, mut states, mut targets, mut records, updates, events, stop, mut watchdog } = ports;
        let mut stats = LoopStats::new();
        let dt = self.period_ns as f64 * 1e-9;
        let lockstep = self.mode == Mode::Lockstep;
        let mut latest: Option<RobotState> = None;
        let mut latest_ns = 0u64;
        let mut seq = 0u64;
        let mut faults_before = 0u32;
        let mut overruns_window = 0u64;
        let mut port_failed = false;
        let mut next = clock.now_ns() + self.period_ns;
        let mut next_telemetry = next + 1_000_000_000;
        let mut next_watchdog = next;
        let mut calibration = CalibrationState::Idle;
        let mut record_ns = 0u64;
        let mut records_failed = false;
        let mut lifecycle = self.step.controller.lifecycle();
        while !stop.load(Ordering::Relaxed) {
            let wake_late;
            let mut read_failed = false;
            // The state read of real time; in lockstep the read is the end of the wait for the
            // state, which is not compute, so the stage starts when the wait returns.
            let read_start;
            if lockstep {
                // Tick once per new state. With none for longer than the stale limit, tick
                // anyway, so the fault is raised (and no target sent).
                let stale_ns = (self.step.controller.limits.stale_after_s * 1e9) as u64;
                let waited = clock.now_ns();
                loop {
                    let left = (waited + stale_ns).saturating_sub(clock.now_ns());
                    match states.wait_latest(Duration::from_nanos(left)) {
                        Ok(Some(s)) if latest.is_none_or(|l| s.seq != l.seq) => {
                            latest = Some(s);
                            latest_ns = clock.now_ns();
                            break;
                        }
                        Ok(_) => {}
                        Err(_) => {
                            read_failed = true;
                            break;
                        }
                    }
                    if left == 0 || stop.load(Ordering::Relaxed) {
                        break;
                    }
                }
                wake_late = 0;
                read_start = clock.now_ns();
            } else {
                clock.sleep_until(next);
                let now = clock.now_ns();
                read_start = now;
                wake_late = now.saturating_sub(next);
                match states.latest() {
                    Ok(Some(s)) => {
                        latest = Some(s);
                        latest_ns = now;
                    }
                    Ok(None) => {}
                    Err(_) => read_failed = true,
                }
            }
            let read_ns = clock.now_ns().saturating_sub(read_start);
            if read_failed {
                // Nothing read from a failed port can be trusted: tick as if no state came.
                latest = None;
                if !port_failed {
                    send(&events, Event::PortFailed("robot state input"));
                }
            }
            port_failed = read_failed;
            let wake = clock.now_ns();
            let mut updated = false;
            // What a replay must redo before this tick, beyond the params it records.
            let mut update_flags = 0;
            while let Ok(u) = updates.try_recv() {
                updated = true;
                let applied = self.step.apply(u);
                update_flags |= applied.flags;
                if let Some(why) = applied.refused {
                    send(&events, Event::UpdateRefused(why));
                }
            }
            // The state's age counts from when this loop first saw it: the simulator's clock
            // is its own.
            let age_ns = if latest.is_some() { wake.saturating_sub(latest_ns) } else { u64::MAX };
            let out = self.step.tick(latest.as_ref(), age_ns as f64 * 1e-9, dt);
            let publish_start = clock.now_ns();
            if out.send {
                seq += 1;
                let t = PdTarget {
                    seq,
                    stamp_ns: publish_start,
                    state_seq: latest.map(|s| s.seq).unwrap_or(0),
                    handling_ns: if latest.is_some() { publish_start.saturating_sub(latest_ns) } else { 0 },
                    q: out.q,
                    qd: out.qd,
                    ..Default::default()
                };
                if targets.send(t).is_err() {
                    send(&events, Event::PortFailed("target output"));
                }
            }
            let published = clock.now_ns();
            let [encode, feedback, decode, ik] = out.stage_ns;
            let stage_ns = [read_ns, encode, feedback, decode, ik, published.saturating_sub(publish_start), record_ns];
            let mut flags = update_flags;
            if latest.is_some() {
                flags |= tick_flags::HAS_STATE;
            }
            if out.send {
                flags |= tick_flags::SENT;
            }
            if self.step.params.feedback {
                flags |= tick_flags::FEEDBACK_ON;
            }
            if self.step.controller.lifecycle() == Lifecycle::Holding {
                flags |= tick_flags::HOLDING;
            }
            if let Some(r) = self.step.controller.take_start_refusal() {
                send(&events, Event::StartRefused(r));
                updated = true;
            }
            if self.step.controller.lifecycle() != lifecycle {
                lifecycle = self.step.controller.lifecycle();
                send(&events, Event::Lifecycle(lifecycle));
                updated = true;
            }
            let tick = stats.ticks + 1;
            let record = self.tick_record(tick, &out, seq, latest.map(|s| s.seq), age_ns, flags, stage_ns, &mut clock);
            if records.send(&record).is_err() && !records_failed {
                send(&events, Event::PortFailed("tick record output"));
                records_failed = true;
            }
            let done = clock.now_ns();
            record_ns = done.saturating_sub(published);
            let compute = done.saturating_sub(wake);
            stats.record_stages(&[read_ns, encode, feedback, decode, ik, stage_ns[5], record_ns]);
            stats.record(wake_late, compute, if age_ns == u64::MAX { 0 } else { age_ns });
            if out.faults != faults_before {
                send(&events, Event::Faults { now: out.faults, before: faults_before });
                faults_before = out.faults;
            }
            if let Some(f) = self.step.controller.policy().feedback() {
                if f.calibration != calibration {
                    // Progress is not news; a start, a result or a refusal is.
                    let progress_only = matches!(
                        (calibration, f.calibration),
                        (CalibrationState::Running { .. }, CalibrationState::Running { .. })
                    );
                    calibration = f.calibration;
                    if !progress_only {
                        send(&events, Event::Calibration(calibration));
                        updated = true;
                    }
                    let lead_s = self.step.controller.limits.max_tool_lead_s;
                    if let CalibrationState::Done { tau, .. } = calibration {
                        if tau >= lead_s {
                            send(&events, Event::LagExceedsToolLead { tau, lead_s });
                        }
                    }
                }
            }
            if let Some(w) = watchdog.as_mut() {
                if wake >= next_watchdog {
                    (w.ping)();
                    next_watchdog = wake + w.interval_ns;
                }
            }
            // After a change the side thread's snapshot must show what the loop now uses; while
            // holding, at 10 Hz, so that a start is decided on a recent distance.
            let holding = lifecycle == Lifecycle::Holding;
            if wake >= next_telemetry || updated || (holding && wake + 900_000_000 >= next_telemetry) {
                let mut t = self.telemetry(&stats, out.faults);
                if overruns_window > 0 {
                    t.faults |= fault::OVERRUN;
                }
                t.phase = out.phase;
                let d: f64 = (0..3).map(|a| (out.desired_pos[a] - out.measured_pos[a]).powi(2)).sum::<f64>().sqrt();
                t.tracking_error = if d.is_finite() { d } else { -1.0 };
                send(&events, Event::Telemetry(t));
                overruns_window = 0;
                next_telemetry = wake + 1_000_000_000;
            }
            if !lockstep {
                next += self.period_ns;
                let now = clock.now_ns();
                if now >= next {
                    // Overrun: count the missed cycles and skip ahead by whole periods.
                    let missed = (now - next) / self.period_ns + 1;
                    stats.overruns += missed;
                    overruns_window += missed;
                    next += missed * self.period_ns;
                    send(&events, Event::Overrun { missed });
                }
            }
        }
        stats
    }

    /// The tick's record. `tick`: its number, from 1; `target_seq`: the last target's sequence number (this tick's when it
    /// sent one); `state_seq`: the state it used, if any.
    #[allow(clippy::too_many_arguments)]
    fn tick_record<C: Clock>(
        &self,
        tick: u64,
        out: &TickOutput,
        target_seq: u64,
        state_seq: Option<u64>,
        age_ns: u64,
        flags: u32,
        stage_ns: [u64; 7],
        clock: &mut C,
    ) -> TickRecord {
        let policy = self.step.controller.policy();
        let (flowed, latent) = policy.latents();
        let (measured, desired) = self.step.controller.observations();
        let (m, n) = (latent.len().min(MAX_LATENT), measured.len().min(MAX_OBS));
        let mut r = TickRecord {
            faults: out.faults,
            seq: tick,
            state_seq: state_seq.unwrap_or(0),
            state_age_ns: if state_seq.is_some() { age_ns } else { 0 },
            target_seq: if out.send { target_seq } else { 0 },
            flags,
            latent_dim: m as u32,
            obs_dim: n as u32,
            phases: policy.phases() as u32,
            speed: self.step.params.speed,
            scale: self.step.params.scale,
            gain: policy.feedback().map(|f| f.gain).unwrap_or(0.0),
            stage_ns,
            ..Default::default()
        };
        r.latent_flowed[..m].copy_from_slice(&flowed[..m]);
        r.latent[..m].copy_from_slice(&latent[..m]);
        for i in 0..m {
            r.correction[i] = latent[i] - flowed[i];
        }
        r.measured[..n].copy_from_slice(&measured[..n]);
        r.desired[..n].copy_from_slice(&desired[..n.min(desired.len())]);
        if out.send {
            r.target_q = out.q;
            r.target_qd = out.qd;
        }
        r.stamp_ns = clock.now_ns();
        r
    }

    fn telemetry(&self, stats: &LoopStats, faults: u32) -> Telemetry {
        let fb = self.step.controller.policy().feedback();
        let mut t = Telemetry {
            version: ipc_types::VERSION,
            faults,
            rate_hz: 1e9 / self.period_ns as f64,
            mode: self.mode.into(),
            policy: self.step.controller.policy().kind().into(),
            feedback_on: self.step.params.feedback as u32,
            lifecycle: self.step.controller.lifecycle().into(),
            start_distance_rad: self.step.controller.start_distance_rad(),
            feedback_gain: fb.map(|f| f.gain).unwrap_or(0.0),
            lag_source: fb.map(|f| f.lag_source as u32).unwrap_or(0),
            calibration: fb.map(|f| f.calibration.code()).unwrap_or(0),
            lag_s: fb.map(|f| f.lag).unwrap_or(0.0),
            phase_bias: fb.map(|f| f.phase_bias).unwrap_or(0.0),
            phase_residual: fb.map(|f| f.phase_residual).unwrap_or(0.0),
            gain_schedule: fb.map(|f| f.schedule).unwrap_or(0.0),
            speed: self.step.params.speed,
            scale: self.step.params.scale,
            ..Default::default()
        };
        stats.snapshot(&mut t);
        t
    }
}

#[cfg(test)]
mod tests;
