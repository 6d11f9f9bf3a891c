//! End to end with real processes: `ur5e-sim` (lockstep), `isochrond` with the shipped
//! lemniscate model, and `isochronctl demo` driving them over shared memory.

use crate::common;

use std::process::Command;

fn demo(extra: &[&str], name: &str) -> serde_json::Value {
    let demo = common::Namespace::new(name).demo(&[&["--mode", "lockstep"], extra].concat());
    println!("{}", demo.text);
    // The processes' logs are files here, as under journald: plain text, no colour codes.
    for log in ["isochrond.log", "ur5e-sim.log"] {
        let text = std::fs::read_to_string(demo.dir.path().join(log)).unwrap();
        assert!(!text.is_empty() && !text.contains('\x1b'), "{log} is empty or has ANSI codes:\n{text}");
    }
    demo.summary
}

#[test]
fn figure_eight_with_anomaly_feedback_on_and_off() {
    let on = demo(&[], "feedback_on");
    let off = demo(&["--no-feedback"], "feedback_off");
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    // Thresholds from measured runs (docs/RESULTS.md, "Feedback that keeps the tempo"), with headroom
    // where the goal allows it.
    assert!(f(&on, "path_rmse_m") < 0.02, "tracking {}", f(&on, "path_rmse_m"));
    // The shipped feedback keeps the demonstrated period (measured +0.01 %; the goal is 1 %).
    assert!(f(&on, "period_error").abs() < 0.01, "period {} s vs {} s", f(&on, "period_s"), f(&on, "demo_period_s"));
    assert!(f(&off, "period_error").abs() < 0.002, "open loop keeps the period: {off}");
    assert_eq!(on["lag_source"], "calibrated", "{on}");
    assert!((0.1..0.4).contains(&f(&on, "lag_s")), "τ {}", f(&on, "lag_s"));
    // Time-aligned error before the cut within 1.2× the open loop's (measured 1.0×), no drift.
    let aligned = |v: &serde_json::Value, k: &str| v["stretches"][0]["alignment"][k].as_f64().unwrap_or(f64::NAN);
    assert!(aligned(&on, "rms_m") <= 1.2 * aligned(&off, "rms_m"), "{on}\n{off}");
    assert!(aligned(&on, "drift_s").abs() < 0.1, "drift {}", aligned(&on, "drift_s"));
    // With feedback the latent phase waits during the cut (the goal ≤ 15 % of open loop;
    // measured 2.4 %, with the resting tool read by its position); without it, it runs on open
    // loop.
    assert!(f(&on, "phase_advance_during_cut") < 0.05 * f(&on, "open_loop_phase_advance"), "{on}");
    assert!((f(&off, "phase_advance_during_cut") - f(&off, "open_loop_phase_advance")).abs() < 0.2, "{off}");
    // It moves again (no stall in a spurious equilibrium) and resumes within the goal's 1.2×
    // the demonstration's peak speed (measured 0.90×), the joints within their bound.
    assert!((0.5..=1.2).contains(&f(&on, "recovery_speed_ratio")), "{on}");
    assert!(f(&on, "recovery_peak_joint_speed") <= f(&on, "max_joint_speed"), "{on}");
    // Without feedback the desired motion ran on through the cut. The tool-lead bound keeps
    // the released robot from rushing (measured 1.18×), so the difference shows in where it
    // goes: it cuts across the figure-eight to catch up (measured 37.9 mm off the path in the
    // 5 s after the cut, against 10.7 mm with feedback). During the cut both runs' targets are
    // bounded by the measured robot (`control::tests::the_desired_tool_stays_within_the_tool_lead_of_the_measured_tool`).
    assert!(f(&off, "recovery_peak_joint_speed") <= f(&off, "max_joint_speed"), "{off}");
    assert!(f(&on, "recovery_off_path_m") < 0.02, "{on}");
    assert!(f(&off, "recovery_off_path_m") > 2.0 * f(&on, "recovery_off_path_m"), "{on}\n{off}");
    assert!(f(&on, "limit_ticks_during_cut") > 0.0 && f(&off, "limit_ticks_during_cut") > 0.0, "{on}\n{off}");
    // Every run is recorded without a loss and replays bit for bit through the same controller
    // (40 s at 50 Hz: about 2000 targets each).
    for v in [&on, &off] {
        assert_eq!(v["recording_lost"].as_u64(), Some(0), "{v}");
        let r = &v["replay"];
        let compared = r["targets_compared"].as_u64().unwrap();
        assert!(compared >= 1990, "{r}");
        assert_eq!(r["bit_exact"].as_u64(), Some(compared), "{r}");
        assert!(r["stopped"].is_null() && r["send_mismatches"] == 0 && r["fault_mismatches"] == 0, "{r}");
    }
}

