//! The demo's analysis: read what was recorded (the run's MCAP and the processes' reports),
//! score it with `isochron_model::run_metrics`, and replay it through the controller.

use std::path::Path;

use std::collections::HashMap;

use anyhow::{Context, Result, bail};
use ipc_types::{CommandReply, Mode, state_flags, tick_flags};
use isochron_model::ModelCard;
use isochron_model::run_metrics::{self, PeriodicReference};
use isochron_record::{Recording, RecordingSummary};
use isochron_runtime::config::DaemonConfig;

use crate::replay::ReplayOptions;

use super::DemoArgs;
use super::windows::{RECOVERY_S, Windows};

/// One recorded state, as the scores read it.
struct Sample {
    t: f64,
    flags: u32,
    pos: [f64; 3],
    quat: [f64; 4],
    vel: [f64; 3],
    qd: [f64; 6],
}

/// One recorded tick: the simulated time of the state it used, its phases and faults.
struct TickRow {
    t: f64,
    phases: Vec<f64>,
    faults: u32,
}

/// One take of the demonstration, every `dt`: the tool (or rod head) positions, the rod's tail
/// for rod models, and its peak speed from t ≥ 5 s (on the cycle).
pub struct Demonstration {
    /// The trajectory id read.
    pub take: usize,
    pub pos: Vec<[f64; 3]>,
    /// The rod's tail at each sample (rod models only).
    pub tail: Option<Vec<[f64; 3]>>,
    pub dt: f64,
    peak_speed: f64,
}

/// The take the demo follows unless told: trajectory 0 for tool models (every run of the
/// lemniscate converges to one cycle); for rod models, whose takes differ as a conductor's
/// bars do, the first take the model did not train on.
pub fn default_take(card: &ModelCard) -> usize {
    if card.rod_length_m.is_some() { card.training.train_trajectories } else { 0 }
}

pub fn read_demonstration(path: &Path, card: &ModelCard, take: usize) -> Result<Demonstration> {
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("cannot read the demonstration {}", path.display()))?;
    let header = r.headers()?.clone();
    let col = |name: &str| {
        header.iter().position(|h| h == name).with_context(|| format!("{}: no column '{name}'", path.display()))
    };
    let (traj, t) = (col("trajectory")?, col("t")?);
    let rod = card.rod_length_m.is_some();
    let names: &[&str] = if rod {
        &["head_x", "head_y", "head_z", "vhead_x", "vhead_y", "vhead_z", "tail_x", "tail_y", "tail_z"]
    } else {
        &["x", "y", "z", "vx", "vy", "vz"]
    };
    let cols: Vec<usize> = names.iter().map(|n| col(n)).collect::<Result<_>>()?;
    let id = take.to_string();
    let (mut pos, mut tail, mut times) = (Vec::new(), Vec::new(), Vec::new());
    let mut peak: f64 = 0.0;
    for rec in r.records() {
        let rec = rec?;
        if rec.get(traj) != Some(id.as_str()) {
            continue;
        }
        let f = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        let tt = f(t);
        times.push(tt);
        pos.push([f(cols[0]), f(cols[1]), f(cols[2])]);
        if rod {
            tail.push([f(cols[6]), f(cols[7]), f(cols[8])]);
        }
        if tt >= 5.0 {
            peak = peak.max((f(cols[3]).powi(2) + f(cols[4]).powi(2) + f(cols[5]).powi(2)).sqrt());
        }
    }
    if pos.len() < 10 {
        bail!("{}: trajectory {take} has too few samples", path.display());
    }
    let tail = if let Some(length) = card.rod_length_m {
        // The rod the robot holds is the card's: the take must be of the same rod.
        let rows: Vec<f64> = pos.iter().zip(&tail).flat_map(|(h, t)| h.iter().chain(t).copied()).collect();
        let six: Vec<String> = names[..3].iter().chain(&names[6..]).map(|s| s.to_string()).collect();
        let origin = format!("{} (trajectory {take})", path.display());
        let measured = isochron_model::observe::rod_length(&six, &rows, &origin)?.unwrap_or(f64::NAN);
        if !((measured - length).abs() <= isochron_model::observe::RIGID_TOLERANCE * length) {
            bail!(
                "{origin}: its rod is {measured:.4} m from head to tail, the model's {length:.4} m \
                 (rod_length_m in the card): not the rod the model was trained on"
            );
        }
        Some(tail)
    } else {
        None
    };
    let dt = if times.len() > 1 { times[1] - times[0] } else { card.dt };
    Ok(Demonstration { take, pos, tail, dt, peak_speed: peak })
}

