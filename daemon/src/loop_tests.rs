//! The real loop on a fake clock and a scripted robot: stale states, overruns, updates and the
//! watchdog, without processes or sleeps.

use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::atomic::AtomicUsize;

use ipc_types::PolicyKind;
use ur5e::JointVec;

use super::*;
use isochron_control::controller::home_orientation;
use isochron_control::policy::Policy;
use isochron_model::eval::EvalError;
use isochron_model::observe::Observation;

const PERIOD_NS: u64 = 20_000_000;

/// Asks for the tool to stay where it is measured (the tests are about the loop).
struct Stay;

impl Policy for Stay {
    fn reset(&mut self, _x: &[f64]) -> Result<(), EvalError> {
        Ok(())
    }
    fn tick(&mut self, x: &[f64], _dt: f64, _p: &TickParams, out: &mut [f64]) -> Result<(), EvalError> {
        out[..3].copy_from_slice(&x[..3]);
        out[3..].fill(0.0);
        Ok(())
    }
    fn phase(&self) -> f64 {
        0.0
    }
    fn kind(&self) -> PolicyKind {
        PolicyKind::Dmp
    }
}

/// Virtual time shared by the clock and the robot; the run stops at `end_ns`.
struct World {
    now: Cell<u64>,
    end_ns: u64,
    /// The robot publishes no state in [from, until) (a vanished peer).
    silent: Cell<(u64, u64)>,
    /// Sending the target with this seq takes this long (an overrun).
    slow_send: Cell<(u64, u64)>,
    /// Lockstep: how long the simulator takes from a target to the next state.
    round_trip_ns: Cell<u64>,
    seq: Cell<u64>,
    /// Lockstep: a state is waiting (published after the last target).
    pending: Cell<bool>,
    targets: RefCell<Vec<(u64, PdTarget)>>,
    records: RefCell<Vec<TickRecord>>,
}

impl World {
    fn new(end_s: f64) -> Rc<Self> {
        Rc::new(Self {
            now: Cell::new(1_000_000_000),
            end_ns: 1_000_000_000 + (end_s * 1e9) as u64,
            silent: Cell::new((0, 0)),
            slow_send: Cell::new((0, 0)),
            round_trip_ns: Cell::new(0),
            seq: Cell::new(0),
            pending: Cell::new(true),
            targets: RefCell::new(vec![]),
            records: RefCell::new(vec![]),
        })
    }

    fn t(&self) -> u64 {
        self.now.get() - 1_000_000_000
    }

    fn state(&self) -> Option<RobotState> {
        let (from, until) = self.silent.get();
        if (from..until).contains(&self.t()) {
            return None;
        }
        self.seq.set(self.seq.get() + 1);
        let q = JointVec::from(ur5e::HOME);
        let p = ur5e::tool_pose(&q).translation.vector;
        Some(RobotState {
            seq: self.seq.get(),
            sim_time: self.t() as f64 * 1e-9,
            q: ur5e::HOME,
            tool_pos: [p.x, p.y, p.z],
            flags: 0,
            ..Default::default()
        })
    }
}

struct FakeClock<'a> {
    world: Rc<World>,
    stop: &'a AtomicBool,
}

impl Clock for FakeClock<'_> {
    fn now_ns(&mut self) -> u64 {
        if self.world.now.get() >= self.world.end_ns {
            self.stop.store(true, Ordering::Relaxed);
        }
        self.world.now.get()
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        self.world.now.set(self.world.now.get().max(deadline_ns));
    }
}

struct FakeStates(Rc<World>);

impl StateInput for FakeStates {
    type Error = &'static str;

    fn latest(&mut self) -> Result<Option<RobotState>, Self::Error> {
        Ok(self.0.state())
    }

    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<RobotState>, Self::Error> {
        // Lockstep: a state only after a target, as the lockstep simulator does.
        if self.0.pending.replace(false) {
            if let Some(s) = self.0.state() {
                return Ok(Some(s));
            }
        }
        self.0.now.set(self.0.now.get() + timeout.as_nanos() as u64);
        Ok(None)
    }
}

struct FakeTargets(Rc<World>);

impl TargetOutput for FakeTargets {
    type Error = &'static str;

    fn send(&mut self, target: PdTarget) -> Result<(), Self::Error> {
        let (seq, takes) = self.0.slow_send.get();
        if target.seq == seq {
            self.0.now.set(self.0.now.get() + takes);
        }
        self.0.targets.borrow_mut().push((self.0.t(), target));
        self.0.now.set(self.0.now.get() + self.0.round_trip_ns.get());
        self.0.pending.set(true);
        Ok(())
    }
}

