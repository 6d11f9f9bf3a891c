//! Prints the robot states on the shared-memory channel (namespace from $ISOCHRON_NAMESPACE).
//!
//! `cargo run --release -p ipc-types --example watch_states`
use std::time::Duration;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let node = ipc_types::ports::Node::new(&format!("watch-states-{}", std::process::id()))?;
    let states = node.robot_state()?.receiver()?;
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(3) {
        if let Some(s) = states.wait_latest(Duration::from_millis(200))? {
            println!("seq {} t {:.3} tool {:?} flags {:#x}", s.seq, s.sim_time, s.tool_pos, s.flags);
        }
    }
    Ok(())
}
