//! Where an exported graph's time goes, op by op, on the controller's single row.
//!
//! ```sh
//! cargo run --release -p isochron-model --example graph_profile -- models/lemniscate/encoder.onnx
//! cargo run --release -p isochron-model --example graph_profile -- models/lemniscate/decoder.onnx 20
//! ```
//!
//! Loads the graph as the controller does (tract, one row, optimised), runs it 200 times to
//! warm up and 2000 times measured, and prints the run's p50 / p99 and each op's mean time. A
//! second argument sleeps that many ms before each run, as the 50 Hz loop idles between ticks.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::DimLike;
use tract_onnx::tract_core::plan::eval;

const WARM_UP: usize = 200;
const RUNS: usize = 2000;

fn main() -> ExitCode {
    const USAGE: &str = "usage: graph_profile <graph.onnx> [sleep_ms]";
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "-h" || a == "--help") {
        println!(
            "{USAGE}\n\nTimes each op of an exported graph over {RUNS} runs (after {WARM_UP} to warm up), sleeping sleep_ms between runs."
        );
        return ExitCode::SUCCESS;
    }
    let (Some(path), sleep_ms) = (args.first().filter(|a| !a.starts_with('-')), args.get(1).map(|s| s.parse::<u64>()))
    else {
        eprintln!("{USAGE}");
        return ExitCode::from(2);
    };
    let sleep = match sleep_ms.transpose() {
        Ok(ms) => Duration::from_millis(ms.unwrap_or(0)),
        Err(e) => {
            eprintln!("graph_profile: sleep_ms: {e}");
            return ExitCode::from(2);
        }
    };
    match profile(path, sleep) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("graph_profile: {path}: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn profile(path: &str, sleep: Duration) -> TractResult<()> {
    let model = tract_onnx::onnx().model_for_path(path)?;
    let typed = model.clone().into_typed()?;
    let cols = typed.input_fact(0)?.shape.last().map(|d| d.to_usize()).transpose()?.unwrap_or(1);
    let plan = model.with_input_fact(0, f32::fact([1, cols]).into())?.into_optimized()?.into_runnable()?;
    let mut state = plan.spawn()?;
    let input = Tensor::zero::<f32>(&[1, cols])?;
    let nodes = plan.model().nodes().len();
    let mut per_op = vec![0u128; nodes];
    let mut runs = Vec::with_capacity(RUNS);
    for k in 0..WARM_UP + RUNS {
        if !sleep.is_zero() {
            std::thread::sleep(sleep);
        }
        let measured = k >= WARM_UP;
        let t0 = Instant::now();
        state.run_plan_with_eval(tvec!(input.clone().into_tvalue()), |ctx, op_state, node, inputs| {
            let t = Instant::now();
            let out = eval(ctx, op_state, node, inputs);
            // As the controller does after every op (isochron_model::eval::clear_upper_vector_state).
            isochron_model::eval::clear_upper_vector_state();
            if measured {
                per_op[node.id] += t.elapsed().as_nanos();
            }
            out
        })?;
        if measured {
            runs.push(t0.elapsed().as_nanos());
        }
    }
    runs.sort_unstable();
    println!(
        "{path}: {nodes} ops, 1 × {cols} in; run p50 {:.1} µs, p99 {:.1} µs ({RUNS} runs{})",
        runs[RUNS / 2] as f64 / 1e3,
        runs[RUNS * 99 / 100] as f64 / 1e3,
        if sleep.is_zero() { String::new() } else { format!(", {} ms apart", sleep.as_millis()) }
    );
    println!("{:>4}  {:<28} {:>9}", "node", "op", "mean ns");
    for n in plan.model().nodes() {
        let ns = per_op[n.id] / RUNS as u128;
        if ns > 0 {
            println!("{:>4}  {:<28} {:>9}", n.id, n.op().name(), ns);
        }
    }
    Ok(())
}