/// The baton as in the paper's last experiment: the 12-D two-phase model of the rod's head and
/// tail run by isochrond under its own config, the robot holding the rod, through the cut.
#[test]
fn the_baton_model_points_the_rod_and_keeps_both_rhythms() {
    let v = demo(
        &["--daemon-config", "config/isochrond-baton.toml", "--model", "models/baton", "--demo", "data/baton.csv"],
        "baton",
    );
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let rod = |k: &str| v["rod"][k].as_f64().unwrap_or(f64::NAN);
    // Thresholds from the measured run (docs/RESULTS.md, "The baton"), with headroom.
    // Both phases keep the model's tempo (measured −0.20 % and +0.05 %), and so does the robot
    // (+0.69 % on the head's period against the take's).
    for (i, name) in ["bar", "beat"].into_iter().enumerate() {
        let (got, want) = (v["phase_periods_s"][i].as_f64().unwrap(), v["model_periods_s"][i].as_f64().unwrap());
        assert!((got / want - 1.0).abs() < 0.01, "{name}: {got} s against the model's {want} s");
    }
    assert!(f("period_error").abs() < 0.01, "robot period {} s vs {} s", f("period_s"), f("demo_period_s"));
    // The rod's pose before and after the cut: measured 7.3 / 6.6 mm and 1.2 / 1.1° (the
    // issue's goal for the angle: ≤ 5° RMS).
    assert!(rod("head_before_m") < 0.012 && rod("head_after_m") < 0.012, "{}", v["rod"]);
    assert!(rod("axis_before_deg") < 2.5 && rod("axis_after_deg") < 2.5, "{}", v["rod"]);
    // The bar waits during the cut (measured 10 % of the open loop's advance) and resumes
    // gently (measured 0.79× the take's peak speed).
    assert!(f("phase_advance_during_cut") < 0.15 * f("open_loop_phase_advance"), "{v}");
    assert!((0.5..=1.2).contains(&f("recovery_speed_ratio")), "{v}");
    let r = &v["replay"];
    assert_eq!(r["bit_exact"].as_u64(), r["targets_compared"].as_u64(), "{r}");
}

fn status(ns: &common::Namespace) -> Option<serde_json::Value> {
    let (code, text) = ns.ctl(&["--json", "status"], "2");
    if code != 0 {
        return None;
    }
    serde_json::from_str(text.trim()).ok()
}

