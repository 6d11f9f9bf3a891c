//! `ur5e-sim --rtde` across processes over loopback: an RTDE client negotiates with the
//! simulator, is told which fields it does not know, streams the standard outputs at 500 Hz,
//! and the simulator survives malformed packets; the
//! servo program uploaded on the secondary port drives the robot through the input registers.

use std::time::{Duration, Instant};

use isochron_rtde::fields::runtime_state;
use isochron_rtde::servo::{self, ServoParams};
use isochron_rtde::{Client, FieldType, RtdeError, Value};

use crate::common;

/// A port free now on loopback (bound and released: the simulator takes it next).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn connect(port: u16) -> Client {
    common::wait_for(
        || Client::connect(format!("127.0.0.1:{port}"), Duration::from_millis(500)).ok(),
        Duration::from_secs(10),
    )
    .expect("ur5e-sim answers on RTDE")
}

#[test]
fn the_simulator_speaks_rtde_at_500_hz_and_survives_malformed_packets() {
    let ns = common::Namespace::new("rtde");
    // Every port free, the RTDE one given on the command line (the others from a config).
    let dir = tempfile::tempdir().unwrap();
    let (cfg, _, _, _) = rtde_config_with_dashboard(dir.path());
    let port = free_port();
    let (cfg, port) = (cfg.to_str().unwrap().to_string(), port.to_string());
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", &cfg, "--rtde", "--rtde-port", &port]);
    let port: u16 = port.parse().unwrap();
    let mut c = connect(port);
    assert_eq!(c.controller_version().unwrap().major, 5);
    let err = c.setup_outputs(&["actual_q", "actual_joint_happiness"], 500.0).unwrap_err();
    assert!(matches!(&err, RtdeError::NotFound { names, .. } if names == &["actual_joint_happiness"]), "{err}");
    let fields =
        ["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "robot_mode", "safety_mode", "speed_scaling"];
    let recipe = c.setup_outputs(&fields, 500.0).unwrap();
    assert_eq!(recipe.types[3], FieldType::Vector6d);
    c.start().unwrap();
    c.receive().unwrap();

    let t0 = Instant::now();
    let mut packages = vec![];
    while t0.elapsed() < Duration::from_secs(1) {
        packages.push(c.receive().unwrap());
    }
    // 500 Hz, give or take the scheduling of a loaded 2-core machine.
    assert!((450..=510).contains(&packages.len()), "{} packages in 1 s", packages.len());
    let last = &packages.last().unwrap().values;
    let (Value::Double(t), Some(q), Value::Int32(mode), Value::Int32(safety)) =
        (last[0], last[1].as_vector6d(), last[4], last[5])
    else {
        panic!("{last:?}")
    };
    assert!(t > 0.9, "the timestamp is the simulated time: {t}");
    assert_eq!(
        (mode, safety),
        (isochron_rtde::fields::robot_mode::RUNNING, isochron_rtde::fields::safety_mode::NORMAL)
    );
    // Holding its initial pose (home) without a program, settling under gravity by < 0.05 rad.
    for k in 0..6 {
        assert!((q[k] - ur5e::HOME[k]).abs() < 0.05, "joint {k}: {} vs home {}", q[k], ur5e::HOME[k]);
    }
    // Serving RTDE it is a robot: nothing on iceoryx2's robot/state (the bridge publishes that).
    let node = ns.node("rtde-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    assert!(states.wait_latest(Duration::from_millis(200)).unwrap().is_none(), "no iceoryx2 state from an RTDE robot");
    // Timestamps advance with the simulation: most packages carry a new state (a simulator
    // behind its clock on a loaded machine repeats some).
    let ts: Vec<f64> = packages.iter().filter_map(|p| p.values[0].as_f64()).collect();
    let steps = ts.windows(2).filter(|w| w[1] > w[0]).count();
    assert!(steps as f64 > 0.5 * ts.len() as f64, "{steps} of {} packages were new", ts.len());
    assert!(ts.windows(2).all(|w| w[1] >= w[0]), "timestamps never go back");

    // Garbage on another connection: that connection closes, this one streams on.
    let mut bad = connect(port);
    bad.send_raw(&[0, 0, 0, 0, 0xff, 0xff, 1, 2, 3]).unwrap();
    let mut rng = fastrand::Rng::with_seed(11);
    for _ in 0..10 {
        let mut g = connect(port);
        let junk: Vec<u8> = (0..rng.usize(1..300)).map(|_| rng.u8(..)).collect();
        let _ = g.send_raw(&junk);
    }
    // The first client streams on, and the simulation with it: 100 packages span 0.2 s of it.
    let before = c.receive().unwrap().values[0].as_f64().unwrap();
    let after = (0..100).map(|_| c.receive().unwrap().values[0].as_f64().unwrap()).last().unwrap();
    assert!((after - before - 0.2).abs() < 0.03, "{before} → {after}");
}

/// The simulator's config serving RTDE, URScript and the dashboard on free loopback ports.
fn rtde_config(dir: &std::path::Path) -> (std::path::PathBuf, u16, u16) {
    let (cfg, port, script_port, _) = rtde_config_with_dashboard(dir);
    (cfg, port, script_port)
}

fn rtde_config_with_dashboard(dir: &std::path::Path) -> (std::path::PathBuf, u16, u16, u16) {
    let (port, script_port, dashboard_port) = (free_port(), free_port(), free_port());
    let cfg = dir.join("ur5e-sim.toml");
    std::fs::write(
        &cfg,
        format!(
            "[rtde]\nenabled = true\nport = {port}\nscript_port = {script_port}\ndashboard_port = {dashboard_port}\n"
        ),
    )
    .unwrap();
    (cfg, port, script_port, dashboard_port)
}

fn wait_until(c: &mut Client, what: &str, timeout: Duration, f: impl Fn(&[Value]) -> bool) -> Vec<Value> {
    let t0 = Instant::now();
    loop {
        let p = c.receive().unwrap();
        if f(&p.values) {
            return p.values;
        }
        assert!(t0.elapsed() < timeout, "{what} within {timeout:?}; last {:?}", p.values);
    }
}

#[test]
fn the_servo_program_drives_the_simulated_robot_through_its_registers() {
    let ns = common::Namespace::new("rtde-servo");
    let dir = tempfile::tempdir().unwrap();
    let (cfg, port, script_port) = rtde_config(dir.path());
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", cfg.to_str().unwrap()]);
    let mut watch = connect(port);
    watch.setup_outputs(&["actual_q", "actual_qd", "runtime_state", "output_int_register_24"], 500.0).unwrap();
    watch.start().unwrap();
    let q0 = watch.receive().unwrap().values[0].as_vector6d().unwrap();
    let script_addr = format!("127.0.0.1:{script_port}");

    // Anything but the servo program is refused: the program stays stopped.
    isochron_rtde::secondary::send_script(
        &script_addr,
        "def main():\n  movej([0,0,0,0,0,0])\nend\n",
        Duration::from_secs(1),
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(400));
    assert_eq!(watch.receive().unwrap().values[2], Value::Uint32(runtime_state::STOPPED));

    // The bridge's side: the inputs, a target 0.1 rad away on the base joint, then the program.
    let mut bridge = connect(port);
    let fields = servo::input_fields();
    let names: Vec<&str> = fields.iter().map(String::as_str).collect();
    let inputs = bridge.setup_inputs(&names).unwrap();
    let send = |b: &mut Client, q: [f64; 6], counter: i32, command: i32| {
        let mut v: Vec<Value> = q.iter().map(|x| Value::Double(*x)).collect();
        v.extend([Value::Int32(counter), Value::Int32(command)]);
        b.send_inputs(&inputs, &v).unwrap();
    };
    let mut target = q0;
    target[0] += 0.1;
    send(&mut bridge, target, 1, servo::COMMAND_SERVO);
    isochron_rtde::secondary::send_script(&script_addr, &ServoParams::default().program(), Duration::from_secs(1))
        .unwrap();
    let v = wait_until(&mut watch, "the program plays", Duration::from_secs(2), |v| {
        v[2] == Value::Uint32(runtime_state::PLAYING)
    });
    assert_eq!(v[2], Value::Uint32(runtime_state::PLAYING));
    // The robot goes there, and the program echoes the target's counter.
    let v = wait_until(&mut watch, "the base joint reaches the target", Duration::from_secs(3), |v| {
        (v[0].as_vector6d().unwrap()[0] - target[0]).abs() < 5e-3
    });
    assert_eq!(v[3], Value::Int32(1), "echo of the applied target");

    // Stop: a new target is not taken; the robot holds where it is.
    let mut far = target;
    far[0] += 0.3;
    send(&mut bridge, far, 2, servo::COMMAND_STOP);
    std::thread::sleep(Duration::from_millis(500));
    let v = wait_until(&mut watch, "a fresh package", Duration::from_secs(1), |_| true);
    let (q, qd) = (v[0].as_vector6d().unwrap(), v[1].as_vector6d().unwrap());
    // (The over-damped Menagerie servo settles over a few tenths of a second: within 0.02 rad of
    // where it stopped, nowhere near the new target 0.3 rad on.)
    assert!((q[0] - target[0]).abs() < 0.02 && qd[0].abs() < 0.05, "held at {} ({} rad/s)", q[0], qd[0]);
    assert_eq!(v[3], Value::Int32(1), "the stopped program applied no new target");
}

/// The whole chain over RTDE: `isochronctl demo --via rtde` (the main job's 40 s with its 6 s
/// cut at 18 s) runs ur5e-sim --rtde, isochron-rtde and isochrond as processes; the cut is a
/// safeguard stop on the RTDE side.
/// Thresholds from measured runs (docs/RESULTS.md, "The main job"), with headroom.
#[test]
fn the_demo_runs_through_the_rtde_bridge_and_keeps_the_tempo() {
    let ns = common::Namespace::new("demo-rtde");
    let demo = ns.demo(&["--via", "rtde"]);
    let (v, text) = (&demo.summary, &demo.text);
    let f = |k: &str| demo.f(k);
    assert!(f("period_error").abs() < 0.02, "period {} s: {text}", f("period_s"));
    assert_eq!(v["lag_source"], "calibrated", "{text}");
    assert!(
        (f("cut_start") - 18.0).abs() < 0.1 && (f("cut_end") - 24.0).abs() < 0.1,
        "the cut, seen through RTDE: {text}"
    );
    // The safeguard stop is reported, so the controller holds the robot and, when the stop ends,
    // resumes the motion from the cycle's point where the robot rests (`Policy::resume`): the
    // robot comes to rest near its last target, so the phase barely moves (measured -0.02 rad).
    // The bound leaves room for the full suite's load (three simulators and four daemons on two
    // cores).
    assert!(f("phase_advance_during_cut").abs() < 0.15 * f("open_loop_phase_advance"), "the phase waits: {text}");
    // Wherever the robot stops at 18 s of wall clock, the restart goes on along the path, its
    // speed ramped over 1 s: measured 0.93x and 11.8 mm off the figure-eight (from z = h(x) the
    // restart strayed up to 34 mm, and the resting tool once encoded 1.47 rad ahead: 2.09x).
    assert!(f("recovery_peak_joint_speed") <= f("max_joint_speed"), "{text}");
    assert!((0.5..=1.2).contains(&f("recovery_speed_ratio")), "{text}");
    assert!(f("recovery_off_path_m") < 0.025, "{text}");
    assert_eq!(v["recording_lost"].as_u64(), Some(0), "{text}");
    let r = &v["replay"];
    assert!(r["targets_compared"].as_u64().unwrap() > 1000 && r["bit_exact"] == r["targets_compared"], "{r}");
}

/// The bridge's safety: a second bridge is refused (the registers are held, exit 3); when the
/// daemon is SIGKILLed the robot is stopped within the target timeout; SIGTERM (how systemd
/// stops it) ends the bridge cleanly, exit 0 with its report.
#[test]
fn the_bridge_stops_the_robot_when_the_daemon_dies_and_refuses_a_second_bridge() {
    let ns = common::Namespace::new("bridge-safety");
    let dir = tempfile::tempdir().unwrap();
    let (cfg, port, script_port) = rtde_config(dir.path());
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", cfg.to_str().unwrap()]);
    let ports = ["--rtde-port".to_string(), port.to_string(), "--script-port".into(), script_port.to_string()];
    let bridge_args: Vec<&str> = ["bridge"].into_iter().chain(ports.iter().map(String::as_str)).collect();
    let report = dir.path().join("bridge.json");
    let report_args = ["--report", report.to_str().unwrap()];
    let mut bridge = ns.spawn("isochron-rtde", &[&bridge_args[..], &report_args[..]].concat());
    let mut watch = connect(port);
    watch.setup_outputs(&["actual_qd", "runtime_state"], 500.0).unwrap();
    watch.start().unwrap();
    wait_until(&mut watch, "the servo program plays", Duration::from_secs(10), |v| {
        v[1] == Value::Uint32(runtime_state::PLAYING)
    });
    let second = ns.command("isochron-rtde").args(&bridge_args).output().unwrap();
    let text = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(3), "{text}");
    assert!(text.contains("holds the servo registers"), "{text}");

    let mut daemon = ns.spawn_daemon(&["--mode", "realtime", "--start"]);
    let speed = |v: &[Value]| v[0].as_vector6d().unwrap().iter().map(|x| x * x).sum::<f64>().sqrt();
    // The figure-eight moves the joints at ~0.3 rad/s; at rest under the servo, < 0.01.
    wait_until(&mut watch, "the robot moves", Duration::from_secs(20), |v| speed(v) > 0.1);
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(daemon.0.id() as i32, libc::SIGKILL) };
    let _ = daemon.0.wait();
    let killed = Instant::now();
    wait_until(&mut watch, "the robot stops", Duration::from_secs(2), |v| speed(v) < 0.02);
    assert!(killed.elapsed() < Duration::from_secs(1), "stopped {:?} after the daemon died", killed.elapsed());

    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(bridge.0.id() as i32, libc::SIGTERM) };
    let status = common::wait_exit(&mut bridge, Duration::from_secs(10));
    assert_eq!(status.code(), Some(0), "{status:?}");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert!(json.is_object(), "{json}");
}