/// The tempo over one stretch of the run: its realised period and time-aligned error.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Stretch {
    pub from_s: f64,
    pub until_s: f64,
    /// Long enough to score (1.5 of the model's periods): else no period or error.
    pub scored: bool,
    pub period_s: Option<f64>,
    pub alignment: Option<run_metrics::Alignment>,
}

/// The figures the demo reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub feedback: bool,
    pub mode: String,
    /// RMS distance from the tool to the demonstrated figure-eight, outside the cut and the
    /// 3 s after it, from 5 s on (m). Time-free: it cannot see a slow robot.
    pub path_rmse_m: f64,
    /// The demonstration's period and the robot's, over the stretches before and after the
    /// cut (s), and their relative difference.
    pub demo_period_s: f64,
    pub period_s: f64,
    pub period_error: f64,
    /// The stretches scored: before the cut (from the end of the start-up calibration) and
    /// after it (5 s after it ends).
    pub stretches: Vec<Stretch>,
    /// Each latent phase's period (s) over the stretches scored, one cycle (2π/s′ of latent
    /// phase, s′ the decoder's phase scale) over its mean rate, against the model's 2π/(s′ω):
    /// the tempo the controller ran each rhythm at.
    pub phase_periods_s: Vec<f64>,
    pub model_periods_s: Vec<f64>,
    /// For rod models: how well the robot held the rod's pose.
    pub rod: Option<RodScores>,
    pub demo_peak_speed: f64,
    /// Peak tool speed in the 5 s after the cut ends, and its ratio to the demonstration's.
    pub recovery_peak_speed: f64,
    pub recovery_speed_ratio: f64,
    /// The farthest the tool strays from the demonstrated figure-eight in the 5 s after the cut
    /// (m): a desired motion that ran on during the cut makes the robot cut across to catch up.
    pub recovery_off_path_m: f64,
    /// Peak joint speed in the 5 s after the cut ends (rad/s), and the daemon's bound.
    pub recovery_peak_joint_speed: f64,
    pub max_joint_speed: f64,
    /// Ticks during the cut whose target was clamped (the LIMIT fault): the bound by the
    /// measured joints at work while the robot does not follow.
    pub limit_ticks_during_cut: usize,
    /// Latent phase advance during the cut (rad) against the open-loop ω·duration.
    pub phase_advance_during_cut: f64,
    pub open_loop_phase_advance: f64,
    pub cut_start: f64,
    pub cut_end: f64,
    /// The feedback's lag τ at the end of the run (s) and where it came from.
    pub lag_s: f64,
    pub lag_source: String,
    pub jitter: String,
    /// Messages the recorder lost (by sequence numbers), over every service.
    pub recording_lost: u64,
    /// The replay of the recording through the same controller.
    pub replay: Option<crate::replay::ReplayReport>,
    /// The IPC latency percentiles (µs) minus the daemon's handling: over iceoryx2 the
    /// simulator's (state published → its target received), through RTDE the bridge's (state
    /// package received → the package showing its target applied).
    pub ipc_latency_us: serde_json::Value,
}