/// Real time, both processes: the start-up calibration measures τ; `isochronctl calibrate`
/// measures it again on the running robot; a control cut during a calibration refuses it and
/// the last good τ stays in use.
#[test]
fn calibrate_on_a_running_daemon_and_refuse_through_a_cut() {
    use std::time::Duration;
    let ns = common::Namespace::new("calibrate");
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let _daemon = ns.spawn_daemon(&["--mode", "realtime", "--start"]);
    // The start-up window is 1 s, until the motion is on the cycle, + one period (5 s) of the shipped model.
    let calibrated = common::wait_for(
        || status(&ns).filter(|v| v["calibration"] == "done" && v["lag_source"] == "calibrated"),
        Duration::from_secs(30),
    )
    .expect("the start-up calibration finishes");
    let tau = calibrated["lag_s"].as_f64().unwrap();
    assert!((0.1..0.4).contains(&tau), "τ {tau} s");

    // (Tried up to three times: a stale state while the other test's lockstep pair loads both
    // cores would interrupt a window, which is the refusal working, not the measurement.)
    let (code, text) = (0..3).map(|_| ns.ctl(&["calibrate"], "2")).find(|(c, _)| *c == 0).unwrap_or((4, String::new()));
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("calibrated: lag τ ="), "{text}");

    // A cut one second into a new window: refused (exit 4), the last τ kept.
    let mut cal = common::Child(ns.command("isochronctl").arg("calibrate").spawn().unwrap());
    std::thread::sleep(Duration::from_secs(1));
    let (code, text) = ns.ctl(&["anomaly", "--duration", "3s"], "2");
    assert_eq!(code, 0, "{text}");
    let refused = common::wait_exit(&mut cal, Duration::from_secs(20));
    assert_eq!(refused.code(), Some(4), "a calibration through a cut is refused");
    let v = status(&ns).unwrap();
    let gain = v["feedback_gain"].as_f64().unwrap();
    assert_eq!(v["calibration"], "refused", "{v}");
    assert_eq!(v["lag_source"], "calibrated", "{v}");
    assert!((v["lag_s"].as_f64().unwrap() - tau).abs() < 0.03, "the last good τ is kept: {v}");

    // A recorder started long after the daemon still gets the run's manifest (kept, history 1).
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("late.mcap");
    let (code, text) = ns.ctl(&["record", "--duration", "1s", "--out", mcap.to_str().unwrap()], "2");
    assert_eq!(code, 0, "{text}");
    let manifests = text.lines().find(|l| l.contains("controller/manifest")).unwrap_or_default().to_string();
    assert!(manifests.split_whitespace().nth(1) == Some("1"), "a late recorder gets the manifest: {text}");

    // A refused command changes nothing: feedback off, then on with a gain out of range.
    assert_eq!(ns.ctl(&["feedback", "off"], "2").0, 0);
    // -1 reaches the controller, which refuses it with its range (exit 4); NaN and inf are not
    // numbers a command can carry (a usage error, exit 2).
    for (bad, refused) in [("-1", 4), ("-150", 4), ("inf", 2), ("NaN", 2)] {
        let (code, text) = ns.ctl(&["feedback", "on", "--gain", bad], "2");
        assert_eq!(code, refused, "{bad}: {text}");
        let v = status(&ns).unwrap();
        assert_eq!((v["feedback_on"].as_bool(), v["feedback_gain"].as_f64()), (Some(false), Some(gain)), "{bad}: {v}");
    }
    let (code, text) = ns.ctl(&["feedback", "off", "--gain", "2"], "2");
    assert_eq!(code, 2, "a gain for feedback that is off is a usage error: {text}");
    assert_eq!(ns.ctl(&["feedback", "on", "--gain", "2.5"], "2").0, 0);
    let v = status(&ns).unwrap();
    assert_eq!((v["feedback_on"].as_bool(), v["feedback_gain"].as_f64()), (Some(true), Some(2.5)), "{v}");
}

