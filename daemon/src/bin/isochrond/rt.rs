//! The real-time loop thread. After start-up it only reads the newest state from shared
//! memory, runs the tick, writes the target, records timings into preallocated histograms and
//! talks to the side thread over bounded channels with non-blocking sends. (The ONNX graphs,
//! evaluated by tract, allocate their small tensors per call; see docs/RESULTS.md.)

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use crossbeam_channel::{Receiver, Sender, TrySendError};
use ipc_types::{PdTarget, RobotState, Telemetry, clock, fault, ports};
use isochron::control::{Controller, Limits};
use isochron::feedback::{CalibrationState, Lag};
use isochron::policy::{Gains, TickParams};
use isochron::stats::LoopStats;

use crate::notify::Watchdog;

/// Changes the side thread asks of the loop.
#[derive(Debug, Clone)]
pub enum Update {
    Params(TickParams),
    /// The whole feedback shape (SIGHUP).
    Gains(Gains),
    /// A new full gain g that keeps the shape (`isochronctl feedback on --gain`).
    Gain(f64),
    /// A lag set by hand (SIGHUP with `lag_s`).
    Lag(Lag),
    /// Measure the lag now.
    Calibrate,
    Limits(Limits),
}

/// What the loop tells the side thread (formatted there, not here).
#[derive(Debug, Clone, Copy)]
pub enum Event {
    Telemetry(Telemetry),
    /// One tick, when recording (`--record`).
    Tick {
        state_seq: u64,
        sim_time: f64,
        phase: f64,
        desired: [f64; 3],
        faults: u32,
    },
    Overrun {
        missed: u64,
    },
    Faults {
        now: u32,
        before: u32,
    },
    /// The lag calibration changed state (started, finished, refused).
    Calibration(CalibrationState),
}

pub struct Loop {
    pub controller: Controller,
    pub params: TickParams,
    pub period_ns: u64,
    pub lockstep: bool,
    /// Per-tick records go to this channel (recording on).
    pub ticks: Option<Sender<Event>>,
}

fn send<T>(tx: &Sender<T>, v: T) {
    match tx.try_send(v) {
        Ok(()) | Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {}
    }
}