/// How well a robot holding a rod followed the take's rod: RMS distance of the head from the
/// take's head path (m) and RMS angle between the rods (degrees, at the take's sample nearest
/// in head and tail), before the cut (from the end of the calibration) and from 3 s after it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RodScores {
    pub head_before_m: f64,
    pub head_after_m: f64,
    pub axis_before_deg: f64,
    pub axis_after_deg: f64,
}

/// Phase `i` at time t from the daemon's tick record.
fn phase_at(ticks: &[TickRow], i: usize, t: f64) -> f64 {
    tick_at(ticks, t).and_then(|r| r.phases.get(i).copied()).unwrap_or(f64::NAN)
}

/// The first tick at or after `t` (else the last), within a microsecond: simulated time sums
/// its steps, so the tick "at 7 s" is at 6.99999999999945 s, and a strict comparison would take
/// the next one, a tick's phase advance (0.025 rad) away.
fn tick_at(ticks: &[TickRow], t: f64) -> Option<&TickRow> {
    ticks.iter().find(|r| r.t >= t - 1e-6).or(ticks.last())
}

/// Scores the stretch [from, until) of the run, if it is long enough (else only its bounds).
fn stretch(run: &Run, r: &PeriodicReference, w: &Windows, (from, until): (f64, f64)) -> Stretch {
    let scored = w.scored((from, until));
    Stretch {
        from_s: from,
        until_s: until,
        scored,
        period_s: scored.then(|| run_metrics::period_between(&run.t, &run.pos, from, until)).flatten(),
        alignment: scored.then(|| run_metrics::time_aligned(&run.t, &run.pos, r, from, until)).flatten(),
    }
}

/// What was recorded, as the scores read it: the states up to the run's end, and the ticks
/// that had a state, at that state's simulated time.
struct Run {
    samples: Vec<Sample>,
    ticks: Vec<TickRow>,
    t: Vec<f64>,
    pos: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
}

impl Run {
    fn read(rec: &Recording, duration: f64, phases: usize) -> Self {
        let samples: Vec<Sample> = rec
            .states()
            .iter()
            .map(|s| &s.msg)
            .filter(|s| s.sim_time <= duration)
            .map(|s| Sample {
                t: s.sim_time,
                flags: s.flags,
                pos: s.tool_pos,
                quat: s.tool_quat,
                vel: s.tool_vel,
                qd: s.qd,
            })
            .collect();
        let sim_time: HashMap<u64, f64> = rec.states().iter().map(|s| (s.msg.seq, s.msg.sim_time)).collect();
        // Ticks without a state have no time: skip them.
        let ticks = rec
            .ticks()
            .iter()
            .map(|r| &r.msg)
            .filter(|r| r.flags & tick_flags::HAS_STATE != 0)
            .filter_map(|r| {
                sim_time.get(&r.state_seq).map(|&t| TickRow {
                    t,
                    phases: r.latent[..phases.min(r.latent.len())].to_vec(),
                    faults: r.faults,
                })
            })
            .collect();
        Self {
            t: samples.iter().map(|s| s.t).collect(),
            pos: samples.iter().map(|s| s.pos).collect(),
            vel: samples.iter().map(|s| s.vel).collect(),
            samples,
            ticks,
        }
    }

    /// The injected cut as the states show it: flagged from shortly before its start on
    /// (through RTDE the robot also reads as cut before its servo program plays, at the very
    /// start). NaN without one.
    fn cut(&self, anomaly_at: f64) -> (f64, f64) {
        let mut cut =
            self.samples.iter().filter(|s| s.flags & state_flags::CONTROL_CUT != 0 && s.t >= anomaly_at - 1.0);
        let first = cut.next().map(|s| s.t).unwrap_or(f64::NAN);
        (first, cut.last().map(|s| s.t).unwrap_or(first))
    }

    /// The samples with t in (from, until].
    fn after(&self, from: f64, until: f64) -> Vec<usize> {
        (0..self.t.len()).filter(|&k| self.t[k] > from && self.t[k] <= until).collect()
    }
}

