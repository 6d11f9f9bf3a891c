//! Reads a recording back into typed messages, in file order, each with its log time: one
//! decoder per service of the registry (`ipc_types::service::for_each_topic`), each turning the
//! JSON back into the wire type with the form its definition derives.

use std::any::{Any, TypeId};
use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use ipc_types::service::{Spec, TopicVisitor};
use ipc_types::{CommandRecord, Message, PdTarget, RobotState, RunManifest, SimCommand, Telemetry, TickRecord};

use crate::summary::RecordingSummary;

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

/// A whole recording: every service's messages ([`Recording::of`]), the tool's frames and paths,
/// and the recorder's account.
#[derive(Debug, Default)]
pub struct Recording {
    /// Each message type's `Vec<Logged<M>>`, by the type.
    messages: HashMap<TypeId, Box<dyn Any>>,
    /// `/tf`: the tool's frame at 50 Hz ([`crate::frames`]).
    pub tool_frames: Vec<Logged<foxglove::messages::FrameTransforms>>,
    /// `/isochron/paths`: the tool's and the desired path for the 3D panel (5 Hz).
    pub paths: Vec<Logged<foxglove::messages::SceneUpdate>>,
    /// The recorder's own account (losses), from the file's metadata.
    pub summary: Option<RecordingSummary>,
}

/// Decodes one message of a service into the recording.
type Decode = fn(&mut Recording, Logged<&[u8]>) -> Result<(), ipc_types::json::JsonError>;

fn decode<M: Message>(r: &mut Recording, m: Logged<&[u8]>) -> Result<(), ipc_types::json::JsonError> {
    let msg = M::from_json_slice(m.msg)?;
    r.list_mut::<M>().push(Logged { log_time: m.log_time, publish_time: m.publish_time, msg });
    Ok(())
}

/// The decoder of every service of the registry, by its topic.
struct Decoders(HashMap<&'static str, Decode>);

impl TopicVisitor for Decoders {
    fn visit<M: Message>(&mut self, spec: &'static Spec) {
        self.0.insert(spec.name, decode::<M>);
    }
}

impl Recording {
    /// The messages of type `M` (of the one service that carries it), in the order received.
    pub fn of<M: Message>(&self) -> &[Logged<M>] {
        self.messages
            .get(&TypeId::of::<M>())
            .and_then(|v| v.downcast_ref::<Vec<Logged<M>>>())
            .map_or(&[], Vec::as_slice)
    }

    /// Adds a message of type `M` after those already held (for recordings made in memory).
    pub fn push<M: Message>(&mut self, logged: Logged<M>) {
        self.list_mut::<M>().push(logged);
    }

    fn list_mut<M: Message>(&mut self) -> &mut Vec<Logged<M>> {
        let list = self.messages.entry(TypeId::of::<M>()).or_insert_with(|| Box::new(Vec::<Logged<M>>::new()));
        // The entry of `M`'s TypeId holds a `Vec<Logged<M>>`: only this function inserts one.
        list.downcast_mut().expect("the list of a type holds that type")
    }

    /// `robot/state`.
    pub fn states(&self) -> &[Logged<RobotState>] {
        self.of()
    }

    /// `robot/target`.
    pub fn targets(&self) -> &[Logged<PdTarget>] {
        self.of()
    }

    /// `controller/ticks`.
    pub fn ticks(&self) -> &[Logged<TickRecord>] {
        self.of()
    }

    /// `control/log`: the operators' commands with the controller's answers.
    pub fn commands(&self) -> &[Logged<CommandRecord>] {
        self.of()
    }

    /// `telemetry`.
    pub fn telemetry(&self) -> &[Logged<Telemetry>] {
        self.of()
    }

    /// `sim/command`.
    pub fn sim_commands(&self) -> &[Logged<SimCommand>] {
        self.of()
    }

    /// `controller/manifest`.
    pub fn manifests(&self) -> &[Logged<RunManifest>] {
        self.of()
    }

    /// Reads `path`; a message that does not parse is an error naming its topic and field.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut decoders = Decoders(HashMap::new());
        ipc_types::service::for_each_topic(&mut decoders);
        let mut r = Recording::default();
        let stream =
            mcap::MessageStream::new(&bytes).with_context(|| format!("{} is not an MCAP file", path.display()))?;
        for m in stream {
            let m = m.with_context(|| {
                format!(
                    "{}: a damaged record (a recording cut mid-write?); `isochronctl recover {}` keeps every whole one",
                    path.display(),
                    path.display()
                )
            })?;
            let (log_time, publish_time, data, topic) =
                (m.log_time, m.publish_time, &m.data[..], m.channel.topic.as_str());
            let malformed = || format!("{}: a malformed {topic} message", path.display());
            if let Some(decode) = decoders.0.get(topic) {
                decode(&mut r, Logged { log_time, publish_time, msg: data }).with_context(malformed)?;
            } else if topic == crate::frames::TF_TOPIC {
                let msg = foxglove::Decode::decode(data).with_context(malformed)?;
                r.tool_frames.push(Logged { log_time, publish_time, msg });
            } else if topic == crate::frames::PATHS_TOPIC {
                let msg = foxglove::Decode::decode(data).with_context(malformed)?;
                r.paths.push(Logged { log_time, publish_time, msg });
            } // else another tool's channel: not ours to read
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
        if r.states().is_empty() && r.ticks().is_empty() {
            bail!("{}: no isochron states or ticks in it", path.display());
        }
        Ok(r)
    }
}