/// A protective stop raises the flag and stops the robot; the bridge holds; after the dashboard
/// unlocks it, the bridge uploads the program again and the robot follows the daemon again.
#[test]
fn a_protective_stop_holds_the_robot_until_the_dashboard_unlocks_it() {
    let ns = common::Namespace::new("protective-stop");
    let dir = tempfile::tempdir().unwrap();
    let (cfg, port, script_port, dashboard_port) = rtde_config_with_dashboard(dir.path());
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", cfg.to_str().unwrap()]);
    let (p, sp) = (port.to_string(), script_port.to_string());
    let _bridge = ns.spawn("isochron-rtde", &["bridge", "--rtde-port", &p, "--script-port", &sp]);
    let _daemon = ns.spawn_daemon(&["--mode", "realtime", "--start"]);
    let mut watch = connect(port);
    watch.setup_outputs(&["actual_qd", "runtime_state", "safety_mode"], 500.0).unwrap();
    watch.start().unwrap();
    let speed = |v: &[Value]| v[0].as_vector6d().unwrap().iter().map(|x| x * x).sum::<f64>().sqrt();
    wait_until(&mut watch, "the robot moves", Duration::from_secs(20), |v| speed(v) > 0.1);

    let node = ns.node("protective-stop-test");
    let sim_cmd = node.sim_commands().unwrap().publisher().unwrap();
    sim_cmd.send(ipc_types::SimCommand::new(ipc_types::SimCommandKind::ProtectiveStop, [0.0; 4])).unwrap();
    let protective = Value::Int32(isochron_rtde::fields::safety_mode::PROTECTIVE_STOP);
    wait_until(&mut watch, "the protective stop shows", Duration::from_secs(2), |v| v[2] == protective);
    let v = wait_until(&mut watch, "the robot stops", Duration::from_secs(2), |v| speed(v) < 0.02);
    assert_eq!(v[1], Value::Uint32(runtime_state::STOPPED), "a protective stop stops the program");
    // The bridge publishes the stop to the controller as a cut.
    let states = node.robot_state().unwrap().receiver().unwrap();
    let s =
        common::wait_for(|| states.wait_latest(Duration::from_millis(100)).unwrap(), Duration::from_secs(2)).unwrap();
    let cut = ipc_types::state_flags::PROTECTIVE_STOP | ipc_types::state_flags::CONTROL_CUT;
    assert_eq!(s.flags & cut, cut, "state flags {:#x}", s.flags);
    // Held: still stopped a second later.
    std::thread::sleep(Duration::from_secs(1));
    let v = wait_until(&mut watch, "a package", Duration::from_secs(1), |_| true);
    assert!(speed(&v) < 0.02 && v[2] == protective, "{v:?}");

    let dashboard = |cmd: &[&str]| {
        let out = ns
            .command("isochron-rtde")
            .arg("dashboard")
            .args(cmd)
            .args(["--port", &dashboard_port.to_string()])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    };
    assert_eq!(dashboard(&["safetystatus"]), "Safetystatus: PROTECTIVE_STOP");
    assert_eq!(dashboard(&["unlock", "protective", "stop"]), "Protective stop releasing");
    wait_until(&mut watch, "the program plays again", Duration::from_secs(6), |v| {
        v[1] == Value::Uint32(runtime_state::PLAYING)
    });
    wait_until(&mut watch, "the robot follows the daemon again", Duration::from_secs(10), |v| speed(v) > 0.1);
    assert_eq!(dashboard(&["robotmode"]), "Robotmode: RUNNING");
}