/// The period over the scored stretches together (whole periods counted in each; NaN with
/// none), and each latent phase's period over them.
fn tempo(run: &Run, card: &ModelCard, stretches: &[Stretch]) -> (f64, Vec<f64>) {
    let scored: Vec<&Stretch> = stretches.iter().filter(|s| s.scored).collect();
    let (mut span, mut periods) = (0.0, 0.0);
    for st in &scored {
        let c = run_metrics::crossings_between(&run.t, &run.pos, st.from_s, st.until_s);
        if c.len() >= 2 {
            span += c[c.len() - 1] - c[0];
            periods += (c.len() - 1) as f64;
        }
    }
    let period = if periods > 0.0 { span / periods } else { f64::NAN };
    // One cycle of the decoded motion in latent phase (the decoder's features repeat every 2π/s′).
    let cycle = card.cycle().period();
    let phase_periods = (0..card.phases)
        .map(|i| {
            let (mut advance, mut time) = (0.0, 0.0);
            for st in &scored {
                let (Some(a), Some(b)) = (tick_at(&run.ticks, st.from_s), tick_at(&run.ticks, st.until_s)) else {
                    continue;
                };
                // Over the ticks' own times: a stretch's end may lie past the last tick.
                advance += b.phases.get(i).copied().unwrap_or(f64::NAN) - a.phases.get(i).copied().unwrap_or(f64::NAN);
                time += b.t - a.t;
            }
            if time > 0.0 { cycle * time / advance } else { f64::NAN }
        })
        .collect();
    (period, phase_periods)
}

/// For rod models: the head's and the rod's errors before the cut (from the calibration's end)
/// and after its recovery.
fn rod_scores(
    run: &Run,
    demo: &Demonstration,
    card: &ModelCard,
    cfg: &DaemonConfig,
    w: &Windows,
    cut: (f64, f64),
) -> Result<Option<RodScores>> {
    let (Some(tails), Some(length)) = (&demo.tail, card.rod_length_m) else { return Ok(None) };
    let rod = isochron_model::observe::Rod::new(length, cfg.tool.rod_axis)?;
    let axes: Vec<[f64; 3]> = run.samples.iter().map(|s| rod.axis_of(&s.quat)).collect();
    let t = &run.t;
    // Before the cut: all of the run after the calibration without a cut.
    let before: Vec<usize> = (0..t.len()).filter(|&k| t[k] >= w.settled && !(t[k] >= cut.0)).collect();
    let after: Vec<usize> = (0..t.len()).filter(|&k| cut.0.is_finite() && t[k] > cut.1 + 3.0).collect();
    let axis = |ks: &[usize]| run_metrics::rod_axis_rms(&run.pos, &axes, ks, &demo.pos, tails, length).to_degrees();
    Ok(Some(RodScores {
        head_before_m: run_metrics::orbit_rms(&run.pos, &before, &demo.pos),
        head_after_m: run_metrics::orbit_rms(&run.pos, &after, &demo.pos),
        axis_before_deg: axis(&before),
        axis_after_deg: axis(&after),
    }))
}

/// The IPC latency the run's reports measured: over iceoryx2 the simulator's, through RTDE
/// the bridge's; none through ROS 2 (the bridge's counts are in its log).
fn ipc_latency(a: &DemoArgs) -> serde_json::Value {
    let read = |file: &str| -> serde_json::Value {
        std::fs::read_to_string(a.out.join(file)).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default()
    };
    match a.via {
        super::Via::Rtde => read("isochron-rtde.json")["rtde_latency_us"].clone(),
        super::Via::Iceoryx2 => read("ur5e-sim.json")["ipc_latency_us"].clone(),
        super::Via::Ros2 => serde_json::Value::Null,
    }
}