/// Real time, both processes, 6 s at 50 Hz: the loop keeps its rate (about 300 ticks and 300
/// targets taken by the servo), raises no fault once started, and stops cleanly on SIGTERM with
/// its jitter table. `isochronctl record`, started first, records it without a loss; the
/// recording replays bit for bit, exports as CSV and in the ROS 2 profile (read back by
/// rosbags), and a what-if through another gain differs.
#[test]
fn realtime_loop_keeps_its_rate_and_stops_cleanly() {
    use std::time::{Duration, Instant};
    let ns = common::Namespace::new("realtime");
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    let recorder = ns.recorder(&mcap);
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let mut daemon = common::Child(
        ns.command("isochrond").args(["--mode", "realtime"]).stdout(std::process::Stdio::piped()).spawn().unwrap(),
    );
    let node = ns.node("realtime-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    let first = common::wait_for(|| status(&ns), Duration::from_secs(20)).expect("the daemon answers");
    // It comes up holding: the robot stays where it is until `isochronctl start`. (The
    // simulated servo, like MuJoCo's position actuators, has no gravity compensation: each
    // target latched at the measured joints, the simulator's own hold and this one, lets it
    // sag by τ_g / kp once, about 13 mm at home, settling within a second.)
    let tool = |s: &ipc_types::RobotState| s.tool_pos;
    std::thread::sleep(Duration::from_millis(1500));
    let rest0 = states.wait_latest(Duration::from_millis(100)).unwrap().expect("states");
    std::thread::sleep(Duration::from_secs(1));
    let rest1 = states.wait_latest(Duration::from_millis(100)).unwrap().expect("states");
    let moved = (0..3).map(|a| (tool(&rest1)[a] - tool(&rest0)[a]).powi(2)).sum::<f64>().sqrt();
    let held = status(&ns).unwrap();
    assert_eq!(held["lifecycle"], "holding", "{held}");
    assert!(moved < 0.001, "the robot moved {moved} m in a second of holding before the start");
    assert!(held["start_distance_rad"].as_f64().is_some_and(|d| d < 0.05), "at the start pose: {held}");
    let (code, text) = ns.ctl(&["start"], "2");
    assert_eq!((code, text.trim()), (0, "running"), "{text}");
    // The reply's snapshot is refreshed once a second: time a tick count from the moment a
    // fresh one arrives.
    let fresh = |after: u64| {
        common::wait_for(
            || status(&ns).filter(|v| v["ticks"].as_u64() != Some(after)).map(|v| (v, Instant::now())),
            Duration::from_secs(3),
        )
        .expect("a fresh snapshot")
    };
    let (first, t_first) = fresh(first["ticks"].as_u64().unwrap());
    let state0 = common::wait_for(|| states.wait_latest(Duration::from_millis(100)).unwrap(), Duration::from_secs(5))
        .expect("states");
    let t0 = Instant::now();
    // 6 s: past the start-up calibration (1 s + one 5 s period), so the feedback acts.
    std::thread::sleep(Duration::from_secs(6));
    let state1 = states.wait_latest(Duration::from_millis(100)).unwrap().expect("states");
    let elapsed = t0.elapsed().as_secs_f64();
    let (last, t_last) = fresh(status(&ns).unwrap()["ticks"].as_u64().unwrap());
    let ticks = last["ticks"].as_u64().unwrap() - first["ticks"].as_u64().unwrap();
    let rate = ticks as f64 / (t_last - t_first).as_secs_f64();
    assert!((45.0..=55.0).contains(&rate), "{ticks} ticks: {rate:.1} Hz");
    let targets = (state1.target_seq - state0.target_seq) as f64 / elapsed;
    assert!((45.0..=55.0).contains(&targets), "the servo took targets at {targets:.1} Hz");
    assert_eq!(last["faults"].as_u64(), Some(0), "no fault after start-up: {last}");
    // The what-if below needs the feedback to have acted in the recording: the start-up
    // calibration done (on a loaded machine it ends after the 6 s) and a second after it.
    common::wait_for(|| status(&ns).filter(|v| v["calibration"] == "done"), Duration::from_secs(15))
        .expect("the start-up calibration finishes");
    std::thread::sleep(Duration::from_secs(1));
    // A hold brings the moving robot to rest; the recording below replays it too.
    let speed = |s: &ipc_types::RobotState| s.tool_vel.iter().map(|v| v * v).sum::<f64>().sqrt();
    let asked = Instant::now();
    let (code, text) = ns.ctl(&["hold"], "2");
    assert_eq!(code, 0, "{text}");
    assert!(text.starts_with("holding: the robot is"), "{text}");
    // 0.5 s in lockstep (closed_loop's hold test); here the command's own process start too.
    std::thread::sleep(Duration::from_millis(700).saturating_sub(asked.elapsed()));
    let resting = states.wait_latest(Duration::from_millis(100)).unwrap().expect("states");
    assert!(speed(&resting) < 0.006, "the tool moves at {} m/s 0.7 s after the hold", speed(&resting));
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
    let status = common::wait_exit(&mut daemon, Duration::from_secs(10));
    assert!(status.success(), "{status:?}");
    let mut out = String::new();
    std::io::Read::read_to_string(daemon.0.stdout.as_mut().unwrap(), &mut out).unwrap();
    assert!(out.contains("wake latency") && out.contains("tick record"), "jitter table on exit:\n{out}");

    let out = common::finish_recording(recorder);
    assert!(out.contains("robot/state") && !out.contains("lost "), "{out}");
    let path = mcap.to_str().unwrap();
    let (code, text) = ns.ctl(&["--json", "replay", path], "2");
    assert_eq!(code, 0, "{text}");
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    let compared = r["targets_compared"].as_u64().unwrap();
    assert!(compared as f64 >= 0.9 * ticks as f64, "{r}");
    assert_eq!(r["bit_exact"].as_u64(), Some(compared), "a real-time run replays bit for bit: {r}");
    let (code, text) = ns.ctl(&["--json", "replay", path, "--gain", "0"], "2");
    assert_eq!(code, 0, "{text}");
    let w: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(
        w["what_if"] == true && w["bit_exact"].as_u64() < Some(compared) && w["max_q_diff_rad"].as_f64() > Some(0.0),
        "{w}"
    );
    let csv = dir.path().join("csv");
    let (code, text) = ns.ctl(&["export", path, "--csv", csv.to_str().unwrap()], "2");
    assert_eq!(code, 0, "{text}");
    let ticks_csv = std::fs::read_to_string(csv.join("ticks.csv")).unwrap();
    assert!(
        ticks_csv.starts_with("seq,state_seq,t,") && ticks_csv.lines().count() as u64 > compared,
        "{}",
        &ticks_csv[..200]
    );
    // Named as in the MCAP's JSON, the bitmasks by name too; the held start shows as such.
    let header = ticks_csv.lines().next().unwrap();
    assert!(
        header.contains(",latent[0],") && header.contains(",fault_names,") && header.contains(",flag_names,"),
        "{header}"
    );
    assert!(ticks_csv.contains("has state|sent|feedback on|holding"), "a held tick names its flags");
    let states_csv = std::fs::read_to_string(csv.join("states.csv")).unwrap();
    assert!(states_csv.starts_with("seq,t,flags,flag_names,target_seq,"), "{}", &states_csv[..100]);
    // Every column of every file has its unit in columns.csv.
    let columns = std::fs::read_to_string(csv.join("columns.csv")).unwrap();
    for file in ["states.csv", "targets.csv", "ticks.csv", "commands.csv"] {
        let header = std::fs::read_to_string(csv.join(file)).unwrap().lines().next().unwrap().to_string();
        for col in header.split(',') {
            let group = col.split('[').next().unwrap().trim_end_matches(|c: char| c.is_ascii_digit());
            let listed = columns.lines().any(|l| {
                let mut f = l.splitn(3, ',');
                f.next() == Some(file)
                    && f.next().is_some_and(|c| {
                        c.trim_matches('"').split(' ').any(|w| {
                            let w = w.split('[').next().unwrap().trim_end_matches("0…q5").trim_end_matches("0…qd5");
                            w == group || w == col || (w == "*_ns" && col.ends_with("_ns"))
                        })
                    })
            });
            assert!(listed, "{file}: column {col} has no row in columns.csv");
        }
    }
    crate::python_client::the_ros2_export_reads_back_with_rosbags(&ns, &mcap, dir.path());
}

/// A lockstep pair runs 40 s in about a second; a recorder stopped for a second in the middle
/// (SIGSTOP: a kernel that leaves it unscheduled) still records every state, target and tick,
/// because the simulator waits for it (`recorder/progress`), and the controller takes the
/// pause for none of its faults. Without the wait the pair ran on to its end during the stop.
#[test]
fn a_lockstep_pair_waits_for_a_recorder_that_falls_behind() {
    use std::time::Duration;
    let ns = common::Namespace::new("record-lockstep");
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    let recorder = ns.recorder(&mcap);
    let node = ns.node("record-lockstep-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    let progress = node.record_progress().unwrap().subscriber().unwrap();
    let mut sim = ns.spawn("ur5e-sim", &["--mode", "lockstep", "--duration", "40"]);
    let mut daemon = common::Child(
        ns.command("isochrond")
            .args(["--mode", "lockstep", "--start"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // Once the recorder has said it wrote 100 states (so the simulator knows it), stop it.
    let heard =
        common::wait_for(|| progress.receive().unwrap().filter(|p| p.next_state_seq >= 100), Duration::from_secs(20));
    assert!(heard.is_some(), "the recorder never said it wrote 100 states");
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(recorder.0.id() as i32, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_millis(100));
    // The last it said before it stopped: the simulator heard no more, so it publishes no state
    // a lead past that, however fast or slow the pair runs beside other tests.
    let written = progress.latest().unwrap().map_or(heard.unwrap().next_state_seq, |p| p.next_state_seq);
    std::thread::sleep(Duration::from_millis(900));
    // The newest state yet (this receiver has read none before).
    let reached = states.latest().unwrap().expect("states").seq;
    // SAFETY: as above.
    unsafe { libc::kill(recorder.0.id() as i32, libc::SIGCONT) };
    assert!(
        reached < written + ipc_types::service::RECORD_LEAD,
        "the pair ran on to state {reached} while the recorder, stopped, had written {written}"
    );
    assert!(common::wait_exit(&mut sim, Duration::from_secs(60)).success(), "the simulator ends the run at 40 s");
    // SAFETY: as above.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGTERM) };
    assert!(common::wait_exit(&mut daemon, Duration::from_secs(10)).success());
    let mut log = String::new();
    std::io::Read::read_to_string(daemon.0.stderr.as_mut().unwrap(), &mut log).unwrap();
    assert!(!log.contains("stale state"), "the robot's pause is not a fault in lockstep:\n{log}");
    let out = common::finish_recording(recorder);
    // "  robot/state   2001 written,    0 lost, …"
    let row = |service: &str| -> (u64, u64) {
        let l = out.lines().find(|l| l.trim_start().starts_with(service)).unwrap_or_else(|| panic!("{service}: {out}"));
        let n: Vec<u64> = l.split(|c: char| !c.is_ascii_digit()).filter_map(|w| w.parse().ok()).collect();
        (n[0], n[1])
    };
    for service in ["robot/state", "robot/target", "controller/ticks"] {
        let (written, lost) = row(service);
        assert!(written >= 2000 && lost == 0, "{service}: {written} written, {lost} lost\n{out}");
    }
}

/// The demo checks its windows before it starts anything: a cut whose recovery the run would
/// clip is refused with what fits.
#[test]
fn the_demo_refuses_a_cut_whose_recovery_the_run_would_clip() {
    let out = Command::new(common::bin("isochronctl"))
        .current_dir(common::repo())
        .args(["demo", "--duration", "20"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "a usage error: {err}");
    assert!(err.contains("need --duration 29 or more") && err.contains("--anomaly-at 9 or less"), "{err}");
}
