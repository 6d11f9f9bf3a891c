//! The controller's tick (encode + flow + feedback + decode + IK + limits), built from the
//! shipped daemon config as isochrond builds it (its feedback with a lag by hand, so that no
//! calibration window holds the feedback off), on a synthetic robot state about the start pose, for the shipped lemniscate model (hidden 128) and a hidden-512 model exported
//! by the trainer; p50/p99 from an HDR histogram over 20 000 back-to-back ticks each.
//!
//! Then the live pattern of the 50 Hz loop: 1 000 ticks on absolute 20 ms deadlines, each
//! followed by the publish of its target over shared memory (to a subscriber), so caches and
//! clocks cool between ticks as they do in the daemon.
//!
//! `cargo bench --bench tick`

use std::time::Instant;

use std::path::{Path, PathBuf};

use ipc_types::{Lifecycle, RobotState};
use isochron_control::controller::Controller;
use isochron_control::policy::TickParams;
use isochron_runtime::config::DaemonConfig;
use isochron_train::{Problem, TrainConfig, artifact, train};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The shipped daemon config, running the model in `model_dir` from the first state.
fn config(model_dir: PathBuf) -> DaemonConfig {
    let mut cfg = DaemonConfig::load(&root().join("config/isochrond.toml")).expect("the shipped daemon config");
    cfg.model = model_dir;
    cfg.feedback.lag_s = Some(0.2);
    cfg.lifecycle.initial = Lifecycle::Running;
    cfg
}

/// The controller isochrond builds from that config, and the operator's settings it starts with.
fn controller(model_dir: PathBuf) -> (Controller, TickParams, [f64; 6]) {
    let cfg = config(model_dir);
    let (c, _) = cfg.build_controller().expect("the controller builds");
    (c, cfg.initial_params(), cfg.lifecycle.start_pose)
}

/// The robot about the start pose, `t` s into a slow swing of the base joint.
fn state(start: &[f64; 6], t: f64) -> RobotState {
    let mut q = ur5e::JointVec::from(*start);
    q[0] += 0.1 * (1.2566 * t).sin();
    let p = ur5e::tool_pose(&q).translation.vector;
    RobotState {
        q: q.into(),
        tool_pos: [p.x, p.y, p.z],
        tool_vel: [0.05, 0.02, 0.0],
        sim_time: t,
        ..Default::default()
    }
}

fn measure(name: &str, model_dir: PathBuf) {
    let (mut c, p, start) = controller(model_dir);
    for k in 0..500 {
        c.tick(Some(&state(&start, k as f64 * 0.02)), 0.0, 0.02, &p);
    }
    assert_eq!(c.lifecycle(), Lifecycle::Running, "the bench times a running motion");
    let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).unwrap();
    for k in 0..20_000 {
        let s = state(&start, k as f64 * 0.02);
        let t0 = Instant::now();
        std::hint::black_box(c.tick(Some(&s), 0.0, 0.02, &p));
        h.saturating_record(t0.elapsed().as_nanos() as u64 / 100);
    }
    let us = |q: f64| h.value_at_quantile(q) as f64 / 10.0;
    println!(
        "tick {name}: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        us(0.5),
        us(0.99),
        us(0.999),
        h.max() as f64 / 10.0
    );
}

fn measure_live(name: &str, model_dir: PathBuf) {
    use ipc_types::clock;
    let (mut c, p, start) = controller(model_dir);
    let node = ipc_types::ports::Node::in_namespace(&format!("tick-bench-{}", std::process::id()), "bench").unwrap();
    let channel = node.pd_target().unwrap();
    let (targets, _subscriber) = (channel.sender().unwrap(), channel.receiver().unwrap());
    let hist = || hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).unwrap();
    let (mut tick, mut total) = (hist(), hist());
    let mut next = clock::now_ns();
    for k in 0..1_050u64 {
        next += 20_000_000;
        clock::sleep_until(next);
        let s = state(&start, k as f64 * 0.02);
        let t0 = clock::now_ns();
        let out = c.tick(Some(&s), 0.0, 0.02, &p);
        let t1 = clock::now_ns();
        targets.send(ipc_types::PdTarget { seq: k + 1, q: out.q, qd: out.qd, ..Default::default() }).unwrap();
        let t2 = clock::now_ns();
        if k >= 50 {
            tick.saturating_record((t1 - t0) / 100);
            total.saturating_record((t2 - t0) / 100);
        }
    }
    for (what, h) in [("tick", &tick), ("tick + publish", &total)] {
        let us = |q: f64| h.value_at_quantile(q) as f64 / 10.0;
        println!(
            "live 50 Hz {name}, {what}: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs ({} ticks)",
            us(0.5),
            us(0.99),
            us(0.999),
            h.max() as f64 / 10.0,
            h.len()
        );
    }
}

fn main() {
    let root = root();
    // cargo runs benches with --bench; under `cargo test` (no --bench) do a short smoke run.
    let full = std::env::args().any(|a| a == "--bench");
    let lem = root.join("models/lemniscate");
    if !full {
        let (mut c, p, start) = controller(lem);
        let out = c.tick(Some(&state(&start, 0.0)), 0.0, 0.02, &p);
        assert!(out.send && c.lifecycle() == Lifecycle::Running, "{out:?}");
        return;
    }
    measure("lemniscate hidden 128", lem.clone());
    measure_live("lemniscate hidden 128", lem);
    // A hidden-512 network of the same shape (observables, M = 32), exported by the trainer.
    let (mut cfg, text) = TrainConfig::load(&root.join("config/train/lemniscate.toml")).unwrap();
    cfg.model.hidden = vec![512, 512];
    let pb = Problem::new(cfg, text).unwrap();
    let trained = train::train(&pb, 0, 1, |_| {}, |_| {}, |_| {});
    let dir = std::env::temp_dir().join(format!("isochron-tick-bench-{}", std::process::id()));
    artifact::write(&dir, &pb, &trained, f64::NAN).unwrap();
    measure("hidden 512", dir.clone());
    std::fs::remove_dir_all(dir).ok();
}
