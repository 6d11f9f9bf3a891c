//! `ur5e-sim --rtde` across processes over loopback: an RTDE client negotiates with the
//! simulator, is told which fields it does not know, streams the standard outputs at 500 Hz
//! (the same robot the iceoryx2 state shows), and the simulator survives malformed packets.

use std::time::{Duration, Instant};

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
