//! Reads a recording back into typed messages, in file order, each with its log time.

use std::path::Path;

use anyhow::{Context, Result, bail};
use ipc_types::{CommandRecord, PdTarget, RobotState, TickRecord};
use serde::de::DeserializeOwned;

use crate::recorder::RecordingSummary;
use crate::schema::{CommandMsg, ManifestMsg, SimCommandMsg, StateMsg, TargetMsg, TelemetryMsg, TickMsg};
use crate::topic;

/// One message and when the recorder received it (Unix ns).
#[derive(Debug, Clone)]
pub struct Logged<T> {
    /// Receive time, Unix ns.
    pub log_time: u64,
    /// Send time, Unix ns: the sender's stamp shifted to Unix time, or the receive time for
    /// messages without a stamp.
    pub publish_time: u64,
    /// The message.
    pub msg: T,
}

/// A whole recording.
#[derive(Debug, Default)]
pub struct Recording {
    /// `robot/state`, in the order received.
    pub states: Vec<Logged<RobotState>>,
    /// `robot/target`.
    pub targets: Vec<Logged<PdTarget>>,
    /// `controller/ticks`.
    pub ticks: Vec<Logged<TickRecord>>,
    /// `telemetry`.
    pub telemetry: Vec<Logged<TelemetryMsg>>,
    /// `sim/command`.
    pub sim_commands: Vec<Logged<SimCommandMsg>>,
    /// `control/log`.
    pub commands: Vec<Logged<CommandRecord>>,
    /// `controller/manifest`.
    pub manifests: Vec<Logged<ManifestMsg>>,
    /// `/tf`: the tool's frame at 50 Hz ([`crate::frames`]).
    pub tool_frames: Vec<Logged<foxglove::messages::FrameTransforms>>,
    /// `/isochron/paths`: the tool's and the desired path for the 3D panel (5 Hz).
    pub paths: Vec<Logged<foxglove::messages::SceneUpdate>>,
    /// The recorder's own account (losses), from the file's metadata.
    pub summary: Option<RecordingSummary>,
}

fn parse<T: DeserializeOwned>(data: &[u8], topic: &str, path: &Path) -> Result<T> {
    serde_json::from_slice(data).with_context(|| format!("{}: a malformed {topic} message", path.display()))
}

impl Recording {
    /// Reads `path`; a message that does not parse is an error naming its topic.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut r = Recording::default();
        let stream =
            mcap::MessageStream::new(&bytes).with_context(|| format!("{} is not an MCAP file", path.display()))?;
        for m in stream {
            let m = m.with_context(|| format!("{}: a damaged record", path.display()))?;
            let (t, p, data, topic) = (m.log_time, m.publish_time, &m.data[..], m.channel.topic.as_str());
            match topic {
                topic::STATE => r.states.push(Logged {
                    log_time: t,
                    publish_time: p,
                    msg: parse::<StateMsg>(data, topic, path)?.to_wire()?,
                }),
                topic::TARGET => r.targets.push(Logged {
                    log_time: t,
                    publish_time: p,
                    msg: parse::<TargetMsg>(data, topic, path)?.to_wire()?,
                }),
                topic::TICKS => r.ticks.push(Logged {
                    log_time: t,
                    publish_time: p,
                    msg: parse::<TickMsg>(data, topic, path)?.to_wire()?,
                }),
                topic::TELEMETRY => {
                    r.telemetry.push(Logged { log_time: t, publish_time: p, msg: parse(data, topic, path)? })
                }
                topic::SIM_COMMAND => {
                    r.sim_commands.push(Logged { log_time: t, publish_time: p, msg: parse(data, topic, path)? })
                }
                topic::CONTROL_LOG => r.commands.push(Logged {
                    log_time: t,
                    publish_time: p,
                    msg: parse::<CommandMsg>(data, topic, path)?.to_wire(),
                }),
                topic::MANIFEST => {
                    r.manifests.push(Logged { log_time: t, publish_time: p, msg: parse(data, topic, path)? })
                }
                crate::frames::TF_TOPIC => r.tool_frames.push(Logged {
                    log_time: t,
                    publish_time: p,
                    msg: <foxglove::messages::FrameTransforms as foxglove::Decode>::decode(data)
                        .with_context(|| format!("{}: a malformed {topic} message", path.display()))?,
                }),
                crate::frames::PATHS_TOPIC => r.paths.push(Logged {
                    log_time: t,
                    publish_time: p,
                    msg: <foxglove::messages::SceneUpdate as foxglove::Decode>::decode(data)
                        .with_context(|| format!("{}: a malformed {topic} message", path.display()))?,
                }),
                _ => {} // another tool's channel: not ours to read
            }
        }
        if let Ok(Some(summary)) = mcap::Summary::read(&bytes) {
            for idx in &summary.metadata_indexes {
                if idx.name == crate::METADATA {
                    let meta = mcap::read::metadata(&bytes, idx)?;
                    if let Some(s) = meta.metadata.get("summary") {
                        r.summary = Some(serde_json::from_str(s).context("the recording's summary metadata")?);
                    }
                }
            }
        }
        if r.states.is_empty() && r.ticks.is_empty() {
            bail!("{}: no isochron states or ticks in it", path.display());
        }
        Ok(r)
    }
}