/// The bring-up dry run: `isochron-rtde bridge --read-only` beside a daemon told to start
/// publishes the robot's state (the daemon sees it and measures its start pose), but uploads no
/// program and claims no register, so the robot stays at rest and another client may take the
/// registers; its report says how far the targets would have sent the robot.
#[test]
fn a_read_only_bridge_shows_the_robot_to_the_daemon_and_never_moves_it() {
    let ns = common::Namespace::new("read-only");
    let dir = tempfile::tempdir().unwrap();
    let (cfg, port, script_port) = rtde_config(dir.path());
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", cfg.to_str().unwrap()]);
    let (p, sp) = (port.to_string(), script_port.to_string());
    let report = dir.path().join("bridge.json");
    let mut bridge = ns.spawn(
        "isochron-rtde",
        &["bridge", "--read-only", "--rtde-port", &p, "--script-port", &sp, "--report", report.to_str().unwrap()],
    );
    let _daemon = ns.spawn_daemon(&["--mode", "realtime", "--start"]);
    let mut watch = connect(port);
    watch.setup_outputs(&["actual_qd", "runtime_state"], 500.0).unwrap();
    // The registers are free: the dry run holds none.
    watch.setup_inputs(&["input_double_register_24"]).expect("the servo registers are free");
    watch.start().unwrap();
    let status = common::wait_for(
        || {
            let (code, text) = ns.ctl(&["--json", "status"], "1");
            let v: serde_json::Value = serde_json::from_str(text.trim()).ok()?;
            (code == 0 && v["ticks"].as_u64() > Some(100)).then_some(v)
        },
        Duration::from_secs(20),
    )
    .expect("the daemon answers");
    assert!(status["faults_names"].to_string().contains("robot stopped"), "a robot without the program: {status}");
    assert!(status["start_distance_rad"].as_f64().is_some_and(|d| d < 0.05), "at the start pose: {status}");
    let (code, text) = ns.ctl(&["start"], "2");
    assert!(code == 4 && text.contains("reports a stop"), "{text}");
    let speed = |v: &[Value]| v[0].as_vector6d().unwrap().iter().map(|x| x * x).sum::<f64>().sqrt();
    // The simulated arm first settles under gravity at its start (its servo has no gravity
    // compensation): settled is 0.5 s of states under 2 mrad/s, not one sample, which the sag's
    // swing passes at each turn. From then on nothing moves it.
    let still = std::cell::Cell::new(0);
    wait_until(&mut watch, "the arm settles", Duration::from_secs(20), |v| {
        still.set(if speed(v) < 0.002 { still.get() + 1 } else { 0 });
        still.get() >= 250
    });
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        let v = watch.receive().unwrap().values;
        assert!(speed(&v) < 0.005, "the robot moved: {v:?}");
        assert_ne!(v[1], Value::Uint32(runtime_state::PLAYING), "no program runs");
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(bridge.0.id() as i32, libc::SIGTERM) };
    assert_eq!(common::wait_exit(&mut bridge, Duration::from_secs(10)).code(), Some(0));
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(json["read_only"], true, "{json}");
    assert!(json["states"].as_u64() > Some(500) && json["targets"].as_u64() > Some(50), "{json}");
    assert!(json["largest_target_lead_rad"].as_f64().is_some_and(|d| d < 0.05), "held at the robot: {json}");
}