/// Scores the run recorded in `mcap`, replays it, prints the summary and writes it as JSON
/// where asked. `status`: the daemon's last reply before it stopped.
#[allow(clippy::too_many_arguments)]
pub fn report(
    a: &DemoArgs,
    card: &ModelCard,
    demo: &Demonstration,
    reference: &PeriodicReference,
    daemon_cfg: &DaemonConfig,
    windows: &Windows,
    mcap: &Path,
    recorded: &RecordingSummary,
    status: Option<CommandReply>,
) -> Result<()> {
    let rec = Recording::read(mcap)?;
    let run = Run::read(&rec, a.duration, card.phases);
    let replay = match crate::replay::replay(&rec, &ReplayOptions::default()) {
        Ok(r) => Some(r),
        Err(e) => {
            eprintln!("demo: cannot replay {}: {e:#}", mcap.display());
            None
        }
    };
    let s = score(a, card, demo, reference, daemon_cfg, windows, &run, recorded, status, replay)?;
    print_summary(&s, a, demo, run.samples.len(), mcap, recorded);
    if let Some(p) = &a.summary_json {
        std::fs::write(p, serde_json::to_string_pretty(&s)?)?;
    }
    Ok(())
}

/// Every figure of the summary.
#[allow(clippy::too_many_arguments)]
fn score(
    a: &DemoArgs,
    card: &ModelCard,
    demo: &Demonstration,
    reference: &PeriodicReference,
    daemon_cfg: &DaemonConfig,
    windows: &Windows,
    run: &Run,
    recorded: &RecordingSummary,
    status: Option<CommandReply>,
    replay: Option<crate::replay::ReplayReport>,
) -> Result<Summary> {
    let omega = card.omega[0];
    let (mut cut_start, mut cut_end) = run.cut(a.anomaly_at);
    if a.via == super::Via::Ros2 && cut_start.is_nan() && a.anomaly > 0.0 {
        // A ROS 2 robot's joint states carry no flags: the cut is the one planned, which the
        // simulated robot applies on its own clock, the clock of the states' stamps.
        (cut_start, cut_end) = (a.anomaly_at, a.anomaly_at + a.anomaly);
    }
    let t = &run.t;
    let excluded = |t: f64| cut_start.is_finite() && t >= cut_start && t <= cut_end + 3.0;
    let on_path: Vec<usize> = (0..t.len()).filter(|&k| t[k] >= 5.0 && !excluded(t[k])).collect();
    let after = run.after(cut_end, cut_end + RECOVERY_S);
    let recovery_peak = run_metrics::peak_speed(&run.vel, &after);
    let qd: Vec<[f64; 6]> = run.samples.iter().map(|s| s.qd).collect();
    let limit_ticks_during_cut = run
        .ticks
        .iter()
        .filter(|r| r.t >= cut_start && r.t <= cut_end && r.faults & ipc_types::fault::LIMIT != 0)
        .count();
    // The tempo is scored where the feedback runs as on the nominal cycle: from the end of
    // the start-up calibration to the cut, and from the end of its recovery (the measured cut).
    let bounds = match windows.cut {
        Some(_) if cut_start.is_finite() => {
            vec![(windows.settled, cut_start), (cut_end + RECOVERY_S, a.duration)]
        }
        _ => windows.stretches(),
    };
    let stretches: Vec<Stretch> = bounds.into_iter().map(|b| stretch(run, reference, windows, b)).collect();
    let (period, phase_periods_s) = tempo(run, card, &stretches);
    let tel = status.map(|r| r.telemetry);
    let cycle = card.cycle().period();
    Ok(Summary {
        feedback: !a.no_feedback,
        mode: a.mode.to_string(),
        path_rmse_m: run_metrics::orbit_rms(&run.pos, &on_path, reference.orbit()),
        demo_period_s: reference.period,
        period_s: period,
        period_error: period / reference.period - 1.0,
        stretches,
        demo_peak_speed: demo.peak_speed,
        recovery_peak_speed: recovery_peak,
        recovery_speed_ratio: recovery_peak / demo.peak_speed,
        recovery_off_path_m: run_metrics::orbit_max(&run.pos, &after, reference.orbit()),
        recovery_peak_joint_speed: run_metrics::peak_joint_speed(&qd, &after),
        max_joint_speed: daemon_cfg.limits.max_joint_speed,
        limit_ticks_during_cut,
        phase_advance_during_cut: phase_at(&run.ticks, 0, cut_end) - phase_at(&run.ticks, 0, cut_start),
        model_periods_s: card.omega.iter().map(|w| cycle / w).collect(),
        phase_periods_s,
        rod: rod_scores(run, demo, card, daemon_cfg, windows, (cut_start, cut_end))?,
        open_loop_phase_advance: omega * (cut_end - cut_start),
        cut_start,
        cut_end,
        lag_s: tel.map(|t| t.lag_s).unwrap_or(f64::NAN),
        lag_source: tel.and_then(|t| t.lag_source().ok()).map(|s| s.name()).unwrap_or("unknown").into(),
        jitter: std::fs::read_to_string(a.out.join("jitter.txt")).unwrap_or_default(),
        recording_lost: recorded.lost(),
        replay,
        ipc_latency_us: ipc_latency(a),
    })
}

