//! `ur5e-sim --rtde` across processes over loopback: an RTDE client negotiates with the
//! simulator, is told which fields it does not know, streams the standard outputs at 500 Hz
//! (the same robot the iceoryx2 state shows), and the simulator survives malformed packets; the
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
    let port = free_port();
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime", "--rtde", "--rtde-port", &port.to_string()]);
    let mut c = connect(port);
    assert_eq!(c.controller_version().unwrap().major, 5);
    let err = c.setup_outputs(&["actual_q", "actual_joint_happiness"], 500.0).unwrap_err();
    assert!(matches!(&err, RtdeError::NotFound { names, .. } if names == &["actual_joint_happiness"]), "{err}");
    let fields =
        ["timestamp", "actual_q", "actual_qd", "actual_TCP_pose", "robot_mode", "safety_mode", "speed_scaling"];
    let recipe = c.setup_outputs(&fields, 500.0).unwrap();
    assert_eq!(recipe.types[3], FieldType::Vector6d);
    c.start().unwrap();

    let node = ns.node("rtde-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    let state = common::wait_for(|| states.wait_latest(Duration::from_millis(100)).unwrap(), Duration::from_secs(5))
        .expect("iceoryx2 states");
    let t0 = Instant::now();
    let mut packages = vec![];
    while t0.elapsed() < Duration::from_secs(1) {
        packages.push(c.receive().unwrap());
    }
    // 500 Hz, give or take the scheduling of a loaded 2-core machine.
    assert!((450..=510).contains(&packages.len()), "{} packages in 1 s", packages.len());
    let now = states.wait_latest(Duration::from_millis(100)).unwrap().expect("iceoryx2 states");
    let last = &packages.last().unwrap().values;
    let (Value::Double(t), Some(q), Value::Int32(mode), Value::Int32(safety)) =
        (last[0], last[1].as_vector6d(), last[4], last[5])
    else {
        panic!("{last:?}")
    };
    assert!(t > state.sim_time, "the timestamp is the simulated time: {t} vs {}", state.sim_time);
    assert_eq!(
        (mode, safety),
        (isochron_rtde::fields::robot_mode::RUNNING, isochron_rtde::fields::safety_mode::NORMAL)
    );
    // The same robot as the iceoryx2 state of the same moment (settling under gravity without a
    // controller: a few mrad per 10 ms at most).
    for k in 0..6 {
        assert!((q[k] - now.q[k]).abs() < 5e-3, "joint {k}: RTDE {} vs iceoryx2 {}", q[k], now.q[k]);
    }
    // Timestamps advance by the simulator's 2 ms state period.
    let ts: Vec<f64> = packages.iter().filter_map(|p| p.values[0].as_f64()).collect();
    let steps = ts.windows(2).filter(|w| w[1] > w[0]).count();
    assert!(steps as f64 > 0.8 * ts.len() as f64, "{steps} of {} packages were new", ts.len());

    // Garbage on another connection: that connection closes, this one streams on.
    let mut bad = connect(port);
    bad.send_raw(&[0, 0, 0, 0, 0xff, 0xff, 1, 2, 3]).unwrap();
    let mut rng = fastrand::Rng::with_seed(11);
    for _ in 0..10 {
        let mut g = connect(port);
        let junk: Vec<u8> = (0..rng.usize(1..300)).map(|_| rng.u8(..)).collect();
        let _ = g.send_raw(&junk);
    }
    assert!(c.receive().is_ok(), "the first client streams on");
    assert!(states.wait_latest(Duration::from_millis(200)).unwrap().is_some(), "the simulator runs on");
}

/// The simulator's config serving RTDE and URScript on free loopback ports.
fn rtde_config(dir: &std::path::Path) -> (std::path::PathBuf, u16, u16) {
    let (port, script_port) = (free_port(), free_port());
    let cfg = dir.join("ur5e-sim.toml");
    std::fs::write(&cfg, format!("[rtde]\nenabled = true\nport = {port}\nscript_port = {script_port}\n")).unwrap();
    (cfg, port, script_port)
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
    isochron_rtde::secondary::send_script(&script_addr, "def main():\n  movej([0,0,0,0,0,0])\nend\n", Duration::from_secs(1))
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
    isochron_rtde::secondary::send_script(&script_addr, &ServoParams::default().program(), Duration::from_secs(1)).unwrap();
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