/// Teaching a UR: `isochronctl teach --hand` through `isochron-rtde bridge` to `ur5e-sim --rtde`.
/// The simulator serving RTDE refuses `sim/command`'s freedrive, so the arm is freed only by the
/// servo program's `freedrive_mode()`, which the bridge commands; the take holds every RTDE
/// package at 500 Hz, each in freedrive, and freedrive ends with the teach.
#[test]
fn teach_through_the_rtde_bridge_frees_the_arm_by_urscript_and_keeps_every_package() {
    let ns = common::Namespace::new("teach-rtde");
    let dir = tempfile::tempdir().unwrap();
    let (cfg, port, script_port) = rtde_config(dir.path());
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--config", cfg.to_str().unwrap()]);
    let (p, sp) = (port.to_string(), script_port.to_string());
    let _bridge = ns.spawn("isochron-rtde", &["bridge", "--rtde-port", &p, "--script-port", &sp]);
    let mut watch = connect(port);
    watch.setup_outputs(&["runtime_state", "output_int_register_25"], 500.0).unwrap();
    watch.start().unwrap();
    wait_until(&mut watch, "the servo program plays", Duration::from_secs(10), |v| {
        v[0] == Value::Uint32(runtime_state::PLAYING)
    });
    let takes = dir.path().join("takes");
    let (code, text) =
        ns.ctl(&["teach", "--hand", "--takes", "1", "--take", "6s", "--out", takes.to_str().unwrap()], "2");
    assert_eq!(code, 0, "{text}");
    let rec = isochron_record::Recording::read(&takes.join("take-1.mcap")).unwrap();
    let states = rec.states();
    // 6.5 s of packages, none lost on the way: consecutive seqs, 2 ms apart on the robot's clock.
    assert!(states.len() >= 3200, "{} states", states.len());
    for w in states.windows(2) {
        assert_eq!(w[1].msg.seq, w[0].msg.seq + 1, "a package lost");
        let dt = w[1].msg.sim_time - w[0].msg.sim_time;
        assert!((dt - 0.002).abs() < 1e-6, "packages {dt} s apart");
    }
    assert!(states.iter().all(|s| s.msg.flags & ipc_types::state_flags::FREEDRIVE != 0), "a state outside freedrive");
    // The hand moved the freed arm: the tool's path spans the figure-eight's width.
    let xs: Vec<f64> = states.iter().map(|s| s.msg.tool_pos[0]).collect();
    let span = xs.iter().cloned().fold(f64::MIN, f64::max) - xs.iter().cloned().fold(f64::MAX, f64::min);
    assert!(span > 0.1, "the tool moved {span} m across");
    // end_freedrive_mode(): the program reports it, and the states no longer carry the flag.
    wait_until(&mut watch, "freedrive ends", Duration::from_secs(2), |v| v[1] == Value::Int32(0));
    let node = ns.node("teach-rtde-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    let held = common::wait_for(
        || {
            states
                .wait_latest(Duration::from_millis(100))
                .unwrap()
                .filter(|s| s.flags & ipc_types::state_flags::FREEDRIVE == 0)
        },
        Duration::from_secs(2),
    );
    assert!(held.is_some(), "freedrive is left at the end");
}