struct FakeRecords(Rc<World>);

impl TickRecords for FakeRecords {
    type Error = &'static str;

    fn send(&mut self, record: &TickRecord) -> Result<(), Self::Error> {
        self.0.records.borrow_mut().push(*record);
        Ok(())
    }
}

fn controller() -> Controller {
    let names: Vec<String> = ["x", "y", "z", "vx", "vy", "vz"].iter().map(|s| s.to_string()).collect();
    let obs = Observation::new(&names, &[0.0; 6], None).unwrap();
    Controller::new(Box::new(Stay), obs, Limits::default(), home_orientation())
}

struct Run {
    stats: LoopStats,
    events: Vec<Event>,
    pings: usize,
}

fn run(world: &Rc<World>, mode: Mode, updates: &[Update], watchdog_ns: Option<u64>) -> Run {
    let stop = AtomicBool::new(false);
    let (update_tx, update_rx) = crossbeam_channel::bounded(16);
    for u in updates {
        update_tx.send(u.clone()).unwrap();
    }
    let (event_tx, event_rx) = crossbeam_channel::bounded(10_000);
    let pings = Arc::new(AtomicUsize::new(0));
    let counter = pings.clone();
    let watchdog = watchdog_ns.map(|interval_ns| Watchdog {
        interval_ns,
        ping: Box::new(move || {
            counter.fetch_add(1, Ordering::Relaxed);
        }),
    });
    let looped =
        Loop { step: Step { controller: controller(), params: TickParams::default() }, period_ns: PERIOD_NS, mode };
    let stats = looped.run(Ports {
        clock: FakeClock { world: world.clone(), stop: &stop },
        states: FakeStates(world.clone()),
        targets: FakeTargets(world.clone()),
        records: FakeRecords(world.clone()),
        updates: update_rx,
        events: event_tx,
        stop: &stop,
        watchdog,
    });
    Run { stats, events: event_rx.try_iter().collect(), pings: pings.load(Ordering::Relaxed) }
}

#[test]
fn realtime_ticks_on_deadlines_and_answers_each_state() {
    let world = World::new(2.0);
    let r = run(&world, Mode::Realtime, &[], None);
    let targets = world.targets.borrow();
    assert_eq!((r.stats.ticks, r.stats.overruns), (100, 0));
    assert_eq!(targets.len(), 100);
    // One target per 20 ms deadline, each answering the state read on that tick.
    for (k, (t, target)) in targets.iter().enumerate() {
        assert_eq!(*t, (k as u64 + 1) * PERIOD_NS, "tick {k} at {t} ns");
        assert_eq!((target.seq, target.state_seq), (k as u64 + 1, k as u64 + 1));
        assert!(target.is_valid());
    }
    assert_eq!(r.stats.wake_latency.max(), 1, "a fake clock is never late (1 µs: the histogram's floor)");
}

#[test]
fn a_silent_robot_raises_stale_gets_no_target_and_recovers() {
    let world = World::new(3.0);
    world.silent.set((1_000_000_000, 1_500_000_000));
    let r = run(&world, Mode::Realtime, &[], None);
    let faults: Vec<(u32, u32)> = r
        .events
        .iter()
        .filter_map(|e| match e {
            Event::Faults { now, before } => Some((*now, *before)),
            _ => None,
        })
        .collect();
    assert_eq!(faults, [(fault::STALE_STATE, 0), (0, fault::STALE_STATE)], "{:?}", r.events);
    let targets = world.targets.borrow();
    // Until the last state goes stale (100 ms) the targets answer it; from then on nothing
    // is sent (no target is bounded by a robot nobody measures) until the robot speaks again.
    let silent: Vec<_> = targets.iter().filter(|(t, _)| (1_000_000_000..1_500_000_000).contains(t)).collect();
    assert!(!silent.is_empty() && silent.iter().all(|(t, _)| *t <= 1_100_000_000 + PERIOD_NS), "{silent:?}");
    let last_seen = silent[0].1.state_seq;
    assert!(silent.iter().all(|(_, tg)| tg.state_seq == last_seen));
    let after = targets.iter().filter(|(t, _)| *t >= 1_500_000_000).count();
    assert!(after >= 70, "targets resume once states do: {after}");
}