/// A figure, or why there is none.
fn figure(v: f64, f: impl Fn(f64) -> String) -> String {
    if v.is_finite() { f(v) } else { "not scored (no stretch spans 1.5 periods)".into() }
}

/// The tempo lines: the period, each phase's, and each stretch's time-aligned error.
fn print_tempo(s: &Summary) {
    println!(
        "  tempo: period {} against the demonstration's {:.3} s; feedback lag τ = {:.0} ms ({})",
        figure(s.period_s, |p| format!("{p:.3} s ({:+.2} %)", 100.0 * (p / s.demo_period_s - 1.0))),
        s.demo_period_s,
        s.lag_s * 1e3,
        s.lag_source
    );
    let list = |v: &[f64]| v.iter().map(|p| figure(*p, |p| format!("{p:.3}"))).collect::<Vec<_>>().join(" / ");
    println!(
        "  phases: realised periods {} s against the model's {} s (2π/(s′ω)), over the stretches scored below",
        list(&s.phase_periods_s),
        list(&s.model_periods_s)
    );
    for st in &s.stretches {
        match &st.alignment {
            Some(al) => println!(
                "  time-aligned error {:.1}–{:.1} s: {:.1} mm after a best shift of {:.0} ms ({:.1} mm → {:.1} mm first to last third, drift {:+.0} ms)",
                st.from_s,
                st.until_s,
                al.rms_m * 1e3,
                al.shift_s * 1e3,
                al.first_rms_m * 1e3,
                al.last_rms_m * 1e3,
                al.drift_s * 1e3
            ),
            None if st.until_s <= st.from_s => println!(
                "  before the cut: not scored (the cut starts before the start-up calibration ends at {:.1} s)",
                st.from_s
            ),
            None if !st.scored => println!(
                "  {:.1}–{:.1} s: not scored ({:.1} s, shorter than 1.5 of the model's periods)",
                st.from_s,
                st.until_s,
                (st.until_s - st.from_s).max(0.0)
            ),
            None => println!("  {:.1}–{:.1} s: no time-aligned error (no full period recorded)", st.from_s, st.until_s),
        }
    }
}

