//! Two real processes over shared memory: `ur5e-sim` in lockstep, and this test as the controller.

use crate::common;

use std::time::Duration;

use ipc_types::{PdTarget, SimCommand, SimCommandKind, state_flags};

#[test]
fn lockstep_simulator_follows_targets_over_shared_memory() {
    let ns = common::Namespace::new("sim_ipc");
    let mut sim = ns.spawn("ur5e-sim", &["--mode", "lockstep", "--duration", "30"]);
    let node = ns.node("sim-ipc-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    let targets = node.pd_target().unwrap().sender().unwrap();
    let commands = node.sim_commands().unwrap().publisher().unwrap();

    // The simulator publishes its initial state once; history 1 lets a late subscriber see it.
    let first = common::wait_for(|| states.wait_latest(Duration::from_millis(100)).unwrap(), Duration::from_secs(10))
        .expect("an initial state from the simulator");
    assert_eq!(first.seq, 0);
    assert!(first.is_valid());

    // Move joint 0 by 0.2 rad and hold; lockstep advances 20 ms per target.
    let mut goal = first.q;
    goal[0] += 0.2;
    let mut last = first;
    for k in 1..=150u64 {
        targets.send(PdTarget { seq: k, state_seq: last.seq, q: goal, ..Default::default() }).unwrap();
        last = common::wait_for(
            || states.wait_latest(Duration::from_millis(100)).unwrap().filter(|s| s.seq >= last.seq + 1),
            Duration::from_secs(5),
        )
        .expect("a state per target");
        assert_eq!(last.target_seq, k);
        assert!((last.sim_time - 0.02 * k as f64).abs() < 1e-9, "lockstep time {}", last.sim_time);
    }
    assert!((last.q[0] - goal[0]).abs() < 5e-3, "joint 0 reached {} of {}", last.q[0], goal[0]);

    // A control cut: targets are ignored and the state says so.
    let cut = SimCommand::new(SimCommandKind::ControlCut, [0.5, 0.0, 0.0, 0.0]);
    commands.send(cut).unwrap();
    let mut away = goal;
    away[0] -= 0.2;
    let mut saw_cut = false;
    for k in 151..=170u64 {
        targets.send(PdTarget { seq: k, q: away, ..Default::default() }).unwrap();
        last = common::wait_for(
            || states.wait_latest(Duration::from_millis(100)).unwrap().filter(|s| s.seq >= last.seq + 1),
            Duration::from_secs(5),
        )
        .unwrap();
        saw_cut |= last.flags & state_flags::CONTROL_CUT != 0;
    }
    assert!(saw_cut, "CONTROL_CUT flag seen");
    assert!((last.q[0] - goal[0]).abs() < 5e-3, "the cut kept the old target");

    commands.send(SimCommand::new(SimCommandKind::Shutdown, [0.0; 4])).unwrap();
    targets.send(PdTarget { seq: 999, q: away, ..Default::default() }).unwrap();
    let status = common::wait_exit(&mut sim, Duration::from_secs(10));
    assert!(status.success(), "simulator exit status {status:?}");
}

#[test]
fn simulator_refuses_a_bad_config() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("sim.toml");
    std::fs::write(&bad, "[physics]\nrate_hz = -5\n").unwrap();
    let out =
        std::process::Command::new(common::bin("ur5e-sim")).args(["--config", bad.to_str().unwrap()]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("physics.rate_hz") && err.contains("sim.toml"), "{err}");
}
