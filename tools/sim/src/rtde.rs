//! `ur5e-sim --rtde`: the simulated UR5e answering on RTDE (TCP 30004) as a controller does,
//! its outputs refreshed from the simulation at every state it publishes.

use std::sync::Arc;

use anyhow::{Context, Result};
use isochron_rtde::{RobotSnapshot, Server, Shared};
use ur5e::DOF;

use crate::config::RtdeConfig;
use crate::sim::Sim;

/// The RTDE server and what it shows.
pub struct RtdeSide {
    server: Server,
    shared: Arc<Shared>,
}

impl RtdeSide {
    /// Listens on the configured host and port.
    pub fn start(cfg: &RtdeConfig) -> Result<Self> {
        let shared = Arc::new(Shared::default());
        let addr = format!("{}:{}", cfg.host, cfg.port);
        let server = Server::start(&addr, shared.clone())
            .with_context(|| format!("cannot serve RTDE on {addr} (is another simulator or robot client on it?)"))?;
        tracing::info!("RTDE: serving on {}", server.local_addr());
        Ok(Self { server, shared })
    }

    /// The address it serves on.
    pub fn local_addr(&self) -> std::net::SocketAddr {
        self.server.local_addr()
    }

    /// What clients wrote to the inputs.
    pub fn shared(&self) -> &Shared {
        &self.shared
    }

    /// Shows the simulation's state now on the outputs.
    pub fn update(&self, sim: &Sim) {
        let pose = ur5e::tool_pose(&sim.q);
        let jac = ur5e::jacobian(&sim.q);
        let twist = jac * sim.qd;
        let p = pose.translation.vector;
        let r = pose.rotation.scaled_axis();
        let reference = sim.servo.reference();
        let arr = |v: &ur5e::JointVec| -> [f64; DOF] { (*v).into() };
        self.shared.update_snapshot(|s: &mut RobotSnapshot| {
            s.timestamp = sim.t;
            s.actual_q = arr(&sim.q);
            s.actual_qd = arr(&sim.qd);
            s.actual_current = arr(&sim.tau);
            s.target_moment = arr(&sim.tau);
            s.target_q = arr(&reference.q);
            s.target_qd = arr(&reference.qd);
            s.actual_tcp_pose = [p.x, p.y, p.z, r.x, r.y, r.z];
            s.actual_tcp_speed = [twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]];
        });
    }
}
