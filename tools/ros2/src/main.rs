//! `isochron-ros2`: isochron on a ROS 2 graph (the library's docs hold the topics and services).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use ipc_types::ports::IpcError;
use isochron_ros2::bridge;
use isochron_ros2::graph::BridgeOptions;
use isochron_ros2::robot::{self, RobotOptions};
use ros2_client::ServiceMapping;

#[derive(Clone, Copy, ValueEnum)]
enum Mapping {
    /// RPC over DDS's enhanced mapping: Fast DDS (ROS 2's default RMW) and Connext.
    Enhanced,
    /// rmw_cyclonedds_cpp's.
    Cyclone,
    /// RPC over DDS's basic mapping.
    Basic,
}

#[derive(Parser)]
#[command(
    name = "isochron-ros2",
    version,
    about = "Bridge isochrond to ROS 2: the robot, targets, ticks and status as ROS 2 topics, the operator's \
             commands as ROS 2 services, and with --robot a ROS 2 robot driven by isochrond",
    after_help = "Exit status: 0 stopped by SIGTERM/SIGINT or at --duration; 1 an error (the message says which); \
                  2 bad arguments; 3 with --robot: another robot (a simulator or a bridge) already publishes \
                  states in this namespace."
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Sub>,
    /// The ROS 2 namespace of the node and its topics.
    #[arg(long, global = true, default_value = "/")]
    ros_namespace: String,
    /// The ROS 2 domain id, 0 to 232 (default: $ROS_DOMAIN_ID, else 0).
    #[arg(long, global = true, value_parser = ipc_types::cli::ros_domain_id, allow_negative_numbers = true)]
    domain_id: Option<u16>,
    /// How services map onto DDS (default: the one of $RMW_IMPLEMENTATION's RMW; enhanced
    /// without it).
    #[arg(long, global = true, value_enum)]
    service_mapping: Option<Mapping>,
    /// Stamp messages with the simulator's clock and publish /clock (for nodes run with
    /// use_sim_time).
    #[arg(long)]
    use_sim_time: bool,
    /// Stop after this long: a duration (60s, 10min, 1.5), at most 1e6 s; default: until
    /// SIGINT or SIGTERM.
    #[arg(long, global = true, value_parser = ipc_types::cli::seconds, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Also stand in for the robot: a ROS 2 robot's joint states become isochrond's robot
    /// states, and isochrond's targets go to its forward position controller.
    #[arg(long)]
    robot: bool,
    /// With --robot: the robot's joint states.
    #[arg(long, default_value = robot::JOINT_STATES_IN)]
    robot_joint_states: String,
    /// With --robot: the forward position controller's command topic
    /// (std_msgs/msg/Float64MultiArray).
    #[arg(long, default_value = robot::COMMANDS_OUT)]
    robot_commands: String,
    /// With --robot: no joint state for this long holds the robot (no target is forwarded,
    /// and isochrond sees the states stop): a duration (0.1, 100ms), above 0.
    #[arg(long, default_value = "0.1", value_parser = ipc_types::cli::positive_seconds, allow_negative_numbers = true)]
    robot_state_timeout: f64,
    /// With --robot: a target may lead the measured joints by at most this much, rad, within
    /// (0, 1] (others are clamped to it).
    #[arg(long, default_value = "0.2", value_parser = max_lead, allow_negative_numbers = true)]
    robot_max_lead: f64,
}

#[derive(Subcommand)]
enum Sub {
    /// Run the UR5e simulator as a ROS 2 robot (its joint states, a forward position
    /// controller's commands), to try `--robot` without one.
    SimRobot {
        /// Simulator config (TOML, as ur5e-sim's; default: its built-in defaults).
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn options(cli: &Cli) -> Result<BridgeOptions> {
    let domain_id = match cli.domain_id {
        Some(d) => d,
        None => isochron_ros2::domain_id_from(std::env::var("ROS_DOMAIN_ID").ok().as_deref())?,
    };
    let service_mapping = match cli.service_mapping {
        Some(Mapping::Enhanced) => ServiceMapping::Enhanced,
        Some(Mapping::Cyclone) => ServiceMapping::Cyclone,
        Some(Mapping::Basic) => ServiceMapping::Basic,
        None => isochron_ros2::service_mapping_for(std::env::var("RMW_IMPLEMENTATION").ok().as_deref()),
    };
    Ok(BridgeOptions {
        namespace: cli.ros_namespace.clone(),
        domain_id,
        service_mapping,
        use_sim_time: cli.use_sim_time,
    })
}

/// `--robot-max-lead`: within (0, 1] rad.
fn max_lead(s: &str) -> Result<f64, String> {
    match ipc_types::cli::number(s)? {
        v if v > 0.0 && v <= 1.0 => Ok(v),
        _ => Err(format!("'{s}' is outside (0, 1] rad")),
    }
}

fn run(cli: &Cli) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let opts = options(cli)?;
    if let Some(Sub::SimRobot { config }) = &cli.command {
        let mut cfg = match config {
            Some(p) => ur5e_sim::config::SimConfig::load(p)?,
            None => ur5e_sim::config::SimConfig::default(),
        };
        if let Some(d) = cli.duration {
            cfg.ipc.duration_s = d;
            cfg.validate().context("--duration")?;
        }
        println!("{}", isochron_ros2::sim_robot::run(&cfg, &opts, &stop)?);
        return Ok(());
    }
    let duration = cli.duration.map(Duration::from_secs_f64);
    let robot = match cli.robot {
        true => Some(RobotOptions {
            joint_states: cli.robot_joint_states.clone(),
            commands: cli.robot_commands.clone(),
            state_timeout: Duration::from_secs_f64(cli.robot_state_timeout),
            max_lead_rad: cli.robot_max_lead,
        }),
        false => None,
    };
    if let Some(r) = &robot {
        r.validate()?;
    }
    eprintln!(
        "isochron-ros2: node {} in ROS 2 domain {} ({:?} service mapping), iceoryx2 namespace '{}'",
        isochron_ros2::join_namespace(&opts.namespace, isochron_ros2::NODE_NAME),
        opts.domain_id,
        opts.service_mapping,
        ipc_types::service::namespace()
    );
    let (summary, robot) = bridge::run(&opts, robot, stop, duration)?;
    if let Some(r) = robot {
        println!("{r}");
    }
    println!("{summary}");
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("isochron-ros2: error: {e:#}");
            let claimed = e.chain().any(|c| matches!(c.downcast_ref::<IpcError>(), Some(IpcError::Claimed { .. })));
            ExitCode::from(if claimed { 3 } else { 1 })
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// Every numeric option: `-1` reaches its parser, NaN and the infinities are refused, each
    /// has help (`ipc_types::cli::problems`).
    #[test]
    fn every_numeric_option_parses_safely() {
        let problems = ipc_types::cli::problems(&super::Cli::command());
        assert!(problems.is_empty(), "{problems:#?}");
    }
}