/// The cut, the recovery after it and the joint-speed bound.
fn print_cut(s: &Summary, path: &str) {
    if !s.cut_start.is_finite() {
        return;
    }
    println!(
        "  anomaly: control cut {:.2}–{:.2} s; latent phase advanced {:.2} rad during it (open loop: {:.2} rad)",
        s.cut_start, s.cut_end, s.phase_advance_during_cut, s.open_loop_phase_advance
    );
    println!(
        "  recovery: in the 5 s after the cut, peak tool speed {:.3} m/s = {:.2}× the demonstration's peak {:.3} m/s; at most {:.1} mm off the {path}",
        s.recovery_peak_speed,
        s.recovery_speed_ratio,
        s.demo_peak_speed,
        s.recovery_off_path_m * 1e3
    );
    println!(
        "  safety: peak joint speed {:.2} rad/s after the cut (bound {:.2}); targets bounded by the measured robot (tool lead, joint lead) on {} ticks of the cut",
        s.recovery_peak_joint_speed, s.max_joint_speed, s.limit_ticks_during_cut
    );
}

/// The loop's jitter and the latency of the path to the robot.
fn print_timing(s: &Summary, a: &DemoArgs) {
    println!(
        "  jitter (isochrond, {} loop):\n{}",
        s.mode,
        s.jitter.lines().map(|l| format!("    {l}")).collect::<Vec<_>>().join("\n")
    );
    let l = &s.ipc_latency_us;
    if a.via == super::Via::Ros2 {
        println!(
            "  ROS 2 path (isochron-ros2 --robot ↔ sim-robot over DDS): the bridge's counts are in {}",
            a.out.join("isochron-ros2.log").display()
        );
    } else if a.via == super::Via::Rtde {
        println!(
            "  RTDE path (isochron-rtde: state package received → the package showing its target applied, minus the daemon's handling; resolution 2 ms): p50 {} µs, p99 {} µs, max {} µs",
            l["p50"], l["p99"], l["max"]
        );
    } else {
        println!(
            "  IPC latency (ur5e-sim: state published → its target received, minus the daemon's handling): p50 {} µs, p99 {} µs, p99.9 {} µs, max {} µs{}",
            l["p50"],
            l["p99"],
            l["p999"],
            l["max"],
            if a.mode == Mode::Realtime {
                " (real time: includes the wait for the next 2 ms physics step)"
            } else {
                ""
            }
        );
    }
}

fn print_summary(
    s: &Summary,
    a: &DemoArgs,
    demo: &Demonstration,
    states: usize,
    mcap: &Path,
    recorded: &RecordingSummary,
) {
    println!(
        "isochron demo ({} mode, feedback {}), {states} states recorded",
        s.mode,
        if s.feedback { "on" } else { "off" }
    );
    print_tempo(s);
    let path = if demo.tail.is_some() { format!("take {}'s path", demo.take) } else { "figure-eight".to_string() };
    println!(
        "  path: RMS distance from the demonstrated {path} {:.1} mm (time-free; t ≥ 5 s, outside the cut and 3 s after it)",
        s.path_rmse_m * 1e3
    );
    if let Some(r) = &s.rod {
        println!(
            "  rod: head {:.1} mm from take {}'s head path before the cut, {:.1} mm after; axis {:.1}° / {:.1}° RMS from the take's rod (at its nearest pose)",
            r.head_before_m * 1e3,
            demo.take,
            r.head_after_m * 1e3,
            r.axis_before_deg,
            r.axis_after_deg
        );
    }
    print_cut(s, &path);
    print_timing(s, a);
    if let Some(r) = &s.replay {
        println!(
            "  replay through the same controller: {} of {} targets bit for bit, {} within 1e-9 rad{}",
            r.bit_exact,
            r.targets_compared,
            r.within_1e9,
            r.stopped.as_deref().map(|w| format!(" (stopped early: {w})")).unwrap_or_default()
        );
    }
    println!(
        "  recorded: {} ({} states, {} ticks, {} targets, {} lost; `isochronctl export {} --csv DIR` for CSV)",
        mcap.display(),
        recorded.received(isochron_record::topic::STATE),
        recorded.received(isochron_record::topic::TICKS),
        recorded.received(isochron_record::topic::TARGET),
        recorded.lost(),
        mcap.display()
    );
}
