//! # isochron-runtime: the controller's runtime and the `isochrond` daemon
//!
//! The control law (`isochron-control`) run at a fixed rate:
//!
//! - this crate's root: the fixed-rate loop ([`Loop`]), given its [`Clock`] and ports, and
//!   [`Step`], the one tick driver (updates applied in one way) that the loop, the replay of a
//!   recording and the closed-loop acceptance all run;
//! - [`commands`]: the operator's commands and what each does;
//! - [`config`]: the daemon's config and the controller it describes;
//! - [`stats`]: HDR histograms of the loop's timing.
//!
//! The `isochrond` binary (the 50 Hz daemon) only parses arguments, loads, wires these to
//! iceoryx2 and runs them; it and the shared-memory ports come with the `daemon` feature (on by
//! default). Without it (the trainer's acceptance, the experiments) this crate links no
//! iceoryx2, signal or systemd code.
//!
//! The loop is free of any transport: it is handed its [`Clock`], its [`StateInput`] and its
//! [`TargetOutput`] (copper-rs style), so `isochrond` runs it on CLOCK_MONOTONIC and iceoryx2
//! ports, and a unit test runs the very same loop on a fake clock and scripted states.
//!
//! After start-up the loop only reads the newest state, runs the tick, writes the target and
//! the tick's [`TickRecord`] (introspection: what it read, computed and sent), records timings
//! into preallocated histograms and talks to the side thread over bounded channels with
//! non-blocking sends. Its own code allocates nothing; tract allocates each op's
//! output tensor (67 allocations per tick for the shipped model; docs/DESIGN.md).
//!
//! Lifecycle of a run: [`Loop::run`] ticks until `stop` is set, then returns its
//! [`LoopStats`]. In [`Mode::Realtime`] it sleeps to absolute deadlines, and after an overrun
//! ticks the missed ones at once (a stall beyond the stale limit is skipped instead); in
//! [`Mode::Lockstep`] it ticks once per new state (and once per stale limit past
//! [`LOCKSTEP_PAUSE`] without one, so the fault is raised; with no current state no target is
//! sent).

#![warn(missing_docs)]

pub mod commands;
pub mod config;
#[cfg(feature = "daemon")]
mod shm;
pub mod stats;

#[cfg(test)]
mod alloc_count;
#[cfg(test)]
#[global_allocator]
static ALLOCATOR: alloc_count::Counting = alloc_count::Counting;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender, TrySendError};
use ipc_types::{Lifecycle, MAX_LATENT, MAX_OBS, Mode, PdTarget, RobotState, Telemetry, TickRecord, fault, tick_flags};

use crate::stats::LoopStats;
use isochron_control::controller::{Controller, Limits, StartRefusal, TickOutput};
use isochron_control::feedback::{CalibrationState, Lag};
use isochron_control::policy::{Gains, TickParams};

/// Lockstep runs in the robot's time, and the robot may pause: a lockstep simulator waits for a
/// recorder that fell behind, up to [`ipc_types::service::RECORD_SILENCE`]. The controller
/// waits that long past its stale limit before it takes the robot for gone, so that a pause is
/// not a fault and the run stays as deterministic as without it.
pub const LOCKSTEP_PAUSE: Duration = ipc_types::service::RECORD_SILENCE;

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
    /// A SIGHUP's reload of the gains, the lag and the limits: one update, applied part by part,
    /// each part's refusal reported ([`Reloaded`]).
    Reload(Reload),
    /// A new full gain g that keeps the shape.
    Gain(f64),
    /// Feedback on with a new full gain, together (`isochronctl feedback on --gain`).
    FeedbackOn {
        /// The settings, feedback on.
        params: TickParams,
        /// The full gain g (1/s).
        gain: f64,
    },
    /// Measure the lag now.
    Calibrate,
    /// Start the motion (`isochronctl start`): decided against the start pose on the next good
    /// state.
    Start,
    /// Bring the robot to rest and hold it (`isochronctl hold`).
    Hold,
}

/// What a SIGHUP reloads from the config file: what the loop can change while it runs (the
/// model, the rate and the ports need a restart).
#[derive(Debug, Clone)]
pub struct Reload {
    /// The whole feedback shape.
    pub gains: Gains,
    /// A lag set by hand (`lag_s`); None keeps the lag in use (a calibrated one, say).
    pub lag: Option<Lag>,
    /// The limits.
    pub limits: Limits,
}

