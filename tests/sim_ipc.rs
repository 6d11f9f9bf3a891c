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

    // One robot per namespace: a second simulator is refused (exit 3) and the first runs on.
    let second = ns.command("ur5e-sim").args(["--mode", "lockstep", "--duration", "30"]).output().unwrap();
    let text = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(3), "{text}");
    assert!(text.contains("robot/state") && text.contains("another robot"), "{text}");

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

/// `ur5e-sim` in real time stops cleanly on SIGTERM (how systemd stops a service) and on
/// SIGINT: exit 0, its summary printed and its `--report` written.
#[test]
fn simulator_stops_cleanly_on_sigterm_and_sigint() {
    let dir = tempfile::tempdir().unwrap();
    for (signal, name) in [(libc::SIGTERM, "sigterm"), (libc::SIGINT, "sigint")] {
        let ns = common::Namespace::new(&format!("sim_{name}"));
        let report = dir.path().join(format!("{name}.json"));
        let mut sim = common::Child(
            ns.command("ur5e-sim")
                .args(["--mode", "realtime", "--report", report.to_str().unwrap()])
                .stdout(std::process::Stdio::piped())
                .spawn()
                .unwrap(),
        );
        let node = ns.node("sim-signal-test");
        let states = node.robot_state().unwrap().receiver().unwrap();
        common::wait_for(|| states.wait_latest(Duration::from_millis(100)).unwrap(), Duration::from_secs(10))
            .expect("the simulator runs");
        // SAFETY: signals a child process this test started and still owns.
        unsafe { libc::kill(sim.0.id() as i32, signal) };
        let status = common::wait_exit(&mut sim, Duration::from_secs(10));
        let mut out = String::new();
        std::io::Read::read_to_string(sim.0.stdout.as_mut().unwrap(), &mut out).unwrap();
        assert_eq!(status.code(), Some(0), "{name}: {status:?}; {out}");
        assert!(out.contains("ur5e-sim:") && out.contains("simulated"), "{name}: the summary: {out}");
        let json: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
        assert!(json.is_object(), "{name}: {json}");
    }
}
