//! Teaching by hand, the whole loop shortened: `isochronctl teach --hand` against the real
//! `ur5e-sim` (freedrive entered and left over `sim/command`, the simulated hand guiding two
//! takes), the takes read back, and `isochron-train` learning from them through
//! `[data] recordings`.

use std::process::Command;

use crate::common;

#[test]
fn takes_taught_by_the_simulated_hand_train_a_model_at_their_tempo() {
    let ns = common::Namespace::new("teach");
    let _sim = ns.spawn("ur5e-sim", &["--mode", "realtime"]);
    let dir = tempfile::tempdir().unwrap();
    let takes = dir.path().join("takes");
    let (code, text) = ns.ctl(
        &["teach", "--hand", "--takes", "2", "--take", "12s", "--rest", "0.5s", "--out", takes.to_str().unwrap()],
        "2",
    );
    assert_eq!(code, 0, "{text}");
    for k in 1..=2 {
        let path = takes.join(format!("take-{k}.mcap"));
        let rec = isochron_record::Recording::read(&path).unwrap();
        let states = rec.states();
        // 12.5 s at 500 Hz, every state in freedrive (nothing held the arm against the hand).
        assert!(states.len() > 6000, "take {k}: {} states", states.len());
        assert!(
            states.iter().all(|s| s.msg.flags & ipc_types::state_flags::FREEDRIVE != 0),
            "take {k}: a state outside freedrive"
        );
        // Along the figure-eight at its tempo: 5 s, drifting within ±5 %.
        let t: Vec<f64> = states.iter().map(|s| s.msg.sim_time - states[0].msg.sim_time).collect();
        let pos: Vec<[f64; 3]> = states.iter().map(|s| s.msg.tool_pos).collect();
        let period = isochron_model::run_metrics::period_between(&t, &pos, 1.5, 11.0).unwrap();
        assert!((period / 5.0 - 1.0).abs() < 0.06, "take {k}: period {period} s");
    }
    // Freedrive left: the arm is held again.
    let node = ns.node("teach-test");
    let states = node.robot_state().unwrap().receiver().unwrap();
    let held = common::wait_for(|| states.latest().unwrap(), std::time::Duration::from_secs(2)).unwrap();
    assert_eq!(held.flags & ipc_types::state_flags::FREEDRIVE, 0, "freedrive is left at the end");

    // The same take as a ROS 2 bag (`isochronctl export --ros2`): the tool's motion from its
    // joints by forward kinematics is the recording's bit for bit; the stamps are the states'
    // publish times, which follow the real-time simulator's clock to within its publishing
    // jitter (16 ms at most measured with the machine loaded).
    let bag = dir.path().join("take-1-bag.mcap");
    let (code, text) =
        ns.ctl(&["export", takes.join("take-1.mcap").to_str().unwrap(), "--ros2", bag.to_str().unwrap()], "5");
    assert_eq!(code, 0, "{text}");
    let recorded = isochron_train::takes::RawTake::read(&takes.join("take-1.mcap")).unwrap();
    let bagged = isochron_train::takes::RawTake::read(&bag).unwrap();
    assert_eq!(bagged.rows, recorded.rows, "the bag's forward kinematics are the simulator's");
    let clock_gap = bagged.t.iter().zip(&recorded.t).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(clock_gap < 0.05, "the bag's stamps {clock_gap} s off the robot's clock");

    let config = dir.path().join("teach.toml");
    std::fs::write(
        &config,
        r#"name = "teach-test"
seed = 0
[data]
recordings = ["takes/take-1.mcap", "takes/take-2.mcap"]
dt = 0.05
start_length = 10.0
start_every = 1.0
train_fraction = 0.5
[model]
phases = 1
latent_dim = 8
hidden = [32, 32]
[estimation]
lambda_range = [0.039, 6.283]
[train]
iterations = 30
batch = 16
horizon = 100
lr = 3e-3
lr_final = 1e-5
gamma = 0.999
eval_steps = 100
eval_every = 30
"#,
    )
    .unwrap();
    let model = dir.path().join("model");
    let out = Command::new(common::bin("isochron-train"))
        .current_dir(common::repo())
        .args(["--config", config.to_str().unwrap(), "--quiet", "--out", model.to_str().unwrap()])
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    let card = isochron_model::ModelCard::load(&model.join("model.toml")).unwrap();
    assert_eq!(card.observables, ["x", "y", "z", "vx", "vy", "vz"]);
    // The hand's tempo: the figure-eight's 5 s, drifting within ±5 %.
    let period = std::f64::consts::TAU / card.omega[0];
    assert!((period / 5.0 - 1.0).abs() < 0.05, "the model's period {period} s\n{text}");
}