#[test]
fn an_overrun_is_caught_up_tick_by_tick_on_the_grid() {
    let world = World::new(2.0);
    // Sending target 10 takes 50 ms: deadlines 11 and 12 pass before the loop can tick them.
    world.slow_send.set((10, 50_000_000));
    let r = run(&world, Mode::Realtime, &[], None);
    assert_eq!((r.stats.overruns, r.stats.skipped), (2, 0));
    assert!(r.events.iter().any(|e| matches!(e, Event::Overrun { missed: 2, skipped: 0 })), "{:?}", r.events);
    let targets = world.targets.borrow();
    // Ticks 11 and 12 run at once, late; 13 is back on the 20 ms grid.
    let after: Vec<u64> = targets.iter().skip(10).take(3).map(|(t, _)| *t).collect();
    assert_eq!(after, [10 * PERIOD_NS + 50_000_000, 10 * PERIOD_NS + 50_000_000, 13 * PERIOD_NS]);
    // Every deadline got its tick, each flowing one period: the latent keeps wall time.
    assert_eq!(r.stats.ticks, 100);
}

#[test]
fn a_stall_beyond_the_stale_limit_is_skipped_not_caught_up() {
    let world = World::new(2.0);
    // 500 ms in one send (the process stopped): 25 deadlines pass, more than the stale
    // limit's 5 periods; the loop skips them and resumes on the grid.
    world.slow_send.set((10, 500_000_000));
    let r = run(&world, Mode::Realtime, &[], None);
    assert_eq!((r.stats.overruns, r.stats.skipped), (25, 25));
    let targets = world.targets.borrow();
    let after: Vec<u64> = targets.iter().skip(10).take(2).map(|(t, _)| *t).collect();
    assert_eq!(after, [36 * PERIOD_NS, 37 * PERIOD_NS]);
    assert_eq!(r.stats.ticks, 100 - 25);
}

#[test]
fn updates_apply_before_the_tick_and_show_in_the_next_telemetry() {
    let world = World::new(0.1);
    let p = TickParams { speed: 0.5, scale: 1.2, feedback: false };
    let mut limits = Limits::default();
    limits.stale_after_s = 0.5;
    let gains = isochron_control::feedback::Gains::uniform(1.0, 3, 1);
    let r =
        run(&world, Mode::Realtime, &[Update::Params(p), Update::Reload(Reload { gains, lag: None, limits })], None);
    let Some(Event::Telemetry(t)) = r.events.iter().find(|e| matches!(e, Event::Telemetry(_))) else {
        panic!("no telemetry after an update: {:?}", r.events)
    };
    assert_eq!((t.speed, t.scale, t.feedback_on, t.ticks), (0.5, 1.2, 0, 1));
    assert_eq!((t.mode(), t.policy()), (Ok(Mode::Realtime), Ok(PolicyKind::Dmp)));
    assert_eq!(t.rate_hz, 50.0);
}

#[test]
fn the_watchdog_is_pinged_from_the_loop_at_its_interval() {
    let world = World::new(2.0);
    let r = run(&world, Mode::Realtime, &[], Some(100_000_000));
    assert_eq!(r.pings, 20);
    let world = World::new(2.0);
    assert_eq!(run(&world, Mode::Realtime, &[], None).pings, 0);
}

#[test]
fn lockstep_ticks_once_per_state_and_on_the_stale_limit_without_one() {
    let world = World::new(1.0);
    world.round_trip_ns.set(1_000_000);
    let r = run(&world, Mode::Lockstep, &[], None);
    // A state 1 ms after each target: a tick per state, as fast as the pair runs, each
    // target answering the state before it.
    assert_eq!(r.stats.ticks, 1000);
    let targets = world.targets.borrow();
    assert!(targets.iter().enumerate().all(|(k, (_, t))| t.state_seq == k as u64 + 1));
    assert!(!r.events.iter().any(|e| matches!(e, Event::Faults { .. })), "{:?}", r.events);
    drop(targets);
    let world = World::new(10.0);
    world.silent.set((0, u64::MAX));
    let r = run(&world, Mode::Lockstep, &[], None);
    // With no state at all: one tick per stale limit (100 ms) past the pause a robot may take
    // for a recorder (2 s), each raising the fault, and nothing sent (no safe target without a
    // measurement).
    assert_eq!(super::LOCKSTEP_PAUSE, Duration::from_secs(2));
    assert_eq!(r.stats.ticks, 5, "at 2.1, 4.2, 6.3 and 8.4 s, and as the run ends at 10 s");
    assert!(world.targets.borrow().is_empty());
    assert!(r.events.iter().any(|e| matches!(e, Event::Faults { now: fault::STALE_STATE, .. })));
}