impl Loop {
    pub fn run(
        mut self,
        states: ports::Receiver<RobotState>,
        targets: ports::Sender<PdTarget>,
        updates: Receiver<Update>,
        events: Sender<Event>,
        stop: Arc<AtomicBool>,
        watchdog: Option<Watchdog>,
    ) -> LoopStats {
        let mut stats = LoopStats::new();
        let dt = self.period_ns as f64 * 1e-9;
        let mut latest: Option<RobotState> = None;
        let mut latest_ns = 0u64;
        let mut seq = 0u64;
        let mut faults_before = 0u32;
        let mut overruns_window = 0u64;
        let mut next = clock::now_ns() + self.period_ns;
        let mut next_telemetry = next + 1_000_000_000;
        let mut next_watchdog = next;
        let mut calibration = CalibrationState::Idle;
        while !stop.load(Ordering::Relaxed) {
            let wake_late;
            if self.lockstep {
                // Tick once per new state. With none for longer than the stale limit, tick
                // anyway, so the fault is raised and the hold target sent.
                let stale_ns = (self.controller.limits.stale_after_s * 1e9) as u64;
                let waited = clock::now_ns();
                loop {
                    let left = (waited + stale_ns).saturating_sub(clock::now_ns());
                    match states.wait_latest(std::time::Duration::from_nanos(left)) {
                        Ok(Some(s)) if latest.is_none_or(|l| s.seq != l.seq) => {
                            latest = Some(s);
                            latest_ns = clock::now_ns();
                            break;
                        }
                        Ok(_) => {}
                        Err(_) => {
                            latest = None;
                            break;
                        }
                    }
                    if left == 0 || stop.load(Ordering::Relaxed) {
                        break;
                    }
                }
                wake_late = 0;
            } else {
                clock::sleep_until(next);
                let now = clock::now_ns();
                wake_late = now.saturating_sub(next);
                match states.latest() {
                    Ok(Some(s)) => {
                        latest = Some(s);
                        latest_ns = now;
                    }
                    Ok(None) => {}
                    Err(_) => latest = None,
                }
            }
            let wake = clock::now_ns();
            let mut updated = false;
            while let Ok(u) = updates.try_recv() {
                updated = true;
                let policy = self.controller.policy_mut();
                match u {
                    Update::Params(p) => self.params = p,
                    Update::Gains(g) => policy.set_gains(g),
                    Update::Gain(g) => {
                        let _ = policy.set_gain(g);
                    }
                    Update::Lag(l) => policy.set_lag(l),
                    Update::Calibrate => {
                        let _ = policy.calibrate();
                    }
                    Update::Limits(l) => self.controller.limits = l,
                }
            }
            // The state's age counts from when this loop first saw it: the simulator's clock
            // is its own.
            let age_ns = if latest.is_some() { wake.saturating_sub(latest_ns) } else { u64::MAX };
            let out = self.controller.tick(latest.as_ref(), age_ns as f64 * 1e-9, dt, &self.params);
            if out.send {
                seq += 1;
                let t = PdTarget {
                    seq,
                    state_seq: latest.map(|s| s.seq).unwrap_or(0),
                    q: out.q,
                    qd: out.qd,
                    ..Default::default()
                };
                let _ = targets.send(t);
            }
            let compute = clock::now_ns().saturating_sub(wake);
            if let Some(tx) = &self.ticks {
                let (state_seq, sim_time) = latest.map(|s| (s.seq, s.sim_time)).unwrap_or((0, f64::NAN));
                send(
                    tx,
                    Event::Tick { state_seq, sim_time, phase: out.phase, desired: out.desired_pos, faults: out.faults },
                );
            }
            stats.record(wake_late, compute, if age_ns == u64::MAX { 0 } else { age_ns });
            if out.faults != faults_before {
                send(&events, Event::Faults { now: out.faults, before: faults_before });
                faults_before = out.faults;
            }
            if let Some(f) = self.controller.policy().feedback() {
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
                }
            }
            if let Some(w) = &watchdog {
                if wake >= next_watchdog {
                    w.ping();
                    next_watchdog = wake + w.interval_ns;
                }
            }
            // After a change the side thread's snapshot must show what the loop now uses.
            if wake >= next_telemetry || updated {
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
            if !self.lockstep {
                next += self.period_ns;
                let now = clock::now_ns();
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

    fn telemetry(&self, stats: &LoopStats, faults: u32) -> Telemetry {
        let fb = self.controller.policy().feedback();
        Telemetry {
            version: ipc_types::VERSION,
            faults,
            ticks: stats.ticks,
            overruns: stats.overruns,
            rate_hz: 1e9 / self.period_ns as f64,
            feedback_on: self.params.feedback as u32,
            policy: (self.controller.policy().name() == "dmp") as u32,
            feedback_gain: fb.map(|f| f.gain).unwrap_or(0.0),
            lag_source: fb.map(|f| f.lag_source as u32).unwrap_or(0),
            calibration: fb.map(|f| f.calibration.code()).unwrap_or(0),
            lag_s: fb.map(|f| f.lag).unwrap_or(0.0),
            phase_bias: fb.map(|f| f.phase_bias).unwrap_or(0.0),
            phase_residual: fb.map(|f| f.phase_residual).unwrap_or(0.0),
            gain_schedule: fb.map(|f| f.schedule).unwrap_or(0.0),
            speed: self.params.speed,
            scale: self.params.scale,
            phase: 0.0,
            tracking_error: 0.0,
            wake_latency: LoopStats::percentiles(&stats.wake_latency),
            compute: LoopStats::percentiles(&stats.compute),
            state_age: LoopStats::percentiles(&stats.state_age),
        }
    }
}
