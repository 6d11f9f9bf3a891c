//! The controller's tick (encode + flow + feedback + decode + IK + limits) on a recorded
//! robot state, for the shipped lemniscate model (hidden 128) and a hidden-512 model exported
//! by the trainer; p50/p99 from an HDR histogram over 20 000 ticks each.
//!
//! `cargo bench --bench tick`

use std::time::Instant;

use ipc_types::RobotState;
use isochron::PhaseAmplitudeModel;
use isochron::control::{Controller, Limits, home_orientation};
use isochron::observe::Observation;
use isochron::policy::{Gains, PhaseAmplitudePolicy, TickParams};
use isochron_train::{Problem, TrainConfig, artifact, train};

fn controller(model: PhaseAmplitudeModel) -> Controller {
    let card = model.card().clone();
    let obs = Observation::new(&card.observables, &card.normalisation.mean).unwrap();
    let policy = PhaseAmplitudePolicy::new(model, obs.clone(), Gains::uniform(1.5, card.latent_dim, card.phases));
    Controller::new(Box::new(policy), obs, Limits::default(), home_orientation())
}

fn state(t: f64) -> RobotState {
    let mut q = ur5e::JointVec::from(ur5e::HOME);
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

fn measure(name: &str, model: PhaseAmplitudeModel) {
    let mut c = controller(model);
    let p = TickParams::default();
    for k in 0..500 {
        c.tick(Some(&state(k as f64 * 0.02)), 0.0, 0.02, &p);
    }
    let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).unwrap();
    for k in 0..20_000 {
        let s = state(k as f64 * 0.02);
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

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    // cargo runs benches with --bench; under `cargo test` (no --bench) do a short smoke run.
    let full = std::env::args().any(|a| a == "--bench");
    let lem = PhaseAmplitudeModel::load(&root.join("models/lemniscate")).expect("shipped model");
    if !full {
        let mut c = controller(lem);
        c.tick(Some(&state(0.0)), 0.0, 0.02, &TickParams::default());
        return;
    }
    measure("lemniscate hidden 128", lem);
    // A hidden-512 network of the same shape (observables, M = 32), exported by the trainer.
    let (mut cfg, text) = TrainConfig::load(&root.join("config/train/lemniscate.toml")).unwrap();
    cfg.model.hidden = vec![512, 512];
    let pb = Problem::new(cfg, text).unwrap();
    let trained = train::train(&pb, 0, 1, |_| {}, |_, _| {});
    let dir = std::env::temp_dir().join(format!("isochron-tick-bench-{}", std::process::id()));
    artifact::write(&dir, &pb, &trained, f64::NAN).unwrap();
    measure("hidden 512", PhaseAmplitudeModel::load(&dir).unwrap());
    std::fs::remove_dir_all(dir).ok();
}