#[test]
fn every_tick_is_recorded_with_what_it_read_computed_and_sent() {
    let world = World::new(1.0);
    world.silent.set((400_000_000, 600_000_000));
    let p = TickParams { speed: 0.5, scale: 1.0, feedback: false };
    let r = run(&world, Mode::Realtime, &[Update::Params(p)], None);
    let records = world.records.borrow();
    let targets = world.targets.borrow();
    assert_eq!(records.len() as u64, r.stats.ticks);
    assert!(records.iter().enumerate().all(|(k, rec)| rec.seq == k as u64 + 1 && rec.version == ipc_types::VERSION));
    // Each sent target is in its tick's record, bit for bit, with the state it answered.
    let sent: Vec<&TickRecord> = records.iter().filter(|r| r.flags & tick_flags::SENT != 0).collect();
    assert_eq!(sent.len(), targets.len());
    for (rec, (_, t)) in sent.iter().zip(targets.iter()) {
        assert_eq!((rec.target_seq, rec.state_seq, rec.target_q, rec.target_qd), (t.seq, t.state_seq, t.q, t.qd));
    }
    // The params in force, and the measured/desired observations (Stay: desired = measured).
    let first = &records[0];
    assert_eq!((first.speed, first.flags & tick_flags::FEEDBACK_ON, first.obs_dim), (0.5, 0, 6));
    assert_eq!(&first.desired[..3], &first.measured[..3]);
    // While the robot is silent the state ages; once stale, the record carries the fault.
    let stale: Vec<&TickRecord> = records.iter().filter(|r| r.faults & fault::STALE_STATE != 0).collect();
    assert!(!stale.is_empty() && stale.iter().all(|r| r.state_age_ns > 100_000_000), "{}", stale.len());
    assert!(stale.iter().all(|r| r.desired[0].is_nan()), "a hold computes no desired motion");
    // Every stage is timed, the record's own (the previous tick's) from the second tick on.
    assert!(records[1..].iter().all(|r| r.stage_ns.len() == ipc_types::STAGES.len()));
}

#[test]
fn a_calibration_request_is_flagged_on_the_tick_it_was_applied() {
    let world = World::new(0.1);
    let r = run(&world, Mode::Realtime, &[Update::Calibrate], None);
    let records = world.records.borrow();
    assert_eq!(records.len() as u64, r.stats.ticks);
    assert_ne!(records[0].flags & tick_flags::CALIBRATE, 0);
    assert!(records[1..].iter().all(|r| r.flags & tick_flags::CALIBRATE == 0));
}

#[test]
fn a_reload_reports_each_part_it_applied_and_each_it_refused() {
    let mut step = Step { controller: controller(), params: TickParams::default() };
    let gains = isochron_control::feedback::Gains::uniform(1.0, 3, 1);
    let lag = Some(isochron_control::feedback::Lag::by_hand(0.2, 3));
    let bad = Limits { max_target_lead_rad: 5.0, ..Limits::default() };
    let applied = step.apply(Update::Reload(Reload { gains: gains.clone(), lag: lag.clone(), limits: bad }));
    let r = applied.reloaded.expect("a reload reports what it applied");
    assert_eq!(r.limits_refused, Some("the new [limits] are out of range; keeping the old"));
    assert_eq!(step.controller.limits, Limits::default());
    // The DMP has no feedback: its gains and lag are refused, not dropped.
    assert_eq!(
        (r.gains_refused, r.lag_refused),
        (Some("this policy has no feedback"), Some("this policy has no feedback"))
    );
    assert_eq!((applied.refused, applied.flags), (r.limits_refused, tick_flags::RELOADED));
    let good = Limits { max_target_lead_rad: 0.2, ..Limits::default() };
    let r = step.apply(Update::Reload(Reload { gains, lag: None, limits: good.clone() })).reloaded.unwrap();
    assert_eq!((r.limits_refused, r.lag_refused, r.lag_s), (None, None, None), "no lag in the file: none to refuse");
    assert_eq!(step.controller.limits, good);
    assert!(step.apply(Update::Gain(2.0)).refused.is_some());
}