/// What a [`Reload`] applied: each part's refusal, if the controller refused it (that part then
/// stays as it was; the others are applied).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reloaded {
    /// The full gain g reloaded, 1/s.
    pub gain: f64,
    /// The lag τ reloaded, s (None: none in the file, the lag in use kept).
    pub lag_s: Option<f64>,
    /// Why the gains were refused.
    pub gains_refused: Option<&'static str>,
    /// Why the lag was refused.
    pub lag_refused: Option<&'static str>,
    /// Why the limits were refused.
    pub limits_refused: Option<&'static str>,
}

impl Reloaded {
    /// The first refusal, if any part was refused.
    pub fn refused(&self) -> Option<&'static str> {
        self.limits_refused.or(self.gains_refused).or(self.lag_refused)
    }
}

/// What the loop tells the side thread (formatted there, not here).
#[derive(Debug, Clone, Copy)]
pub enum Event {
    /// A status snapshot: once a second and after every change the loop applied.
    Telemetry(Telemetry),
    /// Deadlines passed before the loop could tick them.
    Overrun {
        /// Deadlines newly missed (ticked late, or skipped).
        missed: u64,
        /// Of the deadlines passed, those skipped: the loop fell behind by more than the stale
        /// limit (it was stopped), and the latent did not flow them.
        skipped: u64,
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
    /// A SIGHUP's reload reached the loop: what it applied.
    Reloaded(Reloaded),
    /// A start was refused on the robot's state (the controller holds on).
    StartRefused(StartRefusal),
    /// The controller started or began to hold.
    Lifecycle(Lifecycle),
    /// The calibrated lag τ (s) is at least `[limits] max_tool_lead_s` (s): the tool-lead
    /// bound will hold the robot back on the nominal motion.
    LagExceedsToolLead {
        /// The calibrated lag, s.
        tau: f64,
        /// The bound's window, s.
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

/// What applying an [`Update`] did: a refusal is the operator's to hear (the daemon logs it,
/// a replay counts it), so it must not be dropped.
#[must_use = "an update may be refused; say so"]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// The [`tick_flags`] a recording needs to redo it beyond the params it records
    /// (`RELOADED`, `CALIBRATE`).
    pub flags: u32,
    /// The refusal, if refused (the settings stay as they were; of a reload, its first).
    pub refused: Option<&'static str>,
    /// Of a reload, what it applied part by part.
    pub reloaded: Option<Reloaded>,
}

impl Step {
    /// Applies `u` before the next tick.
    pub fn apply(&mut self, u: Update) -> Applied {
        let feedback = self.controller.policy_mut().feedback_mut().ok_or("this policy has no feedback");
        let (flags, result) = match u {
            Update::Params(p) => {
                self.params = p;
                (0, Ok(()))
            }
            Update::Reload(r) => {
                let (gain, lag_s) = (r.gains.g, r.lag.as_ref().map(|l| l.tau));
                let (gains_refused, lag_refused) = match feedback {
                    Ok(f) => (f.set_gains(r.gains).err(), r.lag.and_then(|l| f.set_lag(l).err())),
                    Err(none) => (Some(none), lag_s.map(|_| none)),
                };
                let limits_refused = self.controller.set_limits(r.limits).err();
                let reloaded = Reloaded { gain, lag_s, gains_refused, lag_refused, limits_refused };
                return Applied { flags: tick_flags::RELOADED, refused: reloaded.refused(), reloaded: Some(reloaded) };
            }
            Update::Gain(g) => (0, feedback.and_then(|f| f.set_gain(g))),
            Update::FeedbackOn { params, gain } => {
                let r = feedback.and_then(|f| f.set_gain(gain));
                if r.is_ok() {
                    self.params = params;
                }
                (0, r)
            }
            // Flagged even when refused: a replay redoes the request and meets the same refusal.
            Update::Calibrate => (tick_flags::CALIBRATE, feedback.and_then(|f| f.calibrate())),
            // A recording's HOLDING flag redoes both.
            Update::Start => (0, self.controller.request_start()),
            Update::Hold => {
                self.controller.request_hold();
                (0, Ok(()))
            }
        };
        Applied { flags, refused: result.err(), reloaded: None }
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

/// What the loop carries from one tick to the next.
struct Carry {
    stats: LoopStats,
    /// The newest state read, and when this loop first saw it (the simulator's clock is its
    /// own, so a state's age counts from here).
    latest: Option<RobotState>,
    latest_ns: u64,
    /// The last target's sequence number.
    seq: u64,
    /// The faults of the last tick whose faults were reported.
    faults_before: u32,
    /// Deadlines missed since the last telemetry.
    overruns_window: u64,
    /// The newest deadline counted as missed, ns (each is counted once while catching up).
    missed_until: u64,
    /// The state port failed on the last read (reported once per failure).
    port_failed: bool,
    /// The tick-record port failed (reported once).
    records_failed: bool,
    /// The next deadline, telemetry and watchdog ping, ns.
    next: u64,
    next_telemetry: u64,
    next_watchdog: u64,
    /// The calibration as last reported.
    calibration: CalibrationState,
    /// The last tick's record stage (the record carries the stage of the tick before it).
    record_ns: u64,
    /// The lifecycle as last reported.
    lifecycle: Lifecycle,
}

impl Carry {
    /// A state read at `now_ns`: the newest, counted if malformed (the tick then holds on it).
    fn saw(&mut self, s: RobotState, now_ns: u64) {
        self.stats.malformed_states += u64::from(!s.is_valid());
        self.latest = Some(s);
        self.latest_ns = now_ns;
    }
}

/// How the state read went: the wake-up's lateness, when the read began (the stage's start),
/// and whether the port failed.
struct Read {
    wake_late_ns: u64,
    start_ns: u64,
    failed: bool,
}

/// Real time: sleeps to the deadline, then reads the newest state, if one came.
fn read_state<C: Clock, S: StateInput>(c: &mut Carry, clock: &mut C, states: &mut S) -> Read {
    clock.sleep_until(c.next);
    let now = clock.now_ns();
    let mut failed = false;
    match states.latest() {
        Ok(Some(s)) => c.saw(s, now),
        Ok(None) => {}
        Err(_) => failed = true,
    }
    Read { wake_late_ns: now.saturating_sub(c.next), start_ns: now, failed }
}

impl Loop {
    /// Ticks until `ports.stop` is set; returns the run's timing statistics.
    pub fn run<C: Clock, S: StateInput, T: TargetOutput, R: TickRecords>(
        mut self,
        ports: Ports<'_, C, S, T, R>,
    ) -> LoopStats {
        let Ports { mut clock, mut states, mut targets, mut records, updates, events, stop, mut watchdog } = ports;
        let dt = self.period_ns as f64 * 1e-9;
        let lockstep = self.mode == Mode::Lockstep;
        let next = clock.now_ns() + self.period_ns;
        let mut c = Carry {
            stats: LoopStats::new(),
            latest: None,
            latest_ns: 0,
            seq: 0,
            faults_before: 0,
            overruns_window: 0,
            missed_until: 0,
            port_failed: false,
            records_failed: false,
            next,
            next_telemetry: next + 1_000_000_000,
            next_watchdog: next,
            calibration: CalibrationState::Idle,
            record_ns: 0,
            lifecycle: self.step.controller.lifecycle(),
        };
        while !stop.load(Ordering::Relaxed) {
            let read = if lockstep {
                self.wait_for_state(&mut c, &mut clock, &mut states, stop)
            } else {
                read_state(&mut c, &mut clock, &mut states)
            };
            let read_ns = clock.now_ns().saturating_sub(read.start_ns);
            if read.failed {
                // Nothing read from a failed port can be trusted: tick as if no state came.
                c.latest = None;
                if !c.port_failed {
                    send(&events, Event::PortFailed("robot state input"));
                }
            }
            c.port_failed = read.failed;
            let wake = clock.now_ns();
            let (mut updated, update_flags) = self.apply_updates(&updates, &events);
            let age_ns = if c.latest.is_some() { wake.saturating_sub(c.latest_ns) } else { u64::MAX };
            let out = self.step.tick(c.latest.as_ref(), age_ns as f64 * 1e-9, dt);
            let publish_start = clock.now_ns();
            if out.send {
                self.publish(&mut c, &out, publish_start, &mut targets, &events);
            }
            let published = clock.now_ns();
            let [encode, feedback, decode, ik] = out.stage_ns;
            let stage_ns =
                [read_ns, encode, feedback, decode, ik, published.saturating_sub(publish_start), c.record_ns];
            let flags = self.flags(&c, &out, update_flags);
            updated |= self.report_lifecycle(&mut c, &events);
            let tick = c.stats.ticks + 1;
            let record =
                self.tick_record(tick, &out, c.seq, c.latest.map(|s| s.seq), age_ns, flags, stage_ns, &mut clock);
            if records.send(&record).is_err() && !c.records_failed {
                send(&events, Event::PortFailed("tick record output"));
                c.records_failed = true;
            }
            let done = clock.now_ns();
            c.record_ns = done.saturating_sub(published);
            c.stats.record_stages(&[read_ns, encode, feedback, decode, ik, stage_ns[5], c.record_ns]);
            c.stats.record(read.wake_late_ns, done.saturating_sub(wake), if age_ns == u64::MAX { 0 } else { age_ns });
            updated |= self.report_faults_and_calibration(&mut c, &out, &events);
            if let Some(w) = watchdog.as_mut() {
                if wake >= c.next_watchdog {
                    (w.ping)();
                    c.next_watchdog = wake + w.interval_ns;
                }
            }
            self.send_telemetry(&mut c, &out, wake, updated, &events);
            if !lockstep {
                self.pace(&mut c, &mut clock, &events);
            }
        }
        c.stats
    }

    /// Lockstep: waits for a new state, at most the stale limit past [`LOCKSTEP_PAUSE`] (then
    /// it ticks anyway, so that the fault is raised and no target sent). The read is the end of
    /// the wait, not compute, so its stage starts when the wait returns.
    fn wait_for_state<C: Clock, S: StateInput>(
        &self,
        c: &mut Carry,
        clock: &mut C,
        states: &mut S,
        stop: &AtomicBool,
    ) -> Read {
        let limit_ns = (self.step.controller.limits.stale_after_s * 1e9) as u64 + LOCKSTEP_PAUSE.as_nanos() as u64;
        let waited = clock.now_ns();
        let mut failed = false;
        loop {
            let left = (waited + limit_ns).saturating_sub(clock.now_ns());
            match states.wait_latest(Duration::from_nanos(left)) {
                Ok(Some(s)) if c.latest.is_none_or(|l| s.seq != l.seq) => {
                    c.saw(s, clock.now_ns());
                    break;
                }
                Ok(_) => {}
                Err(_) => {
                    failed = true;
                    break;
                }
            }
            if left == 0 || stop.load(Ordering::Relaxed) {
                break;
            }
        }
        Read { wake_late_ns: 0, start_ns: clock.now_ns(), failed }
    }

    /// Applies the side thread's updates; whether there were any, and the [`tick_flags`] a
    /// replay needs to redo them.
    fn apply_updates(&mut self, updates: &Receiver<Update>, events: &Sender<Event>) -> (bool, u32) {
        let (mut updated, mut flags) = (false, 0);
        while let Ok(u) = updates.try_recv() {
            updated = true;
            let applied = self.step.apply(u);
            flags |= applied.flags;
            if let Some(r) = applied.reloaded {
                send(events, Event::Reloaded(r));
            } else if let Some(why) = applied.refused {
                send(events, Event::UpdateRefused(why));
            }
        }
        (updated, flags)
    }

    /// Publishes the tick's target, stamped `now` and naming the state it answers.
    fn publish<T: TargetOutput>(
        &self,
        c: &mut Carry,
        out: &TickOutput,
        now: u64,
        targets: &mut T,
        events: &Sender<Event>,
    ) {
        c.seq += 1;
        let t = PdTarget {
            seq: c.seq,
            stamp_ns: now,
            state_seq: c.latest.map(|s| s.seq).unwrap_or(0),
            handling_ns: if c.latest.is_some() { now.saturating_sub(c.latest_ns) } else { 0 },
            q: out.q,
            qd: out.qd,
            ..Default::default()
        };
        if targets.send(t).is_err() {
            send(events, Event::PortFailed("target output"));
        }
    }

    /// The tick record's [`tick_flags`].
    fn flags(&self, c: &Carry, out: &TickOutput, update_flags: u32) -> u32 {
        let mut flags = update_flags;
        if c.latest.is_some() {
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
        flags
    }

    /// Reports a refused start and a change of lifecycle; whether there was one.
    fn report_lifecycle(&mut self, c: &mut Carry, events: &Sender<Event>) -> bool {
        let mut changed = false;
        if let Some(r) = self.step.controller.take_start_refusal() {
            send(events, Event::StartRefused(r));
            changed = true;
        }
        if self.step.controller.lifecycle() != c.lifecycle {
            c.lifecycle = self.step.controller.lifecycle();
            send(events, Event::Lifecycle(c.lifecycle));
            changed = true;
        }
        changed
    }

    /// Reports changed faults and a calibration's start, result or refusal; whether the
    /// calibration changed (the snapshot must then show it).
    fn report_faults_and_calibration(&self, c: &mut Carry, out: &TickOutput, events: &Sender<Event>) -> bool {
        if out.faults != c.faults_before {
            send(events, Event::Faults { now: out.faults, before: c.faults_before });
            c.faults_before = out.faults;
        }
        let Some(f) = self.step.controller.policy().feedback().map(|f| f.status()) else { return false };
        if f.calibration == c.calibration {
            return false;
        }
        // Progress is not news; a start, a result or a refusal is.
        let progress_only = matches!(
            (c.calibration, f.calibration),
            (CalibrationState::Running { .. }, CalibrationState::Running { .. })
        );
        c.calibration = f.calibration;
        if progress_only {
            return false;
        }
        send(events, Event::Calibration(c.calibration));
        let lead_s = self.step.controller.limits.max_tool_lead_s;
        if let CalibrationState::Done { tau, .. } = c.calibration {
            if tau >= lead_s {
                send(events, Event::LagExceedsToolLead { tau, lead_s });
            }
        }
        true
    }

    /// Sends the side thread a snapshot once a second, after a change, and at 10 Hz while
    /// holding (so that a start is decided on a recent distance).
    fn send_telemetry(&self, c: &mut Carry, out: &TickOutput, wake: u64, updated: bool, events: &Sender<Event>) {
        let holding = c.lifecycle == Lifecycle::Holding;
        if !(wake >= c.next_telemetry || updated || (holding && wake + 900_000_000 >= c.next_telemetry)) {
            return;
        }
        let mut t = self.telemetry(&c.stats, out.faults);
        if c.overruns_window > 0 {
            t.faults |= fault::OVERRUN;
        }
        t.phase = self.step.controller.phase().unwrap_or(f64::NAN);
        let d: f64 = (0..3).map(|a| (out.desired_pos[a] - out.measured_pos[a]).powi(2)).sum::<f64>().sqrt();
        t.tracking_error = if d.is_finite() { d } else { -1.0 };
        send(events, Event::Telemetry(t));
        c.overruns_window = 0;
        c.next_telemetry = wake + 1_000_000_000;
    }

    /// Real time: the next deadline. Past it (an overrun, a late wake-up), the loop catches up:
    /// it ticks the deadlines it missed at once, in order, each flowing one period, so that the
    /// latent keeps wall time, as the robot did meanwhile. Behind by more than the stale limit
    /// (the process was stopped), it skips them instead, and the latent waits the stall out
    /// (the feedback meets the robot where it is). The grid stays where it was.
    fn pace<C: Clock>(&self, c: &mut Carry, clock: &mut C, events: &Sender<Event>) {
        let p = self.period_ns;
        c.next += p;
        let now = clock.now_ns();
        if now < c.next {
            return;
        }
        let behind = (now - c.next) / p + 1;
        let newest = c.next + (behind - 1) * p;
        let missed = if c.missed_until >= c.next { (newest - c.missed_until) / p } else { behind };
        c.missed_until = newest;
        let stale_ns = (self.step.controller.limits.stale_after_s * 1e9) as u64;
        let skipped = if behind > (stale_ns / p).max(1) { behind } else { 0 };
        c.next += skipped * p;
        c.stats.overruns += missed;
        c.stats.skipped += skipped;
        c.overruns_window += missed;
        if missed > 0 || skipped > 0 {
            send(events, Event::Overrun { missed, skipped });
        }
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
            gain: policy.feedback().map(|f| f.status().gain).unwrap_or(0.0),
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
        let fb = self.step.controller.policy().feedback().map(|f| f.status());
        let mut t = Telemetry {
            version: ipc_types::VERSION,
            faults,
            rate_hz: 1e9 / self.period_ns as f64,
            mode: self.mode.into(),
            policy: self.step.controller.policy().kind().into(),
            feedback_on: self.step.params.feedback as u32,
            lifecycle: self.step.controller.lifecycle().into(),
            start_distance_rad: self.step.controller.start_distance_rad(),
            start_joint: self.step.controller.start_joint() as u32,
            state_flags: self.step.controller.state_flags(),
            max_start_distance_rad: self.step.controller.lifecycle_config().max_start_distance_rad,
            calibration_progress: match fb.map(|f| f.calibration) {
                Some(isochron_control::feedback::CalibrationState::Running { progress }) => progress,
                _ => 0.0,
            },
            phase_period: self.step.controller.policy().phase_period().unwrap_or(0.0),
            feedback_gain: fb.map(|f| f.gain).unwrap_or(0.0),
            lag_source: fb.map(|f| f.lag_source.into()).unwrap_or(0),
            calibration: fb.map(|f| f.calibration.status().into()).unwrap_or(0),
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
#[path = "loop_tests.rs"]
mod tests;
